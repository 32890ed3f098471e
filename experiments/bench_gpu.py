"""Algorithm 2 on a large batch of synthetic homographies on an accelerator: LP and SOCP, float32 and float64.

    python experiments/bench_gpu.py --problems 10000 --out experiments/results/bench_gpu

For every norm (``linf`` LP, ``l2`` SOCP) and dtype, the batch of ``--problems`` paper homographies (Table 1
scenes ``seed + i``, 660 measurements each) is solved by the PDHG core (``pdhg_core`` vectorised over the
batch, sharded over every visible device when there are several, see ``dualoutlier_jax.sharding``) to
``--tol``. Compilation is timed separately (``jit(...).lower(...).compile()``); the solve is then timed
``--repeats`` times (``block_until_ready``) and the median reported. Algorithm 2's removed set is read off the
PDHG point (``slack > 1e-6 delta``, as ``algorithms.l1`` does) and compared, on ``--subsample`` problems, with
the exact removed set (HiGHS dual simplex / Clarabel, ``reference.exact``): the share of measurements
classified alike and of problems with the identical removed set. The same subsample is also run through
``algorithms.l1`` with the finished backend (``PDHGBackend(dtype=...)``: float64 exact finish on the host), whose
agreement is expected to be exact.

Target (issue 8): under 1 s on one H100 for the LP in float32, with the agreement figure beside it.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dualoutlier_jax import sharding
from dualoutlier_jax.algorithms import l1
from dualoutlier_jax.problems.fractional import stack_problems, with_dtype, with_norm
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.solvers.operators import rows_per_measurement
from dualoutlier_jax.solvers.pdhg import FLOAT32_TOL_FLOOR, PDHGBackend, _batched_core, _slacks, _to_host
from dualoutlier_jax.synthetic import paper_homography_scene


def build_batch(count: int, seed: int, points: int, delta: float):
    scenes = [paper_homography_scene(seed + i, num_points=points) for i in range(count)]
    problems = [homography_problem(s.src, s.dst, delta, "linf") for s in scenes]
    return problems, stack_problems(problems)


def core_function(mesh, mode: str, check_every: int):
    """The batched core as one jitted function of ``(problem, active, weights, x0, y0, tol, max_iterations)``."""
    if mesh is not None and mesh.size > 1:
        return jax.jit(
            lambda *args: sharding.sharded_batched_core(
                *args, program="l1", check_every=check_every, mode=mode, mesh=mesh
            )
        )
    return jax.jit(lambda *args: _batched_core(*args, program="l1", check_every=check_every, mode=mode))


def run_config(batch, norm: str, dtype, args, mesh):
    problem = with_dtype(with_norm(batch, norm), dtype)
    B, m = problem.batch_shape[0], problem.num_measurements
    r = rows_per_measurement(problem)
    tol = max(args.tol, FLOAT32_TOL_FLOOR) if dtype == jnp.float32 else args.tol
    extra = 0 if mesh is None else (-B) % mesh.size
    active = np.concatenate([np.asarray(problem.mask, bool), np.zeros((extra, m), bool)])
    if extra:
        problem = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[:1], extra, 0)]), problem)
    inputs = (
        problem,
        jnp.asarray(active),
        jnp.ones((B + extra, m), dtype),
        jnp.zeros((B + extra, problem.n), dtype),
        jnp.zeros((B + extra, m, r), dtype),
        jnp.asarray(tol, dtype),
        jnp.asarray(args.max_iterations, jnp.int32),
    )
    if mesh is not None and mesh.size > 1:
        spec = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(mesh.axis_names[0]))
        inputs = (*jax.device_put(inputs[:5], spec), *inputs[5:])
    fn = core_function(mesh, args.mode, args.check_every)
    t0 = time.perf_counter()
    compiled = fn.lower(*inputs).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*inputs))
        times.append(time.perf_counter() - t0)
    out = jax.tree_util.tree_map(lambda x: x[:B], _to_host(out))
    status = np.asarray(out.status)
    return out, {
        "norm": norm,
        "dtype": jnp.dtype(dtype).name,
        "problems": B,
        "measurements_per_problem": m,
        "tol": tol,
        "compile_s": compile_s,
        "solve_s_median": float(np.median(times)),
        "solve_s_all": times,
        "per_problem_ms": 1e3 * float(np.median(times)) / B,
        "iterations_mean": float(np.mean(out.iterations)),
        "iterations_max": int(np.max(out.iterations)),
        "status_counts": {name: int(np.sum(status == code)) for code, name in enumerate(("optimal", "limit", "nan"))},
    }


def raw_removed(problem, out_i):
    """Algorithm 2's removed set at the raw PDHG point (float64 slacks, as ``algorithms.l1`` computes them)."""
    ok = np.asarray(problem.mask, bool)
    row, cone = _slacks(problem, ok, np.asarray(out_i.x, np.float64))
    slack = np.maximum(row.max(axis=1) if row.shape[1] else 0.0, cone)
    return ok & (slack > 1e-6 * float(problem.delta))


def agreement(problems, outs, norm, dtype, subsample, exact_cache):
    from dualoutlier_jax.reference import ExactBackend

    exact = ExactBackend()
    finished = PDHGBackend(dtype=dtype, compiled_finish=True)
    same_raw = same_fin = total = sets_raw = sets_fin = 0
    fin_seconds = []
    for i in subsample:
        problem = with_norm(problems[i], norm)
        key = (norm, int(i))
        if key not in exact_cache:
            exact_cache[key] = ~l1(problem, exact).inliers & np.asarray(problem.mask, bool)
        ref = exact_cache[key]
        raw = raw_removed(problem, jax.tree_util.tree_map(lambda x, i=i: x[i], outs))
        t0 = time.perf_counter()
        fin_result = l1(problem, finished)
        fin_seconds.append(time.perf_counter() - t0)
        fin = ~fin_result.inliers & np.asarray(problem.mask, bool)
        same_raw += int(np.sum(raw == ref))
        same_fin += int(np.sum(fin == ref))
        total += ref.size
        sets_raw += int(np.array_equal(raw, ref))
        sets_fin += int(np.array_equal(fin, ref))
    n = len(subsample)
    return {
        "subsample": n,
        "raw_measurement_agreement": same_raw / total,
        "raw_identical_removed_sets": sets_raw / n,
        "finished_measurement_agreement": same_fin / total,
        "finished_identical_removed_sets": sets_fin / n,
        "finished_seconds_per_problem_host": float(np.median(fin_seconds)),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=10000)
    parser.add_argument("--points", type=int, default=600)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--delta", type=float, default=5.0)
    parser.add_argument("--tol", type=float, default=1e-4)
    parser.add_argument("--max-iterations", type=int, default=4000)
    parser.add_argument("--check-every", type=int, default=64)
    parser.add_argument("--mode", choices=("vmap", "map"), default="vmap")
    parser.add_argument("--norms", default="linf,l2")
    parser.add_argument("--dtypes", default="float32,float64")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--subsample", type=int, default=100)
    parser.add_argument("--no-shard", action="store_true", help="one device even when several are visible")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    problems, batch = build_batch(args.problems, args.seed, args.points, args.delta)
    build_s = time.perf_counter() - t0
    mesh = None if args.no_shard or len(jax.devices()) == 1 else sharding.device_mesh()
    rng = np.random.default_rng(0)
    subsample = np.sort(rng.choice(args.problems, size=min(args.subsample, args.problems), replace=False))
    report = {
        "command": "python experiments/bench_gpu.py "
        + " ".join(argv if argv is not None else __import__("sys").argv[1:]),
        "devices": [str(d) for d in jax.devices()],
        "backend": jax.default_backend(),
        "platform": platform.platform(),
        "jax": jax.__version__,
        "build_seconds": build_s,
        "runs": [],
    }
    exact_cache = {}
    for norm in args.norms.split(","):
        for name in args.dtypes.split(","):
            dtype = jnp.dtype(name)
            outs, record = run_config(batch, norm, dtype, args, mesh)
            record.update(agreement(problems, outs, norm, dtype, subsample, exact_cache))
            report["runs"].append(record)
            print(json.dumps(record), flush=True)
    lines = [
        f"devices: {report['devices']}",
        "",
        "| norm | dtype | problems | compile s | solve s (median) | ms / problem | iterations mean / max | "
        "raw agreement (meas.) | raw identical sets | finished agreement | finished identical sets |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in report["runs"]:
        lines.append(
            f"| {r['norm']} | {r['dtype']} | {r['problems']} | {r['compile_s']:.2f} | {r['solve_s_median']:.3f} | "
            f"{r['per_problem_ms']:.3f} | {r['iterations_mean']:.0f} / {r['iterations_max']} | "
            f"{r['raw_measurement_agreement']:.4f} | {r['raw_identical_removed_sets']:.2f} | "
            f"{r['finished_measurement_agreement']:.4f} | {r['finished_identical_removed_sets']:.2f} |"
        )
    table = "\n".join(lines)
    print(table)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "bench_gpu.json").write_text(json.dumps(report, indent=2))
        (args.out / "bench_gpu.md").write_text(table + "\n")


if __name__ == "__main__":
    main()
