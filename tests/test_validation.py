"""Hostile input at the public boundary, solver failures that must not be silent, and inputs never modified.

Cases already tested elsewhere (not repeated here): non-finite ``src`` / ``cameras`` / ``bearings_deg`` /
``uv``, mis-shaped ``src``, different lengths, fewer than ``n + 1`` (masked-in) correspondences, collinear
``src``, coincident ``dst``, ``delta < 0`` for homographies and triangulation, bad ``norm`` and ``mask``
shape (``tests/test_problems.py::test_homography_bad_input``, ``test_triangulation_bad_input``,
``test_triangulation_1d_residuals_are_angles``, ``test_known_rotation_bad_input``); singular 3x3 camera
blocks (``test_triangulation_bad_input``, ``test_known_rotation_bad_input``); ``delta = 0`` and non-finite
``b`` in ``make_problem`` (``tests/test_core_algorithms.py::test_bad_input_errors``); the iteration-limit
status of raw PDHG (``tests/test_pdhg.py::test_iteration_limit_status_without_finish``).

Documented outcomes (no error) for configurations that are not ill-posed:

* duplicated correspondences are separate measurements with identical rows: Algorithm 2 keeps or removes
  every copy together, and the result is certified;
* coincident source points with different destinations (not all coincident) are fine: at most one of them can
  be an inlier when their destinations are more than ``2 delta`` apart, and the certified result says so;
* a camera centre at the point (depth 0): the programs require ``c_i^T x + d_i >= 0`` and the certificate a
  strictly positive depth, so the run is certified with positive inlier depths, or ``not_certified`` with a
  message naming the denominator;
* a mask (``with_mask``) or an ``active`` set that leaves fewer than ``n + 1`` measurements of an already
  built problem: such a set is generically consistent and comes back certified (the builders, which fix the
  normalisation, refuse it instead).
"""

import copy

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from dualoutlier_jax.algorithms import iterated_dual_host, iterated_linf, l1_host
from dualoutlier_jax.problems.fractional import make_problem, stack_problems, with_dtype, with_mask
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.problems.known_rotation import known_rotation_problem
from dualoutlier_jax.problems.triangulation import triangulation_1d_problem, triangulation_problem
from dualoutlier_jax.solvers.backend import PDHGBackend
from dualoutlier_jax.solvers.pdhg import pdhg_core
from dualoutlier_jax.status import RESULTS
from dualoutlier_jax.synthetic import known_rotation_scene, paper_homography_scene, triangulation_scene

pytest.importorskip("cvxpy")
from dualoutlier_jax.reference import ExactBackend  # noqa: E402

EXACT = ExactBackend()


@pytest.fixture(scope="module")
def scene():
    return paper_homography_scene(0, num_points=40)


def small_triangulation():
    return triangulation_scene(1, num_cameras=10, outlier_fraction=0.2)


# --- dtypes -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (lambda a: a.astype(complex) + 1j, r"src must hold real numbers, got a complex array"),
        (lambda a: a > 50, r"src must hold real numbers, got a boolean array"),
        (lambda a: a.astype(object), r"src must hold real numbers, got a object array"),
        (lambda a: a.astype(str), r"src must hold real numbers, got a string array"),
        (lambda a: [list(r) for r in a[:-1]] + [[1.0]], r"src must be an array of real numbers"),
    ],
    ids=["complex", "bool", "object", "string", "ragged"],
)
def test_homography_rejects_non_real_dtypes(scene, value, message):
    with pytest.raises(ValueError, match=message):
        homography_problem(value(scene.src), scene.dst, 5.0)


def test_make_problem_rejects_complex_and_mis_sized_blocks():
    A = np.ones((5, 2, 3))
    with pytest.raises(ValueError, match="A must hold real numbers, got a complex array"):
        make_problem(A + 0j, np.zeros((5, 2)), np.zeros((5, 3)), np.ones(5), delta=1.0, norm="linf", kind="t")
    with pytest.raises(ValueError, match=r"c must hold 15 entries for A of shape \(5, 2, 3\)"):
        make_problem(A, np.zeros((5, 2)), np.zeros((5, 2)), np.ones(5), delta=1.0, norm="linf", kind="t")
    with pytest.raises(ValueError, match=r"mask must be boolean \(or 0/1 integers\); entry 1 is 0.5"):
        make_problem(A, np.zeros((5, 2)), np.zeros((5, 3)), np.ones(5), delta=1.0, norm="linf", kind="t",
                     mask=[1.0, 0.5, 1.0, 1.0, 1.0])  # fmt: skip


def test_homography_mask_must_be_boolean(scene):
    mask = np.ones(len(scene.src))
    mask[3] = 0.5
    with pytest.raises(ValueError, match=r"mask must be boolean \(or 0/1 integers\); entry 3"):
        homography_problem(scene.src, scene.dst, 5.0, mask=mask)
    as_ints = homography_problem(scene.src, scene.dst, 5.0, mask=np.r_[0, np.ones(len(scene.src) - 1, int)])
    assert not bool(as_ints.mask[0]) and bool(np.all(as_ints.mask[1:]))


def test_triangulation_rejects_wrong_shapes_and_non_finite_points():
    sc = small_triangulation()
    with pytest.raises(ValueError, match=r"cameras must have shape \(m, 3, 4\), got \(10, 3, 3\)"):
        triangulation_problem(sc.cameras[:, :, :3], sc.points, 2.0)
    points = sc.points.copy()
    points[6, 0] = np.inf
    with pytest.raises(ValueError, match=r"points has a non-finite entry at index \(6, 0\)"):
        triangulation_problem(sc.cameras, points, 2.0)


def test_known_rotation_rejects_non_finite_cameras():
    sc = known_rotation_scene(0, num_cameras=4, num_points=10)
    cameras = sc.cameras.copy()
    cameras[2, 1, 0] = np.nan
    with pytest.raises(ValueError, match=r"cameras has a non-finite entry at index \(2, 1, 0\)"):
        known_rotation_problem(cameras, sc.cam_idx, sc.point_idx, sc.uv, 5.0)
    with pytest.raises(ValueError, match="cam_idx must hold integers, got dtype bool"):
        known_rotation_problem(sc.cameras, sc.cam_idx > 0, sc.point_idx, sc.uv, 5.0)


# --- thresholds -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [0.0, -2.0, np.nan, np.inf, True, 1 + 0j, "five"])
def test_non_positive_or_non_real_thresholds(bad):
    sc = known_rotation_scene(0, num_cameras=4, num_points=10)
    with pytest.raises(ValueError, match="delta_px must be a positive finite number"):
        known_rotation_problem(sc.cameras, sc.cam_idx, sc.point_idx, sc.uv, bad)
    with pytest.raises(ValueError, match="delta_deg must be a positive finite number"):
        triangulation_1d_problem(np.c_[np.arange(4.0), np.zeros(4)], np.full(4, 90.0), bad)


# --- degenerate configurations ----------------------------------------------------------------------------


def test_collinear_destination_and_collinear_masked_in_points(scene):
    line = np.c_[np.arange(12.0), 3.0 * np.arange(12.0) - 1.0]
    with pytest.raises(ValueError, match="dst: all points are collinear"):
        homography_problem(scene.src[:12], line, 5.0)
    src = scene.src[:12].copy()
    src[:10] = line[:10]  # the two off-line points are masked out
    with pytest.raises(ValueError, match="src: all points are collinear"):
        homography_problem(src, scene.dst[:12], 5.0, mask=np.r_[np.ones(10, bool), np.zeros(2, bool)])


def test_all_source_points_coincide(scene):
    with pytest.raises(ValueError, match="src: all points coincide"):
        homography_problem(np.tile(scene.src[:1], (12, 1)), scene.dst[:12], 5.0)


def test_duplicated_correspondences_share_one_certified_decision(scene):
    src = np.concatenate([scene.src, scene.src[:10]])
    dst = np.concatenate([scene.dst, scene.dst[:10]])
    problem = homography_problem(src, dst, 5.0)
    m = len(scene.src)
    res2 = l1_host(problem, EXACT)
    assert res2.certified
    np.testing.assert_array_equal(res2.inliers[:10], res2.inliers[m:])
    res1 = iterated_dual_host(problem, EXACT)
    assert res1.certified and all(c.valid for c in res1.certificates)


def test_coincident_sources_with_distant_destinations(scene):
    src, dst = scene.src.copy(), scene.dst.copy()
    src[1] = src[0]
    dst[1] = dst[0] + np.array([40.0, 0.0])  # both cannot be within 5 px of H src[0]
    for result in (
        l1_host(homography_problem(src, dst, 5.0), EXACT),
        iterated_dual_host(homography_problem(src, dst, 5.0), EXACT),
    ):
        assert result.certified
        assert not (result.inliers[0] and result.inliers[1])


def test_camera_centre_at_the_point_is_never_certified_with_zero_depth():
    sc = small_triangulation()
    cameras = sc.cameras.copy()
    # Camera 0 moved so that its centre is the true point: P = K R [I | -C] with C = X_true.
    M = cameras[0, :, :3]
    cameras[0, :, 3] = -M @ sc.X_true
    problem = triangulation_problem(cameras, sc.points, 2.0)
    for result in (l1_host(problem, EXACT), iterated_dual_host(problem, EXACT)):
        if result.certified:
            assert result.feasibility.min_denominator > 0
            assert np.all(np.isfinite(result.max_inlier_residual))
        else:
            assert result.status == RESULTS.not_certified
            assert "denominator" in result.message or "exceeds delta" in result.message


def test_mask_below_n_plus_one_on_a_built_problem_is_certified(scene):
    problem = homography_problem(scene.src, scene.dst, 5.0)
    keep = np.zeros(problem.num_measurements, bool)
    keep[[0, 3, 5, 9, 12]] = True  # 5 < n + 1 = 9 measurements
    for result in (l1_host(with_mask(problem, keep), EXACT), iterated_dual_host(with_mask(problem, keep), EXACT)):
        assert result.certified
        assert not np.any(result.inliers[~keep])


# --- backend arguments ------------------------------------------------------------------------------------


def test_pdhg_backend_rejects_bad_arguments(scene):
    problem = homography_problem(scene.src, scene.dst, 5.0)
    m = problem.num_measurements
    backend = PDHGBackend()
    with pytest.raises(ValueError, match=rf"active must have shape \({m},\), got \(3,\)"):
        backend.solve(problem, "l1", active=np.ones(3, bool))
    weights = np.ones(m)
    weights[7] = -1.0
    with pytest.raises(ValueError, match=r"weights\[7\] = -1.0 must be finite and nonnegative"):
        backend.solve(problem, "l1", weights=weights)
    weights[7] = np.nan
    with pytest.raises(ValueError, match=r"weights\[7\] = nan"):
        backend.solve(problem, "l1", weights=weights)
    with pytest.raises(ValueError, match="active must be boolean"):
        backend.solve(problem, "l1", active=np.full(m, 0.5))
    with pytest.raises(ValueError, match="no active measurements"):
        backend.solve(problem, "l1", active=np.zeros(m, bool))
    with pytest.raises(ValueError, match="dtype must be None, float32 or float64"):
        PDHGBackend(dtype=jnp.int32)
    with pytest.raises(ValueError, match="tol must be a finite number"):
        PDHGBackend(tol=float("nan"))
    batch = stack_problems([problem, problem])
    with pytest.raises(ValueError, match=r"active must have shape \(B, m\) = \(2, m\)"):
        backend.solve_batch(batch, "l1", active=np.ones(m, bool))


def test_with_dtype_overflow_names_the_field(scene):
    problem = homography_problem(scene.src, scene.dst, 5.0)
    huge = eqx.tree_at(lambda p: p.b, problem, problem.b.at[4, 0].set(1e300))
    with pytest.raises(ValueError, match="with_dtype: b has an entry outside the range of float32"):
        with_dtype(huge, jnp.float32)
    with pytest.raises(ValueError, match="dtype must be float32 or float64"):
        with_dtype(problem, jnp.float16)


# --- failures are reported, never silent ------------------------------------------------------------------


def poisoned(problem):
    """A problem whose coefficients hold a NaN (bypassing the builders' checks): the PDHG loop must stop."""
    return eqx.tree_at(lambda p: p.A, problem, problem.A.at[3, 0, 0].set(jnp.nan))


def test_nan_inside_the_pdhg_loop_stops_with_numerical_error(scene):
    problem = poisoned(homography_problem(scene.src, scene.dst, 5.0))
    m = problem.num_measurements
    out = pdhg_core(problem, jnp.ones(m, bool), jnp.ones(m), jnp.zeros(8), jnp.zeros((m, 4)), 1e-8, 20000, program="l1")
    assert out.status == RESULTS.numerical_error
    assert int(out.iterations) == 64  # stopped at the first check, not at the cap
    solution = PDHGBackend().solve(problem, "l1")
    assert solution.status == RESULTS.numerical_error
    result = l1_host(problem, PDHGBackend())
    assert result.status == RESULTS.solver_failed
    assert "numerical_error" in result.message and not result.inliers.any()


def test_float32_overflow_is_rerun_in_float64():
    """Coefficients near 1e20 overflow float32 products (1e40 > 3.4e38): the float32 core stops on a non-finite
    iterate and the backend reruns it in float64, saying so."""
    rng = np.random.default_rng(0)
    m, n = 30, 3
    x_true = rng.normal(size=n)
    A = 1e20 * rng.normal(size=(m, 2, n))
    b = -(A @ x_true)
    problem = make_problem(A, b, np.zeros((m, n)), np.ones(m), delta=1e18, norm="linf", kind="t")
    f32 = PDHGBackend(dtype=jnp.float32, finish=False, max_iterations=256).solve(problem, "l1")
    f64 = PDHGBackend(finish=False, max_iterations=256).solve(problem, "l1")
    assert "rerun in float64" in f32.message
    np.testing.assert_array_equal(f32.x, f64.x)


def test_iteration_limit_reaches_the_algorithms(scene):
    problem = homography_problem(scene.src, scene.dst, 5.0)
    backend = PDHGBackend(finish=False, max_iterations=64, tol=1e-12)
    result = l1_host(problem, backend)
    assert result.status == RESULTS.solver_failed
    assert "iteration_limit" in result.message
    first = iterated_dual_host(problem, backend)
    assert first.status == RESULTS.solver_failed and "iteration_limit" in first.message


class ShiftedX:
    """A backend whose solutions are moved away from the optimum: the certificates must catch it."""

    name = "shifted"

    def solve(self, problem, program, *, active=None, weights=None, warm_start=None):
        solution = EXACT.solve(problem, program, active=active, weights=weights)
        return solution._replace(x=solution.x + 0.5)


class PermutedDuals:
    """A backend whose feasibility duals are moved to other measurements: the removed sets are then (almost
    surely) consistent, and their infeasibility certificates must fail."""

    name = "permuted"

    def solve(self, problem, program, *, active=None, weights=None, warm_start=None):
        solution = EXACT.solve(problem, program, active=active, weights=weights)
        order = np.random.default_rng(0).permutation(solution.row_dual.shape[0])
        return solution._replace(row_dual=solution.row_dual[order])


def test_failed_certificates_are_reported(scene):
    problem = homography_problem(scene.src, scene.dst, 5.0)
    result = l1_host(problem, ShiftedX())
    assert result.status == RESULTS.not_certified
    assert "exceeds delta" in result.message
    result = iterated_dual_host(problem, PermutedDuals(), max_iterations=3)
    assert result.status != RESULTS.certified and result.message
    assert result.certificates and not any(c.valid for c in result.certificates)


# --- the caller's arrays are never modified ---------------------------------------------------------------


def frozen(*arrays):
    return [np.array(a, copy=True) for a in arrays]


def assert_unchanged(arrays, copies):
    for a, c in zip(arrays, copies, strict=True):
        np.testing.assert_array_equal(a, c)


def test_inputs_are_not_modified(scene):
    src, dst = scene.src.copy(), scene.dst.copy()
    mask = np.ones(len(src), bool)
    before = frozen(src, dst, mask)
    problem = homography_problem(src, dst, 5.0, mask=mask)
    assert_unchanged((src, dst, mask), before)

    m = problem.num_measurements
    active = np.ones(m, bool)
    active[:3] = False
    weights = np.linspace(0.5, 2.0, m)
    snapshot = copy.deepcopy(jnp.asarray(problem.A))
    for backend in (EXACT, PDHGBackend(), PDHGBackend(dtype=jnp.float32)):
        args = frozen(active, weights)
        warm = backend.solve(problem, "l1", active=active, weights=weights)
        warm_copy = frozen(warm.x, warm.row_dual)
        backend.solve(problem, "feasibility", active=active, warm_start=warm)
        assert_unchanged((active, weights), args)
        assert_unchanged((warm.x, warm.row_dual), warm_copy)
    batch = stack_problems([problem, problem])
    actives, weights2 = np.stack([active, active]), np.stack([weights, weights])
    args = frozen(actives, weights2)
    PDHGBackend().solve_batch(batch, "l1", active=actives, weights=weights2)
    assert_unchanged((actives, weights2), args)

    for run in (
        lambda: l1_host(problem, EXACT, weights=weights),
        lambda: iterated_dual_host(problem, EXACT),
        lambda: iterated_linf(problem, EXACT, inner="gugat"),
    ):
        args = frozen(weights)
        run()
        assert_unchanged((weights,), args)
    np.testing.assert_array_equal(np.asarray(problem.A), np.asarray(snapshot))

    sc = small_triangulation()
    cameras, points = sc.cameras.copy(), sc.points.copy()
    before = frozen(cameras, points)
    l1_host(triangulation_problem(cameras, points, 2.0), EXACT)
    assert_unchanged((cameras, points), before)

    kr = known_rotation_scene(0, num_cameras=4, num_points=10)
    arrays = (kr.cameras.copy(), kr.cam_idx.copy(), kr.point_idx.copy(), kr.uv.copy())
    before = frozen(*arrays)
    known_rotation_problem(*arrays, 5.0)
    assert_unchanged(arrays, before)
