"""Batched RANSAC (``dualoutlier_jax.ransac``), the RANSAC -> Algorithm 1/2 -> bundle adjustment pipeline
(``dualoutlier_jax.ransac_pipeline``) and the ``--ransac`` flag of the command line."""

import importlib.util
import json
import math
import sys

import jax
import numpy as np
import pytest

from dualoutlier_jax import cli
from dualoutlier_jax.algorithms import l1_host
from dualoutlier_jax.problems.fractional import residuals, stack_problems, unstack_problems
from dualoutlier_jax.problems.homography import homography_problem, x_from_homography
from dualoutlier_jax.ransac import (
    hypotheses_needed,
    opencv_homography,
    ransac,
    ransac_homography,
    ransac_triangulation,
)
from dualoutlier_jax.ransac_pipeline import STAGES, ransac_homography_pipeline
from dualoutlier_jax.solvers.certificates import certify_feasible
from dualoutlier_jax.status import RANSAC, RESULTS
from dualoutlier_jax.synthetic import paper_homography_scene, triangulation_scene

DELTA = 5.0
M = 300  # every homography test uses 300 measurements, so the jitted RANSAC compiles once


def _scene(seed, outlier_share):
    """``M`` correspondences of the paper's generator with ``outlier_share`` of them uniform outliers."""
    n_out = int(round(outlier_share * M))
    return paper_homography_scene(seed, num_points=M - n_out, outlier_fraction=n_out / (M - n_out))


def _transfer(H, x):
    h = np.concatenate([x, np.ones((len(x), 1))], axis=1) @ np.asarray(H).T
    return h[:, :2] / h[:, 2:3]


def _within_delta_at_truth(scene):
    """True inliers whose max-norm residual at the true H is <= delta (what any method can hope to keep)."""
    error = np.abs(scene.dst - _transfer(scene.H_true, scene.src)).max(axis=1)
    return ~scene.is_outlier & (error <= DELTA)


@pytest.mark.parametrize("seed", [0, 1])
def test_ransac_finds_planted_homography_with_70_percent_outliers(seed):
    scene = _scene(seed, 0.7)
    assert scene.is_outlier.mean() == pytest.approx(0.7)
    result, problem = ransac_homography(scene.src, scene.dst, DELTA, seed=seed)
    assert result.status == RANSAC.converged
    inlier_src = scene.src[~scene.is_outlier]
    error = np.linalg.norm(_transfer(result.model, inlier_src) - _transfer(scene.H_true, inlier_src), axis=1)
    assert np.median(error) < 2.5 and np.quantile(error, 0.9) < 5.0  # images of 100 px, 2 px noise in both
    reachable = _within_delta_at_truth(scene)
    consensus = np.asarray(result.inliers)
    assert (consensus & reachable).sum() >= 0.85 * reachable.sum()
    assert (consensus & ~scene.is_outlier).sum() >= 0.9 * consensus.sum()
    # the consensus set is exactly the residual test of the dual methods' problem at RANSAC's x
    res = np.asarray(residuals(problem, result.x))
    np.testing.assert_array_equal(consensus, res <= DELTA)
    assert int(result.num_inliers) == consensus.sum()


@pytest.mark.parametrize("batch_mode", ["vmap", "map"])
def test_same_key_same_result_and_batch_equals_single_runs(batch_mode):
    scenes = [_scene(3, 0.5), _scene(4, 0.6), paper_homography_scene(5, num_points=140, outlier_fraction=1.0)]
    problems = [homography_problem(s.src, s.dst, DELTA) for s in scenes]
    assert problems[2].num_measurements == 280  # padded to 300 in the batch
    batch = stack_problems(problems)
    keys = jax.random.split(jax.random.key(11), 3)
    batched = ransac(batch, keys, batch_mode=batch_mode)
    again = ransac(batch, keys, batch_mode=batch_mode)
    for field in ("x", "inliers", "num_hypotheses"):
        np.testing.assert_array_equal(np.asarray(getattr(batched, field)), np.asarray(getattr(again, field)))
    assert np.all(batched.status == again.status)
    for i, (single_problem, padded) in enumerate(zip(problems, unstack_problems(batch), strict=True)):
        for problem in (single_problem, padded) if i == 2 else (padded,):
            single = ransac(problem, keys[i])
            m = problem.num_measurements
            np.testing.assert_array_equal(np.asarray(single.inliers), np.asarray(batched.inliers[i])[:m])
            assert int(single.num_hypotheses) == int(batched.num_hypotheses[i])
            assert single.status == jax.tree_util.tree_map(lambda leaf, i=i: leaf[i], batched.status)
            np.testing.assert_allclose(np.asarray(single.x), np.asarray(batched.x[i]), rtol=1e-9, atol=1e-12)
    assert not np.asarray(batched.inliers[2])[280:].any()  # padding is never in a consensus set


def test_adaptive_stopping_draws_fewer_hypotheses_on_clean_data():
    clean = _scene(6, 0.0)
    dirty = _scene(6, 0.7)
    clean_result, _ = ransac_homography(clean.src, clean.dst, DELTA, seed=0)
    dirty_result, _ = ransac_homography(dirty.src, dirty.dst, DELTA, seed=0)
    assert clean_result.status == RANSAC.converged and dirty_result.status == RANSAC.converged
    assert int(clean_result.num_hypotheses) < int(dirty_result.num_hypotheses)
    assert int(clean_result.num_hypotheses) <= 256
    # the stop is the rule N = log(1 - p) / log(1 - w^s) at the final ratio, drawn in chunks of 64
    assert int(dirty_result.num_hypotheses) >= float(dirty_result.hypotheses_needed)


def test_hypotheses_needed_formula():
    expected = math.ceil(math.log(1 - 0.99) / math.log(1 - 0.5**4))
    assert float(hypotheses_needed(0.5, 4, 0.99)) == expected
    assert float(hypotheses_needed(1.0, 4, 0.99)) == 1.0
    assert math.isinf(float(hypotheses_needed(0.0, 4, 0.99)))


def test_ransac_triangulation_finds_planted_point():
    scene = triangulation_scene(2, num_cameras=20, outlier_fraction=0.4)
    result, problem = ransac_triangulation(scene.cameras, scene.points, DELTA, seed=0)
    assert result.status == RANSAC.converged
    assert np.linalg.norm(np.asarray(result.model) - scene.X_true) < 0.02  # cameras at distance 5, 1 px noise
    np.testing.assert_array_equal(np.asarray(result.inliers), ~scene.is_outlier)
    assert np.all(np.asarray(residuals(problem, result.x))[~scene.is_outlier] <= DELTA)


@pytest.mark.parametrize("method", ["l1", "iterated-dual"])
def test_pipeline_final_set_certified_and_stages_consistent(method):
    scene = _scene(7, 0.7)
    run = ransac_homography_pipeline(scene.src, scene.dst, DELTA, method=method, backend="exact", seed=0)
    assert run.status == RESULTS.certified and run.certified and run.removal.certified
    if method == "iterated-dual":
        assert all(c.valid for c in run.removal.certificates)
    assert run.stage.shape == (M,) and set(np.unique(run.stage)) <= set(STAGES)
    assert sum(run.stage_counts().values()) == M  # every measurement labelled exactly once
    np.testing.assert_array_equal(run.inliers, run.stage == "kept")
    consensus = run.front_end.consensus
    np.testing.assert_array_equal(run.stage == "ransac", ~consensus)  # scope="consensus" (the default)
    assert not (run.inliers & ~consensus).any()
    assert run.front_end.delta == 2 * DELTA
    # the certificate, rechecked on the full problem at the dual homography
    full = homography_problem(scene.src, scene.dst, DELTA)
    assert certify_feasible(full, run.inliers, x_from_homography(full, run.H_dual)).valid
    truth = ~scene.is_outlier
    assert (run.inliers & truth).sum() >= 0.9 * _within_delta_at_truth(scene).sum()
    assert (run.inliers & truth).sum() >= 0.95 * run.inliers.sum()
    assert run.refined is not None and run.refined.rms_after <= run.refined.rms_before + 1e-9
    assert run.advice == []
    payload = json.loads(json.dumps(run.to_dict(), default=float))
    assert payload["stage"] == [str(s) for s in run.stage]


def test_pipeline_scope_all_and_advice_beyond_breakdown():
    scene = _scene(7, 0.7)
    run = ransac_homography_pipeline(
        scene.src, scene.dst, DELTA, scope="all", backend="exact", seed=0, bundle_adjust=False
    )
    assert run.stage_counts()["ransac"] == 0
    np.testing.assert_array_equal(run.inliers, run.removal.inliers)
    assert run.removal.n_removed > M / 2
    assert any("more than half" in a and "consensus" in a for a in run.advice)
    direct = l1_host(homography_problem(scene.src, scene.dst, DELTA), "exact")
    assert any("more than half" in a and "--ransac" in a for a in direct.advice)
    assert "advice" in direct.to_dict()


def test_bad_inputs_raise_value_errors_naming_the_argument():
    scene = _scene(8, 0.1)
    with pytest.raises(ValueError, match="src"):
        ransac_homography(scene.src[:3], scene.dst[:3], DELTA)
    for delta in (0.0, -1.0):
        with pytest.raises(ValueError, match="delta"):
            ransac_homography(scene.src, scene.dst, delta)
    for confidence in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="confidence"):
            ransac_homography(scene.src, scene.dst, DELTA, confidence=confidence)
    problem = homography_problem(scene.src, scene.dst, DELTA)
    with pytest.raises(ValueError, match="confidence"):
        ransac(problem, confidence=-0.1)
    with pytest.raises(ValueError, match="chunk_size"):
        ransac(problem, chunk_size=0)
    with pytest.raises(ValueError, match="batch_mode"):
        ransac(problem, batch_mode="pmap")
    with pytest.raises(ValueError, match="key"):
        ransac(stack_problems([problem, problem]), jax.random.split(jax.random.key(0), 3))
    tri = triangulation_scene(0, num_cameras=6)
    with pytest.raises(ValueError, match="cameras"):
        ransac_triangulation(tri.cameras[:1], tri.points[:1], DELTA)
    with pytest.raises(ValueError, match="scope"):
        ransac_homography_pipeline(scene.src, scene.dst, DELTA, scope="some")
    with pytest.raises(ValueError, match="ransac_delta"):
        ransac_homography_pipeline(scene.src, scene.dst, DELTA, ransac_delta=1.0)


@pytest.mark.skipif(importlib.util.find_spec("cv2") is None, reason="OpenCV (the opencv extra) is not installed")
def test_opencv_front_end_agrees_with_jax_on_an_easy_problem():
    scene = _scene(9, 0.2)
    H_cv, mask = opencv_homography(scene.src, scene.dst, DELTA)
    result, _ = ransac_homography(scene.src, scene.dst, DELTA, seed=0)
    inlier_src = scene.src[~scene.is_outlier]
    gap = np.linalg.norm(_transfer(H_cv, inlier_src) - _transfer(result.model, inlier_src), axis=1)
    assert np.median(gap) < 2.0
    # OpenCV's inliers use its own (Euclidean, MAGSAC++) test, stricter than the max-norm box of the same delta
    assert mask.shape == (M,) and (mask & ~scene.is_outlier).sum() >= 0.7 * (~scene.is_outlier).sum()
    assert (mask & ~scene.is_outlier).sum() >= 0.95 * mask.sum()
    run = ransac_homography_pipeline(scene.src, scene.dst, DELTA, front_end="opencv", backend="exact")
    assert run.front_end.name == "opencv" and run.certified


def test_opencv_missing_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "cv2", None)
    with pytest.raises(ImportError, match=r"dualoutlier_jax\[opencv\]"):
        opencv_homography(np.zeros((4, 2)), np.zeros((4, 2)), DELTA)


@pytest.fixture(scope="module")
def pairs_70(tmp_path_factory):
    scene = _scene(7, 0.7)
    path = tmp_path_factory.mktemp("ransac_pairs") / "pairs.txt"
    np.savetxt(path, np.concatenate([scene.src, scene.dst], axis=1))
    return path, scene


def test_cli_homography_ransac_writes_stage_labels(pairs_70, tmp_path, capsys):
    path, scene = pairs_70
    out = tmp_path / "run.json"
    rc = cli.main(["homography", str(path), "--ransac", "--backend", "exact", "--quiet", "--json", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    data = json.loads(out.read_text())
    assert len(data["stage"]) == M and set(data["stage"]) <= set(STAGES)
    counts = data["stage_counts"]
    assert sum(counts.values()) == M and counts["kept"] == data["n_remaining"] == sum(data["inliers"])
    assert [s == "kept" for s in data["stage"]] == data["inliers"]
    assert data["status"] == "certified" and data["scope"] == "consensus"
    assert data["ransac"]["front_end"] == "jax" and data["ransac"]["delta"] == 2 * DELTA
    assert "removed by RANSAC / dual" in captured.out


def test_cli_homography_without_ransac_warns_on_stderr(pairs_70, capsys):
    path, _ = pairs_70
    rc = cli.main(["homography", str(path), "--backend", "exact", "--quiet", "--json", "-"])
    captured = capsys.readouterr()
    assert rc == 0
    data = json.loads(captured.out)
    assert data["advice"] and "--ransac" in captured.err and "warning" in captured.err


def test_cli_homogr_ransac_columns(pairs_70, tmp_path, capsys):
    _, scene = pairs_70
    folder = tmp_path / "homogr"
    folder.mkdir()
    # homogr convention: x_A ~ H x_B with dst = xA, src = xB; one annotated ground-truth row (flag 1)
    rows = np.concatenate([scene.dst, np.ones((M, 1)), scene.src, np.ones((M, 1)), np.zeros((M, 1))], axis=1)
    rows = np.concatenate([rows, [[1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]]])
    np.savetxt(folder / "synthetic_pts.txt", rows)
    np.savetxt(folder / "synthetic_model.txt", scene.H_true)
    out = tmp_path / "homogr.json"
    argv = ["homogr", "--data", str(folder), "--ransac", "--backend", "exact", "--quiet", "--json", str(out)]
    rc = cli.main([*argv, "--no-plots"])
    assert rc == 0, capsys.readouterr().err
    data = json.loads(out.read_text())
    assert [m for m, _ in data["methods"]] == ["ransac", "ransac+iterated-dual", "ransac+l1"]
    by_method = {r["method"]: r for r in data["pairs"]}
    for method in ("ransac+iterated-dual", "ransac+l1"):
        record = by_method[method]
        assert record["status"] == "certified"
        assert len(record["stage"]) == M and record["stage"].count("kept") == record["kept"]
    assert by_method["ransac"]["kept"] >= 0.9 * by_method["ransac"]["correct"]
