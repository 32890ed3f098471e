"""Bundle adjustment on the inliers: homographies, triangulated points, structure and motion.

Every refinement minimises a sum of squared reprojection (transfer) errors in pixels,

    F(theta) = 1/2 sum_i ||r_i(theta)||^2,   r_i in R^2 (pixels),

over the inlier residuals only, and reports

    rms = sqrt(mean_i ||r_i||^2)

before and after (the RMS of the residual vectors' Euclidean norms, as the paper's Table 2). With
Gaussian noise sigma per coordinate and ``d`` free parameters fitted to ``N`` residual vectors, the
expected minimum is ``rms^2 ~ 2 sigma^2 (1 - d / (2N))``.

* :func:`refine_homography`: ``H`` (8 dof) with one-sided transfer error ``r_i = pi(H s_i) - d_i`` in the
  destination image; optimistix Levenberg-Marquardt with a dense QR solve (the Jacobian is ``2m x 8``).
* :func:`refine_point`: one point ``X`` (3 dof) in ``m`` cameras; the same solver (``2m x 3``).
* :func:`refine_structure_and_motion`: full cameras and all points. The Jacobian is never formed as a
  matrix: per observation it has a ``2 x d_c`` camera block and a ``2 x 3`` point block, and each
  Levenberg-Marquardt step eliminates the points with a Schur complement onto the cameras (see
  :func:`_schur_lm`), through :mod:`dualoutlier_jax.solvers.schur`, the code the known-rotation interior point
  solves its Newton systems with. The reduced camera system ``(d_c C) x (d_c C)`` is dense (216 x 216 for the
  dinosaur's 36 cameras), the point blocks are 3x3.

Every refinement runs in float64 and raises :class:`~dualoutlier_jax.Float64Required` when the caller has not
enabled 64-bit floats (the library changes no JAX setting).

Why not optimistix for the large problem: ``optimistix.LevenbergMarquardt`` accepts a matrix-free
``lineax.Normal(lineax.CG(...))`` (its Jacobian is a ``jax.linearize`` operator), but on the dinosaur
(16222 inlier observations, K fixed) unpreconditioned CG on ``J^T J + lambda I`` did not reach
``rtol = 1e-6`` within 50 or 200 iterations (points and cameras live on very different scales), the
linear solve then reported ``max_steps_reached`` and optimistix stopped after one step with the RMS
unchanged (0.4951 px); the exact Schur step converges (to 0.4336 px). The small problems use optimistix.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from .problems.normalise import as_finite_array, as_index_array, hartley_transform, normalised_camera_scale
from .solvers import schur
from .solvers.precision import require_x64
from .status import RESULTS

__all__ = [
    "PointRefineResult",
    "RefineResult",
    "StructureRefineResult",
    "refine_homography",
    "refine_point",
    "refine_structure_and_motion",
    "rms",
    "rodrigues",
    "triangulate_linear",
]


class RefineResult(NamedTuple):
    """Refined homography ``H`` (``dst ~ H src``, Frobenius norm 1, same sign as ``H0``).

    ``status`` (here and in :class:`PointRefineResult`, :class:`StructureRefineResult`) is a
    :class:`~dualoutlier_jax.status.RESULTS` member, the same words for every bundle adjustment (:func:`_outcome`):
    ``optimal`` (converged), ``iteration_limit`` (``max_steps`` first) or ``numerical_error`` (stopped short of
    both: a diverging or stalled Levenberg-Marquardt iteration, or a failed linear solve).
    """

    H: np.ndarray
    rms_before: float
    rms_after: float
    steps: int
    converged: bool
    status: RESULTS
    num_residuals: int


class PointRefineResult(NamedTuple):
    """Refined 3D point ``X`` (world coordinates)."""

    X: np.ndarray
    rms_before: float
    rms_after: float
    steps: int
    converged: bool
    status: RESULTS
    num_residuals: int


class StructureRefineResult(NamedTuple):
    """Refined cameras ``(C, 3, 4)`` (the input's scale per camera) and points ``(P, 3)``.

    ``steps`` counts Levenberg-Marquardt iterations (accepted or rejected trial steps);
    ``num_residuals`` the inlier observations used. Points without inlier observations are returned
    unchanged.
    """

    cameras: np.ndarray
    points: np.ndarray
    rms_before: float
    rms_after: float
    steps: int
    converged: bool
    status: RESULTS
    num_residuals: int


# ----------------------------------------------------------------------------------------------
# small helpers


def rms(residuals) -> jnp.ndarray:
    """``sqrt(mean_i ||r_i||^2)`` for residual vectors ``r (m, 2)``."""
    r = jnp.asarray(residuals)
    return jnp.sqrt(jnp.mean(jnp.sum(r * r, axis=-1)))


def _skew(w: jnp.ndarray) -> jnp.ndarray:
    """``[w]_x`` with ``[w]_x v = w x v``."""
    zero = jnp.zeros_like(w[0])
    return jnp.array([[zero, -w[2], w[1]], [w[2], zero, -w[0]], [-w[1], w[0], zero]])


def rodrigues(w) -> jnp.ndarray:
    """``exp([w]_x) = I + sin(t)/t [w]_x + (1 - cos(t))/t^2 [w]_x^2`` with ``t = ||w||``.

    Differentiable at ``w = 0`` (Taylor coefficients below ``t^2 = 1e-12``, where the series error is
    below float64 precision; the double ``where`` keeps the unused branch's gradient finite).
    """
    w = jnp.asarray(w)
    t2 = jnp.dot(w, w)
    small = t2 < 1e-12
    t2_safe = jnp.where(small, 1.0, t2)
    t = jnp.sqrt(t2_safe)
    a = jnp.where(small, 1.0 - t2 / 6.0, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - t2 / 24.0, (1.0 - jnp.cos(t)) / t2_safe)
    W = _skew(w)
    return jnp.eye(3, dtype=w.dtype) + a * W + b * (W @ W)


def _project(P: jnp.ndarray, X: jnp.ndarray) -> jnp.ndarray:
    """``(P X~)_{1,2} / (P X~)_3`` for one camera and one point."""
    h = P[:, :3] @ X + P[:, 3]
    return h[:2] / h[2]


def _inlier_mask(inliers, length: int, name: str = "inliers") -> np.ndarray:
    """``inliers`` as a bool ``(length,)`` array (None = all), ValueError naming it otherwise."""
    if inliers is None:
        return np.ones(length, bool)
    raw = np.asarray(inliers)
    if raw.shape != (length,):
        raise ValueError(f"{name} must have shape ({length},), got {raw.shape}")
    if raw.dtype.kind == "b":
        return raw.astype(bool)
    if raw.dtype.kind in "iuf" and np.all(np.isin(raw, (0, 1))):
        return raw.astype(bool)
    raise ValueError(f"{name} must be a boolean mask (or 0/1), got dtype {raw.dtype}")


def _outcome(converged: bool, at_step_cap: bool):
    """The ``status`` of every refinement: ``optimal``, ``iteration_limit`` or ``numerical_error``."""
    if converged:
        return RESULTS.optimal
    return RESULTS.iteration_limit if at_step_cap else RESULTS.numerical_error


def _status(result) -> tuple[bool, RESULTS]:
    ok = bool(result.result == optx.RESULTS.successful)
    return ok, _outcome(ok, bool(result.result == optx.RESULTS.nonlinear_max_steps_reached))


def _lm_solver(rtol: float, atol: float) -> optx.LevenbergMarquardt:
    # Small dense problems: QR on the (2m x n) Jacobian. rms_norm keeps the step test scale-free.
    return optx.LevenbergMarquardt(rtol=rtol, atol=atol, norm=optx.rms_norm, linear_solver=lx.QR())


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


# ----------------------------------------------------------------------------------------------
# structure and motion


def _camera_matrix(theta: jnp.ndarray, M0: jnp.ndarray, t0: jnp.ndarray) -> jnp.ndarray:
    """Camera ``i`` from its parameters ``theta_i`` and initial ``[M0 | t0]``.

    * 6 parameters ``(w, dt)``: ``P = [M0 exp([w]_x) | t0 + dt]``. With ``M0 = K R0`` this is
      ``K [R0 exp([w]_x) | ...]``: the rotation is updated, ``K`` stays fixed exactly, without an RQ
      decomposition.
    * 11 parameters ``(w, dt, a)``: additionally ``M = (I + A(a)) M0 exp([w]_x)`` with ``A(a)`` upper
      triangular with a zero last row (5 entries), i.e. ``K <- (I + A) K``: all 5 intrinsics free.
    """
    M = M0 @ rodrigues(theta[:3])
    if theta.shape[0] == 11:
        a = theta[6:]
        zero = jnp.zeros_like(a[0])
        A = jnp.array([[a[0], a[1], a[2]], [zero, a[3], a[4]], [zero, zero, zero]])
        M = (jnp.eye(3, dtype=M.dtype) + A) @ M
    return jnp.concatenate([M, (t0 + theta[3:6])[:, None]], axis=1)


def _rotate(w: jnp.ndarray, X: jnp.ndarray) -> jnp.ndarray:
    """``exp([w]_x) X = X + a (w x X) + b (w x (w x X))`` row-wise (same coefficients as
    :func:`rodrigues`), written without forming matrices (cheap to compile and to vmap)."""
    t2 = jnp.sum(w * w, axis=-1, keepdims=True)
    small = t2 < 1e-12
    t2_safe = jnp.where(small, 1.0, t2)
    t = jnp.sqrt(t2_safe)
    a = jnp.where(small, 1.0 - t2 / 6.0, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - t2 / 24.0, (1.0 - jnp.cos(t)) / t2_safe)
    wx = jnp.cross(w, X)
    return X + a * wx + b * jnp.cross(w, wx)


def _obs_residuals(theta, X, M0, t0, uv):
    """Row-wise residuals ``pi(P(theta_k) X~_k) - uv_k`` for ``theta (N, dc)``, ``X (N, 3)``, ``M0 (N, 3, 3)``.

    Same camera as :func:`_camera_matrix`: ``h = (I + A) M0 exp([w]_x) X + t0 + dt``.
    """
    h = jnp.einsum("nij,nj->ni", M0, _rotate(theta[:, :3], X))
    if theta.shape[1] == 11:
        a = theta[:, 6:]
        h = h + jnp.stack(
            [
                a[:, 0] * h[:, 0] + a[:, 1] * h[:, 1] + a[:, 2] * h[:, 2],
                a[:, 3] * h[:, 1] + a[:, 4] * h[:, 2],
                jnp.zeros_like(h[:, 0]),
            ],
            axis=1,
        )
    h = h + t0 + theta[:, 3:6]
    return h[:, :2] / h[:, 2:3] - uv


def _obs_jacobians(theta, X, M0, t0, uv):
    """Row-wise Jacobian blocks ``(r (N, 2), A (N, 2, dc), B (N, 2, 3))`` by one forward-mode pass per
    column (row ``k`` of the residual depends on row ``k`` of the inputs only)."""
    dc = theta.shape[1]
    n = dc + 3
    f = lambda z: _obs_residuals(z[:, :dc], z[:, dc:], M0, t0, uv)
    z = jnp.concatenate([theta, X], axis=1)
    eye = jnp.eye(n, dtype=z.dtype)
    r, lin = jax.linearize(f, z)
    cols = jax.vmap(lambda e: lin(jnp.broadcast_to(e, z.shape)))(eye)  # (n, N, 2)
    J = jnp.moveaxis(cols, 0, -1)  # (N, 2, n)
    return r, J[:, :, :dc], J[:, :, dc:]


# Damping floors, relative to the largest diagonal entry of the camera (V) and point (U) blocks of J^T J. The
# camera parameters (rotation in radians, translation in scene units) have diagonal entries many orders of magnitude
# apart, so a floor of 1e-12 of the largest entry outweighs the curvature of the smallest ones and makes the
# iteration crawl along them (no dinosaur bundle adjustment met its convergence test in 200 steps); 1e-20 only guards
# against exact zeros.
CAMERA_DAMPING_FLOOR = 1e-20
POINT_DAMPING_FLOOR = 1e-12


class _LMState(NamedTuple):
    theta: jnp.ndarray  # (C, dc)
    X: jnp.ndarray  # (P, 3)
    cost: jnp.ndarray
    lam: jnp.ndarray
    nu: jnp.ndarray
    step: jnp.ndarray
    done: jnp.ndarray
    converged: jnp.ndarray


def _residuals(theta, X, data):
    """``(N, 2)`` residuals of every observation, times its weight (1 for an inlier, 0 for the others; 0 exactly, even
    where an unused observation's projection is not finite)."""
    M0, t0, cam, pt, uv, w = data
    return jnp.where(w[:, None] > 0, _obs_residuals(theta[cam], X[pt], M0[cam], t0[cam], uv) * w[:, None], 0.0)


def _jacobian_rows(theta, X, data, free_cam):
    """``(r (2, N), coef (3 + dc, 2, N))``: the residuals and the Jacobian's rows in :mod:`.solvers.schur`'s layout
    (observations last, the point's 3 columns before the camera's ``dc``), frozen camera parameters' columns 0, and
    the rows of an observation of weight 0 all 0."""
    M0, t0, cam, pt, uv, w = data
    r, A, B = _obs_jacobians(theta[cam], X[pt], M0[cam], t0[cam], uv)  # (N, 2), (N, 2, dc), (N, 2, 3)
    used = w[:, None, None] > 0  # an observation of weight 0 (behind its camera, say) may have rows that are not finite
    coef = jnp.where(used, jnp.concatenate([B, A * free_cam[cam][:, None, :]], axis=2) * w[:, None, None], 0.0)
    return jnp.where(used[:, :, 0], r * w[:, None], 0.0).T, jnp.transpose(coef, (2, 1, 0))


def _damped(blocks, lam, floor):
    """Marquardt's damping of ``(k, k, K)`` blocks: ``blocks + lam diag(blocks) + (1 + lam) f I`` with
    ``f = floor max(diag)``, i.e. ``lam (diag + f) + f`` on the diagonal (``f`` guards exact zeros)."""
    f = floor * (jnp.max(schur.diagonal(blocks)) + 1e-300)
    return schur.regularised(blocks, lam, (1.0 + lam) * f)


def _lm_step(coef, r, layout, free, lam, num_points: int, num_cameras: int):
    """The Levenberg-Marquardt step ``(dX (3, P), dT (dc, C))`` and gradient ``(gX, gT)`` for the Jacobian rows
    ``coef`` and residuals ``r`` (:func:`_jacobian_rows`): ``(J^T J + damping) delta = -J^T r`` with each block of
    ``J^T J`` damped by :func:`_damped`, solved through the reduced camera system (:func:`.solvers.schur.eliminate`,
    Cholesky). A frozen parameter (``free (dc, C)`` 0) has a zero column of ``J``, so its row of the system is
    decoupled; 1 is added to its diagonal (a pivot that no scale of the data can flush to 0), and its step is 0. A
    camera with every parameter frozen, like a point with no observation, gets an identity block."""
    P, C = num_points, num_cameras
    weight = jnp.ones_like(r)
    blocks = schur.normal_blocks(coef, layout, weight, P, C)
    gX, gT = schur.adjoint(coef, layout, r, P, C)
    U = _damped(blocks.U, lam, POINT_DAMPING_FLOOR)
    V = _damped(blocks.V, lam, CAMERA_DAMPING_FLOOR)
    V = V + jnp.eye(V.shape[0], dtype=V.dtype)[:, :, None] * (1.0 - free)[None, :, :]
    f = schur.eliminate(coef, layout, weight, blocks, U, V, "cholesky")
    dX, dT = schur.reduced_solve(f, -gX, -gT)
    return dX, dT, gX, gT


@partial(jax.jit, static_argnames=("num_cameras", "num_points"))
def _schur_lm(
    theta0, X0, data, layout, free_cam, *, num_cameras: int, num_points: int, max_steps: int, ftol: float, xtol: float
):
    """Levenberg-Marquardt with the points eliminated by a Schur complement (one jitted while loop).

    Per observation ``k`` the Jacobian has a ``2 x 3`` point block and a ``2 x d_c`` camera block; the Gauss-Newton
    matrix ``J^T J`` is ``[[U, W], [W^T, V]]`` with ``U`` (3x3 per point) and ``V`` (``d_c x d_c`` per camera) block
    diagonal. Each step (:func:`_lm_step`) damps the blocks, ``U* = U + lambda diag(U)``, ``V* = V + lambda diag(V)``
    (plus a tiny floor), and solves the reduced camera system ``(V* - W^T U*^-1 W) dtheta = -g_c + W^T U*^-1 g_p``,
    then ``dX = U*^-1 (-g_p - W dtheta)`` point by point (:mod:`.solvers.schur`, the interior point's code, dense
    Cholesky on the ``(d_c C)^2`` system). Frozen camera parameters (the gauge) have zero Jacobian columns and take
    no step. Step acceptance uses the gain ratio ``rho = (F - F_new) / (L(0) - L(delta))`` with ``L(0) - L(delta) =
    -g^T delta - ||J delta||^2 / 2``, and Nielsen's update of ``lambda``. Stops when an accepted step lowers ``F`` by
    less than ``ftol F`` or ``||delta|| <= xtol (||x|| + xtol)``, or after ``max_steps`` trial steps.
    """
    C, P = num_cameras, num_points
    free = free_cam.T  # (dc, C), schur's layout

    def cost_of(theta, X):
        r = _residuals(theta, X, data)
        return 0.5 * jnp.sum(r * r)

    def body(s: _LMState) -> _LMState:
        r, coef = _jacobian_rows(s.theta, s.X, data, free_cam)
        dX, dT, gX, gT = _lm_step(coef, r, layout, free, s.lam, P, C)
        Jd = schur.forward(coef, layout, dX, dT)
        pred = -(jnp.sum(gT * dT) + jnp.sum(gX * dX)) - 0.5 * jnp.sum(Jd * Jd)
        dtheta, dX = dT.T, dX.T
        theta_new, X_new = s.theta + dtheta, s.X + dX
        cost_new = cost_of(theta_new, X_new)
        ok = jnp.isfinite(cost_new) & jnp.all(jnp.isfinite(dX)) & jnp.all(jnp.isfinite(dtheta))
        actual = s.cost - cost_new
        rho = jnp.where(pred > 0, actual / jnp.where(pred > 0, pred, 1.0), -1.0)
        accept = ok & (rho > 0) & (actual > 0)
        lam = jnp.where(accept, s.lam * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), s.lam * s.nu)
        nu = jnp.where(accept, 2.0, 2.0 * s.nu)
        step_norm = jnp.sqrt(jnp.sum(dtheta**2) + jnp.sum(dX**2))
        x_norm = jnp.sqrt(jnp.sum(s.theta**2) + jnp.sum(s.X**2))
        small_f = accept & (actual <= ftol * s.cost) & (pred <= ftol * s.cost)
        small_x = step_norm <= xtol * (x_norm + xtol)
        tiny = s.cost <= 1e-30
        conv = small_f | (ok & small_x) | tiny
        gave_up = lam > 1e16
        return _LMState(
            theta=jnp.where(accept, theta_new, s.theta),
            X=jnp.where(accept, X_new, s.X),
            cost=jnp.where(accept, cost_new, s.cost),
            lam=lam,
            nu=nu,
            step=s.step + 1,
            done=conv | gave_up,
            converged=conv,
        )

    def cond(s: _LMState):
        return (~s.done) & (s.step < max_steps)

    cost0 = cost_of(theta0, X0)
    start = cost0 <= 1e-30
    state = _LMState(theta0, X0, cost0, jnp.asarray(1e-3), jnp.asarray(2.0), jnp.asarray(0), start, start)
    state = jax.lax.while_loop(cond, body, state)
    cameras = jax.vmap(_camera_matrix)(state.theta, *data[:2])
    return state, cost0, cameras


def refine_structure_and_motion(
    cameras0,
    cam_idx,
    point_idx,
    uv,
    points0,
    inliers=None,
    *,
    fix_intrinsics: bool = True,
    fix_rotations: bool = False,
    weights=None,
    max_steps: int = 50,
    ftol: float = 1e-8,
    xtol: float = 1e-10,
) -> StructureRefineResult:
    """Bundle adjustment of full cameras and points on the inlier observations (pixels).

    Minimises ``1/2 sum_k ||pi(P_{c_k} X~_{p_k}) - uv_k||^2`` over the inliers ``k``, with
    ``pi(h) = (h_1, h_2) / h_3``. Camera ``i`` starts at ``cameras0[i] = [M_i | t_i]`` (first scaled by
    ``sign(det M_i) / ||m3_i||``, which changes no projection) and is parametrised as in
    :func:`_camera_matrix`: ``[M_i exp([w_i]_x) | t_i + dt_i]`` (6 dof; ``M_i = K_i R_i`` keeps ``K_i``)
    or, with ``fix_intrinsics=False``, ``[(I + A_i) M_i exp([w_i]_x) | t_i + dt_i]`` (11 dof). Points are
    free. Gauge (the similarity, 7 dof): camera 0 is fixed, and so is the component of ``t_1`` along
    which the scale acts most, ``argmax_l |t_1 + M_1 C_0|_l / ||m_1^l||`` (``C_0`` the centre of camera
    0, camera 1 meaning the first other camera with inliers): a scaling of the scene about ``C_0``
    multiplies ``t_1 + M_1 C_0`` by ``1 / s``. With free intrinsics the ambiguity is projective (15 dof);
    fixing ``K_1`` as well removes the plane at infinity (3 dof), so cameras 0 and 1 keep their
    intrinsics and the others get 11 dof. Any remaining null directions (e.g. points seen once) are
    handled by the
    damping. The linear algebra is the Schur complement of :func:`_schur_lm`; nothing of the size of
    the full Jacobian is ever formed.

    The usual initialisation for the known-rotation pipeline: ``points0, t = decode_known_rotation(
    problem, x)`` and ``cameras0 = concatenate([Q, t[:, :, None]], axis=2)`` with ``Q = cameras[:, :, :3]``.

    Args:
        cameras0: ``(C, 3, 4)`` initial cameras (pixels).
        cam_idx, point_idx: ``(N,)`` camera and point index of each observation.
        uv: ``(N, 2)`` observations (pixels).
        points0: ``(P, 3)`` initial points.
        inliers: optional ``(N,)`` bool; only these observations are used.
        fix_intrinsics: keep each camera's ``K`` (6 dof per camera) or free it (11 dof).
        fix_rotations: keep each camera's rotation too (``w = 0``): the known-rotation problem's own least squares,
            over the translations and the points only.
        weights: optional ``(N,)`` non-negative weights of the inliers' squared residuals (one reweighting step of a
            robust loss, say); the RMS figures are then of the weighted residuals.
        max_steps: Levenberg-Marquardt trial steps at most.

    Returns:
        :class:`StructureRefineResult`; cameras are scaled back to the input's scale and sign.

    Raises:
        ValueError: on non-finite or mis-shaped input (naming the argument), mismatched lengths,
            indices out of range, no inlier, or a singular camera.
        Float64Required: when 64-bit floats are disabled in JAX (the steps are solved in float64, as the
            interior point's; the caller enables it, the library does not).
    """
    require_x64("refine_structure_and_motion")
    cameras0 = as_finite_array(cameras0, "cameras0", (None, 3, 4))
    points0 = as_finite_array(points0, "points0", (None, 3))
    uv = as_finite_array(uv, "uv", (None, 2))
    C, P, N = cameras0.shape[0], points0.shape[0], uv.shape[0]
    if C < 1:
        raise ValueError("cameras0 must hold at least one camera")
    if P < 1:
        raise ValueError("points0 must hold at least one point")
    cam_idx = as_index_array(cam_idx, "cam_idx", N, C)
    point_idx = as_index_array(point_idx, "point_idx", N, P)
    mask = _inlier_mask(inliers, N)
    if not mask.any():
        raise ValueError("inliers: no inlier observation")
    if not isinstance(max_steps, (int, np.integer)) or max_steps < 0:
        raise ValueError(f"max_steps must be a non-negative integer, got {max_steps!r}")

    scale = normalised_camera_scale(cameras0[:, :, :3], "cameras0")
    Pn = cameras0 * scale[:, None, None]
    M0, t0 = Pn[:, :, :3], Pn[:, :, 3]
    # Every observation stays in the program with weight 1 (inlier) or 0, so one compile serves every inlier set of
    # a problem's shape (the removal's rounds, then the final adjustment).
    weight = mask.astype(np.float64)
    if weights is not None:
        weights = as_finite_array(weights, "weights", (N,))
        if np.any(weights < 0):
            raise ValueError("weights must be non-negative")
        weight = weight * weights
    dc = 6 if fix_intrinsics else 11
    free = np.ones((C, dc))
    free[0] = 0.0
    if fix_rotations:
        free[:, :3] = 0.0
    seen = np.bincount(cam_idx[mask], minlength=C) > 0
    free[~seen] = 0.0
    others = np.flatnonzero(seen[1:]) + 1
    if others.size:
        # scale gauge: the component of t_i (i the first other camera) that a scaling about C_0 moves
        # most, rows of M_i in metric units
        i = int(others[0])
        centre0 = -np.linalg.solve(M0[0], t0[0])
        lever = (t0[i] + M0[i] @ centre0) / np.linalg.norm(M0[i], axis=1)
        free[i, 3 + int(np.argmax(np.abs(lever)))] = 0.0
        if not fix_intrinsics:
            # plane-at-infinity gauge of the projective ambiguity: K of camera i stays fixed too
            free[i, 6:] = 0.0
    data = (M0, t0, cam_idx.astype(np.int32), point_idx.astype(np.int32), uv, np.sqrt(weight))
    data = tuple(jnp.asarray(a) for a in data)  # residuals times sqrt(weight): squared, the weight
    theta0 = jnp.zeros((C, dc))
    X0 = jnp.asarray(points0)
    state, cost0, cams = _schur_lm(
        theta0,
        X0,
        data,
        schur.make_layout(point_idx, cam_idx, C),
        jnp.asarray(free),
        num_cameras=C,
        num_points=P,
        max_steps=int(max_steps),
        ftol=ftol,
        xtol=xtol,
    )
    used = int(mask.sum())
    before = float(np.sqrt(2.0 * float(cost0) / used))
    after = float(np.sqrt(2.0 * float(state.cost) / used))
    cameras = np.asarray(cams) / scale[:, None, None]
    converged = bool(state.converged)
    status = _outcome(converged, int(state.step) >= max_steps)
    return StructureRefineResult(cameras, np.asarray(state.X), before, after, int(state.step), converged, status, used)


def triangulate_linear(cameras, cam_idx, point_idx, uv, inliers=None, num_points: int | None = None) -> np.ndarray:
    """Linear (DLT) triangulation of every point from its (inlier) observations, ``(P, 3)``.

    Observation ``(i, j)`` at ``(u, v)`` gives the rows ``u p3 - p1`` and ``v p3 - p2`` (``p_l`` the rows of
    the camera scaled by ``sign(det M_i) / ||m3_i||``, and the image points Hartley-normalised for
    conditioning); ``X~_j`` is the eigenvector of the smallest eigenvalue of ``sum_k a_k a_k^T`` (4x4 per
    point, accumulated without forming the stacked system). Points with fewer than 2 observations, or
    at infinity, come back as NaN.
    """
    cameras = as_finite_array(cameras, "cameras", (None, 3, 4))
    uv = as_finite_array(uv, "uv", (None, 2))
    N = uv.shape[0]
    cam_idx = as_index_array(cam_idx, "cam_idx", N, cameras.shape[0])
    point_idx = as_index_array(point_idx, "point_idx", N, num_points)
    mask = _inlier_mask(inliers, N)
    P = int(point_idx.max()) + 1 if num_points is None else int(num_points)
    T = hartley_transform(uv[mask], "uv", allow_degenerate=True)
    Pn = np.einsum("ab,cbd->cad", T, cameras * normalised_camera_scale(cameras[:, :, :3], "cameras")[:, None, None])
    q = uv @ T[:2, :2].T + T[:2, 2]
    cam, pt, q = cam_idx[mask], point_idx[mask], q[mask]
    Po = Pn[cam]
    rows = np.stack([q[:, :1] * Po[:, 2] - Po[:, 0], q[:, 1:] * Po[:, 2] - Po[:, 1]], axis=1)  # (n, 2, 4)
    AtA = np.zeros((P, 4, 4))
    np.add.at(AtA, pt, np.einsum("nki,nkj->nij", rows, rows))
    _, vecs = np.linalg.eigh(AtA)
    Xh = vecs[:, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        X = Xh[:, :3] / Xh[:, 3:]
    few = np.bincount(pt, minlength=P) < 2
    X[few | (np.abs(Xh[:, 3]) < 1e-12)] = np.nan
    return X
