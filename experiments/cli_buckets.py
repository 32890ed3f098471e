"""``rcs``'s shape buckets through the command's persistent cache: a second data set of a nearby size, one process
per run (issue 34 item 1, the bucket part).

Two synthetic known-rotation data sets (``known_rotation_scene``, 20 cameras, ``--points`` points each, written in
the generic format: ``P.npz`` + ``obs.csv``) whose observations, points, cameras and pairs fall in the same buckets
(checked here). For each mode and round, a fresh cache directory, then ``dualoutlier sfm`` on the first data set
(compiles and writes), then on the second (same directory): with buckets (the default) and with exact shapes
(``RCSBackend(buckets=False)`` patched in, the behaviour before buckets). Wall is process start to exit (imports
included); the rest comes from the JSON (``seconds``, ``seconds_total``, ``compilation``).

    python experiments/cli_buckets.py --out experiments/results/cli_cache/buckets
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from cli_cache import timing_row

EXACT = """# the command with RCSBackend's default buckets=False (the exact shapes, as before buckets)
import dataclasses, runpy, sys
import dualoutlier_jax.solvers.rcs as r
@dataclasses.dataclass(frozen=True)
class RCSBackend(r.RCSBackend):
    buckets: bool = False
r.RCSBackend = RCSBackend
sys.argv[0] = "dualoutlier"
runpy.run_module("dualoutlier_jax.cli", run_name="__main__")
"""


def write_scene(folder: Path, num_points: int, seed: int) -> dict:
    from dualoutlier_jax.solvers import schur
    from dualoutlier_jax.solvers.rcs import bucket
    from dualoutlier_jax.synthetic import known_rotation_scene

    scene = known_rotation_scene(seed, num_cameras=20, num_points=num_points, outlier_fraction=0.1, noise_px=0.5)
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / "P.npz", P=np.asarray(scene.cameras))
    table = np.column_stack([scene.cam_idx, scene.point_idx, scene.uv])
    np.savetxt(folder / "obs.csv", table, delimiter=",", header="camera,point,u,v", comments="", fmt="%d,%d,%.9f,%.9f")
    sizes = {
        "observations": len(scene.uv),
        "points": num_points,
        "cameras": 20,
        "pairs": schur.pair_count(scene.point_idx),
    }
    return {"sizes": sizes, "buckets": {k: bucket(v) for k, v in sizes.items()}}


def run_once(folder: Path, cache_dir: str, exact: bool) -> dict:
    argv = ["sfm", "--cameras", str(folder / "P.npz"), "--observations", str(folder / "obs.csv")]
    argv += ["--backend", "rcs", "--method", "l1", "--no-ba", "--cache-dir", cache_dir, "--json", "-", "--quiet"]
    command = [sys.executable, "-c", EXACT, *argv] if exact else [sys.executable, "-m", "dualoutlier_jax.cli", *argv]
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "DUALOUTLIER_CACHE_DIR")}
    started = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, check=False, env=env)
    wall = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"{folder}: exit {done.returncode}: {done.stderr.strip()[-800:]}")
    payload = json.loads(done.stdout)
    return timing_row(payload, wall, float(payload["seconds"]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("experiments/results/cli_cache/buckets"))
    parser.add_argument("--points", type=int, nargs=2, default=(960, 1000))
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="cli-buckets-"))
    scenes = [write_scene(work / f"scene{k}", n, seed=0) for k, n in enumerate(args.points)]
    if scenes[0]["buckets"] != scenes[1]["buckets"]:
        raise SystemExit(f"the two scenes fall in different buckets: {scenes}")
    results = {"scenes": scenes, "uptime_before": os.popen("uptime").read().strip(), "rounds": []}
    for round_ in range(args.repeats):
        for mode in ("buckets", "exact"):
            cache_dir = tempfile.mkdtemp(prefix="cache-", dir=work)
            runs = [run_once(work / f"scene{k}", cache_dir, mode == "exact") for k in range(2)]
            results["rounds"].append({"round": round_, "mode": mode, "first": runs[0], "second": runs[1]})
            print(mode, round_, json.dumps(runs), flush=True)
    results["uptime_after"] = os.popen("uptime").read().strip()
    summary = {}
    for mode in ("buckets", "exact"):
        rounds = [r for r in results["rounds"] if r["mode"] == mode]
        summary[mode] = {
            which: {key: statistics.median(r[which][key] for r in rounds) for key in rounds[0][which]}
            for which in ("first", "second")
        }
    results["median"] = summary
    (args.out / "results.json").write_text(json.dumps(results, indent=1))
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
