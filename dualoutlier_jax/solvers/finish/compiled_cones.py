"""Compiled exact finish of the L1 SOCP (JAX; one problem, ``vmap`` or ``lax.map`` over a batch).

The program is Algorithm 2's SOCP on the cones of a dense Euclidean problem without depth rows::

    min_x f(x) = sum_i u_i max(0, h_i(x)),   h_i(x) = ||A_i x + b_i|| - delta (c_i^T x + d_i)

(``u_i`` the measurement weight, ``0`` where inactive). This is the method of
:func:`~dualoutlier_jax.solvers.finish.host_cones.finish_socp_l1` written with fixed shapes, so that it compiles and
vectorises; the host method stays the fallback wherever this one gives up.

Classes: the cones are violated ``V`` (dual ``z_i = u_i``), boundary ``B`` (``h_i = 0``, ``z_i`` free) or satisfied
(``z_i = 0``). With the classes fixed, Newton's method solves the optimality conditions

    sum_V u_i grad h_i(x) + sum_B z_i grad h_i(x) = 0,    h_i(x) = 0  (i in B)

in ``(x, z_B)`` by Newton steps on the ``(n + P)``-square KKT system (``P = 2 n`` boundary slots, unused ones
carrying identity rows): an LU solve where its pivots say the system is well conditioned, the least-squares step
otherwise (more boundary cones than unknowns make it singular); each step is halved while the boundary residual
after it exceeds the whole KKT residual before it (as in the host method). ``B`` starts as the ``n`` cones closest
to their boundary, those whose approximate dual ``z0`` is strictly inside ``(0, u_i)`` first. After each Newton run
every cone is scored and the worst offender (a boundary multiplier outside ``[0, u_i]``, or a residual of the wrong
sign for its class) is reclassified, one per round.
Once no cone offends, Newton runs once more to full precision (the strict stop of
:func:`~dualoutlier_jax.solvers.finish.checks.newton_converged`).

Where no cone offends after the strict run but more than ``n`` cones are on the boundary and the check below fails
(they over-determine ``x``, and Newton's least-squares point leaves a gap), a Caratheodory step on the multipliers
moves one of them to ``0`` or ``u_i`` with stationarity kept, and the rounds go on.

Termination and verification: the answer is accepted (``ok``) only when a round ended with no offender after the
strict Newton run and, on all cones, ``0 <= z <= u``, the stationarity ``||sum_i z_i grad h_i||_inf <= 1e-10 s
(1 + sum z)`` (``s`` the largest coefficient) and the primal-dual gap ``|f(x) - sum_i z_i (uhat_i^T b_i - delta
d_i)| <= 1e-9 (1 + f)`` hold: the host method's certificate. It gives up (``ok = False``, with a
:class:`~dualoutlier_jax.status.FINISH` reason) when a cone's numerator vanishes or a Newton step is not finite,
when a cone should join ``B`` but every slot is taken, after ``max_rounds`` reclassifications, or when the final
check fails.

Its time and its agreement with the host method (values, removed sets, certificates) are measured in
``experiments/results/bench_socp/README.md``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ...problems.fractional import Problem
from ...status import FINISH
from ..selection import top_k
from ..sets import safe_norm
from .checks import CLASSIFY_TOL, CONE_STATIONARITY_TOL, gap_ok, newton_converged

LINE_SEARCH_HALVINGS = 20


class ConeFinish(NamedTuple):
    """Result of :func:`l1_socp_finish` (a leading batch axis under ``vmap``).

    ``x (n,)``; ``z (M,)`` the cone duals and ``w (M, k) = -z_i uhat_i`` (the certificate's sign convention);
    ``value`` the L1 objective at ``x``; ``rounds`` the reclassifications and ``steps`` the Newton steps; ``ok``
    whether the certificate of the module docstring holds (otherwise the other fields are not meaningful) and
    ``reason`` why not (a :class:`~dualoutlier_jax.status.FINISH` member).
    """

    x: jax.Array
    z: jax.Array
    w: jax.Array
    value: jax.Array
    rounds: jax.Array
    steps: jax.Array
    ok: jax.Array
    reason: FINISH


class _Classes(NamedTuple):
    """The cone classes: ``slot (P,)`` cone indices of the boundary slots, ``in_slot (P,)`` which slots are
    used, ``zb (P,)`` their multipliers, ``violated (M,)``."""

    slot: jax.Array
    in_slot: jax.Array
    zb: jax.Array
    violated: jax.Array


class _RoundState(NamedTuple):
    x: jax.Array
    classes: _Classes
    strict: jax.Array
    rounds: jax.Array
    steps: jax.Array
    done: jax.Array
    reason: FINISH


class _NewtonState(NamedTuple):
    x: jax.Array
    zb: jax.Array
    previous: jax.Array
    count: jax.Array
    stop: jax.Array
    failure: FINISH


def _in_boundary(classes: _Classes, M: int) -> jax.Array:
    """``(M,)``: which cones hold a boundary slot."""
    return jnp.zeros(M, bool).at[classes.slot].max(classes.in_slot)


def cone_heights(A, b, c, d, delta, x):
    """``(u, ||u||, h)`` of the cones at ``x``: ``u_i = A_i x + b_i``, ``h_i = ||u_i|| - delta (c_i^T x + d_i)``
    (the norm with a finite derivative at ``u_i = 0``; the one source of the cone heights of dense problems)."""
    u = jnp.einsum("mkn,n->mk", A, x) + b
    norm = safe_norm(u)
    return u, norm, norm - delta * (c @ x + d)


def _norm_hessian(A, uhat, grad_u, alpha):
    """``sum_i alpha_i A_i^T (I - uhat_i uhat_i^T) A_i`` ``(n, n)`` (``grad_u_i = A_i^T uhat_i``). For ``k = 2``
    the projector is ``v v^T`` with ``v = (-uhat_2, uhat_1)``, so each term is one outer product (measured 1.8x
    faster than the general form on a CPU)."""
    k = A.shape[1]
    if k == 2:
        normal = uhat[:, 0:1] * A[:, 1] - uhat[:, 1:2] * A[:, 0]
        return (normal * alpha[:, None]).T @ normal
    projected = A - uhat[:, :, None] * grad_u[:, None, :]
    return jnp.einsum("akn,akp->np", A * alpha[:, None, None], projected)


def _kkt_step(J, F):
    """``-J^{-1} F`` by LU where the pivots say ``J`` is well conditioned (``min |U_ii| > 1e-10 max |U_ii|``), else
    the least-squares step (``lstsq``, about 12x the cost on a CPU: more boundary cones than unknowns leave ``J``
    singular). Under ``vmap`` the ``cond`` becomes a select and both are computed for every member (so
    ``batch_mode="map"``, the CPU default, is the faster one there)."""
    lu, pivots = jax.scipy.linalg.lu_factor(J)
    diagonal = jnp.abs(jnp.diagonal(lu))
    step = jax.scipy.linalg.lu_solve((lu, pivots), -F)
    well = (jnp.min(diagonal) > 1e-10 * jnp.max(diagonal)) & jnp.all(jnp.isfinite(step))
    return jax.lax.cond(well, lambda: step, lambda: jnp.linalg.lstsq(J, -F)[0])


def _objective(A, b, c, d, delta, weights, linear, x):
    """``l^T x + sum_i u_i max(0, h_i(x))``: the program's objective."""
    return linear @ x + jnp.sum(weights * jnp.maximum(cone_heights(A, b, c, d, delta, x)[2], 0.0))


def _newton(A, b, c, d, delta, weights, linear, x, classes: _Classes, in_boundary, strict, newton_steps, merit=False):
    """Newton's method on the optimality conditions with the classes fixed (``in_boundary`` from
    :func:`_in_boundary`; ``linear`` the gradient of the objective's linear term). With ``merit`` the step in ``x``
    is also halved while it raises the program's objective (the multipliers take the full step). Returns ``(x, zb,
    steps, failure)``, ``failure`` a :class:`~dualoutlier_jax.status.FINISH` member (``none``, ``zero_numerator`` or
    ``non_finite_step``)."""
    n = A.shape[2]
    fixed = classes.violated & ~in_boundary
    used = fixed | in_boundary
    boundary_A, boundary_b = A[classes.slot], b[classes.slot]
    boundary_c, boundary_d = c[classes.slot], d[classes.slot]

    def boundary_heights(x):
        heights = cone_heights(boundary_A, boundary_b, boundary_c, boundary_d, delta, x)[2]
        return jnp.where(classes.in_slot, heights, 0.0)

    def body(s: _NewtonState) -> _NewtonState:
        u, norm, h = cone_heights(A, b, c, d, delta, s.x)
        zero = jnp.any(used & (norm <= 0))
        safe = jnp.where(used & (norm > 0), norm, 1.0)
        uhat = u / safe[:, None]
        mult = jnp.where(fixed, weights, 0.0).at[classes.slot].add(jnp.where(classes.in_slot, s.zb, 0.0))
        grad_u = jnp.einsum("mk,mkn->mn", uhat, A)
        H = _norm_hessian(A, uhat, grad_u, mult / safe)
        grads = grad_u - delta * c
        gB = jnp.where(classes.in_slot[:, None], grads[classes.slot], 0.0)
        F = jnp.concatenate([grads.T @ mult + linear, jnp.where(classes.in_slot, h[classes.slot], 0.0)])
        J = jnp.block([[H, gB.T], [gB, jnp.diag(jnp.where(classes.in_slot, 0.0, 1.0))]])
        step = _kkt_step(J, F)
        step = jnp.concatenate([step[:n], jnp.where(classes.in_slot, step[n:], 0.0)])
        size0 = jnp.maximum(jnp.linalg.norm(F), 1e-300)

        def halve(carry):
            step, count = carry
            return 0.5 * step, count + 1

        def keep_halving(carry):
            step, count = carry
            grows = jnp.linalg.norm(boundary_heights(s.x + step[:n])) > size0
            if merit:
                rises = _objective(A, b, c, d, delta, weights, linear, s.x + step[:n]) > f0 + 1e-13 * (
                    1.0 + jnp.abs(f0)
                )
                grows = grows | rises
            return (count < LINE_SEARCH_HALVINGS) & grows & (jnp.max(jnp.abs(step)) > 1e-15)

        f0 = _objective(A, b, c, d, delta, weights, linear, s.x) if merit else None
        full = step
        step = jax.lax.while_loop(keep_halving, halve, (step, 0))[0]
        if merit:
            step = jnp.concatenate([step[:n], full[n:]])
        x = s.x + step[:n]
        converged = newton_converged(step, x, s.previous, strict)
        failure = FINISH.where(jnp.all(jnp.isfinite(step)), FINISH.none, FINISH.non_finite_step)
        failure = FINISH.where(zero, FINISH.zero_numerator, failure)
        bad = failure != FINISH.none
        return _NewtonState(
            x=jnp.where(bad, s.x, x),
            zb=jnp.where(bad, s.zb, s.zb + step[n:]),
            previous=jnp.max(jnp.abs(step)),
            count=s.count + 1,
            stop=converged | bad,
            failure=failure,
        )

    zero = jnp.zeros((), jnp.int32)
    start = _NewtonState(x, classes.zb, jnp.asarray(jnp.inf, x.dtype), zero, jnp.asarray(False), FINISH.none)
    final = jax.lax.while_loop(lambda s: ~s.stop & (s.count < newton_steps), body, start)
    return final.x, final.zb, final.count, final.failure


def _initial_classes(A, b, c, d, delta, weights, x0, z0, P: int, first=None) -> _Classes:
    """``B``: the ``first`` (default ``n``; may be traced) cones closest to their boundary (relative ``|h_i|``), those
    with ``z0_i`` strictly inside ``(0, u_i)`` first; ``V``: the other cones with ``h_i > 0``."""
    M, _, n = A.shape
    _, norm, h = cone_heights(A, b, c, d, delta, x0)
    active = weights > 0
    inside = (z0 > 1e-3 * weights) & (z0 < (1.0 - 1e-3) * weights)
    closeness = jnp.abs(h) / (norm + delta * jnp.abs(c @ x0 + d) + 1e-300)
    key = jnp.where(active, jnp.where(inside, closeness, closeness + 1.0), jnp.inf)
    first = min(n, M) if first is None else jnp.clip(first, 1, min(n, M))
    taken = jnp.arange(P) < first
    slot = jnp.where(taken, top_k(-jnp.where(jnp.isnan(key), jnp.inf, key), P)[1], 0).astype(jnp.int32)
    in_slot = taken & jnp.isfinite(key[slot])
    in_boundary = jnp.zeros(M, bool).at[slot].max(in_slot)
    zb = jnp.where(in_slot, jnp.clip(z0[slot], 0.0, weights[slot]), 0.0)
    return _Classes(slot, in_slot, zb, (h > 0) & active & ~in_boundary)


def _reclassify(classes: _Classes, weights, worst, offending):
    """Move the cone ``worst`` to its right class: a boundary cone leaves its slot (to ``V`` when its multiplier
    exceeds its weight), a violated or satisfied one takes the first free slot (multiplier ``u_i`` or ``0``).
    Returns ``(classes, slots_full)``."""
    at = classes.in_slot & (classes.slot == worst)
    from_boundary = jnp.any(at)
    leave_to_violated = jnp.any(at & (classes.zb > weights[worst]))
    free = jnp.argmin(classes.in_slot)
    slots_full = jnp.all(classes.in_slot)
    joining = offending & ~from_boundary & ~slots_full
    leaving = offending & from_boundary
    was_violated = classes.violated[worst]
    in_slot = jnp.where(leaving, classes.in_slot & ~at, classes.in_slot)
    in_slot = in_slot.at[free].set(jnp.where(joining, True, in_slot[free]))
    slot = classes.slot.at[free].set(jnp.where(joining, worst, classes.slot[free]))
    zb = classes.zb.at[free].set(jnp.where(joining, jnp.where(was_violated, weights[worst], 0.0), classes.zb[free]))
    zb = jnp.where(in_slot, zb, 0.0)
    violated = classes.violated.at[worst].set(
        jnp.where(leaving, leave_to_violated, jnp.where(joining, False, was_violated))
    )
    return _Classes(slot, in_slot, zb, violated), offending & ~from_boundary & slots_full


class _Certificate(NamedTuple):
    z: jax.Array
    w: jax.Array
    value: jax.Array
    grads: jax.Array
    certified: jax.Array


def _certificate(A, b, c, d, delta, weights, linear, x, classes: _Classes, scale) -> _Certificate:
    """The duals of the classes at ``x`` (boundary multipliers clipped to ``[0, u_i]``), the cone gradients there,
    and whether the duals certify the L1 value: ``0 <= z <= u``, no cone both violated and on the boundary,
    stationarity and the primal-dual gap (module docstring)."""
    u, norm, h = cone_heights(A, b, c, d, delta, x)
    boundary_z = jnp.where(classes.in_slot, jnp.clip(classes.zb, 0.0, weights[classes.slot]), 0.0)
    z = jnp.where(classes.violated, weights, 0.0).at[classes.slot].add(boundary_z)
    positive = z > 0
    uhat = u / jnp.where(norm > 0, norm, 1.0)[:, None]
    grads = jnp.einsum("mk,mkn->mn", uhat, A) - delta * c
    stationarity = jnp.max(jnp.abs(jnp.where(positive, z, 0.0) @ grads + linear))
    value = linear @ x + jnp.sum(weights * jnp.maximum(h, 0.0))
    dual = jnp.sum(jnp.where(positive, z * (jnp.sum(b * uhat, axis=1) - delta * d), 0.0))
    in_boundary = _in_boundary(classes, z.shape[0])
    certified = (stationarity <= CONE_STATIONARITY_TOL * scale * (1.0 + jnp.sum(z))) & gap_ok(value, dual)
    certified = certified & ~jnp.any(positive & (norm <= 0)) & jnp.all(z <= weights)
    certified = certified & ~jnp.any(classes.violated & in_boundary)
    w = jnp.where(positive[:, None], -z[:, None] * uhat, 0.0)
    return _Certificate(z, w, value, grads, certified)


def _caratheodory(classes: _Classes, weights, grads, h):
    """One boundary cone fewer, stationarity kept: more than ``n`` boundary cones over-determine ``x`` (Newton's
    least-squares point leaves some off their boundary, hence a gap ``sum_B (u_i max(h_i, 0) - z_i h_i)``). Along a
    null vector ``nu`` of ``sum_B nu_i grad h_i`` (the sign with ``nu^T h_B >= 0``, which does not raise the gap) the
    multipliers move until one reaches ``0`` (that cone becomes satisfied) or ``u_i`` (violated). Returns
    ``(classes, moved)``; ``moved`` is False (the classes unchanged) where no multiplier can move (``nu = 0``)."""
    gB = jnp.where(classes.in_slot[:, None], grads[classes.slot], 0.0)
    unused = jnp.diag(jnp.where(classes.in_slot, 0.0, 1.0))
    null = jnp.linalg.svd(jnp.concatenate([gB.T, unused]))[2][-1]
    null = jnp.where(classes.in_slot, null, 0.0)
    null = jnp.where(null @ jnp.where(classes.in_slot, h[classes.slot], 0.0) >= 0, null, -null)
    upper = weights[classes.slot]
    to_zero = jnp.where(classes.in_slot & (null < 0), classes.zb / jnp.where(null < 0, -null, 1.0), jnp.inf)
    to_upper = jnp.where(classes.in_slot & (null > 0), (upper - classes.zb) / jnp.where(null > 0, null, 1.0), jnp.inf)
    limits = jnp.minimum(to_zero, to_upper)
    leaving = jnp.argmin(limits)
    moved = jnp.isfinite(limits[leaving])
    t = jnp.where(moved, jnp.maximum(limits[leaving], 0.0), 0.0)
    zb = jnp.where(classes.in_slot, jnp.clip(classes.zb + t * null, 0.0, upper), 0.0)
    violated = classes.violated.at[classes.slot[leaving]].set(to_upper[leaving] <= to_zero[leaving])
    in_slot = classes.in_slot.at[leaving].set(False)
    reduced = _Classes(classes.slot, in_slot, jnp.where(in_slot, zb, 0.0), violated)
    return jax.tree_util.tree_map(lambda new, old: jnp.where(moved, new, old), reduced, classes), moved


def l1_socp_finish(
    A, b, c, d, delta, weights, x0, z0, max_rounds=60, newton_steps=30, linear=None, first_boundary=None, merit=False
) -> ConeFinish:
    """Exact solution of ``min_x l^T x + sum_i u_i max(0, ||A_i x + b_i|| - delta (c_i^T x + d_i))`` from ``x0``
    and approximate cone duals ``z0`` (module docstring), for one dense problem.

    ``A (M, k, n)``, ``b (M, k)``, ``c (M, n)``, ``d (M,)``, ``weights (M,)`` (``0`` for a cone that does not take
    part); ``linear (n,)`` the linear term ``l`` (default 0: Algorithm 2's program; the dual constraint becomes
    ``sum_i z_i grad h_i + l = 0``, the dual value is unchanged); ``max_rounds`` caps the reclassifications and
    ``newton_steps`` the Newton steps per round (both may be traced); ``first_boundary`` how many cones start on the
    boundary (default ``n``; may be traced); ``merit`` (static) damps Newton's steps by the objective (see
    :func:`_newton`). ``ok`` in the result says whether it succeeded.
    """
    A = jnp.asarray(A)
    dtype = A.dtype
    b, c, d = (jnp.asarray(value, dtype) for value in (b, c, d))
    M, k, n = A.shape
    P = min(2 * n, M)
    weights = jnp.asarray(weights, dtype)
    active = weights > 0
    x0 = jnp.where(jnp.isfinite(x0), jnp.asarray(x0, dtype), 0.0)
    z0 = jnp.where(jnp.isfinite(z0), jnp.asarray(z0, dtype), 0.0)
    linear = jnp.zeros(n, dtype) if linear is None else jnp.asarray(linear, dtype)
    scale = jnp.max(jnp.abs(A)) + delta * jnp.max(jnp.abs(c)) + jnp.max(jnp.abs(linear)) + 1e-300
    classes = _initial_classes(A, b, c, d, delta, weights, x0, z0, P, first_boundary)

    def body(s: _RoundState) -> _RoundState:
        cl = s.classes
        in_boundary = _in_boundary(cl, M)
        x, zb, count, failure = _newton(
            A, b, c, d, delta, weights, linear, s.x, cl, in_boundary, s.strict, newton_steps, merit
        )
        cl = cl._replace(zb=jnp.where(cl.in_slot, zb, 0.0))
        u, norm, h = cone_heights(A, b, c, d, delta, x)
        size = norm + delta * jnp.abs(c @ x + d) + 1e-300
        rel = h / size
        ratio = cl.zb / jnp.where(active, weights, 1.0)[cl.slot]
        slot_score = jnp.where(cl.in_slot, jnp.maximum(-ratio, ratio - 1.0), -jnp.inf)
        scores = jnp.where(cl.violated, jnp.maximum(-rel, 0.0), jnp.maximum(rel, 0.0))
        scores = jnp.where(in_boundary, -jnp.inf, scores).at[cl.slot].max(slot_score)
        scores = jnp.where(active, scores, -jnp.inf)
        worst = jnp.argmax(scores).astype(jnp.int32)
        offending = scores[worst] > CLASSIFY_TOL
        new_classes, slots_full = _reclassify(cl, weights, worst, offending)

        # Settled after the strict run but not certified with more than n boundary cones: one leaves by a
        # Caratheodory step and Newton runs again.
        def settled_classes():
            check = _certificate(A, b, c, d, delta, weights, linear, x, cl, scale)
            over = ~check.certified & (jnp.sum(cl.in_slot) > n)
            return jax.lax.cond(
                over, lambda: _caratheodory(cl, weights, check.grads, h), lambda: (cl, jnp.asarray(False))
            )

        new_classes, reduce = jax.lax.cond(
            ~offending & s.strict, settled_classes, lambda: (new_classes, jnp.asarray(False))
        )
        changed = offending | reduce
        newton_failed = failure != FINISH.none
        failed = newton_failed | slots_full
        reason = FINISH.where(newton_failed, failure, FINISH.where(slots_full, FINISH.slots_full, FINISH.none))
        rounds = s.rounds + changed.astype(jnp.int32)
        out_of_rounds = changed & (rounds >= max_rounds)
        reason = FINISH.where(failed, reason, FINISH.where(out_of_rounds, FINISH.classes_unsettled, FINISH.none))
        return _RoundState(
            x=x,
            classes=new_classes,
            strict=~changed,
            rounds=rounds,
            steps=s.steps + count,
            done=failed | out_of_rounds | (~changed & s.strict),
            reason=reason,
        )

    zero = jnp.zeros((), jnp.int32)
    start = _RoundState(x0, classes, jnp.asarray(False), zero, zero, jnp.asarray(False), FINISH.none)
    final = jax.lax.while_loop(lambda s: ~s.done, body, start)
    check = _certificate(A, b, c, d, delta, weights, linear, final.x, final.classes, scale)
    ok = (final.reason == FINISH.none) & check.certified
    reason = FINISH.where(
        final.reason != FINISH.none,
        final.reason,
        FINISH.where(check.certified, FINISH.none, FINISH.certificate_failed),
    )
    return ConeFinish(
        x=final.x,
        z=check.z,
        w=check.w,
        value=check.value,
        rounds=final.rounds,
        steps=final.steps,
        ok=ok,
        reason=reason,
    )


def socp_l1_finish(problem: Problem, active, weights, x0, z0, max_rounds=60, newton_steps=30) -> ConeFinish:
    """:func:`l1_socp_finish` on the cones of one dense Euclidean problem without depth rows; ``active (m,)`` and
    ``mask`` select the measurements, ``weights (m,)`` weight them, ``z0 (m,)`` are PDHG's cone duals."""
    if problem.norm != "l2" or not problem.dense or problem.has_depth:
        raise ValueError(
            "problem: socp_l1_finish takes a dense Euclidean problem without depth rows, got "
            f"norm={problem.norm!r}, dense={problem.dense}, has_depth={problem.has_depth}"
        )
    dtype = problem.A.dtype
    u = jnp.where(active & problem.mask, jnp.asarray(weights, dtype), 0.0)
    return l1_socp_finish(
        problem.A, problem.b, problem.c, problem.d, problem.delta, u, x0, z0, max_rounds, newton_steps
    )


FEASIBILITY_PENALTY = 2.0


def socp_feasibility_finish(problem: Problem, active, x0, z0, max_rounds=60, newton_steps=30) -> ConeFinish:
    """Exact solution of Algorithm 1's feasibility SOCP ``min_{x, s >= 0} s`` s.t. ``h_i(x) <= s`` on the active
    cones of one dense Euclidean problem without depth rows, from ``x0`` and approximate cone duals ``z0 (m,)``.

    Solved as the exact penalty ``min_{x, s} s + 2 sum_i max(0, h_i(x) - s)`` by :func:`l1_socp_finish` on the
    unknowns ``(x, s)``: ``h_i(x) - s`` is the cone ``||A_i x + b_i|| - delta (c_i^T x + d_i) - s``, i.e. the
    coefficients ``[A_i, 0]``, ``[c_i, 1 / delta]`` and the linear term ``s``. The program's duals satisfy
    ``1^T z = 1``, each below the penalty weight 2, so both programs have the same minimisers when ``s* > 0``.
    The boundary set starts as the cones whose ``z0`` lies inside ``(0, 2)`` (the ``n + 1`` closest to their
    boundary where none does), and Newton's steps are damped by the penalty objective (``merit``): without duals to
    start from, a wrong boundary set can send the undamped iteration off to infinity (``s -> -inf`` along points
    pushed to infinity).

    The result's ``x`` is ``(n,)``, ``value`` the program's optimum and ``z (m,)``, ``w (m, k)`` its cone duals
    (``1^T z = 1``). Where ``x0`` already has every active ``h_i <= 0`` the set is consistent: value 0, zero duals,
    ``x = x0`` (the penalty program is then unbounded below in ``s``); the same when the finish reaches such a
    point. Accepted (``ok``) when the set is consistent so, or the penalty finish is certified with ``s > 0`` and
    ``max_i h_i(x)`` equal to ``s`` within ``1e-9 (1 + s)``.
    """
    if problem.norm != "l2" or not problem.dense or problem.has_depth:
        raise ValueError(
            "problem: socp_feasibility_finish takes a dense Euclidean problem without depth rows, got "
            f"norm={problem.norm!r}, dense={problem.dense}, has_depth={problem.has_depth}"
        )
    dtype = problem.A.dtype
    ok_cones = active & problem.mask
    A, b, c, d, delta = problem.A, problem.b, problem.c, problem.d, problem.delta
    m, k, n = A.shape
    x0 = jnp.where(jnp.isfinite(x0), jnp.asarray(x0, dtype), 0.0)
    heights0 = jnp.where(ok_cones, cone_heights(A, b, c, d, delta, x0)[2], -jnp.inf)
    s0 = jnp.max(heights0)
    A_aug = jnp.concatenate([A, jnp.zeros((m, k, 1), dtype)], axis=2)
    c_aug = jnp.concatenate([c, jnp.full((m, 1), 1.0, dtype) / delta], axis=1)
    linear = jnp.zeros(n + 1, dtype).at[n].set(1.0)
    weights = jnp.where(ok_cones, FEASIBILITY_PENALTY, 0.0).astype(dtype)
    z0 = jnp.where(jnp.isfinite(z0), jnp.asarray(z0, dtype), 0.0)
    inside = jnp.sum(ok_cones & (z0 > 1e-3 * FEASIBILITY_PENALTY) & (z0 < (1.0 - 1e-3) * FEASIBILITY_PENALTY))
    finish = l1_socp_finish(
        A_aug,
        b,
        c_aug,
        d,
        delta,
        weights,
        jnp.append(x0, s0),
        z0,
        max_rounds,
        newton_steps,
        linear=linear,
        first_boundary=jnp.where(inside > 0, inside, n + 1),
        merit=True,
    )
    x, s = finish.x[:n], finish.x[n]
    value = jnp.max(jnp.where(ok_cones, cone_heights(A, b, c, d, delta, x)[2], -jnp.inf))
    exact = gap_ok(s, value)
    # A point inside every cone, given or found on the way: the set is consistent (value 0, y = 0 optimal).
    consistent = (s0 <= 0.0) | (jnp.isfinite(value) & (value <= 0.0))
    solved = finish.ok & exact & (s > 0.0)
    reason = FINISH.where(
        consistent | solved, FINISH.none, FINISH.where(finish.ok, FINISH.certificate_failed, finish.reason)
    )
    keep = lambda solved_value, zero: jnp.where(consistent, zero, solved_value)  # noqa: E731
    return ConeFinish(
        x=jnp.where(s0 <= 0.0, x0, x),
        z=keep(finish.z, jnp.zeros(m, dtype)),
        w=keep(finish.w, jnp.zeros((m, k), dtype)),
        value=keep(value, jnp.zeros((), dtype)),
        rounds=keep(finish.rounds, 0),
        steps=keep(finish.steps, 0),
        ok=consistent | solved,
        reason=reason,
    )
