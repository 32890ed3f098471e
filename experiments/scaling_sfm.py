"""Scaling of Algorithm 2 (L1 LP) on synthetic known-rotation sequences: time and peak memory against the
number of observations, for the exact backend (HiGHS), this library's sparse interior point method and PDHG.

Run: ``python experiments/scaling_sfm.py --observations 10000 30000 100000 300000 1000000 --cap 600
--out experiments/results/scaling``.

Each (size, backend) runs in its own subprocess (``--worker``), so the peak resident memory it reports
(``resource.getrusage(RUSAGE_SELF).ru_maxrss`` at its end, which includes the Python / JAX baseline, reported
apart) belongs to that run alone, and a run over ``--cap`` seconds is killed and reported as not reached;
larger sizes of that backend are then skipped. Scenes: ``known_rotation_scene(seed, num_cameras, num_points)``
with 2-6 views per point (about 4 on average), so ``num_points = observations / 4``, and
``num_cameras = clip(observations / 2000, 10, 200)``; noise 0.5 px, 5% gross outliers (10-100 px), delta 5 px,
depth bounds [0.1, 100]. Backends: ``exact`` = HiGHS interior point through highspy
(``ExactBackend(lp_options=(("solver", "ipm"),))``); ``ipm`` = this library's sparse interior point method
(``IPMBackend()``, the ``sfm`` default for LPs); ``pdhg`` = ``PDHGBackend(max_iterations=--pdhg-iterations)``
(no exact finish at these sizes: n > 400), whose status says whether it converged. The time is Algorithm 2 end
to end for ``exact`` and ``ipm`` (``l1_host``: the LP, its removal rule and the inlier check); for ``pdhg`` the L1
program alone (``PDHGBackend.solve``) with Algorithm 2's removal rule (slack > 1e-6 delta) applied to its point,
since an unconverged PDHG makes ``l1_host`` stop with ``solver_failed``; JAX compilation is excluded (a 64-iteration
warm-up on the same problem, reported apart). The problem build is timed apart.
The exponent is the least-squares slope of log(time) against log(observations) over the sizes reached.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np

from dualoutlier_jax.status import to_json

ROOT = Path(__file__).resolve().parents[1]
SLACK_TOL = 1e-6  # Algorithm 2's default removal rule: a slack above 1e-6 delta (internal units)


def scene_size(observations: int) -> tuple[int, int]:
    return int(np.clip(observations // 2000, 10, 200)), max(10, observations // 4)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kilobytes


def worker(args) -> int:
    baseline = {}
    t = time.perf_counter()
    import dualoutlier_jax  # noqa: F401  (float64)
    from dualoutlier_jax.algorithms import l1_host
    from dualoutlier_jax.problems.known_rotation import known_rotation_problem
    from dualoutlier_jax.reference.exact import ExactBackend
    from dualoutlier_jax.solvers.backend import PDHGBackend
    from dualoutlier_jax.solvers.ipm import IPMBackend
    from dualoutlier_jax.synthetic import known_rotation_scene

    baseline["import_s"] = time.perf_counter() - t
    baseline["rss_after_imports_mb"] = peak_rss_mb()
    num_cameras, num_points = scene_size(args.worker_observations)
    t = time.perf_counter()
    scene = known_rotation_scene(args.seed, num_cameras=num_cameras, num_points=num_points)
    scene_s = time.perf_counter() - t
    t = time.perf_counter()
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, args.delta)
    build_s = time.perf_counter() - t
    if args.backend == "exact":
        backend = ExactBackend(lp_options=(("solver", "ipm"),))
    elif args.backend == "ipm":
        backend = IPMBackend()
    else:
        backend = PDHGBackend(max_iterations=args.pdhg_iterations)
    if args.backend in ("exact", "ipm"):
        t = time.perf_counter()
        result = l1_host(problem, backend)
        seconds = time.perf_counter() - t
        inliers = np.asarray(result.inliers, bool)
        run = {
            "removed": result.n_removed,
            "programs": result.n_solves,
            "status": to_json(result.status),
            "message": result.message[:300],
            "solver_iterations": result.solver_iterations,
            "max_inlier_residual_px": result.max_inlier_residual,
        }
    else:
        # PDHG alone does not converge at these sizes within its budget, so Algorithm 2's own check would stop
        # with "solver_failed"; time the program and apply Algorithm 2's removal rule to PDHG's point instead.
        t = time.perf_counter()
        PDHGBackend(max_iterations=64).solve(problem, "l1")  # compile (same shapes) outside the timing
        compile_s = time.perf_counter() - t
        t = time.perf_counter()
        solution = backend.solve(problem, "l1")
        seconds = time.perf_counter() - t
        inliers = ~(np.asarray(solution.measurement_slack) > SLACK_TOL * float(problem.delta))
        run = {
            "removed": int(np.sum(~inliers)),
            "programs": 1,
            "status": to_json(solution.status),
            "message": solution.message[:300],
            "solver_iterations": [int(solution.iterations)],
            "ms_per_iteration": 1e3 * seconds / max(1, int(solution.iterations)),
            "compile_plus_64_iterations_s": compile_s,
        }
    np.save(args.worker_out + ".inliers.npy", inliers)
    out = {
        "observations": int(len(scene.uv)),
        "target_observations": args.worker_observations,
        "cameras": num_cameras,
        "points": num_points,
        "unknowns": int(problem.n),
        "backend": args.backend,
        "seconds": seconds,
        "scene_s": scene_s,
        "build_s": build_s,
        **run,
        "outlier_recall": float(np.mean(~inliers[scene.is_outlier])) if scene.is_outlier.any() else None,
        "inliers_removed": int(np.sum(~inliers & ~scene.is_outlier)),
        "peak_rss_mb": peak_rss_mb(),
        **baseline,
    }
    Path(args.worker_out).write_text(json.dumps(out, indent=1, default=float))
    return 0


def fit_exponent(rows, backend: str):
    pts = [(r["observations"], r["seconds"]) for r in rows if r["backend"] == backend and r.get("seconds")]
    if len(pts) < 2:
        return None
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    slope, intercept = np.polyfit(x, y, 1)
    return {"exponent": float(slope), "sizes": len(pts), "log_intercept": float(intercept)}


def markdown(result) -> str:
    lines = [
        "# scaling_sfm results",
        "",
        f"Command: `{result['command']}`",
        "",
        f"Machine: {result['machine']}; load at start `{result['uptime_start']}`, at end `{result.get('uptime_end')}`",
        "",
        "| observations | cameras | points | unknowns | backend | time s | build s | peak RSS MB "
        "| RSS after imports MB | removed | status | solver iterations | outlier recall "
        "| agreement with exact | note |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:

        def f(key, fmt="{:.3g}", r=r):
            v = r.get(key)
            return "-" if v is None else (fmt.format(v) if isinstance(v, float) else str(v))

        lines.append(
            f"| {r.get('observations', r.get('target_observations'))} | {f('cameras')} | {f('points')} | "
            f"{f('unknowns')} | {r['backend']} | {f('seconds')} | {f('build_s')} | {f('peak_rss_mb', '{:.0f}')} | "
            f"{f('rss_after_imports_mb', '{:.0f}')} | {f('removed')} | {f('status')} | {f('solver_iterations')} | "
            f"{f('outlier_recall')} | "
            f"{f('agreement_with_exact', '{:.5f}')} | {r.get('note', '')} |"
        )
    lines += ["", "Exponent of time against observations (log-log least squares over the sizes reached):", ""]
    for backend, fit in result["exponents"].items():
        lines.append(
            f"- {backend}: "
            + ("fewer than two sizes reached" if fit is None else f"{fit['exponent']:.2f} over {fit['sizes']} sizes")
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--observations", type=int, nargs="+", default=[10000, 30000, 100000, 300000, 1000000])
    parser.add_argument("--backends", nargs="+", default=["exact", "pdhg"], choices=["exact", "pdhg", "ipm"])
    parser.add_argument("--cap", type=float, default=600.0, help="seconds per (size, backend) run")
    parser.add_argument("--budget", type=float, default=3600.0, help="total seconds; later runs are skipped")
    parser.add_argument("--pdhg-iterations", type=int, default=5000)
    parser.add_argument("--delta", type=float, default=5.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="experiments/results/scaling")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--worker-observations", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--worker-out", help=argparse.SUPPRESS)
    parser.add_argument("--backend", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        return worker(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    result = {
        "command": "python experiments/scaling_sfm.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": f"{platform.platform()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        "uptime_start": subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip(),
        "args": vars(args),
        "rows": [],
    }

    def save():
        result["exponents"] = {b: fit_exponent(result["rows"], b) for b in args.backends}
        result["wall_s"] = time.perf_counter() - start
        result["uptime_end"] = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
        (out / "scaling.json").write_text(json.dumps(result, indent=1, default=float))
        (out / "scaling.md").write_text(markdown(result))

    stopped = {}
    for size in sorted(args.observations):
        inliers = {}
        for backend in args.backends:
            base = {"target_observations": size, "backend": backend}
            if backend in stopped:
                result["rows"].append({**base, "note": f"not run: {stopped[backend]}"})
                continue
            remaining = args.budget - (time.perf_counter() - start)
            if remaining < 10:
                result["rows"].append({**base, "note": "not run: --budget exhausted"})
                continue
            cap = min(args.cap, remaining)
            tmp = out / f".worker_{backend}_{size}.json"
            cmd = [
                sys.executable,
                str(Path(__file__).resolve()),
                "--worker",
                "--worker-observations",
                str(size),
                "--worker-out",
                str(tmp),
                "--backend",
                backend,
                "--delta",
                str(args.delta),
                "--seed",
                str(args.seed),
                "--pdhg-iterations",
                str(args.pdhg_iterations),
            ]
            print(f"[{time.strftime('%H:%M:%S')}] {backend} at {size} observations (cap {cap:.0f} s)", flush=True)
            t = time.perf_counter()
            try:
                proc = subprocess.run(cmd, cwd=ROOT, timeout=cap, capture_output=True, text=True)
            except subprocess.TimeoutExpired:
                wall = time.perf_counter() - t
                stopped[backend] = f"{size} observations exceeded the {cap:.0f} s cap"
                result["rows"].append({**base, "wall_s": wall, "note": f"not reached: killed at the {cap:.0f} s cap"})
                save()
                continue
            wall = time.perf_counter() - t
            if proc.returncode != 0 or not tmp.is_file():
                tail = (proc.stderr or "").strip().splitlines()[-3:]
                stopped[backend] = f"{size} observations failed"
                result["rows"].append({**base, "wall_s": wall, "note": "failed: " + " / ".join(tail)})
                save()
                continue
            row = json.loads(tmp.read_text())
            row["wall_s"] = wall
            row["children_maxrss_mb"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
            inliers[backend] = np.load(str(tmp) + ".inliers.npy")
            tmp.unlink()
            Path(str(tmp) + ".inliers.npy").unlink()
            if backend != "exact" and "exact" in inliers:
                row["agreement_with_exact"] = float(np.mean(inliers[backend] == inliers["exact"]))
            print(f"    {row}", flush=True)
            result["rows"].append(row)
            save()
    save()
    print((out / "scaling.md").read_text())
    return 0


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)  # a benchmark is an application: it runs in float64
    raise SystemExit(main())
