"""One program solved inside a JAX trace: PDHG, then the compiled exact finish (pure; ``jax.vmap`` it).

The programs are those of :mod:`dualoutlier_jax.solvers.results` for the active measurements of one problem:
Algorithm 2's weighted L1 program (:func:`l1_program`) and Algorithm 1's feasibility program ``min_{x, s >= L} s``
(:func:`feasibility_program`). Each runs PDHG (:func:`~dualoutlier_jax.solvers.pdhg.pdhg_core`) to a screening
tolerance of :class:`~dualoutlier_jax.solvers.settings.PDHG` and hands its point (and cone duals) to the compiled
finish: the LP vertex method of :mod:`~dualoutlier_jax.solvers.finish.compiled_lp` (dense max-norm problems) or
Newton's method on the active cones of :mod:`~dualoutlier_jax.solvers.finish.compiled_cones` (dense Euclidean
problems without depth rows). Each finish certifies its own answer (``exact``).

* :func:`l1_program`: where the finish gives up, PDHG goes on from its point to a hundredth of the screening
  tolerance and the finish runs again, then to a ten-thousandth (one ``while_loop``, so the finish is compiled
  once and, under ``vmap``, a later tier runs only while some member needs it);
* :func:`feasibility_program`: one PDHG call (none when warm-started, ``cold=False``: the finish starts from the
  previous program's ``x``, its pivots capped at ``warm_finish_pivots * (n + 1)``) and one finish at the screening
  tolerance it is given; Algorithm 1 solves a program again at tighter tiers where that fails.

Where every try fails the result is PDHG's point with ``exact = False``; the callers say so in their status (the
host entry point then re-solves with the host finish). Problems no finish applies to (block-sparse, or SOCPs with
depth rows) get PDHG to ``tol`` alone: an approximate answer whose duals are not a vertex (``exact = False``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..problems.fractional import Problem
from ..status import FINISH, RESULTS
from .finish.compiled_cones import socp_feasibility_finish, socp_l1_finish
from .finish.compiled_lp import feasibility_vertex_finish, l1_vertex_finish
from .operators import rows_per_measurement
from .pdhg import PDHGOutput, pdhg_core
from .settings import PDHG, resolved


class Solved(NamedTuple):
    """One program's solution inside a trace (a leading batch axis under ``vmap``).

    ``x (n,)``; ``value`` the program's optimum (internal units); ``row_dual (m, r)``, ``cone_z (m,)`` and
    ``cone_w (m, k)`` the duals in the layout of :class:`~dualoutlier_jax.solvers.results.ProgramSolution` (the
    certificate's sign convention); ``exact`` whether a compiled finish certified the answer; ``status`` a
    :class:`~dualoutlier_jax.status.RESULTS` member: ``optimal`` when exact (or, where no finish applies, when PDHG
    converged), else PDHG's where it stopped short (``iteration_limit``, ``numerical_error``) or ``finish_failed``;
    ``reason`` a :class:`~dualoutlier_jax.status.FINISH` member, why the finish gave up (``none`` where it did not or
    none ran); ``iterations`` PDHG's iterations over every stage.
    """

    x: jax.Array
    value: jax.Array
    row_dual: jax.Array
    cone_z: jax.Array
    cone_w: jax.Array
    exact: jax.Array
    status: RESULTS
    reason: FINISH
    iterations: jax.Array


def finish_kind(problem: Problem) -> str | None:
    """``"vertex"`` (dense max-norm), ``"cone"`` (dense Euclidean without depth rows) or ``None``: the compiled
    finish that applies to ``problem`` (static)."""
    if not problem.dense:
        return None
    if problem.norm == "linf":
        return "vertex"
    return None if problem.has_depth else "cone"


def _empty_duals(problem: Problem):
    m, k = problem.b.shape
    dtype = problem.A.dtype
    return jnp.zeros((m, rows_per_measurement(problem)), dtype), jnp.zeros(m, dtype), jnp.zeros((m, k), dtype)


def _from_core(problem: Problem, out: PDHGOutput, iterations) -> Solved:
    row_dual, cone_z, cone_w = _empty_duals(problem)
    w = out.w if problem.norm == "l2" else cone_w
    return Solved(out.x, out.primal, out.y, out.z, w, jnp.zeros((), bool), out.status, FINISH.none, iterations)


def _from_finish(problem: Problem, finish, out: PDHGOutput, iterations) -> Solved:
    """A :class:`Solved` from a compiled finish (:class:`~dualoutlier_jax.solvers.finish.compiled_lp.VertexFinish`
    or :class:`~dualoutlier_jax.solvers.finish.compiled_cones.ConeFinish`) after PDHG's ``out``: the finish's answer
    where it certified one, PDHG's point otherwise, whose status is PDHG's where PDHG stopped short and
    ``finish_failed`` where PDHG converged or did not run (its ``reason`` the finish's)."""
    row_dual, cone_z, cone_w = _empty_duals(problem)
    if hasattr(finish, "row_dual"):
        row_dual = finish.row_dual
    else:
        cone_z, cone_w = finish.z, finish.w
    finished = Solved(
        finish.x, finish.value, row_dual, cone_z, cone_w, finish.ok, RESULTS.optimal, FINISH.none, iterations
    )
    unfinished = _from_core(problem, out, iterations)
    stopped_short = (out.status != RESULTS.optimal) & (out.iterations > 0)  # no iteration (a warm start): the finish
    status = RESULTS.where(stopped_short, out.status, RESULTS.finish_failed)
    return _select(finish.ok, finished, unfinished._replace(status=status, reason=finish.reason))


def _screen(problem: Problem, program: str, settings: PDHG) -> float:
    if problem.norm == "l2":
        return settings.socp_screen_tol
    return settings.feasibility_screen_tol if program == "feasibility" else resolved(settings, "traced").screen_tol


def _core(problem, active, weights, x0, y0, tol, max_iterations, program: str, settings: PDHG) -> PDHGOutput:
    return pdhg_core(
        problem, active, weights, x0, y0, tol, max_iterations, program=program, check_every=settings.check_every
    )


def _select(pred, a, b):
    return jax.tree_util.tree_map(lambda u, v: jnp.where(pred, u, v), a, b)


def _screen_then_finish(
    problem, active, weights, x_start, budget, max_pivots, program, settings, finish, screen=None
) -> Solved:
    """PDHG from ``x_start`` for at most ``budget`` iterations (``0``: none) to ``screen`` (default the screening
    tolerance of ``program``), then ``finish(active, weights, x, z, max_pivots)`` from its point; PDHG alone (to
    ``tol``) where no finish applies."""
    m, r = active.shape[0], rows_per_measurement(problem)
    y0 = jnp.zeros((m, r), x_start.dtype)
    if finish_kind(problem) is None:
        out = _core(problem, active, weights, x_start, y0, settings.tol, budget, program, settings)
        return _from_core(problem, out, out.iterations)
    screen = _screen(problem, program, settings) if screen is None else screen
    out = jax.lax.cond(
        jnp.asarray(budget) > 0,
        lambda: _core(problem, active, weights, x_start, y0, screen, budget, program, settings),
        lambda: _unmoved(problem, x_start),
    )
    fin = finish(active, weights, out.x, out.z, max_pivots)
    return _from_finish(problem, fin, out, out.iterations)


class _Tier(NamedTuple):
    tier: jax.Array
    x: jax.Array
    y: jax.Array
    solved: Solved
    iterations: jax.Array
    done: jax.Array


def _tiered(problem, active, weights, x0, program: str, settings: PDHG, finish, tols) -> Solved:
    """PDHG to ``tols[0]`` then ``finish``; where it gives up, PDHG on from its point (and row duals) to the next
    tolerance and the finish again: one ``while_loop`` (the finish is compiled once, and under ``vmap`` a tier
    runs only while some member needs it)."""
    m, r = active.shape[0], rows_per_measurement(problem)
    tols = jnp.asarray(tols, x0.dtype)

    def body(s: _Tier) -> _Tier:
        budget = settings.max_iterations - s.iterations
        out = _core(problem, active, weights, s.x, s.y, tols[s.tier], budget, program, settings)
        iterations = s.iterations + out.iterations
        fin = finish(active, weights, out.x, out.z, settings.max_pivots)
        solved = _from_finish(problem, fin, out, iterations)
        last = (
            (s.tier + 1 >= tols.shape[0])
            | (out.status == RESULTS.numerical_error)
            | (iterations >= settings.max_iterations)
        )
        return _Tier(s.tier + 1, out.x, out.y, solved, iterations, fin.ok | last)

    start = _from_core(problem, _unmoved(problem, x0), jnp.zeros((), jnp.int32))
    zero = jnp.zeros((), jnp.int32)
    init = _Tier(zero, x0, jnp.zeros((m, r), x0.dtype), start, zero, jnp.zeros((), bool))
    return jax.lax.while_loop(lambda s: ~s.done, body, init).solved


def l1_program(problem: Problem, weights: jax.Array, settings: PDHG) -> Solved:
    """Algorithm 2's program ``min_x sum_i w_i sum_{r in i} max(0, G_r x - g_r)`` (and cones) over ``mask`` of one
    problem, from ``x = 0``: PDHG to the screening tolerance, the finish, and where it gives up PDHG on to a
    hundredth of that tolerance and the finish again, then to a ten-thousandth (module docstring)."""
    x0 = jnp.zeros(problem.n, problem.A.dtype)
    if finish_kind(problem) is None:
        return _screen_then_finish(problem, problem.mask, weights, x0, settings.max_iterations, 0, "l1", settings, None)

    def finish(active, weights, x, z, max_pivots):
        if problem.norm == "linf":
            return l1_vertex_finish(problem, active, weights, x, max_pivots, settings.finish_rounds)
        return socp_l1_finish(problem, active, weights, x, z, settings.cone_rounds, settings.newton_steps)

    screen = _screen(problem, "l1", settings)
    tols = tuple(sorted({screen, max(screen / 100, settings.tol), max(screen / 10_000, settings.tol)}, reverse=True))
    return _tiered(problem, problem.mask, weights, x0, "l1", settings, finish, tols)


def feasibility_program(
    problem: Problem, active: jax.Array, x_start: jax.Array, cold, settings: PDHG, slack_lower=0.0, screen=None
) -> Solved:
    """Algorithm 1's program ``min_{x, s >= L} s`` s.t. every row / cone of ``mask & active`` is within delta up to
    ``s`` (``L = slack_lower``, may be traced; only LPs take ``L != 0``), from ``x_start``: PDHG to ``screen``
    (default the program's screening tolerance; may be traced) then the finish when ``cold`` (a bool, may be
    traced), the finish alone otherwise (module docstring). The duals of a positive value sum to 1."""
    active = active & problem.mask
    weights = jnp.ones(active.shape, problem.A.dtype)
    settings = resolved(settings, "traced")
    cold = jnp.asarray(cold) | (settings.warm_finish_pivots == 0)

    def finish(active, weights, x, z, max_pivots):
        if problem.norm == "linf":
            return feasibility_vertex_finish(problem, active, x, max_pivots, settings.finish_rounds, slack_lower)
        return socp_feasibility_finish(problem, active, x, z, settings.cone_rounds, settings.newton_steps)

    budget = jnp.where(cold, settings.max_iterations, 0)
    warm_cap = settings.warm_finish_pivots * (problem.n + 1)
    max_pivots = jnp.where(cold, settings.max_pivots, warm_cap)
    if finish_kind(problem) is None:
        budget = settings.max_iterations
    return _screen_then_finish(
        problem, active, weights, x_start, budget, max_pivots, "feasibility", settings, finish, screen
    )


def _unmoved(problem: Problem, x) -> PDHGOutput:
    """The :class:`PDHGOutput` of no PDHG iteration from ``x`` (zero duals, status ``iteration_limit``), with the
    shapes of :func:`~dualoutlier_jax.solvers.pdhg.pdhg_core`'s output."""
    row_dual, cone_z, _ = _empty_duals(problem)
    k = problem.measurement_dim if problem.norm == "l2" else 0
    zero, count = jnp.zeros((), x.dtype), jnp.zeros((), jnp.int32)
    w = jnp.zeros((cone_z.shape[0], k), x.dtype)
    return PDHGOutput(x, row_dual, cone_z, w, zero, zero, zero, zero, count, RESULTS.iteration_limit, count)
