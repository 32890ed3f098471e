"""Triangulation of one point: a 3D point in m pinhole cameras, or a 2D point in m 1D cameras.

Pinhole cameras ``P_i`` (3x4, rows ``P_i^1, P_i^2, P_i^3``) observe the unknown ``X`` (``n = 3``) at
``(u_i, v_i)``. With ``X~ = (X, 1)`` the reprojection error is

    r_i(X) = || (P^1 X~ - u P^3 X~,  P^2 X~ - v P^3 X~) ||_p / (P^3 X~),

so ``A_i = [P^1_{1:3} - u P^3_{1:3}; P^2_{1:3} - v P^3_{1:3}]``, ``b_i = (P^1_4 - u P^3_4, P^2_4 - v P^3_4)``,
``c_i = P^3_{1:3}``, ``d_i = P^3_4``. Each camera is first multiplied by ``sign(det M_i) / ||P^3_{1:3}||``
(``M_i`` its left 3x3 block; the residual is invariant) so the denominator is the depth of ``X``, and a
common Hartley normalisation ``T`` of all observations is applied (``P_i <- T P_i``, ``u <- T u``), which
multiplies residuals by its scale ``s``: ``residual_scale = 1 / s`` and internal ``delta = delta_px s``.

1D cameras (the paper's Figure 1) at centres ``p_i`` with bearing ``theta_i`` observe ``x`` in the plane
(``n = 2``, ``k = 1``). With ``v_i = (cos theta_i, sin theta_i)`` and ``n_i = (-sin theta_i, cos theta_i)``
the residual is the tangent of the angle between the bearing and the ray to ``x``:

    r_i(x) = |n_i^T (x - p_i)| / (v_i^T (x - p_i)),

and the threshold is ``tan(delta_deg)``; residuals are reported in degrees (``angular=True``).
"""

from __future__ import annotations

import numpy as np

from ._normalise import (
    apply_similarity,
    as_finite_array,
    check_delta,
    hartley_transform,
    normalised_camera_scale,
)
from .fractional import Problem, make_problem


def triangulation_problem(cameras, points, delta, norm: str = "linf") -> Problem:
    """The :class:`Problem` for one 3D point ``X = x`` (world coordinates) seen in ``m`` cameras.

    Args:
        cameras: ``(m, 3, 4)`` projection matrices (pixels).
        points: ``(m, 2)`` observed image points (pixels), ``points[i]`` in ``cameras[i]``.
        delta: reprojection threshold in pixels.
        norm: ``"linf"`` (LP) or ``"l2"`` (SOCP).

    Raises:
        ValueError: on non-finite input, mismatched lengths, a camera with a singular left 3x3 block
            (named by index), or fewer than ``n + 1 = 4`` cameras.
    """
    cameras = as_finite_array(cameras, "cameras", (None, 3, 4))
    points = as_finite_array(points, "points", (None, 2))
    m = cameras.shape[0]
    if points.shape[0] != m:
        raise ValueError(f"cameras and points must have the same length, got {m} and {points.shape[0]}")
    if m < 4:
        raise ValueError(f"cameras: need at least n + 1 = 4 views to triangulate a 3D point, got {m}")
    delta = check_delta(delta)
    scale = normalised_camera_scale(cameras[:, :, :3], "cameras")
    T = hartley_transform(points, "points", allow_degenerate=True)
    P = np.einsum("ab,mbc->mac", T, cameras * scale[:, None, None])
    uv = apply_similarity(T, points)
    A = P[:, :2, :3] - uv[:, :, None] * P[:, 2:3, :3]
    b = P[:, :2, 3] - uv * P[:, 2:3, 3]
    c = P[:, 2, :3]
    d = P[:, 2, 3]
    s = T[0, 0]
    return make_problem(
        A,
        b,
        c,
        d,
        delta=delta * s,
        norm=norm,
        kind="triangulation",
        residual_scale=np.full(m, 1.0 / s),
        aux={"T": T},
    )


def triangulation_1d_problem(centers, bearings_deg, delta_deg, norm: str = "linf") -> Problem:
    """The :class:`Problem` for a 2D point seen by ``m`` calibrated 1D cameras (angular residuals).

    Args:
        centers: ``(m, 2)`` camera centres ``p_i``.
        bearings_deg: ``(m,)`` measured bearing ``theta_i`` of the point from ``p_i``, in degrees
            (counter-clockwise from the x axis).
        delta_deg: angular threshold in degrees, in ``(0, 90)``.
        norm: ``"linf"`` or ``"l2"`` (identical for ``k = 1``).

    Raises:
        ValueError: on non-finite input, mismatched lengths, ``delta_deg`` outside ``(0, 90)`` or
            fewer than ``n + 1 = 3`` cameras.
    """
    centers = as_finite_array(centers, "centers", (None, 2))
    bearings = as_finite_array(bearings_deg, "bearings_deg", (None,))
    m = centers.shape[0]
    if bearings.shape[0] != m:
        raise ValueError(f"centers and bearings_deg must have the same length, got {m} and {bearings.shape[0]}")
    if m < 3:
        raise ValueError(f"centers: need at least n + 1 = 3 cameras for a 2D point, got {m}")
    delta_deg = check_delta(delta_deg, "delta_deg")
    if delta_deg >= 90.0:
        raise ValueError(f"delta_deg must be below 90 degrees, got {delta_deg}")
    theta = np.radians(bearings)
    v = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    normal = np.stack([-np.sin(theta), np.cos(theta)], axis=1)
    A = normal[:, None, :]
    b = -np.sum(normal * centers, axis=1)[:, None]
    c = v
    d = -np.sum(v * centers, axis=1)
    return make_problem(
        A,
        b,
        c,
        d,
        delta=np.tan(np.radians(delta_deg)),
        norm=norm,
        kind="triangulation_1d",
        angular=True,
    )
