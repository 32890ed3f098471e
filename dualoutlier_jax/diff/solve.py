"""Differentiable solves of Algorithm 2's weighted L1 program and Algorithm 1's feasibility program.

One problem at a time (``jax.vmap`` over a batched problem, or over data built by the traceable builders, e.g.
:func:`~dualoutlier_jax.problems.homography.homography_problem` of traced points); ``jax.jit``, ``jax.grad``,
``jax.jvp`` and ``jax.vmap`` all apply, and the jaxpr holds no host callback. The forward pass is the traced solver
(:mod:`dualoutlier_jax.solvers.traced`: PDHG, then the compiled exact finish), on the data with its derivatives
stopped; the backward pass is the envelope theorem for the values, implicit differentiation of the active KKT
system for ``x`` and the duals (:mod:`dualoutlier_jax.diff.lp`, :mod:`dualoutlier_jax.diff.socp`), or, with
``smoothing > 0``, of the entropically smoothed program (:mod:`dualoutlier_jax.diff.smooth`).

The discrete outlier decision (``removed``) is piecewise constant and is not differentiable; the
continuous scores ``slack``, ``margin`` and ``dual`` are.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..problems.fractional import Problem
from ..solvers.settings import PDHG
from ..solvers.traced import Solved, feasibility_program, l1_program
from .lp import lp_feasibility, lp_l1
from .programs import ProgramData, data_problem, program_data
from .result import DiffSolution
from .smooth import smoothed_solution
from .socp import socp_feasibility, socp_l1

PROGRAMS = ("l1", "feasibility")


def _smoothing(smoothing):
    """``None`` for the exact program (a Python ``0``), else ``eps`` as given (a positive number or a traced
    scalar, so that changing it does not recompile)."""
    if isinstance(smoothing, jax.core.Tracer):
        return smoothing
    try:
        value = float(smoothing)
    except TypeError as err:
        raise ValueError(f"smoothing must be a number >= 0, got {smoothing!r}") from err
    if not value >= 0:
        raise ValueError(f"smoothing must be >= 0, got {smoothing!r}")
    return None if value == 0 else value


def forward(data: ProgramData, mask, norm: str, program: str, solver: PDHG | None = None) -> Solved:
    """The exact solution of ``program`` for ``data`` (a constant for differentiation): the traced solver on the
    data with its derivatives stopped."""
    solver = PDHG() if solver is None else solver
    data = jax.lax.stop_gradient(data)
    problem = data_problem(data, mask, norm)
    if program == "l1":
        return l1_program(problem, jnp.where(mask, data.weights, 0.0), solver)
    start = jnp.zeros(data.A.shape[2], data.A.dtype)
    return feasibility_program(problem, problem.mask, start, True, solver)


def solve_data(
    data: ProgramData, mask, norm: str, program: str, smoothing: float = 0.0, solver: PDHG | None = None
) -> DiffSolution:
    """:class:`DiffSolution` of ``program`` (``"l1"`` or ``"feasibility"``) for explicit ``data``.

    ``smoothing = 0`` (a Python number) gives the exact program's solution and derivatives; ``smoothing = eps > 0``
    the entropically smoothed program's (``eps`` in internal units; a number, or a traced scalar under ``jit``).
    """
    if norm not in ("linf", "l2"):
        raise ValueError(f"norm must be 'linf' or 'l2', got {norm!r}")
    if program not in PROGRAMS:
        raise ValueError(f"program must be one of {PROGRAMS}, got {program!r}")
    eps = _smoothing(smoothing)
    mask = jnp.asarray(mask, bool)
    exact = forward(data, mask, norm, program, solver)
    if eps is not None:
        return smoothed_solution(data, mask, norm, program, eps, exact.x)
    if norm == "linf":
        return (lp_l1 if program == "l1" else lp_feasibility)(data, mask, exact)
    return (socp_l1 if program == "l1" else socp_feasibility)(data, mask, exact)


def l1_solution(problem: Problem, weights=None, delta=None, *, smoothing: float = 0.0) -> DiffSolution:
    """Algorithm 2's program ``min sum_i w_i s_i`` s.t. each measurement's rows (``"linf"``) or cone
    (``"l2"``) are within delta up to the slack ``s_i >= 0``, differentiable in the problem's
    ``A, b, c, d``, in ``weights (m,)`` (default 1) and in ``delta`` (internal units; default the
    problem's). See :func:`solve_data`."""
    return solve_data(program_data(problem, weights, delta), problem.mask, problem.norm, "l1", smoothing)


def feasibility_solution(problem: Problem, delta=None, *, smoothing: float = 0.0) -> DiffSolution:
    """Algorithm 1's program ``min_{x, s >= 0} s`` s.t. every residual row / cone is within delta up to
    ``s``, differentiable in ``A, b, c, d`` and ``delta``. See :func:`solve_data`."""
    return solve_data(program_data(problem, None, delta), problem.mask, problem.norm, "feasibility", smoothing)
