"""Differentiable solves of Algorithm 2's weighted L1 program and Algorithm 1's feasibility program.

One problem at a time (``jax.vmap`` over a batched problem, or over data built by
:func:`~dualoutlier_jax.diff.programs.homography_problem_jax`); ``jax.jit``, ``jax.grad``, ``jax.jvp`` and
``jax.vmap`` all apply. The forward pass is the library's exact solver on the host (a ``jax.pure_callback``
into :class:`~dualoutlier_jax.solvers.pdhg.PDHGBackend`, batched under vmap); the backward pass is pure
JAX: the envelope theorem for the values, implicit differentiation of the active KKT system for ``x``
and the duals (:mod:`dualoutlier_jax.diff.lp`, :mod:`dualoutlier_jax.diff.socp`), or, with
``smoothing > 0``, of the entropically smoothed program (:mod:`dualoutlier_jax.diff.smooth`).

The discrete outlier decision (``removed``) is piecewise constant and is not differentiable; the
continuous scores ``slack``, ``margin`` and ``dual`` are.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..problems.fractional import Problem
from .host import host_solve
from .lp import lp_feasibility, lp_l1
from .programs import ProgramData, program_data
from .result import DiffSolution
from .smooth import smoothed_solution
from .socp import socp_feasibility, socp_l1


def _check_smoothing(smoothing) -> float:
    try:
        value = float(smoothing)
    except TypeError as err:
        raise ValueError(f"smoothing must be a Python float >= 0 (static), got {smoothing!r}") from err
    if not value >= 0:
        raise ValueError(f"smoothing must be >= 0, got {smoothing!r}")
    return value


def solve_data(data: ProgramData, mask, norm: str, program: str, smoothing: float = 0.0) -> DiffSolution:
    """:class:`DiffSolution` of ``program`` (``"l1"`` or ``"feasibility"``) for explicit ``data``.

    ``smoothing = 0`` gives the exact program's solution and derivatives; ``smoothing = eps > 0`` the
    entropically smoothed program's (``eps`` in internal units; ``eps`` is static, a Python float).
    """
    if norm not in ("linf", "l2"):
        raise ValueError(f"norm must be 'linf' or 'l2', got {norm!r}")
    if program not in ("l1", "feasibility"):
        raise ValueError(f"program must be 'l1' or 'feasibility', got {program!r}")
    eps = _check_smoothing(smoothing)
    mask = jnp.asarray(mask, bool)
    host = host_solve(program, norm, data, mask)
    if eps > 0:
        return smoothed_solution(data, mask, norm, program, eps, host.x)
    if norm == "linf":
        return (lp_l1 if program == "l1" else lp_feasibility)(data, mask, host)
    return (socp_l1 if program == "l1" else socp_feasibility)(data, mask, host)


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
