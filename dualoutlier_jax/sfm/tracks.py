"""Per-track triangulation at fixed cameras: one small problem per point, solved as a batch.

On the known-rotation problem (:mod:`~dualoutlier_jax.problems.known_rotation`) observation ``k`` of point ``j`` in
camera ``i`` has the rows ``||A_k (X_j, t_i)||_inf <= delta c_k^T (X_j, t_i)`` and the depth bounds
``lower <= c_k^T (X_j, t_i) <= upper``, all in the problem's internal units. With the translations ``t`` held at a
given ``x`` these become, for the point alone (``n = 3``),

    ||A_k[:, :3] X_j + b_k||_inf <= delta (c_k[:3]^T X_j + d_k),   b_k = A_k[:, 3:] t_i,  d_k = c_k[3:]^T t_i,

with the same ``delta``, depth bounds, depth weight and residual scale (pixels). So a residual of a track problem
at ``X_j`` *is* the known-rotation residual at ``x`` with ``X_j`` put in: no re-normalisation, no rounding of the
cameras. :func:`track_batch` builds these problems for chosen points as one padded batch (dense, ``n = 3``, one
observation per padded slot; padding is masked) and :func:`solve_tracks` runs Algorithm 2
(:func:`~dualoutlier_jax.algorithms.l1.l1`) or Algorithm 1
(:func:`~dualoutlier_jax.algorithms.iterated_dual.iterated_dual`) on it in chunks of a fixed size, so each chunk
shape compiles once, or, through :func:`joint_problem`, as one block-sparse program whose unknowns are all the
tracks' points (the tracks do not share a column, so its L1 optimum is every track's own), solved by any host backend
of :func:`~dualoutlier_jax.algorithms.entry.remove_outliers` (the sparse interior point by default: no compile).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..algorithms.backends import solves
from ..algorithms.entry import remove_outliers
from ..algorithms.iterated_dual import iterated_dual
from ..algorithms.l1 import l1
from ..problems.fractional import Problem, assemble_problem
from ..solvers.settings import PDHG
from ..status import RESULTS

TRACK_METHODS = ("l1", "iterated-dual")


class TrackBatch(NamedTuple):
    """Padded per-track problems (numpy leaves, ``B`` tracks of at most ``L`` observations).

    Attributes:
        points: ``(B,)`` the point of each track.
        obs: ``(B, L)`` the known-rotation observation in each slot, ``-1`` for padding.
        A, b, c, d: ``(B, L, 2, 3)``, ``(B, L, 2)``, ``(B, L, 3)``, ``(B, L)``: the rows of the module docstring.
        mask, residual_scale, depth_lower, depth_upper: ``(B, L)``, as in
            :class:`~dualoutlier_jax.problems.fractional.Problem`.
    """

    points: np.ndarray
    obs: np.ndarray
    A: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    mask: np.ndarray
    residual_scale: np.ndarray
    depth_lower: np.ndarray
    depth_upper: np.ndarray


def _slots(point_idx: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``(B, L)`` observation indices of each chosen point's track (in observation order), ``-1`` padded."""
    chosen = np.zeros(int(point_idx.max()) + 1, bool)
    chosen[points] = True
    obs = np.flatnonzero(chosen[point_idx])
    obs = obs[np.argsort(point_idx[obs], kind="stable")]
    row = np.searchsorted(points, point_idx[obs])
    starts = np.searchsorted(point_idx[obs], points)
    col = np.arange(obs.size) - starts[row]
    length = np.bincount(row, minlength=points.size)
    slots = np.full((points.size, max(int(length.max(initial=1)), 1)), -1, np.int64)
    slots[row, col] = obs
    return slots


def track_batch(problem: Problem, x, point_idx, points) -> TrackBatch:
    """The track problems of ``points`` (sorted unique point indices) at the translations of ``x``.

    Args:
        problem: a single ``linf`` or ``l2`` known-rotation problem.
        x: ``(n,)`` a point of it; only its translation block is used.
        point_idx: ``(N,)`` the point of each observation (as given to the builder).
        points: the points whose tracks to build (sorted, unique).
    """
    points = np.asarray(points, np.int64)
    slots = _slots(np.asarray(point_idx), points)
    host = jax.device_get(problem)
    x = np.asarray(x, np.float64)
    A, c, cols = np.asarray(host.A), np.asarray(host.c), np.asarray(host.cols)
    t = x[cols[:, 3:]]  # camera 0's columns point at column 0 with zero coefficients
    b = np.einsum("nkq,nq->nk", A[:, :, 3:], t) + np.asarray(host.b)
    d = np.einsum("nq,nq->n", c[:, 3:], t) + np.asarray(host.d)
    real = slots >= 0
    take = np.where(real, slots, 0)

    def gather(values, fill):
        out = values[take]
        return np.where(real.reshape(real.shape + (1,) * (out.ndim - 2)), out, fill)

    return TrackBatch(
        points=points,
        obs=slots,
        A=gather(A[:, :, :3], 0.0),
        b=gather(b, 0.0),
        c=gather(c[:, :3], 0.0),
        d=gather(d, 1.0),
        mask=real,
        residual_scale=gather(np.asarray(host.residual_scale), 1.0),
        depth_lower=gather(np.asarray(host.depth_lower), 0.0),
        depth_upper=gather(np.asarray(host.depth_upper), 1.0),
    )


def batch_problem(problem: Problem, tracks: TrackBatch, rows: slice) -> Problem:
    """The batched :class:`Problem` of ``tracks[rows]`` (dense, ``n = 3``), sharing ``problem``'s threshold, norm,
    depth rows and depth weight."""
    size, length = tracks.mask[rows].shape
    dtype = jnp.asarray(problem.A).dtype
    full = lambda value: jnp.full((size,), value, dtype)  # noqa: E731
    return Problem(
        A=jnp.asarray(tracks.A[rows], dtype),
        b=jnp.asarray(tracks.b[rows], dtype),
        c=jnp.asarray(tracks.c[rows], dtype),
        d=jnp.asarray(tracks.d[rows], dtype),
        cols=jnp.broadcast_to(jnp.arange(3, dtype=jnp.int32), (size, length, 3)),
        mask=jnp.asarray(tracks.mask[rows]),
        delta=full(problem.delta),
        residual_scale=jnp.asarray(tracks.residual_scale[rows], dtype),
        depth_lower=jnp.asarray(tracks.depth_lower[rows], dtype),
        depth_upper=jnp.asarray(tracks.depth_upper[rows], dtype),
        depth_weight=full(problem.depth_weight),
        aux={},
        n=3,
        norm=problem.norm,
        dense=True,
        has_depth=problem.has_depth,
        kind="track",
    )


def joint_problem(problem: Problem, tracks: TrackBatch) -> Problem:
    """All of ``tracks`` as one block-sparse :class:`Problem` on ``n = 3 B`` unknowns (track ``b``'s point in
    columns ``3 b .. 3 b + 2``), the padding dropped, with ``problem``'s threshold, norm, depth rows and weight."""
    row, slot = np.nonzero(tracks.mask)
    take = lambda a: a[row, slot]  # noqa: E731
    return assemble_problem(
        take(tracks.A),
        take(tracks.b),
        take(tracks.c),
        take(tracks.d),
        delta=np.asarray(problem.delta),
        norm=problem.norm,
        kind="track",
        cols=3 * row[:, None] + np.arange(3),
        n=3 * tracks.points.size,
        residual_scale=take(tracks.residual_scale),
        depth_lower=take(tracks.depth_lower) if problem.has_depth else None,
        depth_upper=take(tracks.depth_upper) if problem.has_depth else None,
        depth_weight=np.asarray(problem.depth_weight),
    )


def solve_joint(problem: Problem, tracks: TrackBatch, method: str = "l1", backend="ipm", *, fallback=None):
    """Every track problem at once through :func:`joint_problem` and
    :func:`~dualoutlier_jax.algorithms.entry.remove_outliers` (``method`` and ``backend`` as there; ``fallback``
    replaces a backend that does not take the joint problem, :func:`~dualoutlier_jax.algorithms.backends.solves`).
    Returns ``(X (B, 3), certified)``: the points and whether the run certified its removal (one verdict for all)."""
    if method not in TRACK_METHODS:
        raise ValueError(f"track method must be one of {TRACK_METHODS}, got {method!r}")
    joint = joint_problem(problem, tracks)
    if fallback is not None and not solves(backend, joint):
        backend = fallback
    result = remove_outliers(joint, method, backend)
    return np.asarray(result.x, np.float64).reshape(-1, 3), bool(result.certified)


def _padded(tracks: TrackBatch, size: int) -> TrackBatch:
    """``tracks`` grown to ``size`` members by repeating the first (their answers are dropped)."""
    extra = size - tracks.points.size
    if extra <= 0:
        return tracks
    return TrackBatch(*(np.concatenate([a, np.repeat(a[:1], extra, axis=0)]) for a in tracks))


def solve_tracks(problem: Problem, tracks: TrackBatch, method: str = "l1", solver: PDHG | None = None, chunk=256):
    """Solve every track problem with ``method`` (``"l1"``: Algorithm 2, ``"iterated-dual"``: Algorithm 1), ``chunk``
    tracks per compiled call (the last chunk padded by repeats, so one shape compiles once).

    Returns:
        ``(X, ok)``: ``(B, 3)`` the re-solved points (internal units, as in ``x``) and ``(B,)`` whether the traced
        run ended ``certified`` (else ``approximate``, or a failure whose point the caller's consistency check
        still judges: nothing here is trusted without it).
    """
    if method not in TRACK_METHODS:
        raise ValueError(f"track method must be one of {TRACK_METHODS}, got {method!r}")
    if int(chunk) < 1:
        raise ValueError(f"chunk must be a positive integer, got {chunk!r}")
    solver = PDHG() if solver is None else solver
    run = l1 if method == "l1" else iterated_dual
    count = tracks.points.size
    X, ok = np.zeros((count, 3)), np.zeros(count, bool)
    for start in range(0, count, int(chunk)):
        stop = min(start + int(chunk), count)
        part = _padded(TrackBatch(*(a[start:stop] for a in tracks)), int(chunk))
        removal = jax.block_until_ready(run(batch_problem(problem, part, slice(None)), solver))
        X[start:stop] = np.asarray(removal.x)[: stop - start]
        ok[start:stop] = np.asarray(jax.device_get(removal.status) == RESULTS.certified)[: stop - start]
    return X, ok
