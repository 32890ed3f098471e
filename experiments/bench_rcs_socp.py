"""The ``rcs`` backend on second-order cones (``norm="l2"``) against cvxpy + Clarabel (``ExactBackend``) and Clarabel
called directly, side by side in one process: both algorithms on the Oxford dinosaur (or, with ``--observations N``,
on a synthetic known-rotation scene of the scaling_sfm protocol).

Run: ``python experiments/bench_rcs_socp.py --out experiments/results/rcs_socp`` (add ``--observations 100000`` for a
synthetic scene; the dinosaur is read from ../shared/data and skipped when absent).

Times are the algorithm end to end (``l1_host`` / ``iterated_dual_host``: programs, removal rule, certificates).
``rcs`` compiles its iteration per problem shape on its first solve: each algorithm runs once untimed first
(``first_s``, compilation included), then ``seconds`` is the median of up to ``REPEATS`` warm runs. The peers run
once each (no compilation). ``same_removed`` compares the removed sets with cvxpy + Clarabel's.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

from dualoutlier_jax.status import to_json

ROOT = Path(__file__).resolve().parents[1]
DINO = ROOT.parent / "shared" / "data" / "oxford_dinosaur"
REPEATS = 3


def problem_for(observations: int | None, delta: float):
    from dualoutlier_jax.problems.known_rotation import known_rotation_problem

    if observations is None:
        from dualoutlier_jax.io import load_dinosaur

        data = load_dinosaur(DINO / "viff.xy", DINO / "dino_Ps.mat")
        return "dinosaur", known_rotation_problem(data.cameras, data.cam_idx, data.point_idx, data.uv, delta, "l2")
    from dualoutlier_jax.synthetic import known_rotation_scene

    cameras, points = int(np.clip(observations // 2000, 10, 200)), max(10, observations // 4)
    scene = known_rotation_scene(0, num_cameras=cameras, num_points=points)
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, delta, "l2")
    return f"synthetic {problem.num_measurements}", problem


def timed(algorithm, problem, backend, repeats: int):
    runs, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = algorithm(problem, backend=backend)
        runs.append(time.perf_counter() - start)
    return result, runs


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--observations", type=int, default=None)
    parser.add_argument("--delta", type=float, default=5.0)
    parser.add_argument("--out", type=Path, default=ROOT / "experiments" / "results" / "rcs_socp")
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    from dualoutlier_jax.algorithms import iterated_dual_host, l1_host
    from dualoutlier_jax.reference import ExactBackend
    from dualoutlier_jax.reference.clarabel_direct import ClarabelDirectBackend
    from dualoutlier_jax.solvers.rcs import RCSBackend

    name, problem = problem_for(args.observations, args.delta)
    rows = []
    for label, algorithm in (("Algorithm 2 (l1)", l1_host), ("Algorithm 1 (iterated dual)", iterated_dual_host)):
        first = time.perf_counter()
        algorithm(problem, backend=RCSBackend())
        first = time.perf_counter() - first
        ours, runs = timed(algorithm, problem, RCSBackend(), REPEATS)
        exact, exact_runs = timed(algorithm, problem, ExactBackend(), 1)
        direct, direct_runs = timed(algorithm, problem, ClarabelDirectBackend(), 1)
        seconds = float(np.median(runs))
        row = {
            "algorithm": label,
            "rcs_first_s": first,
            "rcs_s": seconds,
            "rcs_runs_s": runs,
            "cvxpy_clarabel_s": exact_runs[0],
            "clarabel_direct_s": direct_runs[0],
            "speedup_vs_cvxpy_clarabel": exact_runs[0] / seconds,
            "speedup_vs_clarabel_direct": direct_runs[0] / seconds,
            "removed": {
                "rcs": int(ours.n_removed),
                "cvxpy_clarabel": int(exact.n_removed),
                "clarabel_direct": int(direct.n_removed),
            },  # fmt: skip
            "same_removed": bool(np.array_equal(np.asarray(ours.removed), np.asarray(exact.removed))),
            "status": {"rcs": to_json(ours.status), "cvxpy_clarabel": to_json(exact.status)},
            "programs": int(ours.n_solves),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "dinosaur" if args.observations is None else f"synthetic_{args.observations}"
    record = {"case": name, "observations": problem.num_measurements, "delta_px": args.delta, "rows": rows,
              "machine": platform.platform(), "cpus": jax.device_count(), "jax": jax.__version__}  # fmt: skip
    (args.out / f"{stem}.json").write_text(json.dumps(record, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
