"""Property tests (hypothesis, derandomised): generated problems of every kind, size, outlier share and noise.

Across the tests below about 1000 problems are generated (``max_examples`` per test, summed). With the exact
backend each run must finish without an uncaught exception and be

* certified: every inlier residual ``<= delta (1 + 1e-6)`` at the returned ``x`` and (Algorithm 1) every
  removed set certified infeasible, with at most ``n + 1`` measurements per removal (Lemma 1). The one
  documented exception is ``not_certified`` with the explanation that a kept measurement has a (near) zero
  denominator: a set consistent only with points mapped to infinity (README "Known limitations");
* consistent between the norms. The max-norm ball contains the Euclidean ball of the same radius, so for the
  same measurements and delta (i) every set that is feasible under the L2 residual is feasible under the
  max-norm one, checked on the SOCP's final inlier set both at the SOCP's own ``x`` and by an exact LP solve
  (``min s`` on that set has ``s* = 0``), and (ii) the optimal value of the feasibility program over all
  measurements is no larger for the LP than for the SOCP. (The greedy outputs of Algorithms 1 and 2 need not
  be nested, so containment of the two *final inlier sets* is not claimed.)

Hostile arrays (random shapes, dtypes, non-finite entries) must raise ValueError or give a valid problem.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dualoutlier_jax.algorithms import iterated_dual_host, l1_host
from dualoutlier_jax.problems.fractional import with_norm
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.problems.triangulation import triangulation_1d_problem, triangulation_problem
from dualoutlier_jax.solvers.certificates import certify_feasible
from dualoutlier_jax.status import RESULTS
from dualoutlier_jax.synthetic import paper_homography_scene, triangulation_scene

pytest.importorskip("cvxpy")
from dualoutlier_jax.reference import ExactBackend  # noqa: E402

EXACT = ExactBackend()
PROPERTY = settings(
    derandomize=True,
    deadline=None,
    database=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

seeds = st.integers(0, 2**20)
outlier_shares = st.sampled_from([0.0, 0.1, 0.25, 0.4])
noises = st.sampled_from([0.0, 0.5, 2.0])


def sizes(largest: int):
    """Problem sizes from a fixed ladder up to ``largest`` (the small ones, where edge cases live, all present).
    Every new size costs the host path a compile of its jnp rows and residuals (about 0.5 s here), so a ladder
    instead of every integer keeps the examples on the data, not on the compiler."""
    return st.sampled_from([v for v in (0, 1, 2, 3, 5, 8, 13, 20, 30) if v <= largest])


def homography(seed, num_points, share, noise, delta, norm="linf"):
    scene = paper_homography_scene(seed, num_points=num_points, outlier_fraction=share, noise_px=noise)
    return homography_problem(scene.src, scene.dst, delta, norm)


def triangulation(seed, num_cameras, share, noise, delta, norm="linf"):
    scene = triangulation_scene(seed, num_cameras=num_cameras, outlier_fraction=share, noise_px=noise)
    return triangulation_problem(scene.cameras, scene.points, delta, norm)


def triangulation_1d(seed, num_cameras, share, noise_deg, delta_deg, norm="linf"):
    """A 2D point at the origin seen from ``num_cameras`` centres below it, bearings with noise and gross errors."""
    rng = np.random.default_rng(seed)
    centers = np.c_[rng.uniform(-10, 10, num_cameras), rng.uniform(-12, -3, num_cameras)]
    bearings = np.degrees(np.arctan2(-centers[:, 1], -centers[:, 0]))
    bearings += noise_deg * rng.normal(size=num_cameras)
    outliers = rng.random(num_cameras) < share
    bearings[outliers] += rng.choice([-1, 1], outliers.sum()) * rng.uniform(10, 40, outliers.sum())
    return triangulation_1d_problem(centers, bearings, delta_deg, norm)


def build(kind, seed, size, share, noise, norm="linf"):
    if kind == "homography":
        return homography(seed, 9 + size, share, noise, 5.0, norm)
    if kind == "triangulation":
        return triangulation(seed, 4 + size, share, noise, 2.0, norm)
    return triangulation_1d(seed, 3 + size, share, noise, 2.0, norm)


def assert_certified(problem, result):
    """Certified, or the documented degenerate exception (a kept denominator at 0)."""
    mask = np.asarray(problem.mask, bool)
    assert not np.any(result.inliers & ~mask)
    if result.status == RESULTS.not_certified:
        assert "denominator" in result.message, result.message
        return
    assert result.status == RESULTS.certified, result.message
    check = certify_feasible(problem, result.inliers, result.x)
    assert check.valid and check.max_residual <= check.delta * (1 + 1e-6)


KINDS = st.sampled_from(["homography", "triangulation", "triangulation_1d"])


@settings(PROPERTY, max_examples=360)
@given(kind=KINDS, seed=seeds, size=sizes(30), share=outlier_shares, noise=noises)
def test_algorithm2_lp_is_certified(kind, seed, size, share, noise):
    problem = build(kind, seed, size, share, noise)
    result = l1_host(problem, EXACT)
    assert_certified(problem, result)
    assert result.n_removed + int(result.inliers.sum()) == int(np.sum(problem.mask))


@settings(PROPERTY, max_examples=330)
@given(kind=KINDS, seed=seeds, size=sizes(20), share=outlier_shares, noise=noises)
def test_algorithm1_lp_every_removal_certified(kind, seed, size, share, noise):
    problem = build(kind, seed, size, share, noise)
    result = iterated_dual_host(problem, EXACT)
    assert_certified(problem, result)
    for removed, certificate in zip(result.removed_per_iteration, result.certificates, strict=True):
        assert certificate.valid, certificate.message
        assert certificate.lower_bound > 0
        assert len(removed) <= problem.n + 1


@settings(PROPERTY, max_examples=120)
@given(kind=KINDS, seed=seeds, size=sizes(12), share=outlier_shares, noise=noises)
def test_socp_inliers_are_lp_feasible_and_lp_value_is_smaller(kind, seed, size, share, noise):
    socp = build(kind, seed, size, share, noise, norm="l2")
    lp = with_norm(socp, "linf")
    result = l1_host(socp, EXACT)
    assert_certified(socp, result)
    if result.certified and result.inliers.any():
        assert certify_feasible(lp, result.inliers, result.x).valid
        on_set = EXACT.solve(lp, "feasibility", active=result.inliers)
        assert on_set.value <= 1e-9 * float(lp.delta)
    value_lp = EXACT.solve(lp, "feasibility").value
    value_socp = EXACT.solve(socp, "feasibility").value
    assert value_lp <= value_socp + 1e-7 * (1.0 + abs(value_socp))


hostile_values = st.sampled_from([0.0, 1.0, -3.5, 1e308, np.nan, np.inf, -np.inf])


@settings(PROPERTY, max_examples=200)
@given(
    m=st.integers(0, 14),
    cols=st.integers(1, 4),
    dtype=st.sampled_from(["float64", "float32", "int64", "bool", "complex128", "object"]),
    poison=hostile_values,
    where=st.integers(0, 1000),
    delta=st.sampled_from([5.0, 0.0, -1.0, np.nan, 1e-300]),
    seed=seeds,
)
def test_hostile_arrays_raise_value_error_or_build(m, cols, dtype, poison, where, delta, seed):
    rng = np.random.default_rng(seed)
    src = 100 * rng.random((m, cols))
    dst = 100 * rng.random((m, cols))
    if src.size:
        src.reshape(-1)[where % src.size] = poison
    with np.errstate(over="ignore", invalid="ignore"):  # 1e308 -> inf in float32: the builder must reject it
        src = src.astype(dtype)
    try:
        problem = homography_problem(src, dst, delta)
    except ValueError as error:
        assert str(error)
        return
    assert dtype in ("float64", "float32", "int64") and cols == 2 and m >= 9
    assert np.all(np.isfinite(src)) and np.isfinite(delta) and delta > 0
    assert np.all(np.isfinite(np.asarray(problem.A)))
