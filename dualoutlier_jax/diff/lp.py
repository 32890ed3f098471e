"""Exact derivatives of the LP programs (``norm == "linf"``) at the vertex found by the traced solver.

Rows ``rho_r(x) = G_r x - g_r`` (:func:`~dualoutlier_jax.diff.programs.lp_rows`), ``R = 2 k m`` of them.

``"l1"`` (Algorithm 2): ``min_x sum_r w_r max(0, rho_r(x))`` with ``w_r`` the weight of the row's
measurement. At a nondegenerate vertex exactly ``n`` rows ``B`` are active (``rho_B = 0``), the violated
rows ``V`` have dual ``y_V = w_V`` and the active duals solve ``G_B^T y_B = -G_V^T w_V`` with
``0 < y_B < w_B``. Locally the vertex is ``x* = G_B^{-1} g_B``; it does not depend on the weights
(``dx*/dw = 0``: the LP solution is piecewise constant in ``w``; use the smoothed path for a useful
weight gradient). The value's derivative is the envelope theorem
``dV = sum_r y_r (dG_r x* - dg_r) + sum_r (dw_r / w_r) y_r rho_r(x*)``.

``"feasibility"`` (Algorithm 1): ``min_{x, s >= 0} s`` s.t. ``rho_r(x) <= s``. At a nondegenerate vertex
with ``s* > 0``, ``n + 1`` rows are active, ``G_B x - g_B = s 1``, and the duals solve
``G_B^T y_B = 0, 1^T y_B = 1`` with ``y_B > 0``; ``dV = sum_r y_r (dG_r x* - dg_r)``. When ``s* = 0``
(the measurements are consistent) the minimiser is a whole polytope: the value's derivative is 0, x is
not differentiable, and ``regular`` is False.

Degenerate vertices (more than ``n`` (``n + 1``) rows within the tie tolerance, or an active dual at
a bound of its box) get the derivative of the ``n`` (``n + 1``) rows nearest to active, and
``regular = False``; a singular active system gets a zero derivative for x.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..solvers.selection import top_k
from ..solvers.traced import Solved
from .implicit import guarded, implicit_root, newton_refine, well_posed
from .programs import ProgramData, lp_rows, measurement_scores, per_measurement
from .result import DiffSolution, forward_status

TIE_TOL = 1e-9
DUAL_TOL = 1e-9
COND_MAX = 1e12


def _row_norms(G: jax.Array) -> jax.Array:
    norms = jnp.linalg.norm(G, axis=1)
    return jnp.where(norms > 0, norms, 1.0)


def _select_active(distance: jax.Array, row_mask: jax.Array, count: int):
    """The ``count`` masked rows with the smallest ``distance`` and the next distance (the tie gap)."""
    key = jnp.where(row_mask, -distance, -jnp.inf)
    values, index = top_k(key, count + 1)
    return index[:count], -values[count]


def _vertex_l1(z, theta, aux):
    active = aux[0]
    G, g = lp_rows(theta)
    return G[active] @ z - g[active]


def lp_l1(data: ProgramData, mask: jax.Array, solution: Solved) -> DiffSolution:
    """The differentiable Algorithm 2 LP solution at the solver's vertex (see module docstring)."""
    G, g = lp_rows(data)
    m, n = data.A.shape[0], data.A.shape[2]
    r = G.shape[0] // m
    row_mask = jnp.repeat(mask, r)
    row_weight = jnp.repeat(jnp.where(mask, data.weights, 0.0), r)
    x0 = jax.lax.stop_gradient(solution.x)
    G0, g0 = jax.lax.stop_gradient((G, g))
    rho0 = G0 @ x0 - g0
    scale = _row_norms(G0)
    active, gap = _select_active(jnp.abs(rho0) / scale, row_mask, n)
    is_active = jnp.zeros(G.shape[0], bool).at[active].set(True)
    violated = row_mask & (rho0 > 0) & ~is_active
    usable = well_posed(G0[active], COND_MAX)
    residual = guarded(_vertex_l1)
    x_vertex = newton_refine(residual, x0, data, (active, usable), steps=1)
    x = implicit_root(residual, x_vertex, data, (active, usable))
    pushed = jnp.where(violated, row_weight, 0.0)
    y_active = jnp.linalg.solve(G[active].T, -(G.T @ pushed))
    y = pushed.at[active].set(jnp.where(usable, y_active, 0.0))
    y_solved = jax.lax.stop_gradient(solution.row_dual.reshape(-1))
    w0 = jax.lax.stop_gradient(row_weight)
    fraction = jnp.where(w0 > 0, y_solved / jnp.where(w0 > 0, w0, 1.0), 0.0)
    value = jnp.sum(fraction * row_weight * (G @ x_vertex - g))
    rho = G @ x - g
    w_active = w0[active]
    y0_active = jax.lax.stop_gradient(y_active)
    strict = jnp.all((y0_active > DUAL_TOL * w_active) & (y0_active < (1.0 - DUAL_TOL) * w_active))
    rho_v = G0 @ x_vertex - g0
    signs = jnp.where(is_active, True, jnp.where(violated, rho_v > 0, rho_v <= 0))
    regular = usable & (gap > TIE_TOL) & strict & jnp.all(jnp.where(row_mask, signs, True))
    margin, slack = measurement_scores(rho, mask)
    return DiffSolution(
        x=x,
        value=value,
        margin=margin,
        slack=slack,
        dual=per_measurement(y, m, jnp.sum),
        removed=per_measurement(violated, m, jnp.any),
        status=forward_status(solution),
        regular=regular,
    )


def _vertex_feasibility(z, theta, aux):
    active = aux[0]
    G, g = lp_rows(theta)
    x, s = z[:-1], z[-1]
    return G[active] @ x - g[active] - s


def lp_feasibility(data: ProgramData, mask: jax.Array, solution: Solved) -> DiffSolution:
    """The differentiable feasibility-LP solution at the solver's vertex (see module docstring)."""
    G, g = lp_rows(data)
    m, n = data.A.shape[0], data.A.shape[2]
    r = G.shape[0] // m
    row_mask = jnp.repeat(mask, r)
    x0 = jax.lax.stop_gradient(solution.x)
    G0, g0 = jax.lax.stop_gradient((G, g))
    rho0 = G0 @ x0 - g0
    s0 = jnp.maximum(0.0, jnp.max(jnp.where(row_mask, rho0, -jnp.inf)))
    scale = _row_norms(G0)
    active, gap = _select_active(jnp.abs(rho0 - s0) / scale, row_mask, n + 1)
    system0 = jnp.concatenate([G0[active], -jnp.ones((n + 1, 1), G0.dtype)], axis=1)
    usable = well_posed(system0, COND_MAX) & (s0 > 0)
    residual = guarded(_vertex_feasibility)
    z_vertex = newton_refine(residual, jnp.append(x0, s0), data, (active, usable), steps=1)
    z = implicit_root(residual, z_vertex, data, (active, usable))
    x = z[:-1]
    system = jnp.concatenate([G[active], -jnp.ones((n + 1, 1), G.dtype)], axis=1)
    rhs = jnp.zeros(n + 1, G.dtype).at[-1].set(-1.0)
    y_active = jnp.where(usable, jnp.linalg.solve(system.T, rhs), 0.0)
    y = jnp.zeros(G.shape[0], G.dtype).at[active].set(y_active)
    y_solved = jax.lax.stop_gradient(solution.row_dual.reshape(-1))
    value = jnp.sum(y_solved * (G @ z_vertex[:-1] - g))
    rho = G @ x - g
    y0_active = jax.lax.stop_gradient(y_active)
    rho_v = G0 @ z_vertex[:-1] - g0
    below = jnp.all(jnp.where(row_mask, rho_v <= z_vertex[-1] * (1.0 + TIE_TOL), True))
    regular = usable & (gap > TIE_TOL) & jnp.all(y0_active > DUAL_TOL) & below
    margin, slack = measurement_scores(rho, mask)
    return DiffSolution(
        x=x,
        value=value,
        margin=margin,
        slack=slack,
        dual=per_measurement(y, m, jnp.sum),
        removed=per_measurement(jax.lax.stop_gradient(y) > DUAL_TOL, m, jnp.any),
        status=forward_status(solution),
        regular=regular,
    )
