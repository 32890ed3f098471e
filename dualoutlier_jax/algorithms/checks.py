"""The checks a trace can make of a removal (pure JAX, one problem; the host re-checks them in
:mod:`dualoutlier_jax.solvers.certificates`).

* A removed set ``S`` with multipliers ``y >= 0`` on its rows and ``(z_i, w_i)``, ``||w_i|| <= z_i``, on its cones is
  infeasible when ``e = sum_i [delta z_i c_i + A_i^T w_i] - G_S^T y`` vanishes and
  ``kappa = delta d^T z + b^T w + g_S^T y < 0``: then ``min s >= -kappa / (1^T y + 1^T z) > 0`` over the set's own
  feasibility program (the Farkas argument of :mod:`~dualoutlier_jax.solvers.certificates`). Here ``e`` must be at
  most ``equality_tol`` times the data's size and the duals' mass; no correction of the duals is made.
* The kept set is consistent at ``x`` when every kept residual is at most ``delta (1 + rtol)`` in the user's units
  and the depth bounds hold within ``rtol`` (times the larger of 1 and the largest lower bound).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..problems.fractional import Problem, denominators, depth_violations, numerators, residuals
from ..solvers.certificates import depth_tolerance
from ..solvers.operators import gather, linear_rows, scatter

EQUALITY_TOL = 1e-9
SUPPORT_LEVELS = (1e-9, 1e-12)


def measurement_slack(problem: Problem, x: jax.Array) -> jax.Array:
    """``(m,)``: each measurement's largest slack at ``x``, ``max(0, G_r x - g_r)`` over its rows and
    ``max(0, ||A_i x + b_i|| - delta (c_i^T x + d_i))`` for its cone (internal units; 0 for padding)."""
    coef, rhs = linear_rows(problem)
    xl = gather(problem, x)
    rows = jnp.einsum("mrq,q->mr" if problem.dense else "mrq,mq->mr", coef, xl) - rhs
    slack = jnp.max(jnp.maximum(rows, 0.0), axis=1, initial=0.0)
    if problem.norm == "l2":
        cone = jnp.linalg.norm(numerators(problem, x), axis=1) - problem.delta * denominators(problem, x)
        slack = jnp.maximum(slack, cone)
    return jnp.where(problem.mask, slack, 0.0)


class SetBound(NamedTuple):
    """The Farkas check of one set: ``valid``, the proved ``lower`` bound and the relative equality ``residual``."""

    valid: jax.Array
    lower: jax.Array
    residual: jax.Array


def set_bound(problem: Problem, support, row_dual, cone_z, cone_w, equality_tol: float = EQUALITY_TOL) -> SetBound:
    """The check of the module docstring for the measurements ``support (m,)`` with the given duals."""
    coef, rhs = linear_rows(problem)
    y = jnp.where(support[:, None], jnp.maximum(row_dual, 0.0), 0.0)
    z = jnp.where(support, jnp.maximum(cone_z, 0.0), 0.0)
    w = jnp.where(support[:, None], cone_w, 0.0)
    norms = jnp.linalg.norm(w, axis=1)
    w = w * jnp.where(norms > z, z / jnp.where(norms > 0, norms, 1.0), 1.0)[:, None]
    local = jnp.einsum("mrq,mr->mq", coef, y)
    if problem.norm == "l2":
        local = problem.delta * z[:, None] * problem.c + jnp.einsum("mkq,mk->mq", problem.A, w) - local
    else:
        local = -local
    e = scatter(problem, jnp.where(support[:, None], local, 0.0))
    total = jnp.sum(y) + jnp.sum(z)
    big = lambda a: jnp.max(jnp.where(support.reshape((-1,) + (1,) * (a.ndim - 1)), jnp.abs(a), 0.0), initial=0.0)  # noqa: E731
    scale = jnp.maximum(jnp.maximum(big(coef), big(problem.A)), problem.delta * big(problem.c))
    residual = jnp.max(jnp.abs(e)) / (jnp.maximum(scale, 1e-300) * jnp.where(total > 0, total, 1.0))
    kappa = jnp.sum(rhs * y)
    if problem.norm == "l2":
        kappa = kappa + problem.delta * jnp.sum(problem.d * z) + jnp.sum(problem.b * w)
    lower = -kappa / jnp.where(total > 0, total, 1.0)
    valid = (total > 0) & (residual <= equality_tol) & (lower > 0) & jnp.isfinite(lower)
    return SetBound(valid, lower, residual)


def dual_mass(row_dual, cone_z) -> jax.Array:
    """``(m,)``: ``sum_r max(y_r, 0) + max(z_i, 0)`` per measurement."""
    return jnp.sum(jnp.maximum(row_dual, 0.0), axis=1) + jnp.maximum(cone_z, 0.0)


def certified_support(problem: Problem, active, row_dual, cone_z, cone_w, dual_tol: float):
    """``(support, bound)``: the active measurements whose dual mass exceeds ``level`` times the total, for the
    first ``level`` of ``dual_tol, 1e-9, 1e-12`` (those ``<= dual_tol``) whose set passes :func:`set_bound`; where
    none does, ``dual_tol``'s set with its failed bound. (Small but real vertex duals join the set only when the
    check needs them.)"""
    mass = jnp.where(active, dual_mass(row_dual, cone_z), 0.0)
    total = jnp.sum(mass)
    levels = (dual_tol,) + tuple(level for level in SUPPORT_LEVELS if level < dual_tol)

    def candidate(level):
        support = active & (mass > level * total)
        return support, set_bound(problem, support, row_dual, cone_z, cone_w)

    def smaller_levels(first):
        chosen = first
        for level in reversed(levels[1:]):  # the largest valid level is assigned last
            support, bound = candidate(level)
            chosen = jax.tree_util.tree_map(
                lambda new, old, v=bound.valid: jnp.where(v, new, old), (support, bound), chosen
            )
        return chosen

    first = candidate(levels[0])
    if len(levels) == 1:
        return first
    # The usual case, a valid first level, evaluates one set (under vmap both branches run, as a select).
    return jax.lax.cond(first[1].valid, lambda: first, lambda: smaller_levels(first))


def inlier_check(problem: Problem, inliers, x, rtol: float):
    """``(valid, max_residual)``: the kept-set check of the module docstring (user's units)."""
    inliers = inliers & problem.mask
    res = residuals(problem, x)
    max_res = jnp.max(jnp.where(inliers, res, 0.0), initial=0.0)
    ok = jnp.all(jnp.isfinite(x)) & (max_res <= problem.delta_user * (1.0 + rtol))
    if problem.has_depth:
        depth = jnp.max(jnp.where(inliers, depth_violations(problem, x), 0.0), initial=0.0)
        ok = ok & (depth <= depth_tolerance(problem, rtol, jnp))
    return ok, jnp.where(jnp.all(jnp.isfinite(x)), max_res, jnp.inf)


def valid_input(problem: Problem) -> jax.Array:
    """Whether every coefficient is finite and ``delta > 0`` (the builders check concrete inputs themselves)."""
    finite = [jnp.all(jnp.isfinite(leaf)) for leaf in (problem.A, problem.b, problem.c, problem.d, problem.delta)]
    return jnp.all(jnp.stack(finite)) & (problem.delta > 0)
