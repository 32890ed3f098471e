"""Sharded batches and sharded measurements (``dualoutlier_jax.sharding``) give the one-device results.

The multi-device checks run in a subprocess with ``XLA_FLAGS=--xla_force_host_platform_device_count=4``
(the flag must be set before JAX is imported, so it cannot be set in this process).
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from dualoutlier_jax import sharding
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.solvers.backend import PDHGBackend
from dualoutlier_jax.synthetic import paper_homography_scene

FOUR_DEVICES = textwrap.dedent(
    """
    import json
    import jax, jax.numpy as jnp, numpy as np
    jax.config.update("jax_enable_x64", True)  # the caller enables float64; the library does not
    from jax.sharding import NamedSharding, PartitionSpec as P
    import dualoutlier_jax
    from dualoutlier_jax import sharding
    from dualoutlier_jax.problems.fractional import stack_problems
    from dualoutlier_jax.problems.homography import homography_problem
    from dualoutlier_jax.problems.known_rotation import known_rotation_problem
    from dualoutlier_jax.solvers.operators import adjoint, build_operator, forward
    from dualoutlier_jax.solvers.backend import PDHGBackend
    from dualoutlier_jax.status import to_json
    from dualoutlier_jax.synthetic import known_rotation_scene, paper_homography_scene

    report = {"devices": len(jax.devices())}

    def homographies(norm, sizes):
        scenes = [paper_homography_scene(i, num_points=n) for i, n in enumerate(sizes)]
        return stack_problems([homography_problem(s.src, s.dst, 5.0, norm) for s in scenes])

    # A batch on the mesh through the traced algorithms: jit(vmap(f)) partitioned by XLA, against one device.
    batch = homographies("linf", (30, 42, 25, 36, 40, 28))  # B = 6: two copies pad it to 8
    placed, count = sharding.shard_batch(batch, sharding.device_mesh())
    local = jax.device_put(placed, jax.devices()[0])  # the same padded batch on one device
    for name in ("l1", "iterated_dual"):
        f = jax.jit(jax.vmap(getattr(dualoutlier_jax, name)))
        one, many = jax.device_get(f(local)), f(placed)
        shards = len(many.x.sharding.device_set)
        many = jax.device_get(many)
        report[name] = {
            "count": count,
            "padded": int(many.x.shape[0]),
            "shards": shards,
            "x_diff": float(np.max(np.abs(one.x - many.x))),
            "same_inliers": bool(np.array_equal(one.inliers, many.inliers)),
            "same_removed_at": bool(np.array_equal(one.removed_at, many.removed_at)),
            "same_status": bool(np.array_equal(one.status._value, many.status._value)),
            "certified": bool(np.all((many.status == dualoutlier_jax.RESULTS.certified)[:count])),
        }

    scene = known_rotation_scene(0, num_cameras=5, num_points=30)
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 5.0)
    mesh = sharding.device_mesh("obs")
    sharded = sharding.shard_measurements(problem, mesh)
    padded = sharding.pad_measurements(problem, 4)
    m = padded.num_measurements
    op = build_operator(padded, jnp.ones(m, bool), jnp.ones(m))
    shardings = jax.tree_util.tree_map(
        lambda s: NamedSharding(mesh, s), sharding.operator_specs("obs"), is_leaf=lambda s: isinstance(s, P)
    )
    op_sharded = jax.device_put(op, shardings)
    x = jax.random.normal(jax.random.PRNGKey(1), (problem.n,))
    ref = forward(padded, op, x)
    got = sharding.sharded_forward(sharded, op_sharded, x, mesh=mesh)
    y = jax.random.uniform(jax.random.PRNGKey(2), ref[0].shape)
    z, w = jnp.zeros(m), jnp.zeros((m, 0))
    adj_ref = adjoint(padded, op, y, z, w)
    adj_got = sharding.sharded_adjoint(sharded, op_sharded, y, z, w, mesh=mesh)
    report["kr"] = {
        "m": problem.num_measurements,
        "padded_m": m,
        "shards": len(sharded.A.sharding.device_set),
        "forward_diff": max(float(jnp.max(jnp.abs(a - b), initial=0.0)) for a, b in zip(ref, got)),
        "adjoint_diff": float(jnp.max(jnp.abs(adj_ref - adj_got))),
        "adjoint_size": float(jnp.max(jnp.abs(adj_ref))),
        "adjoint_replicated": bool(adj_got.sharding.is_fully_replicated),
    }
    for name, backend in (("kr_raw", PDHGBackend(finish=False, tol=0.0, max_iterations=640)),):
        a, b = backend.solve(problem, "l1"), backend.solve(sharded, "l1")
        report[name] = {
            "x_diff": float(np.max(np.abs(a.x - b.x))),
            "x_size": float(np.max(np.abs(a.x))),
            "value_diff": abs(a.value - b.value),
            "status": [to_json(a.status), to_json(b.status)],
            "iterations": [a.iterations, b.iterations],
            "inliers_equal": bool(np.array_equal(a.measurement_slack[: problem.num_measurements] > 1e-9,
                                                 b.measurement_slack[: problem.num_measurements] > 1e-9)),
        }
    print("REPORT" + json.dumps(report))
    """
)


@pytest.fixture(scope="module")
def four_device_report():
    env = dict(
        os.environ, XLA_FLAGS=os.environ["XLA_FLAGS"] + " --xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu"
    )
    proc = subprocess.run([sys.executable, "-c", FOUR_DEVICES], capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next(line for line in proc.stdout.splitlines() if line.startswith("REPORT"))
    return json.loads(line[len("REPORT") :])


def test_subprocess_sees_four_devices(four_device_report):
    assert four_device_report["devices"] == 4


@pytest.mark.parametrize("name", ["l1", "iterated_dual"])
def test_traced_batch_on_a_mesh_equals_one_device(four_device_report, name):
    case = four_device_report[name]
    assert case["count"] == 6 and case["padded"] == 8 and case["shards"] == 4
    assert case["same_inliers"] and case["same_removed_at"] and case["same_status"]
    assert case["x_diff"] <= 1e-12
    assert case["certified"]


def test_known_rotation_operator_sharded_over_observations(four_device_report):
    kr = four_device_report["kr"]
    assert kr["padded_m"] % 4 == 0 and kr["padded_m"] >= kr["m"]
    assert kr["shards"] == 4
    assert kr["forward_diff"] <= 1e-12
    assert kr["adjoint_diff"] <= 1e-12 * max(1.0, kr["adjoint_size"])
    assert kr["adjoint_replicated"]


def test_known_rotation_solve_sharded_over_observations(four_device_report):
    case = four_device_report["kr_raw"]  # 640 PDHG iterations, partitioned by XLA over 4 devices
    assert case["status"][0] == case["status"][1]
    assert case["iterations"][0] == case["iterations"][1]
    assert case["x_diff"] <= 1e-12 * max(1.0, case["x_size"])
    assert case["value_diff"] <= 1e-12
    assert case["inliers_equal"]


def test_pad_measurements_keeps_the_solution():
    scene = paper_homography_scene(3, num_points=20)
    problem = homography_problem(scene.src, scene.dst, 5.0)
    padded = sharding.pad_measurements(problem, 8)
    assert padded.num_measurements % 8 == 0 and padded.num_measurements > problem.num_measurements
    assert not np.any(np.asarray(padded.mask)[problem.num_measurements :])
    a, b = PDHGBackend().solve(problem, "l1"), PDHGBackend().solve(padded, "l1")
    np.testing.assert_allclose(a.x, b.x, atol=1e-12)
    assert a.value == pytest.approx(b.value, abs=1e-12)


def test_bad_arguments():
    scene = paper_homography_scene(0, num_points=20)
    with pytest.raises(ValueError, match="one batch axis"):
        sharding.shard_batch(homography_problem(scene.src, scene.dst, 5.0))
    with pytest.raises(ValueError, match="at least one device"):
        sharding.device_mesh(devices=[])
