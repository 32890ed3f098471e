"""``dualoutlier sfm --all-methods`` and :func:`dualoutlier_jax.pipeline.compare_methods`: every method on one
synthetic known-rotation sequence, one row each, inliers certified independently of the run."""

import json

import numpy as np
import pytest

from dualoutlier_jax.cli import main
from dualoutlier_jax.pipeline import METHODS, TimeCappedBackend, compare_methods
from dualoutlier_jax.problems.known_rotation import known_rotation_problem
from dualoutlier_jax.status import RESULTS
from dualoutlier_jax.synthetic import known_rotation_scene

pytest.importorskip("cvxpy")
pytest.importorskip("highspy")

DELTA = 3.0


@pytest.fixture(scope="module")
def scene():
    return known_rotation_scene(4, num_cameras=5, num_points=30, outlier_fraction=0.08, noise_px=0.3)


@pytest.fixture(scope="module")
def cli_run(scene, tmp_path_factory):
    folder = tmp_path_factory.mktemp("sfm")
    np.savez(folder / "P.npz", P=scene.cameras)
    rows = np.column_stack([scene.cam_idx, scene.point_idx, scene.uv])
    np.savetxt(folder / "obs.csv", rows, delimiter=",", header="camera,point,u,v", comments="", fmt="%.17g")
    out = folder / "table.json"
    code = main(
        [
            "sfm",
            "--cameras",
            str(folder / "P.npz"),
            "--observations",
            str(folder / "obs.csv"),
            "--all-methods",
            "--backend",
            "exact",
            "--delta",
            str(DELTA),
            "--quiet",
            "--json",
            str(out),
        ]
    )
    return code, json.loads(out.read_text())


def _exact_feasibility_value(scene, inliers) -> float:
    """``s*`` of the feasibility LP on the inliers alone, by HiGHS (0 when they are consistent)."""
    from dualoutlier_jax.reference.exact import ExactBackend

    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, DELTA)
    solution = ExactBackend().solve(problem, "feasibility", active=np.asarray(inliers, bool))
    assert solution.status == RESULTS.optimal
    return float(solution.value) / float(problem.delta)


def test_all_methods_json_has_one_row_per_method(cli_run, scene, capsys):
    code, payload = cli_run
    assert code == 0
    assert [row["method"] for row in payload["rows"]] == list(METHODS)
    assert payload["all_residuals"]["remaining"] == len(scene.uv)
    assert isinstance(payload["all_residuals"]["ba_converged"], bool)
    for row in payload["rows"]:
        assert row["removed"] + row["remaining"] == len(scene.uv)
        assert len(row["inliers"]) == len(scene.uv)
        assert sum(not v for v in row["inliers"]) == row["removed"]
        assert row["programs"] >= 1 and row["seconds"] > 0
        assert row["rms_after_ba"] is not None and row["rms_after_ba"] < payload["all_residuals"]["rms_after_ba"]
    programs = {row["method"]: row["programs"] for row in payload["rows"]}
    assert programs["l1"] <= 2
    assert programs["linf-bisection"] > programs["iterated-dual"]


def test_all_methods_inliers_are_certified(cli_run, scene):
    _, payload = cli_run
    for row in payload["rows"]:
        assert row["certified"] and row["status"] == "certified", (row["method"], row["message"])
        inliers = np.asarray(row["inliers"], bool)
        # Independent check: the kept observations are consistent at delta (exact feasibility LP s* = 0) ...
        assert _exact_feasibility_value(scene, inliers) <= 1e-7, row["method"]
        # ... and most planted gross outliers (10-100 px at delta 3 px) are removed (an offset on a two-view
        # track can be absorbed by moving its point, so not every one is detectable).
        assert np.mean(~inliers[scene.is_outlier]) >= 0.7, row["method"]


def test_all_methods_table_text(scene, tmp_path, capsys):
    np.savez(tmp_path / "P.npz", P=scene.cameras)
    rows = np.column_stack([scene.cam_idx, scene.point_idx, scene.uv])
    np.savetxt(tmp_path / "obs.csv", rows, delimiter=",", fmt="%.17g")
    args = ["sfm", "--cameras", str(tmp_path / "P.npz"), "--observations", str(tmp_path / "obs.csv")]
    code = main([*args, "--all-methods", "--backend", "exact", "--delta", str(DELTA), "--quiet", "--no-ba"])
    text = capsys.readouterr().out
    assert code == 0
    for label in ("all residuals", "Algorithm 1", "Algorithm 2", "bisection", "Gugat", "RMS after BA", "programs"):
        assert label in text
    assert main([*args, "--time-limit", "5", "--quiet"]) == 2  # --time-limit needs --all-methods


def test_time_cap_keeps_partial_progress(scene):
    table = compare_methods(
        scene.cameras,
        scene.cam_idx,
        scene.point_idx,
        scene.uv,
        methods=("linf-bisection",),
        delta=DELTA,
        bundle_adjust=False,
        time_limit=1e-9,
    )
    (row,) = table["rows"]
    assert row["capped"] and row["status"] == "solver_failed"
    assert "wall-time cap" in row["message"]
    assert row["programs"] == 1  # the first program runs, every later one is stopped
    with pytest.raises(ValueError, match="seconds"):
        TimeCappedBackend("exact", 0.0)
    with pytest.raises(ValueError, match="methods"):
        compare_methods(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, methods=("ransac",))


def test_time_capped_rcs_runs_l1_readmit_with_its_track_program_on_ipm(monkeypatch):
    """A capped backend answers ``solves`` for the backend it wraps, so l1-readmit's track program (which ``rcs``
    does not take) falls back to ipm under a time cap too; this scene leaves an orphan track, so it runs."""
    from dualoutlier_jax.algorithms.backends import solves
    from dualoutlier_jax.sfm import readmit

    joint = []
    original = readmit.solve_joint
    monkeypatch.setattr(readmit, "solve_joint", lambda *a, **k: joint.append(a[3]) or original(*a, **k))
    from dualoutlier_jax.problems.homography import homography_problem
    from dualoutlier_jax.synthetic import paper_homography_scene

    capped = TimeCappedBackend("rcs", 1e3)
    pairs = paper_homography_scene(0, num_points=20)
    assert not solves(capped, homography_problem(pairs.src, pairs.dst, 5.0))
    orphan = known_rotation_scene(1, num_cameras=4, num_points=12, outlier_fraction=0.1)
    table = compare_methods(
        orphan.cameras,
        orphan.cam_idx,
        orphan.point_idx,
        orphan.uv,
        methods=("l1-readmit",),
        backends="rcs",
        delta=DELTA,
        bundle_adjust=False,
        time_limit=1e3,
    )
    (row,) = table["rows"]
    assert row["status"] == "certified" and not row["capped"], row["message"]
    assert joint and isinstance(joint[0], TimeCappedBackend)  # the track program ran, offered the capped rcs


def test_all_methods_with_pdhg_runs_gugat_on_the_exact_backend(scene):
    """PDHG takes no lower bound on ``s``, which Gugat's programs need: with ``--backend pdhg`` that row runs
    on the exact backend (and says so) instead of failing the whole table."""
    from dualoutlier_jax.cli.sfm import method_backends

    backends = method_backends("pdhg")
    assert backends["l1"] == "pdhg" and backends["iterated-dual"] == "pdhg"
    assert getattr(backends["linf-gugat"], "name", "") == "exact"
    table = compare_methods(
        scene.cameras,
        scene.cam_idx,
        scene.point_idx,
        scene.uv,
        methods=("linf-gugat",),
        backends=backends,
        delta=DELTA,
        bundle_adjust=False,
    )
    (row,) = table["rows"]
    assert row["backend"] == "exact" and row["certified"], row["message"]


def test_all_methods_on_the_ipm_backend_are_certified(scene):
    """Every method on the sparse interior point backend, the iterated L-infinity baselines included (their
    degenerate programs near gamma* certified at delta where the interior duals fall short); the kept sets
    checked independently."""
    from dualoutlier_jax.cli.sfm import method_backends

    backends = method_backends("ipm")
    assert all(backends[m] == "ipm" for m in ("l1", "iterated-dual", "linf-bisection", "linf-gugat"))
    table = compare_methods(
        scene.cameras,
        scene.cam_idx,
        scene.point_idx,
        scene.uv,
        backends=backends,
        delta=DELTA,
        bundle_adjust=False,
    )
    for row in table["rows"]:
        if row["method"] == "all":
            continue
        assert row["status"] == "certified", (row["method"], row["message"])
        inliers = np.asarray(row["inliers"], bool)
        assert _exact_feasibility_value(scene, inliers) <= 1e-7, row["method"]
        assert np.mean(~inliers[scene.is_outlier]) >= 0.7, row["method"]
