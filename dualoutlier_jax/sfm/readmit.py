"""``l1-readmit``: Algorithm 2, then per-track re-admission at the cameras of its solution, certified at one ``x``.

Algorithm 2 on a known-rotation problem with gross outliers removes many good observations:
its slack ``|num| - delta den`` is cheapest where the depths ``den`` are small, so the program shrinks the scene
onto the lower depth bound (good observations then violate their depth rows) and drags points towards the camera
of an outlier of their track (their other observations then leave their cones). The camera translations of its
solution stay good: each camera holds many observations. So, with the translations fixed:

1. **Gauge.** ``x -> lambda x`` changes no residual and multiplies every depth by ``lambda``. ``lambda`` is the
   geometric middle of the interval that keeps Algorithm 2's inliers within the depth bounds
   (``sqrt(lower / min d * upper / max d)``; ``0.5 upper / max d`` for ``lower = 0``), so Algorithm 2's kept set stays
   consistent and the scene is no longer pinned to a bound.
2. **Tracks without a usable kept set** (fewer than 2 observations consistent at ``lambda x``): each track's
   triangulation at fixed cameras (``n = 3``, :mod:`~dualoutlier_jax.sfm.tracks`) over all its observations is solved
   by Algorithm 2 (or 1): by default all of them as one block-sparse program on Algorithm 2's backend
   (``track_backend``; with the sparse interior point nothing is compiled), or as a padded batch of dense problems
   by the traced algorithms (``track_backend="traced"``, ``jax.vmap`` over the tracks; a compile of some tens of
   seconds on a CPU).
3. **Re-centring** (``refits`` rounds): each track's point is re-fitted to its currently consistent observations by
   least squares of their numerators weighted by ``1 / den`` (reprojection errors to first order; ``irls_steps``
   reweightings), which moves it off the boundary of its consistent set where the L1 vertex left it.
4. **Choice and re-admission.** Per point, the candidate (Algorithm 2's point, the traced track solution, each
   re-fit) with the most consistent observations is kept (ties: the earlier one). The final set is every
   observation consistent at the final ``x``: residual ``<= delta (1 + rtol)`` (user's units) and depth within
   ``[lower, upper]`` within ``rtol`` times ``max(1, lower)``, the rule of
   :func:`~dualoutlier_jax.solvers.certificates.certify_feasible`.

:func:`certify_readmission` then checks, on the host and independently of how the points were found, that every kept
observation passes that rule at the final ``x`` and that every removed one fails it (so no removed observation could
have been kept at this ``x``, Algorithm 2's justification of a removal). Units: ``x`` is the known-rotation problem's
internal parametrisation; residuals and ``delta`` in pixels.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import jax
import numpy as np

from ..algorithms.backends import solves
from ..algorithms.entry import remove_outliers
from ..algorithms.result import OutlierRemovalResult
from ..problems.fractional import Problem, denominators, host_copy, residuals, with_norm
from ..problems.known_rotation import decode_known_rotation, known_rotation_observations, known_rotation_x
from ..refine import refine_structure_and_motion
from ..solvers.certificates import FeasibilityCertificate, certify_feasible, depth_tolerance
from ..solvers.settings import PDHG
from ..status import RESULTS, to_json
from .track_fits import (
    _best_pair_fit,
    _measured,
    _refit,
    _robust_refit,
    cauchy_cost,
)
from .tracks import TRACK_METHODS, TrackBatch, joint_problem, solve_joint, solve_tracks, track_batch

CRITERIA = ("least-squares", "max-residual")


@dataclass(frozen=True)
class ReadmitSettings:
    """Parameters of ``l1-readmit`` (module docstring).

    Attributes:
        rtol: relative tolerance of the consistency rule and of the certification (as Algorithm 2's ``rtol``).
        criterion: ``"least-squares"`` (default: step 5, the points and translations fitted to the kept set by least
            squares, then every observation consistent there kept) or ``"max-residual"`` (the paper's: the kept set is
            any set one ``x`` keeps within delta, made as large as steps 2-4 find; no step 5).
        least_squares_rounds: rounds of step 5 (fit, then the consistent set) with ``criterion="least-squares"``.
        robust_scale: step 5's fit is reweighted ``robust_steps`` times by Cauchy's loss of scale ``robust_scale *
            delta`` (weight ``1 / (1 + (r / scale)^2)`` of each kept observation, ``r`` its Euclidean reprojection
            error), so that a mismatch near its point does not pull the point onto itself; 0 steps: plain least
            squares.
        choose_by_cost: after each round of step 5, give every track of at least 3 observations the point of least
            Cauchy cost (same scale, Euclidean errors) among its fitted point and the candidates refined from it and
            from its pair fits by ``robust_steps`` Cauchy reweightings at the round's translations
            (:func:`choose_by_cost`); False, or ``pairs = 0``: the fitted point alone.
        pairs: pair seeds per track in step 3 (every pair when a track has at most that many); 0 turns them off.
        refits: rounds of re-centring (step 3); 0 turns it off.
        irls_steps: reweightings of the ``1 / den``-weighted least squares within a round.
        track_method: the algorithm of step 2, ``"l1"`` (Algorithm 2) or ``"iterated-dual"`` (Algorithm 1).
        track_backend: step 2's solver: ``None`` (Algorithm 2's backend; where that is ``rcs``, which solves
            known-rotation problems only, ``"ipm"`` for LPs and ``"traced"`` for SOCPs) or another backend of
            :func:`~dualoutlier_jax.algorithms.entry.remove_outliers` (``"ipm"``, ``"exact"``, ``"pdhg"`` or an
            object) on the joint block-sparse program, or ``"traced"`` for the batched traced algorithm.
        chunk: tracks per compiled call with ``track_backend="traced"`` (one compile per chunk shape).
        solver: the :class:`~dualoutlier_jax.solvers.settings.PDHG` settings of step 2 (default ``PDHG()``).
    """

    rtol: float = 1e-6
    criterion: str = "least-squares"
    least_squares_rounds: int = 2
    robust_scale: float = 0.25
    robust_steps: int = 2
    choose_by_cost: bool = True
    pairs: int = 64
    refits: int = 2
    irls_steps: int = 3
    track_method: str = "l1"
    track_backend: object = None
    chunk: int = 256
    solver: PDHG | None = field(default=None, compare=False)

    def __post_init__(self):
        if self.criterion not in CRITERIA:
            raise ValueError(f"criterion must be one of {CRITERIA}, got {self.criterion!r}")
        if self.least_squares_rounds < 0:
            raise ValueError(f"least_squares_rounds must be >= 0, got {self.least_squares_rounds}")
        if not (self.robust_scale > 0 and self.robust_steps >= 0):
            raise ValueError("ReadmitSettings: need robust_scale > 0 and robust_steps >= 0")
        if self.track_method not in TRACK_METHODS:
            raise ValueError(f"track_method must be one of {TRACK_METHODS}, got {self.track_method!r}")
        if not (self.rtol >= 0 and self.refits >= 0 and self.irls_steps >= 1 and self.chunk >= 1 and self.pairs >= 0):
            raise ValueError("ReadmitSettings: need rtol >= 0, pairs >= 0, refits >= 0, irls_steps >= 1 and chunk >= 1")


def consistent(problem: Problem, x, rtol: float = 1e-6) -> np.ndarray:
    """``(N,)`` bool: the observation passes the kept-set rule of ``certify_feasible`` at ``x`` (module docstring)."""
    return _passes(problem, np.asarray(problem.mask, bool), *_measured(host_copy(problem), x), rtol)


def _passes(problem: Problem, mask, res, violation, rtol: float) -> np.ndarray:
    """The kept-set rule on residuals ``res`` (pixels) and depth violations (None without depth rows), any shape."""
    ok = mask & (res <= float(np.asarray(problem.delta_user)) * (1.0 + rtol))
    if violation is not None:
        ok &= violation <= depth_tolerance(problem, rtol)
    return ok


def rescaled(problem: Problem, x, inliers) -> tuple[np.ndarray, float]:
    """``(lambda x, lambda)``: the gauge of step 1 (``lambda = 1`` without depth rows or kept observations)."""
    x = np.asarray(x, np.float64)
    inliers = np.asarray(inliers, bool)
    if not problem.has_depth or not inliers.any():
        return x, 1.0
    den = np.asarray(denominators(problem, x))[inliers]
    lower = float(np.asarray(problem.depth_lower)[inliers].max())
    upper = float(np.asarray(problem.depth_upper)[inliers].min())
    low, high = den.min(), den.max()
    if not (low > 0 and np.isfinite(high)):
        return x, 1.0
    factor = float(np.sqrt(lower / low * upper / high)) if lower > 0 else 0.5 * upper / high
    return factor * x, factor


def _point_columns(points: np.ndarray) -> np.ndarray:
    return (3 * np.asarray(points)[:, None] + np.arange(3)).reshape(-1)


def _with_points(x: np.ndarray, points: np.ndarray, X: np.ndarray) -> np.ndarray:
    out = np.array(x, copy=True)
    out[_point_columns(points)] = np.asarray(X).reshape(-1)
    return out


def track_consistent(problem: Problem, tracks: TrackBatch, X: np.ndarray, rtol: float, joint=None) -> np.ndarray:
    """``(B, L)`` bool: each slot passes :func:`consistent`'s rule with its track's point at ``X (B, 3)`` (the
    translations of the batch held). ``joint``: ``host_copy(joint_problem(problem, tracks))``, when the caller
    has it."""
    joint = host_copy(joint_problem(problem, tracks)) if joint is None else joint
    ok = np.zeros(tracks.mask.shape, bool)
    ok[tracks.mask] = _passes(problem, np.ones(joint.num_measurements, bool), *_measured(joint, X.reshape(-1)), rtol)
    return ok


def _pair_seeds(problem: Problem, tracks: TrackBatch, X: np.ndarray, settings) -> np.ndarray:
    """Step 3's seeds: per track, the point fitted (:func:`_refit`) to the pair of its observations whose fit keeps
    the most of the track consistent, then re-fitted to that consistent set; ``X`` where no pair does better."""
    joint = host_copy(joint_problem(problem, tracks))
    kept = lambda X: track_consistent(problem, tracks, X, settings.rtol, joint)  # noqa: E731
    refit = lambda X: _refit(tracks, X, kept(X), settings.irls_steps)  # noqa: E731
    return _best_pair_fit(tracks, X, settings, refit, lambda X: -kept(X).sum(axis=1))


def choose_by_cost(problem: Problem, x, settings) -> np.ndarray:
    """Step 5's per-track choice: at the translations of ``x``, every track of at least 3 observations gets, of its
    point in ``x`` and the candidates refined from it and from each pair fit by ``robust_steps`` Cauchy reweightings
    (:func:`_robust_refit`, scale ``robust_scale * delta``), the one of least :func:`cauchy_cost`. Residuals are the
    Euclidean reprojection errors (pixels), as in step 5's fit, whatever the problem's norm; ``x`` itself where
    ``pairs`` is 0."""
    point_idx = np.asarray(problem.cols)[:, 0] // 3
    num_points = int(np.asarray(problem.aux["num_points"]))
    todo = np.flatnonzero(np.bincount(point_idx[np.asarray(problem.mask, bool)], minlength=num_points) >= 3)
    x = np.asarray(x, np.float64)
    if not (settings.pairs and todo.size):
        return x
    tracks = track_batch(problem, x, point_idx, todo)
    joint = host_copy(with_norm(joint_problem(problem, tracks), "l2"))
    scale = _robust_scale(problem, settings.robust_scale)
    cost = lambda X: cauchy_cost(problem, tracks, X, scale, settings.rtol, joint)  # noqa: E731
    refine = lambda X: _robust_refit(problem, tracks, X, scale, settings.robust_steps, settings.rtol, joint)  # noqa: E731
    X0 = x[_point_columns(todo)].reshape(-1, 3)
    X1 = refine(X0)
    start = np.where((cost(X1) < cost(X0))[:, None], X1, X0)
    return _with_points(x, todo, _best_pair_fit(tracks, start, settings, refine, cost))


def _robust_scale(problem: Problem, robust_scale: float) -> float:
    """Cauchy's scale of step 5 in pixels: ``robust_scale * delta``."""
    return robust_scale * float(np.asarray(problem.delta_user))


def _track_counts(ok: np.ndarray, point_idx: np.ndarray, num_points: int) -> np.ndarray:
    return np.bincount(point_idx, weights=ok.astype(np.float64), minlength=num_points)


def _adopt(problem, point_idx, best, count, candidate, rtol):
    """Per point, take ``candidate``'s point where it keeps more observations consistent; returns the new
    ``(best, count, moved)``."""
    num_points = count.size
    new = _track_counts(consistent(problem, candidate, rtol), point_idx, num_points)
    better = np.flatnonzero(new > count)
    cols = _point_columns(better)
    best = np.array(best, copy=True)
    best[cols] = candidate[cols]
    return best, np.maximum(count, new), better


def _traced_tracks(problem: Problem, tracks: TrackBatch, settings: ReadmitSettings, backend) -> bool:
    """Whether step 2 runs the batched traced algorithm: when asked (``track_backend="traced"``), or by default for
    SOCP tracks (``norm == "l2"``) that Algorithm 2's backend does not take (``rcs``: no camera system; the LP's
    fallback, ``ipm``, takes no cones)."""
    if settings.track_backend is not None:
        return isinstance(settings.track_backend, str) and settings.track_backend == "traced"
    return problem.norm == "l2" and not solves(backend, joint_problem(problem, tracks))


def _readmit(problem: Problem, x, settings: ReadmitSettings, backend) -> tuple[np.ndarray, dict]:
    """Steps 2-4 from the rescaled Algorithm 2 point ``x``: the final ``x`` and the stage counts."""
    point_idx = np.asarray(problem.cols)[:, 0] // 3
    num_points = int(np.asarray(problem.aux["num_points"]))
    length = np.bincount(point_idx, minlength=num_points)
    best = np.asarray(x, np.float64)
    count = _track_counts(consistent(problem, best, settings.rtol), point_idx, num_points)
    info = {"orphan_tracks": 0, "orphans_certified": 0, "seeded_tracks": 0, "refit_tracks": 0, "points_moved": 0}
    moved = set()
    orphans = np.flatnonzero((count < 2) & (length >= 2))
    if orphans.size:
        tracks = track_batch(problem, best, point_idx, orphans)
        if _traced_tracks(problem, tracks, settings, backend):
            X, ok = solve_tracks(problem, tracks, settings.track_method, settings.solver, settings.chunk)
        else:
            # By default Algorithm 2's backend, or ipm where that one does not take the track LP (rcs: it has no
            # camera system); a track_backend the caller names is used as named.
            chosen, fallback = (backend, "ipm") if settings.track_backend is None else (settings.track_backend, None)
            X, certified = solve_joint(problem, tracks, settings.track_method, chosen, fallback=fallback)
            ok = np.full(orphans.size, certified)
        best, count, better = _adopt(problem, point_idx, best, count, _with_points(best, orphans, X), settings.rtol)
        info.update(orphan_tracks=int(orphans.size), orphans_certified=int(ok.sum()))
        moved.update(better.tolist())
    seeded = np.flatnonzero((count < length) & (length >= 3)) if settings.pairs else np.zeros(0, np.int64)
    if seeded.size:
        tracks = track_batch(problem, best, point_idx, seeded)
        X = _pair_seeds(problem, tracks, best[_point_columns(seeded)].reshape(-1, 3), settings)
        best, count, better = _adopt(problem, point_idx, best, count, _with_points(best, seeded, X), settings.rtol)
        info["seeded_tracks"] = int(seeded.size)
        moved.update(better.tolist())
    for _ in range(settings.refits):
        todo = np.flatnonzero(count < length)
        if not todo.size:
            break
        tracks = track_batch(problem, best, point_idx, todo)
        keep = consistent(problem, best, settings.rtol)[np.maximum(tracks.obs, 0)] & tracks.mask
        X = _refit(tracks, best[_point_columns(todo)].reshape(-1, 3), keep, settings.irls_steps)
        best, count, better = _adopt(problem, point_idx, best, count, _with_points(best, todo, X), settings.rtol)
        info["refit_tracks"] += int(todo.size)
        moved.update(better.tolist())
    info["points_moved"] = len(moved)
    return best, info


def least_squares_round(
    problem: Problem, x, inliers, rtol: float = 1e-6, robust_scale=0.25, robust_steps=0, observations=None
):
    """Step 5 once: ``(x', kept, fit)``, the points and translations of ``x`` fitted to the observations ``inliers`` by
    least squares of their reprojection errors (pixels) at the known rotations
    (:func:`~dualoutlier_jax.refine.refine_structure_and_motion` with ``fix_rotations=True``), reweighted
    ``robust_steps`` times by Cauchy's loss of scale ``robust_scale * delta``, moved to the gauge of step 1, and every
    observation consistent there; ``x`` itself where a fit is not finite. ``observations``: the problem's
    :func:`~dualoutlier_jax.problems.known_rotation.known_rotation_observations`, when the caller has them."""
    Q, cam_idx, point_idx, uv = known_rotation_observations(problem) if observations is None else observations
    inliers = np.asarray(inliers, bool)
    euclidean = with_norm(problem, "l2")
    scale = _robust_scale(problem, robust_scale)
    weights, fit = None, None
    for _ in range(1 + robust_steps):
        points, translations = (np.asarray(a) for a in decode_known_rotation(problem, x))
        cameras = np.concatenate([Q, translations[:, :, None]], axis=2)
        fit = refine_structure_and_motion(
            cameras, cam_idx, point_idx, uv, points, inliers, fix_rotations=True, weights=weights
        )
        if not (np.all(np.isfinite(fit.points)) and np.all(np.isfinite(fit.cameras))):
            return np.asarray(x), inliers, fit
        x = np.asarray(known_rotation_x(problem, fit.points, fit.cameras[:, :, 3]))
        error = np.asarray(residuals(euclidean, x))
        weights = 1.0 / (1.0 + (error / scale) ** 2)  # 0 where the error is inf (behind the camera)
    fitted, _ = rescaled(problem, x, inliers)
    return fitted, consistent(problem, fitted, rtol), fit


def _least_squares(problem: Problem, x, inliers, settings: ReadmitSettings):
    """Step 5: ``least_squares_rounds`` rounds of :func:`least_squares_round`; the final ``(x, inliers)`` and counts."""
    started, kept0 = time.perf_counter(), np.asarray(inliers, bool)
    steps, observations = [], known_rotation_observations(problem)
    for _ in range(settings.least_squares_rounds):
        if not inliers.any():
            break
        x, inliers, fit = least_squares_round(
            problem, x, inliers, settings.rtol, settings.robust_scale, settings.robust_steps, observations
        )
        if settings.choose_by_cost:
            x = choose_by_cost(problem, x, settings)
            inliers = consistent(problem, x, settings.rtol)
        steps.append({"status": to_json(fit.status), "rms_px": float(fit.rms_after), "kept": int(inliers.sum())})
    info = {
        "rounds": steps,
        "readmitted": int(np.sum(inliers & ~kept0)),
        "dropped": int(np.sum(~inliers & kept0)),
        "seconds": time.perf_counter() - started,
    }
    return x, inliers, info


def certify_readmission(problem: Problem, inliers, x, rtol: float = 1e-6) -> tuple[bool, FeasibilityCertificate, str]:
    """``(valid, feasibility, message)``: every kept observation is consistent at ``x``
    (:func:`~dualoutlier_jax.solvers.certificates.certify_feasible`) and every removed one is not (module docstring);
    the message says which check failed (empty when valid)."""
    inliers = np.asarray(inliers, bool)
    feasibility = certify_feasible(problem, inliers, x, rtol=rtol)
    if inliers.any() and not feasibility.valid:
        return False, feasibility, feasibility.explanation
    removed = np.asarray(problem.mask, bool) & ~inliers
    unjustified = np.flatnonzero(removed & consistent(problem, x, rtol))
    if unjustified.size:
        return (
            False,
            feasibility,
            (
                f"{unjustified.size} removed observations are consistent at x (first: {int(unjustified[0])}): "
                "their removal is not justified"
            ),
        )
    return True, feasibility, ""


def l1_readmit(problem: Problem, backend="ipm", settings: ReadmitSettings | None = None) -> OutlierRemovalResult:
    """``l1-readmit`` on a single known-rotation ``problem`` (module docstring).

    Args:
        problem: from :func:`~dualoutlier_jax.problems.known_rotation.known_rotation_problem`, 64-bit floats.
        backend: Algorithm 2's backend (``"ipm"``, ``"pdhg"``, ``"exact"`` or an object; see
            :func:`~dualoutlier_jax.algorithms.entry.remove_outliers`).
        settings: :class:`ReadmitSettings` (default values when ``None``).

    Returns:
        An :class:`~dualoutlier_jax.algorithms.result.OutlierRemovalResult` with ``method="l1-readmit"``, the final
        inliers and ``x``, ``status`` ``CERTIFIED`` when :func:`certify_readmission` passes (else ``NOT_CERTIFIED``;
        Algorithm 2's own status and result, as method ``l1-readmit`` with its stages, where it did not certify
        unless it ended ``solver_failed`` at a finite ``x`` where some observation is consistent: the re-admission
        then starts from those, the message and ``stages["algorithm2"]["seeded_from_iterate"]`` say so), and
        ``stages``: what
        Algorithm 2 removed, what the gauge and the tracks re-admitted, what the final set keeps, and the times.
    """
    if problem.kind != "known_rotation" or problem.batch_shape:
        raise ValueError("l1_readmit takes a single known-rotation problem (known_rotation_problem)")
    settings = ReadmitSettings() if settings is None else settings
    start = time.perf_counter()
    first = remove_outliers(problem, "l1", backend, rtol=settings.rtol)
    l1_seconds = time.perf_counter() - start
    stages = {"algorithm2": _stage(first, l1_seconds)}
    kept_before = _seed(problem, first, settings.rtol)
    if kept_before is None:
        first.method, first.stages = "l1-readmit", stages
        first.message = f"Algorithm 2 ended '{to_json(first.status)}', nothing re-admitted: {first.message}"
        return first
    note = ""
    if first.status != RESULTS.certified:
        note = f"Algorithm 2 stopped short ({to_json(first.status)}: {first.message}); re-admitted from its iterate"
        removed = int(np.sum(np.asarray(problem.mask, bool) & ~kept_before))
        seeded = dict(seeded_from_iterate=True, kept=int(kept_before.sum()), removed=removed, message=first.message)
        stages["algorithm2"].update(seeded)
    started = time.perf_counter()
    x, factor = rescaled(problem, first.x, kept_before)
    gauge = consistent(problem, x, settings.rtol)
    x, info = _readmit(problem, x, settings, backend)
    inliers = consistent(problem, x, settings.rtol)
    stages["readmission"] = dict(
        info,
        gauge_factor=factor,
        readmitted_by_gauge=int(np.sum(gauge & ~kept_before)),
        readmitted=int(np.sum(inliers & ~kept_before)),
        dropped=int(np.sum(~inliers & kept_before)),
        seconds=time.perf_counter() - started,
    )
    if settings.criterion == "least-squares":
        x, inliers, stages["least_squares"] = _least_squares(problem, x, inliers, settings)
    valid, feasibility, message = certify_readmission(problem, inliers, x, settings.rtol)
    removed = np.flatnonzero(np.asarray(problem.mask, bool) & ~inliers)
    stages["final"] = {"removed": int(removed.size), "kept": int(inliers.sum()), "certified": bool(valid)}
    return OutlierRemovalResult(
        method="l1-readmit",
        norm=problem.norm,
        backend=f"{first.backend}+tracks",
        inliers=inliers,
        x=jax.device_get(x),
        removed_per_iteration=[removed],
        n_solves=int(first.n_solves) + (1 if info["orphan_tracks"] else 0),
        max_inlier_residual=feasibility.max_residual,
        delta=feasibility.delta,
        status=RESULTS.certified if valid else RESULTS.not_certified,
        certificates=[],
        feasibility=feasibility,
        seconds=time.perf_counter() - start,
        message="; ".join(part for part in (message, note) if part),
        solver_iterations=list(first.solver_iterations),
        stages=stages,
    )


def _seed(problem: Problem, first: OutlierRemovalResult, rtol: float) -> np.ndarray | None:
    """The kept set the re-admission starts from: Algorithm 2's where it certified; where its solver stopped short
    (``solver_failed``: a stall or the iteration limit) at a finite ``x``, the observations consistent at that ``x``
    (steps 1-5 and :func:`certify_readmission` check the final set at its own ``x``, so they do not rest on Algorithm
    2's optimality, only start from its iterate); None when there is nothing to start from."""
    if first.status == RESULTS.certified:
        return np.asarray(first.inliers, bool)
    x = np.asarray(first.x)
    if first.status != RESULTS.solver_failed or x.shape != (problem.n,) or not np.all(np.isfinite(x)):
        return None
    seed = consistent(problem, x, rtol)
    return seed if seed.any() else None


def _stage(result: OutlierRemovalResult, seconds: float) -> dict:
    return {
        "removed": int(result.n_removed),
        "kept": int(np.sum(result.inliers)),
        "status": to_json(result.status),
        "programs": int(result.n_solves),
        "seconds": float(seconds),
    }
