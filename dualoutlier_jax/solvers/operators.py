"""Matrix-free linear maps of one :class:`~dualoutlier_jax.problems.fractional.Problem`, in JAX.

The saddle function of both programs (:mod:`dualoutlier_jax.solvers.pdhg`) is

    L(x, y, z, w) = sum_r y_r (G_r x - g_r) + sum_i [w_i^T (A_i x + b_i) - z_i delta (c_i^T x + d_i)]

with linear rows ``G x - g`` in the ``(m, r)`` layout of :mod:`dualoutlier_jax.solvers.results` and,
for ``norm == "l2"``, one cone per measurement. ``K x = (G x, A x, -delta C x)`` is applied from the
block structure: dense problems contract ``(m, r, n)`` coefficients with ``x``; sparse ones gather
``x[cols]`` and scatter the transpose back with a segment sum, so ``G`` is never formed.
Columns are scaled, ``x = D x_scaled``; the operator stores the scaled local coefficients.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..problems.fractional import Problem
from ..problems.rows import linear_rows, max_norm_rows, rows_per_measurement  # noqa: F401 (re-exported)


class Operator(NamedTuple):
    """Local coefficients of ``K`` for one problem (``q`` local columns, ``r`` rows per measurement).

    ``row_ok (m, r)`` and ``cone_ok (m,)`` are False for inactive or padded measurements, whose
    coefficients are zeroed. ``row_upper``/``cone_upper`` are the box bounds of the ``"l1"`` duals
    (the measurement weights).
    """

    coef: jax.Array
    rhs: jax.Array
    row_ok: jax.Array
    row_upper: jax.Array
    cone_A: jax.Array
    cone_b: jax.Array
    cone_c: jax.Array
    cone_d: jax.Array
    cone_ok: jax.Array
    cone_upper: jax.Array
    cols: jax.Array
    scale: jax.Array


def gather(problem: Problem, x: jax.Array) -> jax.Array:
    """``x`` on the local columns: ``(q,)`` for dense problems (shared), ``(m, q)`` otherwise."""
    return x if problem.dense else x[problem.cols]


def scatter(problem: Problem, local: jax.Array) -> jax.Array:
    """Adjoint of :func:`gather` for ``local (m, q)``: sum over measurements into ``(n,)``."""
    if problem.dense:
        return jnp.sum(local, axis=0)
    return jax.ops.segment_sum(local.reshape(-1), problem.cols.reshape(-1), num_segments=problem.n)


def column_norms(problem: Problem, coef, cone_A, cone_c) -> jax.Array:
    """Euclidean norm of every column of ``K`` (unscaled), from the local blocks."""
    local = jnp.sum(coef**2, axis=1) + jnp.sum(cone_A**2, axis=1) + (problem.delta * cone_c) ** 2
    return jnp.sqrt(scatter(problem, local))


def build_operator(problem: Problem, active: jax.Array, weights: jax.Array, scaled: bool = True) -> Operator:
    """The column-scaled operator of ``problem`` restricted to ``mask & active`` (single problem).

    The column scaling ``D_j = 1 / ||K_:j||_2`` (columns of unit norm, 1 for empty columns) is the
    column-only equilibration; rows are left alone because scaling them would change the dual sets.
    """
    ok = jnp.logical_and(problem.mask, active)
    coef, rhs = linear_rows(problem)
    r = coef.shape[1]
    row_ok = jnp.broadcast_to(ok[:, None], (ok.shape[0], r))
    coef = jnp.where(ok[:, None, None], coef, 0.0)
    rhs = jnp.where(row_ok, rhs, 0.0)
    if problem.norm == "l2":
        cone_A = jnp.where(ok[:, None, None], problem.A, 0.0)
        cone_b = jnp.where(ok[:, None], problem.b, 0.0)
        cone_c = jnp.where(ok[:, None], problem.c, 0.0)
        cone_d = jnp.where(ok, problem.d, 0.0)
        cone_ok = ok
    else:
        m, q = problem.c.shape
        cone_A = jnp.zeros((m, 0, q), problem.A.dtype)
        cone_b = jnp.zeros((m, 0), problem.A.dtype)
        cone_c = jnp.zeros((m, q), problem.A.dtype)
        cone_d = jnp.zeros((m,), problem.A.dtype)
        cone_ok = jnp.zeros((m,), bool)
    norms = column_norms(problem, coef, cone_A, cone_c)
    scale = jnp.where(norms > 0, 1.0 / jnp.where(norms > 0, norms, 1.0), 1.0) if scaled else jnp.ones_like(norms)
    local_scale = scale if problem.dense else scale[problem.cols]
    ls_rows = local_scale[None, None, :] if problem.dense else local_scale[:, None, :]
    ls_c = local_scale[None, :] if problem.dense else local_scale
    upper = jnp.where(ok, weights, 0.0)
    return Operator(
        coef=coef * ls_rows,
        rhs=rhs,
        row_ok=row_ok,
        row_upper=jnp.broadcast_to(upper[:, None], row_ok.shape),
        cone_A=cone_A * ls_rows,
        cone_b=cone_b,
        cone_c=cone_c * ls_c,
        cone_d=cone_d,
        cone_ok=cone_ok,
        cone_upper=jnp.where(cone_ok, weights, 0.0),
        cols=problem.cols,
        scale=scale,
    )


def forward(problem: Problem, op: Operator, x: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(G x - g, A x + b, delta (c^T x + d))`` in scaled coordinates: ``(m, r)``, ``(m, k)``, ``(m,)``."""
    xl = gather(problem, x)
    gx = jnp.einsum("mrq,q->mr" if problem.dense else "mrq,mq->mr", op.coef, xl)
    if problem.norm == "linf":  # no cones: their blocks are empty or zero
        return gx - op.rhs, op.cone_b, jnp.zeros_like(op.cone_d)
    if problem.dense:
        ax = jnp.einsum("mkq,q->mk", op.cone_A, xl)
        cx = op.cone_c @ xl
    else:
        ax = jnp.einsum("mkq,mq->mk", op.cone_A, xl)
        cx = jnp.sum(op.cone_c * xl, axis=-1)
    return gx - op.rhs, ax + op.cone_b, problem.delta * (cx + op.cone_d)


class TransposedBlocks(NamedTuple):
    """The blocks of a dense problem's operator transposed, ``(q, m r)``, ``(q, m k)`` and ``(q, m)``, so that the
    adjoint is three plain matrix-vector products (see :func:`transposed_blocks`)."""

    coef: jax.Array
    cone_A: jax.Array
    cone_c: jax.Array


def transposed_blocks(op: Operator) -> TransposedBlocks:
    """:class:`TransposedBlocks` of a dense problem's ``op``. Computed once before a loop of adjoints (PDHG), they
    save the transposes XLA otherwise makes of the ``(m, k, q)`` blocks in every product: on a CPU the whole PDHG
    iteration of a paper homography's L1 SOCP (660 cones) went from 19.8 to 15.0 us, its L1 LP's from 12.0 to 10.1
    us per problem in a batch."""
    q = op.coef.shape[-1]
    return TransposedBlocks(op.coef.reshape(-1, q).T, op.cone_A.reshape(-1, q).T, op.cone_c.T)


def adjoint(
    problem: Problem, op: Operator, y: jax.Array, z: jax.Array, w: jax.Array, transposed: TransposedBlocks | None = None
) -> jax.Array:
    """``G^T y + A^T w - delta C^T z`` (scaled coordinates), the x-gradient of the saddle function; ``transposed``
    (dense problems, from :func:`transposed_blocks`) gives the same values by plain matrix-vector products."""
    if transposed is not None:
        out = transposed.coef @ y.reshape(-1)
        if problem.norm == "linf":
            return out
        return out + transposed.cone_A @ w.reshape(-1) - problem.delta * (transposed.cone_c @ z)
    if problem.norm == "linf":  # no cones: skip their (zero) blocks
        return scatter(problem, jnp.einsum("mrq,mr->mq", op.coef, y))
    local = (
        jnp.einsum("mrq,mr->mq", op.coef, y)
        + jnp.einsum("mkq,mk->mq", op.cone_A, w)
        - problem.delta * z[:, None] * op.cone_c
    )
    return scatter(problem, local)


def dual_constant(problem: Problem, op: Operator, y: jax.Array, z: jax.Array, w: jax.Array) -> jax.Array:
    """The dual objective ``-g^T y + b^T w - delta d^T z`` (valid when the adjoint vanishes)."""
    return -jnp.sum(op.rhs * y) + jnp.sum(op.cone_b * w) - problem.delta * jnp.sum(op.cone_d * z)


GRAM_MAX_N = 32


def _dense_gram(problem: Problem, op: Operator) -> jax.Array:
    """``K^T K = G^T G + A^T A + delta^2 C^T C`` of a dense problem, summed over the row blocks in one pass."""
    return (
        jnp.einsum("mrq,mrp->qp", op.coef, op.coef)
        + jnp.einsum("mkq,mkp->qp", op.cone_A, op.cone_A)
        + problem.delta**2 * (op.cone_c.T @ op.cone_c)
    )


def operator_norm(
    problem: Problem, op: Operator, iterations: int = 40, seed: int = 0, gram_max_n: int = GRAM_MAX_N
) -> jax.Array:
    """``||K||_2`` (the square root of the largest eigenvalue of ``K^T K``), padded by 1%.

    For ``n <= gram_max_n`` the ``n x n`` matrix ``K^T K`` is formed (from the row blocks for dense
    problems, otherwise by applying ``K^T K`` to the ``n`` unit vectors in one batched (``vmap``) pass over
    the rows), and power iteration runs on that small matrix: one pass instead of ``iterations``. Larger
    problems run power iteration matrix-free.
    Both are power iteration on the same operator, so they agree to rounding.
    """
    n = problem.n
    v0 = jax.random.normal(jax.random.PRNGKey(seed), (n,), dtype=op.coef.dtype)
    v0 = v0 / jnp.linalg.norm(v0)

    def kt_k(v):
        gx, ax, cx = forward(problem, op, v)
        gx = gx + op.rhs
        ax = ax - op.cone_b
        cz = -(cx - problem.delta * op.cone_d)
        return adjoint(problem, op, gx, cz, ax)

    if n <= gram_max_n:
        gram = _dense_gram(problem, op) if problem.dense else jax.vmap(kt_k)(jnp.eye(n, dtype=v0.dtype))
        apply = lambda v: gram @ v  # noqa: E731
    else:
        apply = kt_k

    def body(_, carry):
        v, _ = carry
        u = apply(v)
        norm = jnp.linalg.norm(u)
        return jnp.where(norm > 0, u / jnp.where(norm > 0, norm, 1.0), v), norm

    _, lam = jax.lax.fori_loop(0, iterations, body, (v0, jnp.zeros((), v0.dtype)))
    return 1.01 * jnp.sqrt(jnp.maximum(lam, 1e-300))
