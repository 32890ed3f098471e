"""Dataset readers: numpy float64 out, ValueError naming the file and line for malformed input.

* Oxford dinosaur: ``viff.xy`` (one track per line, ``x1 y1 ... x36 y36``, ``-1 -1`` = missing) and
  ``dino_Ps.mat`` (``loadmat(f)['P'][0][i]`` is camera ``i``, 3x4).
* CMP homogr: ``<scene>_pts.txt`` (``xA yA 1 xB yB 1 flag``, flag 1 = annotated ground truth) and
  ``<scene>_model.txt`` (3x3, ``x_A ~ H x_B``).
* Generic: correspondences ``x1 y1 x2 y2`` per line; known-rotation cameras ``.npz`` (key ``P``,
  ``(C, 3, 4)``) with observations CSV ``camera,point,u,v``.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

_SPLIT = re.compile(r"[,\s]+")


class KnownRotationData(NamedTuple):
    """Cameras ``(C, 3, 4)`` and observations ``uv[k]`` of point ``point_idx[k]`` in ``cam_idx[k]``."""

    cameras: np.ndarray
    cam_idx: np.ndarray
    point_idx: np.ndarray
    uv: np.ndarray


def _read_table(path, columns: int | None, *, comment: str = "#", skip_header: bool = False) -> np.ndarray:
    """Numeric rows of a whitespace / comma separated text file (``comment`` to end of line ignored).

    With ``columns`` every non-empty line must have that many fields; otherwise all lines must agree.
    With ``skip_header`` a first non-empty line that does not parse as numbers is skipped.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    rows: list[list[float]] = []
    width = columns
    first = True
    with path.open("r") as handle:
        for lineno, line in enumerate(handle, start=1):
            text = line.split(comment, 1)[0].strip() if comment else line.strip()
            if not text:
                continue
            fields = [f for f in _SPLIT.split(text) if f]
            try:
                values = [float(f) for f in fields]
            except ValueError as err:
                if first and skip_header:
                    first = False
                    continue
                raise ValueError(f"{path}:{lineno}: cannot parse numbers from {text[:80]!r}") from err
            first = False
            if width is None:
                width = len(values)
            if len(values) != width:
                raise ValueError(f"{path}:{lineno}: expected {width} columns, got {len(values)}")
            if not all(np.isfinite(values)):
                raise ValueError(f"{path}:{lineno}: non-finite value in {text[:80]!r}")
            rows.append(values)
    if not rows:
        raise ValueError(f"{path}: no data rows")
    return np.asarray(rows, dtype=np.float64)


def load_dinosaur(tracks_path, cameras_path) -> KnownRotationData:
    """The Oxford dinosaur: 36 cameras, 4983 tracks, 16432 projections (with the original files).

    ``point_idx`` is the track (line) index and ``cam_idx`` the view; entries with both coordinates
    ``-1`` are missing. Observations are ordered by track, then view.
    """
    import scipy.io

    cameras_path = Path(cameras_path)
    if not cameras_path.is_file():
        raise FileNotFoundError(f"{cameras_path}: no such file")
    mat = scipy.io.loadmat(cameras_path)
    if "P" not in mat:
        raise ValueError(f"{cameras_path}: no variable 'P' (found {sorted(k for k in mat if k[0] != '_')})")
    cells = np.asarray(mat["P"]).reshape(-1)
    cameras = []
    for index, cell in enumerate(cells):
        P = np.asarray(cell, dtype=np.float64)
        if P.shape != (3, 4) or not np.all(np.isfinite(P)):
            raise ValueError(f"{cameras_path}: P[0][{index}] is not a finite 3x4 matrix (shape {P.shape})")
        cameras.append(P)
    cameras = np.stack(cameras)
    tracks = _read_table(tracks_path, 2 * cameras.shape[0])
    xy = tracks.reshape(tracks.shape[0], cameras.shape[0], 2)
    seen = ~np.all(xy == -1.0, axis=2)
    point_idx, cam_idx = np.nonzero(seen)
    return KnownRotationData(
        cameras=cameras,
        cam_idx=cam_idx.astype(np.int64),
        point_idx=point_idx.astype(np.int64),
        uv=xy[point_idx, cam_idx],
    )


def load_homogr_pair(pts_path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(xA (m, 2), xB (m, 2), is_ground_truth (m,))`` from a homogr ``<scene>_pts.txt``.

    Rows are ``xA yA wA xB yB wB flag``; homogeneous coordinates are divided by ``w`` (ValueError
    naming the line if ``w`` is 0). ``is_ground_truth`` is ``flag == 1`` (the annotated points); the
    tentative matches, outliers included, have flag 0.
    """
    table = _read_table(pts_path, 7)
    w = table[:, [2, 5]]
    if np.any(w == 0):
        line = int(np.flatnonzero(np.any(w == 0, axis=1))[0])
        raise ValueError(f"{pts_path}: data row {line + 1} has a zero homogeneous coordinate")
    flag = table[:, 6]
    if np.any((flag != 0) & (flag != 1)):
        line = int(np.flatnonzero((flag != 0) & (flag != 1))[0])
        raise ValueError(f"{pts_path}: data row {line + 1} has flag {flag[line]}, expected 0 or 1")
    xA = table[:, 0:2] / table[:, 2:3]
    xB = table[:, 3:5] / table[:, 5:6]
    return xA, xB, flag == 1


def load_homogr_model(model_path) -> np.ndarray:
    """The 3x3 ground-truth homography of a homogr scene; direction ``x_A ~ H x_B``."""
    H = _read_table(model_path, 3)
    if H.shape != (3, 3):
        raise ValueError(f"{model_path}: expected 3 rows of 3 numbers, got {H.shape[0]} rows")
    return H


def load_pairs_txt(path) -> tuple[np.ndarray, np.ndarray]:
    """``(x1 (m, 2), x2 (m, 2))`` from a text file with columns ``x1 y1 x2 y2`` (whitespace or comma
    separated, ``#`` comments, an optional non-numeric header line)."""
    table = _read_table(path, 4, skip_header=True)
    return table[:, 0:2], table[:, 2:4]


def load_known_rotation(cameras_npz, observations_csv) -> KnownRotationData:
    """Generic known-rotation data: ``cameras_npz`` holds ``P (C, 3, 4)``; ``observations_csv`` has the
    header ``camera,point,u,v`` (or none) and one observation per line (integer camera and point)."""
    cameras_npz = Path(cameras_npz)
    if not cameras_npz.is_file():
        raise FileNotFoundError(f"{cameras_npz}: no such file")
    with np.load(cameras_npz) as data:
        if "P" not in data:
            raise ValueError(f"{cameras_npz}: no array 'P' (found {sorted(data.files)})")
        cameras = np.asarray(data["P"], dtype=np.float64)
    if cameras.ndim != 3 or cameras.shape[1:] != (3, 4):
        raise ValueError(f"{cameras_npz}: P must have shape (C, 3, 4), got {cameras.shape}")
    if not np.all(np.isfinite(cameras)):
        index = int(np.flatnonzero(~np.isfinite(cameras).all(axis=(1, 2)))[0])
        raise ValueError(f"{cameras_npz}: P[{index}] has a non-finite entry")
    path = Path(observations_csv)
    header_lines = _header_line(path)
    table = _read_table(path, 4, skip_header=header_lines)
    ids = table[:, :2]
    if np.any(ids != np.round(ids)) or np.any(ids < 0):
        row = int(np.flatnonzero(np.any((ids != np.round(ids)) | (ids < 0), axis=1))[0])
        raise ValueError(f"{path}: data row {row + 1}: camera and point must be non-negative integers")
    cam_idx = ids[:, 0].astype(np.int64)
    if np.any(cam_idx >= cameras.shape[0]):
        row = int(np.flatnonzero(cam_idx >= cameras.shape[0])[0])
        raise ValueError(f"{path}: data row {row + 1}: camera {cam_idx[row]} out of range [0, {cameras.shape[0]})")
    return KnownRotationData(cameras=cameras, cam_idx=cam_idx, point_idx=ids[:, 1].astype(np.int64), uv=table[:, 2:4])


def _header_line(path: Path) -> bool:
    """True when the first non-empty line of ``path`` is the header ``camera,point,u,v``."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    with path.open("r") as handle:
        for lineno, line in enumerate(handle, start=1):
            text = line.split("#", 1)[0].strip()
            if not text:
                continue
            fields = [f.lower() for f in _SPLIT.split(text) if f]
            if fields == ["camera", "point", "u", "v"]:
                return True
            try:
                [float(f) for f in fields]
            except ValueError as err:
                message = f"{path}:{lineno}: expected the header 'camera,point,u,v', got {text!r}"
                raise ValueError(message) from err
            return False
    return False
