"""Smoke test of experiments/bench_colmap_peer.py: a tiny seeded scene with planted outliers, the peer (COLMAP's
global positioning + bundle adjustment + filter) in this process, and the scoring of the model it writes. Our side
is the ``sfm --colmap`` command line, tested in tests/test_colmap.py."""

import importlib.util
from pathlib import Path

import pytest

pytest.importorskip("pycolmap")

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "bench_colmap_peer.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_colmap_peer", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_planted_scene_and_peer_scored(bench, tmp_path):
    spec = dict(frames=4, points=150, track=4, plant=("uniform", 0.1), rot_deg=0.1)
    truth = bench.make_scene("tiny", spec, 0, tmp_path / "input")
    assert truth["observations"] == 600 and len(truth["planted"]) == 60
    assert abs(truth["rotation_error_deg_mean"] - 0.1) < 1e-6
    bench.peer_worker(str(tmp_path / "input"), str(tmp_path / "peer"), str(tmp_path / "peer.json"), 0)
    row = bench.score(truth, tmp_path / "peer")
    assert row["kept"] + row["removed"] == truth["observations"]
    assert row["recall"] >= 0.9 and row["good_removed_share"] <= 0.1
    assert row["within_delta"] and row["rms_px"] < 1.5
    table = bench.table(
        {"scenes": [{**truth, "n_planted": 60}], "rows": [{**row, "regime": "tiny", "method": "peer", "wall_s": 1.0}]}
    )
    assert "| tiny | 600 | 60 | peer |" in table
