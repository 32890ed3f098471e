"""COLMAP models in and out (``dualoutlier_jax.io.colmap``, ``dualoutlier sfm --colmap``), on models made by
``pycolmap.synthesize_dataset``, an independent generator; skipped without pycolmap (the ``colmap`` extra)."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from dualoutlier_jax import cli  # noqa: E402
from dualoutlier_jax.io import colmap  # noqa: E402
from dualoutlier_jax.problems.fractional import residuals  # noqa: E402
from dualoutlier_jax.problems.known_rotation import known_rotation_problem, known_rotation_x  # noqa: E402

WIDTH, HEIGHT = 1024, 768


def _synthetic(seed=0, *, images=6, points=80, model="SIMPLE_RADIAL", params=None, noise=0.3, rigs_of=1):
    """A synthetic reconstruction (``pycolmap.synthesize_dataset``, seeded), with Gaussian pixel noise."""
    options = pycolmap.SyntheticDatasetOptions(
        num_rigs=images // rigs_of, num_cameras_per_rig=rigs_of, num_frames_per_rig=1, num_points3D=points
    )
    options.camera_model_id = getattr(pycolmap.CameraModelId, model)
    options.camera_params = params if params is not None else _PARAMS[model]
    pycolmap.set_random_seed(seed)
    rec = pycolmap.synthesize_dataset(options)
    if noise:
        pycolmap.synthesize_noise(pycolmap.SyntheticNoiseOptions(point2D_stddev=noise), rec)
    return rec


_PARAMS = {
    "SIMPLE_PINHOLE": [1280.0, 512.0, 384.0],
    "PINHOLE": [1280.0, 1250.0, 512.0, 384.0],
    "SIMPLE_RADIAL": [1280.0, 512.0, 384.0, 0.3],
    "RADIAL": [1280.0, 512.0, 384.0, 0.3, -0.1],
    "OPENCV": [1280.0, 1250.0, 512.0, 384.0, 0.3, -0.1, 0.004, -0.004],
    "OPENCV_FISHEYE": [1280.0, 1250.0, 512.0, 384.0, 0.01, 0.0, 0.0, 0.0],
}


def _plant(rec, fraction, seed=1):
    """Replace ``fraction`` of the observations by uniform pixels; returns the set of ``(image_id, point2D_idx)``."""
    rng = np.random.default_rng(seed)
    planted = set()
    for point3D_id in sorted(rec.points3D):
        for element in rec.points3D[point3D_id].track.elements:
            if rng.random() < fraction:
                rec.images[element.image_id].points2D[element.point2D_idx].xy = rng.uniform((0, 0), (WIDTH, HEIGHT))
                planted.add((element.image_id, element.point2D_idx))
    return planted


def _observations(rec) -> dict:
    """``{(image_id, point2D_idx): point3D_id}`` of every track element of ``rec``."""
    return {
        (e.image_id, e.point2D_idx): point3D_id
        for point3D_id, point in rec.points3D.items()
        for e in point.track.elements
    }


def _true_projection(rec, image_id, point2D_idx):
    """The pinhole projection ``K (x / z, y / z)`` of the point's model position (noise-free models)."""
    image = rec.images[image_id]
    point = rec.points3D[image.points2D[point2D_idx].point3D_id]
    local = np.asarray(image.cam_from_world().matrix()) @ np.append(point.xyz, 1.0)
    K = np.asarray(rec.cameras[image.camera_id].calibration_matrix())
    return K[:2, :2] @ (local[:2] / local[2]) + K[:2, 2]


@pytest.mark.parametrize("ext", ["bin", "txt"])
def test_read_matches_the_model(tmp_path, ext):
    """Every track element becomes one observation, with its image's rotation and intrinsics, read from .bin or .txt."""
    rec = _synthetic(0, model="PINHOLE", noise=0.0)
    (rec.write if ext == "bin" else rec.write_text)(str(tmp_path))
    model = colmap.read_colmap(tmp_path)
    data = model.data
    assert len(data.uv) == rec.compute_num_observations() == len(_observations(rec))
    assert model.skipped_images == () and model.skipped_observations == 0
    for k in range(len(data.uv)):
        image = rec.images[int(model.image_ids[data.cam_idx[k]])]
        point2D = image.points2D[int(model.point2D_idx[k])]
        assert point2D.point3D_id == model.point3D_ids[data.point_idx[k]]
        np.testing.assert_array_equal(data.uv[k], point2D.xy)  # a pinhole model is taken as it is
        np.testing.assert_array_equal(model.xy[k], point2D.xy)
    for i, image_id in enumerate(model.image_ids):
        image = rec.images[int(image_id)]
        K = rec.cameras[image.camera_id].calibration_matrix()
        np.testing.assert_allclose(data.cameras[i], K @ image.cam_from_world().matrix(), atol=1e-9)
        np.testing.assert_array_equal(model.rotations[i], image.cam_from_world().rotation.matrix())
        np.testing.assert_array_equal(model.translations[i], image.cam_from_world().translation)
    R, t = colmap.poses_from_cameras(model, data.cameras)  # the poses back from the camera rows
    np.testing.assert_allclose(R, model.rotations, atol=1e-9)
    np.testing.assert_allclose(t, model.translations, atol=1e-9)
    # The model's own points and translations are an exact solution of the known-rotation rows.
    problem = known_rotation_problem(data.cameras, data.cam_idx, data.point_idx, data.uv, 1.0, depth_bounds=(0.01, 1e3))
    x = known_rotation_x(problem, model.points, data.cameras[:, :, 3])
    assert float(np.max(np.asarray(residuals(problem, x)))) < 1e-6


@pytest.mark.parametrize("name", ["SIMPLE_RADIAL", "RADIAL", "OPENCV"])
def test_distorted_observations_are_undistorted(name):
    """A model with distortion: each observation is moved to the pinhole projection of its point (noise-free), so
    delta stays in pixels of the same focal length."""
    rec = _synthetic(2, model=name, noise=0.0)
    model = colmap.read_colmap(rec)
    assert set(model.camera_models) == {name}
    moved = 0.0
    for k in range(len(model.data.uv)):
        image_id, index = int(model.image_ids[model.data.cam_idx[k]]), int(model.point2D_idx[k])
        truth = _true_projection(rec, image_id, index)
        np.testing.assert_allclose(model.data.uv[k], truth, atol=1e-6)
        np.testing.assert_array_equal(model.xy[k], rec.images[image_id].points2D[index].xy)  # as stored, distorted
        moved = max(moved, float(np.linalg.norm(rec.images[image_id].points2D[index].xy - truth)))
    assert moved > 2.0  # the distortion is large enough to matter: reading xy as it is would fail the check above


@pytest.mark.parametrize("name", ["PINHOLE", "SIMPLE_RADIAL", "OPENCV"])
def test_reprojection_errors_are_colmaps_through_the_distortion(name):
    """At the model's own poses and points (noise-free) every observation reprojects onto what the model stores, through
    its distortion: COLMAP's error is 0 there, and a planted 3 px shift is measured as 3 px."""
    rec = _synthetic(2, model=name, noise=0.0)
    model = colmap.read_colmap(rec)
    errors = colmap.reprojection_errors(model, model.rotations, model.translations, model.points)
    assert float(errors.max()) < 1e-6
    shifted = model._replace(xy=model.xy + np.array([3.0, 0.0]))
    errors = colmap.reprojection_errors(shifted, model.rotations, model.translations, model.points)
    np.testing.assert_allclose(errors, 3.0, atol=1e-6)


def test_unsupported_model_is_named(tmp_path, capsys):
    rec = _synthetic(0, model="OPENCV_FISHEYE", noise=0.0, images=3, points=20)
    rec.write(str(tmp_path))
    with pytest.raises(colmap.UnsupportedCameraModel, match="OPENCV_FISHEYE"):
        colmap.read_colmap(tmp_path)
    assert cli.main(["sfm", "--colmap", str(tmp_path), "--quiet"]) == 1
    assert "OPENCV_FISHEYE" in capsys.readouterr().err


def test_images_without_a_pose_are_skipped_and_counted(tmp_path):
    """An image without a pose (COLMAP unlinks its observations on de-registering) and a posed image that observes
    no point are both skipped and listed; every observation of the other images is read."""
    rec = _synthetic(0, model="PINHOLE", noise=0.0)
    unposed, empty = sorted(rec.images)[2], sorted(rec.images)[4]
    rec.deregister_frame(rec.images[unposed].frame_id)
    for index in range(rec.images[empty].num_points2D()):
        if rec.images[empty].points2D[index].has_point3D() and rec.exists_point3D(
            rec.images[empty].points2D[index].point3D_id
        ):
            rec.delete_observation(empty, index)
    assert not rec.images[unposed].has_pose and rec.images[empty].has_pose
    model = colmap.read_colmap(rec)
    assert model.skipped_images == tuple(sorted((unposed, empty)))
    assert unposed not in model.image_ids and empty not in model.image_ids
    assert len(model.data.uv) == len(_observations(rec)) > 0
    assert model.skipped_observations == 0
    rec.write(str(tmp_path))  # COLMAP writes no image without a pose: on disk only the empty one is left to skip
    assert colmap.read_colmap(tmp_path).skipped_images == (empty,)


def test_not_a_model_folder(tmp_path, capsys):
    with pytest.raises(ValueError, match="not a COLMAP sparse model"):
        colmap.read_colmap(tmp_path)
    with pytest.raises(FileNotFoundError):
        colmap.read_colmap(tmp_path / "missing")
    assert cli.main(["sfm", "--colmap", str(tmp_path / "missing"), "--quiet"]) == 1
    assert "missing" in capsys.readouterr().err


def test_round_trip_keeps_the_kept_and_drops_the_removed(tmp_path):
    """The writer deletes exactly the removed observations (and COLMAP's points that fall below two views), keeps
    every other one, and writes the given poses and points."""
    rec = _synthetic(3, noise=0.0)
    model = colmap.read_colmap(rec)
    rng = np.random.default_rng(0)
    inliers = rng.random(len(model.data.uv)) > 0.5
    R, t = colmap.poses_from_cameras(model, model.data.cameras)
    points = model.points + 0.01
    report = colmap.write_colmap(model, inliers, tmp_path / "clean", R=R, t=t, points=points)
    written = pycolmap.Reconstruction(str(tmp_path / "clean"))
    after = _observations(written)
    keys = [(int(model.image_ids[c]), int(k)) for c, k in zip(model.data.cam_idx, model.point2D_idx)]
    gone = set(report.deleted_points3D)
    assert gone and report.dropped_with_point > 0  # some tracks fell below two views
    for key, kept, row in zip(keys, inliers, model.data.point_idx):
        if not kept:
            assert key not in after
        elif int(model.point3D_ids[row]) in gone:  # COLMAP deleted the point: its track fell below two views
            assert key not in after
        else:
            assert after[key] == model.point3D_ids[row]
    assert sorted(report.deleted_observations) == sorted(k for k, kept in zip(keys, inliers) if not kept)
    assert report.dropped_with_point == sum(
        1 for kept, row in zip(inliers, model.data.point_idx) if kept and int(model.point3D_ids[row]) in gone
    )
    assert len(after) == int(inliers.sum()) - report.dropped_with_point
    predicted = colmap.deleted_with_point(model, inliers)  # the same, predicted before writing
    lost = [int(model.point3D_ids[row]) in gone for row in model.data.point_idx]
    np.testing.assert_array_equal(predicted, inliers & np.asarray(lost))
    for point3D_id, point in written.points3D.items():
        row = int(np.flatnonzero(model.point3D_ids == point3D_id)[0])
        np.testing.assert_allclose(point.xyz, points[row])
        assert len(point.track.elements) >= 2
    assert len(rec.points3D) == 80  # the model read is not changed


def test_clean_model_deletes_what_reprojects_beyond_delta(tmp_path):
    """At a solution, an observation the removal kept but COLMAP's reprojection error puts beyond delta is deleted
    too; the written model, read back, has every observation within delta, measured by pycolmap itself."""
    rec = _synthetic(4, noise=0.5)
    model = colmap.read_colmap(rec)
    inliers = np.ones(len(model.data.uv), bool)
    cameras = model.data.cameras.copy()
    cameras[1, :, 3] += 4.0 * cameras[1, :, 2]  # shift camera row 1 a little: some of its observations move out
    cleaned = colmap.clean_model(model, inliers, cameras, model.points, 2.0, tmp_path / "clean")
    errors = colmap.reprojection_errors(model, cleaned.R, cleaned.t, cleaned.points)
    np.testing.assert_array_equal(cleaned.over_delta, errors > 2.0)
    assert 0 < cleaned.over_delta.sum() < len(errors)
    assert cleaned.certified and cleaned.max_error_written <= 2.0
    written = pycolmap.Reconstruction(str(tmp_path / "clean"))
    for point in written.points3D.values():
        for e in point.track.elements:
            image = written.images[e.image_id]
            projected = image.project_point(point.xyz)
            assert np.linalg.norm(projected - image.points2D[e.point2D_idx].xy) <= 2.0 * (1 + 1e-6)


def test_clean_model_readmits_what_reprojects_within_delta(tmp_path):
    """With ``readmit=True`` an observation the removal dropped but that reprojects within delta at the solution is
    kept; every observation absent from the written model (but those lost with their point) reprojects beyond delta
    there, and every one in it within: the least-squares criterion's certificate, in COLMAP's metric."""
    rec = _synthetic(6, noise=0.5)
    planted = _plant(rec, 0.05, seed=3)
    model = colmap.read_colmap(rec)
    keys = [(int(model.image_ids[c]), int(k)) for c, k in zip(model.data.cam_idx, model.point2D_idx)]
    is_planted = np.array([key in planted for key in keys])
    inliers = ~is_planted
    inliers[np.flatnonzero(~is_planted)[:25]] = False  # 25 good observations wrongly removed
    R, t = colmap.poses_from_cameras(model, model.data.cameras)
    points = colmap.align_to_model(model, R, t, model.points)[1]
    plain = colmap.clean_model(model, inliers, model.data.cameras, points, 5.0)
    again = colmap.clean_model(model, inliers, model.data.cameras, points, 5.0, tmp_path / "c", readmit=True)
    assert not plain.readmitted.any() and again.readmitted.sum() == 25
    assert np.all(again.readmitted <= ~inliers) and not np.any(again.readmitted & is_planted)
    assert again.certified
    absent = ~again.inliers & ~again.dropped_with_point
    assert np.all(again.errors[absent] > 5.0) and np.all(again.errors[again.inliers] <= 5.0)
    assert len(_observations(pycolmap.Reconstruction(str(tmp_path / "c")))) == int(again.inliers.sum())


def test_alignment_restores_the_model_frame():
    """A solution in another gauge (scaled about some point, as the programs' depth bounds and the bundle adjustment
    leave it) is moved back to the model's frame: camera centres and points as the model's."""
    rec = _synthetic(5, noise=0.0)
    model = colmap.read_colmap(rec)
    R, t = colmap.poses_from_cameras(model, model.data.cameras)
    s, a = 0.37, np.array([1.0, -2.0, 0.5])
    centres = -np.einsum("cji,cj->ci", R, t)
    moved_t = -np.einsum("cij,cj->ci", R, s * centres + a)
    t_back, points_back = colmap.align_to_model(model, R, moved_t, s * model.points + a)
    np.testing.assert_allclose(t_back, t, atol=1e-9)
    np.testing.assert_allclose(points_back, model.points, atol=1e-9)


def test_rig_poses_are_refused(tmp_path, capsys):
    rec = _synthetic(0, images=4, rigs_of=2, model="PINHOLE", noise=0.0, points=30)
    model = colmap.read_colmap(rec)
    assert len(colmap.rig_images(model)) == 4
    R, t = colmap.poses_from_cameras(model, model.data.cameras)
    with pytest.raises(ValueError, match="rig"):
        colmap.write_colmap(model, np.ones(len(model.data.uv), bool), tmp_path / "o", R=R, t=t)
    rec.write(str(tmp_path))
    assert cli.main(["sfm", "--colmap", str(tmp_path), "--out", str(tmp_path / "c"), "--quiet"]) == 1
    assert "rig" in capsys.readouterr().err


@pytest.fixture(scope="module")
def planted_model(tmp_path_factory):
    """A model of 8 images with radial distortion, 5% of its observations replaced by uniform pixels."""
    folder = tmp_path_factory.mktemp("colmap")
    rec = _synthetic(7, images=8, points=150, noise=0.5)
    planted = _plant(rec, 0.05)
    (folder / "sparse").mkdir()
    rec.write(str(folder / "sparse"))
    return folder, planted


def test_cli_round_trip(planted_model, capsys):
    """``sfm --colmap DIR --out CLEAN``: the planted observations removed, the JSON's per-image and per-point counts,
    and a written model whose every observation reprojects within delta (checked by pycolmap)."""
    folder, planted = planted_model
    out, clean = folder / "run.json", folder / "clean"
    argv = ["sfm", "--colmap", str(folder / "sparse"), "--out", str(clean), "--json", str(out), "--quiet"]
    assert cli.main(argv) == 0
    record = json.loads(out.read_text())["colmap"]
    removed = {tuple(k) for k in record["removed_observations"]}
    assert len(planted - removed) <= 0.02 * len(planted)  # recall
    assert len(removed - planted) <= 0.02 * (len(record["kept"]) - len(planted))  # good observations removed
    assert record["certified"] and record["max_reprojection_error_written"] <= 5.0
    assert sum(record["removed_per_image"].values()) == sum(record["removed_per_point"].values()) == len(removed)
    for image_id, count in record["removed_per_image"].items():
        assert count == sum(1 for i, _ in removed if i == int(image_id))
    written = pycolmap.Reconstruction(str(clean))
    after = _observations(written)
    assert not (set(after) & removed)
    assert len(after) == record["n_kept"] == sum(record["kept"])  # the JSON's kept set is the written model's
    assert len(after) + len(removed) == len(record["kept"])
    for point in written.points3D.values():
        for e in point.track.elements:
            image = written.images[e.image_id]
            assert np.linalg.norm(image.project_point(point.xyz) - image.points2D[e.point2D_idx].xy) <= 5.0 * (1 + 1e-6)
    table = capsys.readouterr().out
    assert f"COLMAP: written                       {clean}" in table


def test_cli_text_output_without_ba(planted_model, tmp_path):
    folder, _ = planted_model
    out = tmp_path / "run.json"
    argv = ["sfm", "--colmap", str(folder / "sparse"), "--out", str(tmp_path / "c"), "--out-format", "txt"]
    assert cli.main([*argv, "--no-ba", "--method", "l1", "--json", str(out), "--quiet"]) in (0, 4)
    assert (tmp_path / "c" / "points3D.txt").is_file()
    record = json.loads(out.read_text())["colmap"]
    assert record["certified"]
    method_removed = json.loads(out.read_text())["n_removed"]
    assert record["n_removed"] == method_removed + record["n_over_delta"] + record["n_dropped_with_point"]


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--cameras", "P.npz"], "drop --cameras"),
        (["--all-methods"], "--all-methods"),
    ],
)
def test_cli_option_errors(planted_model, capsys, extra, needle):
    folder, _ = planted_model
    assert cli.main(["sfm", "--colmap", str(folder / "sparse"), *extra, "--quiet"]) == 2
    assert needle in capsys.readouterr().err


def test_cli_out_needs_colmap(tmp_path, capsys):
    argv = ["sfm", "--cameras", "P.npz", "--observations", "o.csv", "--out", str(tmp_path), "--quiet"]
    assert cli.main(argv) == 2
    assert "--out" in capsys.readouterr().err
    assert cli.main(["sfm", "--observations", "o.csv", "--quiet"]) == 2
    assert "--cameras" in capsys.readouterr().err


def test_cli_without_pycolmap(planted_model, capsys, monkeypatch):
    folder, _ = planted_model
    monkeypatch.setitem(sys.modules, "pycolmap", None)
    assert cli.main(["sfm", "--colmap", str(folder / "sparse"), "--quiet"]) == 3
    assert "dualoutlier_jax[colmap]" in capsys.readouterr().err


def test_cli_writes_no_model_from_a_failed_removal(planted_model, tmp_path, monkeypatch):
    """Algorithm 2 cut at 3 interior-point iterations: ``--method l1`` exits 4 with status ``solver_failed`` and writes
    no model (there is no solution to clean it at); the default method re-admits from that iterate and writes a
    certified model, its JSON saying where it started."""
    from dualoutlier_jax.cli import sfm as sfm_cli
    from dualoutlier_jax.solvers.ipm import IPMBackend

    monkeypatch.setattr(sfm_cli, "_sfm_backend", lambda args, n: ("ipm", IPMBackend(max_iterations=3)))
    folder, planted = planted_model
    for method, code in (("l1", 4), ("l1-readmit", 0)):
        out, clean = tmp_path / f"{method}.json", tmp_path / method
        argv = ["sfm", "--colmap", str(folder / "sparse"), "--out", str(clean), "--json", str(out), "--no-ba"]
        assert cli.main([*argv, "--method", method, "--quiet"]) == code
        payload = json.loads(out.read_text())
        if method == "l1":
            assert payload["status"] == "solver_failed" and payload["colmap"] == {
                "out": None,
                "written": False,
                "message": "not written: the removal failed",
            }
            assert not clean.exists()
        else:
            assert payload["status"] == "certified" and payload["stages"]["algorithm2"]["seeded_from_iterate"]
            assert payload["colmap"]["certified"] and (clean / "points3D.bin").is_file()
            removed = {tuple(k) for k in payload["colmap"]["removed_observations"]}
            assert len(planted - removed) <= 0.05 * len(planted)
            assert len(removed - planted) <= 0.05 * (len(payload["colmap"]["kept"]) - len(planted))
