"""The traced algorithms on a batch of paper homographies, side by side with the exact peers (issue 19's benchmark).

    python experiments/bench_traced.py --reps 100 --alg1-reps 20 --out experiments/results/bench_traced

Instances: ``paper_homography_scene(seed)`` for ``seed < reps`` (600 points, 10% outliers, 2 px noise; 660
measurements), delta 5 px. For each norm (LP ``linf``, SOCP ``l2``) and algorithm:

* ours: ``jax.jit(jax.vmap(f))`` on the stacked batch (``f = dualoutlier_jax.l1`` / ``iterated_dual``), and
  ``jax.jit(f)`` on the batch, which solves it member by member with ``lax.map`` (the CPU default); compile time
  is measured apart (the first call), the timed call is the second. Every result is re-checked by
  ``dualoutlier_jax.certify`` (not timed) and compared with the exact reference's kept set.
* peers, one problem at a time on the same problems: cvxpy + HiGHS (LP) / cvxpy + Clarabel (SOCP) through the
  library's host loops (``l1_host`` / ``iterated_dual_host`` with ``ExactBackend(lp_interface="cvxpy")``), and HiGHS
  called directly (``ExactBackend()``, highspy on the explicit rows; LP) / Clarabel called directly (SOCP).

Ratios are per instance (peer ms / ours ms), ours being the faster of the two batched forms. With ``--rounds R``
both sides are timed R times, alternately, and the figures are medians over the rounds (the ratios of each round
are listed): the machine's speed drifts by up to 1.5x within minutes, and one round puts a minute between the
two sides of a ratio. Results go to
``bench_traced.json`` and ``bench_traced.md`` in ``--out``. ``experiments/bench_gpu.py`` runs the same path on an
accelerator.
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

from benchkit import log, machine_notes, markdown_table, now, uptime  # noqa: E402

import dualoutlier_jax as dj  # noqa: E402
from dualoutlier_jax.status import count as count_statuses  # noqa: E402
from dualoutlier_jax.synthetic import paper_homography_scene  # noqa: E402

DELTA_PX = 5.0
METHODS = {"alg2": ("l1", dj.l1, dj.l1_host), "alg1": ("iterated-dual", dj.iterated_dual, dj.iterated_dual_host)}


def problems(reps: int, norm: str) -> list:
    scenes = [paper_homography_scene(seed) for seed in range(reps)]
    return [dj.homography_problem(s.src, s.dst, DELTA_PX, norm) for s in scenes]


def timed(call):
    start = now()
    out = jax.block_until_ready(call())
    return out, now() - start


def ours(batch, f, count: int) -> list[dict]:
    """The two batched forms: compile (first call) and run (second call) times, statuses and host checks; each
    row keeps its compiled function (``fn``) for the later rounds."""
    rows = []
    for form, fn in (("jit(vmap(f))", jax.jit(jax.vmap(f))), ("jit(f) (lax.map)", jax.jit(f))):
        _, first = timed(lambda fn=fn: fn(batch))
        out, seconds = timed(lambda fn=fn: fn(batch))
        host = jax.device_get(out)
        checks = dj.certify(batch, out)
        rows.append(
            {
                "solver": f"ours: {form}",
                "form": form,
                "fn": fn,
                "compile_s": first - seconds,
                "total_s": seconds,
                "ms_per_instance": 1e3 * seconds / count,
                "statuses": count_statuses(host.status),
                "certified_on_host": int(sum(c.valid for c in checks)),
                "inliers": np.asarray(host.inliers),
                "programs": float(np.mean(host.n_programs)),
            }
        )
    return rows


def peer(name: str, instances, run) -> dict:
    run(instances[0])  # imports and first-call overheads out of the timing
    times, kept = [], []
    for problem in instances:
        result, seconds = timed(lambda problem=problem: run(problem))
        times.append(seconds)
        kept.append(np.asarray(result.inliers))
    return {"solver": name, "total_s": float(sum(times)), "ms_per_instance": 1e3 * float(np.mean(times)), "kept": kept}


def peers(norm: str, method: str, host, instances) -> tuple[list[dict], list]:
    from dualoutlier_jax.reference.exact import ExactBackend

    solver = "HiGHS" if norm == "linf" else "Clarabel"
    rows = [peer(f"cvxpy + {solver}", instances, lambda p: host(p, ExactBackend(lp_interface="cvxpy")))]
    if norm == "linf":
        rows.append(peer("HiGHS direct", instances, lambda p: host(p, ExactBackend())))
    else:
        from dualoutlier_jax.reference.clarabel_direct import ClarabelDirectBackend

        rows.append(peer("Clarabel direct", instances, lambda p: host(p, ClarabelDirectBackend())))
    return rows, rows[0]["kept"]


def section(norm: str, key: str, reps: int, rounds: int) -> dict:
    """Ours and the peers on the same instances; with ``rounds > 1`` both are timed again, alternately. Every time
    is the median over the rounds (each round's is kept); our faster form is the one with the smaller median, and
    each peer's ratio is the median of its per-round ratios to that form's time in the same round, so that a
    drift of the machine's speed between rounds does not decide the ratio."""
    method, f, host = METHODS[key]
    instances = problems(reps, norm)
    batch = dj.stack_problems(instances)
    log(f"{key} {norm}: ours on B = {reps}")
    mine = ours(batch, f, reps)
    log(f"{key} {norm}: peers on {reps} problems, one at a time")
    theirs, reference = peers(norm, method, host, instances)
    for row in mine:
        same = [np.array_equal(a, b) for a, b in zip(row.pop("inliers"), reference, strict=True)]
        row["identical_sets"] = int(sum(same))
    for row in theirs:
        row.pop("kept")
    per_round = [_round_times(mine, theirs)]
    for r in range(1, rounds):
        log(f"{key} {norm}: round {r + 1} of {rounds}")
        for row in mine:
            row["ms_per_instance"] = 1e3 * timed(lambda fn=row["fn"]: fn(batch))[1] / reps
        theirs = peers(norm, method, host, instances)[0]
        per_round.append(_round_times(mine, theirs))
    for row in mine:
        row.pop("fn")
        _medians(row, [times[row["form"]] for times in per_round], reps)
    for row in theirs:
        _medians(row, [times[row["solver"]] for times in per_round], reps)
    best = min(mine, key=lambda row: row["ms_per_instance"])  # the faster form by its median
    for row in theirs:
        ratios = [peer / ours for peer, ours in zip(row["ms_per_round"], best["ms_per_round"], strict=True)]
        row["ours_speedup"] = float(np.median(ratios))
        row["speedup_per_round"] = [round(ratio, 2) for ratio in ratios]
    return {"norm": norm, "method": key, "instances": reps, "ours": mine, "peers": theirs, "best": best["form"]}


def _medians(row: dict, per_round: list, reps: int) -> None:
    """``row``'s time per round, its median (ms per instance) and the median total (s)."""
    row["ms_per_round"] = per_round
    row["ms_per_instance"] = float(np.median(per_round))
    row["total_s"] = row["ms_per_instance"] * reps / 1e3


def _round_times(mine, theirs) -> dict:
    """One round's times, ms per instance, by our form and by peer."""
    return {row["form"]: row["ms_per_instance"] for row in mine} | {
        row["solver"]: row["ms_per_instance"] for row in theirs
    }


def markdown(result) -> str:
    lines = ["# bench_traced", "", f"Command: `{result['command']}`", "", f"Load: {result['uptime_start']} ->", ""]
    lines[-2] += f" {result['uptime_end']}"
    for sec in result["sections"]:
        lines += [f"## {sec['method']} {sec['norm']} ({sec['instances']} instances)", ""]
        cols = ["solver", "ms_per_instance", "compile_s", "statuses", "certified_on_host", "identical_sets"]
        lines += markdown_table(sec["ours"], cols) + [""]
        lines += markdown_table(sec["peers"], ["solver", "ms_per_instance", "ours_speedup", "speedup_per_round"]) + [""]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    parser.add_argument("--reps", type=int, default=100, help="instances for Algorithm 2")
    parser.add_argument("--alg1-reps", type=int, default=20, help="instances for Algorithm 1")
    parser.add_argument("--norms", nargs="+", default=["linf", "l2"], choices=["linf", "l2"])
    parser.add_argument("--methods", nargs="+", default=["alg2", "alg1"], choices=list(METHODS))
    parser.add_argument("--rounds", type=int, default=1, help="timings of both sides, alternately (medians)")
    parser.add_argument("--out", default=None, help="folder for bench_traced.json and bench_traced.md")
    args = parser.parse_args(argv)
    result = {"command": " ".join(["python", "experiments/bench_traced.py", *(argv or sys.argv[1:])])}
    result.update(machine_notes(("cvxpy", "highspy", "clarabel")))
    started = time.time()
    reps = {"alg2": args.reps, "alg1": args.alg1_reps}
    result["sections"] = [section(norm, key, reps[key], args.rounds) for norm in args.norms for key in args.methods]
    result["uptime_end"] = uptime()
    result["wall_s"] = time.time() - started
    text = markdown(result)
    print(text)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "bench_traced.json").write_text(json.dumps(result, indent=1, default=str))
        (out / "bench_traced.md").write_text(text)
    return 0


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)  # a benchmark is an application: it runs in float64
    sys.exit(main())
