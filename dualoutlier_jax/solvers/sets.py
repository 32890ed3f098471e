"""Euclidean projections onto the dual sets of the saddle form (:mod:`dualoutlier_jax.solvers.pdhg`), in JAX.

All functions work on one problem and are written with ``jnp.where`` only, so they ``jit`` and
``vmap``. ``ok`` masks say which entries are free; the others are projected to 0.

* box ``0 <= y <= upper`` (the ``"l1"`` program, linear rows);
* capped simplex ``y >= 0, 1^T y <= 1`` (the ``"feasibility"`` program, linear rows);
* second-order cones ``||w_i|| <= z_i``, optionally capped ``z_i <= upper_i`` (``"l1"``) or coupled with
  the rows through ``1^T y + 1^T z <= 1`` (``"feasibility"``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def project_box(v: jax.Array, upper: jax.Array) -> jax.Array:
    """Projection onto ``{0 <= y <= upper}`` (``upper = 0`` pins an entry to 0)."""
    return jnp.clip(v, 0.0, upper)


def project_capped_simplex(v: jax.Array, ok: jax.Array, max_rounds: int = 200) -> jax.Array:
    """Exact projection of ``v`` (any shape) onto ``{y >= 0, 1^T y <= 1, y = 0 where not ok}``.

    If the clipped vector already sums to at most 1 it is the answer; otherwise the projection is the
    one onto the simplex ``1^T y = 1``, ``max(v - theta, 0)``, with ``theta`` found by Michelot's
    fixed point ``theta <- (sum_{v > theta} v - 1) / |{v > theta}|``: it increases monotonically from
    below and stops, exactly, once the set ``{v > theta}`` no longer changes (no sort needed).
    """
    okf = ok.reshape(-1)
    flat = jnp.where(okf, v.reshape(-1), -jnp.inf)
    clipped = jnp.maximum(flat, 0.0)

    def update(theta):
        sel = flat > theta
        count = jnp.sum(sel)
        return (jnp.sum(jnp.where(sel, flat, 0.0)) - 1.0) / jnp.maximum(count, 1)

    def cond(carry):
        theta, previous, rounds = carry
        return (theta > previous) & (rounds < max_rounds)

    def body(carry):
        theta, _, rounds = carry
        return update(theta), theta, rounds + 1

    theta0 = update(jnp.asarray(-jnp.inf, v.dtype))
    theta, _, _ = jax.lax.while_loop(cond, body, (update(theta0), theta0, jnp.zeros((), jnp.int32)))
    simplex = jnp.maximum(flat - theta, 0.0)
    out = jnp.where(jnp.sum(clipped) <= 1.0, clipped, simplex)
    return out.reshape(v.shape)


def safe_norm(w: jax.Array) -> jax.Array:
    """``||w_i||_2`` over the last axis, with a finite (zero) derivative at ``w_i = 0``."""
    squared = jnp.sum(w * w, axis=-1)
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def project_soc(z: jax.Array, w: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Projection of ``(z_i, w_i)`` onto ``{||w_i||_2 <= z_i}``; ``z (m,)``, ``w (m, k)``.

    ``(z, w)`` inside: unchanged; in the polar cone ``||w|| <= -z``: the apex; else
    ``((z + ||w||) / 2) (1, w / ||w||)``. Differentiable almost everywhere, with finite derivatives at the apex.
    """
    norm = safe_norm(w)
    inside = norm <= z
    polar = norm <= -z
    t = 0.5 * (z + norm)
    factor = t / jnp.where(norm > 0, norm, 1.0)
    z_out = jnp.where(inside, z, jnp.where(polar, 0.0, t))
    w_out = jnp.where(inside[:, None], w, jnp.where(polar[:, None], 0.0, factor[:, None] * w))
    return z_out, w_out


def project_capped_soc(z: jax.Array, w: jax.Array, upper: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Projection onto ``{||w_i|| <= z_i <= upper_i}``: the cone projection when it respects the cap,
    else the projection onto the cap face ``{z_i = upper_i, ||w_i|| <= upper_i}``."""
    zc, wc = project_soc(z, w)
    norm = safe_norm(w)
    shrink = jnp.minimum(1.0, upper / jnp.where(norm > 0, norm, 1.0))
    over = zc > upper
    return jnp.where(over, upper, zc), jnp.where(over[:, None], shrink[:, None] * w, wc)


def project_coupled_simplex_soc(
    y: jax.Array, y_ok: jax.Array, z: jax.Array, w: jax.Array, cone_ok: jax.Array, max_rounds: int = 200
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Projection onto ``{y >= 0, ||w_i|| <= z_i, 1^T y + 1^T z <= 1}`` (masked entries set to 0).

    The projection is ``y(theta) = max(y - theta, 0)``, ``(z, w)(theta) = P_soc(z - theta, w)`` with the
    smallest ``theta >= 0`` making the total at most 1. The total is convex, piecewise linear and
    nonincreasing in ``theta`` (slopes -1, -1/2, 0 per cone), so Newton's method from ``theta = 0``
    increases monotonically, never passes the root, and stops exactly after finitely many steps.
    """
    norm = safe_norm(w)

    def parts(theta):
        yt = jnp.where(y_ok, jnp.maximum(y - theta, 0.0), 0.0)
        zt, wt = project_soc(z - theta, w)
        zt = jnp.where(cone_ok, zt, 0.0)
        wt = jnp.where(cone_ok[:, None], wt, 0.0)
        return yt, zt, wt

    def newton(theta):
        yt, zt, _ = parts(theta)
        excess = jnp.sum(yt) + jnp.sum(zt) - 1.0
        gap = z - theta
        slope = jnp.sum(y_ok & (y > theta)) + jnp.sum(
            jnp.where(cone_ok, jnp.where(gap > norm, 1.0, jnp.where(gap > -norm, 0.5, 0.0)), 0.0)
        )
        return theta + jnp.where(slope > 0, excess / jnp.where(slope > 0, slope, 1.0), 0.0)

    def cond(carry):
        theta, previous, rounds = carry
        return (theta > previous) & (rounds < max_rounds)

    def body(carry):
        theta, _, rounds = carry
        return newton(theta), theta, rounds + 1

    start = jnp.zeros((), y.dtype)
    first = newton(start)
    theta, _, _ = jax.lax.while_loop(cond, body, (newton(first), first, jnp.zeros((), jnp.int32)))
    theta = jnp.maximum(first, theta)
    return parts(jnp.maximum(theta, 0.0))
