"""Side-by-side LP benchmark on the paper's synthetic homography (and the dinosaur's known-rotation LP).

Run: ``python experiments/bench_lp.py --reps 100 --out experiments/results/bench_lp``.

Every solver gets the same ``G, g`` (``explicit_program`` of the Hartley-normalised homography problem,
660 measurements, 2640 rows, delta = 5 px). Algorithm 2's LP is ``min 1^T s`` s.t. ``G x - g <= s``,
``s >= 0``. A measurement is removed when one of its row slacks ``max(0, G_r x - g_r)`` exceeds
``1e-7 delta`` (internal units), the rule of :func:`dualoutlier_jax.algorithms.l1`; agreement is the
fraction of measurements classified as the exact HiGHS solve classifies them. JAX compile time is
excluded from throughput (one warm-up) and reported separately. Slow peers (OR-Tools PDLP, MPAX,
Algorithm 1) run on the first ``--slow-cap`` / ``--alg1-cap`` instances. The PDHG rows are the host backend
(``PDHGBackend``: PDHG and the host finish); the runs recorded in ``experiments/results/bench_lp`` had the compiled
finish inside that backend, which now lives in the traced path only (``experiments/bench_traced.py`` measures it).
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from benchkit import agreement, log, machine_notes, markdown_table, now, pdlp_l1, summarise, uptime

from dualoutlier_jax.algorithms import iterated_dual_host
from dualoutlier_jax.problems.fractional import stack_problems
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.problems.rows import explicit_program
from dualoutlier_jax.reference.exact import ExactBackend
from dualoutlier_jax.reference.highs_direct import solve_lp_highs
from dualoutlier_jax.solvers.backend import PDHGBackend
from dualoutlier_jax.solvers.finish import finish_l1
from dualoutlier_jax.solvers.finish import host as host_finish
from dualoutlier_jax.solvers.finish.compiled_lp import l1_vertex_finish
from dualoutlier_jax.solvers.finish.host_rows import has_duplicate_rows as _has_duplicate_rows
from dualoutlier_jax.solvers.pdhg import pdhg_core
from dualoutlier_jax.solvers.settings import PDHG
from dualoutlier_jax.status import to_json
from dualoutlier_jax.synthetic import paper_homography_scene

DELTA_PX = 5.0
SLACK_TOL = 1e-7
DINO = Path(__file__).resolve().parents[2] / "shared" / "data" / "oxford_dinosaur"
HIGHS_OPTIONS = {k: v for k, v in ExactBackend().lp_options if k != "output_flag"}


# ----------------------------------------------------------------------------------------------- instances
class Instance:
    """One synthetic homography: the problem pytree and its explicit rows (shared by every solver)."""

    def __init__(self, seed: int, num_points: int = 600):
        scene = paper_homography_scene(seed, num_points=num_points)
        self.seed = seed
        self.problem = homography_problem(scene.src, scene.dst, DELTA_PX)
        self.ep = explicit_program(self.problem)
        self.delta = float(self.problem.delta)
        self.m = self.problem.num_measurements
        self.is_outlier = scene.is_outlier

    def removed_from_x(self, x) -> np.ndarray:
        """Measurements with a row slack ``max(0, G x - g) > 1e-7 delta`` at ``x``."""
        slack = np.maximum(0.0, self.ep.G @ np.asarray(x, float) - self.ep.g)
        per = np.zeros(self.m)
        np.maximum.at(per, self.ep.row_owner, slack)
        return per > SLACK_TOL * self.delta

    def removed_from_slack(self, s) -> np.ndarray:
        per = np.zeros(self.m)
        np.maximum.at(per, self.ep.row_owner, np.asarray(s, float))
        return per > SLACK_TOL * self.delta


def removed_from_solution(inst: Instance, sol) -> np.ndarray:
    return np.asarray(sol.measurement_slack) > SLACK_TOL * inst.delta


# ----------------------------------------------------------------------------------------------- peers
def pdlp_solve(inst: Instance, eps: float):
    """OR-Tools PDLP called directly (no cvxpy) on columns ``(x, s)``: ``[G, -I] (x, s) <= g``, ``s >= 0``."""
    x, s, iterations, reason = pdlp_l1(inst.ep.G, inst.ep.g, eps)
    return x, s, float(np.sum(s)), iterations, reason == "TERMINATION_REASON_OPTIMAL"


def mpax_builder():
    from jax.experimental import sparse as jsp
    from mpax import create_lp

    def build(inst: Instance):
        import scipy.sparse as sp

        G, g = inst.ep.G, inst.ep.g
        R, n = G.shape
        M = sp.hstack([-G, sp.identity(R)], format="csr").tocoo()  # -G x + s >= -g
        Gm = jsp.BCOO((jnp.asarray(M.data), jnp.stack([jnp.asarray(M.row), jnp.asarray(M.col)], 1)), shape=M.shape)
        A = jsp.BCOO((jnp.zeros(0), jnp.zeros((0, 2), jnp.int32)), shape=(0, n + R))
        c = jnp.concatenate([jnp.zeros(n), jnp.ones(R)])
        lower = jnp.concatenate([jnp.full(n, -jnp.inf), jnp.zeros(R)])
        return create_lp(c, A, jnp.zeros(0), Gm, jnp.asarray(-g), lower, jnp.full(n + R, jnp.inf)), n

    return build


# ----------------------------------------------------------------------------------------------- sections
def bench_alg2(instances, args):
    N = len(instances)
    rows, ref_removed, ref_values = [], [], []
    log(f"Algorithm 2: exact HiGHS (ExactBackend, highspy) on {N} instances")
    exact = ExactBackend()
    times = []
    for inst in instances:
        t = now()
        sol = exact.solve(inst.problem, "l1")
        times.append(now() - t)
        ref_removed.append(removed_from_solution(inst, sol))
        ref_values.append(sol.value)
    rows.append(
        summarise(
            "HiGHS direct (ExactBackend default: explicit_program + highspy dual simplex)",
            times,
            [1.0] * N,
            note="reference removed set",
        )
    )

    log("Algorithm 2: solve_lp_highs on prebuilt G, g")
    times, agree, vals = [], [], []
    for inst, ref in zip(instances, ref_removed):
        R = inst.ep.G.shape[0]
        t = now()
        x, value, *_ = solve_lp_highs(inst.ep.G, inst.ep.g, np.ones(R), False, HIGHS_OPTIONS)
        times.append(now() - t)
        agree.append(agreement(inst.removed_from_x(x), ref))
        vals.append(value)
    rows.append(summarise("HiGHS direct (solve_lp_highs on prebuilt G, g)", times, agree, vals, ref_values))

    n_cvx = min(N, args.cvxpy_cap)
    log(f"Algorithm 2: cvxpy + HiGHS on {n_cvx} instances")
    cvx = ExactBackend(lp_interface="cvxpy")
    cvx.solve(instances[0].problem, "l1")  # import / first-call overhead out of the timing
    times, agree, vals = [], [], []
    for inst, ref in zip(instances[:n_cvx], ref_removed):
        t = now()
        sol = cvx.solve(inst.problem, "l1")
        times.append(now() - t)
        agree.append(agreement(removed_from_solution(inst, sol), ref))
        vals.append(sol.value)
    rows.append(summarise("cvxpy + HiGHS (ExactBackend(lp_interface='cvxpy'))", times, agree, vals, ref_values[:n_cvx]))

    log("Algorithm 2: PDHG per problem (PDHGBackend.solve)")
    backend = PDHGBackend()
    t = now()
    backend.solve(instances[0].problem, "l1")
    compile_single = now() - t
    times, agree, vals, iters, finished = [], [], [], [], 0
    for inst, ref in zip(instances, ref_removed):
        t = now()
        sol = backend.solve(inst.problem, "l1")
        times.append(now() - t)
        agree.append(agreement(removed_from_solution(inst, sol), ref))
        vals.append(sol.value)
        iters.append(sol.iterations)
        finished += sol.message.startswith("exact vertex finish")
    rows.append(
        summarise(
            "PDHG per problem (PDHGBackend.solve)",
            times,
            agree,
            vals,
            ref_values,
            extra={
                "compile_s": compile_single,
                "mean_iterations": float(np.mean(iters)),
                "exact_finish_ok": int(finished),
            },
        )
    )

    log(f"Algorithm 2: PDHG batched (solve_batch, B = {N})")
    stack_problems([inst.problem for inst in instances[:2]])  # first-use overhead out of the timing
    gc.collect()  # keep a collection over the peers' objects (cvxpy's) out of this short, single timing
    t = now()
    batch = stack_problems([inst.problem for inst in instances])
    stack_s = now() - t
    t = now()
    backend.solve_batch(batch, "l1")
    warm = now() - t
    t = now()
    sols = backend.solve_batch(batch, "l1")
    batch_s = now() - t
    agree = [agreement(removed_from_solution(inst, s), ref) for inst, s, ref in zip(instances, sols, ref_removed)]
    vals = [s.value for s in sols]
    rows.append(
        summarise(
            "PDHG batched (PDHGBackend.solve_batch)",
            [batch_s],
            agree,
            vals,
            ref_values,
            n_total=N,
            extra={
                "compile_plus_first_run_s": warm,
                "compile_s_est": warm - batch_s,
                "stack_problems_s": stack_s,
                "mean_iterations": float(np.mean([s.iterations for s in sols])),
            },
        )
    )
    rows.append(
        summarise(
            "PDHG batched incl. stack_problems (building the batch from the single problems)",
            [stack_s + batch_s],
            agree,
            vals,
            ref_values,
            n_total=N,
        )
    )

    n_slow = min(N, args.slow_cap)
    for eps in (1e-4, 1e-6, 1e-8):
        log(f"Algorithm 2: OR-Tools PDLP eps {eps:g} on {n_slow} instances")
        try:
            times, agree, agree_s, vals, iters, okc = [], [], [], [], [], 0
            for inst, ref in zip(instances[:n_slow], ref_removed):
                t = now()
                x, s, value, it, ok = pdlp_solve(inst, eps)
                times.append(now() - t)
                agree.append(agreement(inst.removed_from_x(x), ref))
                agree_s.append(agreement(inst.removed_from_slack(s), ref))
                vals.append(value)
                iters.append(it)
                okc += ok
            rows.append(
                summarise(
                    f"OR-Tools PDLP direct, eps {eps:g}",
                    times,
                    agree,
                    vals,
                    ref_values[:n_slow],
                    extra={
                        "agreement_by_s_columns": float(np.mean(agree_s)),
                        "mean_iterations": float(np.mean(iters)),
                        "optimal": okc,
                    },
                    note=f"first {n_slow} instances",
                )
            )
        except Exception as error:  # a missing peer must not stop the benchmark
            rows.append({"solver": f"OR-Tools PDLP eps {eps:g}", "error": repr(error)})

    n_mpax = min(N, args.mpax_cap)
    if n_mpax > 0:
        log(f"Algorithm 2: MPAX r2HPDHG eps 1e-4 on {n_mpax} instances")
        try:
            from mpax import r2HPDHG

            build = mpax_builder()
            solve = jax.jit(r2HPDHG(eps_abs=1e-4, eps_rel=1e-4, verbose=False).optimize)
            lp0, n = build(instances[0])
            t = now()
            jax.block_until_ready(solve(lp0).primal_solution)
            first = now() - t
            times, agree, agree_s, vals, iters = [], [], [], [], []
            for inst, ref in zip(instances[:n_mpax], ref_removed):
                lp, n = build(inst)
                t = now()
                out = solve(lp)
                col = np.asarray(jax.block_until_ready(out.primal_solution))
                times.append(now() - t)
                agree.append(agreement(inst.removed_from_x(col[:n]), ref))
                agree_s.append(agreement(inst.removed_from_slack(col[n:]), ref))
                vals.append(float(np.sum(col[n:])))
                iters.append(int(out.iteration_count))
            rows.append(
                summarise(
                    "MPAX r2HPDHG (slack columns, BCOO), eps 1e-4",
                    times,
                    agree,
                    vals,
                    ref_values[:n_mpax],
                    extra={
                        "agreement_by_s_columns": float(np.mean(agree_s)),
                        "mean_iterations": float(np.mean(iters)),
                        "compile_plus_first_run_s": first,
                    },
                    note=f"first {n_mpax} instances",
                )
            )
        except Exception as error:
            rows.append({"solver": "MPAX r2HPDHG eps 1e-4", "error": repr(error)})
    return rows


def bench_alg1(instances, args):
    n1 = min(len(instances), args.alg1_cap)
    subset = instances[:n1]
    log(f"Algorithm 1 on {n1} instances")
    pd = PDHGBackend()
    t = now()
    iterated_dual_host(subset[0].problem, pd)
    warm = now() - t
    results = {}
    pd_loose = PDHGBackend(screen_tol=args.alg1_screen_tol)
    iterated_dual_host(subset[0].problem, pd_loose)
    for name, backend in (
        ("exact", ExactBackend()),
        ("pdhg", pd),
        ("pdhg_loose", pd_loose),
        ("cvxpy", ExactBackend(lp_interface="cvxpy")),
    ):
        log(f"  Algorithm 1 backend {name}")
        out = []
        for inst in subset:
            t = now()
            res = iterated_dual_host(inst.problem, backend)
            out.append((now() - t, res))
        results[name] = out
    labels = {
        "exact": "Algorithm 1, HiGHS direct (ExactBackend)",
        "pdhg": "Algorithm 1, PDHG (PDHGBackend)",
        "pdhg_loose": f"Algorithm 1, PDHG screen_tol={args.alg1_screen_tol:g} (PDHGBackend(screen_tol=...))",
        "cvxpy": "Algorithm 1, cvxpy + HiGHS",
    }
    rows = []
    for name, out in results.items():
        times = [t for t, _ in out]
        agree = [agreement(r.inliers, e.inliers) for (_, r), (_, e) in zip(out, results["exact"])]
        extra = {
            "mean_LPs": float(np.mean([r.n_solves for _, r in out])),
            "total_LPs": int(sum(r.n_solves for _, r in out)),
            "ms_per_LP": 1e3 * float(np.sum(times)) / max(1, sum(r.n_solves for _, r in out)),
            "mean_removed": float(np.mean([r.n_removed for _, r in out])),
            "certified": int(sum(r.certified for _, r in out)),
            "same_LP_count_as_exact": int(
                sum(r.n_solves == e.n_solves for (_, r), (_, e) in zip(out, results["exact"]))
            ),
        }
        if name == "pdhg":
            extra["compile_plus_first_run_s"] = warm
        rows.append(summarise(labels[name], times, agree, extra=extra, note=f"first {n1} instances"))
    return rows


def _core_inputs(batch, B, m, r, n):
    return (batch, jnp.ones((B, m), bool), jnp.ones((B, m)), jnp.zeros((B, n)), jnp.zeros((B, m, r)))


def bench_batch_scaling(instances, args):
    """Time per instance vs batch size: full solve_batch (PDHG + host finish) where affordable, the raw
    vmapped ``pdhg_core`` (the first phase of solve_batch, screen tol, no finish), and ``lax.map``."""
    rows = []
    uniq = [inst.problem for inst in instances]
    be = PDHGBackend()
    m, n = instances[0].m, instances[0].problem.n
    r = 4
    tol = be.screen_tol
    core = functools.partial(pdhg_core, program="l1", check_every=be.check_every)
    vmapped = jax.jit(jax.vmap(core, in_axes=(0, 0, 0, 0, 0, None, None)))

    @jax.jit
    def mapped(batch, act, w, x0, y0):
        return jax.lax.map(lambda a: core(*a, tol, be.max_iterations), (batch, act, w, x0, y0))

    t0 = now()
    per_instance_s = 0.0  # slowest per-instance time seen so far: predicts the next batch size's cost
    for B in args.batch_sizes:
        predicted = 2.0 * B * per_instance_s  # each variant runs twice (compile + timed run)
        if now() - t0 + predicted > args.batch_budget:
            log(f"  batch scaling: B = {B} skipped (predicted {predicted:.0f} s exceeds the remaining budget)")
            skipped = f"predicted {predicted:.0f} s; --batch-budget {args.batch_budget} s"
            rows.append(
                {"batch_size": B, "skipped": skipped, "predicted_vmap_core_ms_per_instance": 1e3 * per_instance_s}
            )
            continue
        probs = [uniq[i % len(uniq)] for i in range(B)]
        reps, rest = divmod(B, len(uniq))
        batch = (
            stack_problems(probs)
            if B <= len(uniq)
            else jax.tree_util.tree_map(
                lambda leaf, reps=reps, rest=rest: jnp.concatenate([leaf] * reps + [leaf[:rest]]), stack_problems(uniq)
            )
        )
        inputs = _core_inputs(batch, B, m, r, n)
        row = {"batch_size": B, "unique_instances": min(B, len(uniq))}
        variants = [("laxmap_core", functools.partial(mapped, *inputs))]
        if B <= args.vmap_max:
            variants.insert(0, ("vmap_core", functools.partial(vmapped, *inputs, tol, be.max_iterations)))
        for label, fn in variants:
            t = now()
            out = jax.block_until_ready(fn())
            first = now() - t
            t = now()
            out = jax.block_until_ready(fn())
            run = now() - t
            row[f"{label}_ms_per_instance"] = 1e3 * run / B
            row[f"{label}_compile_s_est"] = first - run
            row[f"{label}_max_iterations"] = int(np.max(out.iterations))
            row[f"{label}_mean_iterations"] = float(np.mean(out.iterations))
            per_instance_s = max(per_instance_s, run / B) if label == variants[0][0] else per_instance_s
        if B <= args.full_batch_max:
            be.solve_batch(batch, "l1") if B > 1 else be.solve(probs[0], "l1")
            t = now()
            if B > 1:
                be.solve_batch(batch, "l1")
            else:
                be.solve(probs[0], "l1")
            row["solve_batch_ms_per_instance"] = 1e3 * (now() - t) / B
        log(f"  B = {B}: {row}")
        rows.append(row)
    return rows


def bench_size_scaling(args):
    rows = []
    be = PDHGBackend()
    for num_points in args.sizes:
        log(f"  size scaling: num_points = {num_points}")
        inst = Instance(0, num_points=num_points)
        t = now()
        be.solve(inst.problem, "l1")
        first = now() - t
        t = now()
        sol = be.solve(inst.problem, "l1")
        pd_s = now() - t
        R = inst.ep.G.shape[0]
        options = dict(HIGHS_OPTIONS)
        options["time_limit"] = float(args.highs_time_limit)
        t = now()
        x, value, _, status, hit, _, msg = solve_lp_highs(inst.ep.G, inst.ep.g, np.ones(R), False, options)
        hs = now() - t
        ipm = dict(options, solver="ipm")
        t = now()
        xi, value_ipm, _, status_ipm, _, _, msg_ipm = solve_lp_highs(inst.ep.G, inst.ep.g, np.ones(R), False, ipm)
        hs_ipm = now() - t
        row = {
            "num_points": num_points,
            "measurements": inst.m,
            "rows": R,
            "pdhg_s": pd_s,
            "highs_ipm_s": hs_ipm,
            "highs_ipm_message": msg_ipm,
            "pdhg_compile_s_est": first - pd_s,
            "pdhg_iterations": int(sol.iterations),
            "pdhg_message": sol.message,
            "highs_s": hs,
            "highs_status": str(status),
            "highs_message": msg,
        }
        if x is None and xi is not None:
            x, value = xi, value_ipm  # simplex hit its time limit: compare with the IPM solution
        if x is not None:
            ref = inst.removed_from_x(x)
            row["agreement"] = agreement(removed_from_solution(inst, sol), ref)
            row["rel_objective_diff"] = abs(sol.value - value) / (1 + abs(value))
        row["speedup_vs_highs"] = hs / pd_s
        row["speedup_vs_best_highs"] = min(hs if status == 0 else np.inf, hs_ipm if status_ipm == 0 else np.inf) / pd_s
        log(f"    {row}")
        rows.append(row)
    return rows


def profile_pdhg(instances, args):
    """Where one Algorithm-2 PDHG solve spends its time (single problem, warm)."""
    be = PDHGBackend()
    k = min(len(instances), 20)
    subset = instances[:k]
    for inst in subset[:1]:
        be.solve(inst.problem, "l1")
    m, n, r = subset[0].m, subset[0].problem.n, 4
    act, w, x0, y0 = jnp.ones(m, bool), jnp.ones(m), jnp.zeros(n), jnp.zeros((m, r))
    for max_it in (be.max_iterations, 0):  # compile both calls below once, outside the timing
        jax.block_until_ready(pdhg_core(subset[0].problem, act, w, x0, y0, be.screen_tol, max_it, program="l1"))
    ones = np.ones(m, bool)
    jax.block_until_ready(
        l1_vertex_finish(subset[0].problem, ones, np.ones(m), x0, be.max_pivots, PDHG().finish_rounds)
    )
    t_core, its, t_fixed, t_finish, t_total, t_dense, t_duplicates, t_finish, t_slacks = ([] for _ in range(9))
    t_compiled = []
    for inst in subset:
        p = inst.problem
        t = now()
        out = jax.device_get(pdhg_core(p, act, w, x0, y0, be.screen_tol, be.max_iterations, program="l1"))
        t_core.append(now() - t)
        its.append(int(out.iterations))
        t = now()
        jax.block_until_ready(pdhg_core(p, act, w, x0, y0, be.screen_tol, 0, program="l1"))
        t_fixed.append(now() - t)  # setup + one outer round (64 iterations: the loop body runs once)
        ok = np.ones(m, bool)
        t = now()
        be._finish(p, "l1", ok, np.ones(m), out)
        t_finish.append(now() - t)
        t = now()
        jax.device_get(l1_vertex_finish(p, ok, np.ones(m), out.x, be.max_pivots, PDHG().finish_rounds))
        t_compiled.append(now() - t)
        t = now()
        G, g = host_finish.dense_rows(p)
        t_dense.append(now() - t)
        t = now()
        _has_duplicate_rows(np.column_stack([G, g]))
        t_duplicates.append(now() - t)
        t = now()
        pol = finish_l1(G, g, np.ones(G.shape[0]), np.asarray(out.x), be.max_pivots)
        t_finish.append(now() - t)
        t = now()
        host_finish.slacks(p, ok, pol.x)
        t_slacks.append(now() - t)
        t = now()
        be.solve(p, "l1")
        t_total.append(now() - t)
    ms = lambda v: 1e3 * float(np.mean(v))  # noqa: E731
    per_iter = (np.sum(t_core) - np.sum(t_fixed)) / max(1, np.sum(its) - 64 * len(its))
    return {
        "instances": k,
        "solve_total_ms": ms(t_total),
        "pdhg_core_ms (screen tol 1e-3)": ms(t_core),
        "pdhg_core_mean_iterations": float(np.mean(its)),
        "pdhg_core_setup_plus_64_iterations_ms": ms(t_fixed),
        "pdhg_us_per_iteration_marginal": 1e6 * per_iter,
        "finish_ms (_finish: the compiled vertex finish, or the host one where it gives up)": ms(t_finish),
        "finish_compiled_ms (l1_vertex_finish alone, unpadded)": ms(t_compiled),
        "host finish, for comparison: finish_dense_rows_ms": ms(t_dense),
        "finish_duplicate_row_check_ms (inside finish_l1)": ms(t_duplicates),
        "host finish: finish_l1_ms (incl. the duplicate check)": ms(t_finish),
        "finish_slacks_ms": ms(t_slacks),
        "python_overhead_ms (total - core - finish)": ms(t_total) - ms(t_core) - ms(t_finish),
    }


def bench_dinosaur(args):
    from dualoutlier_jax.io import load_dinosaur
    from dualoutlier_jax.problems.known_rotation import known_rotation_problem

    data = load_dinosaur(DINO / "viff.xy", DINO / "dino_Ps.mat")
    problem = known_rotation_problem(data.cameras, data.cam_idx, data.point_idx, data.uv, DELTA_PX)
    ep = explicit_program(problem)
    delta = float(problem.delta)
    m = problem.num_measurements

    def removed(x):
        slack = np.maximum(0.0, ep.G @ np.asarray(x, float) - ep.g)
        per = np.zeros(m)
        np.maximum.at(per, ep.row_owner, slack)
        return per > SLACK_TOL * delta, per

    log("  dinosaur: HiGHS IPM (ExactBackend(lp_options=(('solver', 'ipm'),)))")
    t = now()
    ex = ExactBackend(lp_options=(("solver", "ipm"),)).solve(problem, "l1")
    highs_s = now() - t
    ref, _ = removed(ex.x)
    log(f"    HiGHS {highs_s:.1f} s, value {ex.value:.6g}, removed {int(ref.sum())}")
    calib = 2560
    be = PDHGBackend(max_iterations=calib)
    t = now()
    be.solve(problem, "l1")
    first = now() - t
    t = now()
    be.solve(problem, "l1")
    calib_s = now() - t
    per_iter = calib_s / calib
    iters = int(min(args.dino_max_iterations, max(calib, args.dino_seconds / per_iter)))
    iters = 64 * (iters // 64)
    log(f"  dinosaur: PDHG {per_iter * 1e3:.3f} ms/iteration; running max_iterations = {iters}")
    be = PDHGBackend(max_iterations=iters)
    t = now()
    sol = be.solve(problem, "l1")
    pd_s = now() - t
    pd_removed, per = removed(sol.x)
    out = {
        "measurements": m,
        "rows": int(ep.G.shape[0]),
        "unknowns": int(problem.n),
        "highs_ipm_s": highs_s,
        "highs_value": float(ex.value),
        "highs_removed": int(ref.sum()),
        "pdhg_compile_plus_calibration_s": first,
        "pdhg_ms_per_iteration": per_iter * 1e3,
        "pdhg_max_iterations": iters,
        "pdhg_s": pd_s,
        "pdhg_status": to_json(sol.status),
        "pdhg_iterations": int(sol.iterations),
        "pdhg_message": sol.message,
        "pdhg_value": float(sol.value),
        "rel_objective_diff": abs(sol.value - ex.value) / (1 + abs(ex.value)),
        "pdhg_removed (slack > 1e-7 delta)": int(pd_removed.sum()),
        "agreement (slack > 1e-7 delta)": agreement(pd_removed, ref),
        "speed_ratio_highs_over_pdhg": highs_s / pd_s,
    }
    for tol in (1e-4, 1e-2):
        alt = per > tol * delta
        out[f"pdhg_removed (slack > {tol:g} delta)"] = int(alt.sum())
        out[f"agreement (slack > {tol:g} delta)"] = agreement(alt, ref)
    log(f"    {out}")
    return out


# ----------------------------------------------------------------------------------------------- report
def ratio_rows(alg2, alg1):
    out = {}
    by = {r["solver"]: r for r in alg2 + alg1 if "instances_per_s" in r}

    def ips(prefix):
        return next((r["instances_per_s"] for name, r in by.items() if name.startswith(prefix)), float("nan"))

    pd_single, pd_batch = ips("PDHG per problem"), ips("PDHG batched")
    best = max(pd_single, pd_batch)
    for name, r in by.items():
        if name.startswith("Algorithm 1"):
            continue
        out[name] = {
            "ours_best_over_peer": best / r["instances_per_s"],
            "ours_single_over_peer": pd_single / r["instances_per_s"],
            "ours_batched_over_peer": pd_batch / r["instances_per_s"],
        }
    a1 = ips("Algorithm 1, PDHG (")
    a1_loose = ips("Algorithm 1, PDHG screen_tol")
    for name, r in by.items():
        if name.startswith("Algorithm 1"):
            out[name] = {
                "ours_over_peer": a1 / r["instances_per_s"],
                "ours_loose_over_peer": a1_loose / r["instances_per_s"],
            }
    return out


def targets(alg2, alg1, ratios):
    by = {r["solver"]: r for r in alg2 + alg1 if "instances_per_s" in r}

    def find(prefix):
        return next((name for name in by if name.startswith(prefix)), None)

    checks = []
    for prefix, key, need in (
        ("cvxpy + HiGHS", "ours_best_over_peer", 20),
        ("HiGHS direct (ExactBackend", "ours_best_over_peer", 10),
        ("HiGHS direct (solve_lp_highs", "ours_best_over_peer", 10),
        ("Algorithm 1, cvxpy", "ours_over_peer", 10),
        ("Algorithm 1, cvxpy", "ours_loose_over_peer", 10),
        ("OR-Tools PDLP direct, eps 1e-08", "ours_best_over_peer", 10),
        ("MPAX", "ours_best_over_peer", 10),
    ):
        name = find(prefix)
        if name is None:
            continue
        got = ratios[name][key]
        label = f">= {need}x {name}" + (" [PDHG screen_tol variant]" if "loose" in key else "")
        checks.append(
            {"target": label, "measured": got, "met": bool(got >= need), "missing_factor": max(1.0, need / got)}
        )
    return checks


def markdown(result) -> str:
    lines = [
        "# bench_lp results",
        "",
        f"Command: `{result['command']}`",
        "",
        f"Machine: {result['machine'].get('cpu', '')}, {result['machine']['cpu_count']} cores; "
        f"load at start: `{result['machine'].get('uptime_start', '')}`; "
        f"at end: `{result['machine'].get('uptime_end', '')}`",
        "",
        f"Wall time of the run: {result['wall_s']:.0f} s",
        "",
    ]

    table = markdown_table

    cols = [
        "solver",
        "instances",
        "instances_per_s",
        "ms_per_instance",
        "median_ms",
        "agreement_mean",
        "agreement_min",
        "identical_sets",
        "max_rel_objective_diff",
        "mean_iterations",
        "note",
    ]
    if result.get("alg2"):
        lines += ["## Algorithm 2 (L1 LP)", ""] + table(result["alg2"], cols) + [""]
        extra = [
            r
            for r in result["alg2"]
            if "compile_s" in r or "compile_plus_first_run_s" in r or "agreement_by_s_columns" in r
        ]
        lines += table(
            extra,
            [
                "solver",
                "compile_s",
                "compile_plus_first_run_s",
                "compile_s_est",
                "stack_problems_s",
                "agreement_by_s_columns",
                "exact_finish_ok",
                "optimal",
            ],
        ) + [""]
    if result.get("alg1"):
        lines += ["## Algorithm 1 (all iterations)", ""]
        lines += table(
            result["alg1"],
            [
                "solver",
                "instances",
                "instances_per_s",
                "ms_per_instance",
                "mean_LPs",
                "ms_per_LP",
                "mean_removed",
                "certified",
                "agreement_mean",
                "agreement_min",
                "same_LP_count_as_exact",
                "compile_plus_first_run_s",
            ],
        )
        lines += [""]
    if result.get("ratios"):
        lines += ["## Throughput ratios (ours / peer)", ""]
        rr = [{"peer": k, **v} for k, v in result["ratios"].items()]
        lines += table(
            rr,
            [
                "peer",
                "ours_best_over_peer",
                "ours_single_over_peer",
                "ours_batched_over_peer",
                "ours_over_peer",
                "ours_loose_over_peer",
            ],
        ) + [""]
        lines += table(result["targets"], ["target", "measured", "met", "missing_factor"]) + [""]
    if result.get("batch_scaling"):
        lines += ["## Scaling with batch size (ms per instance)", ""]
        lines += table(
            result["batch_scaling"],
            [
                "batch_size",
                "unique_instances",
                "solve_batch_ms_per_instance",
                "vmap_core_ms_per_instance",
                "vmap_core_max_iterations",
                "vmap_core_compile_s_est",
                "laxmap_core_ms_per_instance",
                "laxmap_core_compile_s_est",
                "skipped",
            ],
        ) + [""]
    if result.get("size_scaling"):
        lines += ["## Scaling with measurements per problem (single problem)", ""]
        lines += table(
            result["size_scaling"],
            [
                "num_points",
                "measurements",
                "rows",
                "pdhg_s",
                "pdhg_iterations",
                "pdhg_compile_s_est",
                "highs_s",
                "highs_ipm_s",
                "speedup_vs_highs",
                "speedup_vs_best_highs",
                "agreement",
                "rel_objective_diff",
                "highs_message",
            ],
        ) + [""]
    if result.get("profile"):
        lines += ["## Profile of one PDHG Algorithm-2 solve (warm, mean over instances)", ""]
        lines += [f"- {k}: {v:.4g}" if isinstance(v, float) else f"- {k}: {v}" for k, v in result["profile"].items()]
        lines += [""]
    if result.get("dinosaur"):
        lines += ["## Dinosaur known-rotation LP (Algorithm 2)", ""]
        lines += [f"- {k}: {v:.6g}" if isinstance(v, float) else f"- {k}: {v}" for k, v in result["dinosaur"].items()]
        lines += [""]
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reps", type=int, default=100, help="synthetic instances N (seeds 0..N-1)")
    parser.add_argument("--out", default="experiments/results/bench_lp")
    parser.add_argument("--slow-cap", type=int, default=10, help="instances for OR-Tools PDLP")
    parser.add_argument("--mpax-cap", type=int, default=5, help="instances for MPAX (0 skips it)")
    parser.add_argument("--cvxpy-cap", type=int, default=100, help="instances for cvxpy + HiGHS (Algorithm 2)")
    parser.add_argument("--alg1-cap", type=int, default=10, help="instances for Algorithm 1")
    parser.add_argument("--alg1-screen-tol", type=float, default=0.1, help="extra Algorithm-1 PDHG row")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 10, 100, 1000, 10000])
    parser.add_argument("--full-batch-max", type=int, default=100, help="largest B timed with full solve_batch")
    parser.add_argument("--batch-budget", type=float, default=150.0, help="seconds before skipping larger B")
    parser.add_argument(
        "--vmap-max", type=int, default=10**9, help="largest B for the vmapped core (larger B: lax.map only)"
    )
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 10000, 100000])
    parser.add_argument("--highs-time-limit", type=float, default=120.0)
    parser.add_argument("--dino-seconds", type=float, default=120.0, help="PDHG time budget on the dinosaur")
    parser.add_argument("--dino-max-iterations", type=int, default=400000)
    parser.add_argument("--no-dinosaur", action="store_true")
    parser.add_argument("--skip", nargs="*", default=[], choices=["alg2", "alg1", "batch", "size", "profile"])
    args = parser.parse_args(argv)
    start = now()
    result = {
        "command": "python experiments/bench_lp.py "
        + " ".join(argv if argv is not None else __import__("sys").argv[1:]),
        "machine": machine_notes(),
        "args": vars(args),
    }
    log(f"machine: {result['machine']}")
    t = now()
    n_inst = max(args.reps, min(1000, max(args.batch_sizes)) if "batch" not in args.skip else 0)
    instances = [Instance(seed) for seed in range(n_inst)]
    result["build_instances_s"] = now() - t
    reps = instances[: args.reps]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    def save():
        result["wall_s"] = now() - start
        result["machine"]["uptime_end"] = uptime()
        (out / "bench_lp.json").write_text(json.dumps(result, indent=2, default=str))
        (out / "bench_lp.md").write_text(markdown(result))

    result["alg2"] = bench_alg2(reps, args) if "alg2" not in args.skip else []
    save()
    result["alg1"] = bench_alg1(reps, args) if "alg1" not in args.skip else []
    result["ratios"] = ratio_rows(result["alg2"], result["alg1"])
    result["targets"] = targets(result["alg2"], result["alg1"], result["ratios"])
    save()
    if "profile" not in args.skip:
        result["profile"] = profile_pdhg(reps, args)
        save()
    if "batch" not in args.skip:
        log("batch scaling")
        result["batch_scaling"] = bench_batch_scaling(instances, args)
        save()
    if "size" not in args.skip:
        log("size scaling")
        result["size_scaling"] = bench_size_scaling(args)
        save()
    if not args.no_dinosaur and (DINO / "viff.xy").is_file():
        log("dinosaur")
        result["dinosaur"] = bench_dinosaur(args)
    save()
    log(f"done in {now() - start:.0f} s; wrote {out / 'bench_lp.json'} and {out / 'bench_lp.md'}")


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)  # a benchmark is an application: it runs in float64
    main()
