"""Synthetic scenes: determinism, geometry of the ground truth, outlier planting, scaling."""

import time

import numpy as np
import pytest
from scipy.optimize import linprog

from dualoutlier_jax import synthetic
from dualoutlier_jax.problems.rows import explicit_program
from dualoutlier_jax.problems.triangulation import triangulation_1d_problem


def _same(a, b):
    for left, right in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(left), np.asarray(right))


@pytest.mark.parametrize(
    "make",
    [
        synthetic.paper_homography_scene,
        synthetic.triangulation_scene,
        synthetic.known_rotation_scene,
        synthetic.figure1_scene,
    ],
)
def test_scenes_are_deterministic(make):
    _same(make(5), make(5))
    assert not np.array_equal(np.asarray(make(5)[1]), np.asarray(make(6)[1]))


def test_paper_homography_scene_geometry():
    sc = synthetic.paper_homography_scene(0)
    assert sc.src.shape == sc.dst.shape == (660, 2)
    assert sc.is_outlier.sum() == 60 and sc.is_outlier.dtype == bool
    inlier = ~sc.is_outlier
    plane = sc.plane_points[inlier]
    assert np.all(np.abs(plane) <= 0.5) and np.all(np.isnan(sc.plane_points[sc.is_outlier]))
    X = np.c_[plane, np.zeros(len(plane)), np.ones(len(plane))]
    clean = []
    for P in sc.cameras:
        h = X @ P.T
        M = P[:, :3]
        assert np.all(np.sign(np.linalg.det(M)) * h[:, 2] > 0), "points behind a camera"
        xy = h[:, :2] / h[:, 2:3]
        extent = xy.max(axis=0) - xy.min(axis=0)
        assert np.max(extent) == pytest.approx(100.0, rel=0.05)
        assert xy.min() > -5.0 and xy.max() < 105.0
        clean.append(xy)
    h = np.c_[clean[0], np.ones(len(plane))] @ sc.H_true.T
    np.testing.assert_allclose(h[:, :2] / h[:, 2:3], clean[1], atol=1e-8)
    assert np.linalg.norm(sc.H_true) == pytest.approx(1.0)
    noise = np.r_[sc.src[inlier] - clean[0], sc.dst[inlier] - clean[1]]
    assert np.std(noise) == pytest.approx(2.0, rel=0.1)
    assert np.all((sc.src[sc.is_outlier] >= 0) & (sc.src[sc.is_outlier] <= 100.0))


def test_triangulation_scene():
    sc = synthetic.triangulation_scene(0, num_cameras=20, outlier_fraction=0.2, noise_px=1.0)
    assert sc.cameras.shape == (20, 3, 4) and sc.points.shape == (20, 2)
    assert sc.is_outlier.sum() == 4
    h = np.einsum("mab,b->ma", sc.cameras, np.r_[sc.X_true, 1.0])
    assert np.all(h[:, 2] > 0)
    error = np.linalg.norm(h[:, :2] / h[:, 2:3] - sc.points, axis=1)
    assert np.all(error[~sc.is_outlier] < 6.0)
    assert np.all(error[sc.is_outlier] > 20.0 - 6.0)


def test_known_rotation_scene_structure():
    sc = synthetic.known_rotation_scene(0, num_cameras=10, num_points=200, outlier_fraction=0.05)
    N = len(sc.uv)
    assert sc.cam_idx.shape == sc.point_idx.shape == sc.is_outlier.shape == (N,)
    views = np.bincount(sc.point_idx, minlength=200)
    assert views.min() >= 2 and views.max() <= 6
    pairs = sc.cam_idx * 200 + sc.point_idx
    assert np.unique(pairs).size == N
    assert sc.is_outlier.sum() == round(0.05 * N)
    np.testing.assert_array_equal(sc.translations, sc.cameras[:, :, 3])
    h = np.einsum("nab,nb->na", sc.cameras[sc.cam_idx, :, :3], sc.points[sc.point_idx]) + sc.translations[sc.cam_idx]
    depth = h[:, 2] / np.linalg.norm(sc.cameras[sc.cam_idx, 2, :3], axis=1)
    assert depth.min() >= 4.0 and depth.max() <= 6.0
    error = np.linalg.norm(h[:, :2] / h[:, 2:3] - sc.uv, axis=1)
    assert np.all(error[~sc.is_outlier] < 4.0) and np.all(error[sc.is_outlier] > 10.0 - 4.0)


def test_known_rotation_scene_scales():
    start = time.perf_counter()
    sc = synthetic.known_rotation_scene(1, num_cameras=200, num_points=100_000, views_per_point=(2, 4))
    assert time.perf_counter() - start < 10.0
    assert np.bincount(sc.point_idx, minlength=100_000).min() >= 2
    assert np.bincount(sc.cam_idx, minlength=200).min() > 0
    assert sc.uv.shape[0] <= 400_000


def _l1_violated(problem):
    program = explicit_program(problem)
    G, g, n = program.G.toarray(), program.g, program.n
    rows = len(g)
    res = linprog(
        np.r_[np.zeros(n), np.ones(rows)],
        A_ub=np.c_[G, -np.eye(rows)],
        b_ub=g,
        bounds=[(None, None)] * n + [(0, None)] * rows,
        method="highs",
    )
    assert res.status == 0
    violated = np.zeros(problem.num_measurements, bool)
    np.logical_or.at(violated, program.row_owner, res.x[n:] > 1e-9)
    return violated


def test_figure1_scene():
    sc = synthetic.figure1_scene(0)
    assert sc.centers.shape == (6, 2) and sc.bearings_deg.shape == (6,)
    np.testing.assert_array_equal(sc.is_outlier, [False] * 5 + [True])
    np.testing.assert_allclose(sc.centers[:5, 1], -8.0)
    true = np.degrees(np.arctan2(-sc.centers[:, 1], -sc.centers[:, 0]))
    error = sc.bearings_deg - true
    assert np.all(np.abs(error[:5]) < 4.0) and error[5] == pytest.approx(-30.0)
    violated = _l1_violated(triangulation_1d_problem(sc.centers, sc.bearings_deg, sc.delta_deg))
    assert not violated[5] and violated[:5].sum() == 4
