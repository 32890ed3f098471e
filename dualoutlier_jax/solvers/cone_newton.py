"""The known-rotation SOCP's operators and Newton weights for :mod:`.rcs_cones` (the program and the closed forms
are in its docstring): ``A y`` and ``A^T lambda`` with the feasibility program's extra column on the heads, and per
observation ``Theta = (W^-2 + beta e e^T + delta I)^-1`` with the rows ``M R G`` through which the reduced camera
system (:mod:`.schur`) factorises ``A Theta A^T``."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import cones, schur
from .rcs_ipm import Program, Rows, _norm, _sum, _where
from .standard_form import PRIMAL_REG, REGULARISATION_FLOOR

_tm = jax.tree_util.tree_map
CONE_REG = 1e-6  # delta, relative to max(1, max |c|): the cap of Theta (rcs_cones refines against the uncapped system)


class ConeSizes(NamedTuple):
    """Static sizes: points, cameras, ``E`` (1 for the feasibility program's extra column, else 0), ``L`` the linear
    rows per observation before its cone, and the camera system's solver (as :class:`~.rcs_ipm.Sizes`)."""

    points: int
    cameras: int
    extra: int
    linear: int
    camera_solver: str = "cholesky"


def _parts(v: jax.Array, L: int) -> tuple[jax.Array, jax.Array]:
    """``(linear rows (L, N), cone (3, N))`` of a ``(L + 3, N)`` array."""
    return v[:L], v[L:]


def _joined(linear: jax.Array, cone: jax.Array) -> jax.Array:
    return jnp.concatenate([linear, cone], axis=0)


def _head_rows(sizes: ConeSizes, dtype) -> jax.Array:
    """``(L + 3, 1)``: 1 on the heads (linear rows and each cone's first entry), 0 on the cones' tails."""
    return jnp.asarray([1.0] * sizes.linear + [1.0, 0.0, 0.0], dtype)[:, None]


def with_constants(prog: Program, sizes: ConeSizes) -> Program:
    """``prog`` with ``count`` (live linear rows, live cones, ``E`` and bounded rows: the divisor of ``mu``),
    ``cost_scale`` and ``cost_norm`` (as :func:`~.rcs_ipm.with_constants`)."""
    dtype = prog.coef.dtype
    live_c = _where(prog.live, prog.c, 0.0)
    heads = prog.live.obs * _head_rows(sizes, dtype)
    count = jnp.sum(heads) + sizes.extra + _sum(_tm(lambda b: b.astype(dtype), prog.bounded))
    cost_scale = jnp.maximum(1.0, jnp.max(jnp.abs(live_c.obs), initial=0.0))
    return prog._replace(count=count, cost_scale=cost_scale, cost_norm=1.0 + _norm(live_c))


def apply_A(prog: Program, sizes: ConeSizes, y: Rows) -> tuple:
    """``A y`` as ``(X, T, theta)`` (frozen rows count as 0)."""
    live = _where(prog.live, y, 0.0)
    X, T = schur.adjoint(prog.coef, prog.layout, live.obs, sizes.points, sizes.cameras)
    heads = jnp.sum(live.obs * _head_rows(sizes, live.obs.dtype)) + jnp.sum(live.extra)
    return X, T, jnp.full((sizes.extra,), heads)


def apply_AT(prog: Program, sizes: ConeSizes, lam: tuple) -> Rows:
    """``A^T lambda`` as :class:`Rows`."""
    X, T, theta = lam
    obs = schur.forward(prog.coef, prog.layout, X, T) + jnp.sum(theta) * _head_rows(sizes, X.dtype)
    return Rows(obs, theta)


class Weights(NamedTuple):
    """The Newton system's weights at one iterate: ``D`` on the linear rows and ``E`` (LP), and per cone the
    scaling ``W``, the head bound's ``beta = w / v`` (0 where unbounded) and ``q = W e``."""

    D: Rows  # (L, N) linear rows and (E,): 1 / (z / y + w / v); the cone rows' entries are unused
    scale: cones.Scaling
    root: cones.Root  # (W^-2 + delta I)^-1/2, delta = PRIMAL_REG max(1, max |c|): caps Theta as D is capped
    beta: jax.Array  # (N,)
    q: jax.Array  # (3, N)
    live: jax.Array  # (N,) live cones


def _weights(prog: Program, sizes: ConeSizes, point) -> Weights:
    y, z, w, v = point
    L = sizes.linear
    inv_D = _tm(lambda z, y, bd, w, v: z / y + jnp.where(bd, w / v, 0.0), z, y, prog.bounded, w, v)
    D = _where(prog.live, _tm(lambda i: 1.0 / (i + PRIMAL_REG * prog.cost_scale), inv_D), 0.0)
    live = prog.live.obs[L]
    scale = cones.scaling(_parts(y.obs, L)[1], _parts(z.obs, L)[1])
    beta = jnp.where(prog.bounded.obs[L], w.obs[L] / v.obs[L], 0.0)
    root = cones.regularised_root(scale, CONE_REG * prog.cost_scale)
    q = cones.times_root(root, cones.identity_like(y.obs[L:]))
    return Weights(D, scale, root, beta, q, live)


def _theta_cone(wt: Weights, r: jax.Array) -> jax.Array:
    """``Theta r = R M M R r`` per cone (``R`` the regularised root of ``W^2``, ``Weights.root``; ``M`` of
    :func:`_root_M`), through the same operations as the rows ``M R G`` the normal matrix is formed from, so that
    ``A Theta A^T`` here and the factorised ``(M R G)^T (M R G)`` agree to rounding (``R M^2 R`` with ``M^2`` in
    closed form differs from it, in the direction ``Theta`` nearly removes, by the cancellation in either); 0 on
    frozen cones."""
    out = cones.times_root(wt.root, _root_M(wt, _root_M(wt, cones.times_root(wt.root, r))))
    return jnp.where(wt.live, out, 0.0)


def _theta(wt: Weights, sizes: ConeSizes, r: Rows) -> Rows:
    linear, cone = _parts(r.obs, sizes.linear)
    return Rows(_joined(wt.D.obs[: sizes.linear] * linear, _theta_cone(wt, cone)), wt.D.extra * r.extra)


def _root_M(wt: Weights, v: jax.Array) -> jax.Array:
    """``M v = v - kappa q (q^T v)`` per cone (module docstring)."""
    root = jnp.sqrt(1.0 + wt.beta * cones.dot(wt.q, wt.q))
    kappa = wt.beta / (root * (root + 1.0))
    return v - kappa * cones.dot(wt.q, v) * wt.q


def normal_solver(prog: Program, sizes: ConeSizes, wt: Weights, regularisation):
    """A function ``(r, stop_below=0) -> (A Theta A^T)^-1 r`` through the reduced camera system (the cones' rows
    passed as ``L^T G`` with weight 1; bordered by the extra column when ``E == 1``), regularised as
    :func:`~.rcs_ipm.normal_solver`."""
    L, dtype = sizes.linear, prog.coef.dtype
    cone_coef = prog.coef[:, L:]
    rows = [_root_M(wt, cones.times_root(wt.root, cone_coef[j])) for j in range(cone_coef.shape[0])]
    rows = jnp.where(wt.live, jnp.stack(rows), 0.0)
    coef = jnp.concatenate([prog.coef[:, :L], rows], axis=1)
    D = _joined(wt.D.obs[:L], jnp.broadcast_to(wt.live.astype(dtype), (3, wt.live.shape[0])))
    f = schur.factor(coef, prog.layout, D, sizes.points, sizes.cameras, regularisation, REGULARISATION_FLOOR,
                     sizes.camera_solver)  # fmt: skip
    if not sizes.extra:
        return lambda r, stop_below=0.0: (*schur.solve(f, r[0], r[1], stop_below), r[2])
    cone_head = jnp.where(wt.live, _root_M(wt, wt.q), 0.0)  # L^T e = M q
    border = _joined(wt.D.obs[:L], cone_head)
    corner = jnp.sum(wt.D.obs[:L]) + jnp.sum(cones.dot(cone_head, cone_head)) + jnp.sum(wt.D.extra)
    b = schur.bordered(f, corner, corner * (1.0 + regularisation) + REGULARISATION_FLOOR * corner, border)
    return lambda r, stop_below=0.0: (lambda X, T, theta: (X, T, jnp.reshape(theta, (1,))))(
        *schur.bordered_solve(b, *r[:2], r[2][0], stop_below)
    )
