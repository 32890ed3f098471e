"""Caratheodory purification of non-vertex LP duals to Lemma 1's n + 1 measurements."""

from __future__ import annotations

import numpy as np

from dualoutlier_jax.algorithms import iterated_dual_host
from dualoutlier_jax.algorithms.support import certified_support, purify_vertex
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.solvers.backend import PDHGBackend
from dualoutlier_jax.solvers.certificates import certify_infeasible
from dualoutlier_jax.synthetic import paper_homography_scene


def test_purify_vertex_keeps_equalities_mass_and_bound():
    rng = np.random.default_rng(0)
    R, n = 40, 5
    y = rng.uniform(0.1, 1.0, R)
    G0 = rng.normal(size=(R, n))
    G = G0 - np.outer(y, G0.T @ y) / (y @ y)  # G^T y = 0: y is a (non-vertex) Farkas multiplier
    g = rng.normal(size=R) - 1.0
    pure = purify_vertex(G, g, y, n + 1)
    assert np.all(pure >= 0)
    assert np.count_nonzero(pure) <= n + 1 < np.count_nonzero(y)
    np.testing.assert_allclose(G.T @ pure, 0.0, atol=1e-10)
    np.testing.assert_allclose(pure.sum(), y.sum(), rtol=1e-12)
    assert g @ pure <= g @ y + 1e-12  # kappa never rises: the lower bound -kappa / 1^T y never drops


def test_a_mixture_of_two_vertex_duals_is_purified_to_a_certified_vertex():
    """The average of the vertex duals of two disjoint infeasible sets is a valid multiplier on up to
    2 (n + 1) measurements (not a vertex, as an interior-point dual would be); the support handed to
    Algorithm 1 is purified to at most n + 1 = 9 measurements and still certified infeasible."""
    from dualoutlier_jax.reference.exact import ExactBackend

    scene = paper_homography_scene(3, num_points=80)
    problem = homography_problem(scene.src, scene.dst, 5.0)
    active = np.ones(problem.num_measurements, bool)
    first = ExactBackend().solve(problem, "feasibility", active=active)
    first_support = first.measurement_dual > 1e-9 * first.measurement_dual.sum()
    second = ExactBackend().solve(problem, "feasibility", active=active & ~first_support)
    assert first.value > 0 and second.value > 0
    mixed = first._replace(
        row_dual=0.5 * (first.row_dual / first.row_dual.sum() + second.row_dual / second.row_dual.sum())
    )
    mass = mixed.measurement_dual
    raw = mass > 1e-9 * mass.sum()
    assert raw.sum() > problem.n + 1, "the test needs a non-vertex dual"
    assert certify_infeasible(problem, raw, mixed).valid
    support, certificate = certified_support(problem, mixed, active, 1e-6)
    assert certificate.valid and certificate.lower_bound > 0
    assert 1 <= support.sum() <= problem.n + 1
    assert np.all(raw[support])


def test_algorithm1_with_unfinished_pdhg_respects_lemma1():
    scene = paper_homography_scene(4, num_points=60)
    problem = homography_problem(scene.src, scene.dst, 5.0)
    result = iterated_dual_host(problem, PDHGBackend(finish=False, tol=1e-7))
    assert result.certified, result.message
    assert all(len(step) <= problem.n + 1 for step in result.removed_per_iteration)
    assert all(c.valid for c in result.certificates)
