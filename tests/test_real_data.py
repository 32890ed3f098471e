"""Algorithms on the real data sets in ../shared/data (skipped cleanly when absent)."""

from pathlib import Path

import numpy as np
import pytest

from dualoutlier_jax.algorithms import iterated_dual_host, l1_host
from dualoutlier_jax.io import load_dinosaur, load_homogr_model, load_homogr_pair
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.problems.known_rotation import known_rotation_problem
from dualoutlier_jax.status import RESULTS

pytest.importorskip("cvxpy")
from dualoutlier_jax.reference import ExactBackend  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
DINO = DATA / "oxford_dinosaur"
HOMOGR = DATA / "homography_homogr" / "homogr"


@pytest.mark.slow
@pytest.mark.skipif(not (DINO / "viff.xy").is_file(), reason="dinosaur data not present")
def test_dinosaur_l1_exact():
    """With unit-q3 cameras and normalised image coordinates, the exact L1 program at
    delta = 5 px removes about 100 of 16432 observations (the paper: 179), all for reprojection error."""
    data = load_dinosaur(DINO / "viff.xy", DINO / "dino_Ps.mat")
    problem = known_rotation_problem(data.cameras, data.cam_idx, data.point_idx, data.uv, 5.0)
    backend = ExactBackend(lp_options=(("solver", "ipm"),))  # L1 needs no vertex duals; IPM is faster here
    result = l1_host(problem, backend)
    assert result.status == RESULTS.certified, result.message
    assert 50 <= result.n_removed <= 300
    assert result.max_inlier_residual <= 5.0 * (1 + 1e-6)


@pytest.mark.skipif(not HOMOGR.is_dir(), reason="homogr data not present")
@pytest.mark.parametrize("scene", ["adam", "city", "LePoint2", "boat"])
def test_homogr_pairs_certified(scene):
    xA, xB, is_gt = load_homogr_pair(HOMOGR / f"{scene}_pts.txt")
    H = load_homogr_model(HOMOGR / f"{scene}_model.txt")
    src, dst = xB[~is_gt], xA[~is_gt]  # x_A ~ H x_B: residual measured in image A
    problem = homography_problem(src, dst, 5.0)
    proj = np.c_[src, np.ones(len(src))] @ H.T
    truth = np.max(np.abs(proj[:, :2] / proj[:, 2:] - dst), axis=1) <= 5.0
    for run in (l1_host, iterated_dual_host):
        result = run(problem, "exact")
        assert result.status == RESULTS.certified, result.message
        assert result.max_inlier_residual <= 5.0 * (1 + 1e-6)
        if run is iterated_dual_host:
            assert all(len(r) <= 9 for r in result.removed_per_iteration)
        # On these pairs the majority is correct: what is kept agrees with the ground-truth H.
        kept_correct = np.mean(truth[result.inliers]) if result.inliers.any() else 0.0
        assert kept_correct >= 0.8, (scene, run.__name__, kept_correct)
