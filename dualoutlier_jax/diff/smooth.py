"""Smoothed programs: entropic regularisation of the dual sets, solved by Newton's method in JAX.

Both programs are ``min_x max_{y in Y} sum_r y_r rho_r(x)`` (the saddle form of
:mod:`dualoutlier_jax.solvers.pdhg`) with ``rho`` the LP rows
or the SOCP cone residuals (for a cone, the maximum over ``||w|| <= z`` is already taken, leaving the
scalar dual ``z_i``). Subtracting ``eps`` times an entropy of ``y`` from the inner maximum gives smooth
programs:

* ``"l1"``, ``Y = [0, w_1] x ... x [0, w_R]`` with the binary entropy of ``y_r / w_r``::

      f_eps(x) = sum_r w_r eps softplus(rho_r(x) / eps),     y_r = w_r sigmoid(rho_r(x) / eps);

* ``"feasibility"``, ``Y = {y >= 0, 1^T y <= 1}`` with the entropy of ``(y, 1 - 1^T y)``::

      f_eps(x) = eps log(1 + sum_r exp(rho_r(x) / eps)),     y = softmax over (0, rho / eps), first entry dropped.

``0 <= f_eps - f <= eps log(2) sum_r w_r`` (``"l1"``) and ``<= eps log(R + 1)`` (``"feasibility"``), with
``f`` the true objective, uniformly in ``x``; so the smoothed minimum converges to the true one as
``eps -> 0``. The smoothed minimiser ``x_eps`` is unique when the Hessian is positive definite, and is a
smooth function of the data, of the weights (here the LP's ``dx/dw`` is no longer zero: every
measurement pulls ``x_eps`` a little) and of delta. At a nondegenerate vertex of the LP, ``x_eps -> x*``
and ``dx_eps -> dx*`` as ``eps -> 0`` (the ``n`` active rows dominate the Hessian ``~ 1 / eps``). ``eps``
is in the programs' internal units (normalised coordinates): compare it with ``delta``.

Newton's method with a backtracking (Armijo) line search over a fixed grid of step lengths, started at
``x_start`` (by default the exact solution, so it takes a few steps); it stops when the Newton decrement
``lambda^2 / 2 <= tol (1 + |f|)`` or after ``max_steps``. Derivatives: :func:`implicit_root` on
``grad f_eps(x) = 0`` for ``x``, the envelope theorem for the value.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..status import RESULTS
from .implicit import implicit_root
from .programs import ProgramData, measurement_scores, per_measurement, program_residuals
from .result import DiffSolution

NEWTON_TOL = 1e-24
MAX_STEPS = 100
STEP_LENGTHS = 0.5 ** np.arange(24.0)  # numpy: a jnp array here would start XLA's backend on import


def _row_weights(data: ProgramData, mask: jax.Array, norm: str) -> tuple[jax.Array, jax.Array]:
    r = 2 * data.A.shape[1] if norm == "linf" else 1
    return jnp.repeat(jnp.where(mask, data.weights, 0.0), r), jnp.repeat(mask, r)


def smoothed_objective(x, data: ProgramData, mask, norm: str, program: str, eps) -> jax.Array:
    """``f_eps(x)`` of the module docstring."""
    rho = program_residuals(data, x, norm)
    weight, row_mask = _row_weights(data, mask, norm)
    if program == "l1":
        return jnp.sum(weight * eps * jax.nn.softplus(rho / eps))
    scaled = jnp.where(row_mask, rho / eps, -jnp.inf)
    return eps * jax.nn.logsumexp(jnp.append(scaled, 0.0))


class NewtonState(NamedTuple):
    x: jax.Array
    decrement: jax.Array
    steps: jax.Array
    stalled: jax.Array


def newton_minimise(objective, x_start, tol=NEWTON_TOL, max_steps=MAX_STEPS) -> NewtonState:
    """Minimise the smooth convex ``objective(x)`` by damped Newton (see module docstring)."""

    def newton_step(state: NewtonState) -> NewtonState:
        value, grad = jax.value_and_grad(objective)(state.x)
        hess = jax.hessian(objective)(state.x)
        ridge = 1e-14 * (1.0 + jnp.trace(hess) / hess.shape[0])
        direction = -jnp.linalg.solve(hess + ridge * jnp.eye(hess.shape[0], dtype=hess.dtype), grad)
        slope = grad @ direction
        trial = jax.vmap(lambda t: objective(state.x + t * direction))(STEP_LENGTHS)
        accept = (trial <= value + 1e-4 * STEP_LENGTHS * slope) & jnp.isfinite(trial)
        good = jnp.any(accept) & jnp.isfinite(slope) & (slope < 0)
        step = jnp.asarray(STEP_LENGTHS)[jnp.argmax(accept)]
        x = jnp.where(good, state.x + step * direction, state.x)
        decrement = jnp.where(good, -slope / 2.0 / (1.0 + jnp.abs(value)), 0.0)
        return NewtonState(x=x, decrement=decrement, steps=state.steps + 1, stalled=~good)

    def keep_going(state: NewtonState) -> jax.Array:
        return (state.decrement > tol) & (state.steps < max_steps) & ~state.stalled

    start = NewtonState(
        x=x_start,
        decrement=jnp.asarray(jnp.inf, x_start.dtype),
        steps=jnp.zeros((), jnp.int32),
        stalled=jnp.array(False),
    )
    return jax.lax.while_loop(keep_going, newton_step, start)


def _stationarity(norm: str, program: str):
    def residual(x, theta, aux):
        mask, eps = aux
        return jax.grad(smoothed_objective)(x, theta, mask, norm, program, eps)

    return residual


def smoothed_solution(
    data: ProgramData, mask: jax.Array, norm: str, program: str, eps, x_start: jax.Array
) -> DiffSolution:
    """The differentiable minimiser of ``f_eps`` (one problem); ``eps > 0`` in internal units."""
    eps = jnp.asarray(eps, data.A.dtype)
    frozen = jax.lax.stop_gradient(data)
    state = newton_minimise(
        lambda x: smoothed_objective(x, frozen, mask, norm, program, eps), jax.lax.stop_gradient(x_start)
    )
    converged = state.decrement <= NEWTON_TOL
    x = implicit_root(_stationarity(norm, program), state.x, data, (mask, eps))
    value = smoothed_objective(state.x, data, mask, norm, program, eps)
    rho = program_residuals(data, x, norm)
    weight, row_mask = _row_weights(data, mask, norm)
    m = data.A.shape[0]
    if program == "l1":
        dual_rows = weight * jax.nn.sigmoid(rho / eps)
    else:
        dual_rows = jax.nn.softmax(jnp.append(jnp.where(row_mask, rho / eps, -jnp.inf), 0.0))[:-1]
    margin, slack = measurement_scores(rho, mask)
    removed = jax.lax.stop_gradient(slack > 0) if program == "l1" else jax.lax.stop_gradient(margin > 0)
    return DiffSolution(
        x=x,
        value=value,
        margin=margin,
        slack=slack,
        dual=per_measurement(dual_rows, m, jnp.sum),
        removed=removed,
        status=RESULTS.where(converged, RESULTS.optimal, RESULTS.iteration_limit),
        regular=converged,
    )
