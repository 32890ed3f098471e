"""The LPs of :mod:`dualoutlier_jax.solvers.results` handed to HiGHS directly (highspy), without cvxpy's
canonicalisation: the fastest CPU anchor for benchmarks, and the default LP path of
:class:`~dualoutlier_jax.reference.exact.ExactBackend`. Imports highspy lazily.

Columns ``(x, s)``: ``x`` free; for ``"feasibility"`` one ``s >= 0`` with cost 1 and rows
``[G, -1] (x, s) <= g``; for ``"l1"`` one ``s_r >= 0`` per row with cost ``w_owner(r)`` and rows
``[G, -I] (x, s) <= g``. HiGHS reports row duals ``<= 0`` for active ``<=`` rows in a minimisation;
the returned ``y = -row_dual >= 0`` is the dual of the paper (wrong-sign noise clipped to 0).
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from ..status import RESULTS


def solve_lp_highs(
    G: sp.csr_matrix, g: np.ndarray, costs_s: np.ndarray, single_slack: bool, options: dict, slack_lower: float = 0.0
):
    """Solve ``min cost^T s`` s.t. ``G x - g <= s`` (``s`` one scalar or one per row), ``s >= slack_lower``.

    Returns ``(x, value, y, status, iterations, seconds, message)``.
    """
    import highspy

    R, n = G.shape
    start = time.perf_counter()
    num_s = 1 if single_slack else R
    if single_slack:
        S = sp.csr_matrix(-np.ones((R, 1)))
    else:
        S = -sp.identity(R, format="csr")
    M = sp.hstack([G, S], format="csr")
    lp = highspy.HighsLp()
    lp.num_col_ = n + num_s
    lp.num_row_ = R
    inf = highspy.kHighsInf
    lp.col_cost_ = np.concatenate([np.zeros(n), np.asarray(costs_s, dtype=np.float64).reshape(num_s)])
    lp.col_lower_ = np.concatenate([np.full(n, -inf), np.full(num_s, float(slack_lower))])
    lp.col_upper_ = np.full(n + num_s, inf)
    lp.row_lower_ = np.full(R, -inf)
    lp.row_upper_ = np.asarray(g, dtype=np.float64)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = M.indptr.astype(np.int32)
    lp.a_matrix_.index_ = M.indices.astype(np.int32)
    lp.a_matrix_.value_ = M.data.astype(np.float64)
    lp.a_matrix_.num_col_ = n + num_s
    lp.a_matrix_.num_row_ = R
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    for key, value in options.items():
        h.setOptionValue(key, value)
    h.passModel(lp)
    h.run()
    model_status = h.getModelStatus()
    seconds = time.perf_counter() - start
    info = h.getInfo()
    iterations = int(info.simplex_iteration_count + info.ipm_iteration_count)
    if model_status != highspy.HighsModelStatus.kOptimal:
        return None, float("nan"), None, RESULTS.solver_failed, iterations, seconds, h.modelStatusToString(model_status)
    solution = h.getSolution()
    col = np.asarray(solution.col_value)
    y = np.clip(-np.asarray(solution.row_dual), 0.0, None)
    return col[:n], float(info.objective_function_value), y, RESULTS.optimal, iterations, seconds, ""
