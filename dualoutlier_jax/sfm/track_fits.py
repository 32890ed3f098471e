"""Per-track point fits at fixed camera translations, for ``l1-readmit`` (:mod:`.readmit`): weighted least squares
of a track's numerators (its reprojection errors to first order), Cauchy's robust cost and its reweighted fit, and the
search over pair fits that both step 3's seeds and step 5's choice use.

A track batch is :func:`~dualoutlier_jax.sfm.tracks.track_batch`'s: ``B`` tracks of at most ``L`` slots, the rows of
slot ``k`` of track ``b`` being ``A_k X + b_k`` (numerator, internal units) and ``c_k^T X + d_k`` (depth). ``joint``
is :func:`~dualoutlier_jax.sfm.tracks.joint_problem`'s block-sparse problem of the batch on the host
(:func:`~dualoutlier_jax.problems.fractional.host_copy`), in the norm its residuals are to be measured in.
"""

from __future__ import annotations

import numpy as np

from ..problems.fractional import Problem, depth_violations, residuals
from ..solvers.certificates import depth_tolerance
from .tracks import TrackBatch


def _measured(host: Problem, x) -> tuple[np.ndarray, np.ndarray | None]:
    """Residuals (pixels) and depth violations (None without depth rows) of a :func:`host_copy` at ``x``."""
    x = np.asarray(x, np.float64)
    return residuals(host, x, np), depth_violations(host, x, np) if host.has_depth else None


def track_least_squares(tracks: TrackBatch, w: np.ndarray) -> np.ndarray:
    """``(B, 3)``: every track's ``argmin_X sum_k w_k ||A_k X + b_k||^2`` (``w (B, L)``): the normal equations solved
    directly where ``det M >= 1e-12 (tr M / 3)^3`` (condition up to about 1e12), by the pseudo-inverse elsewhere (where
    the weighted observations do not fix ``X``); the direct solve is an order of magnitude faster than the batched
    pseudo-inverse's SVD."""
    M = np.einsum("bl,blkq,blkr->bqr", w, tracks.A, tracks.A)
    r = np.einsum("bl,blkq,blk->bq", w, tracks.A, tracks.b)
    with np.errstate(invalid="ignore", over="ignore"):
        det, size = np.linalg.det(M), np.trace(M, axis1=1, axis2=2) / 3.0
        direct = np.isfinite(det) & (size > 0) & (det >= 1e-12 * size**3)
    X = np.empty(r.shape)
    X[direct] = -np.linalg.solve(M[direct], r[direct][..., None])[..., 0]
    X[~direct] = -np.einsum("bqr,br->bq", np.linalg.pinv(M[~direct]), r[~direct])
    return X


def _refit(tracks: TrackBatch, X: np.ndarray, keep: np.ndarray, steps: int) -> np.ndarray:
    """Step 3 for every track: ``argmin_X sum_{k in keep} ||A_k X + b_k||^2 / den_k^2`` with ``den_k`` from the
    previous iterate (``steps`` times); a track with fewer than 2 kept observations keeps ``X``."""
    X = np.array(X, dtype=np.float64, copy=True)
    for _ in range(steps):
        X = _weighted_step(tracks, X, keep.astype(np.float64))
    return X


def _weighted_step(tracks: TrackBatch, X: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Every track's ``argmin_X sum_k w_k ||A_k X + b_k||^2 / den_k^2`` (``den_k`` at ``X``, slots with ``den_k <= 0``
    left out); ``X`` where fewer than 2 slots have weight or the fit is not finite."""
    den = np.einsum("blq,bq->bl", tracks.c, X) + tracks.d
    w = np.where(tracks.mask & (den > 0), w, 0.0)
    new = track_least_squares(tracks, w / np.where(den > 0, den, 1.0) ** 2)
    usable = ((w > 0).sum(axis=1) >= 2) & np.all(np.isfinite(new), axis=1)
    return np.where(usable[:, None], new, X)


def _pair_slots(length: np.ndarray, width: int, pairs: int, seed: int = 0) -> np.ndarray:
    """``(B, Q, 2)`` slot pairs per track: all ``L (L - 1) / 2`` pairs of the ``width`` slots when that is at most
    ``pairs`` (pairs past a track's length repeat its first pair), else ``pairs`` pairs drawn uniformly (seeded)."""
    if width * (width - 1) // 2 <= pairs:
        i, j = np.triu_indices(width, k=1)
        both = np.stack([i, j], axis=1)[None].repeat(length.size, axis=0)
        return np.where((both[..., 1:] < length[:, None, None]), both, np.array([0, 1]))
    rng = np.random.default_rng(seed)
    i = np.floor(rng.random((length.size, pairs)) * length[:, None]).astype(np.int64)
    j = (i + 1 + np.floor(rng.random((length.size, pairs)) * (length[:, None] - 1)).astype(np.int64)) % length[:, None]
    return np.stack([i, j], axis=2)


def _best_pair_fit(tracks: TrackBatch, X: np.ndarray, settings, refine, score) -> np.ndarray:
    """Per track, of ``X`` and each pair fit (the point fitted to a pair of its observations by :func:`_refit`, then
    ``refine(X)``), the one of lowest ``score(X) (B,)``; the earlier one on ties."""
    length = tracks.mask.sum(axis=1)
    slots = _pair_slots(length, tracks.mask.shape[1], settings.pairs)
    rows = np.arange(length.size)[:, None]
    best, low = np.array(X, copy=True), score(X)
    for q in range(slots.shape[1]):
        keep = np.zeros(tracks.mask.shape, bool)
        keep[rows, slots[:, q]] = True
        candidate = refine(_refit(tracks, X, keep, settings.irls_steps))
        new = score(candidate)
        better = new < low
        best[better], low[better] = candidate[better], new[better]
    return best


def _track_residuals(problem: Problem, tracks: TrackBatch, X: np.ndarray, rtol: float, joint) -> np.ndarray:
    """``(B, L)`` residuals (pixels) of every slot at its track's point ``X (B, 3)``; ``inf`` where a slot leaves its
    depth bounds or is not finite, 0 on padding."""
    res, violation = _measured(joint, X.reshape(-1))
    ok = np.isfinite(res)
    if violation is not None:
        ok &= violation <= depth_tolerance(problem, rtol)
    out = np.zeros(tracks.mask.shape)
    out[tracks.mask] = np.where(ok, res, np.inf)
    return out


def cauchy_cost(problem: Problem, tracks: TrackBatch, X: np.ndarray, scale: float, rtol: float, joint) -> np.ndarray:
    """``(B,)``: each track's ``sum_k log(1 + (r_k / scale)^2)`` at its point ``X (B, 3)`` (``r_k`` in pixels; a slot
    outside its depth bounds costs as much as ``r_k = 1e3 scale``)."""
    r = np.minimum(_track_residuals(problem, tracks, X, rtol, joint), 1e3 * scale)
    return np.sum(np.where(tracks.mask, np.log1p((r / scale) ** 2), 0.0), axis=1)


def _robust_refit(problem, tracks: TrackBatch, X: np.ndarray, scale: float, steps: int, rtol: float, joint):
    """``steps`` reweightings of every track's point by :func:`_weighted_step` with Cauchy's weights ``1 / (1 + (r_k /
    scale)^2)`` (``r_k`` at the previous point; 0 outside the depth bounds)."""
    X = np.array(X, dtype=np.float64, copy=True)
    for _ in range(steps):
        r = _track_residuals(problem, tracks, X, rtol, joint)
        X = _weighted_step(tracks, X, np.where(np.isfinite(r), 1.0 / (1.0 + (np.minimum(r, 1e150) / scale) ** 2), 0.0))
    return X
