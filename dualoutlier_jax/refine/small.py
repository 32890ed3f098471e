"""Small dense bundle adjustments by optimistix's Levenberg-Marquardt (QR on the ``2m x n`` Jacobian): a
homography (8 dof, one-sided transfer error) and one triangulated point (3 dof)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ..problems.normalise import as_finite_array, hartley_transform, normalised_camera_scale
from ..solvers.precision import require_x64
from .common import PointRefineResult, RefineResult, _inlier_mask, _lm_solver, _project, _status, rms

# ----------------------------------------------------------------------------------------------
# homography


def _tangent_basis(H: np.ndarray) -> np.ndarray:
    """8 orthonormal 3x3 matrices spanning the complement of ``H`` (``||H||_F = 1``)."""
    _, _, vt = np.linalg.svd(H.reshape(1, 9))
    return vt[1:].reshape(8, 3, 3)


def _homography_residuals(x, args):
    H0, basis, p, q, s_dst = args
    Hn = H0 + jnp.tensordot(x, basis, axes=1)
    h = p @ Hn.T
    return (h[:, :2] / h[:, 2:3] - q) / s_dst


def refine_homography(
    src, dst, H0, inliers=None, max_steps: int = 100, rtol: float = 1e-10, atol: float = 1e-12
) -> RefineResult:
    """Least-squares homography on the inliers: one-sided transfer error in ``dst`` (pixels).

    Both point sets are Hartley normalised (``p_i = T_s src_i``, ``q_i = T_d dst_i``) and the unknown is
    ``H' = T_d H T_s^{-1}``, started from ``H'_0`` (``H0`` mapped and scaled to ``||H'_0||_F = 1``) and
    moved in the 8-dimensional chart orthogonal to it, ``H'(x) = H'_0 + sum_k x_k B_k`` (``B_k`` an
    orthonormal basis of ``vec(H'_0)^perp``; the gauge is the scale, valid wherever ``H'`` stays
    away from 90 degrees from ``H'_0``). With ``h_j`` the rows of ``H'``

        r_i(x) = ((h_1 p_i, h_2 p_i) / h_3 p_i - q_i) / s_d    (pixels; s_d the scale of T_d),

    minimised by optimistix Levenberg-Marquardt.

    Args:
        src, dst: ``(m, 2)`` correspondences (pixels), ``dst ~ H src``.
        H0: ``(3, 3)`` initial homography (any scale), e.g. from the outlier-removal LP.
        inliers: optional ``(m,)`` bool; only these residuals enter the fit and the RMS.
        max_steps: Levenberg-Marquardt iteration limit.

    Returns:
        :class:`RefineResult`.

    Raises:
        ValueError: on non-finite or mis-shaped input (naming the argument), mismatched lengths, fewer
            than 4 inliers, or ``H0`` mapping an inlier to infinity.
        Float64Required: when 64-bit floats are disabled in JAX.
    """
    require_x64("refine_homography")
    src = as_finite_array(src, "src", (None, 2))
    dst = as_finite_array(dst, "dst", (None, 2))
    H0 = as_finite_array(H0, "H0", (3, 3))
    if src.shape[0] != dst.shape[0]:
        raise ValueError(f"src and dst must have the same length, got {src.shape[0]} and {dst.shape[0]}")
    mask = _inlier_mask(inliers, src.shape[0])
    if mask.sum() < 4:
        raise ValueError(f"inliers: need at least 4 correspondences for a homography, got {int(mask.sum())}")
    if np.linalg.norm(H0) == 0:
        raise ValueError("H0 must not be zero")
    src, dst = src[mask], dst[mask]
    T_s = hartley_transform(src, "src")
    T_d = hartley_transform(dst, "dst")
    p = np.concatenate([src, np.ones((src.shape[0], 1))], axis=1) @ T_s.T
    q = dst @ T_d[:2, :2].T + T_d[:2, 2]
    Hn0 = T_d @ H0 @ np.linalg.inv(T_s)
    Hn0 = Hn0 / np.linalg.norm(Hn0)
    depth = p @ Hn0[2]
    if np.any(np.abs(depth) <= 1e-12 * np.linalg.norm(p, axis=1)):
        raise ValueError("H0 maps an inlier src point to infinity")
    args = (jnp.asarray(Hn0), jnp.asarray(_tangent_basis(Hn0)), jnp.asarray(p), jnp.asarray(q), T_d[0, 0])
    x0 = jnp.zeros(8)
    before = float(rms(_homography_residuals(x0, args)))
    sol = optx.least_squares(
        _homography_residuals, _lm_solver(rtol, atol), x0, args=args, max_steps=max_steps, throw=False
    )
    converged, status = _status(sol)
    after = float(rms(_homography_residuals(sol.value, args)))
    Hn = Hn0 + np.tensordot(np.asarray(sol.value), np.asarray(args[1]), axes=1)
    H = np.linalg.inv(T_d) @ Hn @ T_s
    H = H / np.linalg.norm(H)
    if np.sum(H * H0) < 0:
        H = -H
    return RefineResult(H, before, after, int(sol.stats["num_steps"]), converged, status, int(mask.sum()))


# ----------------------------------------------------------------------------------------------
# triangulation


def _point_residuals(X, args):
    P, uv = args
    return jax.vmap(_project, in_axes=(0, None))(P, X) - uv


def refine_point(
    cameras, points, X0, inliers=None, max_steps: int = 100, rtol: float = 1e-10, atol: float = 1e-12
) -> PointRefineResult:
    """Least-squares triangulation of one point: ``min_X 1/2 sum_i ||pi(P_i X~) - u_i||^2`` (pixels).

    ``pi(h) = (h_1, h_2) / h_3``; each camera is first scaled by ``sign(det M_i) / ||m3_i||`` (same
    projections, ``h_3`` the depth). Optimistix Levenberg-Marquardt on ``X`` (3 unknowns).

    Args:
        cameras: ``(m, 3, 4)`` projection matrices (pixels).
        points: ``(m, 2)`` observations, ``points[i]`` in ``cameras[i]``.
        X0: ``(3,)`` initial point (e.g. the LP's ``x`` or a linear triangulation).
        inliers: optional ``(m,)`` bool.

    Raises:
        ValueError: on non-finite or mis-shaped input (naming the argument), mismatched lengths, fewer
            than 2 inlier views, or a singular camera.
        Float64Required: when 64-bit floats are disabled in JAX.
    """
    require_x64("refine_point")
    cameras = as_finite_array(cameras, "cameras", (None, 3, 4))
    points = as_finite_array(points, "points", (None, 2))
    X0 = as_finite_array(X0, "X0", (3,))
    if cameras.shape[0] != points.shape[0]:
        raise ValueError(f"cameras and points must have the same length, got {cameras.shape[0]} and {points.shape[0]}")
    mask = _inlier_mask(inliers, cameras.shape[0])
    if mask.sum() < 2:
        raise ValueError(f"inliers: need at least 2 views to triangulate, got {int(mask.sum())}")
    P = cameras[mask]
    P = P * normalised_camera_scale(P[:, :, :3], "cameras")[:, None, None]
    args = (jnp.asarray(P), jnp.asarray(points[mask]))
    x0 = jnp.asarray(X0)
    before = float(rms(_point_residuals(x0, args)))
    sol = optx.least_squares(_point_residuals, _lm_solver(rtol, atol), x0, args=args, max_steps=max_steps, throw=False)
    converged, status = _status(sol)
    after = float(rms(_point_residuals(sol.value, args)))
    return PointRefineResult(
        np.asarray(sol.value), before, after, int(sol.stats["num_steps"]), converged, status, int(mask.sum())
    )
