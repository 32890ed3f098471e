"""Structure and motion with known camera rotations (the paper's main application, section 4).

Camera ``i`` has a known left 3x3 block ``Q_i`` (rotation, ``K R`` or ``P_i[:, :3]``) and an unknown
translation ``t_i``; point ``j`` is an unknown ``X_j``. Observation ``(i, j)`` at ``(u, v)`` has residual

    r(X_j, t_i) = || (q1^T X_j + t_1 - u (q3^T X_j + t_3),  q2^T X_j + t_2 - v (q3^T X_j + t_3)) ||_p
                  / (q3^T X_j + t_3)

with ``q1, q2, q3`` the rows of ``Q_i``, plus the depth bounds ``lower <= q3^T X_j + t_3 <= upper``.
Unknowns: ``x = (X_0, ..., X_{P-1}, t_1, ..., t_{C-1})`` (3 each), gauge ``t_0 = 0``; the depth bounds
fix the scale. Each observation touches ``q = 6`` columns ``(X_j, t_i)``, with local rows
``A = [[q1 - u q3, e1 - u e3], [q2 - v q3, e2 - v e3]]``, ``b = 0``, ``c = (q3, e3)``, ``d = 0``
(camera 0 has no translation columns: they point at column 0 with zero coefficients).

Conditioning (metric depths and a Hartley normalisation, without which the first-order solvers
stall): each camera is multiplied by ``sign(det Q_i) / ||q3_i||`` so that
``q3^T X + t_3`` is the metric depth and ``depth_bounds`` are in world units; a common Hartley
normalisation ``T`` of all image points is applied (``Q_i <- T Q_i``, ``uv <- T uv``), so internal
``delta = delta_px s`` and ``residual_scale = 1 / s``. The translation unknowns are therefore
``t'_i = s_i T t_i`` for the translation ``t_i`` of the camera ``[Q_i | t_i]`` in the caller's units;
:func:`decode_known_rotation` and :func:`known_rotation_x` convert between the two.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .fractional import NORMS, Problem, assemble_problem
from .normalise import (
    apply_similarity,
    as_finite_array,
    as_index_array,
    camera_scale,
    check_delta,
    hartley_transform,
    is_concrete,
    normalised_camera_scale,
    similarity,
)


def known_rotation_problem(
    cameras,
    cam_idx,
    point_idx,
    uv,
    delta_px,
    norm: str = "linf",
    depth_bounds: tuple[float, float] = (0.1, 100.0),
    depth_weight: float = 1.0,
    num_points: int | None = None,
) -> Problem:
    """The block-sparse :class:`Problem` for known-rotation structure and motion.

    Traceable in its float inputs (``cameras``, ``uv``, ``delta_px``); the indices fix the structure and must be
    concrete. Concrete float inputs are checked first.

    Args:
        cameras: ``(C, 3, 4)`` cameras; only ``cameras[:, :, :3]`` (the known ``Q_i``) is used.
        cam_idx: ``(N,)`` camera index of each observation, in ``[0, C)``.
        point_idx: ``(N,)`` point index of each observation, in ``[0, num_points)``.
        uv: ``(N, 2)`` observed image points (pixels).
        delta_px: reprojection threshold in pixels.
        norm: ``"linf"`` (LP) or ``"l2"`` (SOCP).
        depth_bounds: ``(lower, upper)`` on the depth ``q3^T X + t_3`` of every observation, in the
            units of the world coordinates (after the unit-``q3`` scaling of each camera).
        depth_weight: weight of the depth rows relative to the residual rows.
        num_points: number of points ``P`` (default ``max(point_idx) + 1``).

    Raises:
        ValueError: on non-finite input, mismatched lengths, indices out of range, a point or a camera
            without observations, a camera with a singular ``Q_i``, or bad depth bounds.
    """
    if norm not in NORMS:
        raise ValueError(f"norm must be one of {NORMS}, got {norm!r}")
    num_cameras, N = jnp.shape(cameras)[0], jnp.shape(uv)[0]
    if is_concrete(cameras, uv, delta_px):
        cameras = as_finite_array(cameras, "cameras", (None, 3, 4))
        uv = as_finite_array(uv, "uv", (None, 2))
        check_delta(delta_px, "delta_px")
        normalised_camera_scale(cameras[:, :, :3], "cameras")
        hartley_transform(uv, "uv", allow_degenerate=True)
    cam_idx, point_idx, P = _checked_indices(num_cameras, N, cam_idx, point_idx, num_points)
    lower, upper = (float(v) for v in depth_bounds)
    if not (np.isfinite(lower) and np.isfinite(upper) and 0 <= lower < upper):
        raise ValueError(f"depth_bounds must be finite with 0 <= lower < upper, got {depth_bounds!r}")
    if not (np.isfinite(depth_weight) and depth_weight > 0):
        raise ValueError(f"depth_weight must be positive, got {depth_weight}")
    t_base = 3 * P + 3 * (cam_idx - 1)
    t_cols = np.where(cam_idx[:, None] > 0, t_base[:, None] + np.arange(3), 0)
    cols = np.concatenate([3 * point_idx[:, None] + np.arange(3), t_cols], axis=1)
    n = 3 * P + 3 * (num_cameras - 1)
    if n >= np.iinfo(np.int32).max:
        raise ValueError(f"too many unknowns for int32 column indices: {n}")
    arrays = _known_rotation(cameras, jnp.asarray(cam_idx), uv, delta_px)
    A, c, delta, scale, T, cam_scale = arrays
    return assemble_problem(
        A,
        jnp.zeros((N, 2), A.dtype),
        c,
        jnp.zeros(N, A.dtype),
        delta=delta,
        norm=norm,
        kind="known_rotation",
        cols=cols,
        n=n,
        residual_scale=jnp.full(N, 1.0, A.dtype) / scale,
        depth_lower=jnp.full(N, lower, A.dtype),
        depth_upper=jnp.full(N, upper, A.dtype),
        depth_weight=depth_weight,
        aux={"T": T, "Q": jnp.asarray(cameras)[:, :, :3], "camera_scale": cam_scale, "num_points": np.int64(P)},
    )


def _checked_indices(num_cameras: int, N: int, cam_idx, point_idx, num_points):
    """``(cam_idx, point_idx, P)`` as int arrays; ValueError for out-of-range indices and points or cameras without
    observations."""
    if num_cameras < 1:
        raise ValueError("cameras must hold at least one camera")
    if N < 1:
        raise ValueError("uv must hold at least one observation")
    cam_idx = as_index_array(cam_idx, "cam_idx", N, num_cameras)
    if num_points is not None and (int(num_points) != num_points or num_points < 1):
        raise ValueError(f"num_points must be a positive integer, got {num_points!r}")
    point_idx = as_index_array(point_idx, "point_idx", N, None if num_points is None else int(num_points))
    P = int(point_idx.max()) + 1 if num_points is None else int(num_points)
    seen_points = np.bincount(point_idx, minlength=P)
    if np.any(seen_points == 0):
        raise ValueError(f"point_idx: point {int(np.flatnonzero(seen_points == 0)[0])} is never observed")
    seen_cameras = np.bincount(cam_idx, minlength=num_cameras)
    if np.any(seen_cameras == 0):
        raise ValueError(f"cam_idx: camera {int(np.flatnonzero(seen_cameras == 0)[0])} observes no point")
    return cam_idx, point_idx, P


@jax.jit
def _known_rotation(cameras, cam_idx, uv, delta_px):
    """``(A, c, delta, s, T, camera_scale)`` of the module docstring's rows (``jnp``)."""
    cameras, uv = jnp.asarray(cameras), jnp.asarray(uv)
    dtype = jnp.result_type(cameras.dtype, uv.dtype, float)
    cameras, uv = cameras.astype(dtype), uv.astype(dtype)
    Q = cameras[:, :, :3]
    cam_scale = camera_scale(Q)
    T = similarity(uv, allow_degenerate=True)
    Qo = jnp.einsum("ab,cbd->cad", T, Q * cam_scale[:, None, None])[cam_idx]
    uvn = apply_similarity(T, uv)
    u, v = uvn[:, 0], uvn[:, 1]
    has_t = (cam_idx > 0).astype(dtype)
    zero = jnp.zeros_like(u)
    e1 = jnp.stack([has_t, zero, -u * has_t], axis=1)
    e2 = jnp.stack([zero, has_t, -v * has_t], axis=1)
    row_u = jnp.concatenate([Qo[:, 0] - u[:, None] * Qo[:, 2], e1], axis=1)
    row_v = jnp.concatenate([Qo[:, 1] - v[:, None] * Qo[:, 2], e2], axis=1)
    c = jnp.concatenate([Qo[:, 2], jnp.stack([zero, zero, has_t], axis=1)], axis=1)
    s = T[0, 0]
    return jnp.stack([row_u, row_v], axis=1), c, jnp.asarray(delta_px, dtype) * s, s, T, cam_scale


def _sizes(problem: Problem) -> tuple[int, int]:
    num_cameras = problem.aux["Q"].shape[-3]
    num_points = (problem.n - 3 * (num_cameras - 1)) // 3
    return num_points, num_cameras


def decode_known_rotation(problem: Problem, x) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``(points (P, 3), translations (C, 3))`` from ``x`` of a single known-rotation problem.

    ``translations[i]`` is the translation of camera ``[Q_i | t_i]`` in the caller's units
    (``Q_i = cameras[i][:, :3]``), ``t_i = T^{-1} t'_i / s_i``; ``translations[0] = 0`` (gauge).
    """
    num_points, num_cameras = _sizes(problem)
    x = jnp.asarray(x)
    points = x[: 3 * num_points].reshape(num_points, 3)
    t_norm = jnp.concatenate([jnp.zeros((1, 3), x.dtype), x[3 * num_points :].reshape(num_cameras - 1, 3)])
    T_inv = jnp.linalg.inv(problem.aux["T"])
    translations = (t_norm @ T_inv.T) / problem.aux["camera_scale"][:, None]
    return points, translations


def known_rotation_x(problem: Problem, points, translations) -> jnp.ndarray:
    """The unknown vector ``x`` of a single known-rotation problem for a model in the caller's units.

    The model (cameras ``[Q_i | t_i]``, points ``X_j``) is first moved to the gauge ``t_0 = 0`` by the
    world translation ``X <- X + a``, ``t_i <- t_i - Q_i a`` with ``a = Q_0^{-1} t_0`` (projections and
    depths unchanged), then ``t'_i = s_i T t_i``.
    """
    num_points, num_cameras = _sizes(problem)
    points = as_finite_array(points, "points", (num_points, 3))
    translations = as_finite_array(translations, "translations", (num_cameras, 3))
    Q = np.asarray(problem.aux["Q"])
    T = np.asarray(problem.aux["T"])
    scale = np.asarray(problem.aux["camera_scale"])
    shift = np.linalg.solve(Q[0], translations[0])
    points = points + shift
    translations = translations - Q @ shift
    t_norm = scale[:, None] * (translations @ T.T)
    return jnp.asarray(np.concatenate([points.reshape(-1), t_norm[1:].reshape(-1)]))


def known_rotation_observations(problem: Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(Q (C, 3, 3), cam_idx (N,), point_idx (N,), uv (N, 2))`` of a single known-rotation problem: the caller's
    ``cameras[:, :, :3]`` and observations (pixels), read back from its rows (numpy, the inverse of the builder).

    Row ``u`` of observation ``k`` holds ``Qo_0 - u Qo_2`` on its point columns, ``Qo = s_i T Q_i`` of its camera, so
    ``u = -(row - Qo_0) . Qo_2 / ||Qo_2||^2``; the camera is the one whose translation columns the row holds (camera 0
    has none), and the pixels are ``T^{-1} (u, v, 1)``.
    """
    num_points, _ = _sizes(problem)
    host = jax.device_get(problem)
    cols, A = np.asarray(host.cols), np.asarray(host.A)
    Q, T, scale = (np.asarray(host.aux[key]) for key in ("Q", "T", "camera_scale"))
    has_t = np.any(A[:, :, 3:] != 0, axis=(1, 2))
    cam_idx = np.where(has_t, (cols[:, 3] - 3 * num_points) // 3 + 1, 0).astype(np.int64)
    Qo = np.einsum("ab,cbd->cad", T, Q * scale[:, None, None])[cam_idx]
    q3 = Qo[:, 2]
    uv_n = np.stack(
        [-np.einsum("nq,nq->n", A[:, r, :3] - Qo[:, r], q3) / np.einsum("nq,nq->n", q3, q3) for r in (0, 1)], axis=1
    )
    uv = (np.concatenate([uv_n, np.ones((len(uv_n), 1))], axis=1) @ np.linalg.inv(T).T)[:, :2]
    return Q, cam_idx, (cols[:, 0] // 3).astype(np.int64), uv
