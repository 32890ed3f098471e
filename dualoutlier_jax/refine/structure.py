"""Structure and motion: full cameras and all points by Levenberg-Marquardt whose steps eliminate the points
(3x3 blocks) onto the reduced camera system (:mod:`dualoutlier_jax.solvers.schur`); and the linear triangulation
that starts it."""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..problems.normalise import as_finite_array, as_index_array, hartley_transform, normalised_camera_scale
from ..solvers import schur
from ..solvers.precision import require_x64
from .common import StructureRefineResult, _inlier_mask, _outcome, rodrigues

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
