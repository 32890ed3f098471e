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

import functools

import jax
import jax.numpy as jnp

from .fractional import NORMS, Problem, assemble_problem
from .normalise import (
    apply_similarity,
    as_finite_array,
    camera_scale,
    check_delta,
    hartley_transform,
    is_concrete,
    normalised_camera_scale,
    similarity,
)


def _check_norm(norm: str) -> None:
    if norm not in NORMS:
        raise ValueError(f"norm must be one of {NORMS}, got {norm!r}")


def triangulation_problem(cameras, points, delta, norm: str = "linf") -> Problem:
    """The :class:`Problem` for one 3D point ``X = x`` (world coordinates) seen in ``m`` cameras.

    Traceable in its float inputs (cameras, points and ``delta`` under ``jit``, ``vmap`` or ``grad``); concrete
    inputs are checked first.

    Args:
        cameras: ``(m, 3, 4)`` projection matrices (pixels).
        points: ``(m, 2)`` observed image points (pixels), ``points[i]`` in ``cameras[i]``.
        delta: reprojection threshold in pixels.
        norm: ``"linf"`` (LP) or ``"l2"`` (SOCP).

    Raises:
        ValueError: (concrete inputs) on non-finite input, mismatched lengths, a camera with a singular left 3x3
            block (named by index), or fewer than ``n + 1 = 4`` cameras.
    """
    _check_norm(norm)
    if is_concrete(cameras, points, delta):
        cameras = as_finite_array(cameras, "cameras", (None, 3, 4))
        points = as_finite_array(points, "points", (None, 2))
        m = cameras.shape[0]
        if points.shape[0] != m:
            raise ValueError(f"cameras and points must have the same length, got {m} and {points.shape[0]}")
        if m < 4:
            raise ValueError(f"cameras: need at least n + 1 = 4 views to triangulate a 3D point, got {m}")
        check_delta(delta)
        normalised_camera_scale(cameras[:, :, :3], "cameras")
        hartley_transform(points, "points", allow_degenerate=True)
    elif jnp.shape(cameras)[1:] != (3, 4) or jnp.shape(points) != (jnp.shape(cameras)[0], 2):
        raise ValueError(
            f"cameras must be (m, 3, 4) and points (m, 2), got {jnp.shape(cameras)} and {jnp.shape(points)}"
        )
    return _triangulation(cameras, points, delta, norm=norm)


@functools.partial(jax.jit, static_argnames="norm")
def _triangulation(cameras, points, delta, *, norm: str) -> Problem:
    """The formula of the module docstring (``jnp``)."""
    cameras, points = jnp.asarray(cameras), jnp.asarray(points)
    dtype = jnp.result_type(cameras.dtype, points.dtype, float)
    cameras, points = cameras.astype(dtype), points.astype(dtype)
    m = cameras.shape[0]
    T = similarity(points, allow_degenerate=True)
    P = jnp.einsum("ab,mbc->mac", T, cameras * camera_scale(cameras[:, :, :3])[:, None, None])
    uv = apply_similarity(T, points)
    s = T[0, 0]
    return assemble_problem(
        P[:, :2, :3] - uv[:, :, None] * P[:, 2:3, :3],
        P[:, :2, 3] - uv * P[:, 2:3, 3],
        P[:, 2, :3],
        P[:, 2, 3],
        delta=jnp.asarray(delta, dtype) * s,
        norm=norm,
        kind="triangulation",
        residual_scale=jnp.full(m, 1.0, dtype) / s,
        aux={"T": T},
    )


def triangulation_1d_problem(centers, bearings_deg, delta_deg, norm: str = "linf") -> Problem:
    """The :class:`Problem` for a 2D point seen by ``m`` calibrated 1D cameras (angular residuals).

    Traceable in its float inputs; concrete inputs are checked first.

    Args:
        centers: ``(m, 2)`` camera centres ``p_i``.
        bearings_deg: ``(m,)`` measured bearing ``theta_i`` of the point from ``p_i``, in degrees
            (counter-clockwise from the x axis).
        delta_deg: angular threshold in degrees, in ``(0, 90)``.
        norm: ``"linf"`` or ``"l2"`` (identical for ``k = 1``).

    Raises:
        ValueError: (concrete inputs) on non-finite input, mismatched lengths, ``delta_deg`` outside ``(0, 90)``
            or fewer than ``n + 1 = 3`` cameras.
    """
    _check_norm(norm)
    if is_concrete(centers, bearings_deg, delta_deg):
        centers = as_finite_array(centers, "centers", (None, 2))
        bearings = as_finite_array(bearings_deg, "bearings_deg", (None,))
        m = centers.shape[0]
        if bearings.shape[0] != m:
            raise ValueError(f"centers and bearings_deg must have the same length, got {m} and {bearings.shape[0]}")
        if m < 3:
            raise ValueError(f"centers: need at least n + 1 = 3 cameras for a 2D point, got {m}")
        if check_delta(delta_deg, "delta_deg") >= 90.0:
            raise ValueError(f"delta_deg must be below 90 degrees, got {delta_deg}")
    return _triangulation_1d(centers, bearings_deg, delta_deg, norm=norm)


@functools.partial(jax.jit, static_argnames="norm")
def _triangulation_1d(centers, bearings_deg, delta_deg, *, norm: str) -> Problem:
    centers = jnp.asarray(centers)
    dtype = jnp.result_type(centers.dtype, float)
    theta = jnp.radians(jnp.asarray(bearings_deg, dtype))
    v = jnp.stack([jnp.cos(theta), jnp.sin(theta)], axis=1)
    normal = jnp.stack([-jnp.sin(theta), jnp.cos(theta)], axis=1)
    return assemble_problem(
        normal[:, None, :],
        -jnp.sum(normal * centers, axis=1)[:, None],
        v,
        -jnp.sum(v * centers, axis=1),
        delta=jnp.tan(jnp.radians(jnp.asarray(delta_deg, dtype))),
        norm=norm,
        kind="triangulation_1d",
        angular=True,
    )
