"""First-order backend: restarted PDHG on the saddle form, with an exact finish (compiled or on the host).

Programs (NOTES section 1; the same as :class:`~dualoutlier_jax.reference.exact.ExactBackend`, see
:mod:`dualoutlier_jax.solvers.results`), for the active measurements of one problem:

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
(then ``y = 0`` is optimal). Status ``OPTIMAL``, ``ITERATION_LIMIT`` after ``max_iterations`` or
``NUMERICAL_ERROR`` on a non-finite iterate, per problem (also under ``vmap``).

When ``n <= polish_max_n`` the PDHG point is then finished exactly by
:mod:`dualoutlier_jax.solvers.finish` (float64 numpy): for ``linf`` an active-set simplex to a
vertex with vertex duals (support at most ``n + 1`` rows for ``"feasibility"``); for ``l2`` without
depth rows Newton's method on the KKT system of the identified active cones, verified afterwards (for the
feasibility SOCP after cut LPs that identify them, ``socp_cut_rounds``). The L1 programs of dense problems go
to compiled versions of these finishes first (:mod:`dualoutlier_jax.solvers.vertex` for the LP,
:mod:`dualoutlier_jax.solvers.cone_newton` for the SOCP; ``compiled_finish``), the host methods where they give
up. PDHG runs first to ``screen_tol`` (``feasibility_screen_tol``, ``socp_screen_tol``); if the finish fails
it continues to ``tol`` and the finish is tried again; if that fails too the PDHG solution is returned
with its own status and a message saying so. SOCPs with depth rows, and large ``n``, get the PDHG solution only.

Precision: ``dtype=None`` (default) iterates in the problem's dtype (float64). ``dtype=jnp.float32`` casts
the problem for the PDHG iterations only (about twice the throughput on accelerators) and clamps every
tolerance to ``FLOAT32_TOL_FLOOR`` (1e-5 relative gap and dual residual, about 170 float32 epsilons; on
paper homographies float32 PDHG measured gaps of 1e-6 to 1e-7, but a gap measured in float32 over sums of
thousands of rows is itself only good to about 1e-6, so the floor keeps a factor 10 of margin). The
exact finish, the slacks and every certificate are computed in float64 on the original problem, so a
float32 solve that is finished is exact; an unfinished one is as accurate as the floor. A float32 core
that stops on a non-finite iterate (overflow) is rerun once in float64, and the message says so.

Failure is never silent: an iterate that becomes non-finite stops the loop at the next check with
``NUMERICAL_ERROR``; the iteration cap gives ``ITERATION_LIMIT``; both are returned with the PDHG point.
The caller's arrays (``active``, ``weights``, warm starts, the problem) are never modified.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..problems.fractional import Problem, pad_measurements, unstack_problems, with_dtype
from ..problems.rows import explicit_program, host_rows
from .cone_newton import ConeFinish, socp_l1_finish
from .finish import (
    polish_feasibility,
    polish_l1,
    polish_socp_feasibility,
    polish_socp_l1,
    socp_feasibility_by_cuts,
)
from .operators import (
    Operator,
    adjoint,
    build_operator,
    dual_constant,
    forward,
    operator_norm,
    rows_per_measurement,
    transposed_blocks,
)
from .results import PROGRAMS, ProgramSolution, Status, lp_solution
from .sets import project_box, project_capped_simplex, project_capped_soc, project_coupled_simplex_soc
from .vertex import vertex_finish

_OPTIMAL, _LIMIT, _NAN = 0, 1, 2
FLOAT32_TOL_FLOOR = 1e-5
_DTYPES = (None, jnp.dtype(jnp.float32), jnp.dtype(jnp.float64))
COMPILED_FINISH_AFTER = 32
_BUCKET_SOLVES: collections.Counter = collections.Counter()  # (program, norm, n, bucket m) -> single solves so far
_pad_measurements = jax.jit(pad_measurements, static_argnums=1)


def _finish_bucket_step(m: int) -> int:
    """One problem is padded to a multiple of this many measurements (masked) before the compiled finish,
    so that it compiles once per size bucket (four per doubling of ``m``, at most 25% padding) instead of
    once per ``m`` (a compile takes seconds)."""
    return max(8, 2 ** (max(int(m), 1).bit_length() - 3))


class _StartPoint(NamedTuple):
    """A starting point for the exact finish that did not come from PDHG (a warm start; no duals, and no
    cone ``z``: the LP finish and the SOCP feasibility finish by cuts take it)."""

    x: np.ndarray
    y: None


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
    status: jax.Array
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
    status: jax.Array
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
    iteration (the output is the scored start, status ``ITERATION_LIMIT``).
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
        status=jnp.asarray(_LIMIT, jnp.int32),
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
            status=jnp.where(~finite, _NAN, jnp.where(converged, _OPTIMAL, _LIMIT)).astype(jnp.int32),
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
def _batched_core(problem_batch, active, weights, x0, y0, tol, max_iterations, *, program, check_every, mode):
    """:func:`pdhg_core` over a leading batch axis, vectorised (``mode="vmap"``) or in sequence
    (``mode="map"``); the results are the same."""
    core = functools.partial(pdhg_core, program=program, check_every=check_every)
    if mode == "vmap":
        return jax.vmap(core, in_axes=(0, 0, 0, 0, 0, None, None))(
            problem_batch, active, weights, x0, y0, tol, max_iterations
        )
    return jax.lax.map(lambda args: core(*args, tol, max_iterations), (problem_batch, active, weights, x0, y0))


_socp_l1_finish = jax.jit(socp_l1_finish)


@functools.partial(jax.jit, static_argnames=("mode",))
def _batched_cone_finish(problem_batch, active, weights, x, z, *, mode):
    """:func:`~dualoutlier_jax.solvers.cone_newton.socp_l1_finish` over a leading batch axis (``mode`` as in
    :func:`_batched_core`)."""
    if mode == "vmap":
        return jax.vmap(socp_l1_finish)(problem_batch, active, weights, x, z)
    return jax.lax.map(lambda args: socp_l1_finish(*args), (problem_batch, active, weights, x, z))


@functools.partial(jax.jit, static_argnames=("program", "mode"))
def _batched_vertex_finish(problem_batch, active, weights, x, max_pivots, max_rounds, *, program, mode):
    """:func:`~dualoutlier_jax.solvers.vertex.vertex_finish` over a leading batch axis (``mode`` as in
    :func:`_batched_core`)."""
    finish = lambda p, a, w, x0: vertex_finish(p, program, a, w, x0, max_pivots, max_rounds)  # noqa: E731
    if mode == "vmap":
        return jax.vmap(finish)(problem_batch, active, weights, x)
    return jax.lax.map(lambda args: finish(*args), (problem_batch, active, weights, x))


def _iteration_dtype(dtype):
    """``dtype`` (``None``, float32 or float64 in any spelling) as a numpy dtype or ``None``; ValueError otherwise."""
    try:
        resolved = None if dtype is None else jnp.dtype(dtype)
    except TypeError as error:
        raise ValueError(f"dtype must be None, float32 or float64, got {dtype!r}") from error
    if resolved not in _DTYPES:
        raise ValueError(f"dtype must be None, float32 or float64, got {dtype!r}")
    return resolved


def _to_host(out: PDHGOutput) -> PDHGOutput:
    """A core output on the host as numpy, floating leaves in float64 (whatever the iteration dtype)."""
    host = jax.device_get(out)
    return jax.tree_util.tree_map(
        lambda leaf: np.asarray(leaf, np.float64) if np.issubdtype(np.asarray(leaf).dtype, np.floating) else leaf,
        host,
    )


def _checked_vector(value, name: str, m: int, kind) -> np.ndarray:
    """``value`` (``None`` = all ones) as a fresh ``(m,)`` bool (``kind=bool``) or finite nonnegative float
    vector; ValueError naming ``name`` and the first offending index otherwise."""
    if value is None:
        return np.ones(m, kind)
    raw = np.asarray(value)
    if raw.shape != (m,):
        raise ValueError(f"{name} must have shape ({m},), got {raw.shape}")
    if kind is bool:
        if raw.dtype.kind not in "biu":
            raise ValueError(f"{name} must be boolean, got dtype {raw.dtype}")
        return raw.astype(bool)
    if raw.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be real numbers, got dtype {raw.dtype}")
    arr = raw.astype(np.float64)
    bad = ~np.isfinite(arr) | (arr < 0)
    if bad.any():
        index = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name}[{index}] = {float(arr[index])!r} must be finite and nonnegative")
    return arr


def _batched(value, name: str, B: int) -> list:
    """Split a per-problem ``(B, m)`` argument of a batch solve into ``B`` rows."""
    arr = np.asarray(value)
    if arr.ndim != 2 or arr.shape[0] != B:
        raise ValueError(f"{name} must have shape (B, m) = ({B}, m), got {arr.shape}")
    return list(arr)


def _host_rows(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """The local row coefficients ``(m, r, q)`` and right-hand sides ``(m, r)`` on the host (read-only), remembered
    per problem object (:func:`~dualoutlier_jax.problems.rows.host_rows`): Algorithm 1 and the bisection of
    iterated L-infinity solve one problem dozens of times with different active sets."""
    return host_rows(problem)


def _slacks(problem: Problem, active: np.ndarray, x: np.ndarray, rows=None):
    """``max(0, G_r x - g_r)`` ``(m, r)`` and cone slacks ``(m,)``, zero for inactive measurements;
    ``rows`` (from :func:`_host_rows`, fetched when ``None``)."""
    coef, rhs = _host_rows(problem) if rows is None else rows
    cols = np.asarray(problem.cols)
    xl = x[cols]
    row = np.maximum(0.0, np.einsum("mrq,mq->mr", coef, xl) - rhs) * active[:, None]
    cone = np.zeros(problem.num_measurements)
    if problem.norm == "l2":
        num = np.einsum("mkq,mq->mk", np.asarray(problem.A), xl) + np.asarray(problem.b)
        den = float(problem.delta) * (np.sum(np.asarray(problem.c) * xl, axis=1) + np.asarray(problem.d))
        cone = np.maximum(0.0, np.linalg.norm(num, axis=1) - den) * active
    return row, cone


def _socp_solution(problem: Problem, ok, x, value, cone_z, cone_w, message: str, rows=None) -> ProgramSolution:
    """The :class:`ProgramSolution` of an exactly finished SOCP: ``x``, its value and cone duals ``(m,)``,
    ``(m, k)``, the slacks at ``x`` (``rows`` from :func:`_host_rows`, fetched when ``None``)."""
    m = problem.num_measurements
    row_slack, cone_slack = _slacks(problem, ok, x, rows)
    return ProgramSolution(
        x=x,
        value=float(value),
        row_dual=np.zeros((m, 0)),
        row_slack=row_slack,
        cone_z=cone_z,
        cone_w=cone_w,
        cone_slack=cone_slack,
        status=Status.OPTIMAL,
        iterations=0,
        seconds=0.0,
        message=message,
    )


def _dense_rows(problem: Problem, rows=None):
    """Dense ``G (m r, n)`` and ``g (m r,)`` in the ``(m, r)`` layout, for the host finish."""
    coef, rhs = _host_rows(problem) if rows is None else rows
    m, r, q = coef.shape
    if problem.dense:
        return coef.reshape(m * r, q), rhs.reshape(-1)
    G = np.zeros((m * r, problem.n))
    rows = np.repeat(np.arange(m * r), q)
    cols = np.repeat(np.asarray(problem.cols), r, axis=0).reshape(-1)
    np.add.at(G, (rows, cols), coef.reshape(-1))
    return G, rhs.reshape(-1)


@dataclasses.dataclass(frozen=True)
class PDHGBackend:
    """Restarted PDHG (JAX) with an exact finish (LP vertex / SOCP KKT); see the module docstring.

    Attributes:
        tol: relative gap and dual-residual tolerance of the PDHG termination test.
        screen_tol: looser tolerance of the first PDHG phase before the exact finish of an L1 LP.
        feasibility_screen_tol: the same for the feasibility LP, whose dual exchange finish needs only a rough
            support (0.1 measured 6.5x faster on Algorithm 1 than 1e-3, with identical results), and for the
            feasibility SOCP finished by cut LPs (``socp_cut_rounds``).
        socp_screen_tol: the same for SOCPs finished by Newton from PDHG's duals (the L1 SOCP, and the
            feasibility SOCP with ``socp_cut_rounds=0``): Newton wants a closer start.
        max_iterations: iteration cap of PDHG (over both phases).
        check_every: iterations between termination and restart checks.
        polish: run the exact finish (``linf``; ``l2`` without depth rows).
        polish_max_n: largest ``n`` for the dense finish (larger problems return PDHG's solution).
        max_pivots: pivot cap of the finish.
        warm_finish_pivots: with a warm start (an LP with an exact finish), the finish is first tried from the
            warm start's ``x`` alone, capped at ``warm_finish_pivots * (n + 1)`` pivots, and PDHG runs only
            when that fails. Algorithm 1 and the bisection of iterated L-infinity solve a chain of programs
            that differ by a few rows, so the previous vertex is usually a few pivots from the next one.
            ``0`` always runs PDHG first.
        socp_cut_rounds: the feasibility SOCP (no depth rows) is finished from a point alone by LP outer
            approximations and Newton's method (:func:`~dualoutlier_jax.solvers.finish.socp_feasibility_by_cuts`,
            at most this many cut LPs): with a warm start from its ``x``, PDHG running only when that fails
            (Algorithm 1 on SOCPs solves a chain of programs that differ by a few cones); without one from a PDHG
            screen at ``feasibility_screen_tol``, Newton from PDHG's cone duals being the fallback. Measured on
            paper homographies: 5-10 ms a program, where a PDHG screen at ``socp_screen_tol`` for the Newton finish
            alone took 1,800-4,000 iterations (50-80 ms). ``0`` uses that screen and Newton only.
        compiled_finish: finish the LPs of dense problems (homographies, triangulations, 1D) by the compiled
            vertex method of :mod:`dualoutlier_jax.solvers.vertex` first (same certificates), the L1 LP in
            :meth:`solve` (about 3x faster than the host method on a CPU) and both LPs in :meth:`solve_batch`
            (vmapped or mapped over the batch); the same for the L1 SOCP of dense problems without depth rows by
            the compiled Newton method of :mod:`dualoutlier_jax.solvers.cone_newton` (5x faster than the host
            method on paper homographies: 3.3 against 17-18 ms); the host methods of
            :mod:`dualoutlier_jax.solvers.finish` run only where they give up. Compiling takes 3-6 s per size
            bucket, the time of some 1,500 host LP finishes or 300 host SOCP finishes, so ``"auto"`` (the
            default) waits until a long run is likely:
            :meth:`solve` uses it for a bucket from the ``COMPILED_FINISH_AFTER``-th L1 solve of that bucket in
            this process on, :meth:`solve_batch` for batches of at least that many problems. ``True`` always uses
            it (benchmarks, long runs), ``False`` never.
        compiled_finish_rounds: working sets the compiled finish may use before it gives up.
        compiled_finish_max_rows: problems with more explicit rows (measurements x rows per measurement; for an
            SOCP measurements x cone rows) go to the host method directly: its working set grows with the
            problem, the compiled one's (128 rows) does not (bench_lp run 8: with it, a single L1 LP with 11,000
            measurements took 0.14 s against 0.11 s, and with 110,000 measurements 3.2 s against 1.3 s).
        batch_mode: how :meth:`solve_batch` runs the core over the batch: ``"vmap"`` (one vectorised loop;
            every member iterates until the slowest converges, which suits accelerators), ``"map"``
            (``lax.map``, members in sequence inside one compiled call; measured 4-8x faster on a 2-core
            CPU for B = 100-1000), or ``"auto"`` (``map`` on CPU, ``vmap`` elsewhere). For a batch
            sharded over several devices see :func:`dualoutlier_jax.sharding.solve_batch_sharded`.
        dtype: floating type of the PDHG iterations: ``None`` (the problem's, float64), ``jnp.float32``
            or ``jnp.float64``. With float32 the tolerances are clamped to ``FLOAT32_TOL_FLOOR``; the
            finish and the certificates stay float64 (module docstring).
    """

    tol: float = 1e-8
    screen_tol: float = 1e-3
    feasibility_screen_tol: float = 0.1
    socp_screen_tol: float = 1e-4
    max_iterations: int = 20000
    check_every: int = 64
    polish: bool = True
    polish_max_n: int = 400
    max_pivots: int = 1000
    warm_finish_pivots: int = 4
    socp_cut_rounds: int = 8
    compiled_finish: bool | str = "auto"
    compiled_finish_rounds: int = 8
    compiled_finish_max_rows: int = 20000
    batch_mode: str = "auto"
    name: str = "pdhg"
    dtype: object = None

    def __post_init__(self):
        if self.batch_mode not in ("auto", "vmap", "map"):
            raise ValueError(f"batch_mode must be 'auto', 'vmap' or 'map', got {self.batch_mode!r}")
        _iteration_dtype(self.dtype)
        for name in ("tol", "screen_tol", "feasibility_screen_tol", "socp_screen_tol"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if int(self.max_iterations) < 1 or int(self.check_every) < 1:
            raise ValueError("max_iterations and check_every must be positive integers")
        if self.compiled_finish not in (True, False, "auto"):
            raise ValueError(f"compiled_finish must be True, False or 'auto', got {self.compiled_finish!r}")
        if int(self.compiled_finish_rounds) < 1:
            raise ValueError(f"compiled_finish_rounds must be an integer >= 1, got {self.compiled_finish_rounds!r}")
        if int(self.warm_finish_pivots) < 0:
            raise ValueError(f"warm_finish_pivots must be an integer >= 0, got {self.warm_finish_pivots!r}")
        if int(self.socp_cut_rounds) < 0:
            raise ValueError(f"socp_cut_rounds must be an integer >= 0, got {self.socp_cut_rounds!r}")

    @property
    def iteration_dtype(self):
        """The numpy dtype of the PDHG iterations, or ``None`` for the problem's own."""
        return _iteration_dtype(self.dtype)

    @property
    def low_precision(self) -> bool:
        """True when the iterations run in float32."""
        return self.iteration_dtype == jnp.dtype(jnp.float32)

    def _tol(self, tol: float) -> float:
        """``tol`` clamped to what the iteration dtype can reach."""
        return max(float(tol), FLOAT32_TOL_FLOOR) if self.low_precision else float(tol)

    def _core_problem(self, problem: Problem) -> Problem:
        """The problem the PDHG iterations see: cast to ``dtype`` when one is set."""
        return problem if self.iteration_dtype is None else with_dtype(problem, self.iteration_dtype)

    def _core(self, problem: Problem, core_problem: Problem, active, weights, x0, y0, tol, max_iterations, program):
        """:func:`pdhg_core` in the iteration dtype, fetched to the host in float64; a float32 run that
        stops on a non-finite iterate is rerun in float64. Returns ``(output, note)``."""
        dtype = core_problem.A.dtype

        def run(p, dt):
            out = pdhg_core(  # numpy arguments: jit's own transfer is cheaper than jnp.asarray's
                p,
                np.asarray(active),
                np.asarray(weights, dt),
                np.asarray(x0, dt),
                np.asarray(y0, dt),
                tol,
                max_iterations,
                program=program,
                check_every=self.check_every,
            )
            return _to_host(out)

        out = run(core_problem, dtype)
        if int(out.status) == _NAN and dtype != jnp.float64:
            out = run(with_dtype(problem, jnp.float64), jnp.float64)
            return out, "float32 iterate became non-finite; rerun in float64"
        return out, ""

    def _inputs(self, problem: Problem, active, weights, warm_start):
        m, r = problem.num_measurements, rows_per_measurement(problem)
        active = _checked_vector(active, "active", m, bool)
        weights = _checked_vector(weights, "weights", m, float)
        x0 = np.zeros(problem.n)
        y0 = np.zeros((m, r))
        if warm_start is not None:
            wx = np.asarray(warm_start.x, float)
            if wx.shape == (problem.n,) and np.all(np.isfinite(wx)):
                x0 = wx
            wy = np.asarray(warm_start.row_dual, float)
            if wy.shape == (m, r) and np.all(np.isfinite(wy)):
                y0 = wy
        return active, weights, x0, y0

    def solve(self, problem: Problem, program: str, *, active=None, weights=None, warm_start=None) -> ProgramSolution:
        """Solve ``program`` (``"feasibility"`` or ``"l1"``) over ``mask & active`` of one problem.

        ``weights (m,)`` weight each measurement's slacks in ``"l1"``; ``warm_start`` (a
        :class:`ProgramSolution`) provides the starting ``x`` and row duals.
        """
        if program not in PROGRAMS:
            raise ValueError(f"program must be one of {PROGRAMS}, got {program!r}")
        if problem.batch_shape:
            raise ValueError("solve takes a single problem; use solve_batch for a batch")
        start = time.perf_counter()
        active, weights, x0, y0 = self._inputs(problem, active, weights, warm_start)
        ok = active & np.asarray(problem.mask, bool)
        if not ok.any():
            raise ValueError("no active measurements: the program is empty")
        finishing = self._finishes(problem, program)
        warm_x_used = warm_start is not None and np.array_equal(x0, np.asarray(warm_start.x, float))
        warm_lp = problem.norm == "linf" and self.warm_finish_pivots > 0
        warm_socp = problem.norm == "l2" and self._socp_by_cuts(program)
        if finishing and warm_x_used and (warm_lp or warm_socp):
            start_point = _StartPoint(x=x0, y=None)
            if warm_lp:
                cap = self.warm_finish_pivots * (problem.n + 1)
                sol, _ = self._finish(problem, program, ok, weights, start_point, max_pivots=cap)
            else:
                sol, _ = self._finish_socp(problem, program, ok, weights, start_point, by_cuts=True)
            if sol is not None:
                text = f"{sol.message} from the warm start (no PDHG iterations)"
                return sol._replace(seconds=time.perf_counter() - start, message=text)
        first_tol = self._tol(self._screen(problem, program) if finishing else self.tol)
        core_problem = self._core_problem(problem)
        out, note = self._core(problem, core_problem, active, weights, x0, y0, first_tol, self.max_iterations, program)
        iterations = int(out.iterations)
        if finishing:
            sol, message = self._finish(problem, program, ok, weights, out)
            if sol is None and int(out.status) != _NAN and iterations < self.max_iterations:
                out, note2 = self._core(
                    problem,
                    core_problem,
                    active,
                    weights,
                    out.x,
                    out.y,
                    self._tol(self.tol),
                    self.max_iterations - iterations,
                    program,
                )
                note = note or note2
                iterations += int(out.iterations)
                sol, message = self._finish(problem, program, ok, weights, out)
            if sol is not None:
                text = f"{sol.message}; {note}" if note else sol.message
                return sol._replace(iterations=iterations, seconds=time.perf_counter() - start, message=text)
            failed = f"exact finish failed ({message}); PDHG solution returned"
            return self._from_output(
                problem, ok, out, iterations, time.perf_counter() - start, f"{failed}; {note}" if note else failed
            )
        return self._from_output(problem, ok, out, iterations, time.perf_counter() - start, note)

    def _screen(self, problem: Problem, program: str) -> float:
        if problem.norm != "linf":
            return self.feasibility_screen_tol if self._socp_by_cuts(program) else self.socp_screen_tol
        return self.feasibility_screen_tol if program == "feasibility" else self.screen_tol

    def _socp_by_cuts(self, program: str) -> bool:
        """Whether a feasibility SOCP is finished by cut LPs (``socp_cut_rounds > 0``), which need only a rough
        point: its PDHG screen is then ``feasibility_screen_tol``, as for the feasibility LP."""
        return program == "feasibility" and self.socp_cut_rounds > 0

    def _finishes(self, problem: Problem, program: str) -> bool:
        """Whether the exact finish applies: LPs, and SOCPs without linear (depth) rows."""
        if not self.polish or problem.n > self.polish_max_n:
            return False
        return problem.norm == "linf" or not problem.has_depth

    def _finish(self, problem: Problem, program: str, ok, weights, out, rows=None, max_pivots=None, compiled=True):
        """The exact finish of a PDHG point ``out`` (its ``x``, ``y``; ``z`` for SOCPs): ``(solution, "")``
        or ``(None, why)``; ``rows`` from :func:`_host_rows` (computed when ``None``); ``max_pivots``
        defaults to the backend's. The L1 LP and the L1 SOCP of a dense problem go to the compiled finish first
        (unless ``compiled`` is False: it already gave up on this point), padded to the size bucket, and to the
        host method where that gives up."""
        max_pivots = self.max_pivots if max_pivots is None else int(max_pivots)
        # One feasibility LP: the compiled finish measured no faster than the host method on a CPU (its fixed
        # cost, about 0.9 ms on a paper homography, is the host's whole finish); batches use it (solve_batch).
        cone = program == "l1" and self._compiled_socp(problem) and getattr(out, "z", None) is not None
        compiled = compiled and program == "l1" and (self._compiled_lp(problem) or cone)
        m = problem.num_measurements
        step = _finish_bucket_step(m)
        if compiled and self.compiled_finish == "auto":
            bucket = (program, problem.norm, problem.n, -(-m // step) * step)
            _BUCKET_SOLVES[bucket] += 1
            compiled = _BUCKET_SOLVES[bucket] >= COMPILED_FINISH_AFTER
        if compiled and np.all(np.isfinite(np.asarray(out.x, float))):
            padded = _pad_measurements(problem, step)
            extra = padded.num_measurements - m
            active_padded = np.concatenate([ok, np.zeros(extra, bool)])
            weights_padded = np.concatenate([np.asarray(weights, np.float64), np.zeros(extra)])
            x0 = np.asarray(out.x, np.float64)
            if cone:
                z0 = np.concatenate([np.asarray(out.z, np.float64), np.zeros(extra)])
                finish = jax.device_get(_socp_l1_finish(padded, active_padded, weights_padded, x0, z0))
            else:
                finish = jax.device_get(
                    vertex_finish(
                        padded, program, active_padded, weights_padded, x0, max_pivots, self.compiled_finish_rounds
                    )
                )
            if bool(finish.ok):
                solution = (
                    self._cone_solution(problem, ok, finish, rows) if cone else self._vertex_solution(problem, finish)
                )
                return solution, ""
        rows = _host_rows(problem) if rows is None else rows
        if problem.norm == "l2":
            return self._finish_socp(problem, program, ok, weights, out, rows)
        G, g = _dense_rows(problem, rows)
        r = G.shape[0] // problem.num_measurements
        row_ok = np.repeat(ok, r)
        Ga, ga = G[row_ok], g[row_ok]
        x0 = np.asarray(out.x, float)
        if not np.all(np.isfinite(x0)):
            return None, "non-finite PDHG point"
        if program == "l1":
            pol = polish_l1(Ga, ga, np.repeat(weights, r)[row_ok], x0, max_pivots)
        else:
            y0 = None if out.y is None else np.asarray(out.y).reshape(-1)[row_ok]
            pol = polish_feasibility(Ga, ga, x0, max_pivots, y0=y0)
        if not pol.ok:
            return None, pol.message
        y = np.zeros(G.shape[0])
        y[row_ok] = pol.y
        m = problem.num_measurements
        row_slack, cone_slack = _slacks(problem, ok, pol.x, rows)
        k = problem.measurement_dim
        sol = ProgramSolution(
            x=pol.x,
            value=float(pol.value),
            row_dual=y.reshape(m, r),
            row_slack=row_slack,
            cone_z=np.zeros(m),
            cone_w=np.zeros((m, k)),
            cone_slack=cone_slack,
            status=Status.OPTIMAL,
            iterations=0,
            seconds=0.0,
            message=f"exact vertex finish: {pol.pivots} pivots",
        )
        return sol, ""

    def _compiled_lp(self, problem: Problem) -> bool:
        """Whether the LPs of ``problem`` go to the compiled vertex finish first."""
        rows = problem.num_measurements * rows_per_measurement(problem)
        return (
            self.compiled_finish
            and problem.norm == "linf"
            and problem.dense
            and problem.A.dtype == jnp.float64
            and rows <= self.compiled_finish_max_rows
        )

    def _compiled_socp(self, problem: Problem) -> bool:
        """Whether the L1 SOCP of ``problem`` goes to the compiled Newton finish first."""
        return (
            self.compiled_finish
            and problem.norm == "l2"
            and problem.dense
            and not problem.has_depth
            and problem.A.dtype == jnp.float64
            and problem.num_measurements * problem.measurement_dim <= self.compiled_finish_max_rows
        )

    def _cone_solution(self, problem: Problem, ok, finish, rows=None) -> ProgramSolution:
        """A :class:`ProgramSolution` from one problem's certified :class:`ConeFinish` (host arrays; padded
        measurements beyond the problem's are dropped)."""
        m = problem.num_measurements
        z = np.asarray(finish.z, np.float64)[:m]
        message = (
            f"exact KKT finish (compiled) on {int(np.sum(z > 0))} cones: {int(finish.rounds)} "
            f"reclassifications, {int(finish.steps)} Newton steps"
        )
        x, w = np.asarray(finish.x, np.float64), np.asarray(finish.w, np.float64)[:m]
        return _socp_solution(problem, ok, x, float(finish.value), z, w, message, rows)

    def _vertex_solution(self, problem: Problem, finish) -> ProgramSolution:
        """A :class:`ProgramSolution` from one problem's certified :class:`VertexFinish` (host arrays; padded
        measurements beyond the problem's are dropped)."""
        m = problem.num_measurements
        rounds = int(finish.rounds)
        return lp_solution(
            np.asarray(finish.x, np.float64),
            float(finish.value),
            np.asarray(finish.row_dual, np.float64)[:m],
            np.asarray(finish.row_slack, np.float64)[:m],
            measurement_dim=problem.measurement_dim,
            status=Status.OPTIMAL,
            iterations=0,
            seconds=0.0,
            message=f"exact vertex finish (compiled): {int(finish.pivots)} pivots, {rounds} working set"
            + ("" if rounds == 1 else "s"),
        )

    def _finish_socp(self, problem: Problem, program: str, ok, weights, out, rows=None, by_cuts=False):
        """The SOCP finish from ``out``: the feasibility program by cut LPs from ``out.x`` (when
        ``socp_cut_rounds > 0``), then, or otherwise, Newton on the cones that ``out``'s ``z`` names; with
        ``by_cuts`` (a warm start: ``out`` has no ``z``) the cut LPs alone. ``(solution, "")`` or
        ``(None, why)``."""
        idx = np.flatnonzero(ok)
        if problem.dense:
            A, b, c, d = (np.asarray(getattr(problem, name))[idx] for name in ("A", "b", "c", "d"))
        else:  # the cones on all n columns, from the explicit program's sparse blocks
            ep = explicit_program(problem, ok)
            k = problem.measurement_dim
            A = ep.cone_A.toarray().reshape(idx.size, k, problem.n)
            b, c, d = ep.cone_b.reshape(idx.size, k), ep.cone_c.toarray(), ep.cone_d
        x0 = np.asarray(out.x, float)
        if not np.all(np.isfinite(x0)):
            return None, "non-finite PDHG point"
        delta = float(problem.delta)
        cuts = by_cuts or self._socp_by_cuts(program)
        result, cut_failure = None, ""
        if cuts:
            result = socp_feasibility_by_cuts(A, b, c, d, delta, x0, self.socp_cut_rounds, max_pivots=self.max_pivots)
            cut_failure = "" if result[4] else f"cut LPs: {result[5]}"
        if not by_cuts and (result is None or not result[4]):
            cuts = False
            z0 = np.asarray(out.z)[idx]
            if program == "l1":
                result = polish_socp_l1(A, b, c, d, delta, np.asarray(weights, float)[idx], x0, z0)
            else:
                result = polish_socp_feasibility(A, b, c, d, delta, x0, z0)
        x, value, z, w, good, message = result
        if not good:
            return None, "; ".join(part for part in (cut_failure, message if not by_cuts else "") if part)
        if value == 0.0 and not np.any(z):
            how = "a point inside every cone (value 0)" + (" after cut LPs" if cuts else "")
        else:
            how = ("cut LPs and " if cuts else "") + f"exact KKT finish on {int(np.sum(z > 0))} cones"
        if cut_failure:
            how += f" ({cut_failure}; Newton from PDHG's duals)"
        cone_z = np.zeros(problem.num_measurements)
        cone_w = np.zeros((problem.num_measurements, problem.measurement_dim))
        cone_z[idx], cone_w[idx] = z, w
        return _socp_solution(problem, ok, x, value, cone_z, cone_w, how, rows), ""

    def _from_output(self, problem: Problem, ok, out, iterations: int, seconds: float, message: str, rows=None):
        x = np.asarray(out.x, float)
        row_slack, cone_slack = _slacks(problem, ok, x, rows)
        status = Status(int(out.status))
        detail = f"PDHG: rel gap {float(out.rel_gap):.1e}, rel dual residual {float(out.rel_dual):.1e}"
        return ProgramSolution(
            x=x,
            value=float(out.primal),
            row_dual=np.asarray(out.y, np.float64) * ok[:, None],
            row_slack=row_slack,
            cone_z=np.asarray(out.z, np.float64) * ok,
            cone_w=np.asarray(out.w, np.float64) * ok[:, None],
            cone_slack=cone_slack,
            status=status,
            iterations=iterations,
            seconds=seconds,
            message=f"{message}; {detail}" if message else detail,
        )

    def solve_batch(self, problem_batch: Problem, program: str, active=None, weights=None) -> list[ProgramSolution]:
        """Solve ``program`` for every problem of a batch (one leading axis): PDHG ``vmap``-ed over
        the batch in one call, then the exact finish per problem on the host (``linf``)."""
        start = time.perf_counter()
        problems, inputs, (act, wts, x0, y0), tol = self.batch_inputs(problem_batch, program, active, weights)
        mode = self.resolved_batch_mode()
        core = _batched_core(
            self._core_problem(problem_batch),
            act,
            wts,
            x0,
            y0,
            tol,
            self.max_iterations,
            program=program,
            check_every=self.check_every,
            mode=mode,
        )
        compiled = self.batch_compiled_finish(problem_batch, program, inputs, core.x, core.z)
        outs = _to_host(core)
        return self.finish_batch(problems, inputs, outs, program, time.perf_counter() - start, compiled)

    def batch_compiled_finish(self, problem_batch: Problem, program: str, inputs, x, z):
        """The compiled finish over a batch from the core's points ``x (B, n)`` and cone duals ``z (B, m)``:
        the vertex finish of the LPs (:class:`~dualoutlier_jax.solvers.vertex.VertexFinish`), Newton's of the L1
        SOCP (:class:`~dualoutlier_jax.solvers.cone_newton.ConeFinish`), as host arrays; ``None`` where neither
        applies. Float64 on the original problems, weights from ``inputs`` (the per-problem inputs of
        :meth:`batch_inputs`, not rounded to the iteration dtype)."""
        if not self._finishes(problem_batch, program):
            return None
        cone = program == "l1" and self._compiled_socp(problem_batch)
        if not (cone or self._compiled_lp(problem_batch)):
            return None
        if self.compiled_finish == "auto" and len(inputs) < COMPILED_FINISH_AFTER:
            return None
        active = np.stack([active for active, *_ in inputs])
        weights = np.stack([np.asarray(weights, np.float64) for _, weights, *_ in inputs])
        args, mode = (problem_batch, active, weights, np.asarray(x, np.float64)), self.resolved_batch_mode()
        if cone:
            return jax.device_get(_batched_cone_finish(*args, np.asarray(z, np.float64), mode=mode))
        return jax.device_get(
            _batched_vertex_finish(*args, self.max_pivots, self.compiled_finish_rounds, program=program, mode=mode)
        )

    def resolved_batch_mode(self) -> str:
        """``batch_mode`` with ``"auto"`` resolved for the default JAX backend."""
        if self.batch_mode != "auto":
            return self.batch_mode
        return "map" if jax.default_backend() == "cpu" else "vmap"

    def batch_inputs(self, problem_batch: Problem, program: str, active=None, weights=None):
        """The host-side inputs of a batch solve: ``(problems, per-problem inputs, stacked (active, weights,
        x0, y0) in the iteration dtype, first tolerance)``; shared by :meth:`solve_batch` and the sharded
        path of :mod:`dualoutlier_jax.sharding`."""
        if program not in PROGRAMS:
            raise ValueError(f"program must be one of {PROGRAMS}, got {program!r}")
        if len(problem_batch.batch_shape) != 1:
            raise ValueError(f"expected one batch axis, got {problem_batch.batch_shape}")
        problems = unstack_problems(problem_batch)  # numpy views of one host copy (fast)
        B = len(problems)
        actives = [None] * B if active is None else _batched(active, "active", B)
        weights_list = [None] * B if weights is None else _batched(weights, "weights", B)
        inputs = [self._inputs(p, a, w, None) for p, a, w in zip(problems, actives, weights_list)]
        dtype = self.iteration_dtype or np.dtype(problem_batch.A.dtype)
        act, wts, x0, y0 = (np.stack(col) for col in zip(*inputs))
        stacked = (act, wts.astype(dtype), x0.astype(dtype), y0.astype(dtype))
        finishing = self._finishes(problem_batch, program)
        tol = self._tol(self._screen(problem_batch, program) if finishing else self.tol)
        return problems, inputs, stacked, tol

    def finish_batch(
        self, problems, inputs, outs, program: str, batch_seconds: float, compiled=None
    ) -> list[ProgramSolution]:
        """The exact finish per problem after a batched core (float64 ``outs`` with a leading batch axis):
        ``compiled``, the batched compiled finish (host arrays, from :meth:`batch_compiled_finish`), where it
        succeeded, otherwise the host method; a problem whose finish fails is re-solved alone by :meth:`solve`."""
        B = len(problems)
        finishing = bool(problems) and self._finishes(problems[0], program)
        results = []
        for i, problem in enumerate(problems):
            out_i = jax.tree_util.tree_map(lambda leaf, i=i: leaf[i], outs)
            ok = inputs[i][0] & np.asarray(problem.mask, bool)
            if int(out_i.status) == _NAN and self.low_precision:
                results.append(self.solve(problem, program, active=inputs[i][0], weights=inputs[i][1]))
                continue
            if finishing:
                t0 = time.perf_counter()
                compiled_i = None if compiled is None else jax.tree_util.tree_map(lambda leaf, i=i: leaf[i], compiled)
                if compiled_i is not None and not np.all(np.isfinite(out_i.x)):
                    compiled_i = None  # as in solve: a non-finite PDHG point is not finished
                if compiled_i is not None and bool(compiled_i.ok):
                    if isinstance(compiled_i, ConeFinish):
                        sol = self._cone_solution(problem, ok, compiled_i)
                    else:
                        sol = self._vertex_solution(problem, compiled_i)
                else:
                    sol, _ = self._finish(problem, program, ok, inputs[i][1], out_i, compiled=compiled_i is None)
                if sol is None:
                    sol = self.solve(problem, program, active=inputs[i][0], weights=inputs[i][1])
                else:
                    sol = sol._replace(
                        iterations=int(out_i.iterations), seconds=batch_seconds / B + time.perf_counter() - t0
                    )
                results.append(sol)
            else:
                results.append(self._from_output(problem, ok, out_i, int(out_i.iterations), batch_seconds / B, ""))
        return results
