"""The interior-point pieces the host ``ipm`` and the JAX ``rcs`` share: the bounded standard form's solution, the
step and stall constants, the stopping rule over two passes (:func:`combine_passes`), the stall test, the weights'
check and the packaging of a standard-form solution as a :class:`~dualoutlier_jax.solvers.results.ProgramSolution`
(the program and the method: :mod:`dualoutlier_jax.solvers.ipm`). One source for both backends."""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from ..problems.fractional import Problem
from ..status import RESULTS
from .results import lp_solution

START_MARGIN = 1.0  # z, w start at |c - A^T lambda_ls| plus this times its mean
STEP_FRACTION = 0.99  # fraction of the longest step to the boundary of y, u - y, z, w >= 0 (first pass)
CAUTIOUS_STEP_FRACTION = 0.5  # the same in the second pass, after a stall
CAUTIOUS_NEIGHBOURHOOD = 0.1  # second pass: every complementarity product stays >= this times their mean
STALL_WINDOW = 5  # iterations over which a stall is judged
PROGRESS_WINDOW = 20  # iterations without a tenth's progress that are a stall too
PRIMAL_REG = 1e-10  # D = 1 / (z / y + w / (u - y) + PRIMAL_REG max(1, max|c|)): caps D and the normal matrix
REGULARISATION_FLOOR = 1e-20  # of the largest diagonal entry, added to every diagonal entry of A D A^T
REFINE_STEPS = 5  # iterative refinement steps per normal-equation solve, at most
REFINE_TOL = 1e-14  # relative residual at which the refinement stops
REFINE_SHARE = 0.1  # ... or once the residual is this share of the primal residual's (see refinement_floor)
WEIGHT_FLOOR = 1e-12  # "l1" rows whose weight is at most this times the largest leave the program


class StandardFormSolution(NamedTuple):
    """Result of a standard-form solve (:func:`~dualoutlier_jax.solvers.ipm.solve_standard_form`, or ``rcs``'s).

    Attributes:
        y: ``(N,)`` primal variables of the standard form (the program's duals).
        multipliers: ``(m,)`` multipliers of ``A y = b`` (the program's primal ``x``).
        status: a :class:`~dualoutlier_jax.status.RESULTS` member (``optimal`` when every relative measure is
            ``<= tol``).
        iterations: interior-point iterations.
        primal_residual, dual_residual, gap: the relative measures of the termination test at the end.
        message: why the method stopped early (empty when optimal).
    """

    y: np.ndarray
    multipliers: np.ndarray
    status: RESULTS
    iterations: int
    primal_residual: float
    dual_residual: float
    gap: float
    message: str = ""


def refinement_floor(primal_residual, norm_b, tol):
    """The residual at which a Newton direction's normal-equation solve stops refining:
    ``REFINE_SHARE (1 + ||b||) max(primal residual, tol)`` (``norm_b = 1 + ||b||``; the relative primal residual and
    ``tol`` as in the termination test). The solve's residual ``e`` is exactly the error of ``A dy = r_p``, so a full
    step leaves a primal residual of ``||e||``: this keeps it a tenth of the current one, and of the tolerance's,
    where refining to ``REFINE_TOL`` would spend steps on digits the next iterate does not need. Written with
    ``abs`` for the maximum, so numpy floats and traced JAX scalars take the same formula."""
    larger = 0.5 * (primal_residual + tol + abs(primal_residual - tol))
    return REFINE_SHARE * norm_b * larger


def combine_passes(run_pass, *, tol: float, acceptable_tol: float, max_iterations: int) -> StandardFormSolution:
    """The two-pass policy and status rule of :func:`solve_standard_form`, for any implementation of a pass.

    ``run_pass(cautious, iterations)`` runs one predictor-corrector pass from the standard start with at most
    ``iterations`` iterations and returns its :class:`StandardFormSolution` (``numerical_error`` when it stalled,
    met a singular normal matrix or a non-finite iterate; ``iteration_limit`` when it used every iteration). The
    cautious pass runs after a stall short of ``acceptable_tol``; the better pass is returned with the statuses and
    messages described in :func:`solve_standard_form` and ``iterations`` counting both passes.
    """
    first = run_pass(False, max_iterations)
    passes, used = [first], first.iterations
    # numerical_error: stalled, a singular normal matrix or a non-finite iterate; iteration_limit is final.
    first_stalled = bool(first.status == RESULTS.numerical_error)
    if first_stalled and _worst_measure(first) > acceptable_tol and used < max_iterations:
        passes.append(run_pass(True, max_iterations - used))
        used += passes[1].iterations
    result = min(passes, key=_worst_measure)
    history = "; ".join(f"{name} pass: {p.message or 'optimal'}" for name, p in zip(("first", "cautious"), passes))
    if result.status == RESULTS.optimal:
        result = result._replace(message="" if result is first else history)
    elif first_stalled and _worst_measure(result) <= acceptable_tol:
        message = f"solved to {_worst_measure(result):.1e} (not {tol:g}) after a stall: {history}"
        result = result._replace(status=RESULTS.optimal, message=message)
    elif first_stalled:
        result = result._replace(status=RESULTS.numerical_error, message=history)
    else:
        result = result._replace(message=history)
    return result._replace(iterations=used)


def _worst_measure(solution: StandardFormSolution) -> float:
    """The largest of the relative primal residual, dual residual and gap (inf when not finite)."""
    worst = max(solution.primal_residual, solution.dual_residual, solution.gap)
    return worst if np.isfinite(worst) else float("inf")


def checked_weights(m: int, weights, slack_lower: float) -> np.ndarray:
    """The slack weights as ``(m,)`` float64 (ones for ``None``); ValueError for weights that are not finite and
    nonnegative, or a ``slack_lower`` that is not finite and ``<= 0``."""
    if not np.isfinite(slack_lower) or slack_lower > 0:
        raise ValueError(f"slack_lower must be finite and <= 0, got {slack_lower}")
    weights = np.ones(m) if weights is None else np.asarray(weights, dtype=np.float64)
    if weights.shape != (m,) or not np.all(np.isfinite(weights)) or np.any(weights < 0):
        raise ValueError(f"weights must be {m} finite nonnegative values")
    return weights


def interior_solution(problem: Problem, solution, x, value, row_dual, row_slack, start: float, cones=None):
    """The :class:`ProgramSolution` of an interior-point solve (interior duals), its message naming the relative
    measures when the status is not optimal; ``start`` is the ``time.perf_counter()`` of the call; ``cones``:
    ``(cone_z, cone_w, cone_slack)`` of an SOCP (zeros for an LP)."""
    detail = (
        f"{solution.iterations} interior-point iterations; relative primal residual "
        f"{solution.primal_residual:.1e}, dual residual {solution.dual_residual:.1e}, gap {solution.gap:.1e}"
    )
    lp = lp_solution(
        x,
        value,
        row_dual,
        row_slack,
        measurement_dim=problem.measurement_dim,
        status=solution.status,
        iterations=solution.iterations,
        seconds=time.perf_counter() - start,
        message=solution.message if solution.status == RESULTS.optimal else f"{solution.message}; {detail}",
        interior_duals=True,
    )
    if cones is None:
        return lp
    cone_z, cone_w, cone_slack = cones
    return lp._replace(cone_z=cone_z, cone_w=cone_w, cone_slack=cone_slack)


def stall_message(iteration: int, primal_residual: float, dual_residual: float, gap: float) -> str:
    """The message of a pass stopped by :func:`stalled`, with its relative measures."""
    return (
        f"stalled at iteration {iteration} (primal residual {primal_residual:.1e}, dual residual "
        f"{dual_residual:.1e}, gap {gap:.1e})"
    )


def stalled(history: list[tuple[float, float]], tol: float) -> bool:
    """No progress: the worst relative measure (primal residual, dual residual or gap) has not halved over
    ``STALL_WINDOW`` iterations in which ``mu`` fell 10^4-fold (the iterate is converging to a point where the
    measure stays), or neither it nor ``mu`` has fallen by a tenth over ``PROGRESS_WINDOW`` iterations (the
    steps have become too short to matter; a slow pass whose ``mu`` still falls is left to go on)."""
    if len(history) <= STALL_WINDOW:
        return False
    (worst_then, mu_then), (worst_now, mu_now) = history[-1 - STALL_WINDOW], history[-1]
    if worst_now > tol and worst_now > 0.5 * worst_then and mu_now < 1e-4 * mu_then:
        return True
    if len(history) <= PROGRESS_WINDOW or worst_now <= tol:
        return False
    worst_before, mu_before = history[-1 - PROGRESS_WINDOW]
    return worst_now > 0.9 * worst_before and mu_now > 0.9 * mu_before
