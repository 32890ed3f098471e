"""The host finish of Algorithm 2's L1 LP: an active-set simplex from a PDHG point to an optimal vertex (numpy).

``min_x f(x) = sum_r u_r max(0, G_r x - g_r)``. A crash phase moves ``x0`` to a vertex, adding one row per step by an
exact line minimisation inside the null space of the rows already active. At a vertex with active rows ``A``
(``G_A`` nonsingular, ``G_A x = g_A``) and violated rows ``V``, the duals ``y_V = u_V``, ``y = 0`` on the satisfied
rows and ``G_A^T y_A = -G_V^T u_V`` are optimal iff ``0 <= y_A <= u_A``; otherwise the most violating active row is
released and the exact line minimisation along the edge picks the entering row (a simplex method for L1 fitting).
Rank-deficient ``G`` is handled in an orthonormal basis of its row space (:mod:`.host_rows`). The answer is accepted
only with its certificate (:mod:`.checks`): duals in the box, ``G^T y = 0`` and the gap.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .checks import DUAL_TOL, classify_tol, gap_ok
from .host_rows import FinishResult, has_duplicate_rows, line_min, row_space_coordinates


def finish_l1(G: np.ndarray, g: np.ndarray, u: np.ndarray, x0: np.ndarray, max_pivots: int = 500) -> FinishResult:
    """Exact vertex of ``min_x sum_r u_r max(0, G_r x - g_r)`` from ``x0`` (see module docstring).

    Identical rows are merged first (their weights add up), and the merged duals are handed back
    to the copies greedily up to each copy's weight, which keeps them a vertex of the box.
    """
    G = np.asarray(G, float)
    g = np.asarray(g, float)
    u = np.asarray(u, float)
    rows = np.column_stack([G, g])
    if not has_duplicate_rows(rows):
        return _finish_l1_rows(G, g, u, x0, max_pivots)
    _, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    merged_u = np.bincount(inverse, weights=u, minlength=first.size)
    pol = _finish_l1_rows(G[first], g[first], merged_u, x0, max_pivots)
    if not pol.ok:
        return pol
    y = np.zeros(G.shape[0])
    remaining = pol.y[inverse].copy()
    order = np.argsort(inverse, kind="stable")
    taken = np.zeros(first.size)
    for r in order:
        share = min(u[r], max(remaining[r] - taken[inverse[r]], 0.0))
        y[r] = share
        taken[inverse[r]] += share
    return pol._replace(y=y)


def _finish_l1_rows(G: np.ndarray, g: np.ndarray, u: np.ndarray, x0: np.ndarray, max_pivots: int) -> FinishResult:
    """:func:`finish_l1` on distinct rows, by a working set.

    Most rows are far from their breakpoint at a rough PDHG point, and their class (violated or
    satisfied) is that of the optimum. The vertex method runs on the ``working`` rows nearest to their
    breakpoint only, the others entering as the constant gradient ``c = sum_{violated} u_r G_r``. At the
    working set's optimal vertex every other row is checked: if none changed class, the vertex duals are
    those of the full problem (same violated set, same ``G_A^T y_A``), so it is optimal; otherwise the
    rows that changed class (and the next nearest ones) join the working set and the method goes on
    from the same vertex. Where the working rows alone leave the program unbounded along a ray, the
    outside rows that the ray crosses first join (and the method goes on from the vertex, or crashes
    again from the point reached); with every row working this is the plain vertex method.
    """
    G = np.asarray(G, float)
    g = np.asarray(g, float)
    u = np.asarray(u, float)
    keep = u > 0
    Gr, z, to_x = row_space_coordinates(G, x0, keep)
    Gk, gk, uk = Gr[keep], g[keep], u[keep]
    R, n = Gk.shape
    y_full = np.zeros(G.shape[0])
    if n == 0:
        value = float(np.sum(u * np.maximum(0.0, -g)))
        y_full[keep] = np.where(-gk > 0, uk, 0.0)
        return FinishResult(to_x(z), y_full, value, 0, True)

    def nearest(z, count, exclude):
        """The ``count`` rows outside ``exclude`` nearest to their breakpoint at ``z`` (relative)."""
        closeness = np.abs(Gk @ z - gk) / classify_tol(np.abs(Gk), np.abs(gk), z)
        closeness[exclude] = np.inf
        count = min(count, int(np.sum(~exclude)))
        return np.argpartition(closeness, count - 1)[:count] if count > 0 else np.zeros(0, int)

    working = np.zeros(R, bool)
    working[nearest(z, min(R, max(64, 16 * n)), working)] = True
    active_rows = None
    pivots = 0
    res, tol = Gk @ z - gk, classify_tol(np.abs(Gk), np.abs(gk), z)
    while True:
        if pivots >= max_pivots:
            return FinishResult(x0, y_full, np.nan, pivots, False, f"no optimal vertex after {pivots} pivots")
        idx = np.flatnonzero(working)
        outside_violated = ~working & (res > tol)
        c = Gk[outside_violated].T @ uk[outside_violated]
        local_active = None if active_rows is None else np.searchsorted(idx, active_rows)
        vertex = _l1_vertex(Gk[idx], gk[idx], uk[idx], c, z, local_active, max_pivots - pivots)
        pivots += vertex.pivots
        z = vertex.z
        res, tol = Gk @ z - gk, classify_tol(np.abs(Gk), np.abs(gk), z)
        changed = ~working & ((res > tol) != outside_violated)
        if not vertex.ok:
            if vertex.ray is None or working.all() or pivots >= max_pivots:
                return FinishResult(x0, y_full, np.nan, pivots, False, vertex.message)
            # Unbounded on the working rows alone: the outside rows whose class changed on the way to z,
            # and those that the ray from z crosses first, join.
            active_rows = None if vertex.active.size < n else idx[vertex.active]
            a = Gk @ vertex.ray
            crossing = ~working & ~changed & (a != 0) & (-res * np.sign(a) > 0)
            t = np.where(crossing, -res / np.where(a != 0, a, 1.0), np.inf)
            count = min(int(crossing.sum()), 16 * n)
            if count == 0 and not changed.any():
                return FinishResult(x0, y_full, np.nan, pivots, False, vertex.message)
            working |= changed
            if count:
                working[np.argpartition(t, count - 1)[:count]] = True
            continue
        active_rows = idx[vertex.active]
        if not changed.any():
            break
        working |= changed
        working[nearest(z, int(changed.sum()) + 16 * n, working)] = True
    y = np.where(res > tol, uk, 0.0)
    y[idx] = vertex.y
    res[active_rows] = 0.0
    value = float(np.sum(uk * np.maximum(res, 0.0)))
    dual = float(-gk @ y)
    if not gap_ok(value, dual):
        return FinishResult(x0, y_full, value, pivots, False, f"vertex gap {value - dual:.2e}")
    stationarity = np.abs(Gk.T @ y).max(initial=0.0)
    if stationarity > DUAL_TOL * (np.abs(Gk).T @ y).max(initial=0.0) + 1e-300:
        return FinishResult(x0, y_full, value, pivots, False, f"vertex duals with G^T y = {stationarity:.2e}")
    y_full[keep] = y
    return FinishResult(to_x(z), y_full, value, pivots, True)


class _Vertex(NamedTuple):
    """Result of :func:`_l1_vertex`; ``ray`` is the direction of unboundedness when it failed on one."""

    z: np.ndarray
    active: np.ndarray
    y: np.ndarray
    pivots: int
    ok: bool
    message: str = ""
    ray: np.ndarray | None = None


def _l1_vertex(
    Gk: np.ndarray,
    gk: np.ndarray,
    uk: np.ndarray,
    c: np.ndarray,
    z: np.ndarray,
    active,
    max_pivots: int,
    perturbed: bool = False,
) -> _Vertex:
    """Optimal vertex of ``min_z c^T z + sum_r u_r max(0, G_r z - g_r)`` (``G`` of full column rank
    ``n``): a crash from ``z`` when ``active`` (indices of ``n`` rows of a vertex) is ``None``, then the
    pivots of the module docstring. Returns the vertex, its active rows and its row duals.

    Degenerate data (many rows through one vertex, e.g. integer coordinates) can make the pivots
    cycle without moving. After ``5 n + 20`` pivots in a row with a zero step (to rounding), the
    right-hand sides are perturbed at random by ``1e-10`` of their size and the perturbed program is
    solved from the current vertex (``perturbed`` marks that solve, which does not perturb again and
    classifies rows by sign, without the tie tolerance the perturbation could fall under). Its basis
    and duals are returned with the basis's vertex on the original data: the duals are exactly
    feasible for the original program and the vertex is within the perturbation of optimal, which
    the caller's primal-dual gap test checks.

    One function on purpose: one crash-then-pivot loop whose working set and factor every pivot updates.
    """
    R, n = Gk.shape
    pivots = 0
    stalled = 0
    if active is None:
        active = []
        for _ in range(n):
            res = Gk @ z - gk
            if active:
                _, sv, vt = np.linalg.svd(Gk[active], full_matrices=True)
                null = vt[len(active) :].T
            else:
                null = np.eye(n)
            on = res > classify_tol(np.abs(Gk), np.abs(gk), z)
            grad = Gk[on].T @ uk[on] + c
            d = -null @ (null.T @ grad)
            if np.linalg.norm(d) <= 1e-14 * (1.0 + np.linalg.norm(grad)):
                d = null[:, 0]
            a = Gk @ d
            future = np.abs(a) > 1e-14 * np.linalg.norm(Gk, axis=1).clip(1e-300) * np.linalg.norm(d)
            future[active] = False
            slope_inf = float(np.sum(uk[future & (a < 0)] * a[future & (a < 0)])) + float(c @ d)
            t, row = line_min(res, np.where(future, a, 1.0), uk, slope_inf, future)
            if row < 0:
                return _Vertex(z, np.zeros(0, int), np.zeros(R), pivots, False, "crash: unbounded direction", d)
            z = z + t * d
            active.append(row)
            pivots += 1
    A = np.array(active)
    abs_G, abs_g = np.abs(Gk), np.abs(gk)
    tie_scale = 0.0 if perturbed else 1e-12  # the perturbed data has no ties: classify by sign there
    for _ in range(max_pivots):
        try:
            z = np.linalg.solve(Gk[A], gk[A])
            inverse = np.linalg.inv(Gk[A])
        except np.linalg.LinAlgError:
            return _Vertex(z, A, np.zeros(R), pivots, False, "singular active set")
        res = Gk @ z - gk
        res[A] = 0.0
        tol = tie_scale * (abs_G @ np.abs(z) + abs_g + 1e-300)  # _classify_tol, or 0 when perturbed
        viol = res > tol
        viol[A] = False
        rhs = -Gk[viol].T @ uk[viol] - c
        yA = inverse.T @ rhs
        slack_tol = 1e-9 * max(1.0, float(uk.max()))
        bad = np.maximum(-yA, yA - uk[A])
        j = int(np.argmax(bad))
        if bad[j] <= slack_tol:
            y = np.where(viol, uk, 0.0)
            y[A] = np.clip(yA, 0.0, uk[A])
            return _Vertex(z, A, y, pivots, True)
        sigma = -1.0 if yA[j] < 0 else 1.0
        d = sigma * inverse[:, j]  # G_A d = sigma e_j
        a = Gk @ d
        a[A] = 0.0
        a[A[j]] = sigma
        tie = np.abs(res) <= tol
        res = np.where(tie, 0.0, res)
        tr = np.where(a != 0, -res / np.where(a != 0, a, 1.0), -np.inf)
        future = (a != 0) & ((tr > 0) | tie)
        future[A] = False
        on_now = np.where(a != 0, np.where(future, a < 0, a > 0), res > 0)
        on_now[A] = False
        slope0 = float(np.sum(uk[on_now] * a[on_now])) + (uk[A[j]] if sigma > 0 else 0.0) + float(c @ d)
        t, row = line_min(res, np.where(a != 0, a, 1.0), uk, slope0, future)
        pivots += 1
        if row < 0:
            return _Vertex(z, A, np.zeros(R), pivots, False, "pivot: no entering row (unbounded edge)", d)
        A = A.copy()
        A[j] = row
        moved = abs(t) * float(np.abs(d).max()) > 1e-12 * (1.0 + float(np.abs(z).max()))
        stalled = 0 if moved else stalled + 1
        if stalled > 5 * n + 20 and not perturbed:
            size = abs_G @ np.abs(z) + abs_g + 1.0
            shifted = gk + 1e-10 * size * np.random.default_rng(0).uniform(-1.0, 1.0, R)
            vertex = _l1_vertex(Gk, shifted, uk, c, z, A, max_pivots - pivots, perturbed=True)
            pivots += vertex.pivots
            if not vertex.ok:
                return vertex._replace(pivots=pivots)
            # The perturbed optimum's duals are exactly dual feasible here too (same G, c); the vertex of its
            # basis on the original data is within the perturbation of optimal, and the caller's gap test
            # (1e-9) decides.
            try:
                z = np.linalg.solve(Gk[vertex.active], gk[vertex.active])
            except np.linalg.LinAlgError:
                return _Vertex(z, vertex.active, np.zeros(R), pivots, False, "singular active set")
            return vertex._replace(z=z, pivots=pivots)
    return _Vertex(z, A, np.zeros(R), pivots, False, f"no optimal vertex after {max_pivots} pivots")
