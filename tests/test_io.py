"""Dataset readers on the real files (when present) and on small generated files."""

from pathlib import Path

import numpy as np
import pytest

from dualoutlier_jax.io import (
    load_dinosaur,
    load_homogr_model,
    load_homogr_pair,
    load_known_rotation,
    load_pairs_txt,
)
from dualoutlier_jax.problems.known_rotation import known_rotation_problem

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
DINO = DATA / "oxford_dinosaur"
HOMOGR = DATA / "homography_homogr" / "homogr"


@pytest.mark.skipif(not (DINO / "viff.xy").is_file(), reason="dinosaur data not present")
def test_load_dinosaur():
    data = load_dinosaur(DINO / "viff.xy", DINO / "dino_Ps.mat")
    assert data.cameras.shape == (36, 3, 4)
    assert int(data.point_idx.max()) + 1 == 4983 and np.unique(data.point_idx).size == 4983
    assert len(data.uv) == len(data.cam_idx) == 16432
    assert data.uv.min() >= 0 and data.uv[:, 0].max() <= 720 and data.uv[:, 1].max() <= 576
    assert data.cam_idx.min() == 0 and data.cam_idx.max() == 35
    problem = known_rotation_problem(*data, 5.0)
    assert problem.n == 3 * 4983 + 3 * 35 and problem.num_measurements == 16432


@pytest.mark.skipif(not (HOMOGR / "BostonLib_pts.txt").is_file(), reason="homogr data not present")
def test_load_homogr():
    xA, xB, gt = load_homogr_pair(HOMOGR / "BostonLib_pts.txt")
    H = load_homogr_model(HOMOGR / "BostonLib_model.txt")
    assert xA.shape == xB.shape == (202, 2) and gt.sum() == 8 and gt[-8:].all()
    h = np.c_[xB[gt], np.ones(8)] @ H.T
    np.testing.assert_allclose(h[:, :2] / h[:, 2:3], xA[gt], atol=1e-6)


def test_load_pairs_txt(tmp_path):
    path = tmp_path / "pairs.txt"
    path.write_text("x1 y1 x2 y2\n# a comment\n1 2 3 4\n\n5,6, 7 ,8  # trailing\n")
    x1, x2 = load_pairs_txt(path)
    np.testing.assert_array_equal(x1, [[1, 2], [5, 6]])
    np.testing.assert_array_equal(x2, [[3, 4], [7, 8]])
    path.write_text("1 2 3 4\n5 6 7\n")
    with pytest.raises(ValueError, match=r"pairs.txt:2: expected 4 columns, got 3"):
        load_pairs_txt(path)
    path.write_text("1 2 3 4\n5 6 7 x\n")
    with pytest.raises(ValueError, match=r"pairs.txt:2: cannot parse"):
        load_pairs_txt(path)
    path.write_text("1 2 3 4\n5 6 nan 8\n")
    with pytest.raises(ValueError, match=r"pairs.txt:2: non-finite"):
        load_pairs_txt(path)
    path.write_text("# nothing\n")
    with pytest.raises(ValueError, match="no data rows"):
        load_pairs_txt(path)
    with pytest.raises(FileNotFoundError):
        load_pairs_txt(tmp_path / "missing.txt")


def test_load_homogr_bad_file(tmp_path):
    path = tmp_path / "scene_pts.txt"
    path.write_text("1 2 1 3 4 1 0\n1 2 0 3 4 1 0\n")
    with pytest.raises(ValueError, match="data row 2 has a zero homogeneous"):
        load_homogr_pair(path)
    path.write_text("1 2 1 3 4 1 0\n1 2 1 3 4 1\n")
    with pytest.raises(ValueError, match=r"scene_pts.txt:2: expected 7 columns"):
        load_homogr_pair(path)
    model = tmp_path / "scene_model.txt"
    model.write_text("1 0 0\n0 1 0\n")
    with pytest.raises(ValueError, match="expected 3 rows"):
        load_homogr_model(model)


def test_load_known_rotation(tmp_path):
    rng = np.random.default_rng(0)
    P = rng.normal(size=(3, 3, 4))
    np.savez(tmp_path / "cams.npz", P=P)
    obs = tmp_path / "obs.csv"
    obs.write_text("camera,point,u,v\n0,0,1.5,2.5\n2,1,3.0,4.0\n")
    data = load_known_rotation(tmp_path / "cams.npz", obs)
    np.testing.assert_array_equal(data.cameras, P)
    np.testing.assert_array_equal(data.cam_idx, [0, 2])
    np.testing.assert_array_equal(data.point_idx, [0, 1])
    np.testing.assert_array_equal(data.uv, [[1.5, 2.5], [3.0, 4.0]])
    assert data.cam_idx.dtype == np.int64
    obs.write_text("1 0 1.5 2.5\n")
    np.testing.assert_array_equal(load_known_rotation(tmp_path / "cams.npz", obs).cam_idx, [1])
    obs.write_text("camera,point,u,v\n0,0,1,2\n3,0,1,2\n")
    with pytest.raises(ValueError, match=r"obs.csv: data row 2: camera 3 out of range"):
        load_known_rotation(tmp_path / "cams.npz", obs)
    obs.write_text("camera,point,u,v\n0,0.5,1,2\n")
    with pytest.raises(ValueError, match="non-negative integers"):
        load_known_rotation(tmp_path / "cams.npz", obs)
    obs.write_text("cam,pt,u,v\n0,0,1,2\n")
    with pytest.raises(ValueError, match=r"obs.csv:1: expected the header"):
        load_known_rotation(tmp_path / "cams.npz", obs)
    np.savez(tmp_path / "bad.npz", Q=P)
    with pytest.raises(ValueError, match=r"bad.npz: no array 'P'"):
        load_known_rotation(tmp_path / "bad.npz", obs)
