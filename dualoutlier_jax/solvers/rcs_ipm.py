"""Mehrotra predictor-corrector in JAX for known-rotation LPs, on the reduced camera system (:mod:`.schur`).

The program is the host ``ipm``'s bounded standard form (see :mod:`dualoutlier_jax.solvers.ipm`)

    min_y c^T y   s.t.   A y = b,   0 <= y <= u,

with ``y`` one entry per row of every observation (``(r, N)``: observations on the last axis, as in
:mod:`.schur`) plus, for ``"feasibility"``, the bound's multiplier ``y_0`` (``extra``, shape ``(E,)``, ``E`` = 0
or 1). ``A y = G^T y`` for ``"l1"`` and ``(G^T y, 1^T y + y_0)`` for ``"feasibility"``; the multipliers
``lambda = (X (3, P), T (3, C), theta (E,))`` are the program's primal unknowns. Rows that are not live (inactive
or padded measurements, weight below the floor) are frozen: weight ``D = 0``, no step, and left out of every sum,
so one compiled iteration serves every active set of a problem.

Each iteration is one jit-compiled function (:func:`iterate`); the host runs the loop, with the ``ipm``'s
termination test (relative primal residual, dual residual and gap all ``<= tol``), stall test
(:func:`~dualoutlier_jax.solvers.ipm.stalled`) and two-pass policy
(:func:`~dualoutlier_jax.solvers.ipm.combine_passes`), so statuses mean what they mean there.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..status import RESULTS
from . import schur
from .standard_form import (
    CAUTIOUS_NEIGHBOURHOOD,
    CAUTIOUS_STEP_FRACTION,
    PRIMAL_REG,
    REGULARISATION_FLOOR,
    START_MARGIN,
    STEP_FRACTION,
    StandardFormSolution,
    combine_passes,
    refinement_floor,
    stall_message,
    stalled,
)

_tm = jax.tree_util.tree_map


class Rows(NamedTuple):
    """A vector over the standard form's variables: ``obs (r, N)`` rows and ``extra (E,)``."""

    obs: jax.Array
    extra: jax.Array


class Program(NamedTuple):
    """The standard form on the rows of a known-rotation problem.

    Attributes:
        coef: ``(6, r, N)`` row coefficients on ``(X_point, T_camera)``; layout: :class:`~.schur.Layout`.
        c, upper: :class:`Rows` costs and upper bounds (``upper`` 0 where unbounded).
        live, bounded: :class:`Rows` of bools (frozen rows are not live; ``bounded``: a finite upper bound).
        count, cost_scale, cost_norm: the program's constants (:func:`with_constants`): the number of
            complementarity pairs (live rows plus bounded rows, the divisor of ``mu``), ``max(1, max |c|)`` and
            ``1 + ||c||`` over the live rows; held here so that no iteration derives them again.
    """

    coef: jax.Array
    layout: schur.Layout
    c: Rows
    upper: Rows
    live: Rows
    bounded: Rows
    count: jax.Array | None = None
    cost_scale: jax.Array | None = None
    cost_norm: jax.Array | None = None


def with_constants(prog: Program) -> Program:
    """``prog`` with its constants ``count``, ``cost_scale`` and ``cost_norm`` (see :class:`Program`)."""
    dtype = prog.coef.dtype
    as_float = lambda mask: _sum(_tm(lambda a: a.astype(dtype), mask))  # noqa: E731
    live_c = _where(prog.live, prog.c, 0.0)
    cost_scale = jnp.maximum(1.0, jnp.max(jnp.abs(live_c.obs), initial=0.0))
    count = as_float(prog.live) + as_float(prog.bounded)
    return prog._replace(count=count, cost_scale=cost_scale, cost_norm=1.0 + _norm(live_c))


class Sizes(NamedTuple):
    """Static sizes: points, cameras and ``E`` (1 for the feasibility program's extra column, else 0), and the
    solver of the camera system (:data:`~.schur.CAMERA_SOLVERS`: a resolved one; ``RCSBackend`` resolves
    ``"auto"`` by :func:`~.rcs.camera_solver_for`)."""

    points: int
    cameras: int
    extra: int
    camera_solver: str = "cholesky"


class State(NamedTuple):
    """An interior iterate: ``y``, ``z`` (duals of ``y >= 0``; of ``y in K`` with cones, :mod:`.rcs_cones`), ``w``
    (duals of ``y <= u``) and ``lam``."""

    y: Rows
    z: Rows
    w: Rows
    lam: tuple


def _sum(rows: Rows) -> jax.Array:
    return jnp.sum(rows.obs) + jnp.sum(rows.extra)


def _where(mask: Rows, a: Rows, b) -> Rows:
    b = b if isinstance(b, Rows) else Rows(jnp.full_like(a.obs, b), jnp.full_like(a.extra, b))
    return _tm(jnp.where, mask, a, b)


def apply_A(prog: Program, sizes: Sizes, y: Rows) -> tuple:
    """``A y`` as ``(X, T, theta)`` (frozen rows count as 0)."""
    live = _where(prog.live, y, 0.0)
    X, T = schur.adjoint(prog.coef, prog.layout, live.obs, sizes.points, sizes.cameras)
    theta = jnp.full((sizes.extra,), _sum(live))
    return X, T, theta


def apply_AT(prog: Program, sizes: Sizes, lam: tuple) -> Rows:
    """``A^T lambda`` as :class:`Rows`."""
    X, T, theta = lam
    obs = schur.forward(prog.coef, prog.layout, X, T) + jnp.sum(theta)
    return Rows(obs, theta)


def _b(sizes: Sizes, dtype) -> tuple:
    P, C, E = sizes.points, sizes.cameras, sizes.extra
    return jnp.zeros((3, P), dtype), jnp.zeros((3, C), dtype), jnp.ones((E,), dtype)


def _b_scale(sizes: Sizes) -> float:
    """``1 + ||b||``, the primal residual's scale in the termination test: ``b`` is 0 but for the feasibility
    program's ``E`` ones."""
    return 1.0 + float(np.sqrt(sizes.extra))


def _norm(parts) -> jax.Array:
    return jnp.sqrt(sum(jnp.vdot(p, p) for p in jax.tree_util.tree_leaves(parts)))


def normal_solver(prog: Program, sizes: Sizes, D: Rows, regularisation):
    """A function ``(r, stop_below=0) -> (A D A^T)^-1 r`` (``r = (X, T, theta)``; refined until the residual is
    ``<= stop_below`` or :func:`~.schur.solve`'s own test holds) through the reduced camera system, bordered by
    the extra column when ``E == 1``; the regularisation is the host ``ipm``'s (``regularisation`` times the
    diagonal plus ``REGULARISATION_FLOOR`` times its largest entry)."""
    f = schur.factor(
        prog.coef,
        prog.layout,
        D.obs,
        sizes.points,
        sizes.cameras,
        regularisation,
        REGULARISATION_FLOOR,
        sizes.camera_solver,
    )
    if not sizes.extra:
        return lambda r, stop_below=0.0: (*schur.solve(f, r[0], r[1], stop_below), r[2])
    corner = jnp.sum(D.obs) + jnp.sum(D.extra)
    b = schur.bordered(f, corner, corner * (1.0 + regularisation) + REGULARISATION_FLOOR * corner)
    return lambda r, stop_below=0.0: (lambda X, T, theta: (X, T, jnp.reshape(theta, (1,))))(
        *schur.bordered_solve(b, *r[:2], r[2][0], stop_below)
    )


@functools.partial(jax.jit, static_argnames=("sizes",))
def start(prog: Program, sizes: Sizes, regularisation) -> State:
    """The host ``ipm``'s start: ``y`` in the middle of its box (``1 / #live`` when unbounded), the least-squares
    multipliers ``(A A^T)^-1 A c``, and ``z``, ``w`` the two parts of ``c - A^T lambda`` plus a margin."""
    ones = _tm(lambda live: live.astype(prog.coef.dtype), prog.live)
    count = _sum(ones)
    y = _where(prog.bounded, _tm(lambda u: 0.5 * u, prog.upper), Rows(*(jnp.ones_like(v) for v in ones)))
    y = _where(prog.bounded, y, _tm(lambda v: v / jnp.maximum(count, 1.0), y))
    y = _where(prog.live, y, 1.0)
    lam = normal_solver(prog, sizes, ones, regularisation)(apply_A(prog, sizes, prog.c))
    fit = _where(prog.live, _tm(jnp.subtract, prog.c, apply_AT(prog, sizes, lam)), 0.0)
    margin = START_MARGIN * jnp.maximum(_sum(_tm(jnp.abs, fit)) / count, 1e-12 * prog.cost_scale)
    z = _where(prog.live, _tm(lambda f: jnp.maximum(f, 0.0) + margin, fit), 1.0)
    w = _where(prog.bounded, _tm(lambda f: jnp.maximum(-f, 0.0) + margin, fit), 0.0)
    return State(y, z, w, lam)


def _gap_slack(prog: Program, y: Rows) -> Rows:
    """``v = u - y`` on the bounded rows, 1 elsewhere."""
    return _where(prog.bounded, _tm(jnp.subtract, prog.upper, y), 1.0)


@functools.partial(jax.jit, static_argnames=("sizes",))
def measures(prog: Program, sizes: Sizes, state: State) -> jax.Array:
    """``(primal residual, dual residual, gap, mu)``: the relative measures of the termination test and the mean
    complementarity product, over the live rows."""
    r_p, r_d = _residuals(prog, sizes, state)
    return _measures(prog, sizes, state, r_p, r_d)


def _residuals(prog: Program, sizes: Sizes, state: State) -> tuple:
    """``(b - A y, c - A^T lambda - z + w)``, the latter 0 on the frozen rows."""
    y, z, w, lam = state
    r_p = _tm(jnp.subtract, _b(sizes, prog.coef.dtype), apply_A(prog, sizes, y))
    r_d = _where(prog.live, _tm(lambda c, a, z, w: c - a - z + w, prog.c, apply_AT(prog, sizes, lam), z, w), 0.0)
    return r_p, r_d


def _measures(prog: Program, sizes: Sizes, state: State, r_p, r_d) -> jax.Array:
    """:func:`measures` from the state's residuals ``r_p``, ``r_d`` (:func:`_residuals`)."""
    y, z, w, lam = state
    b = _b(sizes, prog.coef.dtype)
    primal = _sum(_where(prog.live, _tm(jnp.multiply, prog.c, y), 0.0))
    dual = jnp.sum(b[2] * lam[2]) - _sum(_where(prog.bounded, _tm(jnp.multiply, prog.upper, w), 0.0))
    gap = jnp.abs(primal - dual) / (1.0 + jnp.abs(primal))
    mu = _mu(prog, y, z, w, _gap_slack(prog, y))
    return jnp.stack([_norm(r_p) / _b_scale(sizes), _norm(r_d) / prog.cost_norm, gap, mu])


def _mu(prog: Program, y, z, w, v) -> jax.Array:
    products = _sum(_where(prog.live, _tm(jnp.multiply, y, z), 0.0))
    products += _sum(_where(prog.bounded, _tm(jnp.multiply, v, w), 0.0))
    return products / prog.count


def _direction(prog, sizes, solve_normal, D, r_p, r_d, floor, point, r_yz, r_vw):
    """``(dy, dlambda)`` for the complementarity targets ``r_yz``, ``r_vw`` (the host ``ipm``'s normal equations,
    refined down to ``floor``; frozen rows do not move); :func:`_dual_steps` gives ``(dz, dw)``."""
    y, z, w, v = point
    rho = _tm(
        lambda rd, ryz, y, rvw, v, bd: rd - ryz / y + jnp.where(bd, rvw / v, 0.0), r_d, r_yz, y, r_vw, v, prog.bounded
    )
    rhs = _tm(jnp.add, r_p, apply_A(prog, sizes, _tm(jnp.multiply, D, rho)))
    d_lam = solve_normal(rhs, floor)
    d_y = _tm(lambda D, a, rho: D * (a - rho), D, apply_AT(prog, sizes, d_lam), rho)
    return d_y, d_lam


def _dual_steps(prog, point, d_y, r_yz, r_vw):
    """``(dz, dw)`` of the direction ``dy`` for the complementarity targets ``r_yz``, ``r_vw``."""
    y, z, w, v = point
    d_z = _where(prog.live, _tm(lambda ryz, z, dy, y: (ryz - z * dy) / y, r_yz, z, d_y, y), 0.0)
    d_w = _where(prog.bounded, _tm(lambda rvw, w, dy, v: (rvw + w * dy) / v, r_vw, w, d_y, v), 0.0)
    return d_z, d_w


def _max_step(mask: Rows, value: Rows, direction: Rows) -> jax.Array:
    """Largest ``alpha <= 1`` with ``value + alpha direction >= 0`` on the ``mask`` rows."""
    ratios = _tm(lambda m, x, d: jnp.where(m & (d < 0), x / jnp.where(d < 0, -d, 1.0), jnp.inf), mask, value, direction)
    return jnp.minimum(1.0, jnp.min(jnp.stack([jnp.min(r, initial=jnp.inf) for r in ratios])))


def _step_lengths(prog, point, d_y, d_z, d_w):
    """The longest primal and dual steps that keep ``y, u - y`` and ``z, w`` nonnegative."""
    y, z, w, v = point
    alpha_p = jnp.minimum(_max_step(prog.live, y, d_y), _max_step(prog.bounded, v, _tm(jnp.negative, d_y)))
    alpha_d = jnp.minimum(_max_step(prog.live, z, d_z), _max_step(prog.bounded, w, d_w))
    return alpha_p, alpha_d


def _centred_step(prog, alpha, point, d_y, d_z, d_w):
    """The longest step ``<= alpha`` (shrunk by 0.8 at a time, 40 times at most) whose products ``y z`` and
    ``(u - y) w`` all stay ``>= CAUTIOUS_NEIGHBOURHOOD`` times their mean (the host ``ipm``'s cautious pass)."""
    y, z, w, v = point

    def inside(a):
        yz = _tm(lambda y, dy, z, dz: (y + a * dy) * (z + a * dz), y, d_y, z, d_z)
        vw = _tm(lambda v, dy, w, dw: (v - a * dy) * (w + a * dw), v, d_y, w, d_w)
        mean = _mu(
            prog,
            _tm(lambda y, dy: y + a * dy, y, d_y),
            _tm(lambda z, dz: z + a * dz, z, d_z),
            _tm(lambda w, dw: w + a * dw, w, d_w),
            _tm(lambda v, dy: v - a * dy, v, d_y),
        )
        low = jnp.minimum(
            jnp.min(jnp.stack([jnp.min(r, initial=jnp.inf) for r in _where(prog.live, yz, jnp.inf)])),
            jnp.min(jnp.stack([jnp.min(r, initial=jnp.inf) for r in _where(prog.bounded, vw, jnp.inf)])),
        )
        return low >= CAUTIOUS_NEIGHBOURHOOD * mean

    def body(carry):
        a, k = carry
        return a * 0.8, k + 1

    alpha, _ = jax.lax.while_loop(lambda c: (c[1] < 40) & ~inside(c[0]), body, (alpha, 0))
    return alpha


@functools.partial(jax.jit, static_argnames=("sizes", "cautious"))
def iterate(prog: Program, sizes: Sizes, state: State, regularisation, tol, cautious: bool):
    """One predictor-corrector iteration of the host ``ipm`` from ``state`` (``cautious``: its second pass, one step
    length kept in the neighbourhood of the path; ``tol``: the termination test's, for the solves'
    :func:`~dualoutlier_jax.solvers.ipm.refinement_floor`); returns ``(new state, measures(state), finite)``: the
    measures are those of the given state, from the residuals its step needs anyway (so the host judges each
    iterate from the call that steps from it, and a converged one costs a step that is discarded); ``finite`` False
    when the normal matrix could not be factorised or the step is not finite (the new state is then unusable)."""
    y, z, w, lam = state
    v = _gap_slack(prog, y)
    point = (y, z, w, v)
    r_p, r_d = _residuals(prog, sizes, state)
    values = _measures(prog, sizes, state, r_p, r_d)
    mu = values[3]
    inv_D = _tm(lambda z, y, bd, w, v: z / y + jnp.where(bd, w / v, 0.0), z, y, prog.bounded, w, v)
    D = _where(prog.live, _tm(lambda i: 1.0 / (i + PRIMAL_REG * prog.cost_scale), inv_D), 0.0)
    solve_normal = normal_solver(prog, sizes, D, regularisation)
    floor = refinement_floor(values[0], _b_scale(sizes), tol)
    direction = functools.partial(_direction, prog, sizes, solve_normal, D, r_p, r_d, floor, point)
    r_yz = _where(prog.live, _tm(lambda y, z: -y * z, y, z), 0.0)
    r_vw = _where(prog.bounded, _tm(lambda v, w: -v * w, v, w), 0.0)

    def predict_correct(k, carry):
        """Pass 0: the affine direction, and from it the corrector's targets; pass 1: the corrected direction, its
        targets kept (a loop of two, so the direction compiles once; ``dz``, ``dw`` are derived after it)."""
        r_yz, r_vw, _, _ = carry
        d_y, d_lam = direction(r_yz, r_vw)

        def corrector_targets(_):
            d_z, d_w = _dual_steps(prog, point, d_y, r_yz, r_vw)
            alpha_p, alpha_d = _step_lengths(prog, point, d_y, d_z, d_w)
            y_a = _tm(lambda y, d: y + alpha_p * d, y, d_y)
            z_a = _tm(lambda z, d: z + alpha_d * d, z, d_z)
            w_a = _tm(lambda w, d: w + alpha_d * d, w, d_w)
            mu_affine = _mu(prog, y_a, z_a, w_a, _gap_slack(prog, y_a))
            sigma = jnp.where(mu > 0, jnp.minimum(1.0, (mu_affine / jnp.where(mu > 0, mu, 1.0)) ** 3), 0.0)
            r_yz_c = _where(prog.live, _tm(lambda y, z, dy, dz: sigma * mu - y * z - dy * dz, y, z, d_y, d_z), 0.0)
            r_vw_c = _where(prog.bounded, _tm(lambda v, w, dy, dw: sigma * mu - v * w + dy * dw, v, w, d_y, d_w), 0.0)
            return r_yz_c, r_vw_c

        r_yz, r_vw = jax.lax.cond(k == 0, corrector_targets, lambda _: (r_yz, r_vw), None)
        return r_yz, r_vw, d_y, d_lam

    zeros = (_tm(jnp.zeros_like, y), _tm(jnp.zeros_like, lam))
    r_yz, r_vw, d_y, d_lam = jax.lax.fori_loop(0, 2, predict_correct, (r_yz, r_vw, *zeros))
    d_z, d_w = _dual_steps(prog, point, d_y, r_yz, r_vw)
    alpha_p, alpha_d = _step_lengths(prog, point, d_y, d_z, d_w)
    if cautious:
        alpha = _centred_step(prog, CAUTIOUS_STEP_FRACTION * jnp.minimum(alpha_p, alpha_d), point, d_y, d_z, d_w)
        alpha_p = alpha_d = alpha
    else:
        alpha_p, alpha_d = STEP_FRACTION * alpha_p, STEP_FRACTION * alpha_d
    new = _stepped(prog, state, alpha_p, alpha_d, d_y, d_lam, d_z, d_w)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves(new)]))
    return new, values, finite


def _stepped(prog, state, alpha_p, alpha_d, d_y, d_lam, d_z, d_w) -> State:
    """The iterate after the steps, kept strictly inside its bounds as the host ``ipm`` keeps it."""
    y, z, w, lam = state
    y = _tm(lambda y, d: jnp.maximum(y + alpha_p * d, 1e-300), y, d_y)
    y = _where(prog.bounded, _tm(lambda y, u: jnp.minimum(y, u * (1 - 1e-16) - 1e-300), y, prog.upper), y)
    lam = _tm(lambda l, d: l + alpha_d * d, lam, d_lam)
    z = _tm(lambda z, d: jnp.maximum(z + alpha_d * d, 1e-300), z, d_z)
    w = _where(prog.bounded, _tm(lambda w, d: jnp.maximum(w + alpha_d * d, 1e-300), w, d_w), 0.0)
    return State(y, z, w, lam)


class Method(NamedTuple):
    """The compiled parts of an interior point that the host loop (:func:`solve_program`) drives:
    ``start(prog, sizes, regularisation) -> state``, ``iterate(prog, sizes, state, regularisation, tol, cautious)
    -> (new state, measures(state), finite)`` and ``measures(prog, sizes, state)`` (this module's, for the LP;
    :mod:`.rcs_cones`' for second-order cones)."""

    start: object
    iterate: object
    measures: object
    retries: tuple = (1.0, 1e3, 1e6)  # the regularisation's multiples tried where a step is not finite


def _one_pass(prog, sizes, state, regularisation, tol, max_iterations, cautious, method) -> StandardFormSolution:
    """One pass from ``state`` with the host ``ipm``'s termination and stall tests (host loop over
    ``method.iterate``, each iterate judged by the measures of the call that steps from it; no earlier iterate is
    held)."""
    status, message = RESULTS.iteration_limit, f"no convergence to {tol:g} in {max_iterations} iterations"
    history, iteration = [], 0
    for iteration in range(max_iterations + 1):
        if iteration < max_iterations:
            values, stepped = _regularised_step(prog, sizes, state, regularisation, tol, cautious, method)
        else:
            values, stepped = np.asarray(method.measures(prog, sizes, state)), None
        primal_residual, dual_residual, gap, mu = (float(v) for v in values)
        if not all(np.isfinite((primal_residual, dual_residual, gap))):
            status, message = RESULTS.numerical_error, f"non-finite iterate at iteration {iteration}"
            break
        worst = max(primal_residual, dual_residual, gap)
        if worst <= tol:
            status, message = RESULTS.optimal, ""
            break
        history.append((worst, mu))
        if stalled(history, tol):
            status, message = RESULTS.numerical_error, stall_message(iteration, primal_residual, dual_residual, gap)
            break
        if iteration == max_iterations:
            break
        if stepped is None:
            status, message = RESULTS.numerical_error, f"singular normal matrix at iteration {iteration}"
            break
        state = stepped
    return StandardFormSolution(state.y, state.lam, status, iteration, primal_residual, dual_residual, gap, message)


def _regularised_step(prog, sizes, state, regularisation, tol, cautious, method):
    """``(measures(state), new state)`` by ``method.iterate`` with the regularisation, then 1e3 and 1e6 times it where
    the step is not finite (the host ``ipm``'s retries of a failed factorisation); the new state is ``None`` when
    all three fail."""
    for reg in (factor * regularisation for factor in method.retries):
        new, values, finite = method.iterate(prog, sizes, state, reg, tol, cautious)
        if bool(finite):
            return np.asarray(values), new
    return np.asarray(values), None


def solve_program(prog: Program, sizes, *, tol, acceptable_tol, max_iterations, regularisation, method=None):
    """Both passes of the predictor-corrector on ``prog`` (statuses and messages of
    :func:`~dualoutlier_jax.solvers.ipm.solve_standard_form`); ``y`` is :class:`Rows`, ``multipliers``
    ``(X, T, theta)``. ``method``: the compiled parts (:class:`Method`; default :data:`LP`, this module's)."""
    method = LP if method is None else method

    def run_pass(cautious, iterations):  # each pass derives the start again rather than hold it through the first
        state = method.start(prog, sizes, regularisation)
        return _one_pass(prog, sizes, state, regularisation, tol, iterations, cautious, method)

    return combine_passes(
        run_pass,
        tol=tol,
        acceptable_tol=acceptable_tol,
        max_iterations=max_iterations,
    )


LP = Method(start, iterate, measures)
