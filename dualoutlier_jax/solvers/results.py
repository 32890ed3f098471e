"""The solution of one program, shared by every backend (its status a :class:`~dualoutlier_jax.status.RESULTS`
member: ``optimal``, ``iteration_limit``, ``numerical_error``, ``solver_failed``).

The programs (in internal units, for the active measurements ``i`` with rows ``r`` of ``i``):

* ``"feasibility"`` (Algorithm 1, eq. (6)-(7) bounded by ``s >= 0``)::

      min_{x, s >= 0} s   s.t.  G_r x - g_r <= s,  ||A_i x + b_i||_2 <= delta (c_i^T x + d_i) + s

  whose dual is ``max -g^T y - (delta d^T z + b^T w)`` over ``y >= 0``, ``||w_i|| <= z_i``,
  ``1^T y + 1^T z <= 1`` with ``G^T y = delta C^T z + A^T w`` (a capped
  simplex: the dual of ``min s`` bounds the duals' total by 1).
* ``"l1"`` (Algorithm 2, eq. (14)-(16)): one slack per row and per cone, ``min sum_i w_i sum_{r in i} s_r``,
  ``s >= 0``; its duals lie in the box ``0 <= y_r <= w_i``, ``z_i <= w_i``.

Duals and slacks are returned per measurement so that every backend agrees on the layout:
``row_dual[i, j]`` for the ``j``-th linear row of measurement ``i`` in the order of
:mod:`dualoutlier_jax.problems.rows` (max-norm rows ``+e_0, -e_0, +e_1, -e_1, ...`` then the depth
rows ``lower, upper``), and ``cone_z[i], cone_w[i]`` for the Euclidean cone of measurement ``i``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..status import RESULTS

PROGRAMS = ("feasibility", "l1")


class ProgramSolution(NamedTuple):
    """Primal and dual solution of one ``"feasibility"`` or ``"l1"`` program (numpy arrays).

    Attributes:
        x: ``(n,)`` primal point.
        value: optimal objective (internal units).
        row_dual: ``(m, r)`` duals of the linear rows (zeros for inactive measurements).
        row_slack: ``(m, r)`` ``max(0, G_r x - g_r)``.
        cone_z, cone_w: ``(m,)`` and ``(m, k)`` duals of the Euclidean cones (zeros for ``linf``).
        cone_slack: ``(m,)`` ``max(0, ||A_i x + b_i|| - delta (c_i^T x + d_i))`` (zeros for ``linf``).
        status: a :class:`~dualoutlier_jax.status.RESULTS` member (``optimal``, ``iteration_limit``,
            ``numerical_error`` or ``solver_failed``).
        iterations: solver iterations (simplex/IPM/PDHG; -1 when the solver does not report them).
        seconds: wall time of the solve.
        message: free text from the solver (empty when there is nothing to add).
        interior_duals: True when the duals lie inside the optimal face with every row carrying an ``O(mu)``
            dual, so that a support threshold near that noise picks up nearly every row (the ``ipm``
            backend's LP duals). False (the default) for vertex duals (simplex, the exact finishes), for
            PDHG's, and for Clarabel's SOCP duals, whose tightened tolerances put the off-support duals far
            below the support thresholds.
        finish: which exact finish produced the solution: ``"host"`` (:mod:`dualoutlier_jax.solvers.finish.host`),
            ``"compiled"`` (inside a trace, :mod:`dualoutlier_jax.solvers.traced`), or ``"none"`` (the solver's own
            answer: an exact solver's, or PDHG's unfinished point, whose ``status`` then says how far it got).
    """

    x: np.ndarray
    value: float
    row_dual: np.ndarray
    row_slack: np.ndarray
    cone_z: np.ndarray
    cone_w: np.ndarray
    cone_slack: np.ndarray
    status: RESULTS
    iterations: int
    seconds: float
    message: str = ""
    interior_duals: bool = False
    finish: str = "none"

    @property
    def measurement_dual(self) -> np.ndarray:
        """Dual mass per measurement: ``sum_r y_r + z_i`` (>= 0)."""
        return np.clip(self.row_dual, 0.0, None).sum(axis=-1) + np.clip(self.cone_z, 0.0, None)

    @property
    def measurement_slack(self) -> np.ndarray:
        """Largest slack over the rows and the cone of each measurement."""
        row = self.row_slack.max(axis=-1) if self.row_slack.shape[-1] else np.zeros(self.cone_slack.shape)
        return np.maximum(row, self.cone_slack)


def lp_solution(
    x,
    value,
    row_dual,
    row_slack,
    *,
    measurement_dim: int,
    status,
    iterations,
    seconds,
    message="",
    interior_duals=False,
) -> ProgramSolution:
    """The :class:`ProgramSolution` of an LP (``norm == "linf"``): its cone fields are zeros of the layout's sizes
    (``m = row_dual.shape[0]`` measurements of dimension ``measurement_dim``)."""
    m = row_dual.shape[0]
    return ProgramSolution(
        x=x,
        value=value,
        row_dual=row_dual,
        row_slack=row_slack,
        cone_z=np.zeros(m),
        cone_w=np.zeros((m, measurement_dim)),
        cone_slack=np.zeros(m),
        status=status,
        iterations=iterations,
        seconds=seconds,
        message=message,
        interior_duals=interior_duals,
    )


def failed_solution(x, status, seconds: float, message: str, *, m: int, r: int, k: int) -> ProgramSolution:
    """The :class:`ProgramSolution` of a solve that produced no answer: ``x`` (usually NaN), value NaN, zero duals
    and slacks in the layout of ``m`` measurements with ``r`` rows and cone dimension ``k``, and ``status``."""
    return ProgramSolution(
        x=x,
        value=float("nan"),
        row_dual=np.zeros((m, r)),
        row_slack=np.zeros((m, r)),
        cone_z=np.zeros(m),
        cone_w=np.zeros((m, k)),
        cone_slack=np.zeros(m),
        status=status,
        iterations=-1,
        seconds=seconds,
        message=message,
    )
