"""Seeded synthetic scenes for the paper's experiments (numpy ``Generator``, float64).

Cameras are pinhole ``P = K [R | -R C]`` with ``K = [[f, 0, px], [0, f, py], [0, 0, 1]]`` and a look-at
rotation (rows: right, down, forward), so ``det R = +1`` and the third coordinate of ``R (X - C)`` is
the depth. Every generator returns the measurements, the ground truth and the boolean ``is_outlier``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class HomographyScene(NamedTuple):
    """Correspondences ``src <-> dst`` (pixels) with ``dst ~ H_true src`` for the inliers."""

    src: np.ndarray
    dst: np.ndarray
    H_true: np.ndarray
    is_outlier: np.ndarray
    cameras: np.ndarray
    plane_points: np.ndarray


class TriangulationScene(NamedTuple):
    """One 3D point ``X_true`` observed at ``points[i]`` in ``cameras[i]``."""

    cameras: np.ndarray
    points: np.ndarray
    X_true: np.ndarray
    is_outlier: np.ndarray


class KnownRotationScene(NamedTuple):
    """Observations ``uv[k]`` of point ``point_idx[k]`` in camera ``cam_idx[k]``.

    ``cameras[i] = [Q_i | translations[i]]`` with ``Q_i = K R_i`` and ``translations[i] = -Q_i C_i``.
    """

    cameras: np.ndarray
    cam_idx: np.ndarray
    point_idx: np.ndarray
    uv: np.ndarray
    is_outlier: np.ndarray
    points: np.ndarray
    translations: np.ndarray


class Figure1Scene(NamedTuple):
    """1D cameras at ``centers`` measuring ``bearings_deg`` towards ``point`` (the last is the outlier);
    ``delta_deg`` is the threshold at which the scene shows the behaviour of the paper's Figure 1."""

    centers: np.ndarray
    bearings_deg: np.ndarray
    is_outlier: np.ndarray
    point: np.ndarray
    delta_deg: float


def look_at(center: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Rotation ``R`` (rows right, down, forward) of a camera at ``center`` looking at ``target``."""
    forward = target - center
    forward = forward / np.linalg.norm(forward)
    right = np.cross(up, forward)
    right = right / np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.stack([right, down, forward])


def _random_up(rng: np.random.Generator, forward: np.ndarray) -> np.ndarray:
    """A random unit vector well away from ``forward`` (random roll of the camera)."""
    while True:
        up = rng.normal(size=3)
        up = up / np.linalg.norm(up)
        if np.linalg.norm(np.cross(up, forward)) > 0.3:
            return up


def project(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Pixel projections ``(P X~)_{1,2} / (P X~)_3`` of points ``X (m, 3)`` in one camera."""
    h = X @ P[:, :3].T + P[:, 3]
    return h[:, :2] / h[:, 2:3]


def _camera(rng, center, target, focal, principal) -> np.ndarray:
    R = look_at(center, target, _random_up(rng, target - center))
    K = np.array([[focal, 0.0, principal[0]], [0.0, focal, principal[1]], [0.0, 0.0, 1.0]])
    return K @ np.concatenate([R, -(R @ center)[:, None]], axis=1)


def _fit_to_image(rng, center, X, image_size) -> np.ndarray:
    """A camera at ``center`` looking at the origin whose projections of ``X`` span ``image_size``
    pixels (the larger side of their bounding box) and are centred in ``[0, image_size]^2``."""
    unit = _camera(rng, center, np.zeros(3), 1.0, (0.0, 0.0))
    xy = project(unit, X)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    focal = image_size / float(np.max(hi - lo))
    principal = 0.5 * image_size - focal * 0.5 * (lo + hi)
    K = np.array([[focal, 0.0, principal[0]], [0.0, focal, principal[1]], [0.0, 0.0, 1.0]])
    return K @ unit


def _sphere_direction(rng, min_elevation_deg: float) -> np.ndarray:
    """A direction uniform on the unit sphere's cap ``z >= sin(min_elevation)``."""
    z = rng.uniform(np.sin(np.radians(min_elevation_deg)), 1.0)
    phi = rng.uniform(0.0, 2.0 * np.pi)
    r = np.sqrt(1.0 - z * z)
    return np.array([r * np.cos(phi), r * np.sin(phi), z])


def paper_homography_scene(
    seed,
    num_points: int = 600,
    outlier_fraction: float = 0.1,
    noise_px: float = 2.0,
    image_size: float = 100.0,
    min_elevation_deg: float = 20.0,
    noise_in: str = "both",
) -> HomographyScene:
    """The synthetic homography of the paper's Table 1 (its Section 5.1: 100 points, 2 px noise, 10% outliers).

    ``num_points`` points uniform in the unit square ``[-1/2, 1/2]^2`` of the plane ``z = 0``; two
    cameras at random directions of the unit sphere's upper hemisphere (elevation at least
    ``min_elevation_deg``, so the plane is not seen edge-on) looking at the origin. Every such point
    is in front of both cameras (``X^T C <= 1/sqrt(2) < 1``). The focal length and principal point of
    each camera make its projections span ``image_size`` pixels. Gaussian noise ``noise_px`` is added
    to both images (``noise_in="both"``, the default) or to the destination image only (``noise_in="dst"``;
    the source noise is still drawn, so the rest of the scene is the same), then
    ``round(outlier_fraction * num_points)`` extra matches uniform over
    ``[0, image_size]^2`` in both views; the rows are shuffled.

    ``H_true`` (``dst ~ H_true src``, Frobenius norm 1, ``H_33 >= 0``) is ``H_2 H_1^{-1}`` with
    ``H_i = K_i [r1 r2 t]_i`` the plane-to-image homographies.
    """
    if noise_in not in ("both", "dst"):
        raise ValueError(f"noise_in must be 'both' or 'dst', got {noise_in!r}")
    rng = np.random.default_rng(seed)
    plane = rng.uniform(-0.5, 0.5, size=(num_points, 2))
    X = np.concatenate([plane, np.zeros((num_points, 1))], axis=1)
    cameras = np.stack([_fit_to_image(rng, _sphere_direction(rng, min_elevation_deg), X, image_size) for _ in range(2)])
    src_noise = noise_px * rng.normal(size=(num_points, 2))
    src = project(cameras[0], X) + (src_noise if noise_in == "both" else 0.0)
    dst = project(cameras[1], X) + noise_px * rng.normal(size=(num_points, 2))
    num_out = int(round(outlier_fraction * num_points))
    src = np.concatenate([src, rng.uniform(0.0, image_size, size=(num_out, 2))])
    dst = np.concatenate([dst, rng.uniform(0.0, image_size, size=(num_out, 2))])
    is_outlier = np.concatenate([np.zeros(num_points, bool), np.ones(num_out, bool)])
    order = rng.permutation(num_points + num_out)
    plane_h = [cam[:, [0, 1, 3]] for cam in cameras]
    H = plane_h[1] @ np.linalg.inv(plane_h[0])
    H = H / np.linalg.norm(H) * (1.0 if H[2, 2] >= 0 else -1.0)
    return HomographyScene(
        src=src[order],
        dst=dst[order],
        H_true=H,
        is_outlier=is_outlier[order],
        cameras=cameras,
        plane_points=np.concatenate([plane, np.full((num_out, 2), np.nan)])[order],
    )


def _gross_offsets(rng, count: int, gross_px: tuple[float, float]) -> np.ndarray:
    """``count`` offsets of random direction and length uniform in ``gross_px``."""
    angle = rng.uniform(0.0, 2.0 * np.pi, size=count)
    length = rng.uniform(gross_px[0], gross_px[1], size=count)
    return length[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)


def triangulation_scene(
    seed,
    num_cameras: int = 20,
    outlier_fraction: float = 0.2,
    noise_px: float = 1.0,
    radius: float = 5.0,
    focal: float = 500.0,
    image_size: float = 640.0,
    gross_px: tuple[float, float] = (20.0, 200.0),
) -> TriangulationScene:
    """A 3D point ``X_true`` (normal, sigma 0.1, near the origin) seen by ``num_cameras`` cameras at
    random directions and distance ``radius`` from the origin, looking at it (all in front).

    Observations get Gaussian noise ``noise_px``; ``round(outlier_fraction * num_cameras)`` of them,
    chosen at random, get an extra offset of random direction and length uniform in ``gross_px``.
    """
    rng = np.random.default_rng(seed)
    X = 0.1 * rng.normal(size=3)
    principal = (0.5 * image_size, 0.5 * image_size)
    cameras = []
    for _ in range(num_cameras):
        direction = rng.normal(size=3)
        center = radius * direction / np.linalg.norm(direction)
        cameras.append(_camera(rng, center, np.zeros(3), focal, principal))
    cameras = np.stack(cameras)
    points = np.concatenate([project(P, X[None]) for P in cameras])
    points = points + noise_px * rng.normal(size=points.shape)
    num_out = int(round(outlier_fraction * num_cameras))
    is_outlier = np.zeros(num_cameras, bool)
    is_outlier[rng.choice(num_cameras, size=num_out, replace=False)] = True
    points[is_outlier] += _gross_offsets(rng, num_out, gross_px)
    return TriangulationScene(cameras=cameras, points=points, X_true=X, is_outlier=is_outlier)


def known_rotation_scene(
    seed,
    num_cameras: int = 10,
    num_points: int = 200,
    outlier_fraction: float = 0.05,
    noise_px: float = 0.5,
    views_per_point: tuple[int, int] = (2, 6),
    radius: float = 5.0,
    focal: float = 500.0,
    image_size: float = 640.0,
    gross_px: tuple[float, float] = (10.0, 100.0),
    chunk: int = 8192,
) -> KnownRotationScene:
    """A point cloud (uniform in the unit ball) and ``num_cameras`` cameras at random directions and
    distance ``radius`` looking at the origin, so every depth lies in ``[radius - 1, radius + 1]``.

    Point ``j`` is observed in a random subset of ``k_j`` distinct cameras, ``k_j`` uniform in
    ``views_per_point`` (clipped to ``[2, num_cameras]``). Subsets are drawn ``chunk`` points at a
    time (memory ``O(chunk * C + N)``, not ``O(P * C)``). Observations get Gaussian noise
    ``noise_px``; ``round(outlier_fraction * N)`` of them get a gross offset of length in ``gross_px``.
    ``translations[i] = cameras[i][:, 3]``.
    """
    if num_cameras < 2:
        raise ValueError(f"num_cameras must be at least 2, got {num_cameras}")
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=(num_points, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    X = direction * rng.uniform(0.0, 1.0, size=(num_points, 1)) ** (1.0 / 3.0)
    principal = (0.5 * image_size, 0.5 * image_size)
    cameras = []
    for _ in range(num_cameras):
        d = rng.normal(size=3)
        cameras.append(_camera(rng, radius * d / np.linalg.norm(d), np.zeros(3), focal, principal))
    cameras = np.stack(cameras)
    lo = max(2, min(views_per_point[0], num_cameras))
    hi = max(lo, min(views_per_point[1], num_cameras))
    views = rng.integers(lo, hi + 1, size=num_points)
    cam_parts, point_parts = [], []
    for start in range(0, num_points, chunk):
        stop = min(start + chunk, num_points)
        order = np.argsort(rng.random((stop - start, num_cameras)), axis=1)[:, :hi]
        keep = np.arange(hi)[None, :] < views[start:stop, None]
        cam_parts.append(order[keep])
        point_parts.append(np.broadcast_to(np.arange(start, stop)[:, None], keep.shape)[keep])
    cam_idx = np.concatenate(cam_parts).astype(np.int64)
    point_idx = np.concatenate(point_parts).astype(np.int64)
    h = np.einsum("nab,nb->na", cameras[cam_idx, :, :3], X[point_idx]) + cameras[cam_idx, :, 3]
    uv = h[:, :2] / h[:, 2:3] + noise_px * rng.normal(size=(cam_idx.size, 2))
    num_out = int(round(outlier_fraction * cam_idx.size))
    is_outlier = np.zeros(cam_idx.size, bool)
    is_outlier[rng.choice(cam_idx.size, size=num_out, replace=False)] = True
    uv[is_outlier] += _gross_offsets(rng, num_out, gross_px)
    return KnownRotationScene(
        cameras=cameras,
        cam_idx=cam_idx,
        point_idx=point_idx,
        uv=uv,
        is_outlier=is_outlier,
        points=X,
        translations=cameras[:, :, 3].copy(),
    )


def figure1_scene(seed=0, noise_deg: float = 1.0, outlier_deg: float = -30.0) -> Figure1Scene:
    """The 1D triangulation of the paper's Figure 1: a 2D point at the origin, five cameras at
    ``x = -2, -1, 0, 1, 2`` on the line ``y = -8`` with Gaussian bearing noise ``noise_deg`` (sigma),
    and a sixth camera at ``(-8, -8)`` whose bearing is off by ``outlier_deg``. Bearings in degrees,
    counter-clockwise from the x axis.

    The paper does not give the layout; this one was chosen so that, at ``delta_deg = 2``, the exact L1
    program (Algorithm 2) violates four inliers and keeps the outlier, while Algorithm 1 removes the
    outlier and two inliers (checked with HiGHS for seed 0 and 29 of seeds 0-29). The nearly parallel
    inlier rays leave the depth of the point poorly determined, which is what lets L1 be fooled.
    """
    rng = np.random.default_rng(seed)
    point = np.zeros(2)
    centers = np.array([[-2.0, -8.0], [-1.0, -8.0], [0.0, -8.0], [1.0, -8.0], [2.0, -8.0], [-8.0, -8.0]])
    ray = point - centers
    bearings = np.degrees(np.arctan2(ray[:, 1], ray[:, 0]))
    bearings[:5] += noise_deg * rng.normal(size=5)
    bearings[5] += outlier_deg
    is_outlier = np.zeros(6, bool)
    is_outlier[5] = True
    return Figure1Scene(centers=centers, bearings_deg=bearings, is_outlier=is_outlier, point=point, delta_deg=2.0)


class SequenceScene(NamedTuple):
    """A camera sequence in the generic format: ``cameras[i]`` is an uncalibrated ``P_i = lambda_i K_i [R_i | t_i]``
    (pixels, arbitrary nonzero scale ``lambda_i`` of either sign, as a file of P matrices holds them) and
    ``uv[k]`` the observation of point ``point_idx[k]`` in camera ``cam_idx[k]``, ordered by track.

    ``image_size = (width, height)`` in pixels; every noise-free projection lies inside the image, in front of its
    camera. ``points`` are the true 3D points; ``is_outlier`` is all False (see :func:`plant_uniform_outliers`).
    """

    cameras: np.ndarray
    cam_idx: np.ndarray
    point_idx: np.ndarray
    uv: np.ndarray
    is_outlier: np.ndarray
    points: np.ndarray
    image_size: tuple[float, float]


def _sequence_cameras(rng, num_cameras, arc_deg, radius, image_size, focal_spread) -> np.ndarray:
    """Cameras on an arc of ``arc_deg`` degrees (radius ``radius``, at a gentle random elevation) looking at the
    origin, each with its own focal length (``1 +- focal_spread`` times one that fits the unit ball in the image),
    principal point near the image centre and a random scale and sign of ``P``."""
    width, height = image_size
    angles = np.radians(rng.uniform(0.0, 360.0) + np.linspace(0.0, arc_deg, num_cameras))
    elevation = np.radians(rng.uniform(10.0, 30.0, size=num_cameras))
    centers = radius * np.stack(
        [np.cos(angles) * np.cos(elevation), np.sin(angles) * np.cos(elevation), np.sin(elevation)], axis=1
    )
    # The unit ball at distance `radius` subtends a half-angle asin(1 / radius): its image, 0.8 of the smaller side
    # at the base focal length, stays inside the image with the focal spread (<= 10%) and the principal offset (2%).
    base = 0.4 * min(width, height) / np.tan(np.arcsin(1.0 / radius))
    cameras = []
    for center in centers:
        R = look_at(center, np.zeros(3), np.array([0.0, 0.0, 1.0]))
        focal = base * rng.uniform(1.0 - focal_spread, 1.0 + focal_spread)
        principal = 0.5 * np.array([width, height]) + rng.uniform(-0.02, 0.02, size=2) * np.array([width, height])
        K = np.array([[focal, 0.0, principal[0]], [0.0, focal, principal[1]], [0.0, 0.0, 1.0]])
        scale = rng.uniform(0.5, 2.0) * rng.choice([-1.0, 1.0])
        cameras.append(scale * (K @ np.concatenate([R, -(R @ center)[:, None]], axis=1)))
    return np.stack(cameras)


def sequence_scene(
    seed,
    num_cameras: int = 12,
    num_points: int = 3000,
    track_length: tuple[int, int] = (2, 12),
    noise_px: float = 0.5,
    image_size: tuple[float, float] = (720.0, 576.0),
    arc_deg: float = 120.0,
    radius: float = 5.0,
    focal_spread: float = 0.1,
) -> SequenceScene:
    """A realistic image sequence for known-rotation structure and motion (no outliers; plant them with
    :func:`plant_uniform_outliers`).

    ``num_cameras`` cameras follow an arc of ``arc_deg`` degrees at distance ``radius`` around the origin, looking
    at it, with focal lengths varying by ``+- focal_spread`` (uncalibrated ``P`` of arbitrary scale and sign). Points
    are uniform in the unit ball. Point ``j`` is tracked through ``L_j`` *consecutive* cameras (as feature tracks
    of a sequence are), ``L_j`` uniform in ``track_length`` (clipped to ``[2, num_cameras]``), starting at a
    uniform camera. Observations get Gaussian noise ``noise_px`` (pixels, per coordinate). About
    ``num_points * mean(L)`` observations (``7 * num_points`` with the defaults).
    """
    if num_cameras < 2:
        raise ValueError(f"num_cameras must be at least 2, got {num_cameras}")
    if radius <= 1.0:
        raise ValueError(f"radius must exceed 1 (the points fill the unit ball), got {radius}")
    rng = np.random.default_rng(seed)
    cameras = _sequence_cameras(rng, num_cameras, arc_deg, radius, image_size, focal_spread)
    direction = rng.normal(size=(num_points, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    X = direction * rng.uniform(0.0, 1.0, size=(num_points, 1)) ** (1.0 / 3.0)
    lo = max(2, min(track_length[0], num_cameras))
    hi = max(lo, min(track_length[1], num_cameras))
    length = rng.integers(lo, hi + 1, size=num_points)
    first = rng.integers(0, num_cameras - length + 1)
    point_idx = np.repeat(np.arange(num_points), length)
    offsets = np.arange(point_idx.size) - np.repeat(np.cumsum(length) - length, length)
    cam_idx = (np.repeat(first, length) + offsets).astype(np.int64)
    h = np.einsum("nab,nb->na", cameras[cam_idx, :, :3], X[point_idx]) + cameras[cam_idx, :, 3]
    uv = h[:, :2] / h[:, 2:3] + noise_px * rng.normal(size=(cam_idx.size, 2))
    return SequenceScene(
        cameras=cameras,
        cam_idx=cam_idx,
        point_idx=point_idx.astype(np.int64),
        uv=uv,
        is_outlier=np.zeros(cam_idx.size, bool),
        points=X,
        image_size=(float(image_size[0]), float(image_size[1])),
    )


def plant_uniform_outliers(scene, fraction: float, seed, image_size=None):
    """Replace ``round(fraction * N)`` observations, chosen uniformly without replacement, by pixels uniform in the
    image ``[0, width] x [0, height]`` (gross mismatches, as wrong feature matches give).

    Args:
        scene: any NamedTuple with ``uv (N, 2)`` (e.g. :class:`SequenceScene`, a known-rotation data set); its
            ``is_outlier`` field, when it has one, is OR-ed with the planted mask.
        fraction: share of the observations to replace, in ``[0, 1]``.
        seed: seed of the numpy ``Generator`` (independent of the scene's).
        image_size: ``(width, height)`` in pixels; default ``scene.image_size``.

    Returns:
        ``(scene, planted)``: a copy of the scene with the new ``uv`` and the ``(N,)`` bool mask of the replaced
        observations.
    """
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"fraction must lie in [0, 1], got {fraction}")
    size = getattr(scene, "image_size", None) if image_size is None else image_size
    if size is None:
        raise ValueError("image_size is required for a scene without an image_size field")
    rng = np.random.default_rng(seed)
    uv = np.array(scene.uv, dtype=np.float64, copy=True)
    count = int(round(fraction * uv.shape[0]))
    planted = np.zeros(uv.shape[0], bool)
    planted[rng.choice(uv.shape[0], size=count, replace=False)] = True
    uv[planted] = rng.uniform(0.0, 1.0, size=(count, 2)) * np.asarray(size, np.float64)
    fields = {"uv": uv}
    if hasattr(scene, "is_outlier"):
        fields["is_outlier"] = np.asarray(scene.is_outlier, bool) | planted
    return scene._replace(**fields), planted
