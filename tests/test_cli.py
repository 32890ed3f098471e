"""The ``dualoutlier`` command line: each subcommand on tiny input (exact backend), JSON against the printed
table, and one-line errors for bad arguments and bad files."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest
import scipy.io

from dualoutlier_jax import cli, synthetic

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
    assert data["paper"] == {"alg2_lp": cli.PAPER_TABLE1["alg2_lp"]}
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
    assert data["rms_after_ba"] is None
    assert len(data["inliers"]) == len(scene.uv) == data["n_measurements"]
    assert data["status"] == "certified"
    assert 0 < data["rms_inliers_at_x"] <= 3.0 * np.sqrt(2)
    inliers = np.asarray(data["inliers"])
    assert inliers[~scene.is_outlier].mean() > 0.5 and not inliers[scene.is_outlier].any()
    table = _kv(captured.out)
    assert int(table["removed"]) == data["n_removed"]
    assert int(table["observations"]) == len(scene.uv)
    assert float(table["rms inliers at x (px)"]) == pytest.approx(data["rms_inliers_at_x"], abs=1e-4)
    assert table["rms after BA (px)"].startswith("-")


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
    ],
)
def test_bad_input_is_one_line(tmp_path, capsys, make_argv, code, needle):
    argv = make_argv(tmp_path)
    rc = cli.main([*argv, "--backend", "exact", "--quiet"])
    line = _assert_one_line_error(capsys, code, rc)
    assert needle in line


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
    real = cli.importlib.util.find_spec
    monkeypatch.setattr(cli.importlib.util, "find_spec", lambda name, *a: None if name == "cvxpy" else real(name, *a))
    rc = cli.main(["homography", str(path), "--backend", "exact"])
    line = _assert_one_line_error(capsys, 3, rc)
    assert "cvxpy" in line and "pip install" in line
    monkeypatch.setattr(cli, "pdhg_available", lambda: (False, "ModuleNotFoundError: no pdhg"))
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
    assert "0.1.0" in capsys.readouterr().out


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
