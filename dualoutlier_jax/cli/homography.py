"""``dualoutlier homography FILE``: outlier removal on one file of correspondences, alone or after RANSAC."""

from __future__ import annotations

import numpy as np

from ..io.output import fmt
from ..status import to_json
from .arguments import add_ransac_arguments
from .backends import check_backend, resolve_backend_name
from .report import (
    EXIT_USAGE,
    CLIError,
    exit_code,
    load,
    log,
    print_advice,
    program_progress,
    result_table,
    run_method,
    solver_output_to_stderr,
    table_to_stdout,
    write_json,
)


def add_parser(sub, common, single) -> None:
    """Register ``homography``: one file of correspondences."""
    homography = sub.add_parser(
        "homography",
        parents=[common, single],
        help="remove outliers from point correspondences (x2 ~ H x1)",
        description="Read correspondences 'x1 y1 x2 y2' (one per line, whitespace or "
        "comma separated, '#' comments, optional header) and remove the "
        "matches that no homography x2 ~ H x1 fits within --delta pixels, "
        "the residual being measured in image 2.",
    )
    homography.add_argument("file", metavar="FILE", help="text file with columns x1 y1 x2 y2")
    add_ransac_arguments(homography)


def run(args) -> int:
    from ..io.datasets import load_pairs_txt
    from ..problems.homography import homography_from_x, homography_problem

    backend = resolve_backend_name(args)
    check_backend(backend, {args.norm})
    x1, x2 = load(load_pairs_txt, args.file)
    if args.ransac:
        return _run_homography_ransac(args, x1, x2, backend)
    log(
        args,
        f"homography: {len(x1)} correspondences from {args.file}, method {args.method}, norm {args.norm}, "
        f"delta {args.delta:g} px, backend {backend}",
    )
    problem = homography_problem(x1, x2, args.delta, norm=args.norm)
    result = run_method(args, args.method, problem, backend, progress=program_progress(args))
    payload = result.to_dict()
    H = None
    if np.all(np.isfinite(result.x)):
        H = np.asarray(homography_from_x(problem, result.x), dtype=np.float64)
        H = H / np.linalg.norm(H)
    payload.update(
        command="homography", input=str(args.file), n_measurements=len(x1), H=None if H is None else H.tolist()
    )
    if table_to_stdout(args):
        print(result_table(payload, "correspondences"))
        if H is not None:
            print("H (x2 ~ H x1, unit Frobenius norm):")
            for row in H:
                print("  " + "  ".join(f"{v: .6e}" for v in row))
    print_advice("", result.advice)
    if args.json is not None:
        write_json(args, payload)
    return exit_code([(f"homography {args.file}", payload["status"], payload["message"])])


def ransac_pipeline(args, src, dst, method: str, backend: str, bundle_adjust: bool = True):
    """:func:`~dualoutlier_jax.ransac_pipeline.ransac_homography_pipeline` with the command's options."""
    from ..ransac_pipeline import ransac_homography_pipeline

    if args.ransac_delta is not None and args.ransac_delta < args.delta:
        raise CLIError(f"--ransac-delta {args.ransac_delta:g} must be >= --delta {args.delta:g}", EXIT_USAGE)
    with solver_output_to_stderr(args.quiet):
        return ransac_homography_pipeline(
            src,
            dst,
            args.delta,
            ransac_delta=args.ransac_delta,
            method=method,
            norm=args.norm,
            backend=backend,
            scope=args.ransac_scope,
            front_end=args.ransac_front_end,
            seed=args.seed,
            max_hypotheses=args.ransac_iterations,
            bundle_adjust=bundle_adjust,
        )


def _run_homography_ransac(args, x1, x2, backend: str) -> int:
    log(
        args,
        f"homography: {len(x1)} correspondences from {args.file}, RANSAC ({args.ransac_front_end}, scope "
        f"{args.ransac_scope}) then method {args.method}, norm {args.norm}, delta {args.delta:g} px, "
        f"backend {backend}",
    )
    run = ransac_pipeline(args, x1, x2, args.method, backend)
    if run.removal is not None:
        payload = run.removal.to_dict()
    else:
        payload = {"method": args.method, "norm": args.norm, "backend": backend, "n_solves": 0, "seconds": 0.0}
        payload.update(max_inlier_residual=float("nan"), delta=args.delta, message="RANSAC found no consensus")
    counts = run.stage_counts()
    pipeline = run.to_dict()
    payload.update(
        command="homography",
        input=str(args.file),
        n_measurements=len(x1),
        inliers=[bool(v) for v in run.inliers],
        n_removed=counts["ransac"] + counts["dual"],
        n_remaining=counts["kept"],
        status=to_json(run.status),
        stage=pipeline["stage"],
        stage_counts=counts,
        advice=run.advice,
        ransac=pipeline["ransac"],
        scope=run.scope,
        bundle_adjustment=pipeline["bundle_adjustment"],
        seconds=float(sum(run.seconds.values())),
        H=None if run.H is None else np.asarray(run.H).tolist(),
        H_dual=pipeline["H_dual"],
    )
    if table_to_stdout(args):
        extra = [
            (
                "RANSAC",
                f"{pipeline['ransac']['front_end']}, consensus {pipeline['ransac']['consensus']} at "
                f"{pipeline['ransac']['delta']:g} px, {pipeline['ransac']['status']}",
            ),
            ("removed by RANSAC / dual", f"{counts['ransac']} / {counts['dual']} (scope {run.scope})"),
        ]
        if run.refined is not None:
            extra.append(
                ("BA RMS before / after (px)", f"{fmt(run.refined.rms_before)} / {fmt(run.refined.rms_after)}")
            )
        print(result_table(payload, "correspondences", extra))
        if run.H is not None:
            print("H (x2 ~ H x1, unit Frobenius norm, after bundle adjustment):")
            for row in run.H:
                print("  " + "  ".join(f"{v: .6e}" for v in row))
    print_advice("", run.advice)
    if args.json is not None:
        write_json(args, payload)
    return exit_code([(f"homography {args.file}", payload["status"], payload.get("message", ""))])
