"""Exact line minimisation of the L1 objective for the compiled vertex finish (:mod:`.compiled_lp`), JAX.

Along ``x + t d`` the objective ``sum_r u_r max(0, G_r x - g_r)`` is piecewise linear in ``t``: each row with
``a_r = G_r d != 0`` has a breakpoint at ``t_r = -res_r / a_r`` where its slope contribution ``u_r |a_r|`` switches
on or off. The first crossing is the smallest ``t >= 0`` where the running slope turns nonnegative; on the working
rows it is found by a scan, on all rows (a long step) by ``LONG_STEP_PASSES`` breakpoints one at a time, then one
sort.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .checks import CLASSIFY_TOL, classify_tol


class _SearchState(NamedTuple):
    t: jax.Array
    slope: jax.Array
    row: jax.Array
    found: jax.Array
    exhausted: jax.Array
    passes: jax.Array


def _edge_slope(res, a, u, tie, eligible, extra_slope):
    """The slope just after ``t = 0`` of ``t -> extra_slope t + sum_eligible u_r max(0, res_r + t a_r)``, ties
    (rows at their breakpoint, ``res`` set to 0 there) counted on their left, and the breakpoints ahead:
    ``(slope0, ahead, weight)`` with ``ahead`` the breakpoint of each row (``inf`` where none lies ahead; a
    tie is a breakpoint at 0) and ``weight = u |a|`` the slope change there."""
    nonzero = eligible & (a != 0)
    t_row = -res / jnp.where(nonzero, a, 1.0)
    future = nonzero & ((t_row > 0) | tie)
    on_now = eligible & jnp.where(nonzero, jnp.where(future, a < 0, a > 0), res > 0)
    slope0 = jnp.sum(jnp.where(on_now, u * a, 0.0)) + extra_slope
    ahead = jnp.where(future, jnp.maximum(t_row, 0.0), jnp.inf)
    return slope0, ahead, jnp.where(future, u * jnp.abs(a), 0.0)


def _first_crossing(slope0, ahead, weight):
    """Minimise the convex piecewise-linear function of :func:`_edge_slope` over ``t >= 0``: take the
    breakpoints in increasing ``t`` (ties of ``t`` by row index, as a stable sort) until the slope is
    nonnegative up to rounding (``>= -1e-12`` times the total slope change). Usually only a few are taken.

    Returns ``(t, row, found)``; ``found`` is False when the slope stays negative (unbounded).
    """
    t, row, found, _ = _crossing_passes(slope0, ahead, weight, ahead.shape[0])
    return t, row, found


def _crossing_passes(slope0, ahead, weight, max_passes):
    """:func:`_first_crossing` taking at most ``max_passes`` breakpoints (one argmin each): ``(t, row, found,
    decided)``, ``decided`` False when the passes ran out before the slope turned or the breakpoints did."""
    floor = -CLASSIFY_TOL * (jnp.abs(slope0) + jnp.sum(weight))

    def step(s: _SearchState) -> _SearchState:
        row = jnp.argmin(s.t).astype(jnp.int32)
        exhausted = ~jnp.isfinite(s.t[row])
        slope = s.slope + jnp.where(exhausted, 0.0, weight[row])
        found = ~exhausted & (slope >= floor)
        return _SearchState(s.t.at[row].set(jnp.inf), slope, row, found, exhausted, s.passes + 1)

    zero = jnp.zeros((), jnp.int32)
    init = _SearchState(ahead, slope0, zero, jnp.zeros((), bool), jnp.zeros((), bool), zero)
    final = jax.lax.while_loop(lambda s: ~s.found & ~s.exhausted & (s.passes < max_passes), step, init)
    return jnp.where(final.found, ahead[final.row], 0.0), final.row, final.found, final.found | final.exhausted


def _first_crossing_sorted(slope0, ahead, weight):
    """:func:`_first_crossing` by one stable sort of all breakpoints: for the rare line that needs many."""
    floor = -CLASSIFY_TOL * (jnp.abs(slope0) + jnp.sum(weight))
    order = jnp.argsort(ahead, stable=True)
    hit = (slope0 + jnp.cumsum(weight[order]) >= floor) & jnp.isfinite(ahead[order])
    first = jnp.argmax(hit)
    row = order[first].astype(jnp.int32)
    return jnp.where(hit[first], ahead[row], 0.0), row, hit[first]


LONG_STEP_PASSES = 32


def _first_crossing_all_rows(slope0, ahead, weight):
    """:func:`_first_crossing` on every row: up to ``LONG_STEP_PASSES`` breakpoints one at a time (a sort costs
    more than that on thousands of rows), the sort where more are needed. Both take the same breakpoint, up to the
    rounding of the running sum of slopes, which the sort adds in another order."""
    t, row, found, decided = _crossing_passes(slope0, ahead, weight, LONG_STEP_PASSES)
    return jax.lax.cond(decided, lambda: (t, row, found), lambda: _first_crossing_sorted(slope0, ahead, weight))


class _Rows(NamedTuple):
    """Explicit rows with the quantities every loop reuses: ``|G|``, ``|g|`` and the row norms."""

    G: jax.Array
    g: jax.Array
    u: jax.Array
    valid: jax.Array
    abs_G: jax.Array
    abs_g: jax.Array
    norm: jax.Array


def _rows(G, g, u) -> _Rows:
    return _Rows(G, g, u, u > 0, jnp.abs(G), jnp.abs(g), jnp.maximum(jnp.linalg.norm(G, axis=1), 1e-300))


def _search_all_rows(rows: _Rows, in_basis, z, d, extra_slope, either_way=False):
    """Line minimisation from ``z`` along ``d`` on every row (not the basis rows), ``extra_slope`` being the
    slope of the linear term along ``d``. With ``either_way`` the line is searched along ``-d`` instead
    when ``d`` does not descend there and ``-d`` does. Returns ``(t, row, found)``, ``t`` signed."""
    G, g, u, valid_rows, row_norm = rows.G, rows.g, rows.u, rows.valid, rows.norm
    res = G @ z - g
    tie = jnp.abs(res) <= classify_tol(rows.abs_G, rows.abs_g, z)
    res = jnp.where(tie, 0.0, res)
    a = G @ d
    eligible = valid_rows & ~in_basis & (jnp.abs(a) > 1e-14 * row_norm * jnp.linalg.norm(d))
    forward = _edge_slope(res, a, u, tie, eligible, extra_slope)[0]
    backward = either_way & (forward >= 0) & (_edge_slope(res, -a, u, tie, eligible, -extra_slope)[0] < 0)
    sign = jnp.where(backward, -1.0, 1.0)
    t, row, found = _first_crossing_all_rows(*_edge_slope(res, sign * a, u, tie, eligible, sign * extra_slope))
    return sign * t, row, found
