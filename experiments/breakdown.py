"""Where each method breaks down: Algorithm 1, Algorithm 2, RANSAC alone and RANSAC + Algorithm 1 / 2.

Synthetic part: the paper's homography generator (``synthetic.paper_homography_scene``: 2 px noise in both
images of about 100 x 100 px, outliers uniform over the image) with ``--points`` correspondences of which a
share ``s`` in {0, 10, ..., 90}% are outliers (``num_points = (1 - s) N`` planted matches and
``outlier_fraction = s / (1 - s)``), ``--seeds`` scenes per share. For every method: recall of the true
inliers (kept true inliers / true inliers) and precision of the kept set (kept true inliers / kept), averaged
over the seeds, beside the reference "true inliers within delta at the true H / true inliers" (with noise in
both images about a quarter of the true inliers are beyond delta at the true H; a method can keep some of them
with another H, so this is a reference, not a bound).

Real part: the CMP homogr pairs (``--homogr DIR``), a match being correct when ``||x_A - H_gt x_B|| <=
--gt-threshold`` px, as in ``dualoutlier homogr``: per pair, kept correct and kept wrong matches for each
method, and the number of pairs on which RANSAC + Algorithm 2 keeps at least as many correct matches as RANSAC
alone with fewer wrong ones.

Methods (all at the same ``--delta`` and residual; the final sets of all but RANSAC alone are certified):
``alg1`` / ``alg2``: Algorithm 1 / 2 over every measurement; ``ransac``: the JAX RANSAC's consensus set at
``delta``; ``ransac+alg1`` / ``ransac+alg2``: ``ransac_pipeline.ransac_homography_pipeline`` (RANSAC at
``--ransac-factor`` x delta, then the algorithm at delta over its consensus set; bundle adjustment is skipped
here since it does not change the sets).

    python experiments/breakdown.py --out experiments/results/breakdown --homogr-out experiments/results/homogr_ransac
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
import sys
import time
from pathlib import Path

import jax
import numpy as np

import dualoutlier_jax  # noqa: F401  (float64)
from dualoutlier_jax.algorithms import iterated_dual_host, l1_host
from dualoutlier_jax.io.datasets import load_homogr_model, load_homogr_pair
from dualoutlier_jax.problems.fractional import residuals
from dualoutlier_jax.problems.homography import homography_problem, transfer
from dualoutlier_jax.ransac import ransac_homography
from dualoutlier_jax.ransac_pipeline import ransac_homography_pipeline
from dualoutlier_jax.status import to_json
from dualoutlier_jax.synthetic import paper_homography_scene

METHODS = (
    ("alg1", "Algorithm 1"),
    ("alg2", "Algorithm 2"),
    ("ransac", "RANSAC"),
    ("ransac+alg1", "RANSAC + Alg. 1"),
    ("ransac+alg2", "RANSAC + Alg. 2"),
)
DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "homography_homogr" / "homogr"


def run_method(name, src, dst, args, seed) -> tuple[np.ndarray, str, float]:
    """``(kept mask, status, seconds)`` of one method on one set of correspondences."""
    start = time.perf_counter()
    if name in ("alg1", "alg2"):
        problem = homography_problem(src, dst, args.delta, norm=args.norm)
        result = (iterated_dual_host if name == "alg1" else l1_host)(problem, args.backend)
        return np.asarray(result.inliers, bool), to_json(result.status), time.perf_counter() - start
    if name == "ransac":
        result, problem = ransac_homography(src, dst, args.delta, norm=args.norm, seed=seed)
        kept = np.asarray(result.inliers, bool)
        ok = bool(np.all(np.asarray(residuals(problem, result.x))[kept] <= args.delta * (1 + 1e-9)))
        return kept, "certified" if ok else "not_certified", time.perf_counter() - start
    run = ransac_homography_pipeline(
        src,
        dst,
        args.delta,
        ransac_delta=args.ransac_factor * args.delta,
        method="iterated-dual" if name == "ransac+alg1" else "l1",
        norm=args.norm,
        backend=args.backend,
        seed=seed,
        bundle_adjust=False,
    )
    return np.asarray(run.inliers, bool), run.status, time.perf_counter() - start


def synthetic_study(args) -> list[dict]:
    rows = []
    for share in args.shares:
        n_out = int(round(share / 100 * args.points))
        n_in = args.points - n_out
        for seed in range(args.seeds):
            scene = paper_homography_scene(seed, num_points=n_in, outlier_fraction=n_out / n_in)
            truth = ~scene.is_outlier
            error = np.abs(scene.dst - transfer(scene.H_true, scene.src))
            ceiling = float(
                np.mean((error.max(axis=1) if args.norm == "linf" else np.hypot(*error.T))[truth] <= args.delta)
            )
            for name, _ in METHODS:
                kept, status, seconds = run_method(name, scene.src, scene.dst, args, seed)
                good = int((kept & truth).sum())
                rows.append(
                    {
                        "share": share,
                        "seed": seed,
                        "method": name,
                        "measurements": int(len(kept)),
                        "true_inliers": int(truth.sum()),
                        "kept": int(kept.sum()),
                        "kept_true": good,
                        "recall": good / truth.sum(),
                        "precision": good / kept.sum() if kept.any() else float("nan"),
                        "within_delta_at_truth": ceiling,
                        "status": status,
                        "seconds": seconds,
                    }
                )
            print(
                f"share {share}% seed {seed}: "
                + ", ".join(f"{r['method']} {r['recall']:.2f}/{r['precision']:.2f}" for r in rows[-len(METHODS) :]),
                file=sys.stderr,
                flush=True,
            )
    return rows


def summarise(rows) -> list[dict]:
    summary = []
    for share in sorted({r["share"] for r in rows}):
        for name, label in METHODS:
            sel = [r for r in rows if r["share"] == share and r["method"] == name]
            precision = [r["precision"] for r in sel if np.isfinite(r["precision"])]
            summary.append(
                {
                    "share": share,
                    "method": name,
                    "label": label,
                    "runs": len(sel),
                    "recall": float(np.mean([r["recall"] for r in sel])),
                    "precision": float(np.mean(precision)) if precision else float("nan"),
                    "empty_kept_sets": len(sel) - len(precision),
                    "kept": float(np.mean([r["kept"] for r in sel])),
                    "within_delta_at_truth": float(np.mean([r["within_delta_at_truth"] for r in sel])),
                    "certified": int(sum(r["status"] == "certified" for r in sel)),
                    "seconds": float(np.mean([r["seconds"] for r in sel])),
                }
            )
    return summary


def plot(summary, path: Path, args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharex=True)
    shares = sorted({s["share"] for s in summary})
    for name, label in METHODS:
        sel = [s for s in summary if s["method"] == name]
        axes[0].plot(shares, [s["recall"] for s in sel], marker="o", label=label)
        axes[1].plot(shares, [s["precision"] for s in sel], marker="o", label=label)
    ceiling = [next(s["within_delta_at_truth"] for s in summary if s["share"] == share) for share in shares]
    axes[0].plot(shares, ceiling, "k--", lw=1, label="reference: true inliers within delta at H_true")
    axes[0].set_ylabel("recall of true inliers")
    axes[1].set_ylabel("precision of the kept set")
    for ax in axes:
        ax.set_xlabel("outlier share (%)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower left")
    fig.suptitle(
        f"Breakdown on synthetic homographies ({args.points} matches, {args.seeds} seeds per share, delta "
        f"{args.delta:g} px, {args.norm}, backend {args.backend})",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def synthetic_markdown(summary, args) -> str:
    shares = sorted({s["share"] for s in summary})
    lines = [
        f"Synthetic homographies: {args.points} matches, outlier share 0-90%, {args.seeds} seeds per share, "
        f"delta {args.delta:g} px, norm {args.norm}, backend `{args.backend}`; RANSAC + Alg. runs RANSAC at "
        f"{args.ransac_factor:g} x delta. Cells: mean recall / mean precision (kept count).",
        "",
        "| outlier share | within delta at H_true | " + " | ".join(label for _, label in METHODS) + " |",
        "|---:|---:|" + "---:|" * len(METHODS),
    ]
    for share in shares:
        cells = []
        for name, _ in METHODS:
            s = next(x for x in summary if x["share"] == share and x["method"] == name)
            cells.append(f"{s['recall']:.2f} / {s['precision']:.2f} ({s['kept']:.0f})")
        ceiling = next(x["within_delta_at_truth"] for x in summary if x["share"] == share)
        lines.append(f"| {share}% | {ceiling:.2f} | " + " | ".join(cells) + " |")
    uncertified = [s for s in summary if s["method"] != "ransac" and s["certified"] < s["runs"]]
    lines.append("")
    lines.append(
        "Certified runs: all "
        if not uncertified
        else "Not every run certified: "
        + ", ".join(f"{s['method']} at {s['share']}%: {s['certified']}/{s['runs']}" for s in uncertified)
    )
    return "\n".join(lines) + "\n"


def homogr_study(args) -> list[dict]:
    records = []
    for pts in sorted(Path(args.homogr).glob("*_pts.txt")):
        scene = pts.name[: -len("_pts.txt")]
        xA, xB, is_gt = load_homogr_pair(pts)
        H_gt = load_homogr_model(pts.parent / f"{scene}_model.txt")
        xA, xB = xA[~is_gt], xB[~is_gt]
        error = np.linalg.norm(xA - transfer(H_gt, xB), axis=1)
        correct = np.where(np.isfinite(error), error, np.inf) <= args.gt_threshold
        record = {"scene": scene, "tentative": int(len(xA)), "correct": int(correct.sum())}
        for name, _ in METHODS:
            try:
                kept, status, seconds = run_method(name, xB, xA, args, 0)  # dst = xA ~ H src = xB
            except ValueError as error_:
                record[name] = {"status": "invalid_input", "message": str(error_)}
                continue
            record[name] = {
                "kept": int(kept.sum()),
                "kept_correct": int((kept & correct).sum()),
                "kept_wrong": int((kept & ~correct).sum()),
                "status": status,
                "seconds": seconds,
            }
        print(
            f"{scene}: {record['tentative']} tentative, {record['correct']} correct; "
            + ", ".join(f"{n} {record[n].get('kept_correct')}/{record[n].get('kept_wrong')}" for n, _ in METHODS),
            file=sys.stderr,
            flush=True,
        )
        records.append(record)
    return records


def homogr_comparison(records) -> dict:
    """Pairs where RANSAC + Alg. 2 keeps >= as many correct as RANSAC alone and fewer wrong (and variants)."""
    both = [r for r in records if "kept" in r["ransac"] and "kept" in r["ransac+alg2"]]
    a, b = "ransac+alg2", "ransac"
    return {
        "pairs": len(both),
        "at_least_as_many_correct_and_fewer_wrong": sum(
            r[a]["kept_correct"] >= r[b]["kept_correct"] and r[a]["kept_wrong"] < r[b]["kept_wrong"] for r in both
        ),
        "at_least_as_many_correct_and_at_most_as_many_wrong": sum(
            r[a]["kept_correct"] >= r[b]["kept_correct"] and r[a]["kept_wrong"] <= r[b]["kept_wrong"] for r in both
        ),
        "more_correct": sum(r[a]["kept_correct"] > r[b]["kept_correct"] for r in both),
        "fewer_correct": sum(r[a]["kept_correct"] < r[b]["kept_correct"] for r in both),
        "fewer_wrong": sum(r[a]["kept_wrong"] < r[b]["kept_wrong"] for r in both),
        "more_wrong": sum(r[a]["kept_wrong"] > r[b]["kept_wrong"] for r in both),
        "identical_counts": sum(
            r[a]["kept_correct"] == r[b]["kept_correct"] and r[a]["kept_wrong"] == r[b]["kept_wrong"] for r in both
        ),
    }


def homogr_markdown(records, comparison, args) -> str:
    lines = [
        f"CMP homogr pairs, norm {args.norm}, delta {args.delta:g} px, backend `{args.backend}`; correct = "
        f"||x_A - H_gt x_B|| <= {args.gt_threshold:g} px; RANSAC + Alg. runs RANSAC at {args.ransac_factor:g} x "
        "delta. Cells: kept correct / kept wrong (`*`: not certified).",
        "",
        "| scene | tentative | correct | " + " | ".join(label for _, label in METHODS) + " |",
        "|---|---:|---:|" + "---:|" * len(METHODS),
    ]
    totals = {name: [0, 0] for name, _ in METHODS}
    for r in records:
        cells = []
        for name, _ in METHODS:
            cell = r[name]
            if "kept" not in cell:
                cells.append("rejected")
                continue
            totals[name][0] += cell["kept_correct"]
            totals[name][1] += cell["kept_wrong"]
            star = "" if cell["status"] == "certified" else "*"
            cells.append(f"{cell['kept_correct']} / {cell['kept_wrong']}{star}")
        lines.append(f"| {r['scene']} | {r['tentative']} | {r['correct']} | " + " | ".join(cells) + " |")
    lines.append(
        f"| **total** | {sum(r['tentative'] for r in records)} | {sum(r['correct'] for r in records)} | "
        + " | ".join(f"{totals[n][0]} / {totals[n][1]}" for n, _ in METHODS)
        + " |"
    )
    c = comparison
    lines += [
        "",
        f"RANSAC + Alg. 2 against RANSAC alone (same delta), over {c['pairs']} pairs: at least as many correct and "
        f"fewer wrong on {c['at_least_as_many_correct_and_fewer_wrong']}; at least as many correct and at most as "
        f"many wrong on {c['at_least_as_many_correct_and_at_most_as_many_wrong']}; more correct on "
        f"{c['more_correct']}, fewer correct on {c['fewer_correct']}; fewer wrong on {c['fewer_wrong']}, more "
        f"wrong on {c['more_wrong']}; identical counts on {c['identical_counts']}.",
    ]
    return "\n".join(lines) + "\n"


def _write_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _environment(args, seconds) -> dict:
    return {
        "command": " ".join(sys.argv),
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "python": platform.python_version(),
        "jax": jax.__version__,
        "machine": platform.platform(),
        "seconds": seconds,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--points", type=int, default=300)
    parser.add_argument("--shares", type=int, nargs="+", default=list(range(0, 100, 10)))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--delta", type=float, default=5.0)
    parser.add_argument("--norm", choices=("linf", "l2"), default="linf")
    parser.add_argument("--backend", default="exact")
    parser.add_argument("--ransac-factor", type=float, default=2.0)
    parser.add_argument("--gt-threshold", type=float, default=5.0)
    parser.add_argument("--homogr", type=Path, default=DATA)
    parser.add_argument("--skip-synthetic", action="store_true")
    parser.add_argument("--skip-homogr", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("experiments/results/breakdown"))
    parser.add_argument("--homogr-out", type=Path, default=Path("experiments/results/homogr_ransac"))
    args = parser.parse_args(argv)
    if not args.skip_synthetic:
        start = time.perf_counter()
        rows = synthetic_study(args)
        summary = summarise(rows)
        args.out.mkdir(parents=True, exist_ok=True)
        _write_csv(args.out / "breakdown_runs.csv", rows)
        _write_csv(args.out / "breakdown.csv", summary)
        (args.out / "breakdown.md").write_text(synthetic_markdown(summary, args))
        payload = {"environment": _environment(args, time.perf_counter() - start), "summary": summary, "runs": rows}
        (args.out / "breakdown.json").write_text(json.dumps(payload, indent=1, default=float) + "\n")
        plot(summary, args.out / "breakdown.png", args)
        print(synthetic_markdown(summary, args))
    if not args.skip_homogr:
        if not args.homogr.is_dir():
            print(f"{args.homogr}: no homogr data; skipping the real pairs", file=sys.stderr)
            return 0
        start = time.perf_counter()
        records = homogr_study(args)
        comparison = homogr_comparison(records)
        args.homogr_out.mkdir(parents=True, exist_ok=True)
        flat = [
            {"scene": r["scene"], "tentative": r["tentative"], "correct": r["correct"], "method": name, **r[name]}
            for r in records
            for name, _ in METHODS
        ]
        _write_csv(args.homogr_out / "homogr_ransac.csv", [{k: f.get(k) for k in flat[0]} for f in flat])
        (args.homogr_out / "homogr_ransac.md").write_text(homogr_markdown(records, comparison, args))
        payload = {
            "environment": _environment(args, time.perf_counter() - start),
            "comparison": comparison,
            "pairs": records,
        }
        (args.homogr_out / "homogr_ransac.json").write_text(json.dumps(payload, indent=1, default=float) + "\n")
        print(homogr_markdown(records, comparison, args))
    return 0


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)  # a benchmark is an application: it runs in float64
    raise SystemExit(main())
