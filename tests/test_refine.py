"""Bundle adjustment on the inliers (dualoutlier_jax.refine): seeded synthetic scenes and the dinosaur.

Expected minimum with Gaussian noise sigma per coordinate, d free parameters and N residual vectors:
``rms^2 ~ 2 sigma^2 (1 - d / (2N))``.
"""

import time
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from dualoutlier_jax.problems.known_rotation import decode_known_rotation, known_rotation_problem, known_rotation_x
from dualoutlier_jax.refine import (
    refine_homography,
    refine_point,
    refine_structure_and_motion,
    rodrigues,
    triangulate_linear,
)
from dualoutlier_jax.synthetic import known_rotation_scene, paper_homography_scene, project, triangulation_scene

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
SIGMA = 0.5


def expected_rms(sigma, dof, n):
    return sigma * np.sqrt(2.0) * np.sqrt(1.0 - dof / (2.0 * n))


def reprojection(cameras, cam_idx, point_idx, uv, points):
    h = np.einsum("nij,nj->ni", cameras[cam_idx, :, :3], points[point_idx]) + cameras[cam_idx, :, 3]
    return np.linalg.norm(h[:, :2] / h[:, 2:3] - uv, axis=1)


# ---------------------------------------------------------------------------------------------- H


@pytest.fixture(scope="module")
def homography_data():
    """Exact src, dst with noise SIGMA in dst only, 10 % gross outliers (from the Table 1 scene)."""
    scene = paper_homography_scene(3, num_points=400, outlier_fraction=0.1, noise_px=0.0)
    rng = np.random.default_rng(4)
    dst = scene.dst.copy()
    inl = ~scene.is_outlier
    dst[inl] = project_h(scene.H_true, scene.src[inl]) + SIGMA * rng.normal(size=(inl.sum(), 2))
    # an initial H off by about 25 px: a small projective change of the source coordinates
    H0 = scene.H_true @ np.array([[1.02, 0.015, 2.0], [-0.01, 0.985, -1.5], [2e-4, -1.5e-4, 1.0]])
    return scene.src, dst, scene.H_true, H0, inl


def project_h(H, x):
    h = np.concatenate([x, np.ones((x.shape[0], 1))], axis=1) @ H.T
    return h[:, :2] / h[:, 2:3]


def test_refine_homography_reaches_noise_level(homography_data):
    src, dst, H_true, H0, inl = homography_data
    res = refine_homography(src, dst, H0, inliers=inl)
    n = int(inl.sum())
    assert res.converged, res.status
    assert res.num_residuals == n
    assert res.rms_before > 3 * res.rms_after
    rms_true = np.sqrt(np.mean(np.sum((project_h(H_true, src[inl]) - dst[inl]) ** 2, axis=1)))
    assert res.rms_after <= rms_true + 1e-9
    assert res.rms_after == pytest.approx(expected_rms(SIGMA, 8, n), rel=0.2)
    assert res.rms_after == pytest.approx(
        np.sqrt(np.mean(np.sum((project_h(res.H, src[inl]) - dst[inl]) ** 2, axis=1))), rel=1e-9
    )
    assert np.linalg.norm(res.H) == pytest.approx(1.0)
    assert np.abs(res.H - H_true / np.linalg.norm(H_true)).max() < 1e-2


def test_refine_homography_inlier_mask_excludes_outliers(homography_data):
    src, dst, _, H0, inl = homography_data
    masked = refine_homography(src, dst, H0, inliers=inl)
    everything = refine_homography(src, dst, H0)
    assert everything.num_residuals == src.shape[0]
    assert everything.rms_after > 10 * masked.rms_after
    # the outliers do not move the masked fit: refitting without them gives the same H
    again = refine_homography(src[inl], dst[inl], masked.H)
    assert np.abs(again.H - masked.H).max() < 1e-6


def test_refine_homography_bad_input(homography_data):
    src, dst, _, H0, _ = homography_data
    with pytest.raises(ValueError, match="same length"):
        refine_homography(src[:-1], dst, H0)
    bad = dst.copy()
    bad[5, 1] = np.nan
    with pytest.raises(ValueError, match="dst"):
        refine_homography(src, bad, H0)
    with pytest.raises(ValueError, match="H0"):
        refine_homography(src, dst, np.full((3, 3), np.inf))
    with pytest.raises(ValueError, match="inliers"):
        refine_homography(src, dst, H0, inliers=np.ones(3, bool))
    with pytest.raises(ValueError, match="inliers"):
        refine_homography(src, dst, H0, inliers=np.arange(src.shape[0]) < 3)


# ---------------------------------------------------------------------------------------------- X


def test_refine_point_reaches_noise_level():
    scene = triangulation_scene(5, num_cameras=100, outlier_fraction=0.2, noise_px=SIGMA)
    inl = ~scene.is_outlier
    X0 = scene.X_true + np.array([0.05, -0.04, 0.03])
    res = refine_point(scene.cameras, scene.points, X0, inliers=inl)
    assert res.converged, res.status
    assert res.rms_before > 5 * res.rms_after
    assert res.rms_after == pytest.approx(expected_rms(SIGMA, 3, int(inl.sum())), rel=0.2)
    r_true = np.stack([project(P, scene.X_true[None])[0] for P in scene.cameras[inl]]) - scene.points[inl]
    assert res.rms_after <= np.sqrt(np.mean(np.sum(r_true**2, axis=1))) + 1e-9
    assert np.linalg.norm(res.X - scene.X_true) < 0.01
    everything = refine_point(scene.cameras, scene.points, X0)
    assert everything.rms_after > 5 * res.rms_after


def test_refine_point_bad_input():
    scene = triangulation_scene(6, num_cameras=8)
    with pytest.raises(ValueError, match="same length"):
        refine_point(scene.cameras, scene.points[:-1], scene.X_true)
    bad = scene.cameras.copy()
    bad[2, 0, 0] = np.nan
    with pytest.raises(ValueError, match="cameras"):
        refine_point(bad, scene.points, scene.X_true)
    with pytest.raises(ValueError, match="X0"):
        refine_point(scene.cameras, scene.points, np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="inliers"):
        refine_point(scene.cameras, scene.points, scene.X_true, inliers=np.eye(8, dtype=bool)[0])


# ---------------------------------------------------------------------------------------------- SfM


@pytest.fixture(scope="module")
def sfm_data():
    """Known-rotation scene (10 cameras, 200 points, 5 % outliers) and a perturbed initialisation:
    rotations by about 0.3 degrees, camera centres by 2 % of the distance, points by 0.01."""
    scene = known_rotation_scene(7, num_cameras=10, num_points=200, outlier_fraction=0.05, noise_px=SIGMA)
    rng = np.random.default_rng(8)
    cams = scene.cameras.copy()
    for i in range(1, cams.shape[0]):
        M = cams[i, :, :3]
        centre = -np.linalg.solve(M, cams[i, :, 3])
        M = M @ np.asarray(rodrigues(np.radians(0.3) * rng.normal(size=3)))
        centre = centre + 0.02 * np.linalg.norm(centre) * rng.normal(size=3)
        cams[i] = np.concatenate([M, -(M @ centre)[:, None]], axis=1)
    points0 = scene.points + 0.01 * rng.normal(size=scene.points.shape)
    return scene, cams, points0


def test_structure_and_motion_reaches_noise_level(sfm_data):
    scene, cams0, points0 = sfm_data
    inl = ~scene.is_outlier
    res = refine_structure_and_motion(cams0, scene.cam_idx, scene.point_idx, scene.uv, points0, inl)
    n = int(inl.sum())
    C, P = cams0.shape[0], points0.shape[0]
    assert res.converged, res.status
    assert res.num_residuals == n
    assert res.rms_before > 10 * res.rms_after
    assert res.rms_after == pytest.approx(expected_rms(SIGMA, 6 * (C - 1) - 1 + 3 * P, n), rel=0.2)
    r = reprojection(res.cameras, scene.cam_idx, scene.point_idx, scene.uv, res.points)[inl]
    assert res.rms_after == pytest.approx(np.sqrt(np.mean(r**2)), rel=1e-9)
    r_true = reprojection(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, scene.points)[inl]
    assert res.rms_after <= np.sqrt(np.mean(r_true**2)) + 1e-9
    # gauge and intrinsics: camera 0 unchanged, every K unchanged (RQ), cameras in the input's scale
    np.testing.assert_allclose(res.cameras[0], cams0[0], rtol=0, atol=1e-12 * np.abs(cams0[0]).max())
    for i in range(C):
        K0 = scipy.linalg.rq(cams0[i, :, :3])[0]
        K1 = scipy.linalg.rq(res.cameras[i, :, :3])[0]
        np.testing.assert_allclose(K1 * np.sign(np.diag(K1)), K0 * np.sign(np.diag(K0)), rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(res.cameras[:, 2, :3], axis=1), np.linalg.norm(cams0[:, 2, :3], axis=1))
    # outliers are excluded through the mask: with them the fit is far worse
    everything = refine_structure_and_motion(cams0, scene.cam_idx, scene.point_idx, scene.uv, points0)
    assert everything.rms_after > 5 * res.rms_after


def test_structure_and_motion_free_intrinsics(sfm_data):
    scene, cams0, points0 = sfm_data
    inl = ~scene.is_outlier
    fixed = refine_structure_and_motion(cams0, scene.cam_idx, scene.point_idx, scene.uv, points0, inl)
    free = refine_structure_and_motion(
        cams0, scene.cam_idx, scene.point_idx, scene.uv, points0, inl, fix_intrinsics=False, max_steps=100
    )
    assert free.rms_after <= fixed.rms_after + 1e-9
    n, C, P = int(inl.sum()), cams0.shape[0], points0.shape[0]
    assert free.rms_after == pytest.approx(expected_rms(SIGMA, 11 * (C - 1) - 4 + 3 * P, n), rel=0.2)


def test_structure_and_motion_from_known_rotation_decode(sfm_data):
    """The pipeline's initialisation: points and translations decoded from a known-rotation ``x``."""
    scene, cams0, points0 = sfm_data
    inl = ~scene.is_outlier
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 5.0)
    rng = np.random.default_rng(9)
    Q = scene.cameras[:, :, :3]
    centres = -np.linalg.solve(Q, scene.translations[:, :, None])[:, :, 0]
    centres = centres + 0.05 * rng.normal(size=centres.shape)
    x = known_rotation_x(problem, points0, -np.einsum("cij,cj->ci", Q, centres))
    points, translations = decode_known_rotation(problem, x)
    cameras = np.concatenate([Q, np.asarray(translations)[:, :, None]], axis=2)
    res = refine_structure_and_motion(cameras, scene.cam_idx, scene.point_idx, scene.uv, np.asarray(points), inl)
    assert res.converged, res.status
    assert res.rms_before > 10 * res.rms_after
    n, C, P = int(inl.sum()), cameras.shape[0], points0.shape[0]
    assert res.rms_after == pytest.approx(expected_rms(SIGMA, 6 * (C - 1) - 1 + 3 * P, n), rel=0.2)


def _ba_rows(cams0, cam, pt, uv, points0, dc, seed):
    """The BA's inputs at a random small ``theta`` (camera 0 and one parameter of camera 1 frozen) and its Jacobian
    rows there: ``(free (C, dc), data, theta, r, coef)``."""
    import jax.numpy as jnp

    from dualoutlier_jax.refine import structure as R

    C = cams0.shape[0]
    free = np.ones((C, dc))
    free[0], free[1, 4] = 0.0, 0.0
    data = tuple(jnp.asarray(a) for a in (cams0[:, :, :3], cams0[:, :, 3], cam, pt, uv, np.ones(len(uv))))
    theta = jnp.asarray(1e-3 * np.random.default_rng(seed).normal(size=(C, dc)))
    r, coef = R._jacobian_rows(theta, jnp.asarray(points0), data, jnp.asarray(free))
    return free, data, theta, r, coef


@pytest.mark.parametrize("dc", [6, 11])
def test_structure_and_motion_step_equals_a_dense_damped_solve(sfm_data, dc):
    """One Levenberg-Marquardt step through the reduced camera system (``schur``) against the dense solve of
    ``(J^T J + damping) delta = -J^T r`` with ``J`` formed from the same rows: each side's diagonal raised by
    ``lam (d + f) + f`` (``f`` its floor times its largest ``d``), frozen parameters' rows and columns the identity's.
    Camera 0 and one parameter of camera 1 are frozen, and point 5 has no observation."""
    import jax.numpy as jnp

    from dualoutlier_jax.refine import structure as R
    from dualoutlier_jax.solvers import schur

    scene, cams0, points0 = sfm_data
    keep = scene.point_idx != 5
    cam, pt, uv = scene.cam_idx[keep], scene.point_idx[keep], scene.uv[keep]
    C, P, N, lam = cams0.shape[0], points0.shape[0], int(keep.sum()), 0.03
    free, data, theta, r, coef = _ba_rows(cams0, cam, pt, uv, points0, dc, seed=2)
    layout = schur.make_layout(pt, cam, C)
    dX, dT, gX, gT = R._lm_step(coef, r, layout, jnp.asarray(free.T), lam, P, C)

    coef, r = np.asarray(coef), np.asarray(r)
    J = np.zeros((2, N, 3 * P + dc * C))
    for k in range(2):
        for i in range(3):
            J[k, np.arange(N), 3 * pt + i] = coef[i, k]
        for j in range(dc):
            J[k, np.arange(N), 3 * P + dc * cam + j] = coef[3 + j, k]
    J = J.reshape(2 * N, -1)
    g = J.T @ r.reshape(-1)
    M = J.T @ J
    d = np.diag(M).copy()
    for side, floor in ((slice(0, 3 * P), R.POINT_DAMPING_FLOOR), (slice(3 * P, None), R.CAMERA_DAMPING_FLOOR)):
        f = floor * d[side].max()
        M[side, side] += np.diag(lam * (d[side] + f) + f)
    frozen = np.concatenate([np.zeros(3 * P, bool), free.reshape(-1) == 0])
    M[frozen], M[:, frozen] = 0.0, 0.0
    M[frozen, frozen] = 1.0
    delta = np.linalg.solve(M, -g)

    np.testing.assert_allclose(np.concatenate([np.asarray(gX).T.reshape(-1), np.asarray(gT).T.reshape(-1)]), g)
    ours = np.concatenate([np.asarray(dX).T.reshape(-1), np.asarray(dT).T.reshape(-1)])
    assert np.all(ours[frozen] == 0.0) and np.all(ours[3 * 5 : 3 * 6] == 0.0)
    np.testing.assert_allclose(ours, delta, rtol=0, atol=1e-9 * np.abs(delta).max())
    assert np.abs(delta).max() > 1e-3  # a real step, not a zero one

    # The same system at a scale where 1e-20 of the largest diagonal entry is below float64's smallest normal number
    # (XLA's CPU code flushes it to 0): the frozen parameters' pivots must not depend on the data's scale.
    tiny = 1e-148
    assert R.CAMERA_DAMPING_FLOOR * np.diag(J.T @ J).max() * tiny**2 < np.finfo(np.float64).tiny
    scaled = R._lm_step(jnp.asarray(tiny * coef), jnp.asarray(tiny * r), layout, jnp.asarray(free.T), lam, P, C)
    scaled = np.concatenate([np.asarray(scaled[0]).T.reshape(-1), np.asarray(scaled[1]).T.reshape(-1)])
    np.testing.assert_allclose(scaled, ours, rtol=0, atol=1e-6 * np.abs(delta).max())


def test_structure_and_motion_jacobian_rows_equal_autodiff(sfm_data):
    """The BA's Jacobian rows in schur's layout against ``jax.jacfwd`` of its residuals: point columns first, then
    the camera's, observations last, and frozen camera parameters' columns 0."""
    import jax
    import jax.numpy as jnp

    from dualoutlier_jax.refine import structure as R

    scene, cams0, points0 = sfm_data
    cam, pt, uv = scene.cam_idx, scene.point_idx, scene.uv
    N, dc = uv.shape[0], 6
    free, data, theta, r, coef = _ba_rows(cams0, cam, pt, uv, points0, dc, seed=3)
    X = jnp.asarray(points0)
    residual = lambda theta, X: R._residuals(theta, X, data)  # noqa: E731
    J_theta, J_X = (
        np.asarray(J) for J in jax.jacfwd(residual, argnums=(0, 1))(theta, X)
    )  # (N, 2, C, dc), (N, 2, P, 3)
    n = np.arange(N)
    np.testing.assert_allclose(np.asarray(r).T, residual(theta, X), rtol=1e-12)
    expected_point = np.transpose(J_X[n, :, pt, :], (2, 1, 0))  # (3, 2, N)
    expected_camera = np.transpose(J_theta[n, :, cam, :] * free[cam][:, None, :], (2, 1, 0))  # (dc, 2, N)
    scale = np.abs(J_theta).max() + np.abs(J_X).max()
    np.testing.assert_allclose(np.asarray(coef)[:3], expected_point, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(np.asarray(coef)[3:], expected_camera, rtol=0, atol=1e-12 * scale)
    assert np.all(np.asarray(coef)[3:, :, cam == 0] == 0.0)


def test_refinements_require_float64(sfm_data, homography_data):
    import jax

    from dualoutlier_jax import Float64Required

    scene, cams0, points0 = sfm_data
    calls = {
        "refine_structure_and_motion": lambda: refine_structure_and_motion(
            cams0, scene.cam_idx, scene.point_idx, scene.uv, points0
        ),
        "refine_homography": lambda: refine_homography(*homography_data[:3]),
        "refine_point": lambda: refine_point(cams0[:3], np.zeros((3, 2)), np.zeros(3)),
    }
    for name, call in calls.items():
        with jax.enable_x64(False), pytest.raises(Float64Required, match=f"{name}.*jax_enable_x64"):
            call()


def test_structure_and_motion_bad_input(sfm_data):
    scene, cams0, points0 = sfm_data
    args = (cams0, scene.cam_idx, scene.point_idx, scene.uv, points0)
    bad_uv = scene.uv.copy()
    bad_uv[3, 0] = np.nan
    with pytest.raises(ValueError, match="uv"):
        refine_structure_and_motion(cams0, scene.cam_idx, scene.point_idx, bad_uv, points0)
    with pytest.raises(ValueError, match="cam_idx"):
        refine_structure_and_motion(cams0, scene.cam_idx[:-1], scene.point_idx, scene.uv, points0)
    with pytest.raises(ValueError, match="point_idx"):
        refine_structure_and_motion(cams0, scene.cam_idx, scene.point_idx, scene.uv, points0[:-1])
    bad_points = points0.copy()
    bad_points[0, 2] = np.inf
    with pytest.raises(ValueError, match="points0"):
        refine_structure_and_motion(cams0, scene.cam_idx, scene.point_idx, scene.uv, bad_points)
    with pytest.raises(ValueError, match="cameras0"):
        refine_structure_and_motion(np.zeros_like(cams0), *args[1:])
    with pytest.raises(ValueError, match="inliers"):
        refine_structure_and_motion(*args, inliers=np.zeros(scene.uv.shape[0], bool))
    with pytest.raises(ValueError, match="inliers"):
        refine_structure_and_motion(*args, inliers=np.ones(5, bool))


def test_triangulate_linear_exact():
    scene = known_rotation_scene(10, num_cameras=6, num_points=50, outlier_fraction=0.0, noise_px=0.0)
    X = triangulate_linear(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv)
    np.testing.assert_allclose(X, scene.points, atol=1e-8)


# ---------------------------------------------------------------------------------------------- dinosaur


@pytest.mark.slow
@pytest.mark.skipif(not (DATA / "oxford_dinosaur" / "viff.xy").exists(), reason="dinosaur data not present")
def test_dinosaur_bundle_adjustment():
    """Linear triangulation from the given cameras, inliers = DLT reprojection error below 5 px, then
    bundle adjustment of all 36 cameras (K fixed) and 4983 points on those inliers."""
    from dualoutlier_jax.io import load_dinosaur

    d = load_dinosaur(DATA / "oxford_dinosaur" / "viff.xy", DATA / "oxford_dinosaur" / "dino_Ps.mat")
    X = triangulate_linear(d.cameras, d.cam_idx, d.point_idx, d.uv)
    inl = reprojection(d.cameras, d.cam_idx, d.point_idx, d.uv, X) < 5.0
    assert 16000 < inl.sum() < 16432
    start = time.perf_counter()
    res = refine_structure_and_motion(d.cameras, d.cam_idx, d.point_idx, d.uv, X, inl, max_steps=100)
    elapsed = time.perf_counter() - start
    print(
        f"dinosaur BA: {res.num_residuals} inliers, RMS {res.rms_before:.4f} -> {res.rms_after:.4f} px, "
        f"{res.steps} steps, {elapsed:.1f} s ({res.status})"
    )
    assert res.converged
    assert res.rms_after < 0.45
    assert res.rms_after < 0.95 * res.rms_before
    r = reprojection(res.cameras, d.cam_idx, d.point_idx, d.uv, res.points)[inl]
    assert res.rms_after == pytest.approx(np.sqrt(np.mean(r**2)), rel=1e-9)
    assert elapsed < 120


@pytest.mark.slow
@pytest.mark.skipif(not (DATA / "oxford_dinosaur" / "viff.xy").exists(), reason="dinosaur data not present")
def test_dinosaur_bundle_adjustment_after_algorithm2_converges():
    """The sfm pipeline's bundle adjustment on the dinosaur's Algorithm 2 inliers (from the known-rotation solution,
    the path of Table 2) meets its convergence test within its 200 steps, and the result says so
    (``ba_converged``). With a camera damping floor of 1e-12 of the largest diagonal entry it did not."""
    from dualoutlier_jax.io import load_dinosaur
    from dualoutlier_jax.pipeline import structure_and_motion

    d = load_dinosaur(DATA / "oxford_dinosaur" / "viff.xy", DATA / "oxford_dinosaur" / "dino_Ps.mat")
    result = structure_and_motion(d.cameras, d.cam_idx, d.point_idx, d.uv, method="l1", backend="ipm")
    assert result.removal.certified
    assert result.ba_converged
    assert result.rms_after_ba < result.rms_at_x
