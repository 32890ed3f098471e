"""Iterated L-infinity (Sim and Hartley) with bisection and with Gugat's method."""

import numpy as np
import pytest

from dualoutlier_jax.algorithms import iterated_linf
from dualoutlier_jax.problems.fractional import make_problem, residual_ratios, residuals
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.status import RESULTS
from dualoutlier_jax.synthetic import paper_homography_scene

pytest.importorskip("cvxpy")
from dualoutlier_jax.reference import ExactBackend  # noqa: E402


def random_problem(seed, m=40, n=3, outliers=4, norm="linf"):
    rng = np.random.default_rng(seed)
    x_true = rng.normal(size=n)
    A = rng.normal(size=(m, 2, n))
    c = 0.05 * rng.normal(size=(m, n))
    den = c @ x_true + 1.0
    b = -(A @ x_true) + 0.01 * rng.normal(size=(m, 2)) * den[:, None]
    b[:outliers] += rng.normal(size=(outliers, 2))
    return make_problem(A, b, c, np.ones(m), delta=0.02, norm=norm, kind="test")


def minmax_by_bisection(problem, active, tol=1e-10):
    """gamma* of the active set by an independent bisection on the exact feasibility program."""
    import equinox as eqx
    import jax.numpy as jnp

    lo, hi = 0.0, 10.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        level = eqx.tree_at(lambda p: p.delta, problem, jnp.asarray(mid))
        if ExactBackend().solve(level, "feasibility", active=active).value <= 1e-12:
            hi = mid
        else:
            lo = mid
    return hi


@pytest.mark.parametrize("norm", ["linf", "l2"])
@pytest.mark.parametrize("seed", range(3))
def test_bisection_and_gugat_agree(norm, seed):
    problem = random_problem(seed, norm=norm)
    bis = iterated_linf(problem, "exact", inner="bisection")
    gug = iterated_linf(problem, "exact", inner="gugat")
    for result in (bis, gug):
        assert result.status == RESULTS.certified, result.message
        assert all(c.valid for c in result.certificates)
        assert all(len(r) <= problem.n + 1 for r in result.removed_per_iteration)
        assert result.max_inlier_residual <= result.delta * (1 + 1e-6)
    assert [sorted(r) for r in bis.removed_per_iteration] == [sorted(r) for r in gug.removed_per_iteration]
    assert gug.n_solves < bis.n_solves


def test_support_set_attains_the_minmax():
    problem = random_problem(7)
    result = iterated_linf(problem, "exact", inner="gugat")
    active = np.asarray(problem.mask).copy()
    for removed in result.removed_per_iteration:
        gamma_all = minmax_by_bisection(problem, active)
        support = np.zeros_like(active)
        support[removed] = True
        # The support alone has the same min-max residual as the whole active set.
        assert minmax_by_bisection(problem, support) == pytest.approx(gamma_all, rel=1e-6)
        assert gamma_all > float(problem.delta)
        active &= ~support
    assert minmax_by_bisection(problem, active) <= float(problem.delta) * (1 + 1e-6)
    ratios = np.asarray(residual_ratios(problem, result.x))[active]
    assert ratios.max() <= float(problem.delta) * (1 + 1e-6)


def test_homography_linf_baselines():
    scene = paper_homography_scene(0, num_points=100)
    problem = homography_problem(scene.src, scene.dst, 5.0)
    for inner in ("bisection", "gugat"):
        result = iterated_linf(problem, "exact", inner=inner)
        assert result.status == RESULTS.certified, result.message
        assert np.mean(~result.inliers[scene.is_outlier]) >= 0.9
    with pytest.raises(ValueError, match="inner"):
        iterated_linf(problem, "exact", inner="newton")


def test_gugat_needs_slack_lower():
    class NoSlackLower:
        name = "plain"

        def solve(self, problem, program, *, active=None, weights=None, warm_start=None):
            return ExactBackend().solve(problem, program, active=active, weights=weights)

    problem = random_problem(0)
    with pytest.raises(ValueError, match="slack_lower"):
        iterated_linf(problem, NoSlackLower(), inner="gugat")
    assert iterated_linf(problem, NoSlackLower(), inner="bisection").certified


def test_gugat_stopped_above_gamma_star_falls_back_to_bisection():
    """A known-rotation sequence with observations rounded to 10 digits: Gugat's last step cannot lower
    lambda within the solver's accuracy and stops above gamma*, so the level just below its answer is
    feasible and has no dual. Before the bisection fallback this failed with "no positive dual"; now both
    inner methods remove the same certified sets."""
    from dualoutlier_jax.problems.known_rotation import known_rotation_problem
    from dualoutlier_jax.synthetic import known_rotation_scene

    scene = known_rotation_scene(4, num_cameras=5, num_points=30, outlier_fraction=0.08, noise_px=0.3)
    uv = np.array([[float(f"{v:.10g}") for v in row] for row in scene.uv])
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, uv, 3.0)
    gugat = iterated_linf(problem, ExactBackend(), inner="gugat")
    bisection = iterated_linf(problem, ExactBackend(), inner="bisection")
    assert gugat.status == RESULTS.certified, gugat.message
    assert all(c.valid for c in gugat.certificates)
    np.testing.assert_array_equal(gugat.inliers, bisection.inliers)


def test_scaled_rows_scale_the_depth_rows_with_their_measurement():
    """Gugat's row scaling keeps every constraint's meaning: each row of measurement i, its depth rows
    included, is the original row times ``scale[i]`` (the depth bounds scale with the denominator)."""
    from dualoutlier_jax.algorithms.linf import _scaled_rows
    from dualoutlier_jax.problems.known_rotation import known_rotation_problem
    from dualoutlier_jax.problems.rows import explicit_program
    from dualoutlier_jax.synthetic import known_rotation_scene

    scene = known_rotation_scene(2, num_cameras=4, num_points=20, outlier_fraction=0.1, noise_px=0.3)
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 3.0)
    assert problem.has_depth
    scale = np.random.default_rng(0).uniform(0.01, 100.0, problem.num_measurements)
    original, scaled = explicit_program(problem), explicit_program(_scaled_rows(problem, scale))
    x = np.random.default_rng(1).normal(size=problem.n)
    np.testing.assert_array_equal(original.row_owner, scaled.row_owner)
    np.testing.assert_allclose(
        scaled.G @ x - scaled.g, scale[original.row_owner] * (original.G @ x - original.g), rtol=1e-12, atol=1e-12
    )


@pytest.mark.parametrize("backend", ["exact", "ipm"])
def test_gugat_matches_bisection_on_structure_and_motion(backend):
    """Known-rotation problems have depth rows and homogeneous residual rows; both inner methods certify every
    step on them, with either backend. With exact vertex duals they remove the same sets up to measurements on the
    boundary (a tie the vertex decides, which differs with the machine's rounding); interior-point duals
    name the first step's support alike (later ones may differ by the measurements near the dual threshold)."""
    from dualoutlier_jax.problems.known_rotation import known_rotation_problem
    from dualoutlier_jax.synthetic import known_rotation_scene

    scene = known_rotation_scene(5, num_cameras=5, num_points=40, outlier_fraction=0.1, noise_px=0.3)
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 3.0)
    bisection = iterated_linf(problem, backend, inner="bisection")
    gugat = iterated_linf(problem, backend, inner="gugat")
    for result in (bisection, gugat):
        assert result.status == RESULTS.certified, result.message
        assert all(c.valid for c in result.certificates)
        assert result.max_inlier_residual <= result.delta * (1 + 1e-6)
    if backend == "exact":
        # The same sets, up to ties: a measurement kept by one method and removed by the other must sit on the
        # boundary (residual delta, to rounding) at the x that keeps it, where the vertex the solver picks decides.
        differ = np.flatnonzero(gugat.inliers != bisection.inliers)
        assert differ.size <= 2, differ
        for i in differ:
            keeper = gugat if gugat.inliers[i] else bisection
            assert np.asarray(residuals(problem, keeper.x))[i] >= problem.delta * (1 - 1e-9)
    np.testing.assert_array_equal(gugat.removed_per_iteration[0], bisection.removed_per_iteration[0])
    assert gugat.n_solves < bisection.n_solves


def test_certified_at_delta_certifies_an_infeasible_set_and_keeps_the_old_certificate_otherwise():
    """The fallback certificate: the program at delta on the set alone proves a set with an outlier infeasible
    (the whole set, at delta); for a consistent set it proves nothing and the earlier certificate is kept."""
    from dualoutlier_jax.algorithms.linf import _certified_at_delta

    problem = random_problem(3)
    exact = ExactBackend()

    def resolve(support, level_problem):
        return exact.solve(level_problem, "feasibility", active=support)

    first_step = iterated_linf(problem, "exact").removed_per_iteration[0]
    support = np.zeros(problem.num_measurements, bool)
    support[first_step] = True
    certificate = _certified_at_delta(problem, support, None, resolve)
    assert certificate is not None and certificate.valid
    np.testing.assert_array_equal(np.sort(certificate.measurements), np.sort(first_step))
    consistent = np.zeros(problem.num_measurements, bool)
    consistent[10:15] = True  # inliers only (the planted outliers are the first four)
    assert exact.solve(problem, "feasibility", active=consistent).value <= 1e-9
    assert _certified_at_delta(problem, consistent, "earlier", resolve) == "earlier"
