"""The PDHG core: restarted primal-dual hybrid gradient on the saddle form of one program (pure JAX).

Programs (those of :mod:`dualoutlier_jax.solvers.results`, in saddle form), for the active measurements of one
problem:

    min_x max_{(y, z, w) in Y}  L(x, y, z, w) = y^T (G x - g) + sum_i [w_i^T (A_i x + b_i) - z_i delta (c_i^T x + d_i)]

* ``"feasibility"``: ``Y = {y >= 0, ||w_i|| <= z_i, 1^T y + 1^T z <= 1}``, value ``min_{x, s >= 0} s``;
* ``"l1"``: ``Y = {0 <= y_r <= u_i, ||w_i|| <= z_i <= u_i}`` with ``u_i`` the measurement weight.

For ``norm == "linf"`` there are no cones. The iteration (``x`` column-scaled, ``x = D x_scaled``)::

    x+ = x - tau K^T (y, z, w);   (y, z, w)+ = P_Y((y, z, w) + sigma (K (2 x+ - x) - h))

with ``tau = eta / omega``, ``sigma = eta omega``, ``eta = 0.95 / ||K||`` (power iteration) and the
primal weight ``omega`` updated at restarts. Every ``check_every`` iterations the current point and
the running average are scored by ``E = sqrt(||K^T y||^2 / omega^2 + gap^2)``; the better one becomes
a restart point when ``E`` fell by 0.2 since the last restart, or by 0.8 and stopped falling, or
after 36% of all iterations (PDLP's adaptive restarts).

Termination test, on the scored candidate: the primal value ``P(x) = max_Y L(x, .)`` (exact: a max
of residuals, or a weighted sum of slacks) and the dual value ``D = -g^T y + b^T w - delta d^T z``
satisfy ``|P - D| <= tol (1 + |P| + |D|)`` and ``||K^T y|| <= tol (1 + 1^T y + 1^T z)``; or ``P(x) = 0``
(then ``y = 0`` is optimal). Status (a :class:`~dualoutlier_jax.status.RESULTS` member) ``optimal``,
``iteration_limit`` after ``max_iterations`` or ``numerical_error`` on a non-finite iterate, per problem (also
under ``vmap``). An iterate that becomes non-finite stops the loop at the next check.

The exact finishes that turn a PDHG point into a certified vertex or KKT point are elsewhere: compiled, inside a
trace (:mod:`dualoutlier_jax.solvers.traced`), or on the host (:mod:`dualoutlier_jax.solvers.backend`).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..problems.fractional import Problem
from ..status import RESULTS
from .operators import Operator, adjoint, build_operator, dual_constant, forward, operator_norm, transposed_blocks
from .sets import project_box, project_capped_simplex, project_capped_soc, project_coupled_simplex_soc


class PDHGState(NamedTuple):
    """Loop state of one problem (scaled coordinates)."""

    x: jax.Array
    y: jax.Array
    z: jax.Array
    w: jax.Array
    sx: jax.Array
    sy: jax.Array
    sz: jax.Array
    sw: jax.Array
    count: jax.Array
    rx: jax.Array
    ry: jax.Array
    rz: jax.Array
    rw: jax.Array
    kkt_restart: jax.Array
    kkt_prev: jax.Array
    omega: jax.Array
    iteration: jax.Array
    done: jax.Array
    status: RESULTS
    restarts: jax.Array


class PDHGOutput(NamedTuple):
    """Arrays returned by :func:`pdhg_core` (unscaled ``x``; a leading batch axis under ``vmap``).

    ``w`` follows the certificate's sign convention (cone duals ``(z_i, w_i)`` paired as
    ``z_i t_i + w_i^T u_i`` with ``(t_i, u_i)`` in the cone), i.e. the negative of the saddle's ``w``.
    """

    x: jax.Array
    y: jax.Array
    z: jax.Array
    w: jax.Array
    primal: jax.Array
    dual: jax.Array
    rel_gap: jax.Array
    rel_dual: jax.Array
    iterations: jax.Array
    status: RESULTS
    restarts: jax.Array


def _project(problem: Problem, op: Operator, program: str, y, z, w):
    if program == "l1":
        y = project_box(y, op.row_upper)
        if problem.norm == "l2":
            z, w = project_capped_soc(z, w, op.cone_upper)
            z = jnp.where(op.cone_ok, z, 0.0)
            w = jnp.where(op.cone_ok[:, None], w, 0.0)
        return y, z, w
    if problem.norm == "l2":
        return project_coupled_simplex_soc(y, op.row_ok, z, w, op.cone_ok)
    return project_capped_simplex(y, op.row_ok), z, w


def _primal_value(problem: Problem, op: Operator, program: str, x):
    gx, ax, tx = forward(problem, op, x)
    cone_res = jnp.linalg.norm(ax, axis=-1) - tx if problem.norm == "l2" else jnp.zeros_like(tx)
    if program == "l1":
        value = jnp.sum(op.row_upper * jnp.maximum(gx, 0.0))
        return value + jnp.sum(op.cone_upper * jnp.maximum(cone_res, 0.0))
    rows = jnp.max(jnp.where(op.row_ok, gx, -jnp.inf), initial=-jnp.inf)
    cones = jnp.max(jnp.where(op.cone_ok, cone_res, -jnp.inf), initial=-jnp.inf)
    return jnp.maximum(0.0, jnp.maximum(rows, cones))


def _score(problem, op, program, omega, x, y, z, w, transposed=None):
    primal = _primal_value(problem, op, program, x)
    dual = dual_constant(problem, op, y, z, w)
    dres = jnp.linalg.norm(adjoint(problem, op, y, z, w, transposed))
    gap = primal - dual
    mass = jnp.sum(jnp.abs(y)) + jnp.sum(jnp.abs(z))
    rel_gap = jnp.abs(gap) / (1.0 + jnp.abs(primal) + jnp.abs(dual))
    rel_dual = dres / (1.0 + mass)
    kkt = jnp.sqrt((dres / omega) ** 2 + gap**2)
    return kkt, primal, dual, rel_gap, rel_dual


@functools.partial(jax.jit, static_argnames=("program", "check_every"))
def pdhg_core(
    problem: Problem,
    active: jax.Array,
    weights: jax.Array,
    x0: jax.Array,
    y0: jax.Array,
    tol,
    max_iterations,
    *,
    program: str,
    check_every: int = 64,
) -> PDHGOutput:
    """Restarted PDHG for one problem (pure, jitted; ``jax.vmap`` it over a batched problem).

    ``x0 (n,)`` (unscaled) and ``y0 (m, r)`` start the iteration; inactive rows are ignored. See the
    module docstring for the program, the iteration and the termination test. ``max_iterations <= 0`` runs no
    iteration (the output is the scored start, status ``iteration_limit``).

    One function on purpose: it is one ``lax.while_loop`` (step, average, restart test, termination test) whose
    carry holds a dozen arrays; split, every helper would take and return the whole carry. The commented blocks are
    its steps.
    """
    op = build_operator(problem, active, weights)
    transposed = transposed_blocks(op) if problem.dense else None
    dtype = op.coef.dtype
    eta = 0.95 / operator_norm(problem, op)
    m, k = problem.b.shape
    k_cone = k if problem.norm == "l2" else 0
    x = jnp.where(jnp.isfinite(x0), x0, 0.0) / op.scale
    y, z, w = _project(
        problem, op, program, jnp.where(op.row_ok, y0, 0.0), jnp.zeros(m, dtype), jnp.zeros((m, k_cone), dtype)
    )
    omega = jnp.ones((), dtype)
    kkt0 = _score(problem, op, program, omega, x, y, z, w, transposed)[0]
    zero = jnp.zeros((), dtype)
    state = PDHGState(
        x=x,
        y=y,
        z=z,
        w=w,
        sx=jnp.zeros_like(x),
        sy=jnp.zeros_like(y),
        sz=jnp.zeros_like(z),
        sw=jnp.zeros_like(w),
        count=zero,
        rx=x,
        ry=y,
        rz=z,
        rw=w,
        kkt_restart=kkt0,
        kkt_prev=kkt0,
        omega=omega,
        iteration=jnp.zeros((), jnp.int32),
        done=jnp.asarray(max_iterations) <= 0,
        status=RESULTS.iteration_limit,
        restarts=jnp.zeros((), jnp.int32),
    )

    def step(tau, sigma, carry):
        x, y, z, w, sx, sy, sz, sw = carry
        x_new = x - tau * adjoint(problem, op, y, z, w, transposed)
        gx, ax, tx = forward(problem, op, 2.0 * x_new - x)
        y_new, z_new, w_new = _project(problem, op, program, y + sigma * gx, z - sigma * tx, w + sigma * ax)
        return x_new, y_new, z_new, w_new, sx + x_new, sy + y_new, sz + z_new, sw + w_new

    def outer(s: PDHGState) -> PDHGState:
        # omega (hence the step sizes) changes only at restarts: fixed over the inner loop
        tau, sigma = eta / s.omega, eta * s.omega
        carry = (s.x, s.y, s.z, s.w, s.sx, s.sy, s.sz, s.sw)
        x, y, z, w, sx, sy, sz, sw = jax.lax.fori_loop(0, check_every, lambda _, c: step(tau, sigma, c), carry)
        count = s.count + check_every
        iteration = s.iteration + check_every
        ax_, ay, az, aw = sx / count, sy / count, sz / count, sw / count
        cur = _score(problem, op, program, s.omega, x, y, z, w, transposed)
        avg = _score(problem, op, program, s.omega, ax_, ay, az, aw, transposed)
        use_avg = avg[0] < cur[0]
        pick = lambda a, b: jnp.where(use_avg, a, b)
        cx, cy, cz, cw = pick(ax_, x), pick(ay, y), pick(az, z), pick(aw, w)
        kkt, primal, _, rel_gap, rel_dual = (pick(a, b) for a, b in zip(avg, cur))
        finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(y)) & jnp.isfinite(kkt)
        converged = ((rel_gap <= tol) & (rel_dual <= tol)) | (primal <= 0.0)
        restart = (
            (kkt <= 0.2 * s.kkt_restart)
            | ((kkt <= 0.8 * s.kkt_restart) & (kkt > s.kkt_prev))
            | (count >= 0.36 * iteration)
            | converged
        )
        dx = jnp.linalg.norm(cx - s.rx)
        dy = jnp.sqrt(jnp.sum((cy - s.ry) ** 2) + jnp.sum((cz - s.rz) ** 2) + jnp.sum((cw - s.rw) ** 2))
        ok_w = (dx > 1e-10) & (dy > 1e-10)
        new_omega = jnp.where(
            ok_w,
            jnp.exp(0.5 * jnp.log(jnp.where(ok_w, dy / jnp.where(ok_w, dx, 1.0), 1.0)) + 0.5 * jnp.log(s.omega)),
            s.omega,
        )
        omega = jnp.where(restart & ~converged, new_omega, s.omega)
        rs = lambda a, b: jnp.where(restart, a, b)
        new = PDHGState(
            x=rs(cx, x),
            y=rs(cy, y),
            z=rs(cz, z),
            w=rs(cw, w),
            sx=rs(jnp.zeros_like(sx), sx),
            sy=rs(jnp.zeros_like(sy), sy),
            sz=rs(jnp.zeros_like(sz), sz),
            sw=rs(jnp.zeros_like(sw), sw),
            count=rs(zero, count),
            rx=rs(cx, s.rx),
            ry=rs(cy, s.ry),
            rz=rs(cz, s.rz),
            rw=rs(cw, s.rw),
            kkt_restart=rs(kkt, s.kkt_restart),
            kkt_prev=kkt,
            omega=omega,
            iteration=iteration,
            done=converged | ~finite | (iteration >= max_iterations),
            status=RESULTS.where(
                ~finite, RESULTS.numerical_error, RESULTS.where(converged, RESULTS.optimal, RESULTS.iteration_limit)
            ),
            restarts=s.restarts + restart.astype(jnp.int32),
        )
        return jax.tree_util.tree_map(lambda old, upd: jnp.where(s.done, old, upd), s, new)

    final = jax.lax.while_loop(lambda s: ~s.done, outer, state)
    kkt, primal, dual, rel_gap, rel_dual = _score(
        problem, op, program, final.omega, final.x, final.y, final.z, final.w, transposed
    )
    feasible = primal <= 0.0
    y_out = jnp.where(feasible, 0.0, final.y)
    z_out = jnp.where(feasible, 0.0, final.z)
    w_out = jnp.where(feasible, 0.0, -final.w)
    return PDHGOutput(
        x=final.x * op.scale,
        y=y_out,
        z=z_out,
        w=w_out,
        primal=primal,
        dual=jnp.where(feasible, 0.0, dual),
        rel_gap=jnp.where(feasible, 0.0, rel_gap),
        rel_dual=jnp.where(feasible, 0.0, rel_dual),
        iterations=final.iteration,
        status=final.status,
        restarts=final.restarts,
    )


@functools.partial(jax.jit, static_argnames=("program", "check_every", "mode"))
def batched_core(problem_batch, active, weights, x0, y0, tol, max_iterations, *, program, check_every, mode):
    """:func:`pdhg_core` over a leading batch axis, vectorised (``mode="vmap"``) or in sequence
    (``mode="map"``); the results are the same."""
    core = functools.partial(pdhg_core, program=program, check_every=check_every)
    if mode == "vmap":
        return jax.vmap(core, in_axes=(0, 0, 0, 0, 0, None, None))(
            problem_batch, active, weights, x0, y0, tol, max_iterations
        )
    return jax.lax.map(lambda args: core(*args, tol, max_iterations), (problem_batch, active, weights, x0, y0))


def to_host(out: PDHGOutput) -> PDHGOutput:
    """A core output on the host as numpy, floating leaves in float64 (whatever the iteration dtype)."""
    host = jax.device_get(out)
    return jax.tree_util.tree_map(
        lambda leaf: np.asarray(leaf, np.float64) if np.issubdtype(np.asarray(leaf).dtype, np.floating) else leaf,
        host,
    )
