"""The compiled vertex finish of Algorithm 1's LP with a nonzero slack bound ``L`` (``min_{x, s >= L} s``; ``L =
-delta`` is the deepest point of a consistent set), against HiGHS on the same rows written out in numpy. Issue 33
item 5, mutation 3 (experiments/mutations.py): every other test has ``L = 0``, where the bound's sign is invisible."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.solvers.finish.compiled_lp import MAX_ROUNDS, feasibility_vertex_finish
from dualoutlier_jax.synthetic import paper_homography_scene


def _highs(problem, active, lower):
    """``min s`` s.t. ``+-(A_ij x + b_ij) - delta (c_i^T x + d_i) <= s`` over the active measurements, ``s >= lower``
    (rows from the problem's A, b, c, d in numpy; HiGHS through scipy)."""
    A, b, c, d, delta = (np.asarray(a, np.float64) for a in (problem.A, problem.b, problem.c, problem.d, problem.delta))
    A, b, c, d = A[active], b[active], c[active], d[active]
    n = A.shape[2]
    G = np.concatenate([A - delta * c[:, None], -A - delta * c[:, None]], axis=1).reshape(-1, n)
    g = np.concatenate([delta * d[:, None] - b, delta * d[:, None] + b], axis=1).reshape(-1)
    res = scipy.optimize.linprog(
        np.append(np.zeros(n), 1.0),
        A_ub=np.hstack([G, -np.ones((G.shape[0], 1))]),
        b_ub=g,
        bounds=[(None, None)] * n + [(lower, None)],
        method="highs",
    )
    assert res.status == 0, res.message
    return res.fun, G, g


@pytest.fixture(scope="module")
def scene_problem():
    scene = paper_homography_scene(2, num_points=20)
    return homography_problem(scene.src, scene.dst, 5.0), ~scene.is_outlier


def test_vertex_finish_with_a_nonzero_slack_bound_matches_highs(scene_problem):
    """Consistent set (the inliers, ``min max rho < 0``): ``L = -delta`` (below the optimum: the bound is not
    active) and ``L`` halfway to the optimum (active: the value is ``L``); all measurements (infeasible, optimum
    ``> 0``) with a negative ``L``. Each value is HiGHS's, and ``x`` attains it. (A positive ``L`` above the optimum
    is outside the finish's use, ``L <= 0``: its duals then sit on the bound alone and the finish reports not ok.)"""
    problem, inliers = scene_problem
    everyone = np.ones(inliers.size, bool)
    free_in, _, _ = _highs(problem, inliers, -np.inf)
    free_all, _, _ = _highs(problem, everyone, -np.inf)
    assert free_in < 0 < free_all
    delta = float(np.asarray(problem.delta))
    cases = [(inliers, -delta), (inliers, 0.5 * free_in), (everyone, -0.5 * delta)]
    for active, lower in cases:
        expected, G, g = _highs(problem, active, lower)
        finish = feasibility_vertex_finish(
            problem, jnp.asarray(active), jnp.zeros(problem.n), 200, MAX_ROUNDS, jnp.asarray(lower)
        )
        assert bool(finish.ok), (lower, int(finish.reason))
        value = float(finish.value)
        np.testing.assert_allclose(value, expected, rtol=1e-8, atol=1e-12, err_msg=f"L = {lower}")
        attained = max(float(np.max(G @ np.asarray(finish.x) - g)), lower)
        np.testing.assert_allclose(attained, expected, rtol=1e-8, atol=1e-12, err_msg=f"L = {lower}")
