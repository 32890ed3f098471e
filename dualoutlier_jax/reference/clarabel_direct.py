"""The programs of :mod:`dualoutlier_jax.solvers.results` handed to Clarabel directly (the ``clarabel``
Python API), without cvxpy's canonicalisation: the fastest CPU SOCP anchor for benchmarks. Test /
benchmark only; the package never imports it. Imports clarabel lazily.

Clarabel solves ``min 1/2 v^T P v + q^T v`` s.t. ``b - A v in K`` with ``K`` a product of cones. Columns
``v = (x, s)`` (``P = 0``):

* ``"feasibility"``: one ``s`` (cost 1); ``"l1"``: one ``s`` per linear row and one per cone, cost the
  measurement weight;
* nonnegative cone: ``g - G x + s_r >= 0`` (linear rows of :func:`~dualoutlier_jax.problems.rows.explicit_program`)
  and ``s - slack_lower >= 0``;
* one second-order cone of dimension ``k + 1`` per measurement:
  ``(delta (c_i^T x + d_i) + s_i, A_i x + b_i) in SOC``.

Clarabel's dual ``z in K*`` of a cone block is then exactly ``(z_i, w_i)`` of the paper's dual (stationarity
``G^T y = delta C^T z + A^T w``), and its dual of a linear row is ``y_r >= 0``: the layout of cvxpy's
duals used by :class:`~dualoutlier_jax.reference.exact.ExactBackend`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..problems.fractional import Problem, num_rows_per_measurement
from ..problems.rows import explicit_program
from ..solvers.results import PROGRAMS, ProgramSolution
from ..status import RESULTS
from .exact import failed, place_cones, place_rows

TIGHT = (("tol_gap_abs", 1e-9), ("tol_gap_rel", 1e-9), ("tol_feas", 1e-9))


def build_clarabel_program(ep, program: str, weights: np.ndarray, slack_lower: float = 0.0):
    """``(P, q, A, b, cones, num_s)`` of ``program`` on the explicit rows and cones ``ep`` (see module docstring).

    ``weights`` is ``(m,)`` (indexed by measurement). Row order of ``A``: linear rows, then the slack bounds,
    then the cones (``k + 1`` rows each).
    """
    import clarabel

    G, g = ep.G.tocsr(), np.asarray(ep.g, float)
    R, n, k = G.shape[0], ep.n, ep.k
    M = ep.cone_owner.shape[0]
    if R + M == 0:
        raise ValueError("no active measurements: the program is empty")
    single = program == "feasibility"
    num_s = 1 if single else R + M
    if single:
        costs = np.ones(1)
        s_rows = sp.csr_matrix(np.ones((R, 1)))
        s_cones = sp.csr_matrix(np.ones((M, 1)))
    else:
        costs = np.concatenate([weights[ep.row_owner], weights[ep.cone_owner]])
        s_rows = sp.hstack([sp.identity(R), sp.csr_matrix((R, M))]) if R else sp.csr_matrix((0, num_s))
        s_cones = sp.hstack([sp.csr_matrix((M, R)), sp.identity(M)]) if M else sp.csr_matrix((0, num_s))
    blocks, rhs = [], []
    cones = []
    if R:  # g - G x + s >= 0
        blocks.append(sp.hstack([G, -s_rows]))
        rhs.append(g)
    blocks.append(sp.hstack([sp.csr_matrix((num_s, n)), -sp.identity(num_s)]))  # s - slack_lower >= 0
    rhs.append(np.full(num_s, -float(slack_lower)))
    cones.append(clarabel.NonnegativeConeT(R + num_s))
    if M:
        # Cone i occupies k + 1 consecutive rows: b - A v = (delta (c x + d) + s, A_i x + b_i).
        C = ep.cone_c.tocsr()
        cone_A = ep.cone_A.tocsr()
        head = sp.hstack([-ep.delta * C, -s_cones])
        tail = sp.hstack([-cone_A, sp.csr_matrix((M * k, num_s))])
        order = np.empty(M * (k + 1), int)
        order_head = np.arange(M) * (k + 1)
        order[order_head] = np.arange(M)
        for j in range(k):
            order[order_head + 1 + j] = M + np.arange(M) * k + j
        stacked = sp.vstack([head, tail], format="csr")[order]
        blocks.append(stacked)
        rhs.append(np.concatenate([ep.delta * ep.cone_d, ep.cone_b])[order])
        cones.extend([clarabel.SecondOrderConeT(k + 1)] * M)
    A = sp.vstack(blocks, format="csc")
    b = np.concatenate(rhs)
    q = np.concatenate([np.zeros(n), costs])
    P = sp.csc_matrix((n + num_s, n + num_s))
    return P, q, A, b, cones, num_s


def _settings(options):
    import clarabel

    settings = clarabel.DefaultSettings()
    settings.verbose = False
    for key, value in options:
        setattr(settings, key, value)
    return settings


@dataclass(frozen=True)
class ClarabelDirectBackend:
    """Clarabel called directly on :func:`build_clarabel_program` (same programs as ``ExactBackend``).

    Attributes:
        options: Clarabel settings (default: gap and feasibility tolerances 1e-9, as ``ExactBackend``); when
            Clarabel does not stop ``Solved`` with them, its defaults (1e-8) are tried, as ``ExactBackend`` does.
    """

    options: tuple = TIGHT
    name: str = "clarabel-direct"

    def solve(
        self, problem: Problem, program: str, *, active=None, weights=None, warm_start=None, slack_lower: float = 0.0
    ) -> ProgramSolution:
        """Solve ``program`` over ``mask & active`` of one problem; ``warm_start`` is ignored."""
        import clarabel

        if program not in PROGRAMS:
            raise ValueError(f"program must be one of {PROGRAMS}, got {program!r}")
        if slack_lower > 0 or not np.isfinite(slack_lower):
            raise ValueError(f"slack_lower must be finite and <= 0, got {slack_lower}")
        start = time.perf_counter()
        m, k, r = problem.num_measurements, problem.measurement_dim, num_rows_per_measurement(problem)
        ep = explicit_program(problem, active)
        weights = np.ones(m) if weights is None else np.asarray(weights, float).reshape(m)
        P, q, A, b, cones, num_s = build_clarabel_program(ep, program, weights, slack_lower)
        attempts = [self.options, ()] if self.options else [()]
        solution, status_name = None, ""
        for options in attempts:
            solution = clarabel.DefaultSolver(P, q, A, b, cones, _settings(options)).solve()
            status_name = str(solution.status)
            if status_name.endswith("Solved") and "Almost" not in status_name:
                break
        seconds = time.perf_counter() - start
        if status_name.endswith("Solved") and "Almost" not in status_name:
            status = RESULTS.optimal
        elif "Almost" in status_name:
            status = RESULTS.numerical_error
        else:
            return failed(problem, np.full(problem.n, np.nan), RESULTS.solver_failed, seconds, status_name)
        v = np.asarray(solution.x, float)
        dual = np.asarray(solution.z, float)
        x = v[: ep.n]
        R, M = ep.G.shape[0], ep.cone_owner.shape[0]
        row_dual = np.zeros((m, r))
        row_slack = np.zeros((m, r))
        cone_z = np.zeros(m)
        cone_w = np.zeros((m, k))
        cone_slack = np.zeros(m)
        if R:
            place_rows(problem, ep, np.clip(dual[:R], 0.0, None), row_dual)
            place_rows(problem, ep, np.maximum(0.0, ep.G @ x - ep.g), row_slack)
        if M:
            cone_dual = dual[R + num_s :].reshape(M, k + 1)
            place_cones(ep, x, cone_dual[:, 0], cone_dual[:, 1:], cone_z, cone_w, cone_slack)
        return ProgramSolution(
            x=x,
            value=float(solution.obj_val),
            row_dual=row_dual,
            row_slack=row_slack,
            cone_z=cone_z,
            cone_w=cone_w,
            cone_slack=cone_slack,
            status=status,
            iterations=int(solution.iterations),
            seconds=seconds,
            message="" if status == RESULTS.optimal else status_name,
        )
