"""Algorithm 2 of Olsson, Eriksson and Hartley (2010): one L1 program.

Solve ``min_{x, s >= 0} sum_i w_i sum_{r in i} s_r`` s.t. every residual row of measurement i is
``<= s_r`` (one slack per linear row and per cone), and remove every measurement with a positive slack.
The kept measurements have zero slack at the returned x, so they are consistent: the final set is
certified by its residuals at x. When rounding leaves a kept residual above ``delta (1 + rtol)``, one
feasibility program on the kept set finds its deepest point (``s >= -delta``, see
:mod:`~dualoutlier_jax.algorithms.interior`; counted in ``n_solves``).
"""

from __future__ import annotations

import time

import numpy as np

from ..problems.fractional import Problem
from ..solvers.certificates import certify_feasible
from ..status import RESULTS, to_json
from .backends import resolve_backend
from .interior import deepest_point
from .result import OutlierRemovalResult


def l1_host(
    problem: Problem,
    backend="pdhg",
    *,
    weights=None,
    slack_tol: float = 1e-6,
    rtol: float = 1e-6,
) -> OutlierRemovalResult:
    """Run Algorithm 2 on one problem.

    Args:
        problem: a single problem (``linf`` or ``l2``); a batch gives a list of results.
        backend: ``"pdhg"`` (default; JAX), ``"ipm"`` (LPs), ``"exact"`` (needs the test extra) or a backend object.
        weights: optional ``(m,)`` nonnegative weight of each measurement's slacks.
        slack_tol: a measurement is removed when its largest slack exceeds ``slack_tol * delta``
            (internal units).
        rtol: relative tolerance of the final residual check.
    """
    if problem.batch_shape:
        from ..problems.fractional import device_problems

        weights_list = [None] * problem.batch_shape[0] if weights is None else list(np.asarray(weights))
        return [
            l1_host(p, backend, weights=w, slack_tol=slack_tol, rtol=rtol)
            for p, w in zip(device_problems(problem), weights_list)
        ]
    solver = resolve_backend(backend)
    if weights is not None:
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != (problem.num_measurements,):
            raise ValueError(f"weights must have shape ({problem.num_measurements},), got {weights.shape}")
        if not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise ValueError("weights must be finite and nonnegative")
    start = time.perf_counter()
    mask = np.asarray(problem.mask, bool)
    solution = solver.solve(problem, "l1", weights=weights)
    n_solves = 1
    iterations = [int(solution.iterations)]
    name = getattr(solver, "name", type(solver).__name__)
    if solution.status != RESULTS.optimal:
        feasibility = certify_feasible(problem, np.zeros_like(mask), np.full(problem.n, np.nan))
        return OutlierRemovalResult(
            method="l1",
            norm=problem.norm,
            backend=name,
            inliers=np.zeros_like(mask),
            x=np.asarray(solution.x),
            removed_per_iteration=[],
            n_solves=n_solves,
            max_inlier_residual=float("nan"),
            delta=feasibility.delta,
            status=RESULTS.solver_failed,
            certificates=[],
            feasibility=feasibility,
            seconds=time.perf_counter() - start,
            message=f"{to_json(solution.status)}: {RESULTS[solution.status]} {solution.message}",
            solver_iterations=iterations,
        )
    slack = solution.measurement_slack
    removed_mask = mask & (slack > slack_tol * float(problem.delta))
    inliers = mask & ~removed_mask
    x = np.asarray(solution.x)
    feasibility = certify_feasible(problem, inliers, x, rtol=rtol)
    if not feasibility.valid and inliers.any():
        found = deepest_point(solver, problem, inliers, solution, rtol)
        if found is None:
            kept = solver.solve(problem, "feasibility", active=inliers, warm_start=solution)
            ok = bool(kept.status == RESULTS.optimal)
            found = (
                (np.asarray(kept.x), certify_feasible(problem, inliers, kept.x, rtol=rtol), kept.iterations)
                if ok
                else None
            )
        n_solves += 1
        if found is not None:
            iterations.append(int(found[2]))
            if found[1].valid or found[1].max_residual < feasibility.max_residual:
                x, feasibility = found[0], found[1]
    status = RESULTS.certified if feasibility.valid or not inliers.any() else RESULTS.not_certified
    message = "" if status == RESULTS.certified else feasibility.explanation
    return OutlierRemovalResult(
        method="l1",
        norm=problem.norm,
        backend=name,
        inliers=inliers,
        x=x,
        removed_per_iteration=[np.flatnonzero(removed_mask)],
        n_solves=n_solves,
        max_inlier_residual=feasibility.max_residual,
        delta=feasibility.delta,
        status=status,
        certificates=[],
        feasibility=feasibility,
        seconds=time.perf_counter() - start,
        message=message,
        solver_iterations=iterations,
    )
