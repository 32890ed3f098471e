"""Algorithm 2 of Olsson, Eriksson and Hartley (2010) as a JAX function: one weighted L1 program.

Solve ``min_{x, s >= 0} sum_i w_i sum_{r in i} s_r`` s.t. every residual row of measurement ``i`` is ``<= s_r`` (one
slack per linear row and per cone), and remove every measurement whose largest slack exceeds
``slack_tol * delta``. The kept measurements have zero slack at the returned ``x``, so they are consistent: the
kept set is certified by its residuals at ``x``, checked in the trace. Where they exceed ``delta (1 + rtol)`` (a
point on the boundary of the consistent set, where a denominator vanishes) the status says so, and the host entry
point :func:`~dualoutlier_jax.algorithms.entry.remove_outliers` finds the kept set's deepest point.

:func:`l1` is pure: ``jax.jit(l1)``, ``jax.vmap(l1)`` over a batch built by
:func:`~dualoutlier_jax.problems.fractional.stack_problems`, and ``jax.grad`` of ``x`` and ``value`` with respect to
the problem's float leaves (hence, through the builders, the point coordinates and ``delta``) and the weights all
work, with no host callback. Derivatives: implicit differentiation of the optimality conditions at the finish's
active set (:mod:`dualoutlier_jax.diff`); the removal itself is piecewise constant.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..diff.derivatives import l1_derivatives
from ..problems.fractional import Problem
from ..problems.normalise import is_concrete
from ..solvers.batching import batched_by
from ..solvers.precision import require_float64
from ..solvers.settings import PDHG
from ..solvers.traced import finish_kind, l1_program
from ..status import RESULTS
from .checks import inlier_check, measurement_slack, valid_input
from .removal import Removal


def _weights(problem: Problem, weights) -> jax.Array:
    """``weights`` (default ones) as an array of the problem's shape ``batch + (m,)``; ValueError naming them for a
    wrong shape and, when concrete, for a negative or non-finite entry."""
    shape = problem.batch_shape + (problem.num_measurements,)
    if weights is None:
        return jnp.ones(shape, problem.A.dtype)
    if is_concrete(weights):
        values = np.asarray(weights, np.float64)
        bad = ~np.isfinite(values) | (values < 0)
        if values.shape == shape and bad.any():
            index = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"weights{list(index)} = {values[index]!r} must be finite and nonnegative")
    weights = jnp.asarray(weights, problem.A.dtype)
    if weights.shape != shape:
        raise ValueError(f"weights must have shape {shape}, got {weights.shape}")
    return weights


def l1(
    problem: Problem,
    solver: PDHG | None = None,
    *,
    weights=None,
    slack_tol: float = 1e-6,
    rtol: float = 1e-6,
    smoothing: float = 0.0,
) -> Removal:
    """Run Algorithm 2 on ``problem`` (module docstring). A batched problem (one leading axis) gives a batched
    :class:`Removal`, as ``jax.vmap(l1)`` does; either way the members are solved one after another (``lax.map``) or
    vectorised, as ``solver.batch_mode`` says (:mod:`~dualoutlier_jax.solvers.batching`).

    Args:
        problem: a :class:`~dualoutlier_jax.problems.fractional.Problem` (``linf`` or ``l2``), built with 64-bit
            floats enabled (:mod:`~dualoutlier_jax.solvers.precision`).
        solver: the :class:`~dualoutlier_jax.solvers.settings.PDHG` settings (default ``PDHG()``).
        weights: optional ``(m,)`` nonnegative weights of the measurements' slacks (``(B, m)`` for a batch); may be
            traced (differentiable: ``value`` has their derivative).
        slack_tol: a measurement is removed when its largest slack exceeds ``slack_tol * delta`` (internal units).
        rtol: relative tolerance of the kept set's residual check.
        smoothing: ``0`` for the exact program's derivatives; ``eps > 0`` (internal units, compare with ``delta``)
            for those of the entropically smoothed program (:mod:`dualoutlier_jax.diff.smooth`), which vary with
            the weights where the LP's ``x`` is piecewise constant. The values stay the exact program's.

    Returns:
        A :class:`~dualoutlier_jax.algorithms.removal.Removal` with ``method="l1"``.
    """
    if not smoothing >= 0:
        raise ValueError(f"smoothing must be >= 0, got {smoothing!r}")
    weights = _weights(problem, weights)
    solver = PDHG() if solver is None else solver
    return _l1(problem, solver, weights, slack_tol=float(slack_tol), rtol=float(rtol), smoothing=float(smoothing))


@functools.partial(jax.jit, static_argnames=("slack_tol", "rtol", "smoothing"))
def _l1(problem: Problem, solver: PDHG, weights, *, slack_tol: float, rtol: float, smoothing: float) -> Removal:
    if problem.batch_shape:
        if len(problem.batch_shape) != 1:
            raise ValueError(f"problem: expected at most one batch axis, got batch shape {problem.batch_shape}")

        def run(member, member_weights):
            return _l1(member, solver, member_weights, slack_tol=slack_tol, rtol=rtol, smoothing=smoothing)

        return jax.vmap(run)(problem, weights)  # map or vmap, as solver.batch_mode says (solvers.batching)
    require_float64(problem, "dualoutlier_jax.l1")
    frozen = jax.lax.stop_gradient(problem)
    forward = batched_by(solver.batch_mode, functools.partial(_forward, solver=solver, slack_tol=slack_tol, rtol=rtol))
    sol, slack, removed, inliers, ok, max_res = forward(frozen, jax.lax.stop_gradient(weights))
    x, value, regular = l1_derivatives(problem, weights, sol, smoothing)
    return Removal(
        inliers=inliers,
        x=x,
        removed_at=jnp.where(removed, 1, -1).astype(jnp.int32),
        value=value,
        n_programs=jnp.ones((), jnp.int32),
        status=_status(frozen, sol.exact, ok),
        max_inlier_residual=max_res,
        lower_bound=jnp.full(inliers.shape, jnp.nan, frozen.A.dtype),
        row_dual=sol.row_dual,
        cone_z=sol.cone_z,
        cone_w=sol.cone_w,
        slack=slack,
        regular=regular,
        iterations=sol.iterations,
        method="l1",
    )


def _forward(problem: Problem, weights, *, solver: PDHG, slack_tol: float, rtol: float):
    """The program, the removal rule and the kept set's check (no derivatives)."""
    sol = l1_program(problem, weights, solver)
    slack = measurement_slack(problem, sol.x)
    removed = problem.mask & (slack > slack_tol * problem.delta)
    inliers = problem.mask & ~removed
    ok, max_res = inlier_check(problem, inliers, sol.x, rtol)
    return sol, slack, removed, inliers, ok, max_res


def _status(problem: Problem, exact, inliers_ok):
    exactly = finish_kind(problem) is not None
    status = RESULTS.where(inliers_ok, RESULTS.certified, RESULTS.inliers_not_certified)
    if not exactly:
        status = RESULTS.where(inliers_ok, RESULTS.approximate, status)
    else:
        status = RESULTS.where(exact, status, RESULTS.finish_failed)
    return RESULTS.where(valid_input(problem), status, RESULTS.invalid_input)
