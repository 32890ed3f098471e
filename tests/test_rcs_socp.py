"""The ``rcs`` backend on second-order cones (``norm="l2"``, :mod:`dualoutlier_jax.solvers.rcs_cones`): both programs
against Clarabel (values, duals, slacks, with weights and inactive measurements), both algorithms' removed sets
against cvxpy + Clarabel, and the command line's default for ``sfm --norm l2``."""

import json

import jax
import numpy as np
import pytest

from dualoutlier_jax.algorithms import iterated_dual_host, l1_host
from dualoutlier_jax.problems.known_rotation import known_rotation_problem
from dualoutlier_jax.problems.rows import explicit_program
from dualoutlier_jax.solvers.rcs import RCSBackend
from dualoutlier_jax.status import RESULTS
from dualoutlier_jax.synthetic import known_rotation_scene

pytest.importorskip("clarabel")
pytest.importorskip("cvxpy")
from dualoutlier_jax.reference import ExactBackend  # noqa: E402
from dualoutlier_jax.reference.clarabel_direct import ClarabelDirectBackend  # noqa: E402

RCS = RCSBackend()


@pytest.fixture(scope="module")
def l2_problem():
    """conftest's ``sfm_problem`` scene with Euclidean residuals (5 cameras, 30 points, 8% outliers, delta 3 px)."""
    scene = known_rotation_scene(4, num_cameras=5, num_points=30, outlier_fraction=0.08, noise_px=0.3)
    return known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 3.0, norm="l2")


def _cone_residuals(problem, x):
    """``||A_i x + b_i|| - delta (c_i x + d_i)`` of every measurement and the linear rows' ``G x - g``."""
    ep = explicit_program(problem)
    k = problem.measurement_dim
    cone = np.linalg.norm((ep.cone_A @ x + ep.cone_b).reshape(-1, k), axis=1) - ep.delta * (ep.cone_c @ x + ep.cone_d)
    return cone, ep.G @ x - ep.g


@pytest.mark.parametrize("program", ["l1", "feasibility"])
@pytest.mark.parametrize("subset", [False, True])
def test_programs_match_clarabel(l2_problem, program, subset):
    """Value, cone duals ``z_i, w_i`` and the linear rows' duals agree with Clarabel's (tightened to 1e-9), also with
    weights and a third of the measurements inactive; ``"l1"``'s cone slacks agree, and ``"feasibility"``'s ``x`` (its
    minimiser is not unique) is feasible at the value."""
    m = l2_problem.num_measurements
    rng = np.random.default_rng(0)
    weights = rng.uniform(0.5, 2.0, m) if subset and program == "l1" else None
    active = rng.uniform(size=m) > 0.3 if subset else None
    ours = RCS.solve(l2_problem, program, weights=weights, active=active)
    reference = ClarabelDirectBackend().solve(l2_problem, program, weights=weights, active=active)
    assert ours.status == RESULTS.optimal, ours.message
    assert ours.interior_duals
    assert abs(ours.value - reference.value) <= 1e-8 * (1 + abs(reference.value))
    np.testing.assert_allclose(ours.cone_z, reference.cone_z, atol=2e-5)
    np.testing.assert_allclose(ours.cone_w, reference.cone_w, atol=2e-5)
    np.testing.assert_allclose(ours.row_dual, reference.row_dual, atol=2e-5)
    if active is not None:
        assert np.all(ours.cone_z[~active] == 0) and np.all(ours.cone_slack[~active] == 0)
    if program == "l1":
        np.testing.assert_allclose(ours.cone_slack, reference.cone_slack, atol=1e-6)
    else:
        cone, rows = _cone_residuals(l2_problem, ours.x)
        keep = np.ones(m, bool) if active is None else active
        assert max(cone[keep].max(), rows.reshape(m, -1)[keep].max()) <= ours.value + 1e-9


@pytest.mark.parametrize("algorithm", [l1_host, iterated_dual_host])
def test_algorithms_remove_what_clarabel_removes(l2_problem, algorithm):
    """Algorithms 2 and 1 on ``rcs`` remove the same measurements as on cvxpy + Clarabel, certified."""
    ours = algorithm(l2_problem, backend=RCS)
    reference = algorithm(l2_problem, backend=ExactBackend())
    assert ours.status == RESULTS.certified, ours.message
    assert ours.n_removed > 0
    np.testing.assert_array_equal(ours.removed, reference.removed)


def test_the_cone_path_refuses_a_mesh(l2_problem):
    from dualoutlier_jax.sharding import device_mesh

    with pytest.raises(ValueError, match="does not shard second-order cones"):
        RCSBackend(mesh=device_mesh("obs")).solve(l2_problem, "l1")


def test_sfm_l2_defaults_to_rcs(tmp_path, capsys):
    """``dualoutlier sfm --norm l2`` picks ``rcs`` (no extra needed) and certifies; its removed set is Clarabel's."""
    from dualoutlier_jax import cli

    scene = known_rotation_scene(4, num_cameras=5, num_points=30, outlier_fraction=0.08, noise_px=0.3)
    npz, csv = tmp_path / "cameras.npz", tmp_path / "obs.csv"
    np.savez(npz, P=scene.cameras)
    lines = [f"{c},{p},{float(u)!r},{float(v)!r}" for c, p, (u, v) in zip(scene.cam_idx, scene.point_idx, scene.uv)]
    csv.write_text("camera,point,u,v\n" + "\n".join(lines) + "\n")
    results = {}
    for backend in (None, "exact"):
        out = tmp_path / f"{backend}.json"
        argv = ["sfm", "--cameras", str(npz), "--observations", str(csv), "--delta", "3", "--norm", "l2"]
        argv += ["--method", "l1", "--no-ba", "--json", str(out), "--quiet"]
        assert cli.main(argv + ([] if backend is None else ["--backend", backend])) == 0, capsys.readouterr().err
        results[backend] = json.loads(out.read_text())
    assert results[None]["backend"] == "rcs" and results[None]["status"] == "certified"
    assert results[None]["n_removed"] == results["exact"]["n_removed"] > 0
    assert results[None]["inliers"] == results["exact"]["inliers"]
    out = tmp_path / "readmit.json"  # the default method, l1-readmit: its SOCP track programs on the traced path
    argv = ["sfm", "--cameras", str(npz), "--observations", str(csv), "--delta", "3", "--norm", "l2", "--no-ba"]
    assert cli.main(argv + ["--json", str(out), "--quiet"]) == 0, capsys.readouterr().err
    readmit = json.loads(out.read_text())
    assert readmit["method"] == "l1-readmit" and readmit["backend"].startswith("rcs")
    assert readmit["status"] == "certified"
    assert 0 < readmit["n_removed"] <= results[None]["n_removed"]


def _program(problem, program):
    from dualoutlier_jax.solvers import rcs, rcs_socp

    structure = rcs.problem_layout(problem, True)
    size = structure[0].point.shape[0]
    coef, costs = rcs.padded_rows(problem, size, rcs_socp.program_rows)
    m = problem.num_measurements
    live = np.zeros(size, bool)
    live[:m] = True
    return rcs_socp.standard_form(structure, program, coef, costs, np.ones(m), live, 0.0)


@pytest.mark.parametrize("program", ["l1", "feasibility"])
def test_standard_form_bounds_the_heads_of_l1_only(l2_problem, program):
    """``"l1"`` bounds each live observation's linear rows and cone head by its weight, never a cone's tail;
    ``"feasibility"`` bounds nothing and adds the multiplier of ``s >= slack_lower``."""
    prog, sizes = _program(l2_problem, program)
    bounded, live = np.asarray(prog.bounded.obs), np.asarray(prog.live.obs)
    L = sizes.linear
    assert L == 2 and bounded.shape[0] == L + 3  # the depth rows, then the cone
    if program == "l1":
        np.testing.assert_array_equal(bounded[: L + 1], live[: L + 1])
        np.testing.assert_array_equal(np.asarray(prog.upper.obs)[: L + 1][live[: L + 1]], 1.0)
        assert sizes.extra == 0
    else:
        assert sizes.extra == 1 and not bounded[: L + 1].any()
    assert not bounded[L + 1 :].any()


@pytest.mark.parametrize("program", ["l1", "feasibility"])
def test_newton_direction_solves_the_linearised_equations(l2_problem, program):
    """Along the first 16 iterates (where the cones' scaling reaches 1e12 in condition and Algorithm 2's bounded
    heads a bound term ``w / v`` of 1e5) the refined direction leaves at most 3e-3 of the Newton equations' right-hand
    side (primal, dual, complementarity of the cones and of the bounds, each applied as written; measured: 9e-4 with
    ``NEWTON_REFINE_STEPS = 2``, and 0.1 unrefined)."""
    from dualoutlier_jax.solvers import rcs_cones
    from dualoutlier_jax.solvers.rcs_ipm import _norm

    prog, sizes = _program(l2_problem, program)

    @jax.jit
    def left_over(prog, state):
        y, z, w, _ = state
        point = (y, z, w, rcs_cones._gap_slack(prog, y))
        r_p, r_d = rcs_cones._residuals(prog, sizes, state)
        wt = rcs_cones._weights(prog, sizes, point)
        solve = rcs_cones.normal_solver(prog, sizes, wt, 1e-15)
        r_yz, r_vw = rcs_cones._targets(prog, sizes, wt, point, 0.0)
        step = rcs_cones._refined_direction(prog, sizes, solve, wt, r_p, r_d, 0.0, point, r_yz, r_vw)
        left = rcs_cones._linearised_residuals(prog, sizes, wt, point, (r_p, r_d, r_yz, r_vw), step)
        return _norm(left) / _norm((r_p, r_d, r_yz, r_vw))

    state = rcs_cones.start(prog, sizes, 1e-15)
    worst = 0.0
    for _ in range(16):
        worst = max(worst, float(left_over(prog, state)))
        state = rcs_cones.iterate(prog, sizes, state, 1e-15, 1e-10, False)[0]
    assert worst <= 3e-3


@pytest.mark.parametrize("observations", [100, 10_000_000])
def test_sfm_l2_default_needs_no_extra(monkeypatch, observations):
    """On a plain install (the exact backend's modules missing) ``sfm --norm l2`` still picks ``rcs``, at any size,
    for every method."""
    import argparse

    from dualoutlier_jax.cli import backends, sfm

    monkeypatch.setattr(backends, "exact_missing", lambda norms: ["cvxpy", "clarabel"])
    for method in sfm.SFM_METHODS:
        args = argparse.Namespace(backend=None, norm="l2", method=method)
        assert sfm._sfm_backend(args, observations) == ("rcs", "rcs")
