"""Exact derivatives of the SOCP programs (``norm == "l2"``) at the traced solver's KKT point.

Cone residuals ``rho_i(x) = ||A_i x + b_i||_2 - delta (c_i^T x + d_i)``
(:func:`~dualoutlier_jax.diff.programs.cone_residuals`), smooth wherever ``A_i x + b_i != 0``.

``"l1"`` (Algorithm 2): ``min_x sum_i w_i max(0, rho_i(x))``. With ``V`` the violated cones (dual
``z_i = w_i``) and ``B`` the active ones (``rho_i = 0``, ``0 < z_i < w_i``), the KKT system in ``(x, z_B)``

    sum_{i in V} w_i grad rho_i(x) + sum_{i in B} z_i grad rho_i(x) = 0,      rho_B(x) = 0

is differentiated implicitly. Unlike the LP, ``|B|`` is usually below ``n`` (the curvature of the cones
pins ``x``) and ``x*`` depends smoothly on the weights of the violated measurements. ``|B|`` varies from
problem to problem, so the system has ``n`` fixed multiplier slots (for ``vmap``); unused slots carry the
equation ``lambda_j = 0``. The value's derivative is the envelope theorem ``dV = sum_i z_i d rho_i(x*)``
(with ``z_i = w_i u_i``, ``u`` frozen, for the weights).

``"feasibility"``: ``min_{x, s >= 0} s`` s.t. ``rho_i(x) <= s``; the KKT system in ``(x, s, z_B)`` is
``sum_B z_i grad rho_i(x) = 0``, ``1^T z_B = 1``, ``rho_B(x) = s`` with ``n + 1`` multiplier slots.

Degenerate points (more active cones than slots, a dual at a bound within tolerance, a singular KKT
matrix, ``s* = 0``, a failed exact finish) give ``regular = False``; a singular system gives a zero
derivative for ``x``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..solvers.selection import top_k
from ..solvers.traced import Solved
from .implicit import guarded, implicit_root, newton_refine, well_posed
from .lp import COND_MAX, DUAL_TOL
from .programs import ProgramData, cone_residuals, measurement_scores
from .result import DiffSolution, forward_status

ACTIVE_TOL = 1e-7
KKT_TOL = 1e-10


def _kkt_norm(residual, z, theta, aux) -> jax.Array:
    return jnp.max(jnp.abs(residual(z, theta, aux[:-1] + (True,))))


def _slots(candidate: jax.Array, closeness: jax.Array, count: int):
    """``count`` slot indices, best candidates first, and which slots hold a real candidate."""
    key = jnp.where(candidate, -closeness, -jnp.inf)
    _, index = top_k(key, count)
    return index, candidate[index]


def _kkt_l1(z, theta, aux):
    slots, valid, violated, mask = aux[:4]
    n = theta.A.shape[2]
    x, lam = z[:n], z[n:]
    lam_used = jnp.where(valid, lam, 0.0)

    def lagrangian(x_):
        rho = cone_residuals(theta, x_)
        pushed = jnp.where(violated & mask, theta.weights, 0.0)
        return jnp.sum(pushed * rho) + jnp.sum(lam_used * rho[slots])

    station = jax.grad(lagrangian)(x)
    comp = jnp.where(valid, cone_residuals(theta, x)[slots], lam)
    return jnp.concatenate([station, comp])


def _kkt_feasibility(z, theta, aux):
    slots, valid = aux[:2]
    n = theta.A.shape[2]
    x, s, lam = z[:n], z[n], z[n + 1 :]
    lam_used = jnp.where(valid, lam, 0.0)
    station = jax.grad(lambda x_: jnp.sum(lam_used * cone_residuals(theta, x_)[slots]))(x)
    comp = jnp.where(valid, cone_residuals(theta, x)[slots] - s, lam)
    return jnp.concatenate([station, (1.0 - jnp.sum(lam_used))[None], comp])


def _usable(residual, z0, theta, aux) -> jax.Array:
    return well_posed(jax.jacfwd(residual)(z0, jax.lax.stop_gradient(theta), aux), COND_MAX)


def socp_l1(data: ProgramData, mask: jax.Array, solution: Solved) -> DiffSolution:
    """The differentiable Algorithm 2 SOCP solution at the solver's KKT point (see module docstring)."""
    n = data.A.shape[2]
    x0 = jax.lax.stop_gradient(solution.x)
    theta0 = jax.lax.stop_gradient(data)
    w0 = jnp.where(mask, theta0.weights, 0.0)
    z_solved = jax.lax.stop_gradient(solution.cone_z)
    rho0 = cone_residuals(theta0, x0)
    interior = mask & (z_solved > DUAL_TOL * w0) & (z_solved < (1.0 - DUAL_TOL) * w0)
    violated = mask & (rho0 > 0) & ~interior
    slots, valid = _slots(interior, jnp.abs(rho0), n)
    z_start = jnp.concatenate([x0, jnp.where(valid, z_solved[slots], 0.0)])
    usable = _usable(_kkt_l1, z_start, data, (slots, valid, violated, mask, True))
    aux = (slots, valid, violated, mask, usable)
    residual = guarded(_kkt_l1)
    z_kkt = newton_refine(residual, z_start, data, aux)
    z = implicit_root(residual, z_kkt, data, aux)
    x, lam = z[:n], z[n:]
    weights = jnp.where(mask, data.weights, 0.0)
    dual = jnp.where(violated, weights, 0.0).at[slots].add(jnp.where(valid, lam, 0.0))
    dual0 = jax.lax.stop_gradient(dual)
    fraction = jnp.where(w0 > 0, dual0 / jnp.where(w0 > 0, w0, 1.0), 0.0)
    value = jnp.sum(fraction * weights * cone_residuals(data, z_kkt[:n]))
    rho = cone_residuals(data, x)
    near = mask & (jnp.abs(rho0) <= ACTIVE_TOL) & ~interior
    rho_kkt = cone_residuals(theta0, z_kkt[:n])
    lam0 = z_kkt[n:]
    in_slot = jnp.zeros(mask.shape, bool).at[slots].set(valid)
    signs = jnp.where(in_slot, True, jnp.where(violated, rho_kkt > 0, rho_kkt < 0))
    w_slot = w0[slots]
    inside = jnp.where(valid, (lam0 > DUAL_TOL * w_slot) & (lam0 < (1.0 - DUAL_TOL) * w_slot), True)
    solved = _kkt_norm(_kkt_l1, z_kkt, theta0, aux) <= KKT_TOL
    certified = solved & jnp.all(jnp.where(mask, signs, True)) & jnp.all(inside)
    regular = certified & usable & (jnp.sum(interior) <= n) & ~jnp.any(near)
    margin, slack = measurement_scores(rho, mask)
    return DiffSolution(
        x=x,
        value=value,
        margin=margin,
        slack=slack,
        dual=dual,
        removed=violated,
        status=forward_status(solution),
        regular=regular,
    )


def socp_feasibility(data: ProgramData, mask: jax.Array, solution: Solved) -> DiffSolution:
    """The differentiable feasibility-SOCP solution at the solver's KKT point (see module docstring)."""
    n = data.A.shape[2]
    x0 = jax.lax.stop_gradient(solution.x)
    theta0 = jax.lax.stop_gradient(data)
    z_solved = jax.lax.stop_gradient(solution.cone_z)
    rho0 = cone_residuals(theta0, x0)
    s0 = jnp.maximum(0.0, jnp.max(jnp.where(mask, rho0, -jnp.inf)))
    support = mask & (z_solved > DUAL_TOL)
    slots, valid = _slots(support, jnp.abs(rho0 - s0), n + 1)
    z_start = jnp.concatenate([x0, s0[None], jnp.where(valid, z_solved[slots], 0.0)])
    usable = _usable(_kkt_feasibility, z_start, data, (slots, valid, True)) & (s0 > 0)
    aux = (slots, valid, usable)
    residual = guarded(_kkt_feasibility)
    z_kkt = newton_refine(residual, z_start, data, aux)
    z = implicit_root(residual, z_kkt, data, aux)
    x, lam = z[:n], z[n + 1 :]
    dual = jnp.zeros_like(z_solved).at[slots].add(jnp.where(valid, lam, 0.0))
    value = jnp.sum(jax.lax.stop_gradient(dual) * cone_residuals(data, z_kkt[:n]))
    rho = cone_residuals(data, x)
    near = mask & (jnp.abs(rho0 - s0) <= ACTIVE_TOL) & ~support
    s_kkt = z_kkt[n]
    below = jnp.all(jnp.where(mask, cone_residuals(theta0, z_kkt[:n]) <= s_kkt + KKT_TOL, True))
    positive = jnp.all(jnp.where(valid, z_kkt[n + 1 :] > DUAL_TOL, True))
    solved = _kkt_norm(_kkt_feasibility, z_kkt, theta0, aux) <= KKT_TOL
    regular = solved & below & positive & usable & (jnp.sum(support) <= n + 1) & ~jnp.any(near)
    margin, slack = measurement_scores(rho, mask)
    return DiffSolution(
        x=x,
        value=value,
        margin=margin,
        slack=slack,
        dual=dual,
        removed=support,
        status=forward_status(solution),
        regular=regular,
    )
