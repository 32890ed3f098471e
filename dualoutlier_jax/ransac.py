"""Batched RANSAC in JAX on the problem pytree: the front end for raw matches.

For a dense :class:`~dualoutlier_jax.problems.fractional.Problem` with ``n`` unknowns and ``k``-dimensional
measurements, a minimal sample is ``s = ceil(n / k)`` distinct measurements (4 correspondences for a
homography, 2 views for a triangulated point). Measurement ``i`` has the numerator ``A_i x + b_i``, which
vanishes exactly when its residual does, so the minimal solve is the linear (DLT) system of the sample,

    [A_S | b_S] (x, 1) = 0,

solved directly when ``s k == n`` (the 4-point DLT in the problem's Hartley-normalised chart ``h'_33 = 1``)
and as the right singular vector of the smallest singular value otherwise (linear 2-view triangulation in
homogeneous coordinates), then divided by its last entry. A hypothesis is scored with the same residuals
and threshold as the dual methods: measurement ``i`` is in its consensus set when
``residuals(problem, x)_i <= delta`` (user units) with a positive denominator (the point in front of the
camera, or not sent to infinity by the homography) and the depth bounds holding, when the problem has them.

Hypotheses are drawn in chunks of ``chunk_size`` (each minimal sample by Floyd's algorithm from the
masked-in measurements, with ``jax.random``); the best of a chunk is refitted once (local optimisation, below)
before it is compared with the best so far; after each chunk the number needed for confidence ``p`` is

    N = log(1 - p) / log(1 - w^s),     w = (best consensus size) / (number of measurements),

and the loop (a ``lax.while_loop``, so it jits and vmaps: under ``vmap`` every problem keeps its own count)
stops once ``N`` hypotheses (at least ``min_hypotheses``) or ``max_hypotheses`` are drawn. Local optimisation
(``local_steps > 0``) refits ``x`` linearly to its consensus set (the eigenvector of the smallest eigenvalue of
``sum_i [A_i | b_i]^T [A_i | b_i]`` over the set: the DLT on all of it) and keeps the refit when its consensus
set is larger (or as large with a smaller truncated cost); once per chunk, and ``local_steps`` times at the
end.

:func:`ransac` works on one problem or a batch (vmapped over problems, or ``lax.map`` on CPU, with per-problem
keys); the same key gives the same result, and a batch gives what each problem gives alone with its key.
:func:`ransac_homography` and :func:`ransac_triangulation` build the problem from pixels and return the
model in pixels. :func:`opencv_homography` wraps ``cv2.findHomography`` (optional ``opencv`` extra).
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .problems.fractional import Problem, denominators, depth_violations, residuals
from .status import RANSAC

__all__ = [
    "BATCH_MODES",
    "RansacResult",
    "hypotheses_needed",
    "opencv_homography",
    "ransac",
    "ransac_homography",
    "ransac_triangulation",
    "sample_size",
]


class RansacResult(NamedTuple):
    """What :func:`ransac` returns (jnp arrays; a leading batch axis for a batch).

    Attributes:
        model: the model in the caller's terms: ``x`` for :func:`ransac`, the pixel homography ``H``
            (``dst ~ H src``, unit Frobenius norm) for :func:`ransac_homography`, the point ``X`` for
            :func:`ransac_triangulation`.
        x: the best hypothesis in the problem's parametrisation (after local optimisation, if any).
        inliers: ``(m,)`` bool consensus set of ``x`` (residual ``<= delta``, positive denominator).
        num_inliers: size of the consensus set.
        num_hypotheses: minimal samples drawn (a multiple of ``chunk_size``, at most ``max_hypotheses``).
        hypotheses_needed: ``N`` of the stopping rule at the final inlier ratio.
        status: a :class:`~dualoutlier_jax.status.RANSAC` member: ``converged`` (the confidence was reached),
            ``hypothesis_limit`` (``max_hypotheses`` were drawn first), ``no_consensus`` (no hypothesis had more
            support than its own minimal sample) or ``too_few_measurements`` (fewer than ``s``).
    """

    model: jax.Array
    x: jax.Array
    inliers: jax.Array
    num_inliers: jax.Array
    num_hypotheses: jax.Array
    hypotheses_needed: jax.Array
    status: RANSAC


class _LoopState(NamedTuple):
    key: jax.Array
    x: jax.Array
    count: jax.Array
    cost: jax.Array
    drawn: jax.Array
    needed: jax.Array


def sample_size(problem: Problem) -> int:
    """``s = ceil(n / k)``: measurements in a minimal sample (4 for a homography, 2 for triangulation)."""
    return -(-problem.n // problem.measurement_dim)


def hypotheses_needed(inlier_ratio, sample: int, confidence) -> jax.Array:
    """``log(1 - p) / log(1 - w^s)``: hypotheses for probability ``p`` of one all-inlier sample, at inlier
    ratio ``w`` (``inf`` at ``w = 0``, 1 at ``w = 1``)."""
    w_s = jnp.clip(jnp.asarray(inlier_ratio, jnp.float64), 0.0, 1.0) ** sample
    all_clean = w_s >= 1.0
    log_miss = jnp.log1p(-jnp.where(all_clean, 0.5, w_s))
    needed = jnp.where(w_s <= 0.0, jnp.inf, jnp.log1p(-confidence) / jnp.where(log_miss < 0.0, log_miss, -1e-300))
    return jnp.where(all_clean, 1.0, jnp.ceil(needed))


def _floyd_samples(key: jax.Array, num_valid: jax.Array, count: int, size: int) -> jax.Array:
    """``(count, size)``: each row ``size`` distinct integers in ``[0, num_valid)``, uniform over subsets
    (Floyd's algorithm: step ``i`` draws ``t`` in ``[0, num_valid - size + i]`` and takes ``t``, or the top
    value when ``t`` is already chosen)."""
    tops = num_valid - size + jnp.arange(size, dtype=jnp.int32)
    draws = jax.random.randint(key, (count, size), 0, jnp.maximum(tops + 1, 1)[None, :], dtype=jnp.int32)
    chosen = jnp.full((count, size), -1, dtype=jnp.int32)
    for i in range(size):
        seen = jnp.any(chosen == draws[:, i : i + 1], axis=1)
        chosen = chosen.at[:, i].set(jnp.where(seen, tops[i], draws[:, i]))
    return chosen


def _minimal_solve(problem: Problem, sample: jax.Array) -> jax.Array:
    """``x`` with ``[A_S | b_S] (x, 1) = 0`` on the sample: a direct solve when square, else the smallest
    right singular vector (divided by its last entry)."""
    n = problem.n
    A = problem.A[sample].reshape(-1, n)
    b = problem.b[sample].reshape(-1)
    if A.shape[0] == n:
        return jnp.linalg.solve(A, -b)
    M = jnp.concatenate([A, b[:, None]], axis=1)
    _, _, vt = jnp.linalg.svd(M, full_matrices=True)
    z = vt[-1]
    return z[:n] / z[n]


def _consensus(problem: Problem, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(inliers, cost)``: the consensus set of ``x`` and its truncated cost ``sum min(r, delta)`` (ties)."""
    res = residuals(problem, x)
    delta = problem.delta_user
    ok = problem.mask & (res <= delta) & (denominators(problem, x) > 0)
    if problem.has_depth:
        ok = ok & (depth_violations(problem, x) <= 0)
    ok = ok & jnp.all(jnp.isfinite(x))
    cost = jnp.sum(jnp.where(problem.mask, jnp.where(ok, res, delta), 0.0))
    return ok, cost


def _is_better(count, cost, best_count, best_cost) -> jax.Array:
    return (count > best_count) | ((count == best_count) & (cost < best_cost))


def _linear_refit(problem: Problem, inliers: jax.Array) -> jax.Array:
    """Least-squares ``[A_i | b_i] (x, 1) ~ 0`` over the consensus set (the DLT on all its members)."""
    n = problem.n
    M = jnp.concatenate([problem.A, problem.b[..., None]], axis=-1).reshape(-1, n + 1)
    weight = jnp.repeat(inliers.astype(M.dtype), problem.measurement_dim)
    _, vectors = jnp.linalg.eigh((M * weight[:, None]).T @ M)
    z = vectors[:, 0]
    return z[:n] / z[n]


@partial(jax.jit, static_argnames=("chunk_size", "max_hypotheses", "min_hypotheses", "local_steps"))
def _ransac_one(
    problem: Problem,
    key: jax.Array,
    confidence: jax.Array,
    *,
    chunk_size: int,
    max_hypotheses: int,
    min_hypotheses: int,
    local_steps: int,
) -> RansacResult:
    s = sample_size(problem)
    mask = problem.mask
    num_valid = jnp.sum(mask).astype(jnp.int32)
    valid_order = jnp.argsort(~mask, stable=True).astype(jnp.int32)  # masked-in measurements first

    def hypothesis(sample):
        x = _minimal_solve(problem, valid_order[sample])
        inliers, cost = _consensus(problem, x)
        return x, jnp.sum(inliers, dtype=jnp.int32), cost

    def refine(_, carry):
        x, count, cost = carry
        inliers, _ = _consensus(problem, x)
        candidate = _linear_refit(problem, inliers)
        new_inliers, new_cost = _consensus(problem, candidate)
        new_count = jnp.sum(new_inliers, dtype=jnp.int32)
        better = _is_better(new_count, new_cost, count, cost)
        return (
            jnp.where(better, candidate, x),
            jnp.where(better, new_count, count),
            jnp.where(better, new_cost, cost),
        )

    def body(state: _LoopState) -> _LoopState:
        key, chunk_key = jax.random.split(state.key)
        xs, counts, costs = jax.vmap(hypothesis)(_floyd_samples(chunk_key, num_valid, chunk_size, s))
        # best of the chunk: most inliers, then lowest truncated cost; one local refit of it (LO-RANSAC)
        best = jnp.lexsort((costs, -counts))[0]
        candidate = (xs[best], counts[best], costs[best])
        if local_steps:
            candidate = refine(0, candidate)
        better = _is_better(candidate[1], candidate[2], state.count, state.cost)
        x = jnp.where(better, candidate[0], state.x)
        count = jnp.where(better, candidate[1], state.count)
        cost = jnp.where(better, candidate[2], state.cost)
        needed = hypotheses_needed(count / jnp.maximum(num_valid, 1), s, confidence)
        return _LoopState(key, x, count, cost, state.drawn + chunk_size, needed)

    def cond(state: _LoopState) -> jax.Array:
        target = jnp.maximum(state.needed, min_hypotheses)
        return (state.drawn < max_hypotheses) & (state.drawn < target) & (num_valid >= s)

    start = _LoopState(
        key=key,
        x=jnp.zeros(problem.n),
        count=jnp.asarray(-1, jnp.int32),
        cost=jnp.asarray(jnp.inf),
        drawn=jnp.asarray(0, jnp.int32),
        needed=jnp.asarray(jnp.inf),
    )
    state = jax.lax.while_loop(cond, body, start)
    x = state.x
    if local_steps:
        x, _, _ = jax.lax.fori_loop(0, local_steps, refine, (x, state.count, state.cost))
    inliers, _ = _consensus(problem, x)
    count = jnp.sum(inliers, dtype=jnp.int32)
    needed = hypotheses_needed(count / jnp.maximum(num_valid, 1), s, confidence)
    status = RANSAC.where(state.drawn >= needed, RANSAC.converged, RANSAC.hypothesis_limit)
    status = RANSAC.where(count <= s, RANSAC.no_consensus, status)
    status = RANSAC.where(num_valid < s, RANSAC.too_few_measurements, status)
    inliers = inliers & (num_valid >= s)
    return RansacResult(x, x, inliers, jnp.sum(inliers, dtype=jnp.int32), state.drawn, needed, status)


BATCH_MODES = ("auto", "vmap", "map")


@partial(jax.jit, static_argnames=("mode", "chunk_size", "max_hypotheses", "min_hypotheses", "local_steps"))
def _ransac_batch(problem: Problem, keys: jax.Array, confidence: jax.Array, *, mode: str, **config) -> RansacResult:
    """:func:`_ransac_one` over a batch in one compiled program: ``vmap`` (every problem in lock step, so the
    batch runs as many chunks as its slowest problem) or ``lax.map`` (one problem after the other, each
    stopping on its own; the hypotheses of a chunk are still vmapped)."""
    one = lambda args: _ransac_one(args[0], args[1], confidence, **config)  # noqa: E731
    if mode == "vmap":
        return jax.vmap(lambda prob, key: one((prob, key)))(problem, keys)
    return jax.lax.map(one, (problem, keys))


def _check_confidence(confidence) -> float:
    try:
        value = float(confidence)
    except (TypeError, ValueError) as err:
        raise ValueError(f"confidence must be a number in (0, 1), got {confidence!r}") from err
    if not (0.0 < value < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    return value


def _check_positive_int(value, name: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _as_keys(key, seed, batch: int | None) -> jax.Array:
    """A PRNG key (``batch is None``) or ``batch`` keys: ``key`` itself when it has the batch shape, else
    split from ``key`` (or from ``jax.random.key(seed)`` when ``key`` is None)."""
    if key is None:
        key = jax.random.key(int(seed))
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    typed = jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
    if not typed:
        key = jax.random.wrap_key_data(jnp.asarray(key, jnp.uint32))
    if batch is None:
        if key.shape != ():
            raise ValueError(f"key must be a single PRNG key for a single problem, got shape {key.shape}")
        return key
    if key.shape == ():
        return jax.random.split(key, batch)
    if key.shape != (batch,):
        raise ValueError(f"key must be one PRNG key or {batch} keys for a batch of {batch}, got shape {key.shape}")
    return key


def ransac(
    problem: Problem,
    key=None,
    *,
    seed: int = 0,
    confidence: float = 0.999,
    max_hypotheses: int = 10_000,
    min_hypotheses: int = 0,
    chunk_size: int = 64,
    local_steps: int = 3,
    batch_mode: str = "auto",
) -> RansacResult:
    """RANSAC on a dense problem (or a batch of them): the hypothesis with the largest consensus set.

    Args:
        problem: a single problem or a batch (leading axis); must be dense (``q == n``), with ``k s >= n``.
        key: a ``jax.random`` key (typed or raw); for a batch one key (split per problem) or one per problem.
            None: ``jax.random.key(seed)``.
        seed: the seed used when ``key`` is None.
        confidence: ``p`` in the stopping rule, in ``(0, 1)``.
        max_hypotheses: hard limit on minimal samples (rounded up to a multiple of ``chunk_size``).
        min_hypotheses: draw at least this many (0: stop as soon as the rule allows).
        chunk_size: hypotheses drawn and scored together (vmapped) between two stopping tests.
        local_steps: linear refits of the best hypothesis on its consensus set (0: none).
        batch_mode: for a batch, ``"vmap"`` (all problems in lock step), ``"map"`` (``lax.map``, each problem
            stops on its own) or ``"auto"`` (``map`` on CPU, ``vmap`` on accelerators). The results are the same.

    Returns:
        :class:`RansacResult` with ``model = x``; for a batch every field has a leading axis.

    Raises:
        ValueError: on a non-dense problem, ``confidence`` outside ``(0, 1)`` or non-positive counts.
    """
    if not isinstance(problem, Problem):
        raise ValueError(f"problem must be a Problem, got {type(problem).__name__}")
    if not problem.dense:
        raise ValueError("problem: RANSAC needs a dense problem (every measurement on all n unknowns)")
    if len(problem.batch_shape) > 1:
        raise ValueError(f"problem: at most one batch axis, got batch shape {problem.batch_shape}")
    confidence = _check_confidence(confidence)
    chunk_size = _check_positive_int(chunk_size, "chunk_size")
    max_hypotheses = _check_positive_int(max_hypotheses, "max_hypotheses")
    min_hypotheses = _check_positive_int(min_hypotheses, "min_hypotheses", minimum=0)
    local_steps = _check_positive_int(local_steps, "local_steps", minimum=0)
    max_hypotheses = chunk_size * math.ceil(max_hypotheses / chunk_size)
    config = dict(
        chunk_size=chunk_size, max_hypotheses=max_hypotheses, min_hypotheses=min_hypotheses, local_steps=local_steps
    )
    p = jnp.asarray(confidence)
    if batch_mode not in BATCH_MODES:
        raise ValueError(f"batch_mode must be one of {BATCH_MODES}, got {batch_mode!r}")
    if problem.batch_shape:
        if batch_mode == "auto":
            batch_mode = "map" if jax.default_backend() == "cpu" else "vmap"
        keys = _as_keys(key, seed, problem.batch_shape[0])
        return _ransac_batch(problem, keys, p, mode=batch_mode, **config)
    return _ransac_one(problem, _as_keys(key, seed, None), p, **config)


def _check_count(points: np.ndarray, name: str, minimum: int, what: str) -> None:
    if points.shape[0] < minimum:
        raise ValueError(f"{name}: RANSAC needs at least {minimum} {what}, got {points.shape[0]}")


def ransac_homography(
    src,
    dst,
    delta,
    *,
    norm: str = "linf",
    key=None,
    seed: int = 0,
    confidence: float = 0.999,
    max_hypotheses: int = 10_000,
    chunk_size: int = 64,
    local_steps: int = 3,
) -> tuple[RansacResult, Problem]:
    """RANSAC for ``dst ~ H src`` (pixels) with the residual of
    :func:`~dualoutlier_jax.problems.homography.homography_problem` (``norm``, threshold ``delta`` px).

    Returns ``(result, problem)``: ``result.model`` is ``H`` (unit Frobenius norm, ``H_33 >= 0``) and
    ``problem`` is the homography problem the consensus set refers to.

    Raises:
        ValueError: fewer than 4 correspondences (``src``), ``delta <= 0``, ``confidence`` outside
            ``(0, 1)``, or anything :func:`homography_problem` rejects (it needs ``n + 1 = 9`` matches).
    """
    from .problems.homography import homography_from_x, homography_problem
    from .problems.normalise import as_finite_array, check_delta

    src = as_finite_array(src, "src", (None, 2))
    dst = as_finite_array(dst, "dst", (None, 2))
    _check_count(src, "src", 4, "correspondences for a homography")
    delta = check_delta(delta)
    _check_confidence(confidence)
    problem = homography_problem(src, dst, delta, norm=norm)
    result = ransac(
        problem,
        key,
        seed=seed,
        confidence=confidence,
        max_hypotheses=max_hypotheses,
        chunk_size=chunk_size,
        local_steps=local_steps,
    )
    H = homography_from_x(problem, result.x)
    H = H / jnp.linalg.norm(H)
    H = jnp.where(H[2, 2] < 0, -H, H)
    return result._replace(model=H), problem


def ransac_triangulation(
    cameras,
    points,
    delta,
    *,
    norm: str = "linf",
    key=None,
    seed: int = 0,
    confidence: float = 0.999,
    max_hypotheses: int = 10_000,
    chunk_size: int = 64,
    local_steps: int = 3,
) -> tuple[RansacResult, Problem]:
    """RANSAC for one 3D point seen in ``m`` cameras (2-view linear triangulation per sample), with the
    residual of :func:`~dualoutlier_jax.problems.triangulation.triangulation_problem`.

    Returns ``(result, problem)`` with ``result.model`` the point ``X`` (world coordinates).

    Raises:
        ValueError: fewer than 2 views (``cameras``), ``delta <= 0``, ``confidence`` outside ``(0, 1)``,
            or anything :func:`triangulation_problem` rejects (it needs ``n + 1 = 4`` views).
    """
    from .problems.normalise import as_finite_array, check_delta
    from .problems.triangulation import triangulation_problem

    cameras = as_finite_array(cameras, "cameras", (None, 3, 4))
    _check_count(cameras, "cameras", 2, "views to triangulate a point")
    delta = check_delta(delta)
    _check_confidence(confidence)
    problem = triangulation_problem(cameras, points, delta, norm=norm)
    result = ransac(
        problem,
        key,
        seed=seed,
        confidence=confidence,
        max_hypotheses=max_hypotheses,
        chunk_size=chunk_size,
        local_steps=local_steps,
    )
    return result._replace(model=result.x), problem


OPENCV_METHODS = ("magsac", "ransac")


def opencv_homography(
    src, dst, delta, *, method: str = "magsac", confidence: float = 0.999, max_hypotheses: int = 10_000
) -> tuple[np.ndarray | None, np.ndarray]:
    """``cv2.findHomography`` (``cv2.USAC_MAGSAC`` or ``cv2.RANSAC``) for ``dst ~ H src`` at threshold
    ``delta`` px (OpenCV's own residual: the Euclidean transfer error in ``dst``; MAGSAC++ reads the threshold
    as its maximum noise scale). Needs the ``opencv`` extra, imported only here.

    Returns ``(H, inliers)``: ``H`` with unit Frobenius norm and ``H_33 >= 0`` (None when OpenCV finds none)
    and OpenCV's inlier mask.

    Raises:
        ImportError: without OpenCV, naming the extra to install.
        ValueError: on bad input (fewer than 4 matches, ``delta <= 0``, ``confidence`` outside ``(0, 1)``).
    """
    from .problems.normalise import as_finite_array, check_delta

    try:
        import cv2
    except ImportError as err:
        raise ImportError(
            "opencv_homography needs OpenCV: pip install 'dualoutlier_jax[opencv]' (opencv-python-headless)"
        ) from err
    src = as_finite_array(src, "src", (None, 2))
    dst = as_finite_array(dst, "dst", (None, 2))
    if src.shape[0] != dst.shape[0]:
        raise ValueError(f"src and dst must have the same length, got {src.shape[0]} and {dst.shape[0]}")
    _check_count(src, "src", 4, "correspondences for a homography")
    delta = check_delta(delta)
    confidence = _check_confidence(confidence)
    if method not in OPENCV_METHODS:
        raise ValueError(f"method must be one of {OPENCV_METHODS}, got {method!r}")
    flag = cv2.USAC_MAGSAC if method == "magsac" else cv2.RANSAC
    H, mask = cv2.findHomography(
        src.astype(np.float64),
        dst.astype(np.float64),
        flag,
        ransacReprojThreshold=delta,
        maxIters=int(max_hypotheses),
        confidence=confidence,
    )
    if H is None:
        return None, np.zeros(src.shape[0], bool)
    H = np.asarray(H, np.float64)
    H = H / np.linalg.norm(H)
    if H[2, 2] < 0:
        H = -H
    return H, np.asarray(mask, bool).reshape(-1)
