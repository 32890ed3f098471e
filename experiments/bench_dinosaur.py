"""The dinosaur's known-rotation LPs (issues 3 and 5): Algorithms 1 and 2 on the sparse interior-point backend
(``backend="ipm"``) against HiGHS called directly on the same LPs, in one run, on this CPU.

Run: ``python experiments/bench_dinosaur.py --out experiments/results/bench_dinosaur``.

* Algorithm 2: ``l1_host(problem, "ipm")`` end to end (the L1 LP, the removal rule, the inlier check), then the same
  L1 LP by HiGHS interior point (``ExactBackend(lp_options=(("solver", "ipm"),))``, highspy, no cvxpy) and,
  unless ``--no-simplex``, by HiGHS dual simplex (capped at ``--highs-time-limit``). Reported: time, value,
  removed count, agreement of the removed sets (fraction of observations classified alike).
* Algorithm 1: ``iterated_dual_host(problem, "ipm")`` end to end (every LP, the certificates, the inlier check); then
  every feasibility LP of that run (the same active sets) by HiGHS interior point, timed and compared by value.
  HiGHS's own Algorithm 1 would follow its own (vertex) duals, so only the per-LP times compare; the exact
  run of ``experiments/results/table2`` (dual simplex, 643.7 s) is cited apart, not re-run.
* PDHG: the L1 LP by ``PDHGBackend`` with ``--pdhg-iterations`` (no exact finish at n = 15,054), for its status
  and its gap to the optimum at that budget (JAX compilation excluded by a warm-up of 64 iterations).

The ratios are HiGHS time / ipm time on the same machine in the same run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

from benchkit import machine_notes, markdown_table, pdlp_l1, uptime  # noqa: E402

from dualoutlier_jax.algorithms import iterated_dual_host, l1_host  # noqa: E402
from dualoutlier_jax.io import load_dinosaur  # noqa: E402
from dualoutlier_jax.problems.known_rotation import known_rotation_problem  # noqa: E402
from dualoutlier_jax.solvers.ipm import IPMBackend  # noqa: E402
from dualoutlier_jax.status import to_json  # noqa: E402

SLACK_TOL = 1e-6  # Algorithm 2's removal rule: a slack above 1e-6 delta (internal units)


def removed_by(problem, solution) -> np.ndarray:
    return np.asarray(problem.mask, bool) & (solution.measurement_slack > SLACK_TOL * float(problem.delta))


def timed(fn):
    start = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - start


def pdlp_row(problem, reference, seconds: float) -> dict:
    """OR-Tools PDLP (the strongest CPU PDHG; 2 threads, eps 1e-6) on the L1 LP, with a time limit; its removed
    set by :func:`removed_by`'s rule."""
    from dualoutlier_jax.problems.rows import explicit_program

    ep = explicit_program(problem)
    (x, _, iterations, reason), elapsed = timed(lambda: pdlp_l1(ep.G, ep.g, 1e-6, time_limit=seconds, threads=2))
    slack = np.maximum(0.0, ep.G @ x - ep.g)
    removed = np.zeros(problem.num_measurements, bool)
    removed[ep.row_owner[slack > SLACK_TOL * float(problem.delta)]] = True  # removed_by's rule (largest row slack)
    return {
        "seconds": elapsed,
        "termination": reason,
        "iterations": iterations,
        "value_at_x": float(slack.sum()),
        "relative_excess_over_optimum": float((slack.sum() - reference.value) / (1 + abs(reference.value))),
        "removed": int(removed.sum()),
        "agreement": float(np.mean(removed == removed_by(problem, reference))),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default=str(ROOT.parent / "shared/data/oxford_dinosaur"))
    parser.add_argument("--delta", type=float, default=5.0)
    parser.add_argument("--out", default="experiments/results/bench_dinosaur")
    parser.add_argument("--highs-time-limit", type=float, default=300.0, help="seconds per HiGHS simplex solve")
    parser.add_argument("--no-simplex", action="store_true", help="skip HiGHS dual simplex on the L1 LP")
    parser.add_argument("--skip-alg1", action="store_true")
    parser.add_argument("--pdhg-iterations", type=int, default=5000, help="0 skips PDHG")
    parser.add_argument(
        "--pdlp-seconds", type=float, default=0.0, help="OR-Tools PDLP on the L1 LP with this time limit (0 skips)"
    )
    args = parser.parse_args(argv)
    from dualoutlier_jax.reference import ExactBackend

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data_dir = Path(args.data)
    data = load_dinosaur(data_dir / "viff.xy", data_dir / "dino_Ps.mat")
    problem = known_rotation_problem(data.cameras, data.cam_idx, data.point_idx, data.uv, args.delta)
    report = {"machine": machine_notes(("jax", "numpy", "scipy", "highspy")), "load_start": uptime()}
    report["problem"] = {"observations": int(problem.num_measurements), "unknowns": int(problem.n)}
    print(f"dinosaur: {problem.num_measurements} observations, {problem.n} unknowns; {uptime()}", flush=True)

    highs_ipm = ExactBackend(lp_options=(("solver", "ipm"),))
    # Algorithm 2.
    alg2, alg2_seconds = timed(lambda: l1_host(problem, "ipm"))
    ours_lp, ours_lp_seconds = timed(lambda: IPMBackend().solve(problem, "l1"))
    ref_ipm, ref_ipm_seconds = timed(lambda: highs_ipm.solve(problem, "l1"))
    ours_removed = removed_by(problem, ours_lp)
    alg2_rows = [
        {
            "solver": "ipm (this library), Algorithm 2 end to end",
            "seconds": alg2_seconds,
            "status": to_json(alg2.status),
            "removed": alg2.n_removed,
            "value": float(ours_lp.value),
        },
        {
            "solver": "ipm, the L1 LP alone",
            "seconds": ours_lp_seconds,
            "status": to_json(ours_lp.status),
            "iterations": int(ours_lp.iterations),
            "removed": int(ours_removed.sum()),
            "value": float(ours_lp.value),
        },
        {
            "solver": "HiGHS interior point (highspy)",
            "seconds": ref_ipm_seconds,
            "status": to_json(ref_ipm.status),
            "iterations": int(ref_ipm.iterations),
            "removed": int(removed_by(problem, ref_ipm).sum()),
            "value": float(ref_ipm.value),
            "agreement": float(np.mean(removed_by(problem, ref_ipm) == ours_removed)),
        },
    ]
    if not args.no_simplex:
        simplex = ExactBackend(lp_options=(*ExactBackend().lp_options, ("time_limit", float(args.highs_time_limit))))
        ref_simplex, ref_simplex_seconds = timed(lambda: simplex.solve(problem, "l1"))
        alg2_rows.append(
            {
                "solver": f"HiGHS dual simplex (highspy, {args.highs_time_limit:g} s limit)",
                "seconds": ref_simplex_seconds,
                "status": to_json(ref_simplex.status),
                "iterations": int(ref_simplex.iterations),
                "removed": int(removed_by(problem, ref_simplex).sum()),
                "value": float(ref_simplex.value),
                "agreement": float(np.mean(removed_by(problem, ref_simplex) == ours_removed)),
                "message": ref_simplex.message[:200],
            }
        )
    for row in alg2_rows:
        row["speedup_of_ipm"] = row["seconds"] / alg2_seconds
        print(f"Algorithm 2: {row}", flush=True)
    report["algorithm2"] = alg2_rows

    if not args.skip_alg1:
        alg1, alg1_seconds = timed(lambda: iterated_dual_host(problem, "ipm"))
        print(
            f"Algorithm 1 (ipm): {to_json(alg1.status)}, removed {alg1.n_removed} in {alg1.n_solves} LPs "
            f"(+{alg1.certification_solves} certification LPs), {alg1_seconds:.1f} s",
            flush=True,
        )
        mask = np.asarray(problem.mask, bool)
        active = mask.copy()
        steps = []
        for k, removed in enumerate([*alg1.removed_per_iteration, None]):
            subset = active.copy()
            ours, ours_seconds = timed(lambda a=subset: IPMBackend().solve(problem, "feasibility", active=a))
            ref, ref_seconds = timed(lambda a=subset: highs_ipm.solve(problem, "feasibility", active=a))
            steps.append(
                {
                    "step": k + 1,
                    "active": int(active.sum()),
                    "removed": 0 if removed is None else len(removed),
                    "ipm_seconds": ours_seconds,
                    "ipm_iterations": int(ours.iterations),
                    "ipm_value": float(ours.value),
                    "highs_ipm_seconds": ref_seconds,
                    "highs_ipm_value": float(ref.value),
                    "highs_status": to_json(ref.status),
                }
            )
            print(f"  LP {k + 1}: {steps[-1]}", flush=True)
            if removed is not None:
                active[removed] = False
        report["algorithm1"] = {
            "status": to_json(alg1.status),
            "removed": alg1.n_removed,
            "programs": alg1.n_solves,
            "certification_programs": alg1.certification_solves,
            "seconds_end_to_end": alg1_seconds,
            "max_removed_per_step": max((len(r) for r in alg1.removed_per_iteration), default=0),
            "all_certificates_valid": all(c.valid for c in alg1.certificates),
            "max_inlier_residual_px": float(alg1.max_inlier_residual),
            "steps": steps,
            "ipm_lp_seconds_total": sum(s["ipm_seconds"] for s in steps),
            "highs_ipm_lp_seconds_total": sum(s["highs_ipm_seconds"] for s in steps),
            "max_relative_value_difference": max(
                abs(s["ipm_value"] - s["highs_ipm_value"]) / (1 + abs(s["highs_ipm_value"])) for s in steps
            ),
        }

    if args.pdhg_iterations:
        from dualoutlier_jax.solvers.backend import PDHGBackend

        PDHGBackend(max_iterations=64).solve(problem, "l1")
        pdhg, pdhg_seconds = timed(lambda: PDHGBackend(max_iterations=args.pdhg_iterations).solve(problem, "l1"))
        report["pdhg"] = {
            "iterations": int(pdhg.iterations),
            "seconds": pdhg_seconds,
            "status": to_json(pdhg.status),
            "value": float(pdhg.value),
            "relative_excess_over_optimum": float((pdhg.value - ref_ipm.value) / (1 + abs(ref_ipm.value))),
            "removed": int(removed_by(problem, pdhg).sum()),
            "agreement": float(np.mean(removed_by(problem, pdhg) == removed_by(problem, ref_ipm))),
        }
        print(f"PDHG: {report['pdhg']}", flush=True)
    if args.pdlp_seconds > 0:
        report["pdlp"] = pdlp_row(problem, ref_ipm, args.pdlp_seconds)
        print(f"OR-Tools PDLP: {report['pdlp']}", flush=True)
    report["load_end"] = uptime()
    (out / "bench_dinosaur.json").write_text(json.dumps(report, indent=1) + "\n")
    lines = ["# Dinosaur known-rotation LPs: ipm vs HiGHS direct (one run)", ""]
    lines += markdown_table(
        alg2_rows,
        ["solver", "seconds", "status", "iterations", "removed", "value", "agreement", "speedup_of_ipm"],
    )
    if "algorithm1" in report:
        a1 = report["algorithm1"]
        lines += [
            "",
            f"Algorithm 1 (ipm): {a1['status']}, removed {a1['removed']} in {a1['programs']} LPs "
            f"(+{a1['certification_programs']} certification LPs), {a1['seconds_end_to_end']:.1f} s end to end; "
            f"its LPs alone {a1['ipm_lp_seconds_total']:.1f} s, the same LPs by HiGHS IPM "
            f"{a1['highs_ipm_lp_seconds_total']:.1f} s "
            f"({a1['highs_ipm_lp_seconds_total'] / a1['ipm_lp_seconds_total']:.1f}x), largest value difference "
            f"{a1['max_relative_value_difference']:.1e}.",
            "",
        ]
        lines += markdown_table(
            a1["steps"],
            list(a1["steps"][0]),
        )
    if "pdhg" in report:
        lines += ["", f"PDHG on the L1 LP: {report['pdhg']}"]
    if "pdlp" in report:
        lines += ["", f"OR-Tools PDLP on the L1 LP: {report['pdlp']}"]
    (out / "bench_dinosaur.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out}", flush=True)
    return 0


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)  # a benchmark is an application: it runs in float64
    raise SystemExit(main())
