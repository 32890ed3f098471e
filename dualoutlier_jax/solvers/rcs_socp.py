"""The known-rotation SOCP (``norm == "l2"``) as :mod:`.rcs_cones` takes it: its rows (:func:`program_rows`), its
standard form with Algorithm 2's bounds or Algorithm 1's extra column (:func:`standard_form`), and the
:class:`~.results.ProgramSolution` of a solve (:func:`packaged`). The program is in :mod:`.rcs_cones`' docstring."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..problems.fractional import Problem
from ..problems.rows import linear_rows
from .cone_newton import ConeSizes, with_constants
from .rcs_ipm import Program, Rows
from .standard_form import interior_solution


@jax.jit
def program_rows(problem: Problem) -> tuple[jax.Array, jax.Array]:
    """The rows of a known-rotation SOCP in this module's layout (observations last): coefficients ``(6, L + 3, m)``
    and costs ``(L + 3, m)``, the ``L`` linear rows of :func:`~dualoutlier_jax.problems.rows.linear_rows` (the depth
    rows) and then each cone's ``G_i = -(delta c_i, A_i)``, ``h_i = (delta d_i, b_i)`` (module docstring)."""
    coef, rhs = linear_rows(problem)
    A, b, c, d, delta = problem.A, problem.b, problem.c, problem.d, problem.delta
    cone_coef = -jnp.concatenate([delta * c[:, None, :], A], axis=1)
    cone_rhs = jnp.concatenate([delta * d[:, None], b], axis=1)
    coef, rhs = jnp.concatenate([coef, cone_coef], axis=1), jnp.concatenate([rhs, cone_rhs], axis=1)
    return jnp.transpose(coef, (2, 1, 0)), rhs.T


def standard_form(structure, program, coef, costs, weights, live, slack_lower) -> tuple[Program, ConeSizes]:
    """``(Program, ConeSizes)`` of ``program`` on the rows ``coef (6, L + 3, N)``, ``costs (L + 3, N)``
    (:func:`program_rows`, padded to the layout's ``N``) of a problem whose :func:`~.rcs.problem_layout` is
    ``structure``: ``"l1"`` bounds each live observation's linear rows and cone head by its weight (``weights``,
    ``(m,)``), ``"feasibility"`` adds the bound's multiplier with cost ``-slack_lower``; observations outside ``live
    (N,)`` are frozen."""
    layout, num_points, num_cameras = structure
    l1, dtype = program == "l1", coef.dtype
    r, size = coef.shape[1], coef.shape[2]
    extra = 0 if l1 else 1
    live_rows = np.broadcast_to(live[None, :], (r, size))
    bounded = live_rows & (np.arange(r) <= r - 3)[:, None] & l1
    upper = np.where(bounded, np.pad(np.asarray(weights, np.float64), (0, size - len(weights)))[None, :], 0.0)
    prog = Program(
        coef=coef,
        layout=layout,
        c=Rows(costs, jnp.full((extra,), -float(slack_lower), dtype)),
        upper=Rows(jnp.asarray(upper, dtype), jnp.zeros(extra, dtype)),
        live=Rows(jnp.asarray(live_rows), jnp.ones(extra, bool)),
        bounded=Rows(jnp.asarray(bounded), jnp.zeros(extra, bool)),
    )
    sizes = ConeSizes(num_points, num_cameras, extra, r - 3)
    return with_constants(prog, sizes), sizes


def packaged(problem, program, solution, duals, rows, slack_lower, begin):
    """The :class:`~.results.ProgramSolution` of an SOCP solve: ``x = (X, T[1:])``, the linear rows' duals and the
    cones' ``z_i, w_i`` from ``duals = (X, T, y (m, L + 3))``, slacks and value from ``x``, for ``rows = (residual,
    weights, active)`` (``residual (m, L + 3)``: ``G x - g`` of every row, so a cone's ``(delta (c_i x + d_i), A_i x +
    b_i)`` is minus its three entries)."""
    (X, T, y), (residual, weights, active) = duals, rows
    L = y.shape[1] - 3
    x = np.concatenate([X.reshape(-1), T[1:].reshape(-1)])
    row_slack = np.where(active[:, None], np.maximum(0.0, residual[:, :L]), 0.0)
    cone = -residual[:, L:]
    violation = np.linalg.norm(cone[:, 1:], axis=1) - cone[:, 0]
    cone_slack = np.where(active, np.maximum(0.0, violation), 0.0)
    if program == "l1":
        value = float(np.sum(weights * (row_slack.sum(axis=1) + cone_slack)))
    else:
        worst = [violation[active].max()] + ([residual[active, :L].max()] if L else [])
        value = max(float(slack_lower), *(float(v) for v in worst))
    cones_part = (np.maximum(y[:, L], 0.0), y[:, L + 1 :], cone_slack)
    row_dual = np.maximum(y[:, :L], 0.0)
    return interior_solution(problem, solution, x, value, row_dual, row_slack, begin, cones_part)
