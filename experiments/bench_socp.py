"""Side-by-side SOCP benchmark on the paper's synthetic homography (Euclidean residual, ``norm="l2"``).

Run: ``python experiments/bench_socp.py --reps 100 --out experiments/results/bench_socp``.

Every solver gets the same problem (``homography_problem(src, dst, 5 px, norm="l2")``: Hartley-normalised,
chart h'_33 = 1, 660 measurements, one 3-dimensional cone each). Algorithm 2's SOCP is
``min 1^T s`` s.t. ``||A_i x + b_i|| <= delta (c_i^T x + d_i) + s_i``, ``s >= 0``; a measurement is removed
when its cone slack exceeds ``1e-6 delta`` (internal units), the default rule of
:func:`dualoutlier_jax.algorithms.l1`. The reference is cvxpy + Clarabel with tolerances 1e-9
(``ExactBackend``). Agreement is the fraction of measurements classified as the reference classifies
them (Algorithm 2: removed or not; Algorithm 1: the final inlier set). Solvers:

* cvxpy + Clarabel (``ExactBackend()``, gap / feasibility tolerances 1e-9), the reference;
* Clarabel called directly (``reference/clarabel_direct.py``: P, q, A, b, cones from ``explicit_program``,
  same tolerances), no cvxpy canonicalisation;
* cvxpy + SCS (first-order conic, ADMM) at ``--scs-eps`` (``eps_abs = eps_rel``, ``max_iters = 100000``);
* the library's host PDHG backend (``PDHGBackend``: for Algorithm 2, PDHG to ``socp_screen_tol`` then Newton on
  the KKT system on the host; the runs recorded in ``experiments/results/bench_socp`` had the compiled finish inside
  that backend, which now lives in the traced path only, ``experiments/bench_traced.py``; for Algorithm 1's
  feasibility SOCPs cut LPs and Newton, ``socp_cut_rounds``, from the previous program's ``x`` or, for the first,
  from a PDHG screen at ``feasibility_screen_tol``), per problem and batched
  (``solve_batch``, Algorithm 2 only: Algorithm 1's programs depend on the previous removals).

JAX compile time is excluded from throughput (one warm-up) and reported separately.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import numpy as np
from benchkit import agreement, log, machine_notes, markdown_table, now, summarise, uptime

from dualoutlier_jax.algorithms import iterated_dual_host
from dualoutlier_jax.problems.fractional import stack_problems
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.reference.clarabel_direct import ClarabelDirectBackend
from dualoutlier_jax.reference.exact import ExactBackend
from dualoutlier_jax.solvers.backend import PDHGBackend
from dualoutlier_jax.status import RESULTS, to_json
from dualoutlier_jax.synthetic import paper_homography_scene

DELTA_PX = 5.0
SLACK_TOL = 1e-6
TARGET_RATIO = 10.0
TARGET_AGREEMENT = 0.999


class Instance:
    """One synthetic homography with the Euclidean residual."""

    def __init__(self, seed: int):
        scene = paper_homography_scene(seed)
        self.seed = seed
        self.problem = homography_problem(scene.src, scene.dst, DELTA_PX, norm="l2")
        self.delta = float(self.problem.delta)
        self.m = self.problem.num_measurements


def scs_backend(eps: float) -> ExactBackend:
    return ExactBackend(
        socp_solver="SCS", socp_options=(("eps_abs", eps), ("eps_rel", eps), ("max_iters", 100000)), name="scs"
    )


def removed_of(inst: Instance, sol) -> np.ndarray:
    return np.asarray(sol.measurement_slack) > SLACK_TOL * inst.delta


def run_program(backend, instances, ref_removed, ref_values):
    times, agree, vals, statuses, iters = [], [], [], [], []
    for inst, ref in zip(instances, ref_removed):
        t = now()
        sol = backend.solve(inst.problem, "l1")
        times.append(now() - t)
        agree.append(agreement(removed_of(inst, sol), ref))
        vals.append(sol.value)
        statuses.append(bool(sol.status == RESULTS.optimal))
        iters.append(sol.iterations)
    return times, agree, vals, statuses, iters


def bench_alg2(instances, args):
    N = len(instances)
    rows = []
    log(f"Algorithm 2: cvxpy + Clarabel (reference) on {N} instances")
    exact = ExactBackend()
    exact.solve(instances[0].problem, "l1")  # cvxpy import and first-call overhead out of the timing
    times, ref_removed, ref_values = [], [], []
    for inst in instances:
        t = now()
        sol = exact.solve(inst.problem, "l1")
        times.append(now() - t)
        ref_removed.append(removed_of(inst, sol))
        ref_values.append(sol.value)
    rows.append(
        summarise(
            "cvxpy + Clarabel (ExactBackend, tol 1e-9)",
            times,
            [1.0] * N,
            extra={"mean_removed": float(np.mean([r.sum() for r in ref_removed]))},
            note="reference removed set",
        )
    )

    log("Algorithm 2: Clarabel direct")
    direct = ClarabelDirectBackend()
    direct.solve(instances[0].problem, "l1")
    times, agree, vals, ok, iters = run_program(direct, instances, ref_removed, ref_values)
    rows.append(
        summarise(
            "Clarabel direct (clarabel_direct.py, tol 1e-9)",
            times,
            agree,
            vals,
            ref_values,
            extra={"optimal": int(sum(ok)), "mean_iterations": float(np.mean(iters))},
        )
    )

    n_scs = min(N, args.scs_cap)
    for eps in args.scs_eps:
        log(f"Algorithm 2: cvxpy + SCS eps {eps:g} on {n_scs} instances")
        scs = scs_backend(eps)
        scs.solve(instances[0].problem, "l1")
        times, agree, vals, ok, iters = run_program(scs, instances[:n_scs], ref_removed, ref_values)
        rows.append(
            summarise(
                f"cvxpy + SCS eps {eps:g}",
                times,
                agree,
                vals,
                ref_values[:n_scs],
                extra={"optimal": int(sum(ok)), "mean_iterations": float(np.mean(iters))},
                note=f"first {n_scs} instances" if n_scs < N else "",
            )
        )

    log("Algorithm 2: PDHG per problem")
    pd = PDHGBackend()
    t = now()
    pd.solve(instances[0].problem, "l1")
    compile_single = now() - t
    times, agree, vals, ok, iters = run_program(pd, instances, ref_removed, ref_values)
    rows.append(
        summarise(
            "PDHG per problem (PDHGBackend.solve)",
            times,
            agree,
            vals,
            ref_values,
            extra={
                "compile_plus_first_run_s": compile_single,
                "optimal": int(sum(ok)),
                "mean_iterations": float(np.mean(iters)),
            },
        )
    )

    log(f"Algorithm 2: PDHG batched (solve_batch, B = {N})")
    t = now()
    batch = stack_problems([inst.problem for inst in instances])
    stack_s = now() - t
    t = now()
    pd.solve_batch(batch, "l1")
    warm = now() - t
    t = now()
    sols = pd.solve_batch(batch, "l1")
    batch_s = now() - t
    agree = [agreement(removed_of(inst, s), ref) for inst, s, ref in zip(instances, sols, ref_removed)]
    rows.append(
        summarise(
            "PDHG batched (PDHGBackend.solve_batch)",
            [batch_s],
            agree,
            [s.value for s in sols],
            ref_values,
            n_total=N,
            extra={
                "compile_plus_first_run_s": warm,
                "stack_problems_s": stack_s,
                "optimal": sum(bool(s.status == RESULTS.optimal) for s in sols),
                "mean_iterations": float(np.mean([s.iterations for s in sols])),
            },
        )
    )
    return rows


def bench_alg1(instances, args):
    n1 = min(len(instances), args.alg1_cap)
    n_scs = min(n1, args.alg1_scs_cap)
    subset = instances[:n1]
    log(f"Algorithm 1 on {n1} instances (SCS on {n_scs})")
    pd = PDHGBackend()
    t = now()
    iterated_dual_host(subset[0].problem, pd)
    warm = now() - t
    backends = [
        ("cvxpy + Clarabel (ExactBackend, tol 1e-9)", ExactBackend(), n1),
        ("Clarabel direct (clarabel_direct.py, tol 1e-9)", ClarabelDirectBackend(), n1),
        ("PDHG (PDHGBackend)", pd, n1),
    ] + [(f"cvxpy + SCS eps {eps:g}", scs_backend(eps), n_scs) for eps in args.alg1_scs_eps]
    results = {}
    for label, backend, count in backends:
        log(f"  Algorithm 1: {label} on {count}")
        if backend is not pd:  # first-call overhead (imports, canonicalisation caches) out of the timing
            iterated_dual_host(subset[0].problem, backend)
        out = []
        for inst in subset[:count]:
            t = now()
            res = iterated_dual_host(inst.problem, backend)
            out.append((now() - t, res))
        results[label] = out
    reference = results[backends[0][0]]
    n_bound = subset[0].problem.n + 1
    rows = []
    for label, backend, count in backends:
        out = results[label]
        times = [t for t, _ in out]
        agree = [agreement(r.inliers, e.inliers) for (_, r), (_, e) in zip(out, reference)]
        programs = [r.n_solves for _, r in out]
        extra = {
            "mean_programs": float(np.mean(programs)),
            "ms_per_program": 1e3 * float(np.sum(times)) / max(1, sum(programs)),
            "mean_removed": float(np.mean([r.n_removed for _, r in out])),
            "certified": int(sum(r.certified for _, r in out)),
            "statuses": sorted({to_json(r.status) for _, r in out}),
            "max_removed_per_step": int(max((len(s) for _, r in out for s in r.removed_per_iteration), default=0)),
            "steps_above_n_plus_1": int(sum(len(s) > n_bound for _, r in out for s in r.removed_per_iteration)),
            "same_program_count_as_reference": int(
                sum(r.n_solves == e.n_solves for (_, r), (_, e) in zip(out, reference))
            ),
        }
        reference_ok = [e.certified for _, e in reference]
        kept = [a for a, ok in zip(agree, reference_ok) if ok]
        extra["agreement_mean_where_reference_certified"] = float(np.mean(kept)) if kept else None
        extra["per_instance"] = [
            {
                "seed": inst.seed,
                "status": to_json(r.status),
                "programs": r.n_solves,
                "removed": r.n_removed,
                "agreement": a,
                "reference_certified": ok,
            }
            for inst, (_, r), a, ok in zip(subset, out, agree, reference_ok)
        ]
        if backend is pd:
            extra["compile_plus_first_run_s"] = warm
        note = "reference inlier sets" if label == backends[0][0] else ""
        if count < len(instances):
            note = (note + "; " if note else "") + f"first {count} instances"
        rows.append(summarise(label, times, agree, extra=extra, note=note))
    return rows


def ratios_and_targets(alg2, alg1):
    ratios, checks = {}, []
    ref2 = next(r for r in alg2 if r["solver"].startswith("cvxpy + Clarabel"))
    single = next(r for r in alg2 if r["solver"].startswith("PDHG per problem"))
    batched = next(r for r in alg2 if r["solver"].startswith("PDHG batched"))
    best = max((single, batched), key=lambda r: r["instances_per_s"])
    for r in alg2:
        if r["solver"].startswith("PDHG"):
            continue
        ratios["Algorithm 2 vs " + r["solver"]] = {
            "pdhg_single_over_peer": single["instances_per_s"] / r["instances_per_s"],
            "pdhg_batched_over_peer": batched["instances_per_s"] / r["instances_per_s"],
            "pdhg_best_over_peer": best["instances_per_s"] / r["instances_per_s"],
        }
    got = best["instances_per_s"] / ref2["instances_per_s"]
    checks.append(
        {
            "target": f">= {TARGET_RATIO:g}x cvxpy + Clarabel, Algorithm 2, agreement >= {TARGET_AGREEMENT}",
            "measured_ratio": got,
            "measured_agreement": best["agreement_mean"],
            "met": bool(got >= TARGET_RATIO and best["agreement_mean"] >= TARGET_AGREEMENT),
            "missing_factor": max(1.0, TARGET_RATIO / got),
        }
    )
    if alg1:
        ref1 = alg1[0]
        pd1 = next(r for r in alg1 if r["solver"].startswith("PDHG"))
        for r in alg1:
            if r is pd1:
                continue
            ratios["Algorithm 1 vs " + r["solver"]] = {
                "pdhg_over_peer": (pd1["instances_per_s"] / r["instances_per_s"]),
                "instances_compared": min(pd1["instances"], r["instances"]),
            }
        got = pd1["instances_per_s"] / ref1["instances_per_s"]
        agree1 = pd1.get("agreement_mean_where_reference_certified", pd1["agreement_mean"])
        checks.append(
            {
                "target": f">= {TARGET_RATIO:g}x cvxpy + Clarabel, Algorithm 1, agreement >= {TARGET_AGREEMENT} "
                "(instances where the reference is certified)",
                "measured_ratio": got,
                "measured_agreement": agree1,
                "met": bool(got >= TARGET_RATIO and agree1 >= TARGET_AGREEMENT),
                "missing_factor": max(1.0, TARGET_RATIO / got),
            }
        )
    return ratios, checks


def markdown(result) -> str:
    m = result["machine"]
    lines = [
        "# bench_socp results",
        "",
        f"Command: `{result['command']}`",
        "",
        f"Machine: {m.get('cpu', '')}, {m['cpu_count']} cores, JAX {m['jax']} ({', '.join(m['devices'])}); "
        f"clarabel {m.get('clarabel', '?')}, cvxpy {m.get('cvxpy', '?')}, scs {m.get('scs', '?')}. "
        f"Load at start: `{m['uptime_start']}`; at end: `{m.get('uptime_end', '')}`",
        "",
        f"Wall time of the run: {result.get('wall_s', 0):.0f} s",
        "",
    ]
    if result.get("alg2"):
        lines += ["## Algorithm 2 (L1 SOCP, one program per instance)", ""]
        lines += markdown_table(
            result["alg2"],
            [
                "solver",
                "instances",
                "instances_per_s",
                "ms_per_instance",
                "median_ms",
                "agreement_mean",
                "agreement_min",
                "identical_sets",
                "max_rel_objective_diff",
                "optimal",
                "mean_iterations",
                "compile_plus_first_run_s",
                "note",
            ],
        ) + [""]
    if result.get("alg1"):
        lines += ["## Algorithm 1 (all iterations)", ""]
        lines += markdown_table(
            result["alg1"],
            [
                "solver",
                "instances",
                "instances_per_s",
                "ms_per_instance",
                "mean_programs",
                "ms_per_program",
                "mean_removed",
                "certified",
                "agreement_mean",
                "agreement_min",
                "agreement_mean_where_reference_certified",
                "identical_sets",
                "same_program_count_as_reference",
                "max_removed_per_step",
                "steps_above_n_plus_1",
                "note",
            ],
        ) + [""]
    if result.get("ratios"):
        lines += ["## Throughput ratios (PDHG / peer, same run)", ""]
        rr = [{"comparison": k, **v} for k, v in result["ratios"].items()]
        lines += markdown_table(
            rr,
            [
                "comparison",
                "pdhg_single_over_peer",
                "pdhg_batched_over_peer",
                "pdhg_best_over_peer",
                "pdhg_over_peer",
                "instances_compared",
            ],
        ) + [""]
        lines += ["## Targets", ""]
        lines += markdown_table(
            result["targets"], ["target", "measured_ratio", "measured_agreement", "met", "missing_factor"]
        ) + [""]
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reps", type=int, default=100, help="synthetic instances (seeds 0..reps-1)")
    parser.add_argument("--out", default="experiments/results/bench_socp")
    parser.add_argument("--scs-eps", type=float, nargs="+", default=[1e-6, 1e-8], help="SCS eps_abs = eps_rel")
    parser.add_argument("--scs-cap", type=int, default=100, help="instances for SCS (Algorithm 2)")
    parser.add_argument("--alg1-cap", type=int, default=100, help="instances for Algorithm 1")
    parser.add_argument("--alg1-scs-cap", type=int, default=20, help="instances for SCS in Algorithm 1")
    parser.add_argument("--alg1-scs-eps", type=float, nargs="*", default=[1e-8])
    parser.add_argument("--skip", nargs="*", default=[], choices=["alg2", "alg1"])
    args = parser.parse_args(argv)
    start = now()
    result = {
        "command": "python experiments/bench_socp.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": machine_notes(("clarabel", "cvxpy", "scs")),
        "args": vars(args),
        "protocol": {
            "delta_px": DELTA_PX,
            "removal_rule": f"cone slack > {SLACK_TOL:g} delta (internal units)",
            "reference": "cvxpy + Clarabel, tol_gap_abs = tol_gap_rel = tol_feas = 1e-9",
            "scs": "cvxpy + SCS, eps_abs = eps_rel = eps, max_iters = 100000 (ExactBackend falls back to SCS "
            "defaults when it does not stop optimal)",
        },
    }
    log(f"machine: {result['machine']}")
    instances = [Instance(seed) for seed in range(args.reps)]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    def save():
        result["wall_s"] = now() - start
        result["machine"]["uptime_end"] = uptime()
        (out / "bench_socp.json").write_text(json.dumps(result, indent=2, default=str))
        (out / "bench_socp.md").write_text(markdown(result))

    result["alg2"] = bench_alg2(instances, args) if "alg2" not in args.skip else []
    save()
    result["alg1"] = bench_alg1(instances, args) if "alg1" not in args.skip else []
    if result["alg2"]:
        result["ratios"], result["targets"] = ratios_and_targets(result["alg2"], result["alg1"])
    save()
    log(f"done in {now() - start:.0f} s; wrote {out}")


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)  # a benchmark is an application: it runs in float64
    main()
