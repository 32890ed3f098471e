"""``dualoutlier accuracy`` (studies.accuracy) on a tiny configuration: outputs, metrics, bad arguments."""

import argparse
import csv
import importlib.util
import json

import pytest

from dualoutlier_jax import cli
from dualoutlier_jax.cli import accuracy
from dualoutlier_jax.studies.accuracy import CURVE_FINISHED

pytest.importorskip("cvxpy")
pytest.importorskip("highspy")
pytest.importorskip("clarabel")

TINY = [
    "--reps",
    "1",
    "--points",
    "60",
    "--cameras",
    "8",
    "--tols",
    "1e-3",
    "--budgets",
    "256",
    "--families",
    "homography-lp,triangulation-socp",
    "--repeats",
    "1",
    "--quiet",
]


def _parse(argv):
    parser = argparse.ArgumentParser(prog="accuracy")
    accuracy.add_arguments(parser)
    return parser.parse_args(argv)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("accuracy")
    code = accuracy.run(_parse([*TINY, "--out", str(out)]))
    payload = json.loads((out / "accuracy.json").read_text())
    return code, out, payload


def test_outputs_and_keys(study, capsys):
    code, out, payload = study
    assert code == 0
    for name in ("accuracy.json", "accuracy.csv", "accuracy.md"):
        assert (out / name).is_file()
    assert {"command", "config", "environment", "summary", "statements", "overall", "records"} <= set(payload)
    assert payload["config"]["families"] == ["homography-lp", "triangulation-socp"]
    keys = {
        "family",
        "program",
        "curve",
        "label",
        "seconds",
        "rel_gap",
        "primal_residual",
        "dual_residual",
        "jaccard",
        "agrees",
        "status",
    }
    for record in payload["records"]:
        assert keys <= set(record), set(keys) - set(record)
    curves = {(r["family"], r["curve"]) for r in payload["summary"]}
    assert ("homography-lp", "highs-simplex") in curves and ("homography-lp", "clarabel") in curves
    assert ("triangulation-socp", "clarabel") in curves
    assert ("homography-lp", CURVE_FINISHED) in curves
    # 1 tol + 1 budget + finished + 3 exact (LP) / 1 exact (SOCP), for 2 programs
    assert len(payload["records"]) == 2 * 6 + 2 * 4
    with (out / "accuracy.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == len(payload["records"])
    assert len(payload["statements"]) == 4
    assert all(s["verdict"] for s in payload["statements"])


def test_metrics_sane(study):
    _, _, payload = study
    records = [r for r in payload["records"] if r["status"] != "EXCEPTION"]
    assert len(records) == len(payload["records"])
    for r in records:
        assert 0.0 <= r["jaccard"] <= 1.0
        assert r["rel_gap"] >= 0.0 and r["seconds"] > 0.0
        assert r["primal_residual"] >= 0.0 and r["dual_residual"] >= 0.0
        if r["reference"]:
            assert r["rel_gap"] == 0.0 and r["jaccard"] == 1.0
    for r in records:
        if r["program"] == "feasibility" and r["kind"] == "exact":
            assert r["certified"], r  # exact duals of Algorithm 1's first program are certified
    # The finished (default) PDHG agrees with HiGHS on the small homography: same removed set, tiny gap.
    finished = [r for r in records if r["family"] == "homography-lp" and r["curve"] == CURVE_FINISHED]
    assert len(finished) == 2
    for r in finished:
        assert r["jaccard"] == 1.0, r
        assert r["rel_gap"] < 1e-6, r
    summary = {(r["family"], r["program"], r["label"]): r for r in payload["summary"]}
    assert summary[("homography-lp", "l1", "finished (default)")]["exact_agreement"]


def test_plots(study):
    if importlib.util.find_spec("matplotlib") is None:
        pytest.skip("matplotlib not installed")
    _, out, _ = study
    for name in ("agreement_vs_time.png", "gap_vs_time.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000


def test_stdout_ends_with_statement(tmp_path, capsys):
    code = accuracy.run(
        _parse(
            [
                "--reps",
                "1",
                "--cameras",
                "5",
                "--tols",
                "1e-4",
                "--budgets",
                "128",
                "--families",
                "triangulation-lp",
                "--programs",
                "l1",
                "--no-plots",
                "--quiet",
                "--out",
                str(tmp_path),
            ]
        )
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert captured.err == ""  # --quiet, and solver banners do not leak
    assert "Where first-order wins and where it does not:" in captured.out
    assert "triangulation-lp / Alg. 2 l1: first-order" in captured.out
    assert not (tmp_path / "gap_vs_time.png").exists()


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--families", "homography-lp,dinosaur-lp"], "needs --dinosaur"),
        (["--dinosaur", "/nonexistent/dino"], "no viff.xy"),
        (["--points", "5", "--families", "homography-lp"], "at least 9"),
    ],
)
def test_bad_arguments_exit_code(tmp_path, capsys, argv, needle):
    code = cli.main(["accuracy", *argv, "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == cli.EXIT_USAGE
    assert err.startswith("dualoutlier: error: accuracy:") and needle in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["--families", "bogus"],
        ["--tols", "0"],
        ["--tols", "2"],
        ["--budgets", "0"],
        ["--reps", "0"],
        ["--programs", "nope"],
    ],
)
def test_bad_arguments_rejected_by_parser(capsys, argv):
    with pytest.raises(SystemExit) as stop:
        _parse(argv)
    assert stop.value.code == 2
    assert "error" in capsys.readouterr().err


def test_out_is_a_file(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("x")
    assert cli.main(["accuracy", "--out", str(target), "--quiet"]) == cli.EXIT_USAGE
    assert "not a directory" in capsys.readouterr().err


def test_add_arguments_tolerates_common_options():
    parent = argparse.ArgumentParser(add_help=False)
    parent.add_argument("--quiet", action="store_true")
    parent.add_argument("--seed", type=int, default=7)
    parser = argparse.ArgumentParser(parents=[parent])
    accuracy.add_arguments(parser)  # no conflict with the parent's --quiet / --seed
    args = parser.parse_args(["--reps", "2"])
    assert args.seed == 7 and args.reps == 2 and args.out is None  # no files unless asked for
