"""COLMAP sparse models in and out, through pycolmap (the ``colmap`` extra: ``pip install 'dualoutlier_jax[colmap]'``).

:func:`read_colmap` turns a model (a folder of ``cameras``, ``images`` and ``points3D`` in ``.bin`` or ``.txt``, or a
``pycolmap.Reconstruction``) into the known-rotation data of
:func:`~dualoutlier_jax.problems.known_rotation.known_rotation_problem`: camera row ``i`` is the registered image
``image_ids[i]`` with ``P_i = K_i [R_i | t_i]`` (``R_i, t_i`` from ``cam_from_world``, ``K_i`` the pinhole part of its
camera model), and one observation per element of each point's track. Pinhole models (``SIMPLE_PINHOLE``,
``PINHOLE``) are taken as they are; the perspective models with radial and tangential distortion (``SIMPLE_RADIAL``,
``RADIAL``, ``OPENCV``, ``FULL_OPENCV``) by undistorting each observation, ``uv = K_i [cam_from_img(xy); 1]``, so that
``delta`` stays in pixels of the same focal length. Any other model raises :class:`UnsupportedCameraModel`, naming it.
Images without a pose, or with no observation of a point, are skipped and listed; so are the track elements in them.

:func:`write_colmap` writes the cleaned model: each removed observation deleted with
``Reconstruction.delete_observation`` (COLMAP's rule: a point whose track falls below two views is deleted with it),
the poses and points of a solution set, and the model written in COLMAP's binary (or text) format.
:func:`reprojection_errors` is COLMAP's reprojection error (Euclidean, pixels, through the camera model with its
distortion) of every observation at a solution: the check that every kept observation of the written model
reprojects within ``delta``.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from .datasets import KnownRotationData

PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")
"""Camera models read as they are."""

UNDISTORTED_MODELS = ("SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV")
"""Camera models whose observations are undistorted to their pinhole part on reading."""

_MODEL_FILES = ("cameras", "images", "points3D")


class UnsupportedCameraModel(ValueError):
    """A COLMAP camera model that :func:`read_colmap` cannot take (fisheye, spherical, ...)."""


class ColmapModel(NamedTuple):
    """A COLMAP model as known-rotation data, with the ids that map every row back to the model.

    Attributes:
        data: the known-rotation data; ``data.cameras[i] = K_i [R_i | t_i]`` of image ``image_ids[i]`` and
            ``data.uv`` the (undistorted) observations, pixels.
        image_ids: ``(C,)`` COLMAP image id of each camera row.
        point3D_ids: ``(P,)`` COLMAP point id of each point row.
        point2D_idx: ``(N,)`` index of each observation in its image's ``points2D``.
        points: ``(P, 3)`` the model's point positions.
        rotations, translations: ``(C, 3, 3)``, ``(C, 3)`` each camera row's ``cam_from_world`` pose.
        xy: ``(N, 2)`` the observations as the model stores them (pixels, distorted), what COLMAP's reprojection
            error compares with.
        intrinsics: ``(C, 3, 3)`` the pinhole part ``K_i`` of each camera row's model.
        camera_models: the COLMAP model name of each camera row.
        skipped_images: ids of the images left out: without a pose, or observing no point.
        skipped_observations: track elements left out (in a skipped image).
        reconstruction: the ``pycolmap.Reconstruction`` read (what :func:`write_colmap` edits a copy of).
    """

    data: KnownRotationData
    image_ids: np.ndarray
    point3D_ids: np.ndarray
    point2D_idx: np.ndarray
    points: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    xy: np.ndarray
    intrinsics: np.ndarray
    camera_models: tuple[str, ...]
    skipped_images: tuple[int, ...]
    skipped_observations: int
    reconstruction: object


class WriteReport(NamedTuple):
    """What :func:`write_colmap` did: ``deleted_observations`` (``(image_id, point2D_idx)`` pairs removed),
    ``deleted_points3D`` (ids of the points COLMAP deleted with them, tracks below two views), ``dropped_with_point``
    (kept observations lost with such a point) and the output folder ``path``."""

    path: Path
    deleted_observations: tuple[tuple[int, int], ...]
    deleted_points3D: tuple[int, ...]
    dropped_with_point: int


def require_pycolmap():
    """The ``pycolmap`` module; ImportError naming the ``colmap`` extra when it is not installed."""
    try:
        import pycolmap
    except ImportError as error:
        raise ImportError("pycolmap is needed for COLMAP models: pip install 'dualoutlier_jax[colmap]'") from error
    return pycolmap


def load_reconstruction(model):
    """A ``pycolmap.Reconstruction`` from a model folder (``.bin`` or ``.txt`` files), or ``model`` itself."""
    pycolmap = require_pycolmap()
    if isinstance(model, pycolmap.Reconstruction):
        return model
    path = Path(model)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such COLMAP model folder")
    for ext in (".bin", ".txt"):
        if all((path / f"{name}{ext}").is_file() for name in _MODEL_FILES):
            break
    else:
        raise ValueError(f"{path}: not a COLMAP sparse model (expected cameras, images and points3D .bin or .txt)")
    return pycolmap.Reconstruction(str(path))


def _camera_model(camera, image_id: int) -> str:
    """The camera's model name; :class:`UnsupportedCameraModel` naming it when it is neither pinhole nor undistorted."""
    name = camera.model.name
    if name not in PINHOLE_MODELS + UNDISTORTED_MODELS:
        raise UnsupportedCameraModel(
            f"image {image_id}: camera {camera.camera_id} has the model {name}, which dualoutlier cannot take (it "
            f"reads {', '.join(PINHOLE_MODELS + UNDISTORTED_MODELS)}); undistort the model first (colmap "
            "image_undistorter)"
        )
    return name


def _undistorted(camera, name: str, xy: np.ndarray) -> np.ndarray:
    """Observations ``xy (m, 2)`` in pixels of the pinhole part ``K`` of ``camera``."""
    if name in PINHOLE_MODELS or len(xy) == 0:
        return xy
    normal = np.asarray(camera.cam_from_img(np.ascontiguousarray(xy, dtype=np.float64)), dtype=np.float64)
    K = np.asarray(camera.calibration_matrix(), dtype=np.float64)
    return normal @ K[:2, :2].T + K[:2, 2]


def _tracks(rec, posed: set[int]):
    """``(point3D_ids, image_id, point2D_idx, point row)`` of every track element in a posed image, and the count
    of the others."""
    point_ids, image_of, index_of, row_of = [], [], [], []
    skipped = 0
    for point3D_id in sorted(rec.points3D):
        elements = [(e.image_id, e.point2D_idx) for e in rec.points3D[point3D_id].track.elements]
        kept = [e for e in elements if e[0] in posed]
        skipped += len(elements) - len(kept)
        if not kept:
            continue
        for image_id, point2D_idx in sorted(kept):
            image_of.append(image_id)
            index_of.append(point2D_idx)
            row_of.append(len(point_ids))
        point_ids.append(point3D_id)
    return (
        np.asarray(point_ids, np.int64),
        np.asarray(image_of, np.int64),
        np.asarray(index_of, np.int64),
        row_of,
        skipped,
    )


def read_colmap(model) -> ColmapModel:
    """The known-rotation data of a COLMAP sparse model (module docstring).

    Args:
        model: a folder holding ``cameras``, ``images`` and ``points3D`` (``.bin`` or ``.txt``), or a
            ``pycolmap.Reconstruction``.

    Raises:
        ImportError: without pycolmap (the ``colmap`` extra).
        FileNotFoundError, ValueError: a folder that is not a model, or a model with no posed image observing a point.
        UnsupportedCameraModel: a camera model that is neither pinhole nor one of :data:`UNDISTORTED_MODELS`.
    """
    rec = load_reconstruction(model)
    with_pose = {image_id for image_id, image in rec.images.items() if image.has_pose}
    # the elements outside the posed images are the skipped ones: a posed image in no track has none
    point3D_ids, image_of, index_of, row_of, skipped_observations = _tracks(rec, with_pose)
    observed = set(image_of.tolist())
    image_ids = np.asarray(sorted(observed), np.int64)
    skipped_images = tuple(sorted(set(rec.images) - observed))
    if image_ids.size == 0:
        raise ValueError("COLMAP model: no image with a pose observes a 3D point")
    row = {int(image_id): i for i, image_id in enumerate(image_ids)}
    cam_idx = np.asarray([row[int(i)] for i in image_of], np.int64)
    cameras, intrinsics, names, poses = [], [], [], []
    uv, observed_xy = np.empty((len(image_of), 2)), np.empty((len(image_of), 2))
    for i, image_id in enumerate(image_ids):
        image = rec.images[int(image_id)]
        camera = rec.cameras[image.camera_id]
        names.append(_camera_model(camera, int(image_id)))
        K = np.asarray(camera.calibration_matrix(), dtype=np.float64)
        poses.append(np.asarray(image.cam_from_world().matrix(), dtype=np.float64))
        cameras.append(K @ poses[-1])
        intrinsics.append(K)
        mine = np.flatnonzero(cam_idx == i)
        xy = np.asarray([image.points2D[int(k)].xy for k in index_of[mine]], dtype=np.float64).reshape(-1, 2)
        observed_xy[mine], uv[mine] = xy, _undistorted(camera, names[-1], xy)
    if not np.all(np.isfinite(uv)):
        k = int(np.flatnonzero(~np.isfinite(uv).all(axis=1))[0])
        raise ValueError(
            f"COLMAP model: image {image_of[k]}, point2D {index_of[k]} does not undistort to a finite point"
        )
    data = KnownRotationData(np.stack(cameras), cam_idx, np.asarray(row_of, np.int64), uv)
    points = np.stack([np.asarray(rec.points3D[int(p)].xyz, dtype=np.float64) for p in point3D_ids])
    poses = np.stack(poses)
    return ColmapModel(
        data, image_ids, point3D_ids, index_of, points, poses[:, :, :3], poses[:, :, 3], observed_xy,
        np.stack(intrinsics), tuple(names), skipped_images, skipped_observations, rec,
    )  # fmt: skip


def poses_from_cameras(model: ColmapModel, cameras) -> tuple[np.ndarray, np.ndarray]:
    """``(R (C, 3, 3), t (C, 3))`` of the camera matrices ``cameras = K_i [R_i | t_i]`` (any positive scale of a
    row; ``R_i`` the nearest rotation)."""
    cameras = np.asarray(cameras, dtype=np.float64)
    pose = np.linalg.solve(model.intrinsics, cameras)
    M, t = pose[:, :, :3], pose[:, :, 3]
    scale = np.cbrt(np.linalg.det(M))
    U, _, Vt = np.linalg.svd(M)
    return U @ Vt, t / scale[:, None]


def align_to_model(model: ColmapModel, R, t, points) -> tuple[np.ndarray, np.ndarray]:
    """``(t, points)`` moved by the world similarity ``X -> s X + a`` (``s > 0``, no rotation: the rotations are
    shared) that puts the camera centres ``-R_i^T t_i`` nearest, in least squares, to the model's; unchanged when
    the model's centres do not fix a scale. Reprojections and depth signs are unchanged."""
    old = -np.einsum("cji,cj->ci", model.rotations, model.translations)
    new = -np.einsum("cji,cj->ci", R, t)
    new_c, old_c = new - new.mean(axis=0), old - old.mean(axis=0)
    denominator = float(np.sum(new_c**2))
    s = float(np.sum(new_c * old_c)) / denominator if denominator > 0 else 0.0
    if not (np.isfinite(s) and s > 0):
        return np.asarray(t), np.asarray(points)
    a = old.mean(axis=0) - s * new.mean(axis=0)
    centres = s * new + a
    return -np.einsum("cij,cj->ci", R, centres), s * np.asarray(points) + a


def reprojection_errors(model: ColmapModel, R, t, points) -> np.ndarray:
    """COLMAP's reprojection error (pixels, Euclidean, through each camera's model with its distortion) of every
    observation of ``model`` at poses ``(R, t)`` and ``points``; ``inf`` behind a camera."""
    rec, data = model.reconstruction, model.data
    errors = np.full(len(data.uv), np.inf)
    X = np.asarray(points)[data.point_idx]
    for i, image_id in enumerate(model.image_ids):
        image = rec.images[int(image_id)]
        mine = np.flatnonzero(data.cam_idx == i)
        local = X[mine] @ np.asarray(R[i]).T + np.asarray(t[i])
        front = local[:, 2] > 0
        projected = np.asarray(rec.cameras[image.camera_id].img_from_cam(local, check_cheirality=False))
        errors[mine] = np.where(front, np.linalg.norm(projected - model.xy[mine], axis=1), np.inf)
    return errors


def write_colmap(model: ColmapModel, inliers, out_dir, *, R=None, t=None, points=None, text: bool = False):
    """Write the cleaned model to ``out_dir`` (created; binary, or text with ``text=True``) and return a
    :class:`WriteReport`.

    Every observation with ``inliers[k]`` false is deleted (``Reconstruction.delete_observation``; a point whose
    track falls below two views goes with it, as COLMAP does); with ``R, t, points`` (from :func:`poses_from_cameras`
    of a solution) each camera row's pose and each point's position are set. The model read is not changed.

    Raises:
        ValueError: ``inliers`` of the wrong length, or poses given for an image that shares its frame with another
            (a camera rig, whose images cannot move on their own).
    """
    pycolmap = require_pycolmap()
    inliers = np.asarray(inliers, bool).reshape(-1)
    if inliers.shape != model.point2D_idx.shape:
        raise ValueError(f"inliers: expected {model.point2D_idx.size} entries, got {inliers.size}")
    rec = pycolmap.Reconstruction(model.reconstruction)
    if R is not None:
        _set_poses(rec, model, R, t)
    if points is not None:
        for row, point3D_id in enumerate(model.point3D_ids):
            rec.points3D[int(point3D_id)].xyz = np.asarray(points[row], dtype=np.float64)
    deleted, gone = [], set()
    for k in np.flatnonzero(~inliers):
        point3D_id = int(model.point3D_ids[model.data.point_idx[k]])
        image_id = int(model.image_ids[model.data.cam_idx[k]])
        if rec.exists_point3D(point3D_id):
            rec.delete_observation(image_id, int(model.point2D_idx[k]))
            deleted.append((image_id, int(model.point2D_idx[k])))
            if not rec.exists_point3D(point3D_id):
                gone.add(point3D_id)
    lost = sum(1 for k in np.flatnonzero(inliers) if int(model.point3D_ids[model.data.point_idx[k]]) in gone)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (rec.write_text if text else rec.write)(str(out))
    return WriteReport(out, tuple(deleted), tuple(sorted(gone)), lost)


def rig_images(model: ColmapModel) -> tuple[int, ...]:
    """The ids of the camera rows whose image shares its frame with another image (a multi-camera rig): the
    known-rotation solution moves each image on its own, so their poses cannot be written into the rig."""
    rec = model.reconstruction
    return tuple(int(i) for i in model.image_ids if rec.frames[rec.images[int(i)].frame_id].num_data_ids() > 1)


def _set_poses(rec, model: ColmapModel, R, t) -> None:
    pycolmap = require_pycolmap()
    shared = rig_images(model)
    if shared:
        raise ValueError(
            f"image {shared[0]} shares its frame with other images (a camera rig; {len(shared)} such images): the "
            "known-rotation solution moves each image on its own, which the rig cannot hold"
        )
    for i, image_id in enumerate(model.image_ids):
        image = rec.images[int(image_id)]
        frame = rec.frames[image.frame_id]
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(np.asarray(R[i], dtype=np.float64)), np.asarray(t[i], np.float64))
        frame.set_cam_from_world(image.camera_id, pose)


class CleanedModel(NamedTuple):
    """The result of :func:`clean_model`.

    Attributes:
        inliers: ``(N,)`` the observations kept in the written model: ``inliers`` given, less those that reproject
            beyond ``delta`` at the solution written and those COLMAP deletes with their point.
        over_delta: ``(N,)`` the observations the removal kept that reproject beyond ``delta`` there, and are deleted.
        dropped_with_point: ``(N,)`` the observations within ``delta`` whose point is deleted all the same: it loses an
            observation and keeps fewer than two (:func:`deleted_with_point`).
        readmitted: ``(N,)`` with ``readmit=True``, the observations outside ``inliers`` kept for reprojecting within
            ``delta`` at the solution written (all False otherwise).
        errors: ``(N,)`` COLMAP's reprojection error of every observation at the solution written (pixels).
        R, t, points: the poses and points written (the model's world frame, :func:`align_to_model`).
        report: the :class:`WriteReport`, or None without ``out_dir``.
        max_error_written: the largest reprojection error of an observation of the model read back from ``out_dir``
            (NaN without ``out_dir``); ``certified`` says it is ``<= delta (1 + rtol)``.
    """

    inliers: np.ndarray
    over_delta: np.ndarray
    dropped_with_point: np.ndarray
    readmitted: np.ndarray
    errors: np.ndarray
    R: np.ndarray
    t: np.ndarray
    points: np.ndarray
    report: WriteReport | None
    max_error_written: float
    certified: bool


def clean_model(
    model: ColmapModel, inliers, cameras, points, delta, out_dir=None, *, readmit=False, rtol=1e-6, text=False
):
    """The cleaned model, certified in COLMAP's own terms: every observation it keeps reprojects within ``delta``.

    ``cameras (C, 3, 4)`` and ``points (P, 3)`` are a solution in the pixels of ``model.data`` (the removal's ``x``
    decoded, or its bundle adjustment). The poses are taken from them (:func:`poses_from_cameras`) and moved to the
    model's world frame (:func:`align_to_model`); an observation in ``inliers`` whose COLMAP reprojection error there
    exceeds ``delta`` (the max norm allows up to ``sqrt(2) delta``, the distortion changes pixels a little) is deleted
    too, and counted in ``over_delta``. With ``readmit=True`` the kept set is every observation within ``delta`` there,
    removed or not (``readmitted``): the least-squares criterion at the written solution, whose certificate is that
    every kept observation reprojects within ``delta`` and every removed one beyond it. With ``out_dir`` the model is
    written (:func:`write_colmap`) and read back, and ``certified`` says every observation of the written model
    reprojects within ``delta (1 + rtol)``.
    """
    R, t = poses_from_cameras(model, cameras)
    t, points = align_to_model(model, R, t, np.asarray(points, dtype=np.float64))
    errors = reprojection_errors(model, R, t, points)
    inliers = np.asarray(inliers, bool).reshape(-1)
    readmitted = ~inliers & (errors <= delta) if readmit else np.zeros_like(inliers)
    inliers = inliers | readmitted
    over = inliers & ~(errors <= delta)
    dropped = deleted_with_point(model, inliers & ~over)
    kept = inliers & ~over & ~dropped
    if out_dir is None:
        certified = bool(np.all(errors[kept] <= delta))
        return CleanedModel(kept, over, dropped, readmitted, errors, R, t, points, None, float("nan"), certified)
    report = write_colmap(model, inliers & ~over, out_dir, R=R, t=t, points=points, text=text)
    written = read_colmap(report.path)
    back = reprojection_errors(written, written.rotations, written.translations, written.points)
    worst = float(np.max(back)) if back.size else 0.0
    # certified: every observation of the model read back within delta, and exactly the predicted ones in it
    certified = bool(worst <= delta * (1 + rtol)) and len(written.data.uv) == int(kept.sum())
    return CleanedModel(kept, over, dropped, readmitted, errors, R, t, points, report, worst, certified)


def deleted_with_point(model: ColmapModel, kept) -> np.ndarray:
    """``(N,)`` the observations in ``kept`` that :func:`write_colmap` loses all the same: COLMAP deletes a point
    (``Reconstruction.delete_observation``) when an observation is deleted from a track of two, so a point that loses
    any observation and keeps fewer than two (its whole track in the model counted) goes, with what it kept."""
    kept = np.asarray(kept, bool)
    rows = model.data.point_idx
    size = len(model.point3D_ids)
    track = np.asarray([len(model.reconstruction.points3D[int(p)].track.elements) for p in model.point3D_ids])
    lost = np.bincount(rows, weights=(~kept).astype(np.float64), minlength=size)
    gone = (lost > 0) & (track - lost < 2)
    return kept & gone[rows]
