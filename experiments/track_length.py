"""The ``rcs`` interior point's cost against the track length at a fixed number of observations.

Run: ``python experiments/track_length.py --observations 100000 --views 2-6 2-12 2-50
--out experiments/results/track_length``.

The reduced camera system sums each point's contribution over its observation pairs (``sum_p n_p (n_p + 1) / 2``
pairs), so at fixed observations the pairs grow with the mean track length. Each regime is a
``known_rotation_scene`` (60 cameras, 5% gross outliers, delta 5 px) whose tracks have a length uniform in the given
range, with ``observations / mean length`` points, solved once as Algorithm 2's L1 LP by ``RCSBackend()`` in its own
subprocess: the first solve (compile included) and a second, warm solve of the same problem, the peak resident
memory of the process, the pairs and the interior-point iterations. The growth reported is the warm time per
iteration relative to the shortest tracks', against the mean track length's ratio (linear growth in the track
length: the two ratios equal).
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CAMERAS = 60


def worker(observations: int, low: int, high: int, seed: int) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from dualoutlier_jax.problems.known_rotation import known_rotation_problem
    from dualoutlier_jax.solvers import schur
    from dualoutlier_jax.solvers.rcs import RCSBackend, problem_layout
    from dualoutlier_jax.status import to_json
    from dualoutlier_jax.synthetic import known_rotation_scene

    mean = (low + high) / 2
    scene = known_rotation_scene(seed, CAMERAS, int(round(observations / mean)), views_per_point=(low, high))
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 5.0)
    layout = problem_layout(problem)[0]
    backend, runs = RCSBackend(), []
    for _ in range(2):
        start = time.perf_counter()
        solution = backend.solve(problem, "l1")
        runs.append(time.perf_counter() - start)
    return {
        "views": [low, high],
        "observations": int(scene.cam_idx.size),
        "points": int(scene.points.shape[0]),
        "mean_track_length": float(np.bincount(scene.point_idx).mean()),
        "pairs": int(schur.pair_count(np.asarray(layout.point))),
        "status": to_json(solution.status),
        "iterations": int(solution.iterations),
        "first_s": runs[0],
        "warm_s": runs[1],
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--observations", type=int, default=100_000)
    parser.add_argument("--views", nargs="+", default=["2-6", "2-12", "2-50"], help="track length ranges LOW-HIGH")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="experiments/results/track_length")
    parser.add_argument("--worker", nargs=2, type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print("REPORT" + json.dumps(worker(args.observations, *args.worker, args.seed)))
        return
    rows = []
    for views in args.views:
        low, high = (int(v) for v in views.split("-"))
        command = [sys.executable, __file__, "--observations", str(args.observations), "--seed", str(args.seed)]
        run = subprocess.run([*command, "--worker", str(low), str(high)], capture_output=True, text=True)
        line = next((s for s in run.stdout.splitlines() if s.startswith("REPORT")), None)
        if line is None:
            raise SystemExit(f"views {views}: the worker failed:\n{run.stderr[-2000:]}")
        rows.append(json.loads(line[len("REPORT") :]))
        print(json.dumps(rows[-1]), flush=True)
    base = rows[0]
    for row in rows:
        row["length_ratio"] = row["mean_track_length"] / base["mean_track_length"]
        row["time_ratio"] = (row["warm_s"] / row["iterations"]) / (base["warm_s"] / base["iterations"])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    machine = {"python": platform.python_version(), "machine": platform.machine(), "cpus": __import__("os").cpu_count()}
    (out / "results.json").write_text(json.dumps({"machine": machine, "rows": rows}, indent=2) + "\n")
    print(
        "| views | observations | mean length | pairs | iterations | first s | warm s | s/iteration ratio | "
        "length ratio | peak RSS MB |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for row in rows:
        print(
            f"| {row['views'][0]}-{row['views'][1]} | {row['observations']} | {row['mean_track_length']:.2f} | "
            f"{row['pairs']} | {row['iterations']} | {row['first_s']:.1f} | {row['warm_s']:.1f} | "
            f"{row['time_ratio']:.2f} | {row['length_ratio']:.2f} | {row['peak_rss_mb']:.0f} |"
        )


if __name__ == "__main__":
    main()
