"""The ``dualoutlier`` command line: each subcommand on tiny input (exact backend), JSON against the printed
table, and one-line errors for bad arguments and bad files."""

import importlib.util
import io
import json
import re
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import scipy.io

import dualoutlier_jax
from dualoutlier_jax import cli, synthetic
from dualoutlier_jax.cli import backends as cli_backends
from dualoutlier_jax.studies import table1 as table1_study

pytest.importorskip("cvxpy")

RESULT_KEYS = {"inliers", "n_removed", "n_solves", "seconds", "max_inlier_residual", "status"}


def _kv(stdout: str) -> dict:
    """``label  value`` lines of a result table."""
    rows = {}
    for line in stdout.splitlines():
        match = re.match(r"^(\S.*?)\s{2,}(\S.*)$", line)
        if match:
            rows[match.group(1)] = match.group(2)
    return rows


def _assert_one_line_error(capsys, code, rc):
    captured = capsys.readouterr()
    assert rc == code, captured.err
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert len(lines) == 1, captured.err  # --quiet: no progress lines
    assert lines[0].startswith("dualoutlier: error: ")
    assert "Traceback" not in captured.err + captured.out
    return lines[0]


@pytest.fixture(scope="module")
def pairs_file(tmp_path_factory):
    scene = synthetic.paper_homography_scene(3, num_points=40)
    path = tmp_path_factory.mktemp("pairs") / "pairs.txt"
    rows = np.concatenate([scene.src, scene.dst], axis=1)
    np.savetxt(path, rows, header="x1 y1 x2 y2", comments="")
    return path, len(rows)


@pytest.fixture(scope="module")
def known_rotation_files(tmp_path_factory):
    scene = synthetic.known_rotation_scene(1, num_cameras=4, num_points=12, outlier_fraction=0.1)
    folder = tmp_path_factory.mktemp("sfm")
    npz = folder / "cameras.npz"
    np.savez(npz, P=scene.cameras)
    csv = folder / "obs.csv"
    with csv.open("w") as handle:
        handle.write("camera,point,u,v\n")
        for c, p, (u, v) in zip(scene.cam_idx, scene.point_idx, scene.uv, strict=True):
            handle.write(f"{c},{p},{float(u)!r},{float(v)!r}\n")
    return scene, npz, csv


def test_demo_table_matches_json(tmp_path, capsys):
    out = tmp_path / "demo.json"
    rc = cli.main(["demo", "--reps", "2", "--points", "30", "--backend", "exact", "--json", str(out), "--quiet"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert captured.err == ""
    data = json.loads(out.read_text())
    assert data["command"] == "demo" and data["backend"] == "exact"
    assert data["paper"] is None  # not the paper's setting
    assert len(data["runs"]) == 8
    for run in data["runs"]:
        assert RESULT_KEYS <= set(run)
        assert len(run["inliers"]) == run["n_measurements"] == 33
        assert run["n_removed"] + run["n_remaining"] == 33
        assert run["status"] == "certified"
    for row, field, digits in (
        ("removed", "removed", 2),
        ("remaining", "remaining", 2),
        ("programs solved", "programs", 2),
        ("time (s)", "seconds", 3),
        ("outlier recall", "outlier_recall", 3),
    ):
        line = next(line for line in captured.out.splitlines() if line.startswith(row + " "))
        cells = line[len(row) :].split()
        ours = [float(cells[i]) for i in range(0, 8, 2)]
        expected = [
            round(data["summary"][key][field], digits) for key in ("alg1_lp", "alg2_lp", "alg1_socp", "alg2_socp")
        ]
        assert ours == pytest.approx(expected, abs=10.0**-digits), row
    assert data["summary"]["alg2_lp"]["programs"] >= 1.0


def test_demo_is_the_default_and_shows_the_paper(tmp_path, capsys, monkeypatch):
    # The paper's column is printed for the paper's setting; keep it cheap by running one Alg. 2 LP scene.
    rc = cli.main(["--reps", "1", "--method", "l1", "--norm", "linf", "--backend", "exact", "--json", "-"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    data = json.loads(captured.out)  # with --json - stdout holds only the JSON
    assert data["command"] == "demo"
    assert list(data["summary"]) == ["alg2_lp"]
    assert data["paper"] == {"alg2_lp": table1_study.PAPER_TABLE1["alg2_lp"]}
    assert len(data["runs"][0]["inliers"]) == 660
    assert "scene 1/1" in captured.err  # progress goes to stderr


@pytest.mark.parametrize(
    "method,norm", [("l1", "linf"), ("iterated-dual", "linf"), ("l1", "l2"), ("iterated-dual", "l2")]
)
def test_homography(pairs_file, tmp_path, capsys, method, norm):
    path, count = pairs_file
    out = tmp_path / "h.json"
    rc = cli.main(
        [
            "homography",
            str(path),
            "--method",
            method,
            "--norm",
            norm,
            "--backend",
            "exact",
            "--delta",
            "4",
            "--json",
            str(out),
        ]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    data = json.loads(out.read_text())
    assert RESULT_KEYS <= set(data)
    assert len(data["inliers"]) == count
    assert data["method"] == method and data["norm"] == norm and data["status"] == "certified"
    assert data["max_inlier_residual"] <= 4.0 * (1 + 1e-6)
    assert np.asarray(data["H"]).shape == (3, 3)
    table = _kv(captured.out)
    assert int(table["removed"]) == data["n_removed"] == count - sum(data["inliers"])
    assert int(table["remaining"]) == sum(data["inliers"])
    assert int(table["programs solved"]) == data["n_solves"]
    assert int(table["correspondences"]) == count
    assert float(table["max inlier residual (px)"]) == pytest.approx(data["max_inlier_residual"], abs=1e-4)
    assert float(table["time (s)"]) == pytest.approx(data["seconds"], abs=1e-3)
    assert table["status"] == data["status"]
    if method == "iterated-dual" and data["n_removed"]:
        assert "program 1:" in captured.err


def test_sfm_generic(known_rotation_files, tmp_path, capsys):
    scene, npz, csv = known_rotation_files
    out = tmp_path / "sfm.json"
    rc = cli.main(
        [
            "sfm",
            "--cameras",
            str(npz),
            "--observations",
            str(csv),
            "--backend",
            "exact",
            "--delta",
            "3",
            "--json",
            str(out),
            "--quiet",
        ]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    data = json.loads(out.read_text())
    assert RESULT_KEYS | {"rms_after_ba", "rms_inliers_at_x"} <= set(data)
    assert 0 < data["rms_after_ba"] < data["rms_inliers_at_x"]
    assert len(data["inliers"]) == len(scene.uv) == data["n_measurements"]
    assert data["status"] == "certified"
    assert 0 < data["rms_inliers_at_x"] <= 3.0 * np.sqrt(2)
    inliers = np.asarray(data["inliers"])
    assert inliers[~scene.is_outlier].mean() > 0.5 and not inliers[scene.is_outlier].any()
    table = _kv(captured.out)
    assert int(table["removed"]) == data["n_removed"]
    assert int(table["observations"]) == len(scene.uv)
    assert float(table["rms inliers at x (px)"]) == pytest.approx(data["rms_inliers_at_x"], abs=1e-4)
    assert float(table["rms after BA (px)"]) == pytest.approx(data["rms_after_ba"], abs=1e-4)
    # The default method is l1-readmit: its stages are in the JSON and the table, and BA says whether it converged.
    assert data["method"] == "l1-readmit" and isinstance(data["ba_converged"], bool)
    stages = data["stages"]
    readmission = stages["readmission"]
    fit = stages["least_squares"]  # the default criterion: fitted, then every consistent observation kept
    expected = stages["algorithm2"]["removed"] - readmission["readmitted"] + readmission["dropped"]
    expected += fit["dropped"] - fit["readmitted"]
    assert stages["final"]["removed"] == data["n_removed"] == expected
    assert table["least squares: re-admitted / dropped"] == f"{fit['readmitted']} / {fit['dropped']}"
    assert int(table["re-admitted"]) == stages["readmission"]["readmitted"]
    assert int(table["removed by Algorithm 2"]) == stages["algorithm2"]["removed"]


def test_sfm_dinosaur_format(known_rotation_files, tmp_path, capsys):
    scene, _, _ = known_rotation_files
    num_cameras, num_points = scene.cameras.shape[0], int(scene.point_idx.max()) + 1
    tracks = -np.ones((num_points, 2 * num_cameras))
    for c, p, (u, v) in zip(scene.cam_idx, scene.point_idx, scene.uv, strict=True):
        tracks[p, 2 * c : 2 * c + 2] = (u, v)
    np.savetxt(tmp_path / "viff.xy", tracks, fmt="%.10f")
    cells = np.empty((1, num_cameras), dtype=object)
    for i, P in enumerate(scene.cameras):
        cells[0, i] = P
    scipy.io.savemat(tmp_path / "dino_Ps.mat", {"P": cells})
    out = tmp_path / "dino.json"
    rc = cli.main(
        [
            "sfm",
            "--tracks",
            str(tmp_path / "viff.xy"),
            "--cameras",
            str(tmp_path / "dino_Ps.mat"),
            "--backend",
            "exact",
            "--delta",
            "3",
            "--method",
            "iterated-dual",
            "--no-ba",
            "--json",
            str(out),
            "--quiet",
        ]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    data = json.loads(out.read_text())
    assert len(data["inliers"]) == len(scene.uv) == len(data["cam_idx"]) == len(data["point_idx"])
    assert data["rms_after_ba"] is None and data["status"] == "certified"
    assert int(_kv(captured.out)["programs solved"]) == data["n_solves"]


def _write(path, text):
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize(
    "make_argv,code,needle",
    [
        (lambda d: ["homography", str(d / "missing.txt")], 1, "no such file"),
        (lambda d: ["homography", _write(d / "bad.txt", "1 2 3 4\n1 2 3\n")], 1, "expected 4 columns"),
        (lambda d: ["homography", _write(d / "nan.txt", "x1 y1 x2 y2\n1 2 3 oops\n")], 1, "cannot parse"),
        (lambda d: ["homography", _write(d / "few.txt", "1 2 3 4\n5 6 7 8\n9 1 2 3\n")], 1, "at least"),
        (lambda d: ["homography", _write(d / "ok.txt", "1 2 3 4\n"), "--delta", "-1"], 2, "--delta"),
        (lambda d: ["homography", _write(d / "ok.txt", "1 2 3 4\n"), "--method", "bogus"], 2, "--method"),
        (lambda d: ["homography"], 2, "FILE"),
        (lambda d: ["demo", "--reps", "0"], 2, "--reps"),
        (lambda d: ["frobnicate"], 2, "unrecognized"),
        (lambda d: ["sfm", "--cameras", "x.npz"], 2, "--tracks"),
        (lambda d: ["sfm", "--cameras", "x.npz", "--tracks", "a", "--observations", "b"], 2, "not allowed"),
        (
            lambda d: [
                "sfm",
                "--cameras",
                _write(d / "c.npz", "not a zip"),
                "--observations",
                _write(d / "o.csv", "camera,point,u,v\n0,0,1,2\n"),
            ],
            1,
            "c.npz",
        ),
        (
            lambda d: ["sfm", "--cameras", _write(d / "c.mat", "garbage"), "--tracks", _write(d / "t.xy", "1 2\n")],
            1,
            "c.mat",
        ),
        (lambda d: ["sfm", "--cameras", "x.npz", "--tracks", "a", "--groups", "0"], 2, "--groups"),
        (lambda d: ["sfm", "--cameras", "x.npz", "--tracks", "a", "--groups", "4"], 2, "--groups"),
        (
            lambda d: (
                ["sfm", "--cameras", "x.npz", "--tracks", "a", "--method", "iterated-dual", "--groups", "4"]
                + ["--all-methods"]
            ),
            2,
            "--groups",
        ),
    ],
)
def test_bad_input_is_one_line(tmp_path, capsys, make_argv, code, needle):
    argv = make_argv(tmp_path)
    rc = cli.main([*argv, "--backend", "exact", "--quiet"])
    line = _assert_one_line_error(capsys, code, rc)
    assert needle in line


def test_sfm_iterated_dual_in_groups(known_rotation_files, tmp_path, capsys):
    """``--method iterated-dual --groups K``: the phases in the JSON and the table, every removal certified."""
    scene, npz, csv = known_rotation_files
    out = tmp_path / "grouped.json"
    argv = ["sfm", "--cameras", str(npz), "--observations", str(csv), "--delta", "3", "--no-ba", "--quiet"]
    rc = cli.main([*argv, "--backend", "ipm", "--method", "iterated-dual", "--groups", "3", "--json", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    data = json.loads(out.read_text())
    assert data["status"] == "certified" and all(c["valid"] for c in data["certificates"])
    phases = data["stages"]["groups"]
    assert phases[0]["groups"] == 3 and phases[-1]["groups"] == 1
    assert sum(p["removed"] for p in phases) == data["n_removed"] > 0
    assert sum(p["programs"] for p in phases) == data["n_solves"]
    assert not np.asarray(data["inliers"])[scene.is_outlier].any()
    assert _kv(captured.out)["groups"].startswith("3: ")


def test_sfm_builder_value_error(known_rotation_files, tmp_path, capsys):
    _, npz, _ = known_rotation_files
    csv = _write(tmp_path / "obs.csv", "camera,point,u,v\n0,0,1,2\n1,2,3,4\n")  # point 1 never observed
    rc = cli.main(["sfm", "--cameras", str(npz), "--observations", csv, "--backend", "exact", "--quiet"])
    assert "never observed" in _assert_one_line_error(capsys, 1, rc)


def test_unwritable_json(pairs_file, tmp_path, capsys):
    path, _ = pairs_file
    rc = cli.main(["homography", str(path), "--backend", "exact", "--json", str(tmp_path / "no" / "x.json")])
    assert "cannot write" in _assert_one_line_error(capsys, 1, rc)


def test_missing_optional_dependencies(pairs_file, capsys, monkeypatch):
    path, _ = pairs_file
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "cvxpy" else real(name, *a))
    rc = cli.main(["homography", str(path), "--backend", "exact"])
    line = _assert_one_line_error(capsys, 3, rc)
    assert "cvxpy" in line and "pip install" in line
    monkeypatch.setattr(cli_backends, "pdhg_available", lambda: (False, "ModuleNotFoundError: no pdhg"))
    rc = cli.main(["homography", str(path), "--backend", "pdhg"])
    assert "pdhg" in _assert_one_line_error(capsys, 3, rc)
    # Without --backend the CLI falls back to exact when pdhg does not import, and then names cvxpy.
    rc = cli.main(["homography", str(path)])
    assert "cvxpy" in _assert_one_line_error(capsys, 3, rc)


def test_help_and_version(capsys):
    assert cli.main(["--help"]) == 0
    assert "homography" in capsys.readouterr().out
    assert cli.main(["sfm", "--help"]) == 0
    assert "--observations" in capsys.readouterr().out
    assert cli.main(["--version"]) == 0
    assert dualoutlier_jax.__version__ in capsys.readouterr().out


def test_console_entry_point_has_no_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "dualoutlier_jax.cli", "homography", str(tmp_path / "missing.txt")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1
    assert proc.stderr.strip().count("\n") == 0 and "no such file" in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""


# ----------------------------------------------------------------------------------------------------------------
# table1 / demo with --out, homogr, accuracy, progress

HAVE_MPL = importlib.util.find_spec("matplotlib") is not None
PLOT_ARGS = [] if HAVE_MPL else ["--no-plots"]
TABLE1_KEYS = ("alg1_lp", "alg2_lp", "alg1_socp", "alg2_socp")


def _png(path):
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _manifest(folder, subcommand, files):
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["subcommand"] == subcommand
    assert manifest["command"].startswith(f"dualoutlier {subcommand} ")
    assert manifest["parameters"]["seed"] == manifest["parameters"]["seed"] and "backend" in manifest["parameters"]
    assert {"python", "dualoutlier_jax", "jax", "numpy"} <= set(manifest["versions"])
    assert manifest["machine"]["cpu_count"] >= 1 and "platform" in manifest["machine"]
    assert set(manifest["files"]) == set(files)
    for name, entry in manifest["files"].items():
        assert entry["bytes"] == (folder / name).stat().st_size
    return manifest


def _md_rows(text):
    """``{first cell: [other cells]}`` of the Markdown tables in ``text``."""
    rows = {}
    for line in text.splitlines():
        if line.startswith("| ") and not line.startswith("|---"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows.setdefault(cells[0], cells[1:])
    return rows


def test_table1_writes_the_results_folder(tmp_path, capsys):
    out, js = tmp_path / "t1", tmp_path / "t1.json"
    argv = ["table1", "--reps", "2", "--points", "30", "--seed", "5", "--backend", "exact", "--out", str(out)]
    rc = cli.main([*argv, "--json", str(js), *PLOT_ARGS])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "scene 1/2 (seed 5)" in captured.err and "scene 2/2 (seed 6)" in captured.err  # progress
    data = json.loads(js.read_text())
    assert data["command"] == "table1" and data["seed"] == 5 and data["reps"] == 2 and data["noise_in"] == "both"
    assert [r["seed"] for r in data["runs"] if r["column"] == "alg1_lp"] == [5, 6]
    files = ["table1.json", "table1.csv", "table1_runs.csv", "table1.md"] + (["fig2_histogram.png"] if HAVE_MPL else [])
    manifest = _manifest(out, "table1", files)
    assert manifest["argv"][:3] == ["table1", "--reps", "2"] and manifest["parameters"]["reps"] == 2
    compact = json.loads((out / "table1.json").read_text())
    assert compact["summary"] == data["summary"]
    assert len(compact["runs"]) == 8 and "inliers" not in compact["runs"][0]
    if HAVE_MPL:
        _png(out / "fig2_histogram.png")
    # The histogram of Figure 2 counts every removal step of Algorithm 1, each at most n + 1 = 9.
    for key in ("alg1_lp", "alg1_socp"):
        hist = data["summary"][key]["removed_per_iteration_histogram"]
        steps = [r for r in data["runs"] if r["column"] == key]
        assert sum(hist.values()) == sum(len(r["removed_per_iteration"]) for r in steps)
        assert sum(int(k) * v for k, v in hist.items()) == sum(r["n_removed"] for r in steps)
        assert max(int(k) for k in hist) == data["summary"][key]["max_removed_per_iteration"] <= 9
    # Printed table, Markdown table and CSV all match the JSON.
    md = _md_rows((out / "table1.md").read_text())
    csv_rows = {row.split(",")[0]: row.split(",") for row in (out / "table1.csv").read_text().splitlines()[1:]}
    header = (out / "table1.csv").read_text().splitlines()[0].split(",")
    for row, field, digits in table1_study.TABLE1_ROWS:
        line = next(line for line in captured.out.splitlines() if line.startswith(row + " "))
        cells = line[len(row) :].split()
        expected = [round(data["summary"][key][field], digits) for key in TABLE1_KEYS]
        assert [float(cells[i]) for i in range(0, 8, 2)] == pytest.approx(expected, abs=10.0**-digits), row
        assert [float(md[row][i]) for i in range(0, 8, 2)] == pytest.approx(expected, abs=10.0**-digits), row
        assert md[row][1] == "-"  # not the paper's setting
        column = header.index(field)
        assert [float(csv_rows[key][column]) for key in TABLE1_KEYS] == pytest.approx(
            [data["summary"][key][field] for key in TABLE1_KEYS], abs=1e-5
        )
    runs_csv = (out / "table1_runs.csv").read_text().splitlines()
    assert len(runs_csv) == 1 + 8 and runs_csv[0].startswith("column,rep,seed,n_removed")


def test_table1_paper_columns_and_defaults(tmp_path, capsys):
    parser = cli.build_parser()
    assert parser.parse_args(["table1"]).reps == 100
    assert parser.parse_args(["demo"]).reps == 3  # demo is the short version of table1
    out = tmp_path / "t1"
    rc = cli.main(
        [
            "table1",
            "--reps",
            "1",
            "--method",
            "l1",
            "--norm",
            "linf",
            "--backend",
            "exact",
            "--out",
            str(out),
            "--quiet",
            "--no-plots",
        ]
    )
    captured = capsys.readouterr()
    assert rc == 0 and captured.err == ""
    md = _md_rows((out / "table1.md").read_text())
    assert md["removed"][1] == "303.67" and md["programs solved"][1] == "1.00"  # the paper beside ours
    assert not (out / "fig2_histogram.png").exists()
    assert "Alg.2 LP" in captured.out and "303.67" in captured.out


def test_noise_in_dst_only(capsys):
    both = synthetic.paper_homography_scene(2, num_points=20)
    dst_only = synthetic.paper_homography_scene(2, num_points=20, noise_in="dst")
    np.testing.assert_array_equal(both.dst, dst_only.dst)  # same draws; only the source noise is left out
    inl = ~dst_only.is_outlier
    exact = synthetic.project(dst_only.cameras[0], np.c_[dst_only.plane_points[inl], np.zeros(inl.sum())])
    np.testing.assert_allclose(dst_only.src[inl], exact, atol=1e-9)
    assert not np.allclose(both.src[inl], exact)
    rc = cli.main(["demo", "--reps", "1", "--points", "30", "--noise-in", "dst", "--backend", "exact", "--json", "-"])
    captured = capsys.readouterr()
    assert rc == 0 and json.loads(captured.out)["noise_in"] == "dst"
    assert "in the destination image only" in captured.err


def _fake_homogr(folder, seeds=(0, 1), points=30):
    """homogr-format pairs from synthetic scenes: xA = dst, xB = src, model H_true (x_A ~ H x_B)."""
    folder.mkdir()
    truth = {}
    for seed in seeds:
        scene = synthetic.paper_homography_scene(seed, num_points=points, noise_px=1.0)
        name = f"pair{seed}"
        gt = synthetic.project(
            scene.cameras[1], np.c_[np.random.default_rng(seed).uniform(-0.5, 0.5, (8, 2)), np.zeros(8)]
        )
        gtB = synthetic.project(
            scene.cameras[0], np.c_[np.random.default_rng(seed).uniform(-0.5, 0.5, (8, 2)), np.zeros(8)]
        )
        rows = [[*a, 1, *b, 1, 0] for a, b in zip(scene.dst, scene.src)]
        rows += [[*a, 1, *b, 1, 1] for a, b in zip(gt, gtB)]
        np.savetxt(folder / f"{name}_pts.txt", np.asarray(rows))
        np.savetxt(folder / f"{name}_model.txt", scene.H_true)
        truth[name] = scene
    return truth


def test_homogr(tmp_path, capsys):
    truth = _fake_homogr(tmp_path / "homogr")
    out, js = tmp_path / "hg", tmp_path / "hg.json"
    argv = ["homogr", "--data", str(tmp_path / "homogr"), "--backend", "exact", "--plot-scene", "pair1"]
    rc = cli.main([*argv, "--out", str(out), "--json", str(js), *PLOT_ARGS])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "pair 1/2 pair0" in captured.err and "pair 2/2 pair1" in captured.err
    data = json.loads(js.read_text())
    assert data["command"] == "homogr" and data["gt_threshold"] == 5.0
    assert [(r["scene"], r["method"]) for r in data["pairs"]] == [
        ("pair0", "iterated-dual"),
        ("pair0", "l1"),
        ("pair1", "iterated-dual"),
        ("pair1", "l1"),
    ]
    text_rows = {
        line.split()[0]: line.split() for line in captured.out.splitlines() if line.startswith(("pair", "total"))
    }
    for r in data["pairs"]:
        scene = truth[r["scene"]]
        err = np.linalg.norm(
            scene.dst - synthetic.project(np.c_[scene.H_true, np.zeros(3)], np.c_[scene.src, np.ones(len(scene.src))]),
            axis=1,
        )
        assert r["tentative"] == len(scene.src) == len(r["inliers"]) == len(r["gt_error"])  # flag-1 rows left out
        np.testing.assert_allclose(r["gt_error"], err, atol=1e-6)
        assert r["correct"] == int((err <= 5.0).sum())
        kept = np.asarray(r["inliers"])
        assert r["kept"] == kept.sum() and r["kept_correct"] + r["kept_wrong"] == r["kept"]
        assert r["kept_correct"] + r["removed_correct"] == r["correct"]
        assert r["kept_correct"] == int((kept & (err <= 5.0)).sum())
        assert r["status"] == "certified" and r["max_inlier_residual"] <= 5.0 * (1 + 1e-6)
        assert not kept[scene.is_outlier & (err > 20)].any()  # gross outliers removed
        offset = 3 if r["method"] == "iterated-dual" else 7
        assert [int(v) for v in text_rows[r["scene"]][offset : offset + 4]] == [
            r["kept"],
            r["kept_correct"],
            r["kept_wrong"],
            r["removed_correct"],
        ]
    assert int(text_rows["total"][3]) == data["summary"]["iterated-dual"]["kept"]
    files = ["homogr.json", "homogr.csv", "homogr.md"] + (["pair1_matches.png"] if HAVE_MPL else [])
    _manifest(out, "homogr", files)
    assert json.loads((out / "homogr.json").read_text())["summary"] == data["summary"]
    md = _md_rows((out / "homogr.md").read_text())
    assert md["pair0"][:2] == [str(data["pairs"][0]["tentative"]), str(data["pairs"][0]["correct"])]
    if HAVE_MPL:
        _png(out / "pair1_matches.png")


@pytest.mark.parametrize(
    "make_argv,code,needle",
    [
        (lambda d: ["homogr", "--data", str(d / "nowhere")], 1, "no such directory"),
        (lambda d: ["homogr", "--data", str(d)], 1, "no <scene>_pts.txt"),
        (lambda d: ["homogr", "--data", str(d / "h"), "--scenes", "bogus"], 1, "no scene bogus"),
        (lambda d: ["homogr", "--data", str(d / "h"), "--plot-scene", "bogus"], 1, "--plot-scene"),
        (lambda d: ["homogr", "--data", str(d / "h"), "--out", _write(d / "f", "")], 1, "not a directory"),
        (lambda d: ["homogr", "--data", str(d / "h"), "--gt-threshold", "0"], 2, "--gt-threshold"),
        (lambda d: ["homogr"], 2, "--data"),
        (lambda d: ["table1", "--reps", "0"], 2, "--reps"),
        (lambda d: ["table1", "--noise-in", "src"], 2, "--noise-in"),
        (lambda d: ["demo", "--out", _write(d / "f", "")], 1, "not a directory"),
    ],
)
def test_bad_table1_and_homogr_arguments(tmp_path, capsys, make_argv, code, needle):
    _fake_homogr(tmp_path / "h", seeds=(0,), points=12)
    rc = cli.main([*make_argv(tmp_path), "--backend", "exact", "--quiet"])
    assert needle in _assert_one_line_error(capsys, code, rc)


def test_homogr_missing_model(tmp_path, capsys):
    _fake_homogr(tmp_path / "h", seeds=(0,), points=12)
    (tmp_path / "h" / "pair0_model.txt").unlink()
    rc = cli.main(["homogr", "--data", str(tmp_path / "h"), "--backend", "exact", "--quiet"])
    assert "pair0_model.txt" in _assert_one_line_error(capsys, 1, rc)


def test_plots_need_matplotlib(tmp_path, capsys, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "matplotlib" else real(n, *a))
    rc = cli.main(["table1", "--reps", "1", "--points", "30", "--backend", "exact", "--out", str(tmp_path / "o")])
    line = _assert_one_line_error(capsys, 3, rc)
    assert "matplotlib" in line and "--no-plots" in line
    assert not (tmp_path / "o").exists()  # checked before anything runs


def test_accuracy_subcommand(capsys):
    assert "accuracy" in cli.build_parser().format_help()
    rc = cli.main(["accuracy", "--bogus"])
    assert "--bogus" in _assert_one_line_error(capsys, 2, rc)
    rc = cli.main(["accuracy", "--points", "5", "--families", "homography-lp", "--quiet"])
    assert "at least 9" in _assert_one_line_error(capsys, 2, rc)


class _Stream(io.StringIO):
    def __init__(self, tty):
        super().__init__()
        self.tty = tty

    def isatty(self):
        return self.tty


@pytest.mark.parametrize("tty", [False, True])
def test_progress_lines(monkeypatch, tty):
    stream = _Stream(tty)
    monkeypatch.setattr(sys, "stderr", stream)
    bar = cli.Progress(types.SimpleNamespace(quiet=False), 3, "scene")
    bar.note("program 1")
    bar.advance("first")
    bar.advance("second")
    bar.note("program 7")
    bar.advance("third")
    bar.close()
    text = stream.getvalue()
    assert "scene 1/3 first [" in text and "ETA" in text and "scene 3/3 third [" in text
    assert ("program 7" in text) == tty and ("\r" in text) == tty  # notes and in-place updates on a terminal
    assert text.endswith("\n")
    quiet = _Stream(tty)
    monkeypatch.setattr(sys, "stderr", quiet)
    bar = cli.Progress(types.SimpleNamespace(quiet=True), 2, "scene")
    bar.note("x")
    bar.advance("y")
    bar.close()
    assert quiet.getvalue() == ""


def test_exit_code_names_every_uncertified_result(capsys):
    ok = [("a", "certified", "")]
    assert cli.exit_code(ok) == cli.EXIT_OK
    assert capsys.readouterr().err == ""
    failed = ok + [(f"run {i}", "solver_failed", "program 3: ITERATION_LIMIT") for i in range(7)]
    assert cli.exit_code(failed) == cli.EXIT_NOT_CERTIFIED == 4
    err = capsys.readouterr().err
    assert "run 0: not certified (solver_failed): program 3: ITERATION_LIMIT" in err
    assert "run 5" not in err and "and 2 more runs not certified" in err


HOMOGR_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "homography_homogr" / "homogr"


@pytest.mark.skipif(not (HOMOGR_DATA / "ExtremeZoom_pts.txt").exists(), reason="homogr data absent")
def test_uncertified_real_pair_exits_4_after_writing_its_json(tmp_path, capsys):
    """ExtremeZoom's kept sets are consistent only with points sent to infinity (not_certified, documented):
    the CLI writes the JSON and exits 4 naming both runs."""
    out = tmp_path / "ez.json"
    args = ["homogr", "--data", str(HOMOGR_DATA), "--scenes", "ExtremeZoom", "--backend", "exact", "--quiet"]
    assert cli.main([*args, "--json", str(out)]) == cli.EXIT_NOT_CERTIFIED
    err = capsys.readouterr().err
    assert "ExtremeZoom l1: not certified (not_certified)" in err
    assert "ExtremeZoom iterated-dual: not certified" in err
    assert out.exists()


@pytest.mark.parametrize("rcs_from", [None, 10])
def test_sfm_default_backend_is_an_interior_point_by_size(
    known_rotation_files, tmp_path, capsys, monkeypatch, rcs_from
):
    """For LPs the sfm default is an interior point method (PDHG does not converge at the dinosaur's size): ``ipm``
    below ``RCS_FROM_OBSERVATIONS`` observations, ``rcs`` from there (the threshold lowered to 10 here, so this
    small scene is above it); the run is certified and says which backend it used."""
    from dualoutlier_jax.cli import sfm as sfm_command

    if rcs_from is not None:
        monkeypatch.setattr(sfm_command, "RCS_FROM_OBSERVATIONS", rcs_from)
    expected = "ipm" if rcs_from is None else "rcs"
    _, npz, csv = known_rotation_files
    out = tmp_path / "sfm_default.json"
    rc = cli.main(
        ["sfm", "--cameras", str(npz), "--observations", str(csv), "--delta", "3", "--no-ba", "--json", str(out)]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    data = json.loads(out.read_text())
    assert data["backend"] == expected and data["status"] == "certified"
    assert f"backend {expected}" in captured.err


def test_ipm_backend_refuses_socp(known_rotation_files, capsys):
    _, npz, csv = known_rotation_files
    rc = cli.main(
        ["sfm", "--cameras", str(npz), "--observations", str(csv), "--backend", "ipm", "--norm", "l2", "--quiet"]
    )
    assert rc == cli.EXIT_FAILED
    assert "--backend ipm solves LPs only" in capsys.readouterr().err


@pytest.mark.parametrize("method", ["l1", "l1-readmit", "iterated-dual"])
def test_sfm_rcs_backend_removes_what_ipm_removes(known_rotation_files, tmp_path, capsys, method):
    """``--backend rcs`` (the reduced camera system in JAX) on the generic format: certified, and the same removed
    set as ``ipm`` for each method (``l1-readmit``'s track re-solve runs on ipm, the track program having no
    cameras to reduce)."""
    _, npz, csv = known_rotation_files
    results = {}
    for backend in ("ipm", "rcs"):
        out = tmp_path / f"{backend}.json"
        argv = ["sfm", "--cameras", str(npz), "--observations", str(csv), "--delta", "3", "--method", method]
        rc = cli.main([*argv, "--backend", backend, "--no-ba", "--json", str(out), "--quiet"])
        assert rc == 0, capsys.readouterr().err
        results[backend] = json.loads(out.read_text())
    assert results["rcs"]["backend"] == "rcs" and results["rcs"]["status"] == "certified"
    assert results["rcs"]["inliers"] == results["ipm"]["inliers"]
    assert results["rcs"]["n_removed"] > 0
    if method == "l1-readmit":  # the track program ran (on ipm): this scene leaves an orphan track
        assert results["rcs"]["stages"]["readmission"]["orphan_tracks"] > 0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["homography"], "--backend rcs solves known-rotation structure and motion only"),
    ],
)
def test_rcs_backend_refuses_what_it_cannot_solve(known_rotation_files, tmp_path, capsys, argv, message):
    _, npz, csv = known_rotation_files
    if argv[0] == "sfm":
        argv = [*argv, "--cameras", str(npz), "--observations", str(csv)]
    else:
        pairs = tmp_path / "pairs.txt"
        pairs.write_text("0 0 1 1\n1 0 2 1\n0 1 1 2\n1 1 2 2\n2 3 3 4\n")
        argv = [*argv, str(pairs)]
    assert cli.main([*argv, "--backend", "rcs", "--quiet"]) == cli.EXIT_FAILED
    assert message in capsys.readouterr().err


def test_sfm_criterion(known_rotation_files, tmp_path, capsys):
    """``--criterion max-residual`` runs l1-readmit without its least-squares stage; it applies to l1-readmit only."""
    _, npz, csv = known_rotation_files
    out = tmp_path / "sfm.json"
    argv = ["sfm", "--cameras", str(npz), "--observations", str(csv), "--delta", "3", "--no-ba", "--quiet"]
    assert cli.main([*argv, "--criterion", "max-residual", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["status"] == "certified" and "least_squares" not in data["stages"]
    capsys.readouterr()
    assert cli.main([*argv, "--method", "l1", "--criterion", "max-residual"]) == 2
    assert "--criterion applies to --method l1-readmit" in capsys.readouterr().err
