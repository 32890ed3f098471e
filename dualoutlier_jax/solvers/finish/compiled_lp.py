"""Compiled exact vertex finish of the L1 LP (JAX; one problem, ``vmap`` over a batch).

The program is Algorithm 2's LP on the explicit rows ``G x - g`` of a dense problem::

    min_x f(x) = sum_r u_r max(0, G_r x - g_r)        (u_r = weight of the row's measurement, 0 if inactive)

with dual ``max_y -g^T y`` s.t. ``G^T y = 0``, ``0 <= y <= u``. This is the simplex method of
:func:`~dualoutlier_jax.solvers.finish.host_l1.finish_l1` written with fixed shapes, so that it compiles and
vectorises; the host method stays the fallback for every case this one gives up on.

Working set: the method pivots on ``W = min(R, max(512, 16 n, R // 4))`` rows, those nearest to their breakpoint
(relative to the classification tolerance ``1e-12 (|G| |x| + |g|)``, by powers of two). Every other row
keeps its class (violated or satisfied) and enters as the constant gradient ``c = sum_{violated} u_r G_r``.

* Crash (from ``x0``): ``n`` exact line minimisations, each along the projection ``d`` of ``-grad f`` onto
  the null space of the rows already active (or along ``-d`` where that descends and ``d`` does not), each
  adding the row of the first breakpoint ahead where the slope turns nonnegative.
* Pivots: at a vertex with active rows ``A`` the duals are ``y_V = u_V`` on the violated rows, ``0`` on the
  satisfied ones and ``G_A^T y_A = -G_V^T u_V - c``; the vertex is optimal iff ``0 <= y_A <= u_A`` (to
  ``1e-9 max(1, max u)``). Otherwise the most violating active row leaves and the exact line minimisation
  along its edge (``G_A d = +-e_j``) picks the entering row.
* Rounds: at the working set's optimal vertex every other row is checked. If none changed class the
  vertex is optimal for the whole program; otherwise the working set is chosen again at the vertex (its
  active rows and the rows that changed class first) and the pivots go on, up to ``max_rounds`` rounds.

* Long steps: where the working rows alone leave an edge (or a crash line) without a minimum, the line is
  minimised on all rows (up to ``LONG_STEP_PASSES`` breakpoints one at a time, then one sort), and the next
  round starts from the vertex reached.

Termination and verification: the answer is accepted (``ok``) only when a round ended at an optimal
vertex with no outside row changed, the basis rows are at their breakpoints to the classification
tolerance, and on all rows the duals are within ``[0, u]``, the primal-dual gap is at most ``1e-9 (1 + f)``
and ``||G^T y||_inf <= 1e-9 || |G|^T y ||_inf``: the certificate the host finish checks. The method gives up
(``ok = False``, with a :class:`~dualoutlier_jax.status.FINISH` reason) after ``max_pivots`` pivots, after
``5 n + 20`` pivots in a row that do not move (degenerate cycling, which is also what duplicated measurements
lead to: a basis row that needs a dual above its weight lets its copy in and out), on a singular basis, when a
line has no minimum even on all rows (e.g. unknowns that no row determines), or after ``max_rounds`` rounds; the caller
then uses the host method, which merges duplicates, perturbs degenerate vertices and works in the row space.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ...problems.fractional import Problem
from ...problems.rows import linear_rows
from ...status import FINISH
from .checks import CLASSIFY_TOL, DUAL_TOL, GAP_TOL, classify_tol, gap_ok
from .line_search import (
    _edge_slope,
    _first_crossing,
    _Rows,
    _rows,
    _search_all_rows,
)

_CLOSENESS_BINS = 130  # powers of two 2^-64 .. 2^64 of |res| / tol, and 0
MAX_ROUNDS = 32  # working-set rounds before the finish gives up (PDHG.finish_rounds)


class VertexFinish(NamedTuple):
    """Result of :func:`l1_vertex_finish` (a leading batch axis under ``vmap``).

    ``x (n,)``; ``row_dual (m, r)`` and ``row_slack (m, r) = max(0, G x - g)`` on the active rows (zero
    elsewhere); ``value`` the L1 objective at ``x``; ``pivots`` counts crash steps and pivots; ``rounds``
    the working sets used; ``ok`` says whether the certificate of the module docstring holds (otherwise the
    other fields are not meaningful) and ``reason`` why not (a :class:`~dualoutlier_jax.status.FINISH` member).
    """

    x: jax.Array
    row_dual: jax.Array
    row_slack: jax.Array
    value: jax.Array
    pivots: jax.Array
    rounds: jax.Array
    ok: jax.Array
    reason: FINISH


class _RowsVertex(NamedTuple):
    """Result of :func:`_vertex_rows` on explicit rows: ``x``, row duals ``y``, the objective ``value``."""

    x: jax.Array
    y: jax.Array
    value: jax.Array
    pivots: jax.Array
    rounds: jax.Array
    ok: jax.Array
    reason: FINISH


class _PivotState(NamedTuple):
    """Pivots on the working rows: ``basis (n,)`` local indices of the active rows."""

    basis: jax.Array
    z: jax.Array
    dual: jax.Array
    pivots: jax.Array
    stalled: jax.Array
    optimal: jax.Array
    reason: FINISH
    ray: jax.Array
    leaving: jax.Array
    leaving_slope: jax.Array


class _RoundState(NamedTuple):
    """Working-set rounds: ``basis (n,)`` row indices of the vertex ``z``, and at ``z`` every row's
    ``residual``, classification tolerance ``tie_tol`` and class ``violated``; ``promote (R,)`` the rows the next
    working set takes first after the basis (those that changed class); ``working (W,)`` and
    ``outside_violated (R,)`` (the class the rows outside it entered ``c`` with) of the last round."""

    basis: jax.Array
    z: jax.Array
    residual: jax.Array
    tie_tol: jax.Array
    violated: jax.Array
    promote: jax.Array
    working: jax.Array
    outside_violated: jax.Array
    dual: jax.Array
    pivots: jax.Array
    rounds: jax.Array
    done: jax.Array
    reason: FINISH


def _crash(rows: _Rows, working, c, c0, z):
    """``n`` exact line minimisations from ``z`` to a vertex (module docstring), on the rows ``working``
    with the others and the linear term ``c0`` as the constant gradient ``c``; a line along which the
    working rows alone have no minimum is searched again on all rows (with ``c0``). Returns
    ``(z, basis, ok)`` with ``basis`` row indices."""
    G = rows.G
    R, n = G.shape
    Gw, gw, uw, valid = G[working], rows.g[working], rows.u[working], rows.valid[working]
    abs_Gw, abs_gw, row_norm = rows.abs_G[working], rows.abs_g[working], rows.norm[working]

    def step(k, carry):
        z, basis, Q, ok = carry
        projector = jnp.eye(n, dtype=G.dtype) - Q @ Q.T
        res = Gw @ z - gw
        tol = classify_tol(abs_Gw, abs_gw, z)
        grad = Gw.T @ jnp.where(res > tol, uw, 0.0) + c
        d = -projector @ grad
        flat = jnp.linalg.norm(d) <= 1e-14 * (1.0 + jnp.linalg.norm(grad))
        d = jnp.where(flat, projector[:, jnp.argmax(jnp.linalg.norm(projector, axis=0))], d)
        in_basis = jnp.zeros(R, bool).at[jnp.where(jnp.arange(n) < k, basis, R)].set(True, mode="drop")
        a = Gw @ d
        eligible = valid & ~in_basis[working] & (jnp.abs(a) > 1e-14 * row_norm * jnp.linalg.norm(d))
        tie = jnp.abs(res) <= tol
        res = jnp.where(tie, 0.0, res)
        slope_forward = _edge_slope(res, a, uw, tie, eligible, c @ d)[0]
        backward = (slope_forward >= 0) & (_edge_slope(res, -a, uw, tie, eligible, -(c @ d))[0] < 0)
        d = jnp.where(backward, -d, d)
        a = jnp.where(backward, -a, a)
        t, local_row, found = _first_crossing(*_edge_slope(res, a, uw, tie, eligible, c @ d))
        t, row, found = jax.lax.cond(
            found,
            lambda: (t, working[local_row], found),
            lambda: _search_all_rows(rows, in_basis, z, d, c0 @ d, either_way=True),
        )
        z = z + t * d
        basis = basis.at[k].set(row.astype(jnp.int32))
        direction = projector @ G[row]
        Q = Q.at[:, k].set(direction / jnp.maximum(jnp.linalg.norm(direction), 1e-300))
        return z, basis, Q, ok & found

    init = (z, jnp.zeros(n, jnp.int32), jnp.zeros((n, n), G.dtype), jnp.ones((), bool))
    z, basis, _, ok = jax.lax.fori_loop(0, n, step, init)
    return z, basis, ok


def _pivots(rows: _Rows, c, basis, z, max_pivots):
    """Pivots from the vertex of ``basis`` to an optimal vertex of the (working) ``rows`` (module docstring)."""
    G, g, u, valid, abs_G, abs_g = rows.G, rows.g, rows.u, rows.valid, rows.abs_G, rows.abs_g
    R, n = G.shape
    dual_tol = DUAL_TOL * jnp.maximum(1.0, jnp.max(u))
    stall_limit = 5 * n + 20
    eye = jnp.eye(n, dtype=G.dtype)

    def body(s: _PivotState) -> _PivotState:
        B = G[s.basis]
        solved = jnp.linalg.solve(B, jnp.concatenate([eye, g[s.basis][:, None]], axis=1))  # one factorisation
        inverse, z = solved[:, :n], solved[:, n]
        in_basis = jnp.zeros(R, bool).at[s.basis].set(True)
        res = jnp.where(in_basis, 0.0, G @ z - g)
        tol = classify_tol(abs_G, abs_g, z)
        violated = (res > tol) & ~in_basis & valid
        y_basis = inverse.T @ (-G.T @ jnp.where(violated, u, 0.0) - c)
        u_basis = u[s.basis]
        bad = jnp.maximum(-y_basis, y_basis - u_basis)
        j = jnp.argmax(bad)
        finite = jnp.all(jnp.isfinite(inverse)) & jnp.all(jnp.isfinite(y_basis))
        optimal = finite & (bad[j] <= dual_tol)
        dual = jnp.where(violated, u, 0.0).at[s.basis].set(jnp.clip(y_basis, 0.0, u_basis))

        sigma = jnp.where(y_basis[j] < 0, -1.0, 1.0)
        d = sigma * inverse[:, j]
        a = G @ d
        tie = jnp.abs(res) <= tol
        leaving_slope = jnp.where(sigma > 0, u_basis[j], 0.0)
        edge = _edge_slope(jnp.where(tie, 0.0, res), a, u, tie, valid & ~in_basis, leaving_slope + c @ d)
        t, row, found = _first_crossing(*edge)
        moved = jnp.abs(t) * jnp.max(jnp.abs(d)) > 1e-12 * (1.0 + jnp.max(jnp.abs(z)))
        stalled = jnp.where(moved, 0, s.stalled + 1)
        reason = FINISH.where(stalled > stall_limit, FINISH.degenerate_stall, FINISH.none)
        reason = FINISH.where(~found, FINISH.edge_unbounded, reason)
        reason = FINISH.where(optimal, FINISH.none, reason)
        reason = FINISH.where(~finite, FINISH.singular_basis, reason)
        pivot = ~optimal & (reason == FINISH.none)
        return _PivotState(
            ray=d,
            leaving=j.astype(jnp.int32),
            leaving_slope=leaving_slope,
            basis=jnp.where(pivot, s.basis.at[j].set(row.astype(jnp.int32)), s.basis),
            z=z,
            dual=dual,
            pivots=s.pivots + pivot.astype(jnp.int32),
            stalled=stalled,
            optimal=optimal,
            reason=reason,
        )

    init = _PivotState(
        basis=basis,
        z=z,
        dual=jnp.zeros(R, G.dtype),
        pivots=jnp.zeros((), jnp.int32),
        stalled=jnp.zeros((), jnp.int32),
        optimal=jnp.zeros((), bool),
        reason=FINISH.none,
        ray=jnp.zeros(n, G.dtype),
        leaving=jnp.zeros((), jnp.int32),
        leaving_slope=jnp.zeros((), G.dtype),
    )
    final = jax.lax.while_loop(lambda s: ~s.optimal & (s.reason == FINISH.none) & (s.pivots < max_pivots), body, init)
    capped = ~final.optimal & (final.reason == FINISH.none)
    return final._replace(reason=FINISH.where(capped, FINISH.pivot_cap, final.reason))


def _nearest_rows(closeness, first, promote, valid, W: int):
    """Indices of ``W`` rows: the ``first`` rows, then the ``promote`` rows, then the other valid rows, then
    the rest; within each group by increasing power of two of ``closeness`` (row order within one power)."""
    exponent = jnp.where(closeness > 0, jnp.clip(jnp.frexp(closeness)[1], -64, 64) + 65, 0)
    group = jnp.where(first, 0, jnp.where(promote, 1, jnp.where(valid, 2, 3)))
    key = group * _CLOSENESS_BINS + exponent
    top = 4 * _CLOSENESS_BINS

    def bisect(_, bounds):
        low, high = bounds
        mid = (low + high) // 2
        enough = jnp.sum(key <= mid) >= W
        return jnp.where(enough, low, mid + 1), jnp.where(enough, mid, high)

    _, cut = jax.lax.fori_loop(0, 10, bisect, (jnp.zeros((), jnp.int32), jnp.asarray(top, jnp.int32)))
    below = key < cut
    at_cut = key == cut
    take = below | (at_cut & (jnp.cumsum(at_cut) <= W - jnp.sum(below)))
    position = jnp.cumsum(take) - 1
    rows = jnp.arange(closeness.shape[0], dtype=jnp.int32)
    return jnp.zeros(W, jnp.int32).at[jnp.where(take, position, W)].set(rows, mode="drop")


def working_set_size(num_rows: int, n: int) -> int:
    """``min(R, max(512, 16 n, R // 4))``: the number of rows the compiled finish pivots on. A pivot's cost grows
    with the working set, a round's (the check of every other row, a new working set) with ``R``; a working set
    too small for the rows that decide the vertex spends rounds, and gives up after ``max_rounds`` of them."""
    return min(num_rows, max(512, 16 * n, num_rows // 4))


def _vertex_rows(G, g, u, c0, x0, max_pivots, max_rounds):
    """Optimal vertex of ``min_z c0^T z + sum_r u_r max(0, G_r z - g_r)`` from ``x0`` (rows with ``u_r = 0``
    ignored): the crash, pivots and rounds of the module docstring, and the certificate (dual
    ``max -g^T y`` s.t. ``G^T y + c0 = 0``, ``0 <= y <= u``).

    One function on purpose: one ``lax.while_loop`` of pivots whose carry (working set, factor, multipliers, x)
    every step updates.
    """
    R, n = G.shape
    rows = _rows(G, g, u)
    valid_rows = rows.valid
    W = working_set_size(R, n)

    def classify(x):
        res = G @ x - g
        tol = classify_tol(rows.abs_G, rows.abs_g, x)
        return res, tol, valid_rows & (res > tol)

    none = jnp.zeros(R, bool)
    x0 = jnp.where(jnp.isfinite(x0), jnp.asarray(x0, G.dtype), 0.0)
    res0, tol0, violated0 = classify(x0)
    crash_rows = _nearest_rows(jnp.abs(res0) / tol0, none, none, valid_rows, W)
    crash_outside = jnp.ones(R, bool).at[crash_rows].set(False)
    crash_c = c0 + G.T @ jnp.where(crash_outside & violated0, u, 0.0)
    z, basis, crash_ok = _crash(rows, crash_rows, crash_c, c0, x0)

    def round_body(s: _RoundState) -> _RoundState:
        in_basis = none.at[s.basis].set(True)
        working = _nearest_rows(jnp.abs(s.residual) / s.tie_tol, in_basis, s.promote, valid_rows, W)
        outside = jnp.ones(R, bool).at[working].set(False)
        outside_violated = outside & s.violated
        c = c0 + G.T @ jnp.where(outside_violated, u, 0.0)
        local = jnp.full(R, -1, jnp.int32).at[working].set(jnp.arange(W, dtype=jnp.int32))[s.basis]
        working_rows = jax.tree_util.tree_map(lambda leaf: leaf[working], rows)
        pivots = _pivots(working_rows, c, jnp.maximum(local, 0), s.z, max_pivots - s.pivots)
        basis = working[pivots.basis]
        # An edge along which the working rows alone have no minimum: minimise along it on all rows (a long
        # step), and go on from the vertex reached with a working set around it.
        unbounded = pivots.reason == FINISH.edge_unbounded
        t, row, found = jax.lax.cond(
            unbounded,
            lambda: _search_all_rows(
                rows, none.at[basis].set(True), pivots.z, pivots.ray, pivots.leaving_slope + c0 @ pivots.ray
            ),
            lambda: (jnp.zeros((), G.dtype), jnp.zeros((), jnp.int32), jnp.zeros((), bool)),
        )
        long_step = unbounded & found
        z_next = jnp.where(long_step, pivots.z + t * pivots.ray, pivots.z)
        residual, tie_tol, violated = classify(z_next)  # also the next round's classification
        # (after a long step the round is not done and promotes nothing, so ``changed`` only counts without one)
        changed = outside & valid_rows & (violated != outside_violated)
        reason = FINISH.where(
            jnp.any(local < 0), FINISH.singular_basis, FINISH.where(long_step, FINISH.none, pivots.reason)
        )
        return _RoundState(
            basis=jnp.where(long_step, basis.at[pivots.leaving].set(row), basis),
            z=z_next,
            residual=residual,
            tie_tol=tie_tol,
            violated=violated,
            promote=changed & ~long_step,
            working=working,
            outside_violated=outside_violated,
            dual=pivots.dual,
            pivots=s.pivots + pivots.pivots + long_step.astype(jnp.int32),
            rounds=s.rounds + 1,
            done=pivots.optimal & ~jnp.any(changed) & (reason == FINISH.none),
            reason=reason,
        )

    residual, tie_tol, violated = classify(z)
    init = _RoundState(
        basis=basis,
        z=z,
        residual=residual,
        tie_tol=tie_tol,
        violated=violated,
        promote=none,
        working=crash_rows,
        outside_violated=crash_outside & violated0,
        dual=jnp.zeros(W, G.dtype),
        pivots=jnp.zeros((), jnp.int32),
        rounds=jnp.zeros((), jnp.int32),
        done=jnp.zeros((), bool),
        reason=FINISH.where(crash_ok, FINISH.none, FINISH.crash_unbounded),
    )
    final = jax.lax.while_loop(
        lambda s: ~s.done & (s.reason == FINISH.none) & (s.rounds < max_rounds), round_body, init
    )

    x = final.z
    outside = jnp.ones(R, bool).at[final.working].set(False)
    # The basis rows are at their breakpoint (zero residual) to the classification tolerance.
    basis_tight = jnp.all(jnp.abs(final.residual[final.basis]) <= final.tie_tol[final.basis])
    res = final.residual.at[final.basis].set(0.0)
    y = (
        jnp.where(outside & final.outside_violated, u, 0.0)
        .at[final.working]
        .set(jnp.where(valid_rows[final.working], final.dual, 0.0))
    )
    value = c0 @ x + jnp.sum(u * jnp.maximum(res, 0.0))
    stationarity = jnp.max(jnp.abs(G.T @ y + c0))
    certified = (
        basis_tight
        & gap_ok(value, -g @ y)
        & (stationarity <= DUAL_TOL * (jnp.max(rows.abs_G.T @ y) + jnp.max(jnp.abs(c0))) + 1e-300)
        & jnp.all((y >= 0) & (y <= u))
        & jnp.all(jnp.isfinite(x))
    )
    reason = FINISH.where(certified, FINISH.none, FINISH.certificate_failed)
    reason = FINISH.where(~final.done, FINISH.working_sets_exhausted, reason)
    reason = FINISH.where(final.reason != FINISH.none, final.reason, reason)
    return _RowsVertex(x, y, value, final.pivots + n, final.rounds, final.done & certified, reason)


@jax.jit
def l1_vertex_finish(
    problem: Problem,
    active: jax.Array,
    weights: jax.Array,
    x0: jax.Array,
    max_pivots=200,
    max_rounds=MAX_ROUNDS,
) -> VertexFinish:
    """Exact vertex of Algorithm 2's L1 LP from ``x0`` for one dense max-norm problem (module docstring).

    ``active (m,)`` bool and ``weights (m,)`` select and weight the measurements (``mask`` applies too);
    ``max_pivots`` caps the pivots after the crash and ``max_rounds`` the working sets (both may be traced;
    changing them does not recompile). ``ok`` in the result says whether it succeeded.
    """
    if problem.norm != "linf" or not problem.dense:
        raise ValueError("l1_vertex_finish takes a dense max-norm (norm='linf') problem")
    coef, rhs = linear_rows(problem)
    m, r, n = coef.shape
    G, g = coef.reshape(m * r, n), rhs.reshape(m * r)
    measurement_ok = active & problem.mask
    u = jnp.repeat(jnp.where(measurement_ok, jnp.asarray(weights, G.dtype), 0.0), r)
    vertex = _vertex_rows(G, g, u, jnp.zeros(n, G.dtype), x0, max_pivots, max_rounds)
    row_ok = jnp.repeat(measurement_ok, r)
    return VertexFinish(
        x=vertex.x,
        row_dual=vertex.y.reshape(m, r),
        row_slack=jnp.where(row_ok, jnp.maximum(G @ vertex.x - g, 0.0), 0.0).reshape(m, r),
        value=vertex.value,
        pivots=vertex.pivots,
        rounds=vertex.rounds,
        ok=vertex.ok,
        reason=vertex.reason,
    )


FEASIBILITY_PENALTY = 2.0


@jax.jit
def feasibility_vertex_finish(
    problem: Problem, active: jax.Array, x0: jax.Array, max_pivots=200, max_rounds=MAX_ROUNDS, slack_lower=0.0
) -> VertexFinish:
    """Exact vertex of Algorithm 1's LP ``min_{x, s >= L} s`` s.t. ``G x - g <= s`` from ``x0`` (one dense
    max-norm problem; ``active (m,)`` and ``mask`` select the measurements; ``L = slack_lower``, 0 for Algorithm
    1, ``-delta`` for the deepest point of a consistent set, see :mod:`dualoutlier_jax.algorithms.interior`).

    Solved as the exact penalty ``min_{x, s} s + 2 sum_r max(0, G_r x - g_r - s) + 2 max(0, L - s)`` by the
    method of the module docstring on the rows ``[G, -1]`` and ``[0, -1]``: the LP's duals satisfy ``y >= 0``,
    ``1^T y + y_s = 1``, so every one is below the penalty weight 2 and the two programs have the same
    minimisers. Accepted (``ok``) with the penalty problem's certificate and, on the LP itself, a primal
    value ``max(L, max_r (G_r x - g_r))`` within ``1e-9 (1 + |value|)`` of both ``s`` and ``-g^T y + L y_s``. A
    value below ``1e-12 (1 + |g| + |G| |x|)`` is rounding and reported as ``min(value, 0)`` with zero duals (then
    ``y = 0`` is optimal), as the host finish does; otherwise the row duals are normalised to ``1^T y = 1``.
    """
    if problem.norm != "linf" or not problem.dense:
        raise ValueError("feasibility_vertex_finish takes a dense max-norm (norm='linf') problem")
    coef, rhs = linear_rows(problem)
    m, r, n = coef.shape
    R = m * r
    G, g = coef.reshape(R, n), rhs.reshape(R)
    row_ok = jnp.repeat(active & problem.mask, r)
    augmented = jnp.concatenate(
        [jnp.concatenate([G, -jnp.ones((R, 1), G.dtype)], axis=1), jnp.zeros((1, n + 1), G.dtype).at[0, n].set(-1.0)]
    )
    u = jnp.concatenate([jnp.where(row_ok, FEASIBILITY_PENALTY, 0.0), jnp.full(1, FEASIBILITY_PENALTY)]).astype(G.dtype)
    x0 = jnp.where(jnp.isfinite(x0), jnp.asarray(x0, G.dtype), 0.0)
    lower = jnp.asarray(slack_lower, G.dtype)
    s0 = jnp.maximum(jnp.max(jnp.where(row_ok, G @ x0 - g, lower)), lower)
    c0 = jnp.zeros(n + 1, G.dtype).at[n].set(1.0)
    rhs = jnp.concatenate([g, -lower[None]])
    vertex = _vertex_rows(augmented, rhs, u, c0, jnp.append(x0, s0), max_pivots, max_rounds)
    x, s = vertex.x[:n], vertex.x[n]
    residual = G @ x - g
    value = jnp.maximum(jnp.max(jnp.where(row_ok, residual, -jnp.inf)), lower)
    y = vertex.y[:R]
    close = lambda a, b: jnp.abs(a - b) <= GAP_TOL * (1.0 + jnp.abs(value))  # noqa: E731
    exact = close(value, s) & close(value, -rhs @ vertex.y)
    # s <= 0 to rounding (as the host finish decides it): the value is min(s, 0) and y = 0 is optimal.
    rounding = CLASSIFY_TOL * (1.0 + jnp.max(jnp.abs(g)) + jnp.max(jnp.abs(G)) * jnp.sum(jnp.abs(x)))
    positive = value > rounding
    value = jnp.where(positive, value, jnp.minimum(value, 0.0))
    total = jnp.sum(y)
    y = jnp.where(positive, y / jnp.where(total > 0, total, 1.0), 0.0)
    ok = vertex.ok & exact & (~positive | (total > 0))
    return VertexFinish(
        x=x,
        row_dual=y.reshape(m, r),
        row_slack=jnp.where(row_ok, jnp.maximum(residual, 0.0), 0.0).reshape(m, r),
        value=value,
        pivots=vertex.pivots,
        rounds=vertex.rounds,
        ok=ok,
        reason=FINISH.where(vertex.ok & ~exact, FINISH.certificate_failed, vertex.reason),
    )


def vertex_finish(
    problem: Problem, program: str, active, weights, x0, max_pivots=200, max_rounds=MAX_ROUNDS
) -> VertexFinish:
    """:func:`l1_vertex_finish` (``program="l1"``) or :func:`feasibility_vertex_finish` (``"feasibility"``,
    which has no weights)."""
    if program == "l1":
        return l1_vertex_finish(problem, active, weights, x0, max_pivots, max_rounds)
    if program == "feasibility":
        return feasibility_vertex_finish(problem, active, x0, max_pivots, max_rounds)
    raise ValueError(f"program must be 'l1' or 'feasibility', got {program!r}")
