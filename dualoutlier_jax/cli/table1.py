"""``dualoutlier demo`` and ``dualoutlier table1``: the paper's Table 1 on synthetic homographies
(:mod:`dualoutlier_jax.studies.table1`), its table on stdout and, with ``--out``, its files."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ..status import RESULTS, from_json
from ..studies.table1 import (
    DEMO_COLUMNS,
    PAPER_SETTINGS,
    PAPER_TABLE1,
    column_summary,
    paper_setting,
    scene_runs,
    scene_text,
    table1_markdown,
    table1_text,
)
from .arguments import METHODS, NORMS, add_out_arguments, nonnegative_float, positive_int
from .backends import check_backend, preload_backend, resolve_backend_name
from .manifest import write_manifest
from .report import (
    Progress,
    check_matplotlib,
    exit_code,
    log,
    out_dir,
    run_method,
    table_to_stdout,
    wants_plots,
    write_csv,
    write_json,
    write_json_file,
    write_text,
)


def add_parser(sub, common, single) -> None:
    """Register ``demo`` (3 scenes) and ``table1`` (100 scenes), which share their options."""
    demo = sub.add_parser(
        "demo",
        parents=[common],
        help="a short Table 1 (3 synthetic homographies)",
        description="A short version of 'table1': Algorithms 1 and 2 with LP (linf) and SOCP (l2) residuals on "
        "a few of the paper's synthetic homographies (600 points, 10%% extra outliers, 2 px noise), printed "
        "beside the paper's Table 1.",
    )
    _add_table1_arguments(demo, default_reps=3)

    table1 = sub.add_parser(
        "table1",
        parents=[common],
        help="the paper's Table 1 (100 synthetic homographies) and Figure 2 (right)",
        description="The paper's synthetic homography experiment: Algorithms 1 and 2 with LP (linf) and SOCP "
        "(l2) residuals, averaged over --reps scenes (scene seed + i), printed beside the paper's Table 1; "
        "with --out DIR also the CSV / JSON / Markdown tables, the histogram of Figure 2 (right) and a "
        "manifest.",
    )
    _add_table1_arguments(table1, default_reps=100)


NOISE_IN = ("both", "dst")


def _fraction(text: str) -> float:
    value = nonnegative_float(text)
    if value > 10:
        raise argparse.ArgumentTypeError(f"expected a fraction of the inliers (0 to 10), got {text!r}")
    return value


def _add_table1_arguments(parser, default_reps: int) -> None:
    parser.add_argument(
        "--reps", type=positive_int, default=default_reps, help=f"number of synthetic scenes (default {default_reps})"
    )
    parser.add_argument("--method", choices=METHODS, default=None, help="run only this method (default both)")
    parser.add_argument("--norm", choices=NORMS, default=None, help="run only this norm (default both)")
    parser.add_argument(
        "--points",
        type=positive_int,
        default=PAPER_SETTINGS["points"],
        help="inlier correspondences per scene (default 600, as in the paper)",
    )
    parser.add_argument(
        "--outlier-fraction",
        type=_fraction,
        default=PAPER_SETTINGS["outlier_fraction"],
        help="extra outliers as a fraction of the points (default 0.1)",
    )
    parser.add_argument(
        "--noise",
        type=nonnegative_float,
        default=PAPER_SETTINGS["noise"],
        help="Gaussian noise sigma in pixels (default 2)",
    )
    parser.add_argument(
        "--noise-in",
        choices=NOISE_IN,
        default="both",
        help="add the noise to both images (default) or to the destination image only ('dst'), where the "
        "residual is measured",
    )
    add_out_arguments(parser, "table1.json, table1.csv, table1_runs.csv, table1.md, fig2_histogram.png")


def run(args) -> int:
    started_at, started = time.time(), time.perf_counter()
    columns = [c for c in DEMO_COLUMNS if (args.method in (None, c[2])) and (args.norm in (None, c[3]))]
    backend = resolve_backend_name(args)
    check_backend(backend, {c[3] for c in columns})
    plots = wants_plots(args) and any(method == "iterated-dual" for _, _, method, _ in columns)
    if plots:
        check_matplotlib()
    out = out_dir(args)
    in_paper_setting = paper_setting(args)
    log(args, f"{args.command}: {scene_text(args)}, delta {args.delta:g} px, backend {backend}")
    preload_backend(backend)
    runs = {key: [] for key, *_ in columns}
    bar = Progress(args, args.reps, "scene")
    for rep in range(args.reps):
        seed = args.seed + rep

        def note(label, iteration, removed, seed=seed):
            bar.note(f"(seed {seed}) {label}: program {iteration}, {removed} removed")

        def solve(method, problem, progress):
            return run_method(args, method, problem, backend, progress=progress)

        done = []
        for record in scene_runs(args, rep, columns, solve, note):
            runs[record["column"]].append(record)
            flag = "" if from_json(record["status"]) == RESULTS.certified else f" {record['status']}"
            label = record["label"]
            done.append(f"{label} {record['n_removed']}/{record['n_solves']}/{record['seconds']:.2f}s{flag}")
        bar.advance(f"(seed {seed}) removed/programs/time: " + ", ".join(done))
    bar.close()
    summary = {key: column_summary(runs[key], label, method, norm) for key, label, method, norm in columns}
    payload = {
        "command": args.command,
        "backend": backend,
        "delta": args.delta,
        "reps": args.reps,
        "seed": args.seed,
        "points": args.points,
        "outlier_fraction": args.outlier_fraction,
        "noise": args.noise,
        "noise_in": args.noise_in,
        "summary": summary,
        "paper": {key: PAPER_TABLE1[key] for key, *_ in columns} if in_paper_setting else None,
        "runs": [record for key, *_ in columns for record in runs[key]],
    }
    if table_to_stdout(args):
        print(table1_text(args, backend, columns, summary, in_paper_setting))
    if args.json is not None:
        write_json(args, payload)
    if out is not None:
        files = _write_table1_files(args, out, backend, columns, payload, in_paper_setting, plots)
        write_manifest(args, out, files, started_at, time.perf_counter() - started)
    return exit_code((f"{r['column']} seed {r['seed']}", r["status"], r["message"]) for r in payload["runs"])


def _write_table1_files(args, out, backend, columns, payload, paper_setting, plots) -> list[Path]:
    summary = payload["summary"]
    bulky = ("inliers", "x", "removed_per_iteration", "certificates")
    compact = dict(payload, runs=[{k: v for k, v in r.items() if k not in bulky} for r in payload["runs"]])
    files = [write_json_file(out / "table1.json", compact)]
    fields = ("removed", "remaining", "programs", "seconds")
    files.append(
        write_csv(
            out / "table1.csv",
            [
                "column",
                "method",
                "norm",
                *fields,
                "removed_std",
                "planted_inliers_removed",
                "outlier_recall",
                "certified",
                "reps",
                *[f"paper_{f}" for f in fields],
            ],
            [
                [
                    key,
                    summary[key]["method"],
                    summary[key]["norm"],
                    *[summary[key][f] for f in fields],
                    summary[key]["removed_std"],
                    summary[key]["planted_inliers_removed"],
                    summary[key]["outlier_recall"],
                    summary[key]["certified"],
                    summary[key]["reps"],
                    *[PAPER_TABLE1[key][f] if paper_setting else None for f in fields],
                ]
                for key, *_ in columns
            ],
        )
    )
    run_fields = (
        "n_removed",
        "n_remaining",
        "n_solves",
        "seconds",
        "n_planted_outliers_removed",
        "n_planted_inliers_removed",
        "status",
    )
    files.append(
        write_csv(
            out / "table1_runs.csv",
            ["column", "rep", "seed", *run_fields],
            [[r["column"], r["rep"], r["seed"], *[r[f] for f in run_fields]] for r in payload["runs"]],
        )
    )
    files.append(write_text(out / "table1.md", table1_markdown(args, backend, columns, summary, paper_setting)))
    if plots:
        from ..plots import removed_per_iteration_histogram

        histograms = {
            summary[key]["label"]: summary[key]["removed_per_iteration_histogram"]
            for key, *_ in columns
            if summary[key]["method"] == "iterated-dual"
        }
        files.append(
            removed_per_iteration_histogram(
                out / "fig2_histogram.png", histograms, title=f"{scene_text(args)}, delta {args.delta:g} px"
            )
        )
    return files
