"""The ``rcs`` backend (JAX interior point on the reduced camera system) against the host ``ipm`` and HiGHS interior
point, side by side in one run: Algorithm 2 on the scaling_sfm sequences and both algorithms on the dinosaur.

Run: ``python experiments/bench_rcs.py --observations 10000 30000 100000 300000 1000000 --cap 900
--out experiments/results/rcs``.

Each (case, backend, algorithm) runs in its own subprocess (``--worker``), so its peak resident memory
(``ru_maxrss`` at its end, including the Python / JAX baseline, reported apart) is its own; a run over ``--cap``
seconds is killed and reported as not reached, and larger sizes of that backend are skipped. Scenes: the
scaling_sfm protocol (``experiments/scaling_sfm.py``: ``known_rotation_scene(seed, clip(N / 2000, 10, 200) cameras,
N / 4 points)``, 2-6 views per point, noise 0.5 px, 5% gross outliers, delta 5 px, depth bounds [0.1, 100]) and the
Oxford dinosaur at delta 5 px (``--dinosaur``, skipped when the data are absent). Backends: ``rcs`` =
``RCSBackend()``; ``ipm`` = ``IPMBackend()``; ``highs`` = ``ExactBackend(lp_options=(("solver", "ipm"),))`` (HiGHS
interior point through highspy). Times are the algorithm end to end (``l1_host`` / ``iterated_dual_host``: the
programs, the removal rule, the certificates); the problem build is timed apart. ``seconds`` is the median of up to
``REPEATS`` runs of the algorithm in one worker, repeated while they total under ``REPEAT_BUDGET_S`` (``runs_s``: each
run; the short cases vary between identical runs), the same rule for every backend. ``rcs`` compiles its iteration
for the problem's shapes on the first solve: its worker first solves both programs with one iteration each
(``compile_s``: compilation plus two iterations), then times the algorithm (``seconds``, warm); ``cold_s`` is
``compile_s`` plus the first run. (The dinosaur's rcs Algorithm 2 row of the first run timed a second run of the
algorithm instead.) The exponent is the least-squares slope of log(seconds) against log(observations) over the
sequence sizes reached.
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
DINO = ROOT.parent / "shared" / "data" / "oxford_dinosaur"
BACKENDS = ("ipm", "rcs", "highs")  # run order: ipm first, the others are compared with it
# A run is repeated (the same algorithm on the same problem, in the same worker) while the runs so far total under
# REPEAT_BUDGET_S seconds, REPEATS runs at most; its time is their median. The short cases vary between identical runs
# (rcs on 10k: 0.358 s in run_c2d1c79, 0.130 s in a repeat after it), and one run of each would decide the fitted
# exponent by chance. A case over REPEAT_BUDGET_S runs once, so its time includes the first run's one-off costs.
REPEATS = 5
REPEAT_BUDGET_S = 20.0


def scene_size(observations: int) -> tuple[int, int]:
    """``(cameras, points)`` of the scaling_sfm protocol."""
    return int(np.clip(observations // 2000, 10, 200)), max(10, observations // 4)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kilobytes


def _problem(case: str, delta: float, seed: int):
    """``(problem, outlier flags or None, build seconds)`` of a case: ``"dinosaur"`` or a number of observations."""
    from dualoutlier_jax.problems.known_rotation import known_rotation_problem

    if case == "dinosaur":
        from dualoutlier_jax.io import load_dinosaur

        data = load_dinosaur(DINO / "viff.xy", DINO / "dino_Ps.mat")
        t = time.perf_counter()
        problem = known_rotation_problem(data.cameras, data.cam_idx, data.point_idx, data.uv, delta)
        return problem, None, time.perf_counter() - t
    from dualoutlier_jax.synthetic import known_rotation_scene

    num_cameras, num_points = scene_size(int(case))
    scene = known_rotation_scene(seed, num_cameras=num_cameras, num_points=num_points)
    t = time.perf_counter()
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, delta)
    return problem, scene.is_outlier, time.perf_counter() - t


def _backend(name: str):
    if name == "rcs":
        from dualoutlier_jax.solvers.rcs import RCSBackend

        return RCSBackend()
    if name == "ipm":
        from dualoutlier_jax.solvers.ipm import IPMBackend

        return IPMBackend()
    from dualoutlier_jax.reference.exact import ExactBackend

    return ExactBackend(lp_options=(("solver", "ipm"),))


def worker(args) -> int:
    """One (case, backend, algorithm) run; writes its row (JSON) and its inlier mask (``.npy``)."""
    t = time.perf_counter()
    import dualoutlier_jax  # noqa: F401
    from dualoutlier_jax.algorithms import iterated_dual_host, l1_host

    baseline = {"import_s": time.perf_counter() - t, "rss_after_imports_mb": peak_rss_mb()}
    problem, is_outlier, build_s = _problem(args.case, args.delta, args.seed)
    algorithm = l1_host if args.algorithm == "l1" else iterated_dual_host
    backend = _backend(args.backend)
    compile_s = None
    if args.backend == "rcs":  # compile both programs for these shapes (one iteration each), outside the timing
        from dualoutlier_jax.solvers.rcs import RCSBackend

        t = time.perf_counter()
        for program in ("l1", "feasibility"):
            RCSBackend(max_iterations=1).solve(problem, program)
        compile_s = time.perf_counter() - t
    runs = []
    while not runs or (len(runs) < REPEATS and sum(runs) < REPEAT_BUDGET_S):
        t = time.perf_counter()
        result = algorithm(problem, backend)
        runs.append(time.perf_counter() - t)
    seconds = float(np.median(runs))
    cold_s = runs[0] if compile_s is None else runs[0] + compile_s
    inliers = np.asarray(result.inliers, bool)
    np.save(args.worker_out + ".inliers.npy", inliers)
    row = {
        "case": args.case,
        "observations": int(problem.num_measurements),
        "unknowns": int(problem.n),
        "backend": args.backend,
        "algorithm": args.algorithm,
        "seconds": seconds,
        "runs_s": runs,
        "cold_s": cold_s,
        "compile_s": compile_s,
        "build_s": build_s,
        "removed": result.n_removed,
        "programs": result.n_solves,
        "certification_solves": result.certification_solves,
        "status": to_json(result.status),
        "message": result.message[:300],
        "solver_iterations": result.solver_iterations,
        "max_inlier_residual_px": result.max_inlier_residual,
        "outlier_recall": None if is_outlier is None else float(np.mean(~inliers[is_outlier])),
        "peak_rss_mb": peak_rss_mb(),
        **baseline,
    }
    Path(args.worker_out).write_text(json.dumps(row, indent=1, default=float))
    return 0


def fit_exponent(rows, backend: str):
    """Least-squares slope of log(seconds) on log(observations) over the sequence rows of ``backend``."""
    pts = [
        (r["observations"], r["seconds"])
        for r in rows
        if r.get("backend") == backend and r.get("seconds") and r["case"] != "dinosaur" and r["algorithm"] == "l1"
    ]
    if len(pts) < 2:
        return None
    slope, _ = np.polyfit(np.log([p[0] for p in pts]), np.log([p[1] for p in pts]), 1)
    return {"exponent": float(slope), "sizes": len(pts)}


def markdown(result) -> str:
    """The results table (one row per run) and the exponents."""
    lines = [
        "# bench_rcs results",
        "",
        f"Command: `{result['command']}`",
        "",
        f"Machine: {result['machine']}; load at start `{result['uptime_start']}`, at end `{result.get('uptime_end')}`",
        "",
        "| case | observations | algorithm | backend | time s (warm, median) | runs | compile s | cold s | peak RSS MB "
        "| RSS after imports MB | removed | programs | status | solver iterations | same inliers as ipm | note |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:

        def f(key, fmt="{:.3g}", r=r):
            v = r.get(key)
            return "-" if v is None else (fmt.format(v) if isinstance(v, float) else str(v))

        iterations = r.get("solver_iterations")
        if isinstance(iterations, list) and len(iterations) > 6:
            iterations = f"{sum(iterations)} in {len(iterations)} programs"
        lines.append(
            f"| {r['case']} | {f('observations')} | {r['algorithm']} | {r['backend']} | {f('seconds')} | "
            f"{len(r['runs_s']) if r.get('runs_s') else '-'} | "
            f"{f('compile_s')} | {f('cold_s')} | {f('peak_rss_mb', '{:.0f}')} | "
            f"{f('rss_after_imports_mb', '{:.0f}')} | {f('removed')} | "
            f"{f('programs')} | {f('status')} | {iterations if iterations is not None else '-'} | "
            f"{f('same_inliers_as_ipm')} | {r.get('note', '')} |"
        )
    lines += ["", "Exponent of warm time against observations (Algorithm 2 on the sequences, log-log fit):", ""]
    for backend, fit in result["exponents"].items():
        lines.append(
            f"- {backend}: "
            + ("fewer than two sizes reached" if fit is None else f"{fit['exponent']:.2f} over {fit['sizes']} sizes")
        )
    return "\n".join(lines) + "\n"


def _run(args, out: Path, case: str, backend: str, algorithm: str, cap: float) -> dict:
    """One worker subprocess; its row, or a row with the reason it has none."""
    tmp = out / f".worker_{backend}_{algorithm}_{case}.json"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--case", case, "--backend", backend]
    cmd += ["--algorithm", algorithm, "--worker-out", str(tmp), "--delta", str(args.delta), "--seed", str(args.seed)]
    base = {"case": case, "backend": backend, "algorithm": algorithm}
    print(f"[{time.strftime('%H:%M:%S')}] {backend} {algorithm} on {case} (cap {cap:.0f} s)", flush=True)
    t = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=ROOT, timeout=cap, capture_output=True, text=True)
    except subprocess.TimeoutExpired:
        return {**base, "wall_s": time.perf_counter() - t, "note": f"not reached: killed at the {cap:.0f} s cap"}
    if proc.returncode != 0 or not tmp.is_file():
        tail = (proc.stderr or "").strip().splitlines()[-3:]
        return {**base, "wall_s": time.perf_counter() - t, "note": "failed: " + " / ".join(tail)}
    row = json.loads(tmp.read_text())
    row["wall_s"] = time.perf_counter() - t
    row["inliers"] = np.load(str(tmp) + ".inliers.npy")
    tmp.unlink()
    Path(str(tmp) + ".inliers.npy").unlink()
    print(f"    { ({k: v for k, v in row.items() if k != 'inliers'}) }", flush=True)
    return row


def _cases(args) -> list[tuple[str, str]]:
    """``(case, algorithm)`` in run order: the dinosaur (both algorithms) first, then the sequences (Algorithm 2)."""
    cases = []
    if args.dinosaur and (DINO / "viff.xy").is_file():
        cases += [("dinosaur", "l1"), ("dinosaur", "iterated-dual")]
    return cases + [(str(size), "l1") for size in sorted(args.observations)]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--observations", type=int, nargs="*", default=[10000, 30000, 100000, 300000, 1000000])
    parser.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    parser.add_argument("--dinosaur", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--highs-algorithm1", action="store_true", help="also HiGHS on the dinosaur's Algorithm 1")
    parser.add_argument(
        "--largest",
        nargs="*",
        default=[],
        metavar="BACKEND=N",
        help="the largest sequence a backend runs (ipm=300000: its 1M run is in experiments/results/scaling)",
    )
    parser.add_argument("--cap", type=float, default=900.0, help="seconds per run")
    parser.add_argument("--delta", type=float, default=5.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="experiments/results/rcs")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--case", help=argparse.SUPPRESS)
    parser.add_argument("--backend", help=argparse.SUPPRESS)
    parser.add_argument("--algorithm", help=argparse.SUPPRESS)
    parser.add_argument("--worker-out", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        return worker(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    uptime = lambda: subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    result = {
        "command": "python experiments/bench_rcs.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": f"{platform.platform()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        "uptime_start": uptime(),
        "args": vars(args),
        "rows": [],
    }

    def save():
        result["exponents"] = {b: fit_exponent(result["rows"], b) for b in args.backends}
        result["wall_s"] = time.perf_counter() - start
        result["uptime_end"] = uptime()
        (out / "bench_rcs.json").write_text(json.dumps(result, indent=1, default=float))
        (out / "bench_rcs.md").write_text(markdown(result))

    largest = {name: int(size) for name, size in (item.split("=") for item in args.largest)}
    stopped = {}
    for case, algorithm in _cases(args):
        inliers = {}
        for backend in [b for b in BACKENDS if b in args.backends]:
            if backend == "highs" and algorithm == "iterated-dual" and not args.highs_algorithm1:
                continue
            if case != "dinosaur" and int(case) > largest.get(backend, int(case)):
                note = f"not run: above --largest {backend}={largest[backend]}"
                result["rows"].append({"case": case, "backend": backend, "algorithm": algorithm, "note": note})
                continue
            if (backend, algorithm) in stopped:
                note = f"not run: {stopped[backend, algorithm]}"
                result["rows"].append({"case": case, "backend": backend, "algorithm": algorithm, "note": note})
                continue
            row = _run(args, out, case, backend, algorithm, args.cap)
            if "inliers" not in row:
                if case != "dinosaur":
                    stopped[backend, algorithm] = f"{case} observations: {row['note']}"
            else:
                inliers[backend] = row.pop("inliers")
                if backend != "ipm" and "ipm" in inliers:
                    row["same_inliers_as_ipm"] = bool(np.array_equal(inliers[backend], inliers["ipm"]))
            result["rows"].append(row)
            save()
    save()
    print((out / "bench_rcs.md").read_text())
    return 0


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)  # a benchmark is an application: it runs in float64
    raise SystemExit(main())
