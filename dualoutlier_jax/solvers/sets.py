"""Euclidean projections onto the dual sets of the saddle form (NOTES section 1), in JAX.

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


def project_capped_simplex(v: jax.Array, ok: jax.Array) -> jax.Array:
    """Exact projection of ``v`` (any shape) onto ``{y >= 0, 1^T y <= 1, y = 0 where not ok}``.

    If the clipped vector already sums to at most 1 it is the answer; otherwise the projection is the
    one onto the simplex ``1^T y = 1``, found by the sort-and-threshold rule.
    """
    flat = v.reshape(-1)
    okf = ok.reshape(-1)
    clipped = jnp.where(okf, jnp.maximum(flat, 0.0), 0.0)
    masked = jnp.where(okf, flat, -jnp.inf)
    u = -jnp.sort(-masked)
    valid = jnp.isfinite(u)
    css = jnp.cumsum(jnp.where(valid, u, 0.0))
    j = jnp.arange(1, u.shape[0] + 1, dtype=v.dtype)
    cond = valid & (u - (css - 1.0) / j > 0)
    rho = jnp.max(jnp.where(cond, jnp.arange(u.shape[0]), 0))
    theta = (css[rho] - 1.0) / (rho + 1.0)
    simplex = jnp.where(okf, jnp.maximum(flat - theta, 0.0), 0.0)
    out = jnp.where(jnp.sum(clipped) <= 1.0, clipped, simplex)
    return out.reshape(v.shape)


def project_soc(z: jax.Array, w: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Projection of ``(z_i, w_i)`` onto ``{||w_i||_2 <= z_i}``; ``z (m,)``, ``w (m, k)``."""
    norm = jnp.linalg.norm(w, axis=-1)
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
    norm = jnp.linalg.norm(w, axis=-1)
    shrink = jnp.minimum(1.0, upper / jnp.where(norm > 0, norm, 1.0))
    over = zc > upper
    return jnp.where(over, upper, zc), jnp.where(over[:, None], shrink[:, None] * w, wc)


def project_coupled_simplex_soc(
    y: jax.Array, y_ok: jax.Array, z: jax.Array, w: jax.Array, cone_ok: jax.Array, bisections: int = 60
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Projection onto ``{y >= 0, ||w_i|| <= z_i, 1^T y + 1^T z <= 1}`` (masked entries set to 0).

    The projection is ``y(theta) = max(y - theta, 0)``, ``(z, w)(theta) = P_soc(z - theta, w)`` with the
    smallest ``theta >= 0`` making the total at most 1. The total is piecewise linear and
    nonincreasing in ``theta``: bisection brackets the root and a final secant step on the bracket
    (exact once it holds no breakpoint) finishes it.
    """

    def parts(theta):
        yt = jnp.where(y_ok, jnp.maximum(y - theta, 0.0), 0.0)
        zt, wt = project_soc(z - theta, w)
        zt = jnp.where(cone_ok, zt, 0.0)
        wt = jnp.where(cone_ok[:, None], wt, 0.0)
        return yt, zt, wt

    def total(theta):
        yt, zt, _ = parts(theta)
        return jnp.sum(yt) + jnp.sum(zt)

    hi0 = jnp.maximum(
        jnp.max(jnp.where(y_ok, y, 0.0), initial=0.0),
        jnp.max(jnp.where(cone_ok, z + jnp.linalg.norm(w, axis=-1), 0.0), initial=0.0),
    )

    def body(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        above = total(mid) > 1.0
        return jnp.where(above, mid, lo), jnp.where(above, hi, mid)

    lo, hi = jax.lax.fori_loop(0, bisections, body, (jnp.zeros_like(hi0), hi0))
    f_lo, f_hi = total(lo), total(hi)
    denom = f_lo - f_hi
    theta = jnp.where(denom > 0, lo + (f_lo - 1.0) * (hi - lo) / jnp.where(denom > 0, denom, 1.0), hi)
    theta = jnp.clip(theta, lo, hi)
    theta = jnp.where(total(0.0) <= 1.0, 0.0, theta)
    return parts(theta)
