"""What the host LP finishes share: their result, the row space of rank-deficient rows, and the exact line
minimisation of a convex piecewise-linear function."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class FinishResult(NamedTuple):
    """Result of a finishing step: ``x``, row duals ``y`` (same order as the rows handed in), the
    primal value at ``x``, pivots used, ``ok`` and a message when not ok."""

    x: np.ndarray
    y: np.ndarray
    value: float
    pivots: int
    ok: bool
    message: str = ""


def row_space(G: np.ndarray) -> np.ndarray | None:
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


def row_space_coordinates(G: np.ndarray, x0: np.ndarray, rows=None):
    """``(Gr, z, to_x)``: ``G`` in an orthonormal basis of the row space of ``G[rows]`` (``G`` itself at full
    column rank), the coordinates ``z`` of ``x0`` in it, and ``to_x(z)``, which adds back the component of
    ``x0`` outside the row space (the unknowns no row determines keep their starting values)."""
    x0 = np.asarray(x0, float)
    basis = row_space(G if rows is None else G[rows])
    if basis is None:
        return G, x0.copy(), lambda z: z
    z = basis.T @ x0
    x_perp = x0 - basis @ z
    return G @ basis, z, lambda z: x_perp + basis @ z


def line_min(res: np.ndarray, a: np.ndarray, u: np.ndarray, slope0: float, future: np.ndarray):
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


def has_duplicate_rows(M: np.ndarray) -> bool:
    """Whether two rows of ``M`` are identical: rows with distinct values under a fixed random
    projection are distinct, so the full ``np.unique(axis=0)`` is needed only when a value repeats."""
    if M.shape[0] < 2:
        return False
    projection = np.sort(M @ np.random.default_rng(0).standard_normal(M.shape[1]))
    if np.all(projection[1:] != projection[:-1]):
        return False
    return np.unique(M, axis=0).shape[0] < M.shape[0]
