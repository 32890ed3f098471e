"""The differentiable solution of one program, shared by the exact and the smoothed paths."""

from __future__ import annotations

from typing import NamedTuple

import jax

from ..status import RESULTS


class DiffSolution(NamedTuple):
    """Solution of ``"l1"`` (Algorithm 2) or ``"feasibility"`` (Algorithm 1's program) for one problem.

    Every float field is differentiable with respect to the :class:`~dualoutlier_jax.diff.programs.ProgramData`
    (point coordinates through the builders, weights, delta); the boolean fields are not.

    Attributes:
        x: ``(n,)`` the minimiser (implicit differentiation of the optimality conditions).
        value: the optimal value (envelope theorem: the partial derivative of the saddle function at
            the saddle point).
        margin: ``(m,)`` the measurement's constraint value at ``x``: ``max_r rho_r(x)`` over its LP rows,
            or its cone residual ``||A_i x + b_i|| - delta (c_i^T x + d_i)``; ``<= 0`` means within delta.
        slack: ``(m,)`` the measurement's slack in Algorithm 2's objective, ``sum_r max(0, rho_r(x))`` (LP) or
            ``max(0, rho_i(x))`` (SOCP); the continuous outlier score of Algorithm 2.
        dual: ``(m,)`` the measurement's dual mass (sum of its row duals, or its cone dual ``z_i``); in
            ``[0, w_i]`` for ``"l1"``, summing to 1 for an infeasible ``"feasibility"`` program. The
            continuous score behind Algorithm 1's removal (nonzero dual = removed).
        removed: ``(m,)`` bool, the discrete decision (``"l1"``: positive slack; ``"feasibility"``: positive
            dual). Piecewise constant in the data, so it has no useful derivative: differentiate
            ``slack``, ``margin`` or ``dual`` instead.
        status: a :class:`~dualoutlier_jax.status.RESULTS` member: for the exact path ``optimal`` when the
            compiled finish certified the forward solution, else PDHG's (``iteration_limit``, ``numerical_error``)
            or ``finish_failed`` (the finish gave up); ``optimal`` / ``iteration_limit`` (converged / not) for the
            smoothed path's Newton iteration.
        regular: bool, True when the derivatives are the true (classical) derivatives: exact path, unique
            solution, strict complementarity, nonsingular active system. False at degenerate
            points (ties, a dual at a bound, a feasible ``"feasibility"`` program, a failed exact finish),
            where the returned derivative is that of the identified active set (one element of the
            generalised derivative, valid on one side) or zero where that system is singular.
            The smoothed path sets it to whether Newton converged (its derivatives are those of the
            smoothed program, which is smooth).
    """

    x: jax.Array
    value: jax.Array
    margin: jax.Array
    slack: jax.Array
    dual: jax.Array
    removed: jax.Array
    status: RESULTS
    regular: jax.Array


def forward_status(solution) -> RESULTS:
    """The ``status`` of :class:`DiffSolution` from a :class:`~dualoutlier_jax.solvers.traced.Solved`."""
    failed = RESULTS.where(solution.status == RESULTS.optimal, RESULTS.finish_failed, solution.status)
    return RESULTS.where(solution.exact, RESULTS.optimal, failed)
