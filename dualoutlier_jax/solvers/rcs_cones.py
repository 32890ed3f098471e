"""Mehrotra predictor-corrector in JAX for known-rotation SOCPs (``norm == "l2"``), on the reduced camera system
(:mod:`.schur`), with the Nesterov-Todd scaling of each observation's cone (:mod:`.cones`).

The program is the dual standard form of :mod:`.rcs_ipm` with a cone per observation:

    min_y c^T y   s.t.   A y = b,   y in K,   y_h <= u on the bounded rows,

``y = Rows(obs (L + 3, N), extra (E,))``: each observation's ``L`` linear rows (its depth rows, ``y_r >= 0``) and
then its cone ``(z_i, w_i)`` (``||w_i|| <= z_i``), and for ``"feasibility"`` the bound's multiplier ``y_0 >= 0``.
``A y = G^T y`` for ``"l1"`` and ``(G^T y, sum of the heads + y_0)`` for ``"feasibility"``, the heads being the
linear rows and each cone's first entry. The cone's rows ``(delta (c_i x + d_i), A_i x + b_i) =
h_i - G_i x`` give ``G_i = -(delta c_i, A_i)`` and costs ``h_i = (delta d_i, b_i)`` (the paper's duals ``z_i, w_i``
are ``y``'s cone entries); Algorithm 2's bound ``u`` is the measurement's weight on its linear rows and cone head.

The Newton step is the LP's with the cone's 3x3 block in place of a diagonal weight: ``Theta = (W^-2 + (w / v)
e e^T + delta I)^-1`` (``W`` the Nesterov-Todd scaling of ``(y_i, z_i)``, ``w / v`` the head bound's term, ``delta``
the cap :data:`~.cone_newton.CONE_REG`). The normal matrix ``G^T Theta G`` is handed to :func:`~.schur.factor` as
the rows ``L_i^T G_i`` with weight 1, for ``Theta = L L^T``, ``L = R M`` (``R = (W^-2 + delta I)^-1/2`` in closed
form, :func:`~.cones.regularised_root`; ``M = I - kappa q q^T``, ``q = R e``, ``kappa = beta / (sqrt(1 + beta
|q|^2) (sqrt(1 + beta |q|^2) + 1))``, ``beta = w / v``): no factorisation of ``Theta``. The feasibility program's
extra column is ``G^T Theta a`` (``a`` the heads' indicator), handed to :func:`~.schur.bordered` as the rows' values
``L^T a``. Each direction is then refined against the Newton equations as written (uncapped, ``W`` and ``W^-1``
applied directly, :func:`_refined_direction`); the cones' dual step comes from the dual equation and the head
bound's from a closed form (:func:`_dual_steps`).

Rows of inactive or padded observations are frozen (``y = z = e``, no step, out of every sum), as in :mod:`.rcs_ipm`,
whose host loop, termination and stall tests and two passes (:func:`~.rcs_ipm.solve_program`) drive this module's
:data:`METHOD`; the measures (relative primal and dual residuals and gap, ``mu``) are that module's, ``mu`` the
complementarity ``y^T z`` summed over the cones (degree 1 each), the linear rows and the bounds, over their count.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from . import cones
from .cone_newton import (
    ConeSizes,
    Weights,
    _head_rows,
    _joined,
    _parts,
    _theta,
    _weights,
    apply_A,
    apply_AT,
    normal_solver,
)
from .rcs_ipm import Method, Program, Rows, State, _b, _b_scale, _norm, _sum, _where
from .standard_form import (
    CAUTIOUS_NEIGHBOURHOOD,
    CAUTIOUS_STEP_FRACTION,
    START_MARGIN,
    STEP_FRACTION,
    refinement_floor,
)

_tm = jax.tree_util.tree_map


def _gap_slack(prog: Program, y: Rows) -> Rows:
    """``v = u - y`` on the bounded rows, 1 elsewhere."""
    return _where(prog.bounded, _tm(jnp.subtract, prog.upper, y), 1.0)


def _frozen_identity(prog: Program, sizes: ConeSizes, v: Rows) -> Rows:
    """``v`` with every frozen linear row 1 and every frozen cone ``e``."""
    one = Rows(jnp.broadcast_to(_head_rows(sizes, v.obs.dtype), v.obs.shape), jnp.ones_like(v.extra))
    return _where(prog.live, v, one)


@functools.partial(jax.jit, static_argnames=("sizes",))
def start(prog: Program, sizes: ConeSizes, regularisation) -> State:
    """:func:`~.rcs_ipm.start` with cones: the heads of ``y`` in the middle of their box (``1 / #heads`` when
    unbounded), the cones on their axis; the least-squares multipliers; ``z`` the fit ``c - A^T lambda`` with its
    cone heads raised into the cone by ``t = max(0, ||fit tail|| - fit head)`` plus the margin, ``w`` that raise
    (the linear rows as the LP's)."""
    L, dtype = sizes.linear, prog.coef.dtype
    heads = _head_rows(sizes, dtype)
    count = jnp.sum(prog.live.obs * heads) + sizes.extra
    spread = 1.0 / jnp.maximum(count, 1.0)
    y_obs = heads * jnp.where(prog.bounded.obs, 0.5 * prog.upper.obs, spread)
    y = _frozen_identity(prog, sizes, Rows(y_obs, jnp.full_like(prog.upper.extra, spread)))
    ones = Rows(jnp.where(prog.live.obs, 1.0, 0.0).astype(dtype), jnp.ones_like(prog.upper.extra))
    identity = cones.Scaling(cones.identity_like(y.obs[L:]), jnp.ones_like(y.obs[L]))
    unit = Weights(ones, identity, cones.regularised_root(identity, 0.0), jnp.zeros_like(y.obs[L]),
                   cones.identity_like(y.obs[L:]), prog.live.obs[L])  # fmt: skip
    lam = normal_solver(prog, sizes, unit, regularisation)(apply_A(prog, sizes, prog.c))
    fit = _where(prog.live, _tm(jnp.subtract, prog.c, apply_AT(prog, sizes, lam)), 0.0)
    margin = START_MARGIN * jnp.maximum(_sum(_tm(jnp.abs, fit)) / count, 1e-12 * prog.cost_scale)
    f_lin, f_cone = _parts(fit.obs, L)
    raise_ = jnp.maximum(jnp.sqrt(f_cone[1] ** 2 + f_cone[2] ** 2) - f_cone[0], 0.0) + margin
    z_cone = f_cone.at[0].add(raise_)
    z = Rows(_joined(jnp.maximum(f_lin, 0.0) + margin, z_cone), jnp.maximum(fit.extra, 0.0) + margin)
    w_lin = jnp.maximum(-f_lin, 0.0) + margin
    w_cone = jnp.zeros_like(f_cone).at[0].set(raise_)
    w = _where(prog.bounded, Rows(_joined(w_lin, w_cone), jnp.zeros_like(fit.extra)), 0.0)
    return State(y, _frozen_identity(prog, sizes, z), w, lam)


def _residuals(prog: Program, sizes: ConeSizes, state: State) -> tuple:
    """``(b - A y, c - A^T lambda - z + w)``, the latter 0 on the frozen rows."""
    y, z, w, lam = state
    r_p = _tm(jnp.subtract, _b(sizes, prog.coef.dtype), apply_A(prog, sizes, y))
    r_d = _where(prog.live, _tm(lambda c, a, z, w: c - a - z + w, prog.c, apply_AT(prog, sizes, lam), z, w), 0.0)
    return r_p, r_d


def _mu(prog: Program, sizes: ConeSizes, y: Rows, z: Rows, w: Rows, v: Rows) -> jax.Array:
    """The complementarity ``y^T z + v^T w`` over the live rows (a cone's ``y^T z`` its whole product), over
    ``count``."""
    products = _sum(_where(prog.live, _tm(jnp.multiply, y, z), 0.0))
    return (products + _sum(_where(prog.bounded, _tm(jnp.multiply, v, w), 0.0))) / prog.count


@functools.partial(jax.jit, static_argnames=("sizes",))
def measures(prog: Program, sizes: ConeSizes, state: State) -> jax.Array:
    """``(primal residual, dual residual, gap, mu)`` as :func:`~.rcs_ipm.measures`."""
    r_p, r_d = _residuals(prog, sizes, state)
    return _measures(prog, sizes, state, r_p, r_d)


def _measures(prog: Program, sizes: ConeSizes, state: State, r_p, r_d) -> jax.Array:
    y, z, w, lam = state
    primal = _sum(_where(prog.live, _tm(jnp.multiply, prog.c, y), 0.0))
    dual = jnp.sum(lam[2]) - _sum(_where(prog.bounded, _tm(jnp.multiply, prog.upper, w), 0.0))
    gap = jnp.abs(primal - dual) / (1.0 + jnp.abs(primal))
    mu = _mu(prog, sizes, y, z, w, _gap_slack(prog, y))
    return jnp.stack([_norm(r_p) / _b_scale(sizes), _norm(r_d) / prog.cost_norm, gap, mu])


def _scaled_point(wt: Weights, sizes: ConeSizes, point) -> jax.Array:
    """``lambda = W z`` per cone."""
    return cones.times_W(wt.scale, _parts(point[1].obs, sizes.linear)[1])


def _direction(prog, sizes, solve_normal, wt, r_p, r_d, floor, point, r_yz, r_vw):
    """``(dy, dlambda, A^T dlambda)`` for the complementarity targets ``r_yz`` (linear rows: of ``y z``; cones: of
    ``W dz + W^-1 dy``, :func:`_targets`) and ``r_vw``; the LP's normal equations with ``Theta`` for ``D``."""
    y, z, w, v = point
    L = sizes.linear
    rho = _tm(lambda rd, ryz, y, rvw, v, bd: rd - ryz / y + jnp.where(bd, rvw / v, 0.0), r_d, r_yz, y, r_vw, v,
              prog.bounded)  # fmt: skip
    theta_rho = _theta(wt, sizes, rho._replace(obs=_joined(rho.obs[:L], _cone_rho(wt, sizes, r_d, r_yz))))
    # The head bound's part of rho, e r_vw / v, through Theta without forming it: Theta e = R q / (1 + beta |q|^2).
    bound = jnp.where(prog.bounded.obs[L], r_vw.obs[L] / (v.obs[L] + w.obs[L] * cones.dot(wt.q, wt.q)), 0.0)
    bound = jnp.where(wt.live, cones.times_root(wt.root, wt.q) * bound, 0.0)
    theta_rho = theta_rho._replace(obs=theta_rho.obs.at[L:].add(bound))  # held: Theta (A^T dlambda - rho) would
    # round rho's large entries again
    rhs = _tm(jnp.add, r_p, apply_A(prog, sizes, theta_rho))
    d_lam = solve_normal(rhs, floor)
    a = apply_AT(prog, sizes, d_lam)  # returned: the dual steps need it too
    d_y = _tm(jnp.subtract, _theta(wt, sizes, a), theta_rho)
    return _where(prog.live, d_y, 0.0), d_lam, a


def _cone_rho(wt, sizes, r_d, r_yz) -> jax.Array:
    """``r_d - W^-1 (target)`` on the cones: their part of ``rho`` but for the head bound's."""
    L = sizes.linear
    return r_d.obs[L:] - cones.times_W_inverse(wt.scale, r_yz.obs[L:])


def _dual_steps(prog, sizes, wt, r_d, a, point, d_y, r_yz, r_vw):
    """``(dz, dw)`` of the direction ``(dy, dlambda)`` (``a = A^T dlambda``, from :func:`_direction`): bounds
    ``dw = (r_vw + w dy) / v``; linear rows ``(r_yz - z dy) / y``; cones from the dual equation, ``dz = r_d - a +
    e dw`` (equal to ``W^-1 (lambda \\ r_yz) - W^-2 dy`` in exact arithmetic, and keeping the dual residual's linear
    decrease where the cones' scaling has lost digits near their boundary)."""
    y, z, w, v = point
    L = sizes.linear
    d_w = _where(prog.bounded, _tm(lambda rvw, w, dy, v: (rvw + w * dy) / v, r_vw, w, d_y, v), 0.0)
    # The cones' head bound: dw = (r_vw + w e^T R^2 g) / (v + w |q|^2), g = A^T dlambda - (r_d - W^-1 target), from
    # R^-2 dy + e dw = g and v dw - w dy_0 = r_vw: (r_vw + w dy_0) / v would multiply dy_0's rounding by w / v.
    g = a.obs[L:] - _cone_rho(wt, sizes, r_d, r_yz)
    q = cones.times_W(wt.scale, cones.identity_like(g))  # the exact scaling's, not the capped one of Theta
    head = r_vw.obs[L] + w.obs[L] * cones.dot(q, cones.times_W(wt.scale, g))
    head = head / (v.obs[L] + w.obs[L] * cones.dot(q, q))
    d_w = d_w._replace(obs=d_w.obs.at[L].set(jnp.where(prog.bounded.obs[L], head, 0.0)))
    d_z = _tm(lambda ryz, z, dy, y: (ryz - z * dy) / y, r_yz, z, d_y, y)
    equation = _tm(lambda rd, a, dw: rd - a + dw, r_d, a, d_w)
    d_z = d_z._replace(obs=_joined(d_z.obs[:L], equation.obs[L:]))
    return _where(prog.live, d_z, 0.0), d_w


def _linearised_residuals(prog, sizes, wt, point, rhs, step):
    """What the step ``(dy, dlambda, dz, dw)`` leaves of the Newton equations' right-hand sides ``rhs = (r_p, r_d,
    r_yz, r_vw)``, each equation applied as it is written (``A``, ``A^T``, ``W``, ``W^-1``; not through ``Theta``)."""
    y, z, w, v = point
    L = sizes.linear
    r_p, r_d, r_yz, r_vw = rhs
    d_y, d_lam, d_z, d_w = step
    e_p = _tm(jnp.subtract, r_p, apply_A(prog, sizes, d_y))
    e_d = _where(prog.live, _tm(lambda r, a, dz, dw: r - a - dz + dw, r_d, apply_AT(prog, sizes, d_lam), d_z, d_w), 0.0)
    e_yz = _tm(lambda r, z, dy, y, dz: r - z * dy - y * dz, r_yz, z, d_y, y, d_z)
    scaled = cones.times_W(wt.scale, d_z.obs[L:]) + cones.times_W_inverse(wt.scale, d_y.obs[L:])
    e_yz = _where(prog.live, e_yz._replace(obs=_joined(e_yz.obs[:L], r_yz.obs[L:] - scaled)), 0.0)
    e_vw = _where(prog.bounded, _tm(lambda r, v, dw, w, dy: r - v * dw + w * dy, r_vw, v, d_w, w, d_y), 0.0)
    return e_p, e_d, e_yz, e_vw


# Refinement steps of the whole Newton system per direction (the normal equations' own refinement aside): near the
# cones' boundary Theta is formed from a scaling whose condition reaches 1e12, and the direction it gives satisfies
# the complementarity equations to only a few digits; each step solves for what the direction leaves of them.
NEWTON_REFINE_STEPS = 2  # at most; fewer once the residual is NEWTON_REFINE_TOL of the right-hand side's norm
NEWTON_REFINE_TOL = 1e-6
NEIGHBOURHOOD = 1e-3


def _refined_direction(prog, sizes, solve_normal, wt, r_p, r_d, floor, point, r_yz, r_vw):
    """``(dy, dlambda, dz, dw)`` of :func:`_direction` and :func:`_dual_steps`, refined against
    :func:`_linearised_residuals` (at most ``NEWTON_REFINE_STEPS`` times, while a correction lowers the residual's
    norm and it is above ``NEWTON_REFINE_TOL`` of the right-hand side's)."""

    def once(rhs):
        d_y, d_lam, a = _direction(prog, sizes, solve_normal, wt, rhs[0], rhs[1], floor, point, rhs[2], rhs[3])
        d_z, d_w = _dual_steps(prog, sizes, wt, rhs[1], a, point, d_y, rhs[2], rhs[3])
        return d_y, d_lam, d_z, d_w

    rhs = (r_p, r_d, r_yz, r_vw)
    first = once(rhs)
    residual = lambda step: _linearised_residuals(prog, sizes, wt, point, rhs, step)  # noqa: E731

    target = NEWTON_REFINE_TOL * _norm(rhs)

    def more(carry):
        _, _, size, steps, improved = carry
        return (steps < NEWTON_REFINE_STEPS) & improved & (size > target)

    def refine(carry):
        step, left, size, steps, _ = carry
        trial = _tm(jnp.add, step, once(left))
        trial_left = residual(trial)
        trial_size = _norm(trial_left)
        better = trial_size < size  # a correction that does not lower the residual (rounding, or NaN) is not taken
        keep = lambda new, old: _tm(lambda n, o: jnp.where(better, n, o), new, old)  # noqa: E731
        return keep(trial, step), keep(trial_left, left), jnp.where(better, trial_size, size), steps + 1, better

    left = residual(first)
    carry = (first, left, _norm(left), 0, jnp.asarray(True))
    return jax.lax.while_loop(more, refine, carry)[0]


def _max_step(prog, sizes, value: Rows, direction: Rows) -> jax.Array:
    """Largest ``alpha <= 1`` keeping ``value + alpha direction`` in ``K`` on the live rows."""
    L = sizes.linear
    ratio = lambda x, d: jnp.where(d < 0, x / jnp.where(d < 0, -d, 1.0), jnp.inf)  # noqa: E731
    linear = jnp.where(prog.live.obs[:L], ratio(value.obs[:L], direction.obs[:L]), jnp.inf)
    cone = jnp.where(prog.live.obs[L], cones.max_step(value.obs[L:], direction.obs[L:]), jnp.inf)
    extra = jnp.where(prog.live.extra, ratio(value.extra, direction.extra), jnp.inf)
    lows = [jnp.min(part, initial=jnp.inf) for part in (linear, cone, extra)]
    return jnp.minimum(1.0, jnp.min(jnp.stack(lows)))


def _bound_step(prog, value: Rows, direction: Rows) -> jax.Array:
    """Largest ``alpha <= 1`` keeping ``value + alpha direction >= 0`` on the bounded rows."""
    ratios = _tm(lambda m, x, d: jnp.where(m & (d < 0), x / jnp.where(d < 0, -d, 1.0), jnp.inf), prog.bounded, value,
                 direction)  # fmt: skip
    return jnp.minimum(1.0, jnp.min(jnp.stack([jnp.min(r, initial=jnp.inf) for r in ratios])))


def _step_lengths(prog, sizes, point, d_y, d_z, d_w):
    """The longest primal and dual steps that keep ``y, z`` in ``K`` and ``u - y, w`` nonnegative."""
    y, z, w, v = point
    alpha_p = jnp.minimum(_max_step(prog, sizes, y, d_y), _bound_step(prog, v, _tm(jnp.negative, d_y)))
    alpha_d = jnp.minimum(_max_step(prog, sizes, z, d_z), _bound_step(prog, w, d_w))
    return alpha_p, alpha_d


def _centrality(prog, sizes, y, z, w, v) -> jax.Array:
    """The smallest complementarity product over the live rows (a cone's ``sqrt(det y det z)``, which is ``mu`` on
    the central path) and the bounds, over their mean ``mu``."""
    L = sizes.linear
    lows = [
        jnp.where(prog.live.obs[:L], y.obs[:L] * z.obs[:L], jnp.inf),
        jnp.where(prog.live.obs[L], jnp.sqrt(jnp.maximum(cones.det(y.obs[L:]) * cones.det(z.obs[L:]), 0.0)), jnp.inf),
        jnp.where(prog.live.extra, y.extra * z.extra, jnp.inf),
        *_where(prog.bounded, _tm(jnp.multiply, v, w), jnp.inf),
    ]
    low = jnp.min(jnp.stack([jnp.min(part, initial=jnp.inf) for part in lows]))
    return low / _mu(prog, sizes, y, z, w, v)


def _centred_step(prog, sizes, alpha, point, d_y, d_z, d_w, neighbourhood=CAUTIOUS_NEIGHBOURHOOD):
    """The longest step ``<= alpha`` (shrunk by 0.8 at a time, 40 times at most) after which every product is
    ``>= CAUTIOUS_NEIGHBOURHOOD`` times their mean (:func:`~.rcs_ipm._centred_step` with cones)."""
    y, z, w, v = point

    def inside(a):
        moved = lambda x, d, s=1.0: _tm(lambda x, d: x + s * a * d, x, d)  # noqa: E731
        return _centrality(prog, sizes, moved(y, d_y), moved(z, d_z), moved(w, d_w), moved(v, d_y, -1.0)) >= (
            neighbourhood
        )

    alpha, _ = jax.lax.while_loop(lambda c: (c[1] < 40) & ~inside(c[0]), lambda c: (c[0] * 0.8, c[1] + 1), (alpha, 0))
    return alpha


def _targets(prog, sizes, wt, point, sigma_mu, d_y=None, d_z=None, d_w=None):
    """The complementarity targets ``(r_yz, r_vw)``: ``sigma mu - y z - dy dz`` on the linear rows, ``sigma mu - v w
    + dy dw`` on the bounds, and on the cones the scaled target ``lambda \\ (sigma mu e - lambda o lambda - (W^-1
    dy) o (W dz)) = sigma mu lambda^-1 - lambda - lambda \\ ((W^-1 dy) o (W dz))``, with ``lambda^-1 = J lambda /
    det lambda`` and ``det lambda = sqrt(det y det z)`` (dividing ``lambda o lambda`` by ``lambda`` instead would lose
    ``|lambda|^2 / det lambda`` in digits near the cone's boundary). The affine direction's when ``d_y`` is None (no
    centring, no second-order term)."""
    y, z, w, v = point
    L = sizes.linear
    lam_c = _scaled_point(wt, sizes, point)
    det_lam = jnp.sqrt(cones.det(y.obs[L:]) * cones.det(z.obs[L:]))
    inverse = jnp.stack([lam_c[0], -lam_c[1], -lam_c[2]]) / det_lam
    r_yz = _tm(lambda y, z: sigma_mu - y * z, y, z)
    r_cone = sigma_mu * inverse - lam_c
    r_vw = _tm(lambda v, w: sigma_mu - v * w, v, w)
    if d_y is not None:
        r_yz = _tm(lambda r, dy, dz: r - dy * dz, r_yz, d_y, d_z)
        scaled = cones.product(cones.times_W_inverse(wt.scale, d_y.obs[L:]), cones.times_W(wt.scale, d_z.obs[L:]))
        r_cone = r_cone - cones.divide(lam_c, scaled)
        r_vw = _tm(lambda r, dy, dw: r + dy * dw, r_vw, d_y, d_w)
    r_yz = r_yz._replace(obs=_joined(r_yz.obs[:L], r_cone))
    return _where(prog.live, r_yz, 0.0), _where(prog.bounded, r_vw, 0.0)


@functools.partial(jax.jit, static_argnames=("sizes", "cautious"))
def iterate(prog: Program, sizes: ConeSizes, state: State, regularisation, tol, cautious: bool):
    """One predictor-corrector iteration from ``state`` (the contract of :func:`~.rcs_ipm.iterate`): the affine
    direction, Mehrotra's centring ``sigma = (mu_affine / mu)^3`` and second-order correction, each refined
    (:func:`_refined_direction`) with one factorisation of ``A Theta A^T``; the first pass's step is shortened until
    every product is ``>= NEIGHBOURHOOD`` times their mean; returns ``(new state, measures(state), finite)``."""
    y, z, w, lam = state
    v = _gap_slack(prog, y)
    point = (y, z, w, v)
    r_p, r_d = _residuals(prog, sizes, state)
    values = _measures(prog, sizes, state, r_p, r_d)
    mu = values[3]
    wt = _weights(prog, sizes, point)
    solve_normal = normal_solver(prog, sizes, wt, regularisation)
    floor = refinement_floor(values[0], _b_scale(sizes), tol)
    direction = functools.partial(_refined_direction, prog, sizes, solve_normal, wt, r_p, r_d, floor, point)
    r_yz, r_vw = _targets(prog, sizes, wt, point, 0.0)

    def predict_correct(k, carry):
        """Pass 0: the affine direction and from it the corrector's targets; pass 1: the corrected direction (a
        loop of two, so the direction compiles once)."""
        r_yz, r_vw = carry[:2]
        d_y, d_lam, d_z, d_w = direction(r_yz, r_vw)

        def corrector_targets(_):
            alpha_p, alpha_d = _step_lengths(prog, sizes, point, d_y, d_z, d_w)
            moved = lambda x, d, a: _tm(lambda x, d: x + a * d, x, d)  # noqa: E731
            y_a = moved(y, d_y, alpha_p)
            mu_affine = _mu(prog, sizes, y_a, moved(z, d_z, alpha_d), moved(w, d_w, alpha_d), _gap_slack(prog, y_a))
            sigma = jnp.where(mu > 0, jnp.minimum(1.0, (mu_affine / jnp.where(mu > 0, mu, 1.0)) ** 3), 0.0)
            return _targets(prog, sizes, wt, point, sigma * mu, d_y, d_z, d_w)

        r_yz, r_vw = jax.lax.cond(k == 0, corrector_targets, lambda _: (r_yz, r_vw), None)
        return r_yz, r_vw, d_y, d_lam, d_z, d_w

    zeros = (_tm(jnp.zeros_like, y), _tm(jnp.zeros_like, lam), _tm(jnp.zeros_like, y), _tm(jnp.zeros_like, y))
    r_yz, r_vw, d_y, d_lam, d_z, d_w = jax.lax.fori_loop(0, 2, predict_correct, (r_yz, r_vw, *zeros))
    alpha_p, alpha_d = _step_lengths(prog, sizes, point, d_y, d_z, d_w)
    if cautious:
        alpha = CAUTIOUS_STEP_FRACTION * jnp.minimum(alpha_p, alpha_d)
        alpha_p = alpha_d = _centred_step(prog, sizes, alpha, point, d_y, d_z, d_w)
    else:
        alpha_p, alpha_d = STEP_FRACTION * alpha_p, STEP_FRACTION * alpha_d
        scaled = lambda a, d: _tm(lambda leaf: a * leaf, d)  # noqa: E731
        steps = (scaled(alpha_p, d_y), scaled(alpha_d, d_z), scaled(alpha_d, d_w))
        shrink = _centred_step(prog, sizes, 1.0, point, *steps, NEIGHBOURHOOD)
        alpha_p, alpha_d = shrink * alpha_p, shrink * alpha_d
    new = _stepped(prog, sizes, state, alpha_p, alpha_d, d_y, d_lam, d_z, d_w)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves(new)]))
    return new, values, finite


def _inside(x: Rows, sizes: ConeSizes) -> Rows:
    """``x`` with its linear rows at least ``1e-300`` and each cone's tail shrunk, where rounding put it at or past
    the head, to ``1 - 1e-15`` of it (the head at least ``1e-300``)."""
    L = sizes.linear
    cone = x.obs[L:]
    head = jnp.maximum(cone[0], 1e-300)
    tail = jnp.sqrt(cone[1] ** 2 + cone[2] ** 2)
    shrink = jnp.minimum(1.0, head * (1.0 - 1e-15) / jnp.where(tail > 0, tail, 1.0))
    cone = jnp.stack([head, cone[1] * shrink, cone[2] * shrink])
    return Rows(_joined(jnp.maximum(x.obs[:L], 1e-300), cone), jnp.maximum(x.extra, 1e-300))


def _stepped(prog, sizes, state, alpha_p, alpha_d, d_y, d_lam, d_z, d_w) -> State:
    """The iterate after the steps, kept strictly below the bounds and inside ``K``."""
    y, z, w, lam = state
    y = _tm(lambda y, d: y + alpha_p * d, y, d_y)
    y = _inside(
        _where(prog.bounded, _tm(lambda y, u: jnp.minimum(y, u * (1 - 1e-16) - 1e-300), y, prog.upper), y), sizes
    )
    lam = _tm(lambda l, d: l + alpha_d * d, lam, d_lam)
    z = _inside(_tm(lambda z, d: z + alpha_d * d, z, d_z), sizes)
    w = _where(prog.bounded, _tm(lambda w, d: jnp.maximum(w + alpha_d * d, 1e-300), w, d_w), 0.0)
    return State(y, z, w, lam)


# Where the capped Theta still leaves the camera system indefinite in rounding (seen near the optimum with cones on
# their boundary: relative regularisation up to 1e-6 needed), the factorisation is tried up to 1e12 times the
# regularisation; the whole-system refinement (NEWTON_REFINE_STEPS) then solves against the unregularised equations.
METHOD = Method(start, iterate, measures, retries=(1.0, 1e3, 1e6, 1e9, 1e12))
