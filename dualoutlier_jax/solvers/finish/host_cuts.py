"""The host finish of the feasibility SOCP by cut LPs: outer approximations solved exactly, then Newton (numpy).

The max-norm rows and the cones' tangents at the current point bound the SOCP from below; each LP is solved by the
feasibility simplex of :mod:`.host_feasibility` (warm from the last one's duals), and Newton
(:func:`~.host_cones.finish_socp_feasibility`) starts on the cones the LP names.
"""

from __future__ import annotations

import numpy as np

from .checks import GAP_TOL
from .host_cones import _cone_parts, _socp_consistent, _socp_failed, finish_socp_feasibility
from .host_feasibility import finish_feasibility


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
    cone's tangent at ``x0``, and is solved exactly by :func:`finish_feasibility`, each round warm from the
    previous round's vertex duals (added rows keep them feasible). At the LP's point ``h_i = ||u_i|| - delta
    (c_i^T x + d_i)``:

    * ``max h <= s_LP`` (to ``1e-9 (1 + s_LP)``): the point is optimal, and the LP's duals are the SOCP's
      (``z_i = sum y_r``, ``w_i = -sum y_r v_r`` over the cone's rows: ``||w_i|| <= z_i``, the same
      stationarity and value);
    * ``s_LP = 0`` with some ``h_i > 0`` (the LP stops on the boundary of the cut region): the LP with every
      row tightened by the median cone radius ``delta |c_i^T x + d_i|`` finds the point deepest inside the cut
      region (its largest margin, where no point has that one; measured on consistent homography sets: fewer
      rounds than margins of 1e-3 to 1e-1 of the radius); where that point is inside every cone, the value is 0;
    * otherwise, once ``max h - s_LP <= newton_gap s_LP``, :func:`finish_socp_feasibility` starts from the LP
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
        lp = finish_feasibility(G, g, x, max_pivots, y0=y0)
        if not lp.ok:
            return _socp_failed(x0, M, k, f"cut LP {round_}: {lp.message}")
        x, y, s_lp = lp.x, lp.y, lp.value
        u, norm, h = heights(x)
        tol = GAP_TOL * (1.0 + abs(s_lp))
        if h.max() <= 0:
            return _socp_consistent(x, M, k)
        if s_lp > 0 and h.max() <= s_lp + tol:  # the LP's point and duals are the SOCP's
            z = np.bincount(owner, weights=y, minlength=M)
            w = np.zeros((M, k))
            np.add.at(w, owner, -y[:, None] * direction)
            return x, float(h.max()), z, w, True, ""
        if s_lp <= 0:  # on the boundary of the cut region: look for a point strictly inside it
            margin = float(np.median(delta * np.abs(c @ x + d)))
            inner = finish_feasibility(G, g - margin, x, max_pivots)
            if inner.ok:
                x = inner.x
                u, norm, h = heights(x)
                if h.max() <= 0:
                    return _socp_consistent(x, M, k)
        elif h.max() - s_lp <= newton_gap * s_lp or round_ == max_rounds:
            z0 = np.bincount(owner, weights=y, minlength=M)
            result = finish_socp_feasibility(A, b, c, d, delta, x, z0)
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
