"""Algorithm 1 of Olsson, Eriksson and Hartley (2010) as a JAX function: iterated dual removal.

Repeat: solve the feasibility program ``min_{x, s >= 0} s`` s.t. every active residual row ``<= s`` (rows
``G x - g <= s``, cones ``||A_i x + b_i|| <= delta (c_i^T x + d_i) + s``). If its optimum is ``s* <= feasible_tol *
delta`` the active set is outlier-free: stop. Otherwise remove every measurement whose dual mass
``sum_r y_r + z_i`` is nonzero (above ``dual_tol`` times the total; :func:`~dualoutlier_jax.algorithms.checks.
certified_support`): at a vertex dual at most ``n + 1`` are (Lemma 1), and their set alone is infeasible, so it
holds at least one outlier. Each removed set is checked infeasible by its own duals inside the trace
(:func:`~dualoutlier_jax.algorithms.checks.set_bound`), and the kept set by its residuals at the returned ``x``
(where a boundary point fails that check, one more program finds the kept set's deepest point,
``min s >= -delta``, dense LPs; see :mod:`~dualoutlier_jax.algorithms.interior`).

:func:`iterated_dual` is pure: a ``lax.while_loop`` over the programs, each warm-started from the previous ``x`` (the
first from ``x = 0``): for LPs the vertex finish alone, PDHG first only where that gives up (SOCPs: PDHG always).
Under ``jax.vmap`` the members run one after another (``lax.map``, the CPU default) or vectorised in lockstep, a
problem that is done no longer changing (``PDHG.batch_mode``, :mod:`~dualoutlier_jax.solvers.batching`).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..problems.fractional import Problem
from ..solvers.batching import batched_by
from ..solvers.operators import rows_per_measurement
from ..solvers.precision import require_float64
from ..solvers.settings import PDHG
from ..solvers.traced import feasibility_program, finish_kind
from ..status import RESULTS
from .checks import certified_support, inlier_check, measurement_slack, valid_input
from .removal import Removal


class _State(NamedTuple):
    """The loop's state: the kept set and the point so far, what each removed measurement was removed with, and
    what the next program is (``tier``: 0 the warm finish alone, 1-3 PDHG first to the tolerance of
    :func:`_tier_tolerance`; ``deep``: the deepest point of the consistent kept set, after a boundary point failed
    the kept-set check; ``ended``: how the loop ended before the kept set's check, ``RESULTS.certified`` while
    nothing has failed, else ``finish_failed``, ``certificate_failed`` or ``iteration_limit``)."""

    active: jax.Array
    x: jax.Array
    removed_at: jax.Array
    lower: jax.Array
    row_dual: jax.Array
    cone_z: jax.Array
    cone_w: jax.Array
    value: jax.Array
    inliers_ok: jax.Array
    max_residual: jax.Array
    programs: jax.Array
    iterations: jax.Array
    tier: jax.Array
    deep: jax.Array
    done: jax.Array
    ended: RESULTS


def _init(problem: Problem) -> _State:
    m, k = problem.b.shape
    dtype = problem.A.dtype
    zero = jnp.zeros((), jnp.int32)
    return _State(
        active=problem.mask,
        x=jnp.zeros(problem.n, dtype),
        removed_at=jnp.full(m, -1, jnp.int32),
        lower=jnp.full(m, jnp.nan, dtype),
        row_dual=jnp.zeros((m, rows_per_measurement(problem)), dtype),
        cone_z=jnp.zeros(m, dtype),
        cone_w=jnp.zeros((m, k), dtype),
        value=jnp.zeros((), dtype),
        inliers_ok=jnp.ones((), bool),
        max_residual=jnp.zeros((), dtype),
        programs=zero,
        iterations=zero,
        tier=jnp.asarray(_first_tier(problem), jnp.int32),
        deep=jnp.zeros((), bool),
        done=~jnp.any(problem.mask),
        ended=RESULTS.certified,
    )


def _tier_tolerance(problem: Problem, solver: PDHG, tier):
    """PDHG's tolerance before the finish at ``tier``: the feasibility screen (1; ``feasibility_screen_tol``, SOCPs
    ``socp_screen_tol``), a hundredth of it (2), ``tol`` (3). Tier 0 runs no PDHG."""
    first = solver.socp_screen_tol if problem.norm == "l2" else solver.feasibility_screen_tol
    return jnp.asarray([first, first, max(first / 100, solver.tol), solver.tol])[jnp.clip(tier, 0, 3)]


def _first_tier(problem: Problem) -> int:
    """The tier every program starts at: 0 (the vertex finish alone, from the previous program's ``x``, the first
    from 0) for LPs; 1 for SOCPs, whose Newton finish needs PDHG's duals to start from (the previous program's dual
    mass left with the set it removed)."""
    return 1 if problem.norm == "l2" else 0


def _step(problem: Problem, solver: PDHG, cap, dual_tol: float, feasible_tol: float, rtol: float, s: _State):
    """One program and what follows from it: a certified removal, the end (a consistent kept set that passes its
    check), the deepest-point program next (one that does not, LPs), the same program again at the next tier (a
    finish that gave up), or a failure."""
    lower = jnp.where(s.deep, -problem.delta, 0.0)
    screen = _tier_tolerance(problem, solver, s.tier)
    sol = feasibility_program(problem, s.active, s.x, s.tier > 0, solver, slack_lower=lower, screen=screen)
    programs = s.programs + 1
    finished = sol.exact | (finish_kind(problem) is None)
    retry = ~finished & (s.tier < 3) & ~s.deep
    consistent = finished & (sol.value <= feasible_tol * problem.delta)
    support, bound = certified_support(problem, s.active, sol.row_dual, sol.cone_z, sol.cone_w, dual_tol)
    remove = support & finished & ~consistent & bound.valid & ~s.deep
    active = s.active & ~remove
    ok, max_res = inlier_check(problem, active, sol.x, rtol)
    deep_next = consistent & ~ok & ~s.deep & (finish_kind(problem) == "vertex")
    unproved = finished & ~consistent & ~bound.valid
    failure = RESULTS.where(unproved, RESULTS.certificate_failed, RESULTS.certified)
    failure = RESULTS.where(~finished & ~retry, RESULTS.finish_failed, failure)
    # a deepest point that fails leaves the boundary point's check standing
    failure = RESULTS.where(s.deep, RESULTS.certified, failure)
    stop = s.deep | (consistent & ~deep_next) | (failure != RESULTS.certified) | ~jnp.any(active)
    go_on = ~stop & (retry | deep_next | remove.any())
    ended = RESULTS.where(go_on & (programs >= cap), RESULTS.iteration_limit, failure)
    pick = lambda new, old: jnp.where(remove.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)  # noqa: E731
    better = jnp.where(s.deep, ok, finished & jnp.all(jnp.isfinite(sol.x)))
    return _State(
        active=active,
        x=jnp.where(better, sol.x, s.x),
        removed_at=jnp.where(remove, programs, s.removed_at),
        lower=pick(jnp.broadcast_to(bound.lower, s.lower.shape), s.lower),
        row_dual=pick(sol.row_dual, s.row_dual),
        cone_z=pick(sol.cone_z, s.cone_z),
        cone_w=pick(sol.cone_w, s.cone_w),
        value=jnp.where(s.deep, s.value, jnp.where(consistent, 0.0, sol.value)),
        inliers_ok=jnp.where(s.deep, ok | s.inliers_ok, ok),
        max_residual=jnp.where(s.deep & ~ok, s.max_residual, max_res),
        programs=programs,
        iterations=s.iterations + sol.iterations,
        tier=jnp.where(retry, s.tier + 1, _first_tier(problem)).astype(jnp.int32),
        deep=deep_next,
        done=~go_on | (programs >= cap),
        ended=ended,
    )


def iterated_dual(
    problem: Problem,
    solver: PDHG | None = None,
    *,
    max_programs=None,
    dual_tol: float = 1e-6,
    feasible_tol: float = 1e-9,
    rtol: float = 1e-6,
) -> Removal:
    """Run Algorithm 1 on ``problem`` (module docstring). A batched problem (one leading axis) gives a batched
    :class:`Removal`, as ``jax.vmap(iterated_dual)`` does; either way the members are solved one after another
    (``lax.map``) or vectorised in lockstep, as ``solver.batch_mode`` says (:mod:`~dualoutlier_jax.solvers.batching`).

    Args:
        problem: a :class:`~dualoutlier_jax.problems.fractional.Problem` (``linf`` or ``l2``), built with 64-bit
            floats enabled.
        solver: the :class:`~dualoutlier_jax.solvers.settings.PDHG` settings (default ``PDHG()``).
        max_programs: cap on the programs solved (default: the number of measurements plus one; may be traced, so
            changing it does not recompile). A program solved again at a later tier (its finish gave up) counts
            again.
        dual_tol: a measurement is in a program's support when its dual mass exceeds ``dual_tol`` times the total.
        feasible_tol: the active set is consistent when ``s* <= feasible_tol * delta``.
        rtol: relative tolerance of the kept set's residual check.

    Returns:
        A :class:`~dualoutlier_jax.algorithms.removal.Removal` with ``method="iterated-dual"``; its ``x`` carries no
        derivative (differentiate Algorithm 2 or :func:`dualoutlier_jax.diff.feasibility_solution`).
    """
    if isinstance(max_programs, (int, float)) and not (int(max_programs) == max_programs and max_programs >= 1):
        raise ValueError(f"max_programs must be an integer >= 1, got {max_programs!r}")
    cap = problem.num_measurements + 1 if max_programs is None else max_programs
    return _iterated_dual(
        problem,
        PDHG() if solver is None else solver,
        jnp.asarray(cap, jnp.int32),
        dual_tol=dual_tol,
        feasible_tol=feasible_tol,
        rtol=rtol,
    )


@functools.partial(jax.jit, static_argnames=("dual_tol", "feasible_tol", "rtol"))
def _iterated_dual(problem: Problem, solver: PDHG, max_programs, *, dual_tol, feasible_tol, rtol) -> Removal:
    if problem.batch_shape:
        if len(problem.batch_shape) != 1:
            raise ValueError(f"problem: expected at most one batch axis, got batch shape {problem.batch_shape}")

        def member(one, cap):
            return _iterated_dual(one, solver, cap, dual_tol=dual_tol, feasible_tol=feasible_tol, rtol=rtol)

        return jax.vmap(member, in_axes=(0, None))(problem, max_programs)  # map or vmap: solvers.batching
    require_float64(problem, "dualoutlier_jax.iterated_dual")
    run = functools.partial(_run, solver=solver, dual_tol=dual_tol, feasible_tol=feasible_tol, rtol=rtol)
    return batched_by(solver.batch_mode, run)(jax.lax.stop_gradient(problem), max_programs)


def _run(problem: Problem, max_programs, *, solver: PDHG, dual_tol, feasible_tol, rtol) -> Removal:
    """Algorithm 1 on one problem (no derivatives)."""
    step = functools.partial(_step, problem, solver, max_programs, dual_tol, feasible_tol, rtol)
    final = jax.lax.while_loop(lambda s: ~s.done, step, _init(problem))
    x = final.x
    return Removal(
        inliers=final.active,
        x=x,
        removed_at=final.removed_at,
        value=final.value,
        n_programs=final.programs,
        status=_status(problem, final.ended, final.inliers_ok),
        max_inlier_residual=final.max_residual,
        lower_bound=final.lower,
        row_dual=final.row_dual,
        cone_z=final.cone_z,
        cone_w=final.cone_w,
        slack=measurement_slack(problem, x),
        regular=jnp.zeros((), bool),
        iterations=final.iterations,
        method="iterated-dual",
    )


def _status(problem: Problem, ended: RESULTS, inliers_ok):
    status = RESULTS.where(inliers_ok, RESULTS.certified, RESULTS.inliers_not_certified)
    if finish_kind(problem) is None:
        status = RESULTS.where(inliers_ok, RESULTS.approximate, status)
    status = RESULTS.where(ended == RESULTS.certified, status, ended)
    return RESULTS.where(valid_input(problem), status, RESULTS.invalid_input)
