"""Exact reference backend: cvxpy with HiGHS (dual simplex, vertex duals) for LPs and Clarabel for
SOCPs.

This module imports cvxpy lazily and is never imported by the package's ``__init__``; cvxpy, highspy
and clarabel are test / benchmark dependencies (``pip install -e .[test]``). It solves exactly the
programs documented in :mod:`dualoutlier_jax.solvers.results`, on the rows and cones of
:func:`dualoutlier_jax.problems.rows.explicit_program`, so a first-order backend handed the same
problem is compared on the same ``G, g`` (same chart, same normalisation).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np

from ..problems.fractional import Problem, num_rows_per_measurement
from ..problems.rows import explicit_program, row_positions
from ..solvers.results import PROGRAMS, ProgramSolution, failed_solution, lp_solution
from ..status import RESULTS


def _cvxpy():
    try:
        import cvxpy
    except ImportError as error:  # pragma: no cover - exercised only without the test extra
        raise ImportError(
            "the exact backend needs cvxpy, highspy and clarabel: pip install 'dualoutlier_jax[test]'"
        ) from error
    return cvxpy


@dataclass(frozen=True)
class ExactBackend:
    """Exact solves through cvxpy: HiGHS dual simplex for ``linf`` (LP), Clarabel for ``l2`` (SOCP).

    Attributes:
        lp_solver: cvxpy solver name for LPs (default ``"HIGHS"``).
        socp_solver: cvxpy solver name for SOCPs (default ``"CLARABEL"``).
        lp_options: options handed to the LP solver (default: dual simplex, so duals are vertices).
        socp_options: options handed to the SOCP solver (default: Clarabel's tolerances tightened from 1e-8
            to 1e-9, so that the interior-point duals of non-supporting cones fall far below the support).
        lp_interface: ``"highspy"`` (default: the LP goes to HiGHS directly, no canonicalisation) or
            ``"cvxpy"`` (through cvxpy with ``lp_solver``).
    """

    lp_solver: str = "HIGHS"
    socp_solver: str = "CLARABEL"
    lp_options: tuple = (
        ("solver", "simplex"),
        ("simplex_strategy", 1),
        ("output_flag", False),
        ("primal_feasibility_tolerance", 1e-10),
        ("dual_feasibility_tolerance", 1e-10),
    )
    socp_options: tuple = (("tol_gap_abs", 1e-9), ("tol_gap_rel", 1e-9), ("tol_feas", 1e-9))
    lp_interface: str = "highspy"
    name: str = "exact"

    def __post_init__(self):
        if self.lp_interface not in ("highspy", "cvxpy"):
            raise ValueError(f"lp_interface must be 'highspy' or 'cvxpy', got {self.lp_interface!r}")

    def solve(
        self, problem: Problem, program: str, *, active=None, weights=None, warm_start=None, slack_lower: float = 0.0
    ) -> ProgramSolution:
        """Solve ``program`` (``"feasibility"`` or ``"l1"``) over the measurements ``mask & active``.

        ``weights`` (``(m,)``, ``>= 0``) weight each measurement's slacks in ``"l1"``. ``warm_start`` is
        accepted for interface compatibility and ignored (the simplex starts cold). ``slack_lower``
        replaces the bound ``s >= 0`` of ``"feasibility"`` by ``s >= slack_lower`` (``<= 0``; the
        min-max programs of the L-infinity baselines use a negative one).

        One function on purpose: it builds one cvxpy program whose variables and constraints the solver branches
        (HiGHS simplex or IPM, Clarabel) and the dual extraction all read.
        """
        if program not in PROGRAMS:
            raise ValueError(f"program must be one of {PROGRAMS}, got {program!r}")
        m = problem.num_measurements
        k = problem.measurement_dim
        r = num_rows_per_measurement(problem)
        ep = explicit_program(problem, active)
        if weights is None:
            weights = np.ones(m)
        weights = np.asarray(weights, dtype=np.float64)
        if slack_lower > 0 or not np.isfinite(slack_lower):
            raise ValueError(f"slack_lower must be finite and <= 0, got {slack_lower}")
        if ep.cone_owner.shape[0] == 0 and self.lp_interface == "highspy":
            return self._solve_lp_highspy(problem, program, ep, weights, slack_lower)
        cp = _cvxpy()
        start = time.perf_counter()
        x = cp.Variable(problem.n)
        constraints = []
        objective_terms = []
        R = ep.G.shape[0]
        M = ep.cone_owner.shape[0]
        if program == "feasibility":
            s = cp.Variable()
            row_slack_expr = s
            cone_slack_expr = s
            constraints.append(s >= slack_lower)
            objective_terms.append(s)
        else:
            row_slack_expr = cp.Variable(R, nonneg=True) if R else None
            cone_slack_expr = cp.Variable(M, nonneg=True) if M else None
            if R:
                objective_terms.append(weights[ep.row_owner] @ row_slack_expr)
            if M:
                objective_terms.append(weights[ep.cone_owner] @ cone_slack_expr)
        row_con = cone_con = None
        if R:
            row_con = ep.G @ x - ep.g <= row_slack_expr
            constraints.append(row_con)
        if M:
            num = cp.reshape(ep.cone_A @ x + ep.cone_b, (M, k), order="C")
            den = ep.delta * (ep.cone_c @ x + ep.cone_d) + cone_slack_expr
            cone_con = cp.SOC(den, num, axis=1)
            constraints.append(cone_con)
        if not objective_terms:
            raise ValueError("no active measurements: the program is empty")
        prog = cp.Problem(cp.Minimize(sum(objective_terms)), constraints)
        is_lp = M == 0
        solver = self.lp_solver if is_lp else self.socp_solver
        options = dict(self.lp_options if is_lp else self.socp_options)
        if is_lp and solver == "HIGHS":
            options = {"highs_options": options}
        message = ""
        # Tight tolerances first; Clarabel sometimes stops "inaccurate" there, then its defaults are used.
        attempts = [options, {}] if (not is_lp and options) else [options]
        for attempt in attempts:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    prog.solve(solver=solver, **attempt)
                message = ""
            except Exception as error:  # cvxpy raises SolverError and others; report, do not crash
                message = f"{type(error).__name__}: {error}"
            if prog.status == cp.OPTIMAL:
                break
        seconds = time.perf_counter() - start
        status = RESULTS.optimal if prog.status == cp.OPTIMAL else RESULTS.solver_failed
        if prog.status == cp.OPTIMAL_INACCURATE:
            status = RESULTS.numerical_error
        if x.value is None:
            nan = np.full(problem.n, np.nan)
            return failed(problem, nan, status, seconds, message or f"cvxpy status {prog.status}")
        xv = np.asarray(x.value, dtype=np.float64)
        row_dual = np.zeros((m, r))
        row_slack = np.zeros((m, r))
        cone_z = np.zeros(m)
        cone_w = np.zeros((m, k))
        cone_slack = np.zeros(m)
        if R:
            y = np.asarray(row_con.dual_value, dtype=np.float64).reshape(R)
            viol = np.maximum(0.0, ep.G @ xv - ep.g)
            place_rows(problem, ep, y, row_dual)
            place_rows(problem, ep, viol, row_slack)
        if M:
            z_dual, w_dual = cone_con.dual_value
            place_cones(ep, xv, z_dual, w_dual, cone_z, cone_w, cone_slack)
        iterations = int(getattr(prog.solver_stats, "num_iters", None) or -1)
        return ProgramSolution(
            x=xv,
            value=float(prog.value),
            row_dual=row_dual,
            row_slack=row_slack,
            cone_z=cone_z,
            cone_w=cone_w,
            cone_slack=cone_slack,
            status=status,
            iterations=iterations,
            seconds=seconds,
            message=message,
        )

    def _solve_lp_highspy(
        self, problem: Problem, program: str, ep, weights: np.ndarray, slack_lower: float
    ) -> ProgramSolution:
        from .highs_direct import solve_lp_highs

        m, k, r = problem.num_measurements, problem.measurement_dim, num_rows_per_measurement(problem)
        R = ep.G.shape[0]
        if R == 0:
            raise ValueError("no active measurements: the program is empty")
        single = program == "feasibility"
        costs = np.ones(1) if single else weights[ep.row_owner]
        options = {key: value for key, value in self.lp_options if key != "output_flag"}
        x, value, y, status, iterations, seconds, message = solve_lp_highs(
            ep.G, ep.g, costs, single, options, slack_lower=slack_lower
        )
        if x is None:
            return failed(problem, np.full(problem.n, np.nan), status, seconds, message)
        row_dual = np.zeros((m, r))
        row_slack = np.zeros((m, r))
        place_rows(problem, ep, y, row_dual)
        place_rows(problem, ep, np.maximum(0.0, ep.G @ x - ep.g), row_slack)
        return lp_solution(
            x,
            value,
            row_dual,
            row_slack,
            measurement_dim=k,
            status=status,
            iterations=iterations,
            seconds=seconds,
            message=message,
        )


def place_rows(problem: Problem, ep, values, out: np.ndarray) -> None:
    """Flat row values (in the order of ``explicit_program``) into the ``(m, r)`` layout of ``out``."""
    owners, columns = row_positions(problem, ep)
    out[owners, columns] = values


def place_cones(ep, x, z, w, cone_z, cone_w, cone_slack) -> None:
    """Place the duals ``z (M,)``, ``w (M, k)`` of the explicit cones (ordered as in ``explicit_program``) and
    the cone slacks at ``x`` into the per-measurement ``cone_z (m,)``, ``cone_w (m, k)``, ``cone_slack (m,)``."""
    M, k = ep.cone_owner.shape[0], cone_w.shape[1]
    cone_z[ep.cone_owner] = np.asarray(z, dtype=np.float64).reshape(M)
    cone_w[ep.cone_owner] = np.asarray(w, dtype=np.float64).reshape(M, k)
    num_v = (ep.cone_A @ x + ep.cone_b).reshape(M, k)
    den_v = ep.delta * (ep.cone_c @ x + ep.cone_d)
    cone_slack[ep.cone_owner] = np.maximum(0.0, np.linalg.norm(num_v, axis=1) - den_v)


def failed(problem: Problem, x, status, seconds, message) -> ProgramSolution:
    """:func:`~dualoutlier_jax.solvers.results.failed_solution` in the layout of ``problem``."""
    m, k, r = problem.num_measurements, problem.measurement_dim, num_rows_per_measurement(problem)
    return failed_solution(x, status, seconds, message, m=m, r=r, k=k)
