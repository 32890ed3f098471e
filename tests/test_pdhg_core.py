"""The raw PDHG core (``solvers.pdhg.pdhg_core``, no finish) against HiGHS on both LP programs.

The exact finish repairs any start, so the algorithm-level tests would pass with a PDHG that never moves; these
check the iteration itself: its point's objective, its duals' objective, their feasibility and their agreement
with HiGHS's duals where those are unique, at the core's tolerance.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.problems.rows import explicit_program
from dualoutlier_jax.solvers.pdhg import pdhg_core
from dualoutlier_jax.synthetic import paper_homography_scene

pytest.importorskip("highspy")
from dualoutlier_jax.reference.exact import ExactBackend  # noqa: E402
from dualoutlier_jax.status import RESULTS

TOL = 1e-7


@functools.cache
def _case(seed: int):
    scene = paper_homography_scene(seed, num_points=60)
    return homography_problem(scene.src, scene.dst, 5.0)


def _core(problem, program: str):
    m = problem.num_measurements
    out = pdhg_core(
        problem, np.ones(m, bool), np.ones(m), np.zeros(problem.n), np.zeros((m, 4)), TOL, 50000, program=program
    )
    return out


def _rows(problem):
    ep = explicit_program(problem)
    return ep.G.toarray(), ep.g


@pytest.mark.parametrize("seed", [0, 1])
def test_l1_core_reaches_the_optimum_and_its_duals_certify_it(seed):
    problem = _case(seed)
    out = _core(problem, "l1")
    exact = ExactBackend().solve(problem, "l1")
    G, g = _rows(problem)
    x, y = np.asarray(out.x), np.asarray(out.y).reshape(-1)
    assert out.status == RESULTS.optimal
    scale = 1.0 + abs(exact.value)
    primal = np.sum(np.maximum(G @ x - g, 0.0))  # the L1 objective at PDHG's point, recomputed here
    assert abs(primal - exact.value) <= 10 * TOL * scale
    assert abs(-g @ y - exact.value) <= 10 * TOL * scale  # the dual objective of PDHG's duals
    assert np.all(y >= 0) and np.all(y <= 1)  # the box of the L1 dual
    assert np.max(np.abs(G.T @ y)) <= 10 * TOL * (1 + y.sum()) * np.abs(G).max()
    # Where HiGHS's dual is strictly inside (0, 1) the row is active and the optimal dual there is unique for a
    # nondegenerate vertex; far from its breakpoint a row's dual is 0 or 1 in every optimal solution.
    y_exact = np.asarray(exact.row_dual).reshape(-1)
    residual = G @ np.asarray(exact.x) - g
    clear = np.abs(residual) > 1e-3 * np.abs(g).max()
    np.testing.assert_allclose(y[clear], y_exact[clear], atol=1e-4)


@pytest.mark.parametrize("seed", [0, 1])
def test_feasibility_core_reaches_the_optimum_and_its_duals_certify_it(seed):
    problem = _case(seed)
    out = _core(problem, "feasibility")
    exact = ExactBackend().solve(problem, "feasibility")
    G, g = _rows(problem)
    x, y = np.asarray(out.x), np.asarray(out.y).reshape(-1)
    assert out.status == RESULTS.optimal and exact.value > 0
    scale = 1.0 + abs(exact.value)
    assert abs(max(0.0, np.max(G @ x - g)) - exact.value) <= 10 * TOL * scale
    assert abs(-g @ y - exact.value) <= 10 * TOL * scale
    assert np.all(y >= 0) and y.sum() <= 1 + 1e-12
    assert np.max(np.abs(G.T @ y)) <= 10 * TOL * np.abs(G).max()
    # The dual mass sits on the rows HiGHS's vertex dual names (at most n + 1 of them here).
    y_exact = np.asarray(exact.row_dual).reshape(-1)
    named = y_exact > 1e-6
    assert named.sum() <= problem.n + 1
    assert y[named].sum() >= 1 - 1e-4
