"""The traced algorithms on a large batch of paper homographies on an accelerator (issue 19's device targets).

    python experiments/bench_gpu.py --problems 10000 --out experiments/results/bench_gpu

The same path as ``experiments/bench_traced.py``, unchanged: ``jax.jit(jax.vmap(f))`` with ``f =
dualoutlier_jax.l1`` (Algorithm 2) or ``dualoutlier_jax.iterated_dual`` (Algorithm 1) on ``--problems`` stacked
paper homographies (660 measurements each, LP and SOCP), the batch placed over every visible device
(``sharding.shard_batch``) when there are several. The first call's time minus the second's is the compile
time; the solve is then timed ``--repeats`` times (``block_until_ready``) and the median reported. A
``--subsample`` of the results is re-checked on the host (``dualoutlier_jax.certify``) and compared with the exact
removed sets (HiGHS dual simplex / Clarabel, ``reference.exact``).

Targets (issue 19, one H100): 10,000 homographies, Algorithm 2 LP under 1 s and Algorithm 1 LP under 10 s.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax
import numpy as np

import dualoutlier_jax as dj
from dualoutlier_jax import sharding
from dualoutlier_jax.problems.fractional import unstack_problems
from dualoutlier_jax.status import count as count_statuses
from dualoutlier_jax.synthetic import paper_homography_scene

METHODS = {"alg2": (dj.l1, dj.l1_host), "alg1": (dj.iterated_dual, dj.iterated_dual_host)}


def run(batch, key: str, args) -> tuple[dj.Removal, dict]:
    f = jax.jit(jax.vmap(METHODS[key][0]))
    count = batch.batch_shape[0]
    placed = batch
    if len(jax.devices()) > 1 and not args.no_shard:
        placed, count = sharding.shard_batch(batch)
    start = time.perf_counter()
    jax.block_until_ready(f(placed))
    first = time.perf_counter() - start
    times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(f(placed))
        times.append(time.perf_counter() - start)
    out = jax.tree_util.tree_map(lambda leaf: leaf[:count], jax.device_get(out))
    return out, {
        "method": key,
        "problems": count,
        "compile_s": first - float(np.median(times)),
        "solve_s_median": float(np.median(times)),
        "solve_s_all": times,
        "per_problem_ms": 1e3 * float(np.median(times)) / count,
        "programs_mean": float(np.mean(out.n_programs)),
        "statuses": count_statuses(out.status),
    }


def check(batch, out, key: str, subsample) -> dict:
    """Host certificates and agreement with the exact removed sets on ``subsample``."""
    from dualoutlier_jax.reference import ExactBackend

    members = unstack_problems(batch)
    certified = identical = 0
    for i in subsample:
        problem = jax.device_put(members[i])
        removal = jax.tree_util.tree_map(lambda leaf, i=i: leaf[i], out)
        certified += dj.certify(problem, removal).valid
        exact = METHODS[key][1](problem, ExactBackend())
        identical += bool(np.array_equal(np.asarray(removal.inliers), exact.inliers))
    return {"subsample": len(subsample), "certified_on_host": certified, "identical_to_exact": identical}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--problems", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--norms", nargs="+", default=["linf", "l2"], choices=["linf", "l2"])
    parser.add_argument("--methods", nargs="+", default=["alg2", "alg1"], choices=list(METHODS))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--subsample", type=int, default=50)
    parser.add_argument("--no-shard", action="store_true", help="one device even when several are visible")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    report = {
        "command": "python experiments/bench_gpu.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "devices": [str(d) for d in jax.devices()],
        "backend": jax.default_backend(),
        "platform": platform.platform(),
        "jax": jax.__version__,
        "runs": [],
    }
    scenes = [paper_homography_scene(args.seed + i) for i in range(args.problems)]
    subsample = np.sort(np.random.default_rng(0).choice(args.problems, min(args.subsample, args.problems), False))
    for norm in args.norms:
        batch = dj.stack_problems([dj.homography_problem(s.src, s.dst, 5.0, norm) for s in scenes])
        for key in args.methods:
            out, record = run(batch, key, args)
            record.update(norm=norm, **check(batch, out, key, subsample))
            report["runs"].append(record)
            print(json.dumps(record), flush=True)
    lines = [
        f"devices: {report['devices']}",
        "",
        "| method | norm | problems | compile s | solve s (median) | ms / problem | programs | statuses | "
        "certified (host) | identical to exact |",
        "|---|---|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    for r in report["runs"]:
        lines.append(
            f"| {r['method']} | {r['norm']} | {r['problems']} | {r['compile_s']:.1f} | {r['solve_s_median']:.3f} | "
            f"{r['per_problem_ms']:.3f} | {r['programs_mean']:.1f} | {r['statuses']} | "
            f"{r['certified_on_host']}/{r['subsample']} | {r['identical_to_exact']}/{r['subsample']} |"
        )
    table = "\n".join(lines)
    print(table)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "bench_gpu.json").write_text(json.dumps(report, indent=2))
        (args.out / "bench_gpu.md").write_text(table + "\n")
    return 0


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)  # a benchmark is an application: it runs in float64
    sys.exit(main())
