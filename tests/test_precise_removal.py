"""Precise removal (issue 22): ``l1-readmit`` on a synthetic reconstruction of about 20k observations with 3% planted
gross outliers meets the targets (planted recall >= 0.95, at most 2% of the good observations removed, certified),
and a broken re-admission is caught by the certification."""

import inspect

import numpy as np
import pytest

from dualoutlier_jax.pipeline import structure_and_motion
from dualoutlier_jax.problems.fractional import residuals
from dualoutlier_jax.problems.known_rotation import known_rotation_problem, known_rotation_x
from dualoutlier_jax.sfm import readmit
from dualoutlier_jax.sfm.readmit import ReadmitSettings, certify_readmission, l1_readmit
from dualoutlier_jax.sfm.tracks import joint_problem, track_batch
from dualoutlier_jax.solvers.certificates import certify_feasible
from dualoutlier_jax.status import RESULTS
from dualoutlier_jax.synthetic import plant_uniform_outliers, sequence_scene

DELTA = 5.0


def _planted(num_points: int, fraction: float, seed: int):
    scene = sequence_scene(seed, num_cameras=12, num_points=num_points)
    scene, planted = plant_uniform_outliers(scene, fraction, seed + 1)
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, DELTA)
    return scene, planted, problem


@pytest.fixture(scope="module")
def run():
    scene, planted, problem = _planted(3000, 0.03, 0)
    return scene, planted, problem, l1_readmit(problem, "ipm")


def test_targets_on_20k_observations_with_3_percent_planted(run):
    scene, planted, problem, result = run
    assert 19_000 <= planted.size <= 23_000
    assert result.status == RESULTS.certified, result.message
    removed = ~result.inliers
    recall = removed[planted].mean()
    good_removed = removed[~planted].mean()
    assert recall >= 0.95, recall
    assert good_removed <= 0.02, good_removed
    # Independent of the method: the kept set is consistent at the returned x, every removed one is not.
    assert certify_feasible(problem, result.inliers, result.x).valid
    res = np.asarray(residuals(problem, result.x))
    assert res[result.inliers].max() <= DELTA * (1 + 1e-6)
    stages = result.stages
    first = stages["algorithm2"]
    assert first["status"] == "certified" and first["removed"] > stages["final"]["removed"]
    assert stages["final"] == {"removed": result.n_removed, "kept": int(result.inliers.sum()), "certified": True}
    assert stages["readmission"]["readmitted"] - stages["readmission"]["dropped"] == (
        first["removed"] - result.n_removed
    )
    assert result.to_dict()["stages"] == stages


def test_certification_catches_a_broken_readmission(run):
    _, _, problem, result = run
    res = np.asarray(residuals(problem, result.x))
    bad = np.flatnonzero(~result.inliers & (res > 2 * DELTA))[0]
    inliers = result.inliers.copy()
    inliers[bad] = True  # re-admitted with residual > delta
    valid, _, message = certify_readmission(problem, inliers, result.x)
    assert not valid and "exceeds delta" in message
    inliers = result.inliers.copy()
    inliers[np.flatnonzero(result.inliers)[0]] = False  # removed although consistent at x
    valid, _, message = certify_readmission(problem, inliers, result.x)
    assert not valid and "not justified" in message


@pytest.mark.parametrize("criterion, loose", [("max-residual", 2.0), ("least-squares", 1e9)])
def test_a_broken_admission_rule_ends_not_certified(monkeypatch, criterion, loose):
    """A rule that admits too much (within 3 delta at the max-residual criterion's x, where many observations sit
    just past delta; anything at all after the least-squares fit, which leaves few between delta and 3 delta) is
    caught by the certificate."""
    _, planted, problem = _planted(300, 0.05, 4)
    honest = readmit.consistent

    def sloppy(problem, x, rtol=1e-6):  # a bug the certificate must catch
        return honest(problem, x, loose) if rtol == ReadmitSettings().rtol else honest(problem, x, rtol)

    monkeypatch.setattr(readmit, "consistent", sloppy)
    result = l1_readmit(problem, "ipm", ReadmitSettings(criterion=criterion))
    assert result.status == RESULTS.not_certified
    assert "exceeds delta" in result.message


def test_track_problems_have_the_known_rotation_residuals():
    scene, _, problem = _planted(200, 0.05, 2)
    rng = np.random.default_rng(0)
    x = np.asarray(known_rotation_x(problem, scene.points, scene.cameras[:, :, 3]))  # the true model
    points = np.arange(0, 200, 3)
    tracks = track_batch(problem, x, scene.point_idx, points)
    joint = joint_problem(problem, tracks)
    X = x[(3 * points[:, None] + np.arange(3))] + 0.01 * rng.normal(size=(points.size, 3))
    moved = x.copy()
    moved[(3 * points[:, None] + np.arange(3)).ravel()] = X.ravel()
    obs = tracks.obs[tracks.mask]
    np.testing.assert_allclose(
        np.asarray(residuals(joint, X.ravel())), np.asarray(residuals(problem, moved))[obs], rtol=1e-12
    )


def test_l1_readmit_is_the_structure_and_motion_default():
    assert inspect.signature(structure_and_motion).parameters["method"].default == "l1-readmit"
    with pytest.raises(ValueError, match="known-rotation"):
        l1_readmit(joint_problem(*_joint_args()), "ipm")


def _joint_args():
    scene, _, problem = _planted(50, 0.0, 5)
    return problem, track_batch(problem, np.ones(problem.n), scene.point_idx, np.arange(5))
