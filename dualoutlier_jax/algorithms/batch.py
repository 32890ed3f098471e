"""A batched problem handed to an algorithm directly: its members solved in one compiled call."""

from __future__ import annotations

import jax

from ..problems.fractional import Problem
from ..solvers.settings import PDHG


def batch_mode(solver: PDHG) -> str:
    """``solver.batch_mode`` with ``"auto"`` resolved: ``"map"`` on a CPU, ``"vmap"`` on accelerators."""
    if solver.batch_mode != "auto":
        return solver.batch_mode
    return "map" if jax.default_backend() == "cpu" else "vmap"


def over_batch(fn, problem: Problem, solver: PDHG, **per_problem):
    """``fn(problem_i, **{key: value_i})`` for every member of a batch with one leading axis (``None`` values are
    passed as ``None``), by ``lax.map`` or ``vmap`` (:func:`batch_mode`); the results have the batch axis."""
    if len(problem.batch_shape) != 1:
        raise ValueError(f"problem: expected one batch axis, got batch shape {problem.batch_shape}")
    given = {key: value for key, value in per_problem.items() if value is not None}

    def one(args):
        member, values = args
        return fn(member, **values)

    if batch_mode(solver) == "vmap":
        return jax.vmap(one)((problem, given))
    return jax.lax.map(one, (problem, given))
