"""A strictly feasible point for a consistent measurement set.

The feasibility program stops at ``s* = 0`` on any point of the consistent set, possibly on its boundary
where some denominator ``c_i^T x + d_i`` is 0 and the residual ``0 / 0`` cannot be certified. Lowering
the bound to ``s >= -delta`` asks for the deepest point: ``||A_i x + b_i|| <= delta (c_i^T x + d_i) + s``
with ``s < 0`` forces every denominator to be positive.
"""

from __future__ import annotations

import numpy as np

from ..solvers.certificates import certify_feasible
from ..status import RESULTS


def deepest_point(solver, problem, active, warm_start, rtol):
    """Solve ``min s`` s.t. active rows ``<= s``, ``s >= -delta``; return ``(x, certificate, iterations)`` or
    ``None`` when the backend has no ``slack_lower`` or the solve fails."""
    try:
        solution = solver.solve(
            problem, "feasibility", active=active, warm_start=warm_start, slack_lower=-float(problem.delta)
        )
    except TypeError:
        return None
    if solution.status != RESULTS.optimal:
        return None
    x = np.asarray(solution.x)
    return x, certify_feasible(problem, active, x, rtol=rtol), int(solution.iterations)
