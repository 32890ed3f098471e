"""The host finishes of the SOCPs: Newton's method on the KKT system of the identified active cones (numpy).

For cones ``h_i(x) = ||A_i x + b_i|| - delta (c_i^T x + d_i)``: :func:`finish_socp_feasibility` solves
``min_{x, s >= 0} s`` s.t. ``h_i(x) <= s`` on the cones named by approximate duals, :func:`finish_socp_l1` the
weighted L1 program ``min_x sum_i u_i max(0, h_i(x))`` with violated / boundary / satisfied classes. Each reclassifies
the cones until the conditions hold, and accepts its answer only with the certificate of :mod:`.checks`
(stationarity, the duals' signs, the gap). Results are ``(x, value, z, w, ok, message)``.
"""

from __future__ import annotations

import numpy as np

from .checks import CLASSIFY_TOL, CONE_STATIONARITY_TOL, gap_ok, newton_converged


def _socp_failed(x0: np.ndarray, M: int, k: int, message: str):
    """The ``(x, s, z, w, ok, message)`` result of an SOCP finish that gave up (the start point, no duals)."""
    return x0, np.nan, np.zeros(M), np.zeros((M, k)), False, message


def _socp_consistent(x: np.ndarray, M: int, k: int):
    """The ``(x, s, z, w, ok, message)`` result of a point inside every cone: value 0, zero duals."""
    return x, 0.0, np.zeros(M), np.zeros((M, k)), True, ""


def _cone_parts(A_rows: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, delta: float, x: np.ndarray):
    """``(u, ||u||, h)`` of every cone at ``x``: ``u_i = A_i x + b_i`` (``A_rows = A.reshape(M k, n)``) and
    ``h_i = ||u_i|| - delta (c_i^T x + d_i)``."""
    u = (A_rows @ x).reshape(b.shape) + b
    norm = np.linalg.norm(u, axis=1)
    return u, norm, norm - delta * (c @ x + d)


def _cone_norm_gradients(A_act: np.ndarray, uhat: np.ndarray) -> np.ndarray:
    """``A_i^T uhat_i`` ``(a, n)``: the gradients of the cone norms ``||A_i x + b_i||``."""
    return np.matmul(uhat[:, None, :], A_act)[:, 0, :]


def _cone_newton_terms(A_act: np.ndarray, uhat: np.ndarray, weight: np.ndarray, norm_act: np.ndarray):
    """``A_i^T uhat_i`` ``(a, n)`` and ``sum_i weight_i / ||u_i|| A_i^T (I - uhat_i uhat_i^T) A_i`` ``(n, n)``,
    the gradient and Hessian pieces of the cone norms ``||u_i|| = ||A_i x + b_i||`` (``uhat_i = u_i / ||u_i||``)."""
    n = A_act.shape[2]
    grad_u = _cone_norm_gradients(A_act, uhat)
    projected = A_act - uhat[:, :, None] * grad_u[:, None, :]
    hessian = (A_act * (weight / norm_act)[:, None, None]).reshape(-1, n).T @ projected.reshape(-1, n)
    return grad_u, hessian


def finish_socp_feasibility(
    A: np.ndarray,
    b: np.ndarray,
    c: np.ndarray,
    d: np.ndarray,
    delta: float,
    x0: np.ndarray,
    z0: np.ndarray,
    rounds: int | None = None,
    newton_steps: int = 30,
) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, bool, str]:
    """Exact finish of ``min_{x, s >= 0} s`` s.t. ``||A_i x + b_i|| <= delta (c_i^T x + d_i) + s`` (cones only).

    On a guessed support ``S`` (cones with large approximate dual ``z0``) the KKT system of the
    restricted program with every cone of ``S`` tight,

        sum_S z_i (A_i^T u_i / ||u_i|| - delta c_i) = 0,   1^T z_S = 1,   ||u_i|| - t_i = s  (i in S),

    is solved by Newton's method from ``x0``. Cones with a negative multiplier leave ``S``, the most
    violated cone joins it, and a support of more than ``n + 1`` cones that leaves a gap loses one by a
    Caratheodory step on the multipliers, for at most ``rounds`` (default ``4 (n + 1)``) changes of ``S``.
    The result is verified: ``z >= 0``, every cone within ``s``, zero stationarity and the primal-dual
    gap. Returns ``(x, s, z, w, ok, message)`` with ``w`` in the certificate's sign
    convention (``w_i = -z_i u_i / ||u_i||``). Arrays are dense: ``A (M, k, n)``, ``c (M, n)``.

    One function on purpose: one active-set loop whose support, multipliers and Newton state every round updates.
    """
    M, k, n = A.shape
    rounds = 4 * (n + 1) if rounds is None else int(rounds)
    x = np.asarray(x0, float).copy()
    z0 = np.clip(np.asarray(z0, float), 0.0, None)

    A_rows = A.reshape(M * k, n)

    def parts(x):
        return _cone_parts(A_rows, b, c, d, delta, x)

    u, norm, h = parts(x)
    if h.max() <= 0:
        return _socp_consistent(x, M, k)
    total = z0.sum()
    S = np.flatnonzero(z0 > 1e-3 * total) if total > 0 else np.array([int(np.argmax(h))])
    scale = np.abs(A).max() + delta * np.abs(c).max() + 1e-300
    strict, done_rounds = False, 0
    while done_rounds < rounds:
        if S.size == 0:
            S = np.array([int(np.argmax(h))])
        if not strict:
            zs = z0[S] / z0[S].sum() if z0[S].sum() > 0 else np.full(S.size, 1.0 / S.size)
        s = float(h[S].max())
        previous = np.inf
        for _ in range(newton_steps):
            u, norm, h = parts(x)
            if np.any(norm[S] <= 0):
                return _socp_failed(x0, M, k, "zero numerator on the support")
            uhat = u[S] / norm[S][:, None]
            grad_u, H = _cone_newton_terms(A[S], uhat, zs, norm[S])
            grads = grad_u - delta * c[S]
            F = np.concatenate([grads.T @ zs, [1.0 - zs.sum()], h[S] - s])
            size = S.size
            J = np.zeros((n + 1 + size, n + 1 + size))
            J[:n, :n] = H
            J[:n, n + 1 :] = grads.T
            J[n, n + 1 :] = -1.0
            J[n + 1 :, :n] = grads
            J[n + 1 :, n] = -1.0
            step = np.linalg.lstsq(J, -F, rcond=None)[0]
            x = x + step[:n]
            s = s + step[n]
            zs = zs + step[n + 1 :]
            if newton_converged(step, x, previous, strict):
                break
            previous = float(np.abs(step).max())
        u, norm, h = parts(x)
        s = float(h[S].max())
        negative = zs < -1e-12
        violated = h > s + 1e-12 * (1.0 + abs(s))
        if s <= 0 and h.max() <= 0:
            return _socp_consistent(x, M, k)
        if negative.any():
            S = S[~negative]
            strict, done_rounds = False, done_rounds + 1
            continue
        if violated.any():
            S = np.union1d(S, [int(np.argmax(np.where(violated, h, -np.inf)))])  # the most violated cone joins
            z0 = z0.copy()
            z0[S] = np.maximum(z0[S], 1e-3 * total)
            strict, done_rounds = False, done_rounds + 1
            continue
        if not strict:
            strict = True  # the support settled: Newton once more on it, to full precision
            continue
        z = np.zeros(M)
        z[S] = np.clip(zs, 0.0, None)
        uhat = u[S] / norm[S][:, None]
        grads = _cone_norm_gradients(A[S], uhat) - delta * c[S]
        stationarity = np.abs(z[S] @ grads).max()
        dual = float(z[S] @ (np.sum(b[S] * uhat, axis=1) - delta * d[S]))
        value = max(0.0, float(h.max()))
        if not gap_ok(value, dual) and S.size > n + 1:
            # More than n + 1 tight cones over-determine (x, s): Newton's least-squares point leaves a gap.
            # A Caratheodory step on the multipliers (a null vector of [grads^T; 1^T], stationarity kept)
            # drops one cone; Newton then runs on the smaller support.
            # With stationarity, gap = sum_S z_i (value - h_i): move along the sign that does not raise it.
            zs = z[S]
            while S.size > n + 1:
                null = np.linalg.svd(np.vstack([grads.T, np.ones(S.size)]))[2][-1]  # 1^T null = 0: both signs
                null = null if null @ (value - h[S]) <= 0 else -null
                shrink = null < 0
                t = float(np.min(zs[shrink] / -null[shrink]))
                zs = np.clip(zs + t * null, 0.0, None)
                keep = np.ones(S.size, bool)
                keep[np.argmin(zs)] = False
                S, zs, grads = S[keep], zs[keep], grads[keep]
            z0 = z0.copy()
            z0[S] = zs * max(total, 1e-300) / zs.sum()
            strict, done_rounds = False, done_rounds + 1
            continue
        if stationarity > CONE_STATIONARITY_TOL * scale or not gap_ok(value, dual):
            return _socp_failed(x0, M, k, "Newton did not converge")
        w = np.zeros((M, k))
        w[S] = -z[S][:, None] * uhat
        return x, value, z, w, True, ""
    return _socp_failed(x0, M, k, "support did not settle")


def finish_socp_l1(
    A: np.ndarray,
    b: np.ndarray,
    c: np.ndarray,
    d: np.ndarray,
    delta: float,
    weights: np.ndarray,
    x0: np.ndarray,
    z0: np.ndarray,
    rounds: int = 60,
    newton_steps: int = 30,
) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, bool, str]:
    """Exact finish of ``min_x sum_i u_i max(0, h_i(x))``, ``h_i = ||A_i x + b_i|| - delta (c_i^T x + d_i)``.

    With the cones split into violated ``V`` (``z_i = u_i``), boundary ``B`` and satisfied ones
    (``z_i = 0``), the optimality conditions

        sum_V u_i grad h_i + sum_B z_i grad h_i = 0,   h_i(x) = 0 (i in B)

    are solved by Newton's method from ``x0``; ``B`` starts as the ``n`` cones closest to their
    boundary, those with an approximate dual strictly inside ``(0, u_i)`` first. After each solve the
    worst offender (a boundary multiplier outside ``[0, u_i]``, or a residual of the wrong sign) is
    reclassified, one at a time, and the final result is verified (signs, boxes, stationarity,
    primal-dual gap). Returns ``(x, value, z, w, ok, message)`` with ``w`` in the certificate's sign
    convention.

    One function on purpose: one active-set loop whose sets, multipliers and Newton state every round updates.
    """
    M, k, n = A.shape
    u_w = np.asarray(weights, float)
    x = np.asarray(x0, float).copy()
    z0 = np.asarray(z0, float)

    A_rows = A.reshape(M * k, n)

    def parts(x):
        return _cone_parts(A_rows, b, c, d, delta, x)

    def boundary_values(x, B):
        """``h_i(x)`` on the cones ``B`` only (the line search)."""
        return np.linalg.norm(np.matmul(A[B], x) + b[B], axis=1) - delta * (c[B] @ x + d[B])

    u, norm, h = parts(x)
    inside = (z0 > 1e-3 * u_w) & (z0 < (1.0 - 1e-3) * u_w)
    closeness = np.abs(h) / (norm + delta * np.abs(c @ x + d) + 1e-300)
    B = np.sort(np.argsort(np.where(inside, closeness, closeness + 1.0))[:n])
    V = np.setdiff1d(np.flatnonzero(h > 0), B)
    zb = np.clip(z0[B], 0.0, u_w[B])
    scale = np.abs(A).max() + delta * np.abs(c).max() + 1e-300
    strict, done_rounds = False, 0
    while done_rounds < rounds:
        previous = np.inf
        for _ in range(newton_steps):
            u, norm, h = parts(x)
            act = np.concatenate([V, B])
            if np.any(norm[act] <= 0):
                return _socp_failed(x0, M, k, "zero numerator")
            uhat = u[act] / norm[act][:, None]
            mult = np.concatenate([u_w[V], zb])
            grad_u, H = _cone_newton_terms(A[act], uhat, mult, norm[act])
            grads = grad_u - delta * c[act]
            gB = grads[V.size :]
            F = np.concatenate([grads.T @ mult, h[B]])
            J = np.zeros((n + B.size, n + B.size))
            J[:n, :n] = H
            J[:n, n:] = gB.T
            J[n:, :n] = gB
            step = np.linalg.lstsq(J, -F, rcond=None)[0]
            size0 = np.linalg.norm(F)
            for _ in range(20):
                if (
                    np.linalg.norm(boundary_values(x + step[:n], B)) <= max(size0, 1e-300)
                    or np.abs(step).max() <= 1e-15
                ):
                    break
                step = 0.5 * step
            x = x + step[:n]
            zb = zb + step[n:]
            if newton_converged(step, x, previous, strict):
                break
            previous = float(np.abs(step).max())
        u, norm, h = parts(x)
        size = norm + delta * np.abs(c @ x + d) + 1e-300
        rel = h / size
        in_b = np.zeros(M, bool)
        in_b[B] = True
        in_v = np.zeros(M, bool)
        in_v[V] = True
        scores = np.zeros(M)
        scores[B] = np.maximum(-zb / u_w[B], zb / u_w[B] - 1.0)
        scores[in_v] = np.maximum(-rel[in_v], 0.0)
        sat = ~in_b & ~in_v
        scores[sat] = np.maximum(rel[sat], 0.0)
        worst = int(np.argmax(scores))
        if scores[worst] > CLASSIFY_TOL:
            keep = B != worst
            if in_b[worst]:
                if zb[~keep][0] > u_w[worst]:
                    V = np.union1d(V, [worst])
                B, zb = B[keep], zb[keep]
            else:
                V = np.setdiff1d(V, [worst])
                pos = np.searchsorted(B, worst)
                B = np.insert(B, pos, worst)
                zb = np.insert(zb, pos, u_w[worst] if in_v[worst] else 0.0)
            strict, done_rounds = False, done_rounds + 1
            continue
        if not strict:
            strict = True  # the classification settled: Newton once more on it, to full precision
            continue
        z = np.zeros(M)
        z[V] = u_w[V]
        z[B] = np.clip(zb, 0.0, u_w[B])
        act = np.flatnonzero(z > 0)
        uhat = u[act] / norm[act][:, None]
        stationarity = np.abs(z[act] @ (_cone_norm_gradients(A[act], uhat) - delta * c[act])).max(initial=0.0)
        value = float(np.sum(u_w * np.maximum(h, 0.0)))
        dual = float(z[act] @ (np.sum(b[act] * uhat, axis=1) - delta * d[act]))
        if stationarity > CONE_STATIONARITY_TOL * scale * (1.0 + z.sum()) or not gap_ok(value, dual):
            message = f"Newton did not converge: stationarity {stationarity:.1e}, gap {value - dual:.1e}"
            return _socp_failed(x0, M, k, message)
        w = np.zeros((M, k))
        w[act] = -z[act][:, None] * uhat
        return x, value, z, w, True, ""
    return _socp_failed(x0, M, k, "active sets did not settle")
