"""The structure-and-motion pipeline of the paper's Section 4: outlier removal on the known-rotation
problem, then bundle adjustment of full cameras and points on the inliers, reported as RMS in pixels.

``method`` is one of :data:`METHODS`: ``"l1-readmit"`` (the default: Algorithm 2, then per-track re-admission at
its cameras, :mod:`dualoutlier_jax.sfm.readmit`), ``"l1"`` (Algorithm 2), ``"iterated-dual"`` (Algorithm 1),
``"linf-bisection"`` and ``"linf-gugat"`` (the iterated L-infinity baselines). The known-rotation
solution ``(X, t)`` (cameras ``[Q_i | t_i]``) starts the bundle adjustment; points left without an inlier
observation keep their value and are not counted.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from .algorithms import iterated_linf
from .algorithms.backends import resolve_backend, solves
from .algorithms.entry import remove_outliers
from .algorithms.result import OutlierRemovalResult
from .problems.known_rotation import decode_known_rotation, known_rotation_problem
from .problems.rows import rows_per_measurement
from .refine import StructureRefineResult, refine_structure_and_motion, triangulate_linear
from .sfm.readmit import l1_readmit
from .solvers.precision import require_x64
from .solvers.results import ProgramSolution, failed_solution
from .status import RESULTS, to_json

METHODS = ("l1", "iterated-dual", "linf-bisection", "linf-gugat", "l1-readmit")


class SfmResult(NamedTuple):
    """Outcome of :func:`structure_and_motion`.

    Attributes:
        removal: the outlier-removal result (inliers in observation order).
        cameras: ``(C, 3, 4)`` cameras after bundle adjustment (``None`` without it).
        points: ``(P, 3)`` points after bundle adjustment (or from the known-rotation solution).
        rms_after_ba: RMS reprojection error (pixels, ``sqrt(mean ||r||^2)``) of the inliers after
            bundle adjustment (``None`` without it).
        rms_at_x: the same RMS at the outlier-removal solution, before bundle adjustment.
        ba_seconds: wall time of the bundle adjustment.
        ba_converged: whether Levenberg-Marquardt met its tolerance.
    """

    removal: OutlierRemovalResult
    cameras: np.ndarray | None
    points: np.ndarray
    rms_after_ba: float | None
    rms_at_x: float
    ba_seconds: float
    ba_converged: bool


class TimeCappedBackend:
    """A backend that stops solving after a wall-time budget: every ``solve`` called once ``seconds`` have
    passed since the first one returns at once with status ``iteration_limit`` and a message naming the cap,
    so the algorithm stops with ``solver_failed`` and keeps what it removed so far (the partial progress).

    Attributes:
        backend: the backend (name or object) doing the solves; ``slack_lower`` is passed on only when given.
        seconds: the budget, from the first ``solve``.
        progress: optional ``progress(programs_solved, seconds_elapsed)`` after each solve.
        programs_solved: programs solved so far; ``capped``: whether the budget stopped a solve.
    """

    def __init__(self, backend, seconds: float, progress=None):
        if not seconds > 0:
            raise ValueError(f"seconds must be positive, got {seconds}")
        self.backend = resolve_backend(backend)
        self.seconds = float(seconds)
        self.progress = progress
        self.name = getattr(self.backend, "name", type(self.backend).__name__)
        self.started = None
        self.programs_solved = 0
        self.capped = False

    def elapsed(self) -> float:
        return 0.0 if self.started is None else time.perf_counter() - self.started

    def solve(self, problem, program: str, **kwargs) -> ProgramSolution:
        if self.started is None:
            self.started = time.perf_counter()
        if self.elapsed() > self.seconds:
            self.capped = True
            return _stopped_solution(problem, f"wall-time cap of {self.seconds:g} s reached before this program")
        solution = self.backend.solve(problem, program, **kwargs)
        self.programs_solved += 1
        if self.progress is not None:
            self.progress(self.programs_solved, self.elapsed())
        return solution

    def solves(self, problem) -> bool:
        """Whether the wrapped backend takes ``problem`` (:func:`~dualoutlier_jax.algorithms.backends.solves`)."""
        return solves(self.backend, problem)


def _stopped_solution(problem, message: str) -> ProgramSolution:
    m, k = problem.num_measurements, problem.measurement_dim
    r = rows_per_measurement(problem)
    nan = np.full(problem.n, np.nan)
    return failed_solution(nan, RESULTS.iteration_limit, 0.0, message, m=m, r=r, k=k)._replace(iterations=0)


def run_method(problem, method: str, backend):
    """Run one of :data:`METHODS` on a problem (the paper's algorithms through
    :func:`~dualoutlier_jax.algorithms.entry.remove_outliers`; ``"l1-readmit"`` through
    :func:`~dualoutlier_jax.sfm.readmit.l1_readmit`, which needs a known-rotation problem)."""
    if method in ("l1", "iterated-dual"):
        return remove_outliers(problem, method, backend)
    if method == "l1-readmit":
        return l1_readmit(problem, backend)
    if method == "linf-bisection":
        return iterated_linf(problem, backend, inner="bisection")
    if method == "linf-gugat":
        return iterated_linf(problem, backend, inner="gugat")
    raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def _rms(cameras, cam_idx, point_idx, uv, points, mask) -> float:
    """RMS reprojection error (pixels) of the observations in ``mask``."""
    if not mask.any():
        return float("nan")
    c, p = cam_idx[mask], point_idx[mask]
    h = np.einsum("nab,nb->na", cameras[c, :, :3], points[p]) + cameras[c, :, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        err = h[:, :2] / h[:, 2:3] - uv[mask]
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def structure_and_motion(
    cameras,
    cam_idx,
    point_idx,
    uv,
    *,
    delta: float = 5.0,
    method: str = "l1-readmit",
    norm: str = "linf",
    backend=None,
    depth_bounds=(0.1, 100.0),
    depth_weight: float = 1.0,
    bundle_adjust: bool = True,
    ba_max_steps: int = 200,
) -> SfmResult:
    """Outlier removal on the known-rotation problem, then bundle adjustment on the inliers, started from
    the known-rotation cameras ``[Q_i | t_i]`` and the points re-triangulated linearly in them. ``backend``
    defaults to ``"ipm"`` for ``norm="linf"`` and ``"pdhg"`` for ``"l2"`` (the interior point solves LPs only).
    Raises :class:`~dualoutlier_jax.Float64Required` first, before any work, when 64-bit floats are disabled."""
    require_x64("pipeline.structure_and_motion")
    cameras = np.asarray(cameras, dtype=np.float64)
    cam_idx = np.asarray(cam_idx)
    point_idx = np.asarray(point_idx)
    uv = np.asarray(uv, dtype=np.float64)
    problem = known_rotation_problem(
        cameras, cam_idx, point_idx, uv, delta, norm=norm, depth_bounds=depth_bounds, depth_weight=depth_weight
    )
    if backend is None:
        backend = "ipm" if norm == "linf" else "pdhg"
    removal = run_method(problem, method, backend)
    points, translations = (np.asarray(a) for a in decode_known_rotation(problem, removal.x))
    start_cameras = np.concatenate([cameras[:, :, :3], translations[:, :, None]], axis=2)
    inliers = np.asarray(removal.inliers, bool)
    rms_at_x = _rms(start_cameras, cam_idx, point_idx, uv, points, inliers)
    if not bundle_adjust or not inliers.any():
        return SfmResult(removal, None, points, None, rms_at_x, 0.0, False)
    start = time.perf_counter()
    refined = bundle_adjust_known_rotation(
        cameras, cam_idx, point_idx, uv, points, translations, inliers, max_steps=ba_max_steps
    )
    return SfmResult(
        removal=removal,
        cameras=refined.cameras,
        points=refined.points,
        rms_after_ba=float(refined.rms_after),
        rms_at_x=rms_at_x,
        ba_seconds=time.perf_counter() - start,
        ba_converged=bool(refined.converged),
    )


def bundle_adjust_known_rotation(cameras, cam_idx, point_idx, uv, points, translations, inliers, *, max_steps=200):
    """Bundle adjustment on the inliers started from a known-rotation solution: cameras ``[Q_i | t_i]``
    (``Q_i = cameras[i][:, :3]``) and the points re-triangulated linearly in them from the inliers (the
    program's x can be a degenerate vertex, e.g. every depth at its lower bound), keeping ``points`` where
    the triangulation fails, and the scene scaled to a median depth of 1 (a gauge choice). Returns the
    :class:`~dualoutlier_jax.refine.StructureRefineResult` (cameras and points at that scale)."""
    cameras = np.asarray(cameras, dtype=np.float64)
    start_cameras = np.concatenate([cameras[:, :, :3], np.asarray(translations)[:, :, None]], axis=2)
    points = np.asarray(points, dtype=np.float64)
    triangulated = triangulate_linear(start_cameras, cam_idx, point_idx, uv, inliers, num_points=points.shape[0])
    usable = np.all(np.isfinite(triangulated), axis=1)
    points = np.where(usable[:, None], triangulated, points)
    # The scale is a gauge freedom (projections are unchanged when X and t scale together); the programs fix it
    # through the depth bounds, which can leave the scene tiny or huge. Bring the median metric depth to 1 so
    # that the Levenberg-Marquardt damping sees rotations, translations and points on comparable scales.
    cam_idx, point_idx = np.asarray(cam_idx), np.asarray(point_idx)
    mask = np.asarray(inliers, bool)
    q3 = start_cameras[cam_idx[mask], 2, :3]
    depth = (np.sum(q3 * points[point_idx[mask]], axis=1) + start_cameras[cam_idx[mask], 2, 3]) / np.linalg.norm(
        q3, axis=1
    )
    median = float(np.median(np.abs(depth))) if depth.size else 0.0
    if np.isfinite(median) and median > 0:
        start_cameras = start_cameras.copy()
        start_cameras[:, :, 3] /= median
        points = points / median
    return refine_structure_and_motion(start_cameras, cam_idx, point_idx, uv, points, inliers, max_steps=max_steps)


def bundle_adjust_all(cameras, cam_idx, point_idx, uv, *, ba_max_steps: int = 100) -> StructureRefineResult:
    """The paper's "all residuals" row: bundle adjustment on every observation (of the points a linear
    triangulation with the given cameras reaches), from that triangulation; RMS in pixels."""
    cameras = np.asarray(cameras, dtype=np.float64)
    points = triangulate_linear(cameras, cam_idx, point_idx, uv)
    usable = np.all(np.isfinite(points), axis=1)
    if not usable.all():
        points = np.where(usable[:, None], points, 0.0)
    mask = usable[np.asarray(point_idx)]
    return refine_structure_and_motion(cameras, cam_idx, point_idx, uv, points, mask, max_steps=ba_max_steps)


def rms_all_residuals(cameras, cam_idx, point_idx, uv, *, ba_max_steps: int = 100) -> float:
    """The RMS after :func:`bundle_adjust_all`, in pixels."""
    return float(bundle_adjust_all(cameras, cam_idx, point_idx, uv, ba_max_steps=ba_max_steps).rms_after)


def compare_methods(
    cameras,
    cam_idx,
    point_idx,
    uv,
    *,
    methods=METHODS,
    backends=None,
    delta: float = 5.0,
    norm: str = "linf",
    depth_bounds=(0.1, 100.0),
    depth_weight: float = 1.0,
    bundle_adjust: bool = True,
    ba_max_steps: int = 200,
    time_limit: float | None = None,
    progress=None,
) -> dict:
    """Every method of ``methods`` on the same sequence, side by side, in the form of the paper's Table 2.

    Args:
        backends: a backend (name or object) for every method, or a dict ``method -> backend`` (default
            ``"exact"``).
        time_limit: optional wall-time cap per method in seconds (:class:`TimeCappedBackend`); a capped
            method's row has status ``solver_failed``, ``capped = True`` and the counts it reached.
        progress: optional ``progress(text)`` for one line per finished method.

    Returns:
        ``{"all_residuals": {...}, "rows": [...]}``: the bundle adjustment of every observation (the paper's
        first row; ``rms_after_ba`` and ``ba_converged`` are ``None`` without ``bundle_adjust``), and one row per
        method with ``method, removed, remaining, rms_after_ba, programs, seconds`` (outlier removal),
        ``ba_seconds``, ``ba_converged``, ``status``, ``certified``, ``capped``, ``message``,
        ``max_removed_per_step`` and ``inliers``.
    """
    for method in methods:
        if method not in METHODS:
            raise ValueError(f"methods: {method!r} is not one of {METHODS}")
    if not methods:
        raise ValueError("methods must name at least one method")
    backends = backends if isinstance(backends, dict) else {method: backends or "exact" for method in methods}
    uv = np.asarray(uv, dtype=np.float64)
    start = time.perf_counter()
    all_ba = bundle_adjust_all(cameras, cam_idx, point_idx, uv) if bundle_adjust else None
    out = {
        "all_residuals": {
            "method": "all",
            "removed": 0,
            "remaining": int(len(uv)),
            "rms_after_ba": None if all_ba is None else float(all_ba.rms_after),
            "ba_converged": None if all_ba is None else bool(all_ba.converged),
            "programs": 0,
            "seconds": time.perf_counter() - start,
        },
        "rows": [],
    }
    for method in methods:
        backend = backends.get(method, "exact")
        if time_limit is not None:
            backend = TimeCappedBackend(backend, time_limit)
        started = time.perf_counter()
        result = structure_and_motion(
            cameras,
            cam_idx,
            point_idx,
            uv,
            delta=delta,
            method=method,
            norm=norm,
            backend=backend,
            depth_bounds=depth_bounds,
            depth_weight=depth_weight,
            bundle_adjust=bundle_adjust,
            ba_max_steps=ba_max_steps,
        )
        removal = result.removal
        row = {
            "method": method,
            "backend": removal.backend,
            "removed": removal.n_removed,
            "remaining": int(np.sum(removal.inliers)),
            "rms_after_ba": result.rms_after_ba,
            "programs": int(removal.n_solves),
            "seconds": float(removal.seconds),
            "ba_seconds": float(result.ba_seconds),
            "ba_converged": bool(result.ba_converged),
            "total_seconds": time.perf_counter() - started,
            "status": to_json(removal.status),
            "certified": bool(removal.certified),
            "capped": bool(getattr(backend, "capped", False)),
            "message": removal.message,
            "max_removed_per_step": max((len(r) for r in removal.removed_per_iteration), default=0),
            "max_inlier_residual": float(removal.max_inlier_residual),
            "inliers": np.asarray(removal.inliers, bool),
        }
        out["rows"].append(row)
        if progress is not None:
            progress(
                f"{method}: removed {row['removed']}, {row['programs']} programs, {row['seconds']:.1f} s, "
                f"{row['status']}"
            )
    return out
