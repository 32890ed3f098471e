"""Algorithm 1 of Olsson, Eriksson and Hartley (2010): iterated dual removal.

Repeat: solve the feasibility program ``min_{x, s >= 0} s`` s.t. every active residual row
``<= s`` (rows ``G x - g <= s``, cones ``||A_i x + b_i|| <= delta (c_i^T x + d_i) + s``). If its optimum
is ``s* = 0`` the active set is outlier-free: stop. Otherwise remove every measurement whose dual mass
``sum_r y_r + z_i`` is nonzero; at a vertex dual at most ``n + 1`` are (Lemma 1), and their set alone is
infeasible, so it holds at least one outlier. Each removed set is certified infeasible by its own duals
(:func:`~dualoutlier_jax.solvers.certificates.certify_infeasible`); the final set is certified by its
residuals at the returned x (when the last program stops on the boundary of the consistent set, one
more program finds its deepest point, see :mod:`~dualoutlier_jax.algorithms.interior`). With ``groups > 1`` the
programs run on groups of the measurements first (:mod:`~dualoutlier_jax.algorithms.groups`).
"""

from __future__ import annotations

import time

import numpy as np

from ..problems.fractional import Problem, map_over_batch
from ..solvers.certificates import certify_feasible
from ..status import RESULTS, to_json
from .backends import resolve_backend
from .groups import GroupSchedule
from .interior import deepest_point
from .result import OutlierRemovalResult, checked_status
from .support import CountedResolve, certified_support


def iterated_dual_host(
    problem: Problem,
    backend="pdhg",
    *,
    max_iterations: int | None = None,
    dual_tol: float = 1e-6,
    feasible_tol: float = 1e-9,
    rtol: float = 1e-6,
    groups: int = 1,
    progress=None,
) -> OutlierRemovalResult:
    """Run Algorithm 1 on one problem.

    Args:
        problem: a single :class:`~dualoutlier_jax.problems.fractional.Problem` (``linf`` or ``l2``).
        backend: ``"pdhg"`` (default; JAX), ``"ipm"`` (LPs), ``"exact"`` (needs the test extra) or a backend object.
        max_iterations: cap on the number of programs (default: number of measurements plus one, plus
            ``2 (groups - 1)`` for the grouped schedule's feasible programs). Each step is
            warm-started from the previous one; a program that fails from the warm start is solved once
            more from a cold start (both count as programs).
        dual_tol: a measurement counts as dual-supported when its mass exceeds ``dual_tol`` times the
            total dual mass; when that set is not certified infeasible, the smaller thresholds 1e-9 and
            1e-12 are tried (wrong-sign noise is always discarded).
        feasible_tol: the active set is taken as feasible when ``s* <= feasible_tol * delta``.
        rtol: relative tolerance of the final residual check.
        groups: ``K``: the programs run on ``K`` groups of the measurements, each alone, merged
            (``K -> K // 2``) when every group is feasible, down to one (:mod:`~dualoutlier_jax.algorithms.groups`);
            1 (default) is Algorithm 1 as the paper states it. Each group's removal is certified as any other.
        progress: optional callable ``progress(iteration, n_removed_total)`` called after each step.

    Returns:
        An :class:`OutlierRemovalResult`; for a batched problem, a list of them.

    One function on purpose: one removal loop (solve, support, certify, remove, report) whose state is the result
    being built.
    """
    if problem.batch_shape:
        return map_over_batch(
            iterated_dual_host,
            problem,
            backend=backend,
            max_iterations=max_iterations,
            dual_tol=dual_tol,
            feasible_tol=feasible_tol,
            rtol=rtol,
            groups=groups,
            progress=progress,
        )
    schedule = GroupSchedule(problem, groups)
    solver = resolve_backend(backend)
    start = time.perf_counter()
    mask = np.asarray(problem.mask, bool)
    active = mask.copy()
    default_cap = int(mask.sum()) + 1 + schedule.extra_programs
    max_iterations = default_cap if max_iterations is None else int(max_iterations)
    delta_internal = float(problem.delta)
    removed, certificates, iterations = [], [], []
    status, message = RESULTS.iteration_limit, ""
    x = np.zeros(problem.n)
    warm = None
    n_solves = 0
    own_program = CountedResolve(solver, problem)  # a removed set alone, when the whole program's duals fall short

    while n_solves < max_iterations:
        if not active.any():
            status, message = RESULTS.certified, "every measurement was removed"
            break
        group, subset = schedule.current, schedule.subset(active)
        warm = warm if schedule.current == group else None  # another group's point is no start for this one
        began = time.perf_counter()
        solution = solver.solve(problem, "feasibility", active=subset, warm_start=warm)
        n_solves += 1
        iterations.append(int(solution.iterations))
        schedule.solved(time.perf_counter() - began)
        if solution.status != RESULTS.optimal and warm is not None:
            # A warm start from the previous step's point can stall a first-order method; start cold once.
            began = time.perf_counter()
            solution = solver.solve(problem, "feasibility", active=subset)
            n_solves += 1
            iterations.append(int(solution.iterations))
            schedule.solved(time.perf_counter() - began)
        if solution.status != RESULTS.optimal:
            status = RESULTS.solver_failed
            message = f"program {n_solves}: {to_json(solution.status)}: {RESULTS[solution.status]} {solution.message}"
            break
        x = np.asarray(solution.x)
        warm = solution
        if solution.value <= feasible_tol * delta_internal:
            if schedule.whole:
                status = RESULTS.certified
                break
            schedule.feasible()
            continue
        support, certificate = certified_support(problem, solution, subset, dual_tol, resolve=own_program)
        if not support.any():
            status = RESULTS.solver_failed
            message = f"program {n_solves}: s* = {solution.value:.3e} > 0 but no dual is positive"
            break
        certificates.append(certificate)
        removed.append(np.flatnonzero(support))
        schedule.removed(int(support.sum()))
        active &= ~support
        if progress is not None:
            progress(n_solves, int(sum(len(r) for r in removed)))
    feasibility = certify_feasible(problem, active, x, rtol=rtol)
    if status == RESULTS.certified and active.any() and not feasibility.valid:
        # s* = 0 on the boundary of the consistent set (e.g. a denominator at 0): take its deepest point.
        began = time.perf_counter()
        found = deepest_point(solver, problem, active, warm, rtol)
        if found is not None:
            schedule.solved(time.perf_counter() - began)
            n_solves += 1
            iterations.append(found[2])
            if found[1].valid:
                x, feasibility = found[0], found[1]
    status, message = checked_status(status, message, active, feasibility, certificates)
    return OutlierRemovalResult(
        method="iterated-dual",
        norm=problem.norm,
        backend=getattr(solver, "name", type(solver).__name__),
        inliers=active,
        x=x,
        removed_per_iteration=removed,
        n_solves=n_solves,
        max_inlier_residual=feasibility.max_residual,
        delta=feasibility.delta,
        status=status,
        certificates=certificates,
        feasibility=feasibility,
        seconds=time.perf_counter() - start,
        message=message,
        solver_iterations=iterations,
        certification_solves=own_program.count,
        stages={"groups": schedule.phases} if groups > 1 else {},
    )
