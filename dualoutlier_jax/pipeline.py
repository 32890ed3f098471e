"""The structure-and-motion pipeline of the paper's Section 4: outlier removal on the known-rotation
problem, then bundle adjustment of full cameras and points on the inliers, reported as RMS in pixels.

``method`` is one of :data:`METHODS`: ``"l1"`` (Algorithm 2), ``"iterated-dual"`` (Algorithm 1),
``"linf-bisection"`` and ``"linf-gugat"`` (the iterated L-infinity baselines). The known-rotation
solution ``(X, t)`` (cameras ``[Q_i | t_i]``) starts the bundle adjustment; points left without an inlier
observation keep their value and are not counted.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from .algorithms import iterated_dual, iterated_linf, l1
from .algorithms.result import OutlierRemovalResult
from .problems.known_rotation import decode_known_rotation, known_rotation_problem
from .refine import refine_structure_and_motion, triangulate_linear

METHODS = ("l1", "iterated-dual", "linf-bisection", "linf-gugat")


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


def remove_outliers(problem, method: str, backend):
    """Run one of :data:`METHODS` on a problem."""
    if method == "l1":
        return l1(problem, backend)
    if method == "iterated-dual":
        return iterated_dual(problem, backend)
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
    method: str = "l1",
    norm: str = "linf",
    backend="exact",
    depth_bounds=(0.1, 100.0),
    depth_weight: float = 1.0,
    bundle_adjust: bool = True,
    ba_max_steps: int = 200,
) -> SfmResult:
    """Outlier removal on the known-rotation problem, then bundle adjustment on the inliers, started from
    the known-rotation cameras ``[Q_i | t_i]`` and the points re-triangulated linearly in them."""
    cameras = np.asarray(cameras, dtype=np.float64)
    cam_idx = np.asarray(cam_idx)
    point_idx = np.asarray(point_idx)
    uv = np.asarray(uv, dtype=np.float64)
    problem = known_rotation_problem(
        cameras, cam_idx, point_idx, uv, delta, norm=norm, depth_bounds=depth_bounds, depth_weight=depth_weight
    )
    removal = remove_outliers(problem, method, backend)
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


def rms_all_residuals(cameras, cam_idx, point_idx, uv, *, ba_max_steps: int = 100) -> float:
    """The paper's "all residuals" row: bundle adjustment on every observation, from a linear
    triangulation with the given cameras, RMS in pixels."""
    cameras = np.asarray(cameras, dtype=np.float64)
    points = triangulate_linear(cameras, cam_idx, point_idx, uv)
    usable = np.all(np.isfinite(points), axis=1)
    if not usable.all():
        points = np.where(usable[:, None], points, 0.0)
    mask = usable[np.asarray(point_idx)]
    refined = refine_structure_and_motion(cameras, cam_idx, point_idx, uv, points, mask, max_steps=ba_max_steps)
    return float(refined.rms_after)
