"""synthetic.sequence_scene and plant_uniform_outliers: the data of the precise-removal study (issue 22)."""

import numpy as np
import pytest

from dualoutlier_jax import synthetic


@pytest.fixture(scope="module")
def scene():
    return synthetic.sequence_scene(3, num_cameras=9, num_points=400, track_length=(2, 12))


def test_sequence_scene_is_deterministic(scene):
    again = synthetic.sequence_scene(3, num_cameras=9, num_points=400, track_length=(2, 12))
    for left, right in zip(scene, again, strict=True):
        np.testing.assert_array_equal(np.asarray(left), np.asarray(right))
    other = synthetic.sequence_scene(4, num_cameras=9, num_points=400, track_length=(2, 12))
    assert not np.array_equal(scene.uv, other.uv)


def test_tracks_are_consecutive_views_of_2_to_12(scene):
    lengths = np.bincount(scene.point_idx)
    assert lengths.min() >= 2 and lengths.max() <= 9  # clipped to the cameras
    assert np.all(np.diff(scene.point_idx) >= 0)  # ordered by track
    same_track = np.diff(scene.point_idx) == 0
    assert np.all(np.diff(scene.cam_idx)[same_track] == 1)  # consecutive cameras
    long = synthetic.sequence_scene(0, num_cameras=20, num_points=2000)
    lengths = np.bincount(long.point_idx)
    assert lengths.min() == 2 and lengths.max() == 12
    assert abs(lengths.mean() - 7.0) < 0.3


def test_cameras_are_uncalibrated_and_see_every_point(scene):
    Q = scene.cameras[:, :, :3]
    norms = np.linalg.norm(Q[:, 2], axis=1)
    assert np.ptp(norms) > 0.1 * norms.mean()  # arbitrary scale per camera, as a P file holds them
    signs = np.sign(np.linalg.det(Q))
    assert (signs > 0).any() and (signs < 0).any()  # and either sign
    P = scene.cameras[scene.cam_idx]
    h = np.einsum("nab,nb->na", P[:, :, :3], scene.points[scene.point_idx]) + P[:, :, 3]
    depth = h[:, 2] * signs[scene.cam_idx]
    assert np.all(depth > 0)  # in front
    clean = h[:, :2] / h[:, 2:3]
    width, height = scene.image_size
    assert np.all((clean >= 0) & (clean <= [width, height]))  # inside the image
    noise = scene.uv - clean
    assert 0.4 < np.std(noise) < 0.6  # noise_px = 0.5
    assert not scene.is_outlier.any()


def test_plant_uniform_outliers(scene):
    planted_scene, planted = synthetic.plant_uniform_outliers(scene, 0.1, seed=7)
    assert planted.sum() == round(0.1 * scene.uv.shape[0])
    np.testing.assert_array_equal(planted_scene.is_outlier, planted)
    np.testing.assert_array_equal(planted_scene.uv[~planted], scene.uv[~planted])
    assert not np.any(np.all(planted_scene.uv[planted] == scene.uv[planted], axis=1))
    width, height = scene.image_size
    moved = planted_scene.uv[planted]
    assert np.all((moved >= 0) & (moved <= [width, height]))
    again, mask = synthetic.plant_uniform_outliers(scene, 0.1, seed=7)
    np.testing.assert_array_equal(again.uv, planted_scene.uv)
    np.testing.assert_array_equal(mask, planted)
    assert scene.uv is not planted_scene.uv and not scene.is_outlier.any()  # the input is left alone


def test_plant_uniform_outliers_checks_its_input(scene):
    with pytest.raises(ValueError, match="fraction"):
        synthetic.plant_uniform_outliers(scene, 1.5, seed=0)
    data = synthetic.known_rotation_scene(0, num_cameras=4, num_points=20)
    with pytest.raises(ValueError, match="image_size"):
        synthetic.plant_uniform_outliers(data, 0.1, seed=0)
    planted_scene, planted = synthetic.plant_uniform_outliers(data, 0.1, seed=0, image_size=(640.0, 640.0))
    assert np.all(planted_scene.is_outlier[planted]) and planted.sum() == round(0.1 * data.uv.shape[0])
