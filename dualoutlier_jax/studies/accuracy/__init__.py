"""The accuracy study: the first-order (PDHG) versus exact (simplex / interior-point) study.

For every problem of a family (synthetic homographies and triangulations, LP and SOCP; the dinosaur's
known-rotation LP when ``--dinosaur DIR`` is given) the two programs of the paper are solved by

* the PDHG backend without its exact finish (``finish=False``: raw first-order accuracy), along two
  sweeps: the tolerance (``--tols`` at the largest iteration budget) and the iteration budget
  (``--budgets`` at ``tol = 0``, i.e. run to the budget);
* the PDHG backend with its default settings (exact vertex / KKT finish), as its own curve;
* the exact solvers: HiGHS dual simplex, HiGHS interior point (with crossover) and Clarabel (through
  cvxpy) for LPs, Clarabel for SOCPs. The reference is HiGHS simplex for LPs (vertex duals), Clarabel
  with tolerances 1e-9 for SOCPs, HiGHS IPM for the dinosaur.

Programs: Algorithm 2's ``"l1"`` program, and Algorithm 1's first ``"feasibility"`` program (all
measurements active). Metrics of each solve, against the reference on the same ``Problem`` (same rows,
same chart, same normalisation):

* ``rel_gap = |P(x) - P(x_ref)| / (1 + |P(x_ref)|)`` with ``P(x)`` the program's objective at the
  returned ``x`` (slacks set optimally for ``x``, so ``P(x)`` is exact: the max residual for
  ``"feasibility"``, the sum of slacks for ``"l1"``);
* ``primal_residual = max(0, P(x) - value) / (1 + |value|)``: how far the reported ``(x, s)`` is from
  feasible (for ``"feasibility"`` exactly the largest constraint violation of ``(x, s)``); the saddle
  form of PDHG reports ``value = P(x)``, so it is 0 there by construction;
* ``dual_residual``: the largest of the relative dual equality residual
  ``||G^T y - delta C^T z - A^T w||_inf / (scale (1 + 1^T y + 1^T z))`` and the violation of the dual set
  (box for ``"l1"``, capped simplex for ``"feasibility"``, cones ``||w_i|| <= z_i``); ``self_gap`` is the
  solution's own duality gap ``(P - D) / (1 + |P| + |D|)`` with ``D = -(g^T y + b^T w + delta d^T z)``;
* ``"l1"``: the removed set (slack above ``1e-7 delta``, the rule of :func:`~dualoutlier_jax.algorithms.l1`)
  and its Jaccard index against the reference's removed set;
* ``"feasibility"``: Algorithm 1's dual support (its own threshold rule) and whether
  :func:`~dualoutlier_jax.solvers.certificates.certify_infeasible` certifies it, its size (Lemma 1: at
  most ``n + 1`` at a vertex) and its Jaccard index against the reference's support;
* wall time of the ``solve`` call. JAX compilation is excluded: every jitted path (both programs, raw and
  finished) is compiled on the family's first problem before anything is timed (``tol`` and
  ``max_iterations`` are traced arguments, so one compilation serves the whole sweep); every exact
  solver also solves that problem once untimed (imports, cvxpy's first-call overhead).

Outputs (:func:`write_outputs`, ``dualoutlier accuracy --out DIR``): ``accuracy.json`` (configuration,
environment, every record, the summary and the statements), ``accuracy.csv`` (one row per solve),
``accuracy.md`` (summary tables and statements) and, with matplotlib, ``agreement_vs_time.png`` and ``gap_vs_time.png``.
"""

from .outputs import environment, write_outputs
from .plots import accuracy_curves
from .records import (
    CURVE_BUDGET,
    CURVE_FINISHED,
    CURVE_ORDER,
    CURVE_TOL,
    DEFAULT_BUDGETS,
    DEFAULT_FAMILIES,
    DEFAULT_TOLS,
    DUAL_TOL,
    FAMILIES,
    GAP_TOL,
    PROGRAMS,
    REPEAT_BELOW_S,
    SLACK_TOL,
    run_family,
)
from .study import run_study
from .summary import overall, statements, summarise, table_lines

__all__ = [
    "CURVE_BUDGET",
    "CURVE_ORDER",
    "CURVE_FINISHED",
    "CURVE_TOL",
    "DEFAULT_BUDGETS",
    "DEFAULT_FAMILIES",
    "DEFAULT_TOLS",
    "DUAL_TOL",
    "FAMILIES",
    "GAP_TOL",
    "PROGRAMS",
    "REPEAT_BELOW_S",
    "SLACK_TOL",
    "accuracy_curves",
    "environment",
    "overall",
    "run_family",
    "run_study",
    "statements",
    "summarise",
    "table_lines",
    "write_outputs",
]
