"""The baseline of Sim and Hartley: iterated L-infinity.

Repeat: compute the min-max residual ``gamma* = min_x max_{i active} r_i(x)`` (the paper's eq. (3)); if
``gamma* <= delta`` stop; otherwise remove the support set (the measurements whose constraints carry
the dual at the min-max optimum: at most ``n + 1`` of them at a vertex, and they alone already have
min-max residual ``gamma* > delta``, so each removed set is infeasible) and repeat.

Two inner methods compute ``gamma*``; both count every program they solve.

* ``"bisection"``: the level ``gamma`` is feasible iff the feasibility program with ``delta = gamma``
  has ``s* = 0``. The bracket ``[lo, hi]`` starts at ``[delta, gamma*_previous]`` (warm start: removing
  measurements can only lower ``gamma*``) and halves until ``hi - lo <= rel_tol hi``. The duals at the
  last infeasible level ``lo > delta`` name the support and certify it infeasible at ``lo``, hence at delta
  (when duals that are not exact fall short of that, the program at delta on the support alone certifies it).
* ``"gugat"``: Gugat's Dinkelbach-type method for generalised fractional programs. With
  ``f_i = ||A_i x + b_i||`` and ``g_i = c_i^T x + d_i``, from ``x_k`` and ``lambda_k = max_i f_i(x_k)/g_i(x_k)``
  solve ``min_x max_i (f_i(x) - lambda_k g_i(x)) / g_i(x_k)`` (the feasibility program on rows scaled by
  ``1 / g_i(x_k)``, at level ``lambda_k``, with ``s >= -lambda_k`` keeping it bounded), and set
  ``lambda_{k+1} = max_i f_i(x_{k+1}) / g_i(x_{k+1})``. It stops when the optimal value is ``>= -rel_tol
  lambda_k`` (then ``lambda_k = gamma*`` to that tolerance), and converges superlinearly. The support is
  named, and certified infeasible, by the duals of one more feasibility program at the level
  ``max(delta, lambda (1 - 10 rel_tol))`` just below ``gamma*`` (counted in ``n_solves``).
  When the solver's accuracy stops Gugat above ``gamma*`` (the level just below its answer is still
  feasible), the support is found by bisection in ``(delta, lambda]`` instead. A step solved inaccurately is
  taken when its point keeps the depth bounds (the max ratio there is then still an upper bound on ``gamma*``).

Each removed set is the support named by the duals at ``lo``, certified infeasible at ``lo``; where duals that
are not exact (an interior-point method's) miss that certificate, the set is certified at delta instead (its
certificate's ``lower_bound`` is then that of the program at delta), and it is removed whole: it then proves
that the set holds an outlier, not that it is the support at ``gamma*``.

Measurements whose denominator is not positive at a point have infinite residual there; the bisection
then starts from a doubling search, and Gugat's method starts from the bisection's first bracket.
"""

from __future__ import annotations

import time

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..problems.fractional import Problem, denominators, depth_violations, map_over_batch, residual_ratios
from ..solvers.certificates import certify_feasible, certify_infeasible
from ..solvers.precision import require_float64
from ..status import RESULTS, to_json
from .backends import resolve_backend
from .result import OutlierRemovalResult, checked_status
from .support import CountedResolve, certified_support

INNER_METHODS = ("bisection", "gugat")


class _Failure(Exception):
    """A program solve failed inside an inner method."""


def _at_level(problem: Problem, level: float) -> Problem:
    return eqx.tree_at(lambda p: p.delta, problem, jnp.asarray(float(level)))


def _scaled_rows(problem: Problem, scale: np.ndarray) -> Problem:
    """The same residuals with numerator and denominator of measurement i multiplied by ``scale[i] > 0``
    (the residuals are unchanged; the program's rows are scaled). The depth bounds are scaled with the
    denominator, so that each depth row ``lower_i <= c_i^T x + d_i <= upper_i`` keeps its meaning (without
    them the bound would move to ``lower_i / scale[i]``, and Gugat's steps, scaled by ``1 / depth``, would
    push the depths up without limit)."""
    s = jnp.asarray(scale)
    return eqx.tree_at(
        lambda p: (p.A, p.b, p.c, p.d, p.depth_lower, p.depth_upper),
        problem,
        (
            problem.A * s[:, None, None],
            problem.b * s[:, None],
            problem.c * s[:, None],
            problem.d * s,
            problem.depth_lower * s,
            problem.depth_upper * s,
        ),
    )


def _max_ratio(problem: Problem, active: np.ndarray, x: np.ndarray) -> float:
    ratios = np.asarray(residual_ratios(problem, jnp.asarray(x)))
    return float(ratios[active].max(initial=0.0))


def _solve(solver, problem, active, counter, allow_inaccurate=False, **kwargs):
    """One feasibility program. Near ``gamma*`` the program is degenerate (``s* = 0`` on a thin set) and an
    interior-point solver may stop "inaccurate"; the bisection only needs the sign of ``s*`` there, and a Gugat
    step only a point x, so ``allow_inaccurate`` accepts such a solution when its value is finite (its duals
    are still checked by the certificate)."""
    solution = solver.solve(problem, "feasibility", active=active, **kwargs)
    counter.append(int(solution.iterations))
    usable = allow_inaccurate and bool(solution.status == RESULTS.numerical_error) and np.isfinite(solution.value)
    if solution.status != RESULTS.optimal and not usable:
        raise _Failure(f"{to_json(solution.status)}: {RESULTS[solution.status]} {solution.message}")
    return solution


def _certified_at_delta(problem: Problem, support: np.ndarray, certificate, resolve):
    """The support's certificate from the feasibility program at ``delta`` on the support alone.

    Just below ``gamma*`` the support's own ``s*`` is tiny (``~ rel_tol``), and duals that are not exact (an
    interior-point method's) may miss the certificate there by rounding; at ``delta < lo <= gamma*(support)``
    the same set is infeasible by a wider margin. The whole set is certified (the support set is what the
    baseline removes); the earlier certificate is kept when this one fails too. ``resolve(support, problem)``
    solves the program."""
    own = resolve(support, problem)
    if own.status != RESULTS.optimal:
        return certificate
    at_delta = certify_infeasible(problem, support, own)
    return at_delta if at_delta.valid else certificate


def _bisection(solver, problem, active, lo, hi, rel_tol, feasible_tol, counter):
    """Bracket ``gamma*`` in ``(lo, hi]`` with ``lo`` known infeasible; return ``(hi, solution at lo)``."""
    solution_lo = None
    while not np.isfinite(hi):
        trial = 2.0 * lo if lo > 0 else 1.0
        solution = _solve(solver, _at_level(problem, trial), active, counter, allow_inaccurate=True)
        if solution.value <= feasible_tol * trial:
            hi = trial
        else:
            lo, solution_lo = trial, solution
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        solution = _solve(solver, _at_level(problem, mid), active, counter, allow_inaccurate=True)
        if solution.value <= feasible_tol * mid:
            hi = mid
        else:
            lo, solution_lo = mid, solution
    if solution_lo is None:
        solution_lo = _solve(solver, _at_level(problem, lo), active, counter)
    return hi, lo, solution_lo


def _gugat(solver, problem, active, x, lam, rel_tol, counter, max_steps=100):
    """Dinkelbach-Gugat iterations from ``x`` with ``lam = max ratio at x``; return ``(gamma*, x*, solution)``."""
    solution = None
    for _ in range(max_steps):
        den = np.asarray(denominators(problem, jnp.asarray(x)))
        scale = np.where(active, 1.0 / np.where(den > 0, den, 1.0), 1.0)
        scaled = _at_level(_scaled_rows(problem, scale), lam)
        try:
            # An inaccurate solve still gives a point x: the max ratio at it bounds gamma* from above all the same
            # when x keeps the depth bounds (checked below).
            solution = _solve(solver, scaled, active, counter, allow_inaccurate=True, slack_lower=-lam)
        except TypeError as error:
            raise ValueError(
                f"inner='gugat' needs a backend whose solve accepts slack_lower; {type(solver).__name__} does not "
                "(use inner='bisection' or backend='exact')"
            ) from error
        x_new = np.asarray(solution.x)
        lam_new = _max_ratio(problem, active, x_new)
        keeps_depth = float(np.asarray(depth_violations(problem, jnp.asarray(x_new)))[active].max(initial=0.0)) <= 0.0
        if solution.value >= -rel_tol * lam or lam_new >= lam or not keeps_depth:
            return lam, x, solution, scaled
        x, lam = x_new, lam_new
    return lam, x, solution, scaled


def iterated_linf(
    problem: Problem,
    backend="pdhg",
    *,
    inner: str = "bisection",
    rel_tol: float = 1e-6,
    dual_tol: float = 1e-6,
    feasible_tol: float = 1e-9,
    rtol: float = 1e-6,
    max_removals: int | None = None,
) -> OutlierRemovalResult:
    """Iterated L-infinity outlier removal (Sim and Hartley) on one problem.

    Args:
        problem: a single problem (``linf`` or ``l2``); a batch gives a list of results.
        backend: ``"pdhg"`` (default), ``"ipm"``, ``"exact"`` or a backend object; ``inner="gugat"`` needs a
            backend whose ``solve`` accepts ``slack_lower`` (``"ipm"``, ``"exact"``). With ``"ipm"`` the programs
            near ``gamma*`` are degenerate: where its
            interior duals there do not certify the support, the support is certified at delta on its own
            (counted in ``certification_solves``).
        inner: ``"bisection"`` or ``"gugat"`` (see the module docstring).
        rel_tol: relative accuracy of ``gamma*`` in both inner methods.
        dual_tol: support threshold relative to the total dual mass.
        feasible_tol: a level is feasible when ``s* <= feasible_tol * level``.
        rtol: relative tolerance of the final residual check.
        max_removals: cap on the number of removal steps (default: number of measurements).

    One function on purpose: both baselines (bisection, Gugat) share its outer removal loop, certificates and
    result; only the inner search differs.
    """
    require_float64(problem, "dualoutlier_jax.iterated_linf")
    if inner not in INNER_METHODS:
        raise ValueError(f"inner must be one of {INNER_METHODS}, got {inner!r}")
    if problem.batch_shape:
        return map_over_batch(
            iterated_linf,
            problem,
            backend=backend,
            inner=inner,
            rel_tol=rel_tol,
            dual_tol=dual_tol,
            feasible_tol=feasible_tol,
            rtol=rtol,
            max_removals=max_removals,
        )
    solver = resolve_backend(backend)
    start = time.perf_counter()
    mask = np.asarray(problem.mask, bool)
    active = mask.copy()
    delta = float(problem.delta)
    max_removals = int(mask.sum()) if max_removals is None else int(max_removals)
    counter: list[int] = []
    own_program = CountedResolve(solver, problem)  # a support alone, when the whole program's duals fall short
    removed, certificates = [], []
    status, message = RESULTS.iteration_limit, ""
    x = np.zeros(problem.n)
    upper = np.inf
    try:
        for _ in range(max_removals + 1):
            if not active.any():
                status = RESULTS.certified
                break
            at_delta = _solve(solver, problem, active, counter)
            x = np.asarray(at_delta.x)
            if at_delta.value <= feasible_tol * delta:
                status = RESULTS.certified
                break
            if len(removed) == max_removals:
                break
            if inner == "bisection":
                hi = min(upper, _max_ratio(problem, active, x))
                upper, lo, solution = _bisection(solver, problem, active, delta, hi, rel_tol, feasible_tol, counter)
            else:
                lam = _max_ratio(problem, active, x)
                if not np.isfinite(lam):
                    lam, _, first = _bisection(solver, problem, active, delta, np.inf, 0.5, feasible_tol, counter)
                    x = np.asarray(first.x)
                    lam = _max_ratio(problem, active, x)
                upper, x, _, _ = _gugat(solver, problem, active, x, lam, rel_tol, counter)
                # One program just below gamma*: infeasible, so its duals name the support and certify it.
                lo = max(delta, upper * (1.0 - 10.0 * rel_tol))
                solution = _solve(solver, _at_level(problem, lo), active, counter, allow_inaccurate=True)
                if solution.value <= feasible_tol * lo:
                    # Gugat stopped above gamma* (its last step did not lower lambda within the solver's
                    # accuracy): the level below is feasible, so bracket gamma* in (delta, lo] by bisection.
                    upper, lo, solution = _bisection(solver, problem, active, delta, lo, rel_tol, feasible_tol, counter)
            level_problem = _at_level(problem, lo)
            support, certificate = certified_support(
                level_problem, solution, active, dual_tol, resolve=lambda s, p=level_problem: own_program(s, p)
            )
            if not support.any():
                raise _Failure("the min-max program has no positive dual")
            if (certificate is None or not certificate.valid) and lo > delta:
                certificate = _certified_at_delta(problem, support, certificate, own_program)
            certificates.append(certificate)
            removed.append(np.flatnonzero(support))
            active &= ~support
    except _Failure as failure:
        status, message = RESULTS.solver_failed, f"program {len(counter)}: {failure}"
    feasibility = certify_feasible(problem, active, x, rtol=rtol)
    status, message = checked_status(status, message, active, feasibility, certificates)
    return OutlierRemovalResult(
        method=f"linf-{inner}",
        norm=problem.norm,
        backend=getattr(solver, "name", type(solver).__name__),
        inliers=active,
        x=x,
        removed_per_iteration=removed,
        n_solves=len(counter),
        max_inlier_residual=feasibility.max_residual,
        delta=feasibility.delta,
        status=status,
        certificates=certificates,
        feasibility=feasibility,
        seconds=time.perf_counter() - start,
        message=message,
        solver_iterations=counter,
        certification_solves=own_program.count,
    )
