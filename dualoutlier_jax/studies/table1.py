"""The paper's Table 1 and Figure 2 (right): Algorithms 1 and 2, LP and SOCP, on its synthetic homographies
(600 points, 10% extra outliers, 2 px noise); per-scene records, the column summary, and the table as text
or Markdown beside the paper's figures."""

from __future__ import annotations

import numpy as np

from ..io.output import fmt, one_line
from ..status import RESULTS, from_json

DEMO_COLUMNS = (
    ("alg1_lp", "Alg.1 LP", "iterated-dual", "linf"),
    ("alg2_lp", "Alg.2 LP", "l1", "linf"),
    ("alg1_socp", "Alg.1 SOCP", "iterated-dual", "l2"),
    ("alg2_socp", "Alg.2 SOCP", "l1", "l2"),
)

PAPER_TABLE1 = {
    "alg1_lp": {"removed": 212.98, "remaining": 447.02, "programs": 28.96, "seconds": 5.04},
    "alg2_lp": {"removed": 303.67, "remaining": 356.33, "programs": 1.0, "seconds": 0.34},
    "alg1_socp": {"removed": 213.93, "remaining": 446.07, "programs": 27.22, "seconds": 9.79},
    "alg2_socp": {"removed": 318.32, "remaining": 341.68, "programs": 1.0, "seconds": 0.47},
}

PAPER_SETTINGS = {"points": 600, "outlier_fraction": 0.1, "noise": 2.0}


def paper_setting(args) -> bool:
    return (
        args.points == PAPER_SETTINGS["points"]
        and args.outlier_fraction == PAPER_SETTINGS["outlier_fraction"]
        and args.noise == PAPER_SETTINGS["noise"]
    )


def column_summary(records, label, method, norm) -> dict:
    planted_total = sum(r["n_planted_outliers"] for r in records)
    sizes = [s for r in records for s in r["removed_per_iteration_sizes"]]
    histogram = {str(k): int(v) for k, v in zip(*np.unique(sizes, return_counts=True))} if sizes else {}
    return {
        "label": label,
        "method": method,
        "norm": norm,
        "removed": float(np.mean([r["n_removed"] for r in records])),
        "remaining": float(np.mean([r["n_remaining"] for r in records])),
        "programs": float(np.mean([r["n_solves"] for r in records])),
        "seconds": float(np.mean([r["seconds"] for r in records])),
        "removed_std": float(np.std([r["n_removed"] for r in records])),
        "planted_inliers_removed": float(np.mean([r["n_planted_inliers_removed"] for r in records])),
        "outlier_recall": (
            sum(r["n_planted_outliers_removed"] for r in records) / planted_total if planted_total else None
        ),
        "certified": int(sum(bool(from_json(r["status"]) == RESULTS.certified) for r in records)),
        "reps": len(records),
        "removed_per_iteration_histogram": histogram,
        "max_removed_per_iteration": int(max(sizes)) if sizes else None,
        "not_certified": [
            {"seed": r["seed"], "status": r["status"], "message": r["message"]}
            for r in records
            if from_json(r["status"]) != RESULTS.certified
        ],
    }


def scene_text(args) -> str:
    outliers = int(round(args.outlier_fraction * args.points))
    noun = "homography" if args.reps == 1 else "homographies"
    where = "" if args.noise_in == "both" else " in the destination image only"
    return f"{args.reps} synthetic {noun} ({args.points} points + {outliers} outliers, noise {args.noise:g} px{where})"


TABLE1_ROWS = (
    ("removed", "removed", 2),
    ("remaining", "remaining", 2),
    ("programs solved", "programs", 2),
    ("time (s)", "seconds", 3),
)


def table1_text(args, backend, columns, summary, in_paper_setting: bool) -> str:
    cell = 10
    lines = [
        f"Table 1: {scene_text(args)}, delta = {args.delta:g} px, backend {backend}",
        "",
    ]
    head1 = f"{'':<16}" + "".join(f"{label:^{2 * cell}}" for _, label, *_ in columns)
    head2 = f"{'':<16}" + "".join(f"{'ours':>{cell}}{'paper':>{cell}}" for _ in columns)
    lines += [head1.rstrip(), head2.rstrip()]
    for label, field, digits in TABLE1_ROWS:
        text = f"{label:<16}"
        for key, *_ in columns:
            paper = PAPER_TABLE1[key][field] if in_paper_setting else None
            text += f"{fmt(summary[key][field], digits):>{cell}}{fmt(paper, 2):>{cell}}"
        lines.append(text.rstrip())
    text = f"{'outlier recall':<16}"
    for key, *_ in columns:
        text += f"{fmt(summary[key]['outlier_recall'], 3):>{cell}}{'-':>{cell}}"
    lines.append(text.rstrip())
    text = f"{'certified':<16}"
    for key, *_ in columns:
        text += f"{str(summary[key]['certified']) + '/' + str(summary[key]['reps']):>{cell}}{'-':>{cell}}"
    lines.append(text.rstrip())
    lines += [
        "",
        "Means per scene. Outlier recall: planted outliers removed / planted outliers. Certified: runs whose",
        "removed sets (Alg. 1) and final inlier set passed their certificates. Paper: Olsson, Eriksson,",
        "Hartley (CVPR 2010), Table 1, 100 scenes, its threshold not stated; its times are SeDuMi on 2010",
        "hardware. Our times (wall time inside the algorithm) include one-off JAX compilation in the first scene.",
    ]
    if not in_paper_setting:
        lines.append("The paper's numbers are shown only for its setting (600 points, 0.1 outliers, 2 px noise).")
    for key, label, method, _ in columns:
        if method == "iterated-dual" and summary[key]["removed_per_iteration_histogram"]:
            hist = summary[key]["removed_per_iteration_histogram"]
            lines.append(
                f"{label}: removed per iteration "
                + ", ".join(f"{k}: {v}" for k, v in hist.items())
                + f" (max {summary[key]['max_removed_per_iteration']}; Lemma 1 bound n + 1 = 9)"
            )
    for key, label, *_ in columns:
        failed = summary[key]["not_certified"]
        if failed:
            statuses = sorted({f["status"] for f in failed})
            first = failed[0]
            lines.append(
                f"{label}: {len(failed)} of {summary[key]['reps']} runs not certified ({', '.join(statuses)}); "
                f"seed {first['seed']}: {one_line(first['message'])[:160]}"
            )
    return "\n".join(lines)


def table1_markdown(args, backend, columns, summary, in_paper_setting: bool) -> str:
    head = ["", *[f"{label} {who}" for _, label, *_ in columns for who in ("(ours)", "(paper)")]]
    lines = [
        f"Table 1: {scene_text(args)}, delta = {args.delta:g} px, backend `{backend}`, seeds "
        f"{args.seed}-{args.seed + args.reps - 1}; means per scene.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|",
    ]
    for label, field, digits in TABLE1_ROWS:
        cells = [label]
        for key, *_ in columns:
            cells += [fmt(summary[key][field], digits), fmt(PAPER_TABLE1[key][field] if in_paper_setting else None, 2)]
        lines.append("| " + " | ".join(cells) + " |")
    for label, field, digits in (
        ("planted inliers removed", "planted_inliers_removed", 2),
        ("outlier recall", "outlier_recall", 3),
    ):
        cells = [label]
        for key, *_ in columns:
            cells += [fmt(summary[key][field], digits), "-"]
        lines.append("| " + " | ".join(cells) + " |")
    cells = ["certified"]
    for key, *_ in columns:
        cells += [f"{summary[key]['certified']}/{summary[key]['reps']}", "-"]
    lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Paper: Olsson, Eriksson, Hartley (CVPR 2010), Table 1 (100 scenes, threshold not stated, SeDuMi on 2010 "
        "hardware). Our times are wall time per run on this machine.",
    ]
    alg1 = [(key, label) for key, label, method, _ in columns if method == "iterated-dual"]
    if alg1:
        sizes = sorted({int(k) for key, _ in alg1 for k in summary[key]["removed_per_iteration_histogram"]})
        lines += [
            "",
            "Figure 2 (right): number of Algorithm 1 iterations that removed k measurements, pooled over the scenes.",
            "",
            "| k | " + " | ".join(label for _, label in alg1) + " |",
            "|---:|" + "---:|" * len(alg1),
        ]
        for k in sizes:
            lines.append(
                f"| {k} | "
                + " | ".join(str(summary[key]["removed_per_iteration_histogram"].get(str(k), 0)) for key, _ in alg1)
                + " |"
            )
    return "\n".join(lines) + "\n"


def scene_runs(settings, rep: int, columns, solve, note=None) -> list[dict]:
    """Every column ``(key, label, method, norm)`` of Table 1 on the synthetic homography of seed
    ``settings.seed + rep`` (``settings``: ``seed, points, outlier_fraction, noise, noise_in, delta``).

    ``solve(method, problem, progress)`` returns an :class:`~dualoutlier_jax.OutlierRemovalResult`;
    ``note(label, program, removed)`` hears Algorithm 1's progress. Returns one record per column: the
    result's ``to_dict()`` with the scene (``rep, seed, column, label``) and the planted-outlier counts."""
    from ..problems.homography import homography_problem
    from ..synthetic import paper_homography_scene

    seed = settings.seed + rep
    scene = paper_homography_scene(
        seed,
        num_points=settings.points,
        outlier_fraction=settings.outlier_fraction,
        noise_px=settings.noise,
        noise_in=settings.noise_in,
    )
    planted = np.asarray(scene.is_outlier, bool)
    records = []
    for key, label, method, norm in columns:
        problem = homography_problem(scene.src, scene.dst, settings.delta, norm=norm)
        progress = None if note is None else (lambda i, removed, label=label: note(label, i, removed))
        result = solve(method, problem, progress)
        record = result.to_dict()
        inliers = np.asarray(result.inliers, bool)
        record.update(
            rep=rep,
            seed=seed,
            column=key,
            label=label,
            n_measurements=int(inliers.size),
            n_planted_outliers=int(planted.sum()),
            n_planted_outliers_removed=int((planted & ~inliers).sum()),
            n_planted_inliers_removed=int((~planted & ~inliers).sum()),
            removed_per_iteration_sizes=[len(r) for r in record["removed_per_iteration"]],
        )
        records.append(record)
    return records
