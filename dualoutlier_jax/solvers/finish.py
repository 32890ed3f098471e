"""Exact finishing steps after PDHG, float64 numpy on the host: LP vertices and SOCP KKT points.

Given a point ``x0`` from PDHG, an active-set method on the explicit rows ``G x - g`` walks to an
exact vertex and proves it optimal with vertex duals (NOTES section 3), so the answer does not depend
on PDHG's accuracy, only its cost does (a good start needs few pivots).

* ``"l1"``: ``min_x f(x) = sum_r u_r max(0, G_r x - g_r)``. A crash phase moves ``x0`` to a vertex,
  adding one row per step by an exact line minimisation inside the null space of the rows already
  active. At a vertex with active rows ``A`` (``G_A`` nonsingular, ``G_A x = g_A``) and violated rows
  ``V``, the duals ``y_V = u_V``, ``y = 0`` on the satisfied rows and ``G_A^T y_A = -G_V^T u_V`` are
  optimal iff ``0 <= y_A <= u_A``; otherwise the most violating active row is released and the exact
  line minimisation along the edge picks the entering row (a simplex method for L1 fitting).
* ``"feasibility"``: ``min_{x, s >= 0} s`` s.t. ``G x - g <= s``: the exchange (simplex) method on
  ``(x, s)`` with vertex systems ``[G_A, -1]`` of ``n + 1`` rows; the duals solve ``G_A^T y = 0``,
  ``1^T y = 1`` and the vertex is optimal iff ``y >= 0``. When ``s`` reaches 0 the program's value is 0
  and ``y = 0`` is an optimal dual.

For SOCPs (``norm == "l2"``, cones only) :func:`polish_socp_feasibility` and :func:`polish_socp_l1`
solve the optimality conditions on the identified active cones by Newton's method and verify them.

Rank-deficient ``G`` (unknowns no row touches, gauge freedoms) is handled by working in an orthonormal
basis of its row space. Every successful result is verified: sign and box conditions, ``G^T y``
and the primal-dual gap; a failure is returned with ``ok = False`` and a reason.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class Polish(NamedTuple):
    """Result of a finishing step: ``x``, row duals ``y`` (same order as the rows handed in), the
    primal value at ``x``, pivots used, ``ok`` and a message when not ok."""

    x: np.ndarray
    y: np.ndarray
    value: float
    pivots: int
    ok: bool
    message: str = ""


def _row_space(G: np.ndarray) -> np.ndarray | None:
    """An orthonormal basis of the row space of ``G`` (``None`` when ``G`` has full column rank),
    from the eigenvectors of the small ``n x n`` Gram matrix; a Gram matrix that has a Cholesky factor is
    taken as full rank without them."""
    if G.shape[0] == 0:
        return np.zeros((G.shape[1], 0))
    gram = G.T @ G
    try:
        np.linalg.cholesky(gram)  # positive definite: full column rank (the common case, a third of eigh's cost)
        return None
    except np.linalg.LinAlgError:
        pass
    eigval, eigvec = np.linalg.eigh(gram)
    top = eigval[-1]
    rank = int(np.sum(eigval > top * 1e-20)) if top > 0 else 0
    if rank == G.shape[1]:
        return None
    return eigvec[:, eigval > top * 1e-20]


def _row_space_coordinates(G: np.ndarray, x0: np.ndarray, rows=None):
    """``(Gr, z, to_x)``: ``G`` in an orthonormal basis of the row space of ``G[rows]`` (``G`` itself at full
    column rank), the coordinates ``z`` of ``x0`` in it, and ``to_x(z)``, which adds back the component of
    ``x0`` outside the row space (the unknowns no row determines keep their starting values)."""
    x0 = np.asarray(x0, float)
    basis = _row_space(G if rows is None else G[rows])
    if basis is None:
        return G, x0.copy(), lambda z: z
    z = basis.T @ x0
    x_perp = x0 - basis @ z
    return G @ basis, z, lambda z: x_perp + basis @ z


def _line_min(res: np.ndarray, a: np.ndarray, u: np.ndarray, slope0: float, future: np.ndarray):
    """Minimise the convex piecewise-linear ``t -> sum u_r max(0, res_r + t a_r)`` from its slope
    ``slope0`` just after the start, over the breakpoints ``t_r = -res_r / a_r`` of the rows ``future``.

    Returns ``(t, row)``: the first breakpoint (in the order of a stable sort on ``t``) where the slope
    becomes nonnegative (to rounding: ``>= -1e-12`` times the total slope change), or ``(None, -1)``.
    The crossing is usually among the first few breakpoints, so only the ``k`` smallest are sorted
    (``argpartition``, all ties of the ``k``-th included, so the order is the stable one), with ``k``
    growing fourfold until the slope crosses.
    """
    idx = np.flatnonzero(future)
    if idx.size == 0:
        return None, -1
    t = -res[idx] / a[idx]
    weight = u[idx] * np.abs(a[idx])
    floor = -1e-12 * (abs(slope0) + float(weight.sum()))  # a slope that ends at 0 up to rounding is flat
    k = 32
    while True:
        if k >= idx.size:
            head = np.arange(idx.size)
        else:
            cut = t[np.argpartition(t, k - 1)[k - 1]]
            head = np.flatnonzero(t <= cut)
        order = head[np.argsort(t[head], kind="stable")]
        slope = slope0 + np.cumsum(weight[order])
        hit = np.flatnonzero(slope >= floor)
        if hit.size:
            pos = order[hit[0]]
            return float(t[pos]), int(idx[pos])
        if head.size == idx.size:
            return None, -1
        k *= 4


def _has_duplicate_rows(M: np.ndarray) -> bool:
    """Whether two rows of ``M`` are identical: rows with distinct values under a fixed random
    projection are distinct, so the full ``np.unique(axis=0)`` is needed only when a value repeats."""
    if M.shape[0] < 2:
        return False
    projection = np.sort(M @ np.random.default_rng(0).standard_normal(M.shape[1]))
    if np.all(projection[1:] != projection[:-1]):
        return False
    return np.unique(M, axis=0).shape[0] < M.shape[0]


def _classify_tol(G: np.ndarray, g: np.ndarray, x: np.ndarray) -> np.ndarray:
    return 1e-12 * (np.abs(G) @ np.abs(x) + np.abs(g) + 1e-300)


def polish_l1(G: np.ndarray, g: np.ndarray, u: np.ndarray, x0: np.ndarray, max_pivots: int = 500) -> Polish:
    """Exact vertex of ``min_x sum_r u_r max(0, G_r x - g_r)`` from ``x0`` (see module docstring).

    Identical rows are merged first (their weights add up), and the merged duals are handed back
    to the copies greedily up to each copy's weight, which keeps them a vertex of the box.
    """
    G = np.asarray(G, float)
    g = np.asarray(g, float)
    u = np.asarray(u, float)
    rows = np.column_stack([G, g])
    if not _has_duplicate_rows(rows):
        return _polish_l1_rows(G, g, u, x0, max_pivots)
    _, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    merged_u = np.bincount(inverse, weights=u, minlength=first.size)
    pol = _polish_l1_rows(G[first], g[first], merged_u, x0, max_pivots)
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


def _polish_l1_rows(G: np.ndarray, g: np.ndarray, u: np.ndarray, x0: np.ndarray, max_pivots: int) -> Polish:
    """:func:`polish_l1` on distinct rows, by a working set.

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
    Gr, z, to_x = _row_space_coordinates(G, x0, keep)
    Gk, gk, uk = Gr[keep], g[keep], u[keep]
    R, n = Gk.shape
    y_full = np.zeros(G.shape[0])
    if n == 0:
        value = float(np.sum(u * np.maximum(0.0, -g)))
        y_full[keep] = np.where(-gk > 0, uk, 0.0)
        return Polish(to_x(z), y_full, value, 0, True)

    def nearest(z, count, exclude):
        """The ``count`` rows outside ``exclude`` nearest to their breakpoint at ``z`` (relative)."""
        closeness = np.abs(Gk @ z - gk) / _classify_tol(Gk, gk, z)
        closeness[exclude] = np.inf
        count = min(count, int(np.sum(~exclude)))
        return np.argpartition(closeness, count - 1)[:count] if count > 0 else np.zeros(0, int)

    working = np.zeros(R, bool)
    working[nearest(z, min(R, max(64, 16 * n)), working)] = True
    active_rows = None
    pivots = 0
    res, tol = Gk @ z - gk, _classify_tol(Gk, gk, z)
    while True:
        if pivots >= max_pivots:
            return Polish(x0, y_full, np.nan, pivots, False, f"no optimal vertex after {pivots} pivots")
        idx = np.flatnonzero(working)
        outside_violated = ~working & (res > tol)
        c = Gk[outside_violated].T @ uk[outside_violated]
        local_active = None if active_rows is None else np.searchsorted(idx, active_rows)
        vertex = _l1_vertex(Gk[idx], gk[idx], uk[idx], c, z, local_active, max_pivots - pivots)
        pivots += vertex.pivots
        z = vertex.z
        res, tol = Gk @ z - gk, _classify_tol(Gk, gk, z)
        changed = ~working & ((res > tol) != outside_violated)
        if not vertex.ok:
            if vertex.ray is None or working.all() or pivots >= max_pivots:
                return Polish(x0, y_full, np.nan, pivots, False, vertex.message)
            # Unbounded on the working rows alone: the outside rows whose class changed on the way to z,
            # and those that the ray from z crosses first, join.
            active_rows = None if vertex.active.size < n else idx[vertex.active]
            a = Gk @ vertex.ray
            crossing = ~working & ~changed & (a != 0) & (-res * np.sign(a) > 0)
            t = np.where(crossing, -res / np.where(a != 0, a, 1.0), np.inf)
            count = min(int(crossing.sum()), 16 * n)
            if count == 0 and not changed.any():
                return Polish(x0, y_full, np.nan, pivots, False, vertex.message)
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
    if abs(value - dual) > 1e-9 * (1.0 + abs(value)):
        return Polish(x0, y_full, value, pivots, False, f"vertex gap {value - dual:.2e}")
    stationarity = np.abs(Gk.T @ y).max(initial=0.0)
    if stationarity > 1e-9 * (np.abs(Gk).T @ y).max(initial=0.0) + 1e-300:
        return Polish(x0, y_full, value, pivots, False, f"vertex duals with G^T y = {stationarity:.2e}")
    y_full[keep] = y
    return Polish(to_x(z), y_full, value, pivots, True)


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
            on = res > _classify_tol(Gk, gk, z)
            grad = Gk[on].T @ uk[on] + c
            d = -null @ (null.T @ grad)
            if np.linalg.norm(d) <= 1e-14 * (1.0 + np.linalg.norm(grad)):
                d = null[:, 0]
            a = Gk @ d
            future = np.abs(a) > 1e-14 * np.linalg.norm(Gk, axis=1).clip(1e-300) * np.linalg.norm(d)
            future[active] = False
            slope_inf = float(np.sum(uk[future & (a < 0)] * a[future & (a < 0)])) + float(c @ d)
            t, row = _line_min(res, np.where(future, a, 1.0), uk, slope_inf, future)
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
        t, row = _line_min(res, np.where(a != 0, a, 1.0), uk, slope0, future)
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


def _vertex_system(Gr: np.ndarray, A) -> np.ndarray:
    """The vertex system ``[Gr_A, -1]`` of the rows ``A`` in ``(z, s)``: ``Gr_A z - s = g_A``."""
    return np.hstack([Gr[A], -np.ones((len(A), 1))])


def _dual_exchange(Gr: np.ndarray, g: np.ndarray, A: np.ndarray, max_pivots: int):
    """Stiefel's exchange (a dual simplex) for ``min_{z, s} s`` s.t. ``Gr z - g <= s`` from a reference
    set ``A`` of ``n + 1`` rows whose duals (``Gr_A^T y = 0``, ``1^T y = 1``) are ``>= 0``.

    The levelled error ``s_A = -g_A^T y`` is a lower bound that rises with every exchange; the most
    violated row enters and the ratio test on the duals picks the row that leaves. Returns
    ``(z, s, A, y, pivots)`` with ``y = None`` when it fails.
    """
    n = Gr.shape[1]
    rhs = np.zeros(n + 1)
    rhs[n] = -1.0
    scale = np.abs(Gr).max() + np.abs(g).max() + 1e-300
    for pivot in range(max_pivots + 1):
        M = _vertex_system(Gr, A)
        try:
            sol = np.linalg.solve(M, g[A])
            y = np.linalg.solve(M.T, rhs)
        except np.linalg.LinAlgError:
            return None, None, A, None, pivot
        if y.min() < -1e-9:
            return None, None, A, None, pivot
        z, s = sol[:n], float(sol[n])
        excess = Gr @ z - g - s
        excess[A] = 0.0
        r = int(np.argmax(excess))
        if excess[r] <= 1e-12 * scale * (1.0 + np.abs(z).sum()):
            return z, s, A, np.clip(y, 0.0, None), pivot
        lam = np.linalg.solve(M.T, np.append(Gr[r], -1.0))
        positive = lam > 1e-14
        if not positive.any():
            return None, None, A, None, pivot
        ratio = np.where(positive, np.clip(y, 0.0, None) / np.where(positive, lam, 1.0), np.inf)
        A = A.copy()
        A[int(np.argmin(ratio))] = r
    return None, None, A, None, max_pivots


def _reference_set(Gr: np.ndarray, order: np.ndarray) -> np.ndarray | None:
    """The first ``n + 1`` rows in ``order`` whose augmented rows ``[Gr_r, -1]`` are independent."""
    n = Gr.shape[1]
    chosen: list[int] = []
    basis = np.zeros((0, n + 1))
    for r in order:
        row = np.append(Gr[r], -1.0)
        resid = row - basis.T @ (basis @ row) if basis.shape[0] else row
        if np.linalg.norm(resid) > 1e-9 * np.linalg.norm(row):
            basis = np.vstack([basis, resid / np.linalg.norm(resid)])
            chosen.append(int(r))
            if len(chosen) == n + 1:
                return np.array(chosen)
    return None


class _Descent:
    """The least-norm ``dz`` with ``G_A dz = -1`` (every active row falls at rate 1) while rows join ``A`` one
    at a time: a Gram-Schmidt basis ``Q`` of the active rows (indices ``rows``) is extended per row
    (orthogonalised twice), and ``dz`` moves only along the new basis vector, so each join costs a few
    ``n``-vectors instead of a least-squares solve. ``dz`` is ``None`` once a joining row depends on the others
    (the caller then takes the dual step, and rebuilds from :meth:`reset` when a row has left). ``weak`` says
    that a row joined nearly dependent (its new component below ``1e-6`` of its norm): ``dz`` may then carry
    a rounding error above the ``1e-10`` the caller wants, and the caller checks it."""

    def __init__(self, n: int):
        self.n = n
        self.reset()

    def reset(self):
        self.Q = np.zeros((self.n, self.n))  # rows [:size] hold the basis
        self.size = 0
        self.dz = np.zeros(self.n)
        self.rows: list[int] = []
        self.weak = False

    def join(self, row: np.ndarray, index: int):
        self.rows = self.rows + [index]
        if self.dz is None:
            return
        Q = self.Q[: self.size]
        q = row - (Q @ row) @ Q
        q -= (Q @ q) @ Q
        rho = math.sqrt(float(q @ q))
        if self.size == self.n or rho <= 1e-9 * math.sqrt(float(row @ row)):
            self.dz = None
            return
        self.weak = self.weak or rho <= 1e-6 * math.sqrt(float(row @ row))
        q /= rho
        self.dz = self.dz + ((-1.0 - float(row @ self.dz)) / rho) * q
        self.Q[self.size] = q
        self.size += 1


class _PrimalVertex(NamedTuple):
    """Outcome of :func:`_primal_simplex`: an optimal vertex (``basis``, ``n + 1`` rows or fewer where the rows
    are dependent, duals ``y`` on it, ``value > 0``), a point of value 0 (``zero``), or a failure (``message``)."""

    z: np.ndarray
    basis: list | None
    y: np.ndarray | None
    value: float
    pivots: int
    zero: bool = False
    message: str = ""


def _primal_simplex(Gr: np.ndarray, g: np.ndarray, z: np.ndarray, res: np.ndarray, max_pivots: int) -> _PrimalVertex:
    """The primal exchange method for ``min_{z, s} s`` s.t. ``Gr z - g <= s`` from ``z`` (``res = Gr z - g``).

    From the row of largest residual, the active set grows along the edge on which every active row falls
    with ``s`` (:class:`_Descent`) until it has ``n + 1`` rows; at a vertex the duals of ``[Gr_A, -1]`` decide:
    all ``>= 0`` is optimal, else the most negative row leaves and the ratio test picks the row that enters.
    Stops at ``s = 0`` when an edge reaches it."""
    R, n = Gr.shape
    s = float(res.max())
    A = [int(np.argmax(res))]
    e_s = np.zeros(n + 1)
    e_s[n] = 1.0
    descent = _Descent(n)  # the growing phase's edge, updated per joining row
    descent.join(Gr[A[0]], A[0])
    inverse = None  # inverse of the vertex system [Gr_A, -1]: computed at each vertex, used for its duals and edge
    res = res.copy()
    step = np.empty(R)
    for pivots in range(1, max_pivots + 1):
        leave, dz, ds = None, None, -1.0
        if inverse is None and len(A) < n + 1:
            if descent.rows != A:  # a row left since the last join: rebuild the basis from the active rows
                descent.reset()
                for r in A:
                    descent.join(Gr[r], r)
            dz = descent.dz
            if dz is not None and descent.weak and np.abs(Gr[A] @ dz + 1.0).max() > 1e-10:
                ones = np.ones(len(A))
                dz = np.linalg.lstsq(Gr[A], -ones, rcond=None)[0]
                dz = dz if np.abs(Gr[A] @ dz + 1.0).max() <= 1e-10 else None
        if dz is None:
            M = _vertex_system(Gr, A)
            y = -inverse[n] if inverse is not None else np.linalg.lstsq(M.T, -e_s, rcond=None)[0]
            if np.abs(M.T @ y + e_s).max() > 1e-9:
                return _PrimalVertex(z, None, None, np.nan, pivots, message="active set without a dual")
            leave = int(np.argmin(y))
            if y[leave] >= -1e-12:
                y = np.clip(y, 0.0, None)
                y = y / y.sum()
                value = max(0.0, float((Gr @ z - g).max()))  # at z itself, not the residuals updated along edges
                dual = float(-g[A] @ y)
                if abs(value - dual) > 1e-9 * (1.0 + abs(value)):
                    return _PrimalVertex(z, None, None, value, pivots, message=f"vertex gap {value - dual:.2e}")
                return _PrimalVertex(z, A, y, value, pivots)
            if inverse is not None:
                d = -inverse[:, leave]
            else:
                e = np.zeros(len(A))
                e[leave] = -1.0
                d = np.linalg.lstsq(M, e, rcond=None)[0]
            dz, ds = d[:n], float(d[n])
        fall = Gr @ dz  # the rows' change along the edge; their excess over s changes by fall - ds
        rate = fall - ds
        rising = rate > 1e-14
        rising[A] = False
        step.fill(np.inf)
        np.divide(s - res, rate, out=step, where=rising)
        row = int(np.argmin(step))
        t = max(float(step[row]), 0.0)
        t_zero = s / -ds if ds < 0 else np.inf
        if t_zero <= t:
            return _PrimalVertex(z + t_zero * dz, None, None, 0.0, pivots, zero=True)
        if not np.isfinite(t):
            return _PrimalVertex(z, None, None, np.nan, pivots, message="pivot: no entering row")
        z = z + t * dz
        if leave is not None:
            A = A[:leave] + A[leave + 1 :]
        else:  # A grew by one row: so does the edge's basis (it matches A here)
            descent.join(Gr[row], row)
        A = A + [row]
        inverse = None
        if len(A) == n + 1:
            try:  # a square basis: the vertex itself (exact z), and one inverse for the next pivot's duals and edge
                inverse = np.linalg.inv(_vertex_system(Gr, A))
                z = (inverse @ g[A])[:n]
            except np.linalg.LinAlgError:
                inverse = None
        if inverse is None:
            res += t * fall  # along the edge (no new vertex to recompute it at)
        else:
            res = Gr @ z - g
        s = float(res.max())
    return _PrimalVertex(z, None, None, np.nan, max_pivots, message=f"no optimal vertex after {max_pivots} pivots")


def polish_feasibility(
    G: np.ndarray,
    g: np.ndarray,
    x0: np.ndarray,
    max_pivots: int = 500,
    y0: np.ndarray | None = None,
) -> Polish:
    """Exact solution of ``min_{x, s >= 0} s`` s.t. ``G x - g <= s`` from ``x0`` (module docstring).

    With approximate duals ``y0`` the exchange method starts from the ``n + 1`` rows of largest dual
    (ties broken by residual); when those duals are not all of one sign it falls back to the primal
    simplex (:func:`_primal_simplex`) from ``x0``.
    """
    G = np.asarray(G, float)
    g = np.asarray(g, float)
    x0 = np.asarray(x0, float)
    Gr, z, to_x = _row_space_coordinates(G, x0)

    def zero_value(z, pivots):
        """``s = 0`` at ``z``, checked on every row (to rounding) before it is returned."""
        excess = float((Gr @ z - g).max(initial=0.0))
        if excess > 1e-12 * (1.0 + np.abs(g).max(initial=0.0) + np.abs(Gr).max(initial=0.0) * np.abs(z).sum()):
            return Polish(x0, np.zeros(R), np.nan, pivots, False, f"s = 0 claimed but a row exceeds by {excess:.2e}")
        return Polish(to_x(z), np.zeros(R), 0.0, pivots, True)

    def vertex(z, basis, y, value, pivots):
        y_full = np.zeros(R)
        y_full[basis] = y / y.sum()
        return Polish(to_x(z), y_full, value, pivots, True)

    def exchange_from(A0) -> Polish | None:
        """The dual exchange from the reference set ``A0`` (duals ``>= 0``), verified; or None."""
        z_ex, s_ex, A_ex, y_ex, pivots = _dual_exchange(Gr, g, A0, max_pivots)
        if y_ex is None:
            return None
        if s_ex <= 0:
            found = zero_value(z_ex, pivots)
            return found if found.ok else None  # the primal simplex then tries from x0
        value = float(max(0.0, (Gr @ z_ex - g).max()))
        dual = float(-g[A_ex] @ y_ex)
        return vertex(z_ex, A_ex, y_ex, value, pivots) if abs(value - dual) <= 1e-9 * (1.0 + abs(value)) else None

    R, n = Gr.shape
    res = Gr @ z - g
    if R == 0 or res.max() <= 0:
        return Polish(to_x(z), np.zeros(R), 0.0, 0, True)
    if y0 is not None:
        order = np.lexsort((-res, -np.asarray(y0, float)))
        A0 = _reference_set(Gr, order)
        found = None if A0 is None else exchange_from(A0)
        if found is not None:
            return found
    sub = _primal_simplex(Gr, g, z, res, max_pivots)
    if sub.zero:
        return zero_value(sub.z, sub.pivots)
    if sub.basis is None:
        return Polish(x0, np.zeros(R), sub.value, sub.pivots, False, sub.message)
    return vertex(sub.z, sub.basis, sub.y, sub.value, sub.pivots)


def _newton_converged(step: np.ndarray, x: np.ndarray, previous: float, strict: bool) -> bool:
    """Whether Newton's method stops after ``step``.

    While the active set may still change, it stops at rounding level: a step below ``1e-13``
    relative, or below ``1e-11`` relative and no longer halving (quadratic convergence has reached the
    noise floor). Once the set has settled (``strict``) it runs until a step is below ``1e-15``
    relative or the step cap, as the accepted point should be as exact as float64 allows.
    """
    size, scale = float(np.abs(step).max()), 1.0 + float(np.abs(x).max())
    if strict:
        return size <= 1e-15 * scale
    return size <= 1e-13 * scale or (size <= 1e-11 * scale and size > 0.5 * previous)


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


def polish_socp_feasibility(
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
            if _newton_converged(step, x, previous, strict):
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
        if abs(value - dual) > 1e-9 * (1.0 + value) and S.size > n + 1:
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
        if stationarity > 1e-10 * scale or abs(value - dual) > 1e-9 * (1.0 + value):
            return _socp_failed(x0, M, k, "Newton did not converge")
        w = np.zeros((M, k))
        w[S] = -z[S][:, None] * uhat
        return x, value, z, w, True, ""
    return _socp_failed(x0, M, k, "support did not settle")


def socp_feasibility_by_cuts(
    A: np.ndarray,
    b: np.ndarray,
    c: np.ndarray,
    d: np.ndarray,
    delta: float,
    x0: np.ndarray,
    max_rounds: int = 8,
    newton_gap: float = 1e-2,
    max_pivots: int = 1000,
) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, bool, str]:
    """Exact ``min_{x, s >= 0} s`` s.t. ``||A_i x + b_i|| <= delta (c_i^T x + d_i) + s`` from ``x0`` alone (no duals).

    For a unit ``v``, ``||u|| >= v^T u`` with equality at ``v = u / ||u||``, so the rows
    ``(v^T A_i - delta c_i) x - (delta d_i - v^T b_i) <= s`` over a set of directions per cone form an LP whose
    value ``s_LP`` is a lower bound on the SOCP's. It starts with ``v = +-e_j`` (the max-norm rows) and each
    cone's tangent at ``x0``, and is solved exactly by :func:`polish_feasibility`, each round warm from the
    previous round's vertex duals (added rows keep them feasible). At the LP's point ``h_i = ||u_i|| - delta
    (c_i^T x + d_i)``:

    * ``max h <= s_LP`` (to ``1e-9 (1 + s_LP)``): the point is optimal, and the LP's duals are the SOCP's
      (``z_i = sum y_r``, ``w_i = -sum y_r v_r`` over the cone's rows: ``||w_i|| <= z_i``, the same
      stationarity and value);
    * ``s_LP = 0`` with some ``h_i > 0`` (the LP stops on the boundary of the cut region): the LP with every
      row tightened by the median cone radius ``delta |c_i^T x + d_i|`` finds the point deepest inside the cut
      region (its largest margin, where no point has that one; measured on consistent homography sets: fewer
      rounds than margins of 1e-3 to 1e-1 of the radius); where that point is inside every cone, the value is 0;
    * otherwise, once ``max h - s_LP <= newton_gap s_LP``, :func:`polish_socp_feasibility` starts from the LP
      point with the LP duals summed per cone as its support guess, and its verified result is returned.

    Every cone above the LP's value then gets its tangent at the LP's (or the interior) point, for at most
    ``max_rounds`` LPs (the last one tries Newton whatever the gap). Returns ``(x, s, z, w, ok, message)``
    with ``w`` in the certificate's sign convention (``w_i = -z_i u_i / ||u_i||`` at Newton's point); ``ok`` is
    False, with the reason, when no round ends verified.
    """
    if int(max_rounds) < 1:
        raise ValueError(f"max_rounds must be an integer >= 1, got {max_rounds!r}")
    M, k, n = A.shape
    x = np.asarray(x0, float).copy()
    A_rows = A.reshape(M * k, n)

    def heights(x):
        return _cone_parts(A_rows, b, c, d, delta, x)

    def tangent_rows(cones, u, norm):
        """Directions, coefficients and right-hand sides of the tangent cuts of ``cones`` at their ``u``."""
        v = u[cones] / np.maximum(norm[cones], 1e-300)[:, None]
        return (
            v,
            np.einsum("mk,mkn->mn", v, A[cones]) - delta * c[cones],
            delta * d[cones] - np.einsum("mk,mk->m", v, b[cones]),
        )

    u, norm, h = heights(x)
    if h.max() <= 0:
        return _socp_consistent(x, M, k)
    # The max-norm rows (+-e_j) of every cone and its tangent at x0 (measured 1.3x faster than without), then the
    # cuts: directions, coefficients, right-hand sides and owning cones of every row. (newton_gap = 1e-2 measured
    # fastest on paper homographies: 1e-3 and 3e-3 took more LPs, 0.1 and 0.3 more Newton steps and failed starts.)
    signs = np.concatenate([np.eye(k), -np.eye(k)])
    every = np.arange(M)
    v_t, G_t, g_t = tangent_rows(every, u, norm)
    direction = np.vstack([np.tile(signs, (M, 1)), v_t])
    G = np.vstack([(np.einsum("pk,mkn->mpn", signs, A) - delta * c[:, None, :]).reshape(-1, n), G_t])
    g = np.concatenate([(delta * d[:, None] - np.einsum("pk,mk->mp", signs, b)).reshape(-1), g_t])
    owner = np.concatenate([np.repeat(every, 2 * k), every])
    y = None
    message = "no round reached the Newton finish"
    for round_ in range(1, max_rounds + 1):
        y0 = None if y is None else np.concatenate([y, np.zeros(G.shape[0] - y.size)])
        lp = polish_feasibility(G, g, x, max_pivots, y0=y0)
        if not lp.ok:
            return _socp_failed(x0, M, k, f"cut LP {round_}: {lp.message}")
        x, y, s_lp = lp.x, lp.y, lp.value
        u, norm, h = heights(x)
        tol = 1e-9 * (1.0 + abs(s_lp))
        if h.max() <= 0:
            return _socp_consistent(x, M, k)
        if s_lp > 0 and h.max() <= s_lp + tol:  # the LP's point and duals are the SOCP's
            z = np.bincount(owner, weights=y, minlength=M)
            w = np.zeros((M, k))
            np.add.at(w, owner, -y[:, None] * direction)
            return x, float(h.max()), z, w, True, ""
        if s_lp <= 0:  # on the boundary of the cut region: look for a point strictly inside it
            margin = float(np.median(delta * np.abs(c @ x + d)))
            inner = polish_feasibility(G, g - margin, x, max_pivots)
            if inner.ok:
                x = inner.x
                u, norm, h = heights(x)
                if h.max() <= 0:
                    return _socp_consistent(x, M, k)
        elif h.max() - s_lp <= newton_gap * s_lp or round_ == max_rounds:
            z0 = np.bincount(owner, weights=y, minlength=M)
            result = polish_socp_feasibility(A, b, c, d, delta, x, z0)
            if result[4]:
                return result
            message = f"Newton finish after cut LP {round_}: {result[5]}"
        cut = np.flatnonzero(h > max(s_lp, 0.0) + tol)
        if round_ == max_rounds or cut.size == 0:
            break
        v_c, G_c, g_c = tangent_rows(cut, u, norm)
        direction, G, g = np.vstack([direction, v_c]), np.vstack([G, G_c]), np.concatenate([g, g_c])
        owner = np.concatenate([owner, cut])
    return _socp_failed(x0, M, k, message)


def polish_socp_l1(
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
            if _newton_converged(step, x, previous, strict):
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
        if scores[worst] > 1e-12:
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
        if stationarity > 1e-10 * scale * (1.0 + z.sum()) or abs(value - dual) > 1e-9 * (1.0 + value):
            message = f"Newton did not converge: stationarity {stationarity:.1e}, gap {value - dual:.1e}"
            return _socp_failed(x0, M, k, message)
        w = np.zeros((M, k))
        w[act] = -z[act][:, None] * uhat
        return x, value, z, w, True, ""
    return _socp_failed(x0, M, k, "active sets did not settle")
