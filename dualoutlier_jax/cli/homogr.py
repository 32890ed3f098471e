"""``dualoutlier homogr --data DIR``: the homogr evaluation (:mod:`dualoutlier_jax.studies.homogr`) over a
folder of CMP homogr pairs, its table on stdout and, with ``--out``, its files and the drawn matches."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..io.output import one_line
from ..status import RESULTS, to_json
from ..studies.homogr import (
    HOMOGR_METHODS,
    HOMOGR_RANSAC_METHODS,
    ground_truth,
    homogr_markdown,
    homogr_text,
    method_summary,
    pair_record,
)
from .arguments import NORMS, add_out_arguments, add_ransac_arguments, positive_float
from .backends import check_backend, preload_backend, resolve_backend_name
from .homography import ransac_pipeline
from .manifest import write_manifest
from .report import (
    CLIError,
    Progress,
    check_matplotlib,
    exit_code,
    load,
    log,
    out_dir,
    print_advice,
    run_method,
    table_to_stdout,
    wants_plots,
    write_csv,
    write_json,
    write_json_file,
    write_text,
)


def add_parser(sub, common, single) -> None:
    """Register ``homogr``: the CMP homogr pairs against their ground-truth H."""
    homogr = sub.add_parser(
        "homogr",
        parents=[common],
        help="Algorithms 1 and 2 on the CMP homogr pairs, checked against the ground-truth H",
        description="For every <scene>_pts.txt (with <scene>_model.txt) in --data: the tentative matches (flag "
        "0 rows) go through Algorithms 1 and 2 (dst = xA, src = xB, as the model maps x_A ~ H x_B), and every "
        "match is called correct when its transfer distance ||xA - H xB|| to the ground-truth H is at most "
        "--gt-threshold pixels.",
    )
    homogr.add_argument("--data", required=True, metavar="DIR", help="the homogr folder (<scene>_pts.txt files)")
    homogr.add_argument("--scenes", nargs="+", metavar="NAME", default=None, help="only these scenes (default all)")
    homogr.add_argument(
        "--norm", choices=NORMS, default="linf", help="residual norm: 'linf' (LP, default) or 'l2' (SOCP)"
    )
    homogr.add_argument(
        "--gt-threshold",
        type=positive_float,
        default=5.0,
        help="a match is correct when ||xA - H_gt xB|| <= this many pixels (default 5)",
    )
    homogr.add_argument(
        "--plot-scene", metavar="NAME", default=None, help="scene drawn as <NAME>_matches.png (default: the first)"
    )
    add_out_arguments(homogr, "homogr.json, homogr.csv, homogr.md, <scene>_matches.png")
    add_ransac_arguments(homogr)


class _HomogrRansacRun:
    """The fields of an :class:`OutlierRemovalResult` that the homogr table reads, for RANSAC alone (at
    ``--delta``, its set checked by its residuals) or a RANSAC pipeline run."""

    def __init__(self, inliers, n_solves, seconds, max_residual, status, message, advice, stage, removed_by_ransac):
        self.inliers, self.n_solves, self.seconds = inliers, n_solves, seconds
        self.max_inlier_residual, self.message, self.advice = max_residual, message, advice
        self.status = status
        self.stage, self.removed_by_ransac = stage, removed_by_ransac


def _homogr_ransac_method(args, method: str, src, dst, problem, backend: str) -> _HomogrRansacRun:
    """One --ransac column of homogr: ``"ransac"`` alone at --delta, or the pipeline with Algorithm 1 or 2."""
    from ..problems.fractional import residuals
    from ..ransac import ransac_homography
    from ..solvers.certificates import certify_feasible

    if method == "ransac":
        start = time.perf_counter()
        if args.ransac_front_end == "opencv":
            from ..problems.homography import x_from_homography
            from ..ransac import opencv_homography

            H, _ = opencv_homography(src, dst, args.delta, max_hypotheses=args.ransac_iterations)
            x = np.full(problem.n, np.nan) if H is None else np.asarray(x_from_homography(problem, H))
            about = "OpenCV USAC_MAGSAC" + (" found no model" if H is None else "")
        else:
            result, _ = ransac_homography(
                src, dst, args.delta, norm=args.norm, seed=args.seed, max_hypotheses=args.ransac_iterations
            )
            x = np.asarray(result.x)
            about = f"RANSAC {to_json(result.status)}, {int(result.num_hypotheses)} hypotheses"
        res = np.asarray(residuals(problem, x))
        kept = np.asarray(problem.mask, bool) & (res <= float(problem.delta_user))
        check = certify_feasible(problem, kept, x)
        return _HomogrRansacRun(
            kept,
            0,
            time.perf_counter() - start,
            float(res[kept].max(initial=0.0)),
            RESULTS.certified if check.valid else RESULTS.not_certified,
            about,
            [],
            None,
            int((~kept).sum()),
        )
    run = ransac_pipeline(args, src, dst, method.split("+", 1)[1], backend)
    message = "" if run.removal is None else run.removal.message
    return _HomogrRansacRun(
        np.asarray(run.inliers, bool),
        0 if run.removal is None else run.removal.n_solves,
        float(sum(run.seconds.values())),
        float("nan") if run.removal is None else run.removal.max_inlier_residual,
        run.status,
        message,
        run.advice,
        [str(v) for v in run.stage],
        run.stage_counts()["ransac"],
    )


def _homogr_scenes(args) -> tuple[Path, list[str]]:
    data = Path(args.data)
    if not data.is_dir():
        raise CLIError(f"{data}: no such directory")
    found = sorted(p.name[: -len("_pts.txt")] for p in data.glob("*_pts.txt"))
    if not found:
        raise CLIError(f"{data}: no <scene>_pts.txt files")
    if args.scenes:
        unknown = [s for s in args.scenes if s not in found]
        if unknown:
            raise CLIError(f"{data}: no scene {', '.join(unknown)} (scenes: {', '.join(found)})")
        found = [s for s in found if s in args.scenes]
    if args.plot_scene is not None and args.plot_scene not in found:
        raise CLIError(f"--plot-scene {args.plot_scene}: not among the scenes run ({', '.join(found)})")
    return data, found


def _write_files(out: Path, payload: dict, drawn: dict, gt_threshold: float) -> list[Path]:
    """``homogr.json``, ``homogr.csv``, ``homogr.md`` and, when a scene was drawn, ``<scene>_matches.png``."""
    records = payload["pairs"]
    files = [write_json_file(out / "homogr.json", payload)]
    fields = (
        "tentative",
        "correct",
        "kept",
        "kept_correct",
        "kept_wrong",
        "removed_correct",
        "removed_wrong",
        "kept_gt_error_median",
        "kept_gt_error_max",
        "n_solves",
        "seconds",
        "status",
    )
    files.append(
        write_csv(
            out / "homogr.csv",
            ["scene", "method", *fields],
            [[r["scene"], r["method"], *[r.get(f) for f in fields]] for r in records],
        )
    )
    files.append(write_text(out / "homogr.md", homogr_markdown(payload)))
    if drawn:
        from ..plots import homogr_matches

        files.append(
            homogr_matches(
                out / f"{drawn['scene']}_matches.png",
                drawn["scene"],
                drawn["xA"],
                drawn["xB_in_A"],
                drawn["correct"],
                drawn["kept"],
                gt_threshold,
            )
        )
    return files


def run(args) -> int:
    from ..io.datasets import load_homogr_model, load_homogr_pair
    from ..problems.homography import homography_problem

    started_at, started = time.time(), time.perf_counter()
    data, scenes = _homogr_scenes(args)
    backend = resolve_backend_name(args)
    check_backend(backend, {args.norm})
    plots = wants_plots(args)
    if plots:
        check_matplotlib()
    out = out_dir(args)
    plot_scene = args.plot_scene or scenes[0]
    methods = HOMOGR_RANSAC_METHODS if args.ransac else HOMOGR_METHODS
    log(
        args,
        f"homogr: {len(scenes)} pairs from {data}, "
        f"{'RANSAC, RANSAC + Algorithms 1 and 2' if args.ransac else 'Algorithms 1 and 2'}, "
        f"norm {args.norm}, delta {args.delta:g} px, "
        f"ground truth within {args.gt_threshold:g} px, backend {backend}",
    )
    preload_backend(backend)
    records, drawn = [], {}
    bar = Progress(args, len(scenes), "pair")
    for scene in scenes:
        xA, xB, is_gt = load(load_homogr_pair, data / f"{scene}_pts.txt")
        H_gt = load(load_homogr_model, data / f"{scene}_model.txt")
        xA, xB = xA[~is_gt], xB[~is_gt]
        xB_in_A, gt_error, correct = ground_truth(H_gt, xA, xB, args.gt_threshold)
        base = {"scene": scene, "tentative": int(len(xA)), "correct": int(correct.sum())}
        try:
            problem = homography_problem(xB, xA, args.delta, norm=args.norm)  # dst = xA ~ H src = xB
        except ValueError as error:
            for method, label in methods:
                records.append(
                    dict(base, method=method, label=label, status=to_json(RESULTS.invalid_input), message=str(error))
                )
            bar.advance(f"{scene}: rejected ({one_line(error)[:80]})")
            continue
        done, kept_masks = [], {}
        for method, label in methods:

            def note(iteration, removed, label=label, scene=scene):
                bar.note(f"{scene} {label}: program {iteration}, {removed} removed")

            if args.ransac:
                result = _homogr_ransac_method(args, method, xB, xA, problem, backend)
            else:
                result = run_method(args, method, problem, backend, progress=note)
            print_advice(f"{scene} {label}: ", result.advice)
            kept = np.asarray(result.inliers, bool)
            kept_masks[f"{label} ({method}), kept {int(kept.sum())}"] = kept
            record = pair_record(base, method, label, result, correct, gt_error)
            if args.ransac:
                record.update(stage=result.stage, removed_by_ransac=result.removed_by_ransac)
            records.append(record)
            done.append(f"{label} kept {record['kept']} ({record['kept_wrong']} wrong)")
        if plots and scene == plot_scene:
            drawn = {"scene": scene, "xA": xA, "xB_in_A": xB_in_A, "correct": correct, "kept": kept_masks}
        bar.advance(f"{scene}: {base['tentative']} tentative, {base['correct']} correct; " + ", ".join(done))
    bar.close()
    summary = method_summary(records, methods)
    payload = {
        "command": "homogr",
        "data": str(data),
        "backend": backend,
        "norm": args.norm,
        "delta": args.delta,
        "gt_threshold": args.gt_threshold,
        "methods": [list(m) for m in methods],
        "summary": summary,
        "pairs": records,
    }
    if table_to_stdout(args):
        print(homogr_text(payload))
    if args.json is not None:
        write_json(args, payload)
    if out is not None:
        files = _write_files(out, payload, drawn, args.gt_threshold)
        write_manifest(args, out, files, started_at, time.perf_counter() - started)
    return exit_code((f"{r['scene']} {r['method']}", r["status"], r["message"]) for r in records if "status" in r)
