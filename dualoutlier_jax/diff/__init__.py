"""Gradients through the outlier-removal programs (see :mod:`dualoutlier_jax.diff.solve`).

``l1_solution`` (Algorithm 2, weighted L1) and ``feasibility_solution`` (Algorithm 1's program) return a
:class:`DiffSolution` whose ``x``, ``value``, ``slack``, ``margin`` and ``dual`` are differentiable with
``jax.grad`` / ``jax.jvp`` and batch with ``jax.vmap``; ``homography_problem_jax`` and
``triangulation_problem_jax`` build problems whose coefficients are traceable functions of the point
coordinates and the cameras.
"""

from .programs import ProgramData, homography_problem_jax, program_data, triangulation_problem_jax
from .result import DiffSolution
from .solve import feasibility_solution, l1_solution, solve_data

__all__ = [
    "DiffSolution",
    "ProgramData",
    "feasibility_solution",
    "homography_problem_jax",
    "l1_solution",
    "program_data",
    "solve_data",
    "triangulation_problem_jax",
]
