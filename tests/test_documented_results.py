"""Inputs that are legal but unusual give a documented, certified result."""

import numpy as np
import pytest

from dualoutlier_jax.algorithms import iterated_dual_host, l1_host
from dualoutlier_jax.problems.fractional import residuals
from dualoutlier_jax.problems.known_rotation import known_rotation_problem
from dualoutlier_jax.problems.triangulation import triangulation_problem
from dualoutlier_jax.status import RESULTS
from dualoutlier_jax.synthetic import known_rotation_scene, triangulation_scene

pytest.importorskip("cvxpy")


def test_camera_seeing_the_point_behind_it_is_an_outlier():
    scene = triangulation_scene(3, outlier_fraction=0.0)
    cameras = scene.cameras.copy()
    # Move camera 0's centre C to 2X - C (same orientation): X projects to the same pixel, but behind it.
    M = cameras[0][:, :3]
    centre = -np.linalg.solve(M, cameras[0][:, 3])
    cameras[0][:, 3] = -M @ (2 * scene.X_true - centre)
    problem = triangulation_problem(cameras, scene.points, 2.0)
    r = np.asarray(residuals(problem, scene.X_true))
    assert np.isinf(r[0]) and np.all(np.isfinite(r[1:]))
    for run in (iterated_dual_host, l1_host):
        result = run(problem, "exact")
        assert result.status == RESULTS.certified
        assert not result.inliers[0]
        assert result.inliers[1:].mean() >= 0.8  # Algorithm 1 may take up to n = 3 inliers with it


def test_known_rotation_planted_outliers_found():
    scene = known_rotation_scene(0, num_cameras=6, num_points=40, outlier_fraction=0.05)
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 2.0)
    for run in (l1_host, iterated_dual_host):
        result = run(problem, "exact")
        assert result.status == RESULTS.certified, result.message
        recall = np.mean(~result.inliers[scene.is_outlier])
        assert recall >= 0.9
        assert result.max_inlier_residual <= 2.0 * (1 + 1e-6)
