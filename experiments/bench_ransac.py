"""Throughput of the batched JAX RANSAC against OpenCV's ``findHomography`` (USAC_MAGSAC and plain RANSAC).

``--problems`` synthetic homographies (the paper's generator, ``--points`` matches of which a share
``--outlier-share`` are uniform outliers; scene seed ``i``), every method at threshold ``--delta`` px,
confidence 0.999 and at most 10,000 hypotheses, run one after the other in one process:

* ``jax batch (map)`` / ``jax batch (vmap)``: :func:`dualoutlier_jax.ransac.ransac` on the stacked batch, one
  compiled call, ``batch_mode="map"`` (``lax.map`` over problems, the CPU default) or ``"vmap"`` (lock step)
  (compilation timed separately: a first call on the same shapes with another key; then ``--repeats`` timed
  calls, the best reported). Problem construction (Hartley normalisation, rows) is timed separately too.
* ``jax single``: the jitted single-problem RANSAC called in a Python loop (compiled beforehand).
* ``opencv magsac`` / ``opencv ransac``: ``cv2.findHomography`` with ``cv2.USAC_MAGSAC`` / ``cv2.RANSAC``
  in a Python loop.

Success: the median over the true inliers' source points of ``||H x - H_true x||`` is at most
``--success-px`` (default 2 px; images of 100 px with 2 px noise in both). The thresholds mean slightly
different things (ours: the max-norm transfer residual, as in the LP; OpenCV's RANSAC: the Euclidean one;
MAGSAC++: its maximum noise scale), so the success rate is the comparable quantity, not the inlier counts.

    python experiments/bench_ransac.py --out experiments/results/bench_ransac
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax
import numpy as np

import dualoutlier_jax  # noqa: F401  (float64)
from dualoutlier_jax.problems.fractional import stack_problems
from dualoutlier_jax.problems.homography import homography_from_x, homography_problem, transfer
from dualoutlier_jax.ransac import ransac
from dualoutlier_jax.status import RANSAC, members, to_json
from dualoutlier_jax.synthetic import paper_homography_scene


def model_error(H, scene) -> float:
    """Median transfer discrepancy (px) between ``H`` and the true H on the true inliers' source points."""
    if H is None or not np.all(np.isfinite(H)):
        return float("inf")
    src = scene.src[~scene.is_outlier]
    err = np.linalg.norm(transfer(H, src) - transfer(scene.H_true, src), axis=1)
    err = np.where(np.isfinite(err), err, np.inf)
    return float(np.median(err))


def _summary(name, seconds, errors, count, args, extra=None) -> dict:
    errors = np.asarray(errors)
    row = {
        "method": name,
        "problems": count,
        "seconds": seconds,
        "problems_per_second": count / seconds,
        "success_rate": float(np.mean(errors <= args.success_px)),
        "median_model_error_px": float(np.median(errors)),
    }
    row.update(extra or {})
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--problems", type=int, default=1000)
    parser.add_argument("--points", type=int, default=300)
    parser.add_argument("--outlier-share", type=float, default=0.5)
    parser.add_argument("--delta", type=float, default=5.0)
    parser.add_argument("--success-px", type=float, default=2.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--single", type=int, default=100, help="problems for the 'jax single' loop")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    import cv2

    n_out = int(round(args.outlier_share * args.points))
    n_in = args.points - n_out
    scenes = [paper_homography_scene(i, num_points=n_in, outlier_fraction=n_out / n_in) for i in range(args.problems)]
    start = time.perf_counter()
    problems = [homography_problem(s.src, s.dst, args.delta) for s in scenes]
    batch = stack_problems(problems)
    build_seconds = time.perf_counter() - start
    rows = []

    # JAX batch (lax.map, the CPU default, and vmap): compile (first call, other key), then timed calls
    for mode in ("map", "vmap"):
        start = time.perf_counter()
        jax.block_until_ready(ransac(batch, jax.random.key(12345), batch_mode=mode))
        first_call = time.perf_counter() - start
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            result = jax.block_until_ready(ransac(batch, jax.random.key(0), batch_mode=mode))
            times.append(time.perf_counter() - start)
        H = np.asarray(homography_from_x(batch, result.x))
        errors = [model_error(H[i], s) for i, s in enumerate(scenes)]
        drawn = np.asarray(result.num_hypotheses)
        rows.append(
            _summary(
                f"jax batch ({mode})",
                min(times),
                errors,
                args.problems,
                args,
                {
                    "compile_seconds": first_call - min(times),
                    "first_call_seconds": first_call,
                    "all_seconds": times,
                    "build_problems_seconds": build_seconds,
                    "mean_hypotheses": float(drawn.mean()),
                    "max_hypotheses": int(drawn.max()),
                    "status_counts": {to_json(m): int(np.sum(result.status == m)) for m in members(RANSAC)},
                },
            )
        )
        print(rows[-1], file=sys.stderr, flush=True)

    # JAX single-problem loop (compiled first)
    count = min(args.single, args.problems)
    jax.block_until_ready(ransac(problems[0], jax.random.key(1)))
    start = time.perf_counter()
    single = [jax.block_until_ready(ransac(problems[i], jax.random.key(i))) for i in range(count)]
    seconds = time.perf_counter() - start
    errors = [model_error(np.asarray(homography_from_x(problems[i], r.x)), scenes[i]) for i, r in enumerate(single)]
    rows.append(_summary("jax single (loop)", seconds, errors, count, args))
    print(rows[-1], file=sys.stderr, flush=True)

    for name, flag in (("opencv magsac", cv2.USAC_MAGSAC), ("opencv ransac", cv2.RANSAC)):
        cv2.findHomography(scenes[0].src, scenes[0].dst, flag, args.delta)  # load / warm up
        start = time.perf_counter()
        found = [
            cv2.findHomography(s.src, s.dst, flag, ransacReprojThreshold=args.delta, maxIters=10_000, confidence=0.999)
            for s in scenes
        ]
        seconds = time.perf_counter() - start
        errors = [model_error(H_cv, s) for (H_cv, _), s in zip(found, scenes, strict=True)]
        rows.append(_summary(name, seconds, errors, args.problems, args))
        print(rows[-1], file=sys.stderr, flush=True)

    base = rows[0]["problems_per_second"]
    for row in rows:
        row["jax_batch_speedup"] = base / row["problems_per_second"]
    payload = {
        "command": " ".join(sys.argv),
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "jax_devices": str(jax.devices())},
        "versions": {"jax": jax.__version__, "opencv": cv2.__version__, "python": platform.python_version()},
        "rows": rows,
    }
    lines = [
        f"{args.problems} synthetic homographies, {args.points} matches, {args.outlier_share:.0%} outliers, delta "
        f"{args.delta:g} px, confidence 0.999, <= 10,000 hypotheses; one run on {jax.devices()[0].platform} "
        f"({os.cpu_count()} cores). Success: median ||H x - H_true x|| over true inliers <= {args.success_px:g} px.",
        "",
        "| method | problems | seconds | problems/s | JAX batch (map) speed-up | success rate "
        "| median model error (px) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['method']} | {r['problems']} | {r['seconds']:.3f} | {r['problems_per_second']:.1f} | "
            f"{r['jax_batch_speedup']:.2f}x | {r['success_rate']:.3f} | {r['median_model_error_px']:.2f} |"
        )
    lines.append("")
    for jb in rows[:2]:
        lines.append(
            f"{jb['method']}: compilation {jb['compile_seconds']:.2f} s (first call {jb['first_call_seconds']:.2f} s, "
            f"excluded above), building the {args.problems} problems {jb['build_problems_seconds']:.2f} s "
            f"(excluded), hypotheses drawn mean {jb['mean_hypotheses']:.0f} / max {jb['max_hypotheses']}, statuses "
            f"{jb['status_counts']}; best of {args.repeats} timed calls "
            f"({', '.join(f'{t:.3f}' for t in jb['all_seconds'])} s)."
        )
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "bench_ransac.json").write_text(json.dumps(payload, indent=1) + "\n")
        (args.out / "bench_ransac.md").write_text(text)
    return 0


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)  # a benchmark is an application: it runs in float64
    raise SystemExit(main())
