"""The status vocabulary: one enumeration of outcomes (:class:`RESULTS`) and, apart, the reasons an exact finish
gave up (:class:`FINISH`). Both are :class:`equinox.Enumeration` s, in the manner of optimistix and lineax: a
status is a member (a JAX array under ``jit`` and ``vmap``, batched by :meth:`RESULTS.where`), compared with
``==`` against a member (``status == RESULTS.certified``), never against a name or an integer; each member's
message says what happened and what to do (``RESULTS[status]``).

:class:`RESULTS` is every outcome a user reads on a result: a removal run's (host and traced runs alike,
:class:`~dualoutlier_jax.algorithms.result.OutlierRemovalResult` and :class:`~dualoutlier_jax.algorithms.removal.
Removal`), a RANSAC pipeline's, and one program solve's (:class:`~dualoutlier_jax.solvers.results.ProgramSolution`,
:class:`~dualoutlier_jax.solvers.traced.Solved`, :class:`~dualoutlier_jax.diff.result.DiffSolution`). The program
outcomes are members of the same enumeration, not of their own, because a run and a program use the same words for
the same thing (``iteration_limit``: a limit was reached first; ``solver_failed``: a solver returned no answer;
``finish_failed``: the compiled exact finish gave up) and a run passes a program's outcome on; only ``optimal`` and
``numerical_error`` are a program's alone, and ``certified``, ``approximate``, ``not_certified``,
``certificate_failed``, ``inliers_not_certified``, ``invalid_input`` and ``no_consensus`` a run's alone.

:class:`FINISH` is not an outcome: it says why a compiled finish (:mod:`dualoutlier_jax.solvers.finish`) gave up, in
its ``reason`` field and in :attr:`~dualoutlier_jax.solvers.traced.Solved.reason`, whose outcome is then
``RESULTS.finish_failed`` (or PDHG's, where PDHG stopped short first). Keeping it apart keeps the outcomes few and
lets ``==`` refuse to compare a reason with an outcome. :class:`RANSAC` is, likewise, how a RANSAC front end
ended, not an outcome of the dual methods.

The JSON form of a status is its member's name (:func:`to_json`, read back by :func:`from_json`); the command line's
exit code of each outcome is in :data:`dualoutlier_jax.cli.report.OUTCOMES`.
"""

from __future__ import annotations

import equinox as eqx
import numpy as np


class RESULTS(eqx.Enumeration):
    """The outcome of a removal run or of one program solve (an array of them under ``vmap``).

    A run's checks behind ``certified``: every removed set of Algorithm 1 has nonnegative duals whose equality
    residual is small and whose lower bound on the set's own feasibility program is positive, and the kept
    measurements' residuals at ``x`` are at most ``delta (1 + rtol)``. A traced run makes them inside the trace (on
    exactly finished programs); :func:`~dualoutlier_jax.algorithms.certify.certify` repeats them on the host in
    float64, independently of the solver, and the host result's status is that check's.
    """

    certified = (
        "Every removed set of Algorithm 1 is certified infeasible and the inlier set has residuals <= delta "
        "(within rtol) at the returned x."
    )
    approximate = (
        "No exact finish applies to this problem (block-sparse, or an SOCP with depth rows): x and the removal come "
        "from PDHG at its tolerance. Use dualoutlier_jax.remove_outliers(problem, backend='ipm') (LPs) for an exact, "
        "certified answer."
    )
    optimal = "The program was solved to the requested tolerance."
    not_certified = (
        "The run finished but a certificate failed (see the certificates and feasibility fields); tighten the "
        "solver tolerance or use backend='exact'."
    )
    certificate_failed = (
        "A removed set's duals failed the Farkas check inside the trace (equality residual or a lower bound that is "
        "not positive), so the removal is not proved; dualoutlier_jax.remove_outliers re-solves the problem on the "
        "host."
    )
    inliers_not_certified = (
        "The kept measurements' residuals at x exceed delta (1 + rtol) (e.g. a denominator at 0 on the boundary of "
        "the consistent set); dualoutlier_jax.remove_outliers re-solves the problem on the host."
    )
    finish_failed = (
        "The compiled exact finish gave up on a program (its reason field says why) and PDHG's point was used. "
        "dualoutlier_jax.remove_outliers re-solves such problems with the host finish; or raise "
        "PDHG(max_iterations=...)."
    )
    solver_failed = (
        "A program's solver failed or returned no solution; the message field says why. Try another backend."
    )
    numerical_error = (
        "A non-finite value appeared or the solver lost accuracy; check the input for extreme coordinates and use "
        "float64."
    )
    iteration_limit = (
        "A limit was reached first: a program's iteration or time limit before its tolerance (raise max_iterations "
        "or loosen the tolerance, and check the conditioning: normalised coordinates), or a run's max_programs "
        "(host: max_iterations) programs before the remaining measurements became consistent (raise it)."
    )
    invalid_input = (
        "The problem holds a non-finite coefficient or a threshold delta <= 0 (checked inside the trace); build it "
        "with the library's builders, which validate concrete inputs and name the bad field."
    )
    no_consensus = (
        "RANSAC found no model with more support than a minimal sample, so the dual method had nothing to run on; "
        "raise delta or ransac_delta, or check the matches."
    )


class RANSAC(eqx.Enumeration):
    """How a RANSAC front end (:mod:`dualoutlier_jax.ransac`) ended: its own vocabulary, since RANSAC proves nothing
    and its outcomes are not a removal's; a RANSAC pipeline whose front end found no consensus ends
    :attr:`RESULTS.no_consensus`."""

    converged = "The requested confidence was reached."
    hypothesis_limit = (
        "max_hypotheses were drawn before the requested confidence (a small inlier share); raise max_hypotheses."
    )
    no_consensus = "No hypothesis had more support than its own minimal sample."
    too_few_measurements = "Fewer measurements than a minimal sample."


class FINISH(eqx.Enumeration):
    """Why a compiled exact finish gave up (its ``reason``; ``none`` where it did not, or where none ran). The
    program's outcome is then :attr:`RESULTS.finish_failed`, and the solve falls back (a tighter PDHG tier, or the
    host finish)."""

    none = "The finish did not give up (it certified its answer), or no finish ran."
    crash_unbounded = "The crash found no minimum along a line (the working rows alone are unbounded)."
    edge_unbounded = "An edge with no entering row (the working rows alone are unbounded)."
    degenerate_stall = "Degenerate pivots stalled."
    singular_basis = "Singular basis."
    pivot_cap = "Pivot cap reached."
    working_sets_exhausted = "Working-set rounds exhausted."
    zero_numerator = "A cone's numerator vanished (Newton needs ||A_i x + b_i|| > 0)."
    non_finite_step = "A Newton step was not finite."
    slots_full = "More boundary cones than the boundary slots hold."
    classes_unsettled = "The classes did not settle within the round cap."
    certificate_failed = "The finish's certificate check failed (duals, stationarity or gap)."


def members(enumeration) -> list:
    """Every member of ``enumeration`` (:class:`RESULTS`, :class:`FINISH` or :class:`RANSAC`), in declaration
    order."""
    return list(enumeration._name_to_item.values())


def to_json(status) -> str:
    """The JSON form of one (concrete, unbatched) member: its name. Only for output; compare members, not these."""
    index = int(np.asarray(status._value))
    return list(status._enumeration._name_to_item)[index]


def from_json(text: str, enumeration=RESULTS):
    """The member of ``enumeration`` whose JSON form is ``text`` (a status read back); ValueError for another."""
    try:
        return enumeration._name_to_item[text]
    except KeyError:
        known = ", ".join(enumeration._name_to_item)
        raise ValueError(f"{text!r} is not a {enumeration.__name__} member ({known})") from None


def count(status, enumeration=RESULTS) -> dict[str, int]:
    """``{name: how many}`` of a batched status (host), for the members that occur: for summaries and benches."""
    return {to_json(member): n for member in members(enumeration) if (n := int(np.sum(status == member)))}
