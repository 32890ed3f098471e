"""Gradient of a batch of homography problems: dualoutlier_jax.diff (jit(vmap(grad))) vs cvxpylayers.

For B synthetic homographies (``paper_homography_scene``, ``--points`` inliers + 10% outliers), the loss
``sum_b v . x*_b`` of Algorithm 2's L1 LP solutions is differentiated with respect to every destination
point coordinate. Ours: ``jax.jit(jax.vmap(jax.grad(f)))`` (host exact forward, batched; implicit
backward in JAX). cvxpylayers: the same LP (``min w^T s, G x - g <= s, s >= 0`` with parameters
``G, g, w`` built by the same traceable builder) through ``CvxpyLayer`` (diffcp + SCS, eps 1e-9), batched
by its own batch dimension, inside ``jax.grad``. Both run once, side by side, in this process; compile
(first call) time is reported separately from the steady-state time of the second call. Writes
results.json and README.md to --out.

    python experiments/bench_grad.py --batch 100 --points 100 --out experiments/results/bench_grad
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dualoutlier_jax.diff import l1_solution, program_data
from dualoutlier_jax.diff.programs import lp_rows
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.synthetic import paper_homography_scene

DELTA = 5.0


def timed(fn, *args):
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - start


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=100)
    parser.add_argument("--points", type=int, default=100)
    parser.add_argument("--out", default="experiments/results/bench_grad")
    parser.add_argument("--skip-cvxpylayers", action="store_true")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scenes = [paper_homography_scene(seed, num_points=args.points) for seed in range(args.batch)]
    src = jnp.asarray(np.stack([s.src for s in scenes]))
    dst = jnp.asarray(np.stack([s.dst for s in scenes]))
    probe = jnp.asarray(np.random.default_rng(0).normal(size=8))

    def ours_one(s, d):
        return l1_solution(homography_problem(s, d, DELTA)).x @ probe

    ours = jax.jit(jax.vmap(jax.grad(ours_one, argnums=1)))
    g_ours, t_ours_first = timed(ours, src, dst)
    g_ours, t_ours = timed(ours, src, dst)
    regular = jax.jit(jax.vmap(lambda s, d: l1_solution(homography_problem(s, d, DELTA)).regular))(src, dst)
    result = {
        "batch": args.batch,
        "points": args.points,
        "measurements": int(dst.shape[1]),
        "ours_first_call_s": t_ours_first,
        "ours_s": t_ours,
        "ours_regular": int(np.sum(np.asarray(regular))),
        "device": str(jax.devices()[0]),
    }
    if not args.skip_cvxpylayers:
        import cvxpy as cp
        from cvxpylayers.jax import CvxpyLayer

        G0, _ = lp_rows(program_data(homography_problem(src[0], dst[0], DELTA)))
        rows, n = G0.shape
        G_par, g_par, w_par = cp.Parameter((rows, n)), cp.Parameter(rows), cp.Parameter(rows, nonneg=True)
        x_var, s_var = cp.Variable(n), cp.Variable(rows)
        program = cp.Problem(cp.Minimize(w_par @ s_var), [G_par @ x_var - g_par <= s_var, s_var >= 0])
        start = time.perf_counter()
        layer = CvxpyLayer(program, parameters=[G_par, g_par, w_par], variables=[x_var])
        t_layer_build = time.perf_counter() - start

        def theirs_total(d):
            G, g = jax.vmap(lambda s_, d_: lp_rows(program_data(homography_problem(s_, d_, DELTA))))(src, d)
            (x,) = layer(G, g, jnp.ones((args.batch, rows)), solver_args={"eps": 1e-9, "max_iters": 100000})
            return jnp.sum(x @ probe)

        theirs = jax.grad(theirs_total)
        g_theirs, t_theirs_first = timed(theirs, dst)
        g_theirs, t_theirs = timed(theirs, dst)
        diff = np.abs(np.asarray(g_theirs) - np.asarray(g_ours)).reshape(args.batch, -1)
        scale = np.max(np.abs(np.asarray(g_ours)).reshape(args.batch, -1), axis=1)
        rel = diff.max(axis=1) / scale
        result.update(
            {
                "cvxpylayers_build_s": t_layer_build,
                "cvxpylayers_first_call_s": t_theirs_first,
                "cvxpylayers_s": t_theirs,
                "speedup_steady": t_theirs / t_ours,
                "max_rel_grad_diff": float(rel.max()),
                "median_rel_grad_diff": float(np.median(rel)),
            }
        )
    (out / "results.json").write_text(json.dumps(result, indent=2))
    lines = [
        "# Gradient of a batch of homography L1 LPs: dualoutlier_jax.diff vs cvxpylayers",
        "",
        f"Command: `python experiments/bench_grad.py --batch {args.batch} --points {args.points}"
        f" --out {args.out}`. One run, side by side, in one process on the CPU ({result['device']}),"
        " sharing the machine's 2 cores with other jobs (the ratio is the fair number).",
        "",
        f"B = {args.batch} problems, {result['measurements']} measurements each ({4 * result['measurements']} LP"
        " rows), loss `sum_b v . x*_b`, gradient w.r.t. all destination points.",
        "",
        "| | first call (compile + run), s | steady call, s |",
        "|---|---|---|",
        f"| ours `jit(vmap(grad))` | {t_ours_first:.2f} | {t_ours:.2f} |",
    ]
    if "cvxpylayers_s" in result:
        lines += [
            f"| cvxpylayers (diffcp, SCS eps 1e-9) | {result['cvxpylayers_first_call_s']:.2f} |"
            f" {result['cvxpylayers_s']:.2f} |",
            "",
            f"CvxpyLayer construction: {result['cvxpylayers_build_s']:.2f} s. Steady-state ratio"
            f" cvxpylayers / ours: {result['speedup_steady']:.1f}x. Relative gradient difference per problem"
            f" (max abs difference / max abs of ours): max {result['max_rel_grad_diff']:.2e}, median"
            f" {result['median_rel_grad_diff']:.2e}.",
        ]
    lines += [
        "",
        f"Nondegenerate (``regular``) problems in the batch: {result['ours_regular']} / {args.batch}.",
    ]
    (out / "README.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)  # a benchmark is an application: it runs in float64
    main()
