"""``l1-readmit``'s pair seeds and least-squares criterion, and what they rest on: the observations read back from a
known-rotation problem, the bundle adjustment with weights and with the rotations held. Each stage against an
independent computation (scipy's least squares, brute force over a track's pairs, the builder's own inputs)."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.optimize

from dualoutlier_jax import synthetic
from dualoutlier_jax.problems.known_rotation import (
    decode_known_rotation,
    known_rotation_observations,
    known_rotation_problem,
    known_rotation_x,
)
from dualoutlier_jax.refine import refine_structure_and_motion
from dualoutlier_jax.sfm import ReadmitSettings, l1_readmit
from dualoutlier_jax.sfm import readmit as R
from dualoutlier_jax.sfm import track_fits as F
from dualoutlier_jax.sfm.tracks import track_batch
from dualoutlier_jax.status import RESULTS


@pytest.fixture(scope="module")
def sequence():
    """A 12-camera sequence (uncalibrated P of arbitrary scale and sign), 10% uniform outliers."""
    scene = synthetic.sequence_scene(3, num_cameras=8, num_points=300)
    scene, planted = synthetic.plant_uniform_outliers(scene, 0.10, 4)
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 5.0)
    return scene, planted, problem


def _rates(inliers, planted):
    inliers = np.asarray(inliers, bool)
    return float((~inliers[planted]).mean()), float((~inliers[~planted]).mean())


def test_observations_read_back_from_the_rows(sequence):
    scene, _, problem = sequence
    Q, cam_idx, point_idx, uv = known_rotation_observations(problem)
    np.testing.assert_array_equal(Q, scene.cameras[:, :, :3])
    np.testing.assert_array_equal(cam_idx, scene.cam_idx)
    np.testing.assert_array_equal(point_idx, scene.point_idx)
    np.testing.assert_allclose(uv, scene.uv, rtol=0, atol=1e-9)


def _tiny_scene():
    scene = synthetic.sequence_scene(8, num_cameras=4, num_points=12, track_length=(3, 4), noise_px=1.0)
    rng = np.random.default_rng(1)
    points = scene.points + 0.02 * rng.normal(size=scene.points.shape)
    M = scene.cameras[:, :, :3]
    translations = scene.cameras[:, :, 3] + 0.02 * np.linalg.norm(M, axis=2) * rng.normal(size=(len(M), 3))
    return scene, points, translations


def _reprojection(scene, points, translations):
    h = np.einsum("nij,nj->ni", scene.cameras[scene.cam_idx, :, :3], points[scene.point_idx])
    h = h + translations[scene.cam_idx]
    return (h[:, :2] / h[:, 2:] - scene.uv).reshape(-1)


def test_fixed_rotations_bundle_adjustment_is_the_least_squares_optimum():
    """With ``fix_rotations=True`` the rotation blocks stay exactly as given, and the RMS is scipy's least-squares
    optimum over the points and the translations (camera 0's fixed, the scale fixed by the BA's own gauge column)."""
    scene, points, translations = _tiny_scene()
    cameras = np.concatenate([scene.cameras[:, :, :3], translations[:, :, None]], axis=2)
    fit = refine_structure_and_motion(
        cameras, scene.cam_idx, scene.point_idx, scene.uv, points, fix_rotations=True, max_steps=200
    )
    np.testing.assert_allclose(fit.cameras[:, :, :3], scene.cameras[:, :, :3], rtol=1e-12)
    assert fit.converged
    C, P = len(cameras), len(points)

    def unpack(z):
        t = np.concatenate([translations[:1], z[: 3 * (C - 1)].reshape(C - 1, 3)])
        return z[3 * (C - 1) :].reshape(P, 3), t

    z0 = np.concatenate([translations[1:].reshape(-1), points.reshape(-1)])
    ref = scipy.optimize.least_squares(lambda z: _reprojection(scene, *unpack(z)), z0, xtol=1e-14, ftol=1e-14)
    rms_ref = float(np.sqrt(np.mean(ref.fun.reshape(-1, 2) ** 2 * 2)))  # per observation, as the BA reports
    assert fit.rms_after == pytest.approx(rms_ref, rel=1e-6)
    free = refine_structure_and_motion(cameras, scene.cam_idx, scene.point_idx, scene.uv, points, max_steps=200)
    assert free.rms_after < fit.rms_after  # the rotations were held: freeing them fits better


def test_bundle_adjustment_weights_are_scipys_weighted_least_squares():
    """``weights`` multiply each observation's squared residual: the fit is scipy's optimum of the residuals times
    ``sqrt(weights)`` (rotations held, as step 5 runs it)."""
    scene, points, translations = _tiny_scene()
    cameras = np.concatenate([scene.cameras[:, :, :3], translations[:, :, None]], axis=2)
    weights = np.random.default_rng(2).uniform(0.05, 1.0, len(scene.uv))
    fit = refine_structure_and_motion(
        cameras, scene.cam_idx, scene.point_idx, scene.uv, points, fix_rotations=True, weights=weights, max_steps=200
    )
    C, P = len(cameras), len(points)

    def unpack(z):
        t = np.concatenate([translations[:1], z[: 3 * (C - 1)].reshape(C - 1, 3)])
        return z[3 * (C - 1) :].reshape(P, 3), t

    root = np.repeat(np.sqrt(weights), 2)
    z0 = np.concatenate([translations[1:].reshape(-1), points.reshape(-1)])
    ref = scipy.optimize.least_squares(lambda z: root * _reprojection(scene, *unpack(z)), z0, xtol=1e-14, ftol=1e-14)
    assert fit.rms_after == pytest.approx(float(np.sqrt(np.sum(ref.fun**2) / len(scene.uv))), rel=1e-6)
    with pytest.raises(ValueError, match="weights"):
        refine_structure_and_motion(cameras, scene.cam_idx, scene.point_idx, scene.uv, points, weights=-weights)


def test_bundle_adjustment_weights_equal_the_sliced_observations():
    """Observations outside ``inliers`` stay in the program with weight 0: the same fit as the inliers alone, even
    when an excluded one projects behind its camera (its rows are not finite)."""
    scene, points, translations = _tiny_scene()
    cameras = np.concatenate([scene.cameras[:, :, :3], translations[:, :, None]], axis=2)
    keep = np.ones(len(scene.uv), bool)
    keep[[1, 5, 9]] = False
    uv = scene.uv.copy()
    sliced = refine_structure_and_motion(
        cameras, scene.cam_idx[keep], scene.point_idx[keep], uv[keep], points, max_steps=100
    )
    weighted = refine_structure_and_motion(cameras, scene.cam_idx, scene.point_idx, uv, points, keep, max_steps=100)
    np.testing.assert_allclose(weighted.cameras, sliced.cameras, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(weighted.points, sliced.points, rtol=1e-8, atol=1e-10)
    assert weighted.rms_after == pytest.approx(sliced.rms_after, rel=1e-9)
    assert weighted.num_residuals == int(keep.sum())
    far = points.copy()  # a point at the centre of a camera that sees it (0 / 0 there), all its observations out
    camera = cameras[scene.cam_idx[5]]
    far[scene.point_idx[5]] = -np.linalg.solve(camera[:, :3], camera[:, 3])
    behind = keep & (scene.point_idx != scene.point_idx[5])
    result = refine_structure_and_motion(cameras, scene.cam_idx, scene.point_idx, uv, far, behind, max_steps=20)
    assert np.all(np.isfinite(result.cameras)) and np.isfinite(result.rms_after)


def test_pair_slots_enumerate_or_sample_pairs():
    length = np.array([2, 3, 5])
    slots = F._pair_slots(length, 5, 64)
    for b, L in enumerate(length):
        pairs = {tuple(p) for p in slots[b]}
        assert pairs == {(i, j) for i in range(L) for j in range(i + 1, L)}
    sampled = F._pair_slots(np.array([30, 40]), 40, 16)
    assert sampled.shape == (2, 16, 2)
    assert np.all(sampled[..., 0] != sampled[..., 1])
    assert np.all(sampled < np.array([30, 40])[:, None, None])


def test_track_consistent_is_consistent_at_the_points_put_into_x(sequence):
    """Each track slot passes ``track_consistent`` at ``X`` exactly when its observation passes ``consistent`` on the
    whole problem at ``x`` with the tracks' points replaced by ``X`` (the translations held)."""
    _, _, problem = sequence
    point_idx = np.asarray(problem.cols)[:, 0] // 3
    x = np.asarray(l1_readmit(problem, "ipm", ReadmitSettings(pairs=0, refits=0, criterion="max-residual")).x)
    todo = np.arange(0, np.bincount(point_idx).size, 3)
    tracks = track_batch(problem, x, point_idx, todo)
    rng = np.random.default_rng(0)
    X = x[R._point_columns(todo)].reshape(-1, 3) + 0.02 * rng.normal(size=(todo.size, 3))
    moved = x.copy()
    moved[R._point_columns(todo)] = X.reshape(-1)
    expected = R.consistent(problem, moved)[np.maximum(tracks.obs, 0)] & tracks.mask
    got = R.track_consistent(problem, tracks, X, 1e-6)
    np.testing.assert_array_equal(got, expected)
    assert 0 < got.sum() < tracks.mask.sum()  # both outcomes occur


def test_pair_seeds_find_the_largest_consistent_pair_fit(sequence):
    """On every track with an inconsistent observation, the seed keeps at least as many observations consistent as the
    best of its pairs, found here by brute force over the pairs (each fitted alone, then to its consistent set)."""
    _, _, problem = sequence
    first = l1_readmit(problem, "ipm", ReadmitSettings(pairs=0, refits=0, criterion="max-residual"))
    point_idx = np.asarray(problem.cols)[:, 0] // 3
    x = np.asarray(first.x)
    length = np.bincount(point_idx)
    count = np.bincount(point_idx, weights=R.consistent(problem, x).astype(float), minlength=length.size)
    todo = np.flatnonzero((count < length) & (length >= 3))
    assert todo.size > 5
    tracks = track_batch(problem, x, point_idx, todo)
    X0 = x[R._point_columns(todo)].reshape(-1, 3)
    seeds = R._pair_seeds(problem, tracks, X0, ReadmitSettings())
    got = R.track_consistent(problem, tracks, seeds, 1e-6).sum(axis=1)
    settings = ReadmitSettings()
    for b in range(min(todo.size, 40)):
        L = int(tracks.mask[b].sum())
        best = int(R.track_consistent(problem, tracks, X0, 1e-6)[b].sum())
        for i in range(L):
            for j in range(i + 1, L):
                keep = np.zeros(tracks.mask.shape, bool)
                keep[b, [i, j]] = True
                X = F._refit(tracks, X0, keep, settings.irls_steps)
                X = F._refit(tracks, X, R.track_consistent(problem, tracks, X, 1e-6), settings.irls_steps)
                best = max(best, int(R.track_consistent(problem, tracks, X, 1e-6)[b].sum()))
        assert got[b] == best
    assert np.sum(got > R.track_consistent(problem, tracks, X0, 1e-6).sum(axis=1)) > 0  # seeds do move points


def test_pair_seeds_keep_the_good_observations(sequence):
    """Measured: without the pair seeds l1-readmit loses several times more good observations (tracks left fitted to
    an outlier and one good observation), at the same recall; both certified."""
    _, planted, problem = sequence
    without = l1_readmit(problem, "ipm", ReadmitSettings(pairs=0, criterion="max-residual"))
    with_pairs = l1_readmit(problem, "ipm", ReadmitSettings(criterion="max-residual"))
    for result in (without, with_pairs):
        assert result.status == RESULTS.certified, result.message
    recall0, lost0 = _rates(without.inliers, planted)
    recall1, lost1 = _rates(with_pairs.inliers, planted)
    assert with_pairs.stages["readmission"]["seeded_tracks"] > 0
    assert lost1 < 0.5 * lost0 and recall1 >= recall0 - 0.01


def _near_outliers(seed=6, track_length=(2, 12)):
    """A sequence with 10% of its observations displaced 8-12 px (a wrong match next door)."""
    scene = synthetic.sequence_scene(seed, num_cameras=8, num_points=400, track_length=track_length)
    rng = np.random.default_rng(seed)
    planted = np.zeros(len(scene.uv), bool)
    planted[rng.choice(len(scene.uv), len(scene.uv) // 10, replace=False)] = True
    angle, size = rng.uniform(0, 2 * np.pi, planted.sum()), rng.uniform(8, 12, planted.sum())
    uv = scene.uv.copy()
    uv[planted] += np.stack([size * np.cos(angle), size * np.sin(angle)], axis=1)
    return scene._replace(uv=uv), planted


@functools.cache
def _near_outliers_loose(seed=6):
    """The near-mismatch sequence, its problem and ``l1-readmit`` with the max-residual criterion on it (shared by the
    two tests below: one run, one set of compiled shapes)."""
    scene, planted = _near_outliers(seed)
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 5.0)
    return scene, planted, problem, l1_readmit(problem, "ipm", ReadmitSettings(criterion="max-residual"))


def test_least_squares_criterion_removes_near_mismatches():
    """The max-residual criterion keeps most mismatches displaced 8-12 px at delta 5 (two observations up to 2 delta
    apart share a point); the least-squares criterion (fit, then threshold) removes most of them and loses no more
    good observations; both certified at their x."""
    scene, planted, problem, loose = _near_outliers_loose()
    strict = l1_readmit(problem, "ipm")  # the default: least squares
    for result in (loose, strict):
        assert result.status == RESULTS.certified, result.message
    assert "least_squares" in strict.stages and "least_squares" not in loose.stages
    recall_loose, lost_loose = _rates(loose.inliers, planted)
    recall_strict, lost_strict = _rates(strict.inliers, planted)
    assert recall_loose < 0.5 and recall_strict > recall_loose + 0.4  # measured: 0.26 and 0.91
    assert lost_strict <= lost_loose


def test_least_squares_round_keeps_what_is_consistent_at_the_fit():
    """One round of step 5 (no reweighting): the kept set is the consistent set at the returned x, which differs
    from the set it was given (near mismatches leave it), and whose points and translations are the fixed-rotation
    least-squares fit to the given observations (the same fit computed directly)."""
    scene, _, problem, result = _near_outliers_loose()
    x, kept, fit = R.least_squares_round(problem, result.x, result.inliers)
    np.testing.assert_array_equal(kept, R.consistent(problem, x))
    assert np.sum(kept != np.asarray(result.inliers)) > 20
    points, translations = (np.asarray(a) for a in decode_known_rotation(problem, result.x))
    cameras = np.concatenate([scene.cameras[:, :, :3], translations[:, :, None]], axis=2)
    direct = refine_structure_and_motion(
        cameras, scene.cam_idx, scene.point_idx, scene.uv, points, result.inliers, fix_rotations=True
    )
    got_points, got_t = (np.asarray(a) for a in decode_known_rotation(problem, x))
    # the same fit up to the gauge (a scale and camera 0's translation): compare the reprojections
    np.testing.assert_allclose(_projections(scene, got_points, got_t), _projections(scene, direct), atol=1e-6)


def _projections(scene, points, translations=None):
    """``(N, 2)`` projections of ``points`` by the scene's rotations and ``translations`` (or a BA result's cameras)."""
    if translations is None:
        M, t, points = points.cameras[:, :, :3], points.cameras[:, :, 3], points.points
    else:
        M, t = scene.cameras[:, :, :3], translations
    h = np.einsum("nij,nj->ni", M[scene.cam_idx], points[scene.point_idx]) + t[scene.cam_idx]
    return h[:, :2] / h[:, 2:]


def test_robust_round_is_iteratively_reweighted_least_squares():
    """Step 5 with ``robust_steps = 2`` against the same reweighting done with scipy: a least-squares fit, then twice
    Cauchy's weights ``1 / (1 + (r / (0.25 delta))^2)`` of the Euclidean errors and a weighted fit (rotations held)."""
    scene, points, translations = _tiny_scene()
    uv = scene.uv.copy()
    uv[7] += (6.0, -5.0)  # one mismatch near its point
    scene = scene._replace(uv=uv)
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, uv, 5.0, depth_bounds=(1e-3, 1e3))
    x0 = known_rotation_x(problem, points, translations)
    inliers = np.ones(len(uv), bool)
    x, _, _ = R.least_squares_round(problem, x0, inliers, robust_scale=0.25, robust_steps=2)
    C, P = len(translations), len(points)

    def unpack(z):
        t = np.concatenate([translations[:1], z[: 3 * (C - 1)].reshape(C - 1, 3)])
        return z[3 * (C - 1) :].reshape(P, 3), t

    z = np.concatenate([translations[1:].reshape(-1), points.reshape(-1)])
    weights = np.ones(len(uv))
    for _ in range(3):
        root = np.repeat(np.sqrt(weights), 2)
        z = scipy.optimize.least_squares(lambda v, r=root: r * _reprojection(scene, *unpack(v)), z, xtol=1e-15).x
        error = np.linalg.norm(_reprojection(scene, *unpack(z)).reshape(-1, 2), axis=1)
        weights = 1.0 / (1.0 + (error / 1.25) ** 2)
    assert weights[7] < 0.1  # the mismatch is down-weighted
    got_points, got_t = (np.asarray(a) for a in decode_known_rotation(problem, x))
    np.testing.assert_allclose(_projections(scene, got_points, got_t), _projections(scene, *unpack(z)), atol=1e-4)


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"criterion": "median"}, "criterion"),
        ({"least_squares_rounds": -1}, "least_squares_rounds"),
        ({"pairs": -1}, "pairs"),
    ],
)
def test_settings_are_checked(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        ReadmitSettings(**kwargs)


def _loose_tracks():
    """The near-mismatch run's ``x``, every track of at least 3 observations there, and its points moved a little."""
    _, _, problem, loose = _near_outliers_loose()
    point_idx = np.asarray(problem.cols)[:, 0] // 3
    x = np.asarray(loose.x)
    todo = np.flatnonzero(np.bincount(point_idx) >= 3)
    tracks = track_batch(problem, x, point_idx, todo)
    X = x[R._point_columns(todo)].reshape(-1, 3)
    return problem, x, todo, tracks, X + 0.01 * np.random.default_rng(2).normal(size=X.shape)


def test_cauchy_cost_from_the_whole_problems_residuals():
    """:func:`cauchy_cost` against the whole problem's residuals (JAX) at ``x`` with the tracks' points put in:
    ``sum log(1 + (r / s)^2)`` per track, a slot outside its depth bounds as ``r = 1e3 s``."""
    from dualoutlier_jax.problems.fractional import depth_violations, residuals, with_norm

    problem, x, todo, tracks, X = _loose_tracks()
    moved = R._with_points(x, todo, X)
    r = np.asarray(residuals(with_norm(problem, "l2"), moved))  # Euclidean errors, as step 5's fit
    outside = np.asarray(depth_violations(problem, moved)) > 1e-6
    scale = 1.25
    per_obs = np.log1p((np.where(outside, 1e3 * scale, np.minimum(r, 1e3 * scale)) / scale) ** 2)
    expected = np.where(tracks.mask, per_obs[np.maximum(tracks.obs, 0)], 0.0).sum(axis=1)
    joint = R.host_copy(R.with_norm(R.joint_problem(problem, tracks), "l2"))
    got = F.cauchy_cost(problem, tracks, X, scale, 1e-6, joint)
    np.testing.assert_allclose(got, expected, rtol=1e-9)
    assert outside.any() or np.ptp(got) > 0


def test_robust_refit_is_cauchy_weighted_least_squares():
    """One step of the robust refit, per track against ``numpy.linalg.lstsq`` on the rows ``sqrt(w) (A X + b)``,
    ``w = 1 / (1 + (r / s)^2) / den^2`` at the previous point."""
    problem, x, todo, tracks, X = _loose_tracks()
    joint = R.host_copy(R.joint_problem(problem, tracks))
    scale = 1.25
    got = F._robust_refit(problem, tracks, X, scale, 1, 1e-6, joint)
    r = F._track_residuals(problem, tracks, X, 1e-6, joint)
    for b in range(0, todo.size, 7):
        live = tracks.mask[b] & np.isfinite(r[b])
        den = tracks.c[b] @ X[b] + tracks.d[b]
        w = 1.0 / (1.0 + (r[b] / scale) ** 2) / den**2
        rows = np.sqrt(w[live])[:, None, None] * tracks.A[b][live]
        rhs = -np.sqrt(w[live])[:, None] * tracks.b[b][live]
        direct = np.linalg.lstsq(rows.reshape(-1, 3), rhs.reshape(-1), rcond=None)[0]
        np.testing.assert_allclose(got[b], direct, rtol=1e-7, atol=1e-9 * np.abs(direct).max())


def test_choice_by_cost_lowers_costs_and_catches_near_mismatches():
    """Step 5's per-track choice: no track's Cauchy cost rises above its starting point's, some fall, and the chosen
    points are at the robust refit's fixed point; and on a sequence of 5-view tracks with 10% near mismatches (a
    point can be pulled into a compromise that keeps a mismatch within delta) the default catches more of them than
    without the choice, at no more good observations lost, both certified (measured: recall 0.94 without, 0.99
    with; 3 and 0 good observations lost)."""
    problem, x, todo, tracks, X0 = _loose_tracks()
    start = R._with_points(x, todo, X0)
    chosen = R.choose_by_cost(problem, start, ReadmitSettings())
    joint = R.host_copy(R.with_norm(R.joint_problem(problem, tracks), "l2"))
    before = F.cauchy_cost(problem, tracks, X0, 1.25, 1e-6, joint)
    after = F.cauchy_cost(problem, tracks, chosen[R._point_columns(todo)].reshape(-1, 3), 1.25, 1e-6, joint)
    assert np.all(after <= before) and np.sum(after < before - 1e-9) > 10
    # the chosen points are refined: one more robust refit step hardly lowers any track's cost (measured: 1 track
    # by more than 0.01, the total 0.02% lower; from the unrefined pair fits, 326 tracks and 3.1% lower)
    X = chosen[R._point_columns(todo)].reshape(-1, 3)
    again = F.cauchy_cost(problem, tracks, F._robust_refit(problem, tracks, X, 1.25, 1, 1e-6, joint), 1.25, 1e-6, joint)
    assert np.sum(after - again > 0.01) < 0.05 * todo.size and np.sum(after - again) < 0.01 * np.sum(after)
    scene, planted = _near_outliers(6, track_length=(5, 5))
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 5.0)
    without = l1_readmit(problem, "ipm", ReadmitSettings(choose_by_cost=False))
    default = l1_readmit(problem, "ipm")
    for result in (without, default):
        assert result.status == RESULTS.certified, result.message
    recall0, lost0 = _rates(without.inliers, planted)
    recall1, lost1 = _rates(default.inliers, planted)
    assert recall1 > recall0 + 0.02 and lost1 <= lost0, (recall0, recall1, lost0, lost1)


def test_readmission_from_a_solver_that_stopped_short(sequence):
    """Algorithm 2 cut at 12 interior-point iterations ends ``solver_failed``; l1-readmit starts from its iterate
    (the observations consistent there) and still certifies its final set (every kept observation consistent at its
    ``x``, every removed one not), saying so in its stages and message."""
    from dualoutlier_jax.solvers.ipm import IPMBackend

    _, planted, problem = sequence
    backend = IPMBackend(max_iterations=12)
    first = R.remove_outliers(problem, "l1", backend)
    assert first.status == RESULTS.solver_failed and np.all(np.isfinite(first.x))
    result = l1_readmit(problem, backend)
    assert result.status == RESULTS.certified, result.message
    assert result.stages["algorithm2"]["seeded_from_iterate"] and "stopped short" in result.message
    seed = R.consistent(problem, first.x)
    assert result.stages["algorithm2"]["kept"] == seed.sum() and result.stages["algorithm2"]["removed"] == (~seed).sum()
    valid, _, message = R.certify_readmission(problem, result.inliers, result.x)
    assert valid, message
    recall, lost = _rates(result.inliers, planted)
    assert recall > 0.9 and lost < 0.05, (recall, lost)


def test_nothing_to_start_from_returns_algorithm_2s_result(sequence, monkeypatch):
    """An Algorithm 2 that ended ``solver_failed`` at a non-finite ``x``: l1-readmit returns its result (as method
    ``l1-readmit``, with Algorithm 2's stage only), and the sfm table prints it."""
    from dualoutlier_jax.cli.sfm import _stage_rows

    _, _, problem = sequence
    failed = R.remove_outliers(problem, "l1", "ipm")
    failed.status, failed.x = RESULTS.solver_failed, np.full(problem.n, np.nan)
    monkeypatch.setattr(R, "remove_outliers", lambda *a, **k: failed)
    result = l1_readmit(problem, "ipm")
    assert result.status == RESULTS.solver_failed and result.method == "l1-readmit"
    assert list(result.stages) == ["algorithm2"] and "nothing re-admitted" in result.message
    assert _stage_rows(result.stages) == (("removed by Algorithm 2", str(result.stages["algorithm2"]["removed"])),)
