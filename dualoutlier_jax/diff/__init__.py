"""Gradients through the outlier-removal programs (see :mod:`dualoutlier_jax.diff.solve`).

``l1_solution`` (Algorithm 2, weighted L1) and ``feasibility_solution`` (Algorithm 1's program) return a
:class:`DiffSolution` whose ``x``, ``value``, ``slack``, ``margin`` and ``dual`` are differentiable with
``jax.grad`` / ``jax.jvp`` and batch with ``jax.vmap``. The problem builders of :mod:`dualoutlier_jax.problems` are
traceable in their float inputs, so the derivatives reach point coordinates, cameras and ``delta``;
:func:`dualoutlier_jax.l1` differentiates the same way.
"""

from .programs import ProgramData, program_data
from .result import DiffSolution
from .solve import feasibility_solution, l1_solution, solve_data

__all__ = [
    "DiffSolution",
    "ProgramData",
    "feasibility_solution",
    "l1_solution",
    "program_data",
    "solve_data",
]
