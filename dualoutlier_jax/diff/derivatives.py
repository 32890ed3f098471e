"""The derivatives of Algorithm 2's ``x`` and ``value`` at a traced solution (used by
:func:`dualoutlier_jax.algorithms.l1.l1`)."""

from __future__ import annotations

import jax

from ..problems.fractional import Problem
from .lp import lp_l1
from .programs import program_data
from .smooth import smoothed_solution
from .socp import socp_l1


def differentiable(problem: Problem) -> bool:
    """Whether the exact derivative rules apply: dense problems without depth rows (static)."""
    return problem.dense and not problem.has_depth


def _straight_through(exact, smooth):
    """``exact``'s value with ``smooth``'s derivative."""
    return jax.lax.stop_gradient(exact) + smooth - jax.lax.stop_gradient(smooth)


def l1_derivatives(problem: Problem, weights, sol, smoothing: float):
    """``(x, value, regular)`` of the L1 program's solution ``sol`` (a :class:`~dualoutlier_jax.solvers.traced.
    Solved`, computed on the frozen problem), differentiable in ``problem``'s float leaves and ``weights``.

    Exact finish on a dense problem: the implicit-function derivative of the active set's optimality conditions
    (:func:`~dualoutlier_jax.diff.lp.lp_l1`, :func:`~dualoutlier_jax.diff.socp.socp_l1`) and the envelope theorem
    for the value; ``regular`` says whether they are classical. ``smoothing > 0``: the values stay ``sol``'s and the
    derivatives are the smoothed program's. Elsewhere (block-sparse problems, depth rows, a failed finish) the
    outputs carry no derivative and ``regular`` is False.
    """
    if not differentiable(problem):
        return jax.lax.stop_gradient(sol.x), jax.lax.stop_gradient(sol.value), jax.numpy.zeros((), bool)
    data = program_data(problem, weights)
    rule = lp_l1 if problem.norm == "linf" else socp_l1
    exact = rule(data, problem.mask, sol)
    x, value, regular = exact.x, exact.value, exact.regular & sol.exact
    if smoothing > 0:
        smooth = smoothed_solution(data, problem.mask, problem.norm, "l1", smoothing, sol.x)
        x, value, regular = _straight_through(x, smooth.x), _straight_through(value, smooth.value), smooth.regular
    return x, value, regular
