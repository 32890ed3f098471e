"""Traced Algorithm 1's checks, each alone: a removal whose duals fail the Farkas check ends ``certificate_failed``,
the support rule takes the largest smaller dual level whose set is certified, and the kept-set check holds to
``rtol`` exactly. Issue 33 item 5, mutations 4-6 (experiments/mutations.py). Duals from HiGHS and residuals in
numpy, not from the code under test."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

import dualoutlier_jax as dj
from dualoutlier_jax.algorithms import checks
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.synthetic import paper_homography_scene


@pytest.fixture(scope="module")
def homography():
    scene = paper_homography_scene(3, num_points=20)
    return homography_problem(scene.src, scene.dst, 5.0)


_set_bound = jax.jit(checks.set_bound)
_certified_support = jax.jit(checks.certified_support, static_argnames="dual_tol")


def _rows(problem):
    """The max-norm rows ``G (m, 2k, n)``, ``g (m, 2k)`` in the library's order ``+e_0, -e_0, +e_1, ...`` (numpy)."""
    A, b, c, d, delta = (np.asarray(a, np.float64) for a in (problem.A, problem.b, problem.c, problem.d, problem.delta))
    G = np.stack([A - delta * c[:, None], -A - delta * c[:, None]], axis=2).reshape(A.shape[0], -1, A.shape[2])
    g = np.stack([delta * d[:, None] - b, delta * d[:, None] + b], axis=2).reshape(A.shape[0], -1)
    return G, g


def _highs_feasibility(problem):
    """``(x, y (m, 2k))``: HiGHS's solution of ``min s`` s.t. ``G x - g <= s`` and its row duals (sum 1)."""
    G, g = _rows(problem)
    m, r, n = G.shape
    res = scipy.optimize.linprog(
        np.append(np.zeros(n), 1.0),
        A_ub=np.hstack([G.reshape(-1, n), -np.ones((m * r, 1))]),
        b_ub=g.reshape(-1),
        bounds=[(None, None)] * (n + 1),
        method="highs-ds",
    )
    assert res.status == 0 and res.fun > 0, res.message
    return res.x[:n], np.clip(-res.ineqlin.marginals, 0.0, None).reshape(m, r)


def test_a_removal_without_a_valid_certificate_ends_certificate_failed(sfm_problem):
    """A sparse problem has no compiled finish: its program's duals are PDHG's, here after 2,000 iterations, far from
    the 1e-9 equality of the Farkas check. Nothing is removed and the result says the certificate failed (not that
    the kept set merely failed its check: the host re-solves on ``certificate_failed``)."""
    removal = dj.iterated_dual(sfm_problem, dj.PDHG(max_iterations=2000), max_programs=3)
    assert removal.status == dj.RESULTS.certificate_failed
    assert int(removal.n_programs) == 1
    assert bool(np.all(np.asarray(removal.inliers) == np.asarray(sfm_problem.mask)))
    assert not dj.certify(sfm_problem, removal).valid  # the whole set is infeasible: not a certified result


def test_support_takes_the_largest_smaller_level_that_certifies(homography):
    """HiGHS's vertex duals of all measurements, with ``dual_tol`` just above the smallest support member's share
    (so its set misses a real dual and fails) and a stray dual of 1e-10 of the total on a measurement outside the
    support. Level 1e-9 gives the support, level 1e-12 the support and the stray one; both are certified, and the
    rule takes the larger level's set."""
    problem = homography
    m = problem.num_measurements
    _, y = _highs_feasibility(problem)
    mass = y.sum(axis=1)
    support = mass > 1e-14 * mass.sum()
    assert 2 <= support.sum() <= problem.n + 1
    y = np.where(support[:, None], y, 0.0)
    stray = int(np.flatnonzero(~support)[0])
    y[stray, 0] = 1e-10 * y.sum()
    dual_tol = 1.5 * mass[support].min() / mass.sum()
    assert 1e-9 < dual_tol < 1
    zeros_z, zeros_w = jnp.zeros(m), jnp.zeros((m, problem.b.shape[1]))
    with_stray = support.copy()
    with_stray[stray] = True
    for candidate in (support, with_stray):  # both sets are certified: only the order of the levels decides
        assert bool(_set_bound(problem, jnp.asarray(candidate), jnp.asarray(y), zeros_z, zeros_w).valid)
    assert not bool(
        _set_bound(
            problem, jnp.asarray(support & (mass > dual_tol * mass.sum())), jnp.asarray(y), zeros_z, zeros_w
        ).valid
    )
    chosen, bound = _certified_support(problem, problem.mask, jnp.asarray(y), zeros_z, zeros_w, dual_tol=dual_tol)
    assert bool(bound.valid)
    np.testing.assert_array_equal(np.asarray(chosen), support)


def test_kept_set_check_is_tight_at_rtol(homography):
    """At HiGHS's minimax point, keep every measurement within delta and the nearest one beyond it, whose residual
    (numpy, max norm, pixels) is ``delta (1 + e)``: the check fails for ``rtol = e / 10`` and passes for
    ``rtol = 2 e``, and reports that largest residual."""
    problem = homography
    x, _ = _highs_feasibility(problem)
    A, b, c, d = (np.asarray(a, np.float64) for a in (problem.A, problem.b, problem.c, problem.d))
    res = np.max(np.abs(A @ x + b), axis=1) / (c @ x + d) * np.asarray(problem.residual_scale)
    delta = float(np.asarray(problem.delta_user))
    beyond = np.flatnonzero(res > delta)
    nearest = beyond[np.argmin(res[beyond])]
    kept = res <= delta
    kept[nearest] = True
    excess = res[nearest] / delta - 1
    for rtol, expected in ((excess / 10, False), (2 * excess, True)):
        ok, max_res = checks.inlier_check(problem, jnp.asarray(kept), jnp.asarray(x), rtol)
        assert bool(ok) == expected, (rtol, excess)
        np.testing.assert_allclose(float(max_res), res[nearest], rtol=1e-12)
