"""Normal equations with point and camera blocks through the reduced camera system (``jnp``, jit-able, float64).

Every row of observation ``i`` touches the 3 columns of its point ``p_i`` and the ``k`` columns of its camera
``c_i``: ``k = 3`` translations in a known-rotation LP, ``k = 6`` or 11 camera parameters in bundle adjustment
(:func:`dualoutlier_jax.refine.refine_structure_and_motion`, which takes its Levenberg-Marquardt steps here). With a
row weight ``D >= 0`` the normal matrix ``N = G^T D G`` is ``[[U, W], [W^T, V]]``: ``U`` block-diagonal over points
(3x3), ``V`` block-diagonal over cameras (``k x k``) and ``W`` one ``3 x k`` block per observation
(:func:`normal_blocks`). The points are eliminated in closed form (3x3 inverses after a symmetric diagonal scaling),
and the reduced camera system ``S = V - W^T U^-1 W`` (``kC x kC``) is solved by one of two camera solvers
(:func:`eliminate`, from blocks regularised by the caller; :func:`factor` regularises as the interior point does):

* ``"cholesky"``: ``S`` assembled dense (summed over the pairs of observations of one point) and factorised;
* ``"cg"``: conjugate gradients (:class:`lineax.CG`) on ``S`` applied matrix-free (two scatter-adds per product),
  preconditioned by the inverses of ``S``'s 3x3 camera blocks (block Jacobi, as iterative Schur solvers do in bundle
  adjustment), to a relative residual of ``CG_RTOL`` within ``CG_MAX_STEPS`` steps. ``S`` is never formed, so its
  memory is linear in the cameras, not quadratic (the observation pairs of one point are still summed, for the
  preconditioner's camera blocks). Near an interior point's optimum ``S`` grows ill-conditioned and CG needs many
  more steps than early on: this solver is for camera systems too large to hold dense, not for speed.

Every sum over observations is a scatter-add (``.at[:, index].add``); arrays hold the observations on their last
axis (the layout comment below says why).

Unknowns are held as ``(X (3, P), T (k, C))``; camera 0 (the gauge, no translation columns) and every block that
no row with ``D > 0`` touches get an identity block, so their entries solve to 0 for a zero right-hand side (the
columns the host ``ipm`` drops). The feasibility program's extra multiplier borders ``N`` with one column
``d = G^T D 1`` and a corner ``s``; :func:`bordered_solve` eliminates it with two reduced solves. Solves are
refined against the unregularised matrix (applied as ``G^T D G v``, matrix-free) while that lowers the residual.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np

from .standard_form import REFINE_STEPS, REFINE_TOL  # the refinement's limits are the host ipm's (one source)

CAMERA_SOLVERS = ("cholesky", "cg")
CG_RTOL = 1e-12  # residual of the camera system, relative to its right-hand side (max norm), at which CG stops
CG_MAX_STEPS = 1000  # conjugate-gradient steps per solve, at most (the refinement corrects what is left)
# Observation pairs per chunk of the coupling sum, at most: the pairs' 3x3 blocks are formed one chunk at a time, so
# XLA's temporaries for them are this size instead of the number of pairs (2.75M at a million observations).
PAIR_CHUNK = 1 << 18


class Layout(NamedTuple):
    """Which point and camera each observation touches, and the observation pairs that share a point.

    Attributes:
        point, camera: ``(N,)`` int32 point and camera of every observation.
        pair_a, pair_b: ``(chunks, size)`` int32 observations of one point, each unordered pair once (``a`` at or
            before ``b`` in the point's stably sorted list, so ``a == b`` too): ``S`` is symmetric, and the other
            order's block is this one's transpose. The ``K`` pairs fill ``chunks = ceil(K / PAIR_CHUNK)`` rows of
            ``size = ceil(K / chunks)``; the last row is padded with pairs ``(0, 0)`` whose block is out of range.
        pair_block: ``(chunks, size)`` int32 ``camera[a] * C + camera[b]``: the block of ``S`` the pair adds to (and
            its transpose to block ``camera[b] * C + camera[a]``, through ``H + H^T`` in :func:`factor`); ``C * C``
            on the padding, which the scatter-adds drop.
    """

    point: jax.Array
    camera: jax.Array
    pair_a: jax.Array
    pair_b: jax.Array
    pair_block: jax.Array


def pair_count(point: np.ndarray) -> int:
    """``sum_p n_p (n_p + 1) / 2``: the pairs :func:`make_layout` holds for observations of the points ``point``."""
    counts = np.bincount(np.asarray(point, np.int64))
    return int(np.sum(counts * (counts + 1) // 2))


def make_layout(
    point: np.ndarray,
    camera: np.ndarray,
    num_cameras: int,
    num_observations: int | None = None,
    num_pairs: int | None = None,
) -> Layout:
    """The :class:`Layout` of observations with host indices ``point``, ``camera`` (``sum_p n_p (n_p + 1) / 2``
    pairs, :func:`pair_count`).

    ``num_observations``, ``num_pairs`` (default: the observations' own counts) pad the layout to fixed shapes:
    observations beyond ``len(point)`` get point 0 and camera 0 and no pair (the caller freezes their rows, so they
    add nothing), and the pair list is padded to ``num_pairs`` before it is cut into chunks, with pairs ``(0, 0)``
    whose block ``num_cameras ** 2`` is out of range. ``num_cameras`` may exceed the cameras observed (padded cameras
    have no observation). The chunks then depend on ``num_pairs`` alone."""
    point = np.asarray(point, np.int64)
    camera = np.asarray(camera, np.int64)
    num_observations = point.size if num_observations is None else int(num_observations)
    if num_observations < point.size:
        raise ValueError(f"num_observations {num_observations} is below the {point.size} observations")
    order = np.argsort(point, kind="stable")
    counts = np.bincount(point)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    # For each observation a of a point, the point's observations b from a's own position on: rank(b) >= rank(a).
    rank = np.arange(point.size) - starts[point[order]]
    per_obs = counts[point[order]] - rank
    pair_a = np.repeat(order, per_obs)
    offset = np.arange(pair_a.size) - np.repeat(np.cumsum(per_obs) - per_obs, per_obs)
    pair_b = order[np.repeat(np.arange(point.size), per_obs) + offset]  # a's own sorted position, then onwards
    block = camera[pair_a] * num_cameras + camera[pair_b]
    num_pairs = pair_a.size if num_pairs is None else int(num_pairs)
    if num_pairs < pair_a.size:
        raise ValueError(f"num_pairs {num_pairs} is below the {pair_a.size} pairs")
    chunks = max(1, -(-num_pairs // PAIR_CHUNK))
    size = -(-num_pairs // chunks)
    padded = lambda v, fill: np.pad(v, (0, chunks * size - v.size), constant_values=fill).reshape(chunks, size)
    as32 = lambda v: jnp.asarray(v, jnp.int32)
    pairs = (padded(pair_a, 0), padded(pair_b, 0), padded(block, num_cameras * num_cameras))
    extra = num_observations - point.size
    point, camera = (np.pad(v, (0, extra)) for v in (point, camera))
    return Layout(as32(point), as32(camera), *(as32(v) for v in pairs))


# Layout: observations on the last axis ("structure of arrays"): rows ``(r, N)``, coefficients ``(3 + k, r, N)``,
# blocks ``(3, 3, P)``, ``(k, k, C)`` and ``(3, k, N)``, unknowns ``(3, P)`` and ``(k, C)``. Every small contraction
# (over the rows of an observation, or within a block) is written out term by term on whole ``N``-long vectors: XLA's
# CPU code reduces a small non-minor axis (``jnp.sum(..., axis=0)`` of a ``(6, N)`` array) 10-40x slower than the
# same sum unrolled. The block products (:func:`_outer`, :func:`_matmul`) of blocks with a side longer than 3
# (bundle adjustment's camera blocks) are contracted by ``jnp.einsum`` instead, which XLA lowers to dot products that
# run and compile faster than that many unrolled terms; products with vectors stay written out.


def _gather(v: jax.Array, index: jax.Array) -> jax.Array:
    """``v[:, index]``: the columns of ``v (k, M)`` at ``index (N,)``."""
    return v[:, index]


def _scatter(v: jax.Array, index: jax.Array, size: int) -> jax.Array:
    """``(k, size)``: the columns of ``v (k, N)`` summed by ``index`` (one scatter-add along the last axis, which
    XLA's CPU code runs about 2x faster than a segment sum of the transpose)."""
    return jnp.zeros((v.shape[0], size), v.dtype).at[:, index].add(v)


def _blocks_scatter(blocks: jax.Array, index: jax.Array, size: int) -> jax.Array:
    """``(n, m, size)``: blocks ``(n, m, N)`` summed by ``index``."""
    n, m = blocks.shape[:2]
    return _scatter(blocks.reshape(n * m, -1), index, size).reshape(n, m, size)


def _row_sum(terms) -> jax.Array:
    """The sum of a sequence of arrays (a small contraction written out)."""
    total = terms[0]
    for term in terms[1:]:
        total = total + term
    return total


def forward(coef: jax.Array, layout: Layout, X: jax.Array, T: jax.Array) -> jax.Array:
    """``G (X, T)`` as ``(r, N)``: ``sum_q coef[q] local[q]``, ``local = (X[:, point], T[:, camera])``
    (``coef (3 + k, r, N)``, ``X (3, P)``, ``T (k, C)``)."""
    local = jnp.concatenate([_gather(X, layout.point), _gather(T, layout.camera)], axis=0)
    return _row_sum([coef[q] * local[q][None] for q in range(coef.shape[0])])


def adjoint(coef: jax.Array, layout: Layout, v: jax.Array, num_points: int, num_cameras: int):
    """``G^T v`` as ``(X (3, P), T (k, C))`` for row values ``v (r, N)``: two scatter-adds."""
    R = v.shape[0]
    local = jnp.stack([_row_sum([v[k] * coef[q, k] for k in range(R)]) for q in range(coef.shape[0])])
    return _scatter(local[:3], layout.point, num_points), _scatter(local[3:], layout.camera, num_cameras)


def _inverse3(M: jax.Array) -> jax.Array:
    """Inverses of symmetric positive definite blocks ``(3, 3, K)`` by the adjugate, after scaling each block to a
    unit diagonal (so blocks of any scale, and diagonals spanning many orders, keep their digits)."""
    s = [1.0 / jnp.sqrt(M[i, i]) for i in range(3)]
    A = [[M[i, j] * s[i] * s[j] for j in range(3)] for i in range(3)]
    (a, b, c), (_, d, e), (_, _, f) = A
    cof = [
        [d * f - e * e, c * e - b * f, b * e - c * d],
        [c * e - b * f, a * f - c * c, b * c - a * e],
        [b * e - c * d, b * c - a * e, a * d - b * b],
    ]
    inv_det = 1.0 / (a * cof[0][0] + b * cof[1][0] + c * cof[2][0])
    return jnp.stack([jnp.stack([cof[i][j] * inv_det * s[i] * s[j] for j in range(3)]) for i in range(3)])


class Factor(NamedTuple):
    """One factorisation of ``N = G^T D G`` (regularised): what every solve with it needs.

    Attributes:
        D: ``(r, N)`` row weights; coef, layout: the rows.
        U_inv: ``(3, 3, P)`` inverses of the regularised point blocks; W: ``(3, k, N)`` observation blocks;
        Y: ``U_inv[point] W``; chol: lower Cholesky factor of ``S`` (``kC x kC``; ``0 x 0`` with ``"cg"``).
        V_reg: ``(k, k, C)`` the regularised camera blocks; camera_inv: ``(k, k, C)`` inverses of ``S``'s diagonal
            blocks (the ``"cg"`` preconditioner; identities with ``"cholesky"``).
        empty_X, empty_T: ``(P,)``, ``(C,)`` True for identity blocks (no row with weight touches them).
        U, V: the unregularised point and camera blocks (identity where empty), for the refinement's products.
    """

    D: jax.Array
    coef: jax.Array
    layout: Layout
    U_inv: jax.Array
    W: jax.Array
    Y: jax.Array
    chol: jax.Array
    empty_X: jax.Array
    empty_T: jax.Array
    U: jax.Array
    V: jax.Array
    V_reg: jax.Array
    camera_inv: jax.Array


def _outer(a: jax.Array, b: jax.Array, weight: jax.Array) -> jax.Array:
    """``sum_k weight[k] a[i, k] b[j, k]`` as ``(n, m, N)`` for ``a (n, r, N)``, ``b (m, r, N)``, ``weight (r, N)``
    (the weight applied inside each term: a weighted copy of ``a`` would be a ``(n, r, N)`` temporary, 144 MB at a
    million observations)."""
    if max(a.shape[0], b.shape[0]) > 3:
        return jnp.einsum("irn,jrn,rn->ijn", a, b, weight)
    R = a.shape[1]
    term = lambda i, j, k: weight[k] * a[i, k] * b[j, k]  # noqa: E731
    rows, cols = range(a.shape[0]), range(b.shape[0])
    return jnp.stack([jnp.stack([_row_sum([term(i, j, k) for k in range(R)]) for j in cols]) for i in rows])


def _matmul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Blockwise ``a @ b`` for ``(n, l, K)`` and ``(l, m, K)`` blocks."""
    if max(a.shape[0], b.shape[1]) > 3:
        return jnp.einsum("ilK,ljK->ijK", a, b)
    rows, inner, cols = range(a.shape[0]), range(a.shape[1]), range(b.shape[1])
    return jnp.stack([jnp.stack([_row_sum([a[i, k] * b[k, j] for k in inner]) for j in cols]) for i in rows])


def _transpose(a: jax.Array) -> jax.Array:
    """Blockwise transpose of ``(n, m, K)`` blocks."""
    return jnp.swapaxes(a, 0, 1)


def _eye_blocks(count: int, dtype, size: int = 3) -> jax.Array:
    return jnp.broadcast_to(jnp.eye(size, dtype=dtype)[:, :, None], (size, size, count))


def diagonal(blocks: jax.Array) -> jax.Array:
    """``(k, K)``: the diagonals of ``(k, k, K)`` blocks."""
    return jnp.stack([blocks[i, i] for i in range(blocks.shape[0])])


def regularised(blocks: jax.Array, relative: float, floor: jax.Array) -> jax.Array:
    """``blocks + relative diag + floor I`` for ``(k, k, K)`` blocks."""
    eye = jnp.eye(blocks.shape[0], dtype=blocks.dtype)[:, :, None]
    return blocks + eye * (relative * diagonal(blocks) + floor)[None, :, :]


class Blocks(NamedTuple):
    """The blocks of ``N = G^T D G``: ``U (3, 3, P)`` per point, ``V (k, k, C)`` per camera, ``W (3, k, N)`` per
    observation."""

    U: jax.Array
    V: jax.Array
    W: jax.Array


def normal_blocks(coef, layout: Layout, D, num_points: int, num_cameras: int) -> Blocks:
    """The :class:`Blocks` of ``G^T D G`` for rows ``coef (3 + k, r, N)`` (point columns first) and weights
    ``D (r, N)``: three sums of per-observation outer products, two of them scatter-added."""
    a, b = coef[:3], coef[3:]
    U = _blocks_scatter(_outer(a, a, D), layout.point, num_points)
    V = _blocks_scatter(_outer(b, b, D), layout.camera, num_cameras)
    return Blocks(U, V, _outer(a, b, D))


def factor(
    coef, layout: Layout, D, num_points: int, num_cameras: int, relative: float, floor: float, camera_solver="cholesky"
) -> Factor:
    """Factorise ``G^T D G + R``, ``R`` diagonal: ``relative`` times its own diagonal plus ``floor`` times its
    largest diagonal entry (the host ``ipm``'s regularisation); identity blocks where no weighted row touches.
    ``camera_solver`` (static): ``"cholesky"`` or ``"cg"`` (module docstring)."""
    blocks = normal_blocks(coef, layout, D, num_points, num_cameras)
    largest = jnp.max(jnp.stack([jnp.max(diagonal(b)) for b in blocks[:2]]))
    scaled_floor = floor * jnp.maximum(largest, 1e-300)
    U_reg, V_reg = (regularised(b, relative, scaled_floor) for b in blocks[:2])
    return eliminate(coef, layout, D, blocks, U_reg, V_reg, camera_solver)


def eliminate(coef, layout: Layout, D, blocks: Blocks, U_reg, V_reg, camera_solver="cholesky") -> Factor:
    """Factorise ``[[U_reg, W], [W^T, V_reg]]`` (``blocks.W``; ``U_reg``, ``V_reg`` the caller's regularisation of
    ``blocks.U``, ``blocks.V``) by eliminating the points. A block whose unregularised trace is 0 (no weighted row
    touches it) is replaced by the identity in both, so its unknowns solve to 0 for a zero right-hand side.
    ``coef``, ``D``: the rows and weights of ``blocks`` (for :func:`bordered` and the refinement's products);
    ``camera_solver`` (static): ``"cholesky"`` or ``"cg"`` (module docstring)."""
    if camera_solver not in CAMERA_SOLVERS:
        raise ValueError(f"camera_solver must be one of {CAMERA_SOLVERS}, got {camera_solver!r}")
    (U, V, W), (k, _, C) = blocks, blocks.V.shape
    if camera_solver == "cg" and k != 3:
        raise ValueError(f"camera_solver 'cg' takes 3x3 camera blocks (its preconditioner's inverses), got {k}x{k}")
    empty_X, empty_T = (_row_sum(list(diagonal(b))) <= 0 for b in (U, V))

    def identity(empty, b):
        return jnp.where(empty[None, None], _eye_blocks(b.shape[2], b.dtype, b.shape[0]), b)

    U_reg, V_reg, U, V = identity(empty_X, U_reg), identity(empty_T, V_reg), identity(empty_X, U), identity(empty_T, V)
    U_inv = _inverse3(U_reg)
    Y = _matmul(U_inv[:, :, layout.point], W)
    if camera_solver == "cholesky":
        H = _pair_sums(W, Y, layout, lambda block: block, C * C)  # (k * k, C * C): entry (i, j) of block (c, d)
        H = H.reshape(k, k, C, C).transpose(2, 0, 3, 1).reshape(k * C, k * C)
        S = _block_diagonal(V_reg) - (H + H.T)
        chol, camera_inv = jnp.linalg.cholesky(0.5 * (S + S.T)), _eye_blocks(C, U.dtype, k)
    else:  # "cg": only S's camera blocks, the pairs of observations of one point in one camera
        own = _pair_sums(W, Y, layout, lambda block: jnp.where(block // C == block % C, block // C, C), C)
        own = own.reshape(k, k, C)  # the pairs within one camera
        camera = V_reg - (own + _transpose(own))
        chol, camera_inv = jnp.zeros((0, 0), U.dtype), _inverse3(0.5 * (camera + _transpose(camera)))
    return Factor(D, coef, layout, U_inv, W, Y, chol, empty_X, empty_T, U, V, V_reg, camera_inv)


def _pair_sums(W: jax.Array, Y: jax.Array, layout: Layout, target, size: int) -> jax.Array:
    """``(k * k, size)``: the pairs' blocks ``W_a^T Y_b`` (a pair of one observation with itself at half weight)
    summed by ``target(pair_block)``, one chunk of pairs at a time; out-of-range targets are dropped.

    Each unordered pair once: the coupling ``W^T U^-1 W`` is ``H + H^T`` for the sum ``H`` of these blocks (the
    transposed blocks being the pairs' other order). Camera blocks wider than 3 are formed by ``jnp.einsum`` with the
    pairs first and scattered a block (a row of ``k * k``) at a time, which XLA's CPU code runs faster than ``k * k``
    scatters of single entries."""
    k = W.shape[1]
    wide = k > 3

    def chunk(c, total):
        a, b = layout.pair_a[c], layout.pair_b[c]
        half = jnp.where(a == b, 0.5, 1.0)
        if wide:
            pairs = jnp.einsum("lin,ljn->nij", W[:, :, a], Y[:, :, b]) * half[:, None, None]
            return total.at[target(layout.pair_block[c])].add(pairs.reshape(-1, k * k), mode="drop")
        pairs = _matmul(_transpose(W[:, :, a]), Y[:, :, b]) * half
        return total.at[:, target(layout.pair_block[c])].add(pairs.reshape(k * k, -1), mode="drop")

    start = jnp.zeros((size, k * k) if wide else (k * k, size), W.dtype)
    total = jax.lax.fori_loop(0, layout.pair_a.shape[0], chunk, start)
    return total.T if wide else total


def _block_diagonal(blocks: jax.Array) -> jax.Array:
    """The ``(kC, kC)`` matrix with ``blocks (k, k, C)`` on its diagonal (camera ``c``'s rows ``kc .. kc + k - 1``)."""
    k, C = blocks.shape[0], blocks.shape[2]
    eye = jnp.eye(C, dtype=blocks.dtype)
    return (eye[:, None, :, None] * jnp.transpose(blocks, (2, 0, 1))[:, :, None, :]).reshape(k * C, k * C)


def reduced_solve(f: Factor, rX: jax.Array, rT: jax.Array):
    """``(X, T)`` solving the regularised ``N (X, T) = (rX, rT)`` once (no refinement): the camera system
    ``S T = rT - W^T U^-1 rX``, then ``X = U^-1 (rX - W T)`` point by point."""
    P, C = rX.shape[1], rT.shape[1]
    rhs = rT - _scatter(_times(_transpose(f.Y), _gather(rX, f.layout.point)), f.layout.camera, C)
    if f.chol.shape[0]:
        T = jax.scipy.linalg.cho_solve((f.chol, True), rhs.T.reshape(-1)).reshape(C, rhs.shape[0]).T
    else:
        T = _camera_cg(f, rhs)
    X = _times(f.U_inv, rX - _apply_W(f, T, P))
    return X, T


def _times(blocks: jax.Array, v: jax.Array) -> jax.Array:
    """``blocks (n, m, K) @ v (m, K)`` block by block."""
    return jnp.stack([_row_sum([blocks[i, k] * v[k] for k in range(blocks.shape[1])]) for i in range(blocks.shape[0])])


def _apply_W(f: Factor, T: jax.Array, num_points: int) -> jax.Array:
    """``W T`` as ``(3, P)`` for ``T (k, C)``: each observation's block times its camera's ``T``, summed per point."""
    return _scatter(_times(f.W, _gather(T, f.layout.camera)), f.layout.point, num_points)


def _apply_WT(f: Factor, X: jax.Array, num_cameras: int) -> jax.Array:
    """``W^T X`` as ``(k, C)``: each observation's block transposed times its point's ``X``, summed per camera."""
    return _scatter(_times(_transpose(f.W), _gather(X, f.layout.point)), f.layout.camera, num_cameras)


def camera_matvec(f: Factor, T: jax.Array) -> jax.Array:
    """``S T = V_reg T - W^T U^-1 W T`` for ``T (k, C)``, matrix-free: two scatter-adds over the observations."""
    inner = _times(f.U_inv, _apply_W(f, T, f.U_inv.shape[2]))
    return _times(f.V_reg, T) - _apply_WT(f, inner, T.shape[1])


def _camera_cg(f: Factor, rhs: jax.Array) -> jax.Array:
    """``S^-1 rhs`` by block-Jacobi preconditioned conjugate gradients (module docstring); a solve that reaches
    ``CG_MAX_STEPS`` returns its last iterate (the refinement and the interior point's measures judge it)."""
    structure = jax.ShapeDtypeStruct(rhs.shape, rhs.dtype)
    psd = lx.positive_semidefinite_tag
    operator = lx.FunctionLinearOperator(lambda T: camera_matvec(f, T), structure, tags=psd)
    jacobi = lx.FunctionLinearOperator(lambda T: _times(f.camera_inv, T), structure, tags=psd)
    # lineax tests convergence entrywise, |r_i| <= atol + rtol |rhs_i| and |step_i| <= atol + rtol |T_i|: the absolute
    # part keeps zero entries of rhs (the gauge camera's) from holding it back. (Its step test then uses a bound in
    # the right-hand side's units; the residual test is the binding one.)
    scale = jnp.max(jnp.abs(rhs))
    solver = lx.CG(rtol=CG_RTOL, atol=CG_RTOL * scale, max_steps=CG_MAX_STEPS)
    return lx.linear_solve(operator, rhs, solver, options={"preconditioner": jacobi}, throw=False).value


def normal_matvec(f: Factor, X: jax.Array, T: jax.Array):
    """The unregularised ``N (X, T) = (U X + W T, W^T X + V T)`` from its blocks (the identity on the empty ones)."""
    P, C = X.shape[1], T.shape[1]
    return _times(f.U, X) + _apply_W(f, T, P), _times(f.V, T) + _apply_WT(f, X, C)


class Bordered(NamedTuple):
    """The feasibility program's bordered matrix ``[[N, d], [d^T, s]]`` (``theta`` its extra unknown)."""

    factor: Factor
    dX: jax.Array
    dT: jax.Array
    corner: jax.Array
    zX: jax.Array
    zT: jax.Array
    schur: jax.Array


def bordered(f: Factor, corner, corner_regularised, border=None) -> Bordered:
    """Prepare solves with ``[[N, d], [d^T, corner]]``, ``d = G^T border`` (``border (r, N)``, default ``D``:
    ``d = G^T D 1``): ``z = N^-1 d`` and the scalar Schur complement ``corner_regularised - d^T z``, both once per
    factorisation."""
    P, C = f.U_inv.shape[2], f.V_reg.shape[2]
    dX, dT = adjoint(f.coef, f.layout, f.D if border is None else border, P, C)
    zX, zT = solve(f, dX, dT)
    schur = corner_regularised - jnp.vdot(dX, zX) - jnp.vdot(dT, zT)
    return Bordered(f, dX, dT, corner, zX, zT, schur)


def _bordered_once(b: Bordered, rX, rT, r0):
    vX, vT = reduced_solve(b.factor, rX, rT)
    theta = (r0 - jnp.vdot(b.dX, vX) - jnp.vdot(b.dT, vT)) / b.schur
    return vX - theta * b.zX, vT - theta * b.zT, theta


def bordered_solve(b: Bordered, rX, rT, r0, stop_below=0.0):
    """``(X, T, theta)`` solving ``[[N, d], [d^T, corner]] (X, T, theta) = (rX, rT, r0)`` (refined; ``stop_below``
    as in :func:`solve`)."""

    def matvec(X, T, theta):
        NX, NT = normal_matvec(b.factor, X, T)
        return NX + theta * b.dX, NT + theta * b.dT, jnp.vdot(b.dX, X) + jnp.vdot(b.dT, T) + b.corner * theta

    return _refined(rX, rT, r0, solver=lambda *r: _bordered_once(b, *r), matvec=matvec, stop_below=stop_below)


def _plain_solver(f: Factor):
    return lambda rX, rT: reduced_solve(f, rX, rT)


def solve(f: Factor, rX, rT, stop_below=0.0):
    """``(X, T)`` solving ``N (X, T) = (rX, rT)``, refined against the unregularised ``N`` (the refinement also stops
    once the residual's norm is at most ``stop_below``)."""
    return _refined(rX, rT, solver=_plain_solver(f), matvec=lambda X, T: normal_matvec(f, X, T), stop_below=stop_below)


def _refined(*rhs, solver, matvec, stop_below=0.0):
    """Solve by ``solver`` and refine against ``matvec``: at most ``REFINE_STEPS`` steps (the host ``ipm``'s), stopping
    once the residual is ``<= REFINE_TOL`` of the right-hand side (the host ``ipm``'s) or ``<= stop_below``, or a step
    does not lower it (the residual is then at the level of rounding; such a step is not taken)."""
    norm = lambda parts: jnp.sqrt(sum(jnp.vdot(p, p) for p in parts))
    residual = lambda sol: tuple(r - m for r, m in zip(rhs, matvec(*sol)))
    target = jnp.maximum(REFINE_TOL * jnp.maximum(norm(rhs), 1e-300), stop_below)
    first = solver(*rhs)
    first_residual = residual(first)

    def more(carry):
        _, best_norm, _, steps, improved = carry
        return (steps < REFINE_STEPS) & (best_norm > target) & improved

    def step(carry):
        best, best_norm, best_residual, steps, _ = carry
        trial = tuple(s + c for s, c in zip(best, solver(*best_residual)))
        trial_residual = residual(trial)
        trial_norm = norm(trial_residual)
        better = trial_norm < best_norm
        keep = lambda new, old: tuple(jnp.where(better, n, o) for n, o in zip(new, old))
        return (
            keep(trial, best),
            jnp.minimum(trial_norm, best_norm),
            keep(trial_residual, best_residual),
            steps + 1,
            better,
        )

    carry = (first, norm(first_residual), first_residual, 0, jnp.asarray(True))
    return jax.lax.while_loop(more, step, carry)[0]
