"""The certificates reject what they must: duals whose lower bound is not positive (LP and SOCP), tampered removals,
and the in-trace check agrees with the host's on both."""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dualoutlier_jax as dj
from dualoutlier_jax.algorithms.checks import set_bound
from dualoutlier_jax.problems.homography import x_from_homography
from dualoutlier_jax.solvers.certificates import certify_infeasible
from dualoutlier_jax.solvers.finish.compiled_cones import cone_heights
from dualoutlier_jax.synthetic import paper_homography_scene


class _Duals(eqx.Module):
    row_dual: np.ndarray
    cone_z: np.ndarray
    cone_w: np.ndarray


@functools.cache
def _scene(seed: int = 0):
    return paper_homography_scene(seed, num_points=40, outlier_fraction=0.0)


def _consistent_set(problem, scene, size: int = 20) -> np.ndarray:
    """``size`` inliers whose residuals at the true homography are within delta: a consistent set."""
    x = np.asarray(x_from_homography(problem, scene.H_true))
    res = np.asarray(dj.problems.fractional.residuals(problem, x))
    subset = np.zeros(problem.num_measurements, bool)
    subset[np.flatnonzero(res <= 4.0)[:size]] = True
    assert subset.sum() == size, "the scene has fewer consistent measurements than the test needs"
    return subset


def test_lp_duals_of_a_consistent_set_fail_on_their_bound():
    """Positive duals on a consistent set: the least-squares correction makes their equality hold, and then weak
    duality leaves a bound <= 0 (the branch "the dual bound is not positive")."""
    scene = _scene()
    problem = dj.homography_problem(scene.src, scene.dst, 5.0)
    subset = _consistent_set(problem, scene)
    m = problem.num_measurements
    duals = _Duals(np.where(subset[:, None], 1.0, 0.0) * np.ones((m, 4)), np.zeros(m), np.zeros((m, 2)))
    cert = certify_infeasible(problem, subset, duals)
    assert not cert.valid
    assert cert.equality_residual <= 1e-9 and cert.lower_bound <= 0
    assert cert.message == "the dual bound is not positive"


def test_socp_duals_of_a_consistent_set_are_rejected():
    """An SOCP set that is consistent, with cone duals ``z = 1``, ``w = -uhat`` at the true homography: the
    certificate must reject it (its bound is not positive once the equality holds)."""
    scene = _scene()
    problem = dj.homography_problem(scene.src, scene.dst, 5.0, "l2")
    subset = _consistent_set(problem, scene)
    x = np.asarray(x_from_homography(problem, scene.H_true))
    u = np.asarray(cone_heights(problem.A, problem.b, problem.c, problem.d, problem.delta, jnp.asarray(x))[0])
    uhat = u / np.linalg.norm(u, axis=1, keepdims=True)
    z = subset.astype(float)
    duals = _Duals(np.zeros((problem.num_measurements, 0)), z, -z[:, None] * uhat)
    cert = certify_infeasible(problem, subset, duals)
    assert not cert.valid and cert.lower_bound <= 0
    bound = set_bound(problem, jnp.asarray(subset), *(jnp.asarray(a) for a in (duals.row_dual, z, duals.cone_w)))
    assert not bool(bound.valid)


def test_certify_rejects_a_removal_whose_duals_were_tampered_with():
    scene = paper_homography_scene(0, num_points=60)
    problem = dj.homography_problem(scene.src, scene.dst, 5.0)
    removal = jax.device_get(dj.iterated_dual(problem))
    assert dj.certify(problem, removal).valid
    first = removal.removed_at == 1
    flipped = eqx.tree_at(lambda r: r.row_dual, removal, np.where(first[:, None], -removal.row_dual, removal.row_dual))
    check = dj.certify(problem, flipped)
    assert not check.valid and "removed sets [0]" in check.message
    assert not check.certificates[0].valid and all(c.valid for c in check.certificates[1:])
    moved = eqx.tree_at(lambda r: r.x, removal, removal.x + 0.05)
    check = dj.certify(problem, moved)
    assert not check.valid and "exceeds delta" in check.message


def test_in_trace_bound_agrees_with_the_host_certificate():
    scene = paper_homography_scene(1, num_points=60)
    problem = dj.homography_problem(scene.src, scene.dst, 5.0)
    removal = jax.device_get(dj.iterated_dual(problem))
    for step in np.unique(removal.removed_at[removal.removed_at >= 0]):
        subset = removal.removed_at == step
        duals = _Duals(removal.row_dual, removal.cone_z, removal.cone_w)
        host = certify_infeasible(problem, subset, duals)
        trace = set_bound(problem, jnp.asarray(subset), removal.row_dual, removal.cone_z, removal.cone_w)
        assert host.valid and bool(trace.valid)
        np.testing.assert_allclose(float(trace.lower), host.lower_bound, rtol=1e-9)
        np.testing.assert_allclose(float(trace.lower), removal.lower_bound[subset][0], rtol=1e-12)


def _two_scales_problem():
    """``|x + 1| <= delta`` and ``|1e8 (x - 1)| <= delta``: infeasible, and the vertex duals of its feasibility LP are
    ``1`` and ``1e-8`` (``G^T y = 0`` with row coefficients 1 and 1e8), so the second measurement's real dual mass is
    far below ``dual_tol = 1e-6`` times the total."""
    from dualoutlier_jax.problems.fractional import make_problem

    A = np.array([[[1.0]], [[1e8]]])
    b = np.array([[1.0], [-1e8]])
    c, d = np.zeros((2, 1)), np.ones(2)
    return make_problem(A, b, c, d, delta=0.1, norm="linf", kind="test")


def test_certified_support_takes_the_smaller_levels_where_the_first_fails():
    """The traced support rule: at ``dual_tol`` the set lacks the tiny but real dual and fails its check; the
    next level (1e-9) holds both measurements and passes, with the program's optimum as its lower bound."""
    from dualoutlier_jax.algorithms.checks import certified_support
    from dualoutlier_jax.solvers.finish.compiled_lp import feasibility_vertex_finish

    problem = _two_scales_problem()
    active = np.ones(2, bool)
    vertex = jax.device_get(feasibility_vertex_finish(problem, active, jnp.zeros(1)))
    assert bool(vertex.ok) and float(vertex.value) > 0
    mass = vertex.row_dual.sum(axis=1)
    assert 1e-9 < mass[1] / mass.sum() < 1e-6
    zeros = np.zeros(2), np.zeros((2, 1))
    first_only = set_bound(problem, np.array([True, False]), vertex.row_dual, *zeros)
    assert not bool(first_only.valid)
    support, bound = jax.jit(certified_support, static_argnums=5)(problem, active, vertex.row_dual, *zeros, 1e-6)
    np.testing.assert_array_equal(np.asarray(support), [True, True])
    assert bool(bound.valid) and float(bound.lower) == pytest.approx(float(vertex.value), rel=1e-9)


def test_certified_support_keeps_the_first_level_when_it_passes():
    """Noise far below ``dual_tol`` on a measurement outside the support stays out of the set."""
    from dualoutlier_jax.algorithms.checks import certified_support
    from dualoutlier_jax.solvers.finish.compiled_lp import feasibility_vertex_finish

    scene = paper_homography_scene(0, num_points=40)
    problem = dj.homography_problem(scene.src, scene.dst, 5.0)
    active = np.asarray(problem.mask)
    vertex = jax.device_get(feasibility_vertex_finish(problem, active, jnp.zeros(problem.n)))
    mass = vertex.row_dual.sum(axis=1)
    outside = int(np.flatnonzero(mass == 0)[0])
    noisy = vertex.row_dual.copy()
    noisy[outside, 0] = 1e-13 * mass.sum()
    m, k = problem.b.shape
    support, bound = certified_support(problem, active, noisy, np.zeros(m), np.zeros((m, k)), 1e-6)
    np.testing.assert_array_equal(np.asarray(support), mass > 1e-6 * mass.sum())
    assert bool(bound.valid) and not bool(np.asarray(support)[outside])


@pytest.mark.parametrize("k, valid", [(0.5, True), (2.0, False)])
def test_depth_tolerance_is_one_rule_on_the_host_in_a_trace_and_in_the_readmission(k, valid):
    """A kept observation whose depth falls ``k`` times the tolerance ``rtol * max(1, max |lower|)`` below its lower
    bound (the bound raised to the depth at ``x`` plus that much, another bound set to fix the scale):
    ``certify_feasible``, the traced ``inlier_check`` and ``l1-readmit``'s consistency rule accept it at ``k = 0.5``
    and refuse it at ``k = 2``."""
    import dataclasses

    from dualoutlier_jax.algorithms.checks import inlier_check
    from dualoutlier_jax.problems.fractional import denominators
    from dualoutlier_jax.problems.known_rotation import known_rotation_problem, known_rotation_x
    from dualoutlier_jax.sfm.readmit import consistent
    from dualoutlier_jax.solvers.certificates import certify_feasible

    scene = dj.synthetic.known_rotation_scene(2, num_cameras=4, num_points=10, outlier_fraction=0.0, noise_px=0.1)
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 3.0)
    x = np.asarray(known_rotation_x(problem, scene.points, scene.cameras[:, :, 3]))
    den = np.asarray(denominators(problem, x))
    lower = np.asarray(problem.depth_lower).copy()
    lower[0] = -10.0 * max(1.0, den.max())  # the largest |lower| (and always met): the tolerance's scale, fixed
    rtol = 1e-6
    tolerance = rtol * abs(lower[0])
    lower[3] = den[3] + k * tolerance
    problem = dataclasses.replace(problem, depth_lower=jnp.asarray(lower))
    inliers = np.ones(problem.num_measurements, bool)
    assert certify_feasible(problem, inliers, x, rtol=rtol).valid is valid
    assert (
        bool(jax.jit(inlier_check, static_argnums=3)(problem, jnp.asarray(inliers), jnp.asarray(x), rtol)[0]) is valid
    )
    assert bool(consistent(problem, x, rtol)[3]) is valid and consistent(problem, x, rtol).sum() >= len(inliers) - 1
