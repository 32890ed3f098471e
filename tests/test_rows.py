"""One source for the rows: the LP rows ``+-A - delta c`` and the depth rows are written once
(:func:`dualoutlier_jax.problems.rows.linear_rows`, in jnp, and in numpy for host copies), and every path that
builds rows gets the same ones: the host's explicit program (exact, ipm, certificates), the PDHG operator, the
compiled finish's rows, the gradient programs and the host finishes. Checked by the row values at random points, per
measurement."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import dualoutlier_jax as dj
from dualoutlier_jax.diff.programs import lp_rows, program_data
from dualoutlier_jax.problems.fractional import residuals
from dualoutlier_jax.problems.rows import explicit_program, host_rows, linear_rows
from dualoutlier_jax.solvers.operators import build_operator, forward, gather
from dualoutlier_jax.synthetic import known_rotation_scene, paper_homography_scene, triangulation_scene


def _problems():
    h = paper_homography_scene(0, num_points=20)
    t = triangulation_scene(1, num_cameras=6)
    k = known_rotation_scene(2, num_cameras=4, num_points=12)
    return {
        "homography": dj.homography_problem(h.src, h.dst, 5.0),
        "triangulation": dj.triangulation_problem(t.cameras, t.points, 5.0),
        "known_rotation": dj.known_rotation_problem(k.cameras, k.cam_idx, k.point_idx, k.uv, 5.0),
    }


PROBLEMS = _problems()


def _local_values(problem, x):
    """Row values ``coef x_local - rhs`` of :func:`linear_rows`, ``(m, r)``."""
    coef, rhs = linear_rows(problem)
    xl = gather(problem, jnp.asarray(x))
    spec = "mrq,q->mr" if problem.dense else "mrq,mq->mr"
    return np.asarray(jnp.einsum(spec, coef, xl) - rhs)


def _per_measurement(values, owner, m):
    return [np.sort(values[owner == i]) for i in range(m)]


@pytest.mark.parametrize("name", sorted(PROBLEMS))
def test_every_path_gets_the_same_rows(name):
    problem = PROBLEMS[name]
    rng = np.random.default_rng(0)
    m = problem.num_measurements
    for _ in range(3):
        x = rng.normal(size=problem.n)
        local = _local_values(problem, x)
        expected = [np.sort(row) for row in local]

        ep = explicit_program(problem)  # exact, ipm and the certificates
        host = np.asarray(ep.G @ x - ep.g)
        for got, want in zip(_per_measurement(host, ep.row_owner, m), expected, strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)

        coef, rhs = host_rows(problem)  # the host finishes
        np.testing.assert_allclose(
            np.einsum("mrq,mq->mr", coef, np.asarray(gather(problem, jnp.asarray(x))).reshape(m, -1))
            if not problem.dense
            else np.einsum("mrq,q->mr", coef, np.asarray(gather(problem, jnp.asarray(x)))),
            local + rhs,
            rtol=1e-12,
            atol=1e-9,
        )

        op = build_operator(problem, jnp.ones(m, bool), jnp.ones(m), scaled=False)  # PDHG
        gx, _, _ = forward(problem, op, jnp.asarray(x) / op.scale)
        np.testing.assert_allclose(np.asarray(gx), local, rtol=1e-12, atol=1e-9)

        if problem.norm == "linf" and problem.dense and not problem.has_depth:  # the gradient programs
            G, g = lp_rows(program_data(problem))
            np.testing.assert_allclose(np.asarray(G @ x - g).reshape(m, -1), local, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("name", sorted(PROBLEMS))
def test_the_rows_say_what_the_residuals_say(name):
    """A measurement's residual rows are all ``<= 0`` exactly when its residual is ``<= delta`` (with its depth in
    its bounds): the rows are the residual's linear form, not a copy that could drift from it."""
    problem = PROBLEMS[name]
    rng = np.random.default_rng(1)
    x = rng.normal(size=problem.n) * 0.1
    local = _local_values(problem, x)
    r = np.asarray(residuals(problem, x))
    k = problem.A.shape[1]
    inside = np.all(local[:, : 2 * k] <= 0, axis=1)
    xl = np.asarray(gather(problem, jnp.asarray(x)))
    c = np.asarray(problem.c)
    positive = (c @ xl if problem.dense else np.sum(c * xl, axis=1)) + np.asarray(problem.d) > 0
    np.testing.assert_array_equal(inside[positive], (r <= float(problem.delta_user))[positive])


def test_host_leaves_with_a_traced_delta_still_give_jax_rows():
    """A problem whose leaves are numpy arrays (as ``unstack_problems`` gives) is still a ``Problem``: its rows are
    ``jnp`` and differentiable in a traced ``delta``; only the host's own copies are computed in numpy."""
    import jax

    from dualoutlier_jax.problems.fractional import stack_problems, unstack_problems

    problem = unstack_problems(stack_problems([_problems()["homography"]]))[0]
    assert isinstance(problem.A, np.ndarray)
    coef, _ = linear_rows(problem)
    assert isinstance(coef, jax.Array)
    grad = jax.grad(lambda delta: jnp.sum(lp_rows(program_data(problem, delta=delta))[0]))  # rows at a traced delta
    assert np.isfinite(grad(jnp.asarray(5.0)))
    np.testing.assert_allclose(host_rows(problem)[0], np.asarray(coef), rtol=1e-15, atol=1e-15)
