"""The host finish of Algorithm 1's feasibility LP ``min_{x, s >= 0} s`` s.t. ``G x - g <= s`` (numpy).

The exchange (simplex) method on ``(x, s)`` with vertex systems ``[G_A, -1]`` of ``n + 1`` rows: the duals solve
``G_A^T y = 0``, ``1^T y = 1`` and the vertex is optimal iff ``y >= 0``; where the dual exchange from PDHG's duals
fails, a primal simplex from ``x0``. When ``s`` reaches 0 the program's value is 0 and ``y = 0`` is an optimal dual.
Accepted only with the certificate of :mod:`.checks`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .checks import gap_ok
from .host_rows import FinishResult, row_space_coordinates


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
                if not gap_ok(value, dual):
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


def finish_feasibility(
    G: np.ndarray,
    g: np.ndarray,
    x0: np.ndarray,
    max_pivots: int = 500,
    y0: np.ndarray | None = None,
) -> FinishResult:
    """Exact solution of ``min_{x, s >= 0} s`` s.t. ``G x - g <= s`` from ``x0`` (module docstring).

    With approximate duals ``y0`` the exchange method starts from the ``n + 1`` rows of largest dual
    (ties broken by residual); when those duals are not all of one sign it falls back to the primal
    simplex (:func:`_primal_simplex`) from ``x0``.
    """
    G = np.asarray(G, float)
    g = np.asarray(g, float)
    x0 = np.asarray(x0, float)
    Gr, z, to_x = row_space_coordinates(G, x0)

    def zero_value(z, pivots):
        """``s = 0`` at ``z``, checked on every row (to rounding) before it is returned."""
        excess = float((Gr @ z - g).max(initial=0.0))
        if excess > 1e-12 * (1.0 + np.abs(g).max(initial=0.0) + np.abs(Gr).max(initial=0.0) * np.abs(z).sum()):
            return FinishResult(
                x0, np.zeros(R), np.nan, pivots, False, f"s = 0 claimed but a row exceeds by {excess:.2e}"
            )
        return FinishResult(to_x(z), np.zeros(R), 0.0, pivots, True)

    def vertex(z, basis, y, value, pivots):
        y_full = np.zeros(R)
        y_full[basis] = y / y.sum()
        return FinishResult(to_x(z), y_full, value, pivots, True)

    def exchange_from(A0) -> FinishResult | None:
        """The dual exchange from the reference set ``A0`` (duals ``>= 0``), verified; or None."""
        z_ex, s_ex, A_ex, y_ex, pivots = _dual_exchange(Gr, g, A0, max_pivots)
        if y_ex is None:
            return None
        if s_ex <= 0:
            found = zero_value(z_ex, pivots)
            return found if found.ok else None  # the primal simplex then tries from x0
        value = float(max(0.0, (Gr @ z_ex - g).max()))
        dual = float(-g[A_ex] @ y_ex)
        return vertex(z_ex, A_ex, y_ex, value, pivots) if gap_ok(value, dual) else None

    R, n = Gr.shape
    res = Gr @ z - g
    if R == 0 or res.max() <= 0:
        return FinishResult(to_x(z), np.zeros(R), 0.0, 0, True)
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
        return FinishResult(x0, np.zeros(R), sub.value, sub.pivots, False, sub.message)
    return vertex(sub.z, sub.basis, sub.y, sub.value, sub.pivots)
