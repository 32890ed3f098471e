"""``dualoutlier sfm``: known-rotation structure and motion from the Oxford dinosaur files or the generic
format (``P.npz`` + ``obs.csv``), one method or all of them side by side (the paper's Table 2)."""

from __future__ import annotations

import time

import numpy as np

from ..io.output import fmt
from ..sfm.readmit import CRITERIA, ReadmitSettings
from ..status import RESULTS
from .arguments import NORMS, positive_float, positive_int
from .backends import check_backend
from .report import (
    EXIT_USAGE,
    CLIError,
    exit_code,
    load,
    log,
    program_progress,
    result_table,
    run_method,
    solver_output_to_stderr,
    table_to_stdout,
    write_json,
)

SFM_METHODS = ("l1-readmit", "l1", "iterated-dual")


def add_parser(sub, common, single) -> None:
    """Register ``sfm``: known-rotation structure and motion (with its own ``--method``: its default is
    ``l1-readmit``, which only known-rotation problems have)."""
    del single
    sfm = sub.add_parser(
        "sfm",
        parents=[common],
        help="known-rotation structure and motion",
        description="Structure and motion with known camera rotations (Q_i = P_i[:, :3]); "
        "unknowns are the points and the camera translations. Input: the Oxford "
        "dinosaur files (--tracks viff.xy --cameras dino_Ps.mat) or the generic "
        "format (--cameras P.npz --observations obs.csv).",
    )
    group = sfm.add_argument_group("method")
    group.add_argument(
        "--method",
        choices=SFM_METHODS,
        default="l1-readmit",
        help="'l1-readmit' (default: Algorithm 2, then the good observations it dropped re-admitted at one certified "
        "x; see the README), 'l1' (Algorithm 2) or 'iterated-dual' (Algorithm 1)",
    )
    group.add_argument(
        "--norm", choices=NORMS, default="linf", help="residual norm: 'linf' (LP, default) or 'l2' (SOCP)"
    )
    group.add_argument(
        "--criterion",
        choices=CRITERIA,
        default=None,
        help="with l1-readmit, what an outlier is: 'least-squares' (default: points and translations fitted to the "
        "kept observations, then every observation within delta there kept) or 'max-residual' (the paper's: any set "
        "that one solution keeps within delta; keeps more mismatches near their point); see the README",
    )
    group.add_argument(
        "--groups",
        type=positive_int,
        default=1,
        metavar="K",
        help="with --method iterated-dual: run its programs on K groups of whole tracks first, each alone, merged "
        "(K -> K // 2) down to one (default 1: Algorithm 1 as the paper states it; see the README)",
    )
    sfm.add_argument(
        "--cameras",
        metavar="PATH",
        help="dino_Ps.mat (with --tracks) or an .npz with key P of shape (C, 3, 4)",
    )
    source = sfm.add_mutually_exclusive_group(required=True)
    source.add_argument("--tracks", metavar="PATH", help="viff.xy: one track per line, x y per view, -1 -1 = missing")
    source.add_argument("--observations", metavar="PATH", help="CSV with header camera,point,u,v")
    source.add_argument(
        "--colmap",
        metavar="MODEL_DIR",
        help="a COLMAP sparse model (cameras, images, points3D as .bin or .txt; the 'colmap' extra): rotations and "
        "intrinsics from its registered images, tracks from its points",
    )
    sfm.add_argument(
        "--out",
        metavar="CLEAN_DIR",
        default=None,
        help="with --colmap: write the cleaned model to CLEAN_DIR (removed observations deleted, poses and points of "
        "the solution; every kept observation reprojects within --delta)",
    )
    sfm.add_argument(
        "--out-format",
        choices=("bin", "txt"),
        default="bin",
        help="with --out: COLMAP's binary (default) or text files",
    )
    sfm.add_argument(
        "--depth-bounds",
        nargs=2,
        type=float,
        default=(0.1, 100.0),
        metavar=("LOWER", "UPPER"),
        help="bounds on every depth, in world units after scaling each camera to a unit q3 (default 0.1 100)",
    )
    sfm.add_argument(
        "--depth-weight",
        type=positive_float,
        default=1.0,
        help="weight of the depth rows relative to the residual rows (default 1)",
    )
    sfm.add_argument(
        "--no-ba",
        action="store_true",
        help="skip the bundle adjustment of cameras and points on the inliers (rms_after_ba is then null)",
    )
    sfm.add_argument(
        "--all-methods",
        action="store_true",
        help="run Algorithm 1, Algorithm 2 and the iterated L-infinity baselines (bisection, Gugat) side by side "
        "(--method is then ignored) and print one table in the form of the paper's Table 2",
    )
    sfm.add_argument(
        "--time-limit",
        type=positive_float,
        default=None,
        metavar="SECONDS",
        help="with --all-methods: wall-time cap per method; a capped method reports the progress it made",
    )


# From this many observations the sfm default for LPs is rcs, below it ipm: where rcs's compile (once per problem
# shape, paid in full by one command-line run) is repaid by its faster iterations (the crossover measured in
# experiments/results/rcs/README.md).
RCS_FROM_OBSERVATIONS = 100_000


def _sfm_backend(args, observations: int):
    """The sfm default is an interior point method: PDHG does not converge on sequences of the dinosaur's size (and
    its exact finish stops at n = 400 unknowns), while the interior point methods solve them several times faster
    than HiGHS or Clarabel. For LPs (``--norm linf``) below ``RCS_FROM_OBSERVATIONS`` observations that is ``ipm``
    (sparse, on the host), from there ``rcs`` (the same method in JAX on the reduced camera system, whose compile is
    repaid there); for SOCPs (``--norm l2``) it is ``rcs`` at every size, the only interior point here that takes
    cones (``exact``, cvxpy + Clarabel, is opt-in). With ``exact``, Algorithm 2's LP uses HiGHS's interior point
    method (no vertex duals are needed, and it is faster there than the simplex)."""
    name = args.backend
    if name is None:
        name = "rcs" if args.norm == "l2" or observations >= RCS_FROM_OBSERVATIONS else "ipm"
    check_backend(name, {args.norm}, known_rotation=True)
    if name == "exact" and args.method in ("l1", "l1-readmit") and args.norm == "linf":
        from ..reference.exact import ExactBackend

        return name, ExactBackend(lp_options=(("solver", "ipm"),))
    return name, name


def _load_data(args):
    """The observations and cameras of ``--tracks`` + ``--cameras`` (the dinosaur's files), of ``--cameras`` +
    ``--observations`` (the generic format) or of ``--colmap``, a text naming them, and the COLMAP model (or None)."""
    from ..io.datasets import load_dinosaur, load_known_rotation

    if args.colmap is not None:
        from ..io.colmap import read_colmap, require_pycolmap

        require_pycolmap()  # a missing extra is exit code 3, not a read error
        model = load(read_colmap, args.colmap)
        if args.out is not None:  # before any work: a rig's images cannot move on their own
            from ..io.colmap import rig_images

            rigged = rig_images(model)
            if rigged:
                raise CLIError(
                    f"{args.colmap}: image {rigged[0]} is in a multi-camera rig; --out cannot "
                    "write its pose on its own (run without --out for the removal alone)"
                )
        return model.data, f"COLMAP model {args.colmap}", model
    if args.cameras is None:
        raise CLIError(f"--{'tracks' if args.tracks is not None else 'observations'} needs --cameras", EXIT_USAGE)
    if args.tracks is not None:
        return load(load_dinosaur, args.tracks, args.cameras), f"{args.tracks} + {args.cameras}", None
    data = load(load_known_rotation, args.cameras, args.observations)
    return data, f"{args.cameras} + {args.observations}", None


def _bundle_adjust(args, data, points, translations, inliers):
    """Bundle adjustment of cameras and points on the inliers, from the known-rotation solution; returns the
    :class:`~dualoutlier_jax.refine.StructureRefineResult` and its wall time in seconds."""
    from ..pipeline import bundle_adjust_known_rotation

    log(args, "  bundle adjustment of cameras and points on the inliers")
    started = time.perf_counter()
    refined = bundle_adjust_known_rotation(
        data.cameras, data.cam_idx, data.point_idx, data.uv, points, translations, inliers
    )
    return refined, time.perf_counter() - started


def _stage_rows(stages) -> tuple:
    """The table rows of ``l1-readmit``'s stages, or of Algorithm 1's grouped phases (none for the paper's methods)."""
    if not stages:
        return ()
    if "groups" in stages:
        phases = "; ".join(f"{p['groups']}: {p['programs']} programs, {p['removed']} removed" for p in stages["groups"])
        return (("groups", phases),)
    rows = (("removed by Algorithm 2", str(stages["algorithm2"]["removed"])),)
    if "readmission" not in stages:  # Algorithm 2 left nothing to start from: nothing re-admitted (see the status)
        return rows
    rows += (("re-admitted", str(stages["readmission"]["readmitted"])),)
    if "least_squares" in stages:
        fit = stages["least_squares"]
        rows += (("least squares: re-admitted / dropped", f"{fit['readmitted']} / {fit['dropped']}"),)
    return rows + (("final removed", str(stages["final"]["removed"])),)


def run(args) -> int:
    from ..problems.fractional import residuals, with_norm
    from ..problems.known_rotation import decode_known_rotation, known_rotation_problem

    if args.criterion is not None and (args.all_methods or args.method != "l1-readmit"):
        raise CLIError("--criterion applies to --method l1-readmit (without --all-methods)", EXIT_USAGE)
    args.criterion = args.criterion or ReadmitSettings.criterion  # l1-readmit's default; the other methods ignore it
    if args.groups != 1 and (args.all_methods or args.method != "iterated-dual"):
        raise CLIError("--groups applies to --method iterated-dual (without --all-methods)", EXIT_USAGE)
    _check_colmap_options(args)
    if args.backend is not None:  # a backend that cannot run fails before the data are read
        check_backend(args.backend, {args.norm}, known_rotation=True)
    data, source, model = _load_data(args)
    backend, solver = _sfm_backend(args, len(data.uv))
    if args.all_methods:
        return _run_sfm_all_methods(args, data, source, backend)
    if args.time_limit is not None:
        raise CLIError("--time-limit needs --all-methods", EXIT_USAGE)
    lower, upper = args.depth_bounds
    n_obs = int(len(data.uv))
    log(
        args,
        f"sfm: {data.cameras.shape[0]} cameras, {n_obs} observations from {source}, method {args.method}, "
        f"norm {args.norm}, delta {args.delta:g} px, backend {backend}",
    )
    problem = known_rotation_problem(
        data.cameras,
        data.cam_idx,
        data.point_idx,
        data.uv,
        args.delta,
        norm=args.norm,
        depth_bounds=(lower, upper),
        depth_weight=args.depth_weight,
    )
    log(args, f"  {problem.n} unknowns")
    if args.method == "l1-readmit":
        from ..sfm import l1_readmit

        with solver_output_to_stderr(args.quiet):
            result = l1_readmit(problem, solver, ReadmitSettings(criterion=args.criterion))
    else:
        options = {"groups": args.groups} if args.groups != 1 else {}
        result = run_method(args, args.method, problem, solver, progress=program_progress(args), **options)
    payload = result.to_dict()
    payload["backend"] = backend
    inliers = np.asarray(result.inliers, bool)
    rms = None
    points = translations = None
    if np.all(np.isfinite(result.x)):
        euclidean = np.asarray(residuals(with_norm(problem, "l2"), result.x))
        if inliers.any():
            rms = float(np.sqrt(np.mean(euclidean[inliers] ** 2)))
        points, translations = (np.asarray(a) for a in decode_known_rotation(problem, result.x))
    rms_after_ba = ba_seconds = None
    solved = None if points is None else np.concatenate([data.cameras[:, :, :3], translations[:, :, None]], axis=2)
    if not args.no_ba and points is not None and inliers.any():
        refined, ba_seconds = _bundle_adjust(args, data, points, translations, inliers)
        rms_after_ba = float(refined.rms_after)
        points, solved = np.asarray(refined.points), np.asarray(refined.cameras)
        payload.update(cameras_after_ba=solved, ba_converged=bool(refined.converged))
    if model is not None and result.status == RESULTS.solver_failed:  # no solution to clean the model at
        payload["colmap"] = {"out": None, "written": False, "message": "not written: the removal failed"}
    elif model is not None:
        payload["colmap"] = _colmap_output(args, model, inliers, solved, points)
    payload.update(
        command="sfm",
        input=source,
        n_measurements=n_obs,
        n_cameras=int(data.cameras.shape[0]),
        n_points=int(np.max(data.point_idx)) + 1,
        depth_bounds=[lower, upper],
        depth_weight=args.depth_weight,
        rms_inliers_at_x=rms,
        rms_after_ba=rms_after_ba,
        ba_seconds=ba_seconds,
        cam_idx=data.cam_idx,
        point_idx=data.point_idx,
        points=points,
        translations=translations,
    )
    if table_to_stdout(args):
        extra = _stage_rows(payload.get("stages")) + (
            ("rms inliers at x (px)", fmt(rms, 4)),
            ("rms after BA (px)", fmt(rms_after_ba, 4) if rms_after_ba is not None else "- (--no-ba)"),
        )
        print(result_table(payload, "observations", extra + _colmap_rows(payload.get("colmap"))))
    if args.json is not None:
        write_json(args, payload)
    outcomes = [(f"sfm {source}", payload["status"], payload["message"])]
    if model is not None and payload["colmap"].get("written", True) and not payload["colmap"]["certified"]:
        outcomes.append((f"sfm {source}: written model", RESULTS.not_certified, payload["colmap"]["message"]))
    return exit_code(outcomes)


def _check_colmap_options(args) -> None:
    if args.colmap is not None and args.cameras is not None:
        raise CLIError("--colmap reads the cameras from the model: drop --cameras", EXIT_USAGE)
    if args.out is not None and args.colmap is None:
        raise CLIError("--out writes a COLMAP model: it needs --colmap", EXIT_USAGE)
    if args.colmap is not None and args.all_methods:
        raise CLIError("--colmap takes one --method (not --all-methods)", EXIT_USAGE)


def _colmap_output(args, model, inliers, cameras, points) -> dict:
    """The ``colmap`` record of the JSON: the model cleaned at the solution (``--out``: written and read back),
    what was removed per image and per point, and whether every kept observation reprojects within delta."""
    from ..io.colmap import clean_model

    if points is None:
        raise CLIError("no finite solution to write the COLMAP model from (see the status)")
    if args.out is not None:
        log(args, f"  writing the cleaned COLMAP model to {args.out}")
    out = args.out
    # The least-squares criterion carries over to the model written: every observation within delta at its solution
    # is kept (re-admitted if the removal had dropped it); the paper's methods keep their own removals.
    readmit = args.method == "l1-readmit" and args.criterion == "least-squares"
    cleaned = clean_model(
        model, inliers, cameras, points, args.delta, out, readmit=readmit, text=args.out_format == "txt"
    )
    removed = ~cleaned.inliers
    image_of = model.image_ids[model.data.cam_idx[removed]]
    point_of = model.point3D_ids[model.data.point_idx[removed]]
    report = cleaned.report
    kept = cleaned.errors[cleaned.inliers]
    max_kept = float(kept.max()) if kept.size else 0.0
    return {
        "out": None if out is None else str(out),
        "certified": cleaned.certified,
        "message": f"every kept observation reprojects within {args.delta:g} px (max {max_kept:.4g} px)"
        if cleaned.certified
        else f"the written model has an observation at {cleaned.max_error_written:.4g} px > {args.delta:g} px",
        "kept": cleaned.inliers,
        "n_kept": int(cleaned.inliers.sum()),
        "n_removed": int(removed.sum()),
        "n_over_delta": int(cleaned.over_delta.sum()),
        "n_readmitted": int(cleaned.readmitted.sum()),
        "n_dropped_with_point": int(cleaned.dropped_with_point.sum()),
        "max_reprojection_error_kept": max_kept,
        "max_reprojection_error_written": cleaned.max_error_written,
        "removed_per_image": _counts(image_of),
        "removed_per_point": _counts(point_of),
        "removed_observations": [[int(i), int(k)] for i, k in zip(image_of, model.point2D_idx[removed])],
        "deleted_points3D": [] if report is None else list(report.deleted_points3D),
        "skipped_images": list(model.skipped_images),
        "skipped_observations": model.skipped_observations,
        "camera_models": sorted(set(model.camera_models)),
        "image_ids": model.image_ids,
        "point3D_ids": model.point3D_ids,
        "point2D_idx": model.point2D_idx,
    }


def _counts(ids) -> dict:
    values, counts = np.unique(np.asarray(ids, np.int64), return_counts=True)
    return {str(int(v)): int(c) for v, c in zip(values, counts)}


def _colmap_rows(record) -> tuple:
    if record is None:
        return ()
    if not record.get("written", True):  # the removal failed
        return (("COLMAP: written", "- (the removal failed)"),)
    return (
        ("COLMAP: beyond delta at the solution", str(record["n_over_delta"])),
        ("COLMAP: re-admitted at the solution", str(record["n_readmitted"])),
        ("COLMAP: removed in the model", str(record["n_removed"])),
        ("COLMAP: skipped images", str(len(record["skipped_images"]))),
        ("COLMAP: written", record["out"] or "- (no --out)"),
    )


SFM_METHOD_LABELS = {
    "l1-readmit": "Algorithm 2 + re-admission",
    "l1": "Algorithm 2 (L1)",
    "iterated-dual": "Algorithm 1 (iterated dual)",
    "linf-bisection": "iterated L-inf (bisection)",
    "linf-gugat": "iterated L-inf (Gugat)",
}


def method_backends(name: str) -> dict:
    """Per-method backends of ``sfm --all-methods``: with ``exact``, HiGHS IPM for Algorithm 2 (no vertex duals
    needed) and dual simplex (vertex duals, Lemma 1's support) for the others; ``pdhg`` for all but Gugat's
    method, whose programs need a lower bound on ``s`` that PDHG does not take: it runs on the exact backend
    (the row's ``backend`` says so; a missing exact extra exits 3 before any work); ``ipm`` for every method
    (its programs near ``gamma*``, degenerate, are certified at delta on the support alone where their interior
    duals fall short: ``algorithms.linf``); ``rcs`` for Algorithms 1 and 2 and ``l1-readmit``, ``ipm`` for the
    baselines."""
    from ..pipeline import METHODS
    from ..reference.exact import ExactBackend

    if name == "ipm":
        return {method: name for method in METHODS}
    if name == "rcs":  # it solves Algorithms 1 and 2's programs; the baselines' min-max programs go to ipm
        return {method: name if method in ("l1", "l1-readmit", "iterated-dual") else "ipm" for method in METHODS}
    if name != "exact":
        return {method: ExactBackend() if method == "linf-gugat" else name for method in METHODS}

    return {
        method: ExactBackend(lp_options=(("solver", "ipm"),)) if method in ("l1", "l1-readmit") else ExactBackend()
        for method in METHODS
    }


def _run_sfm_all_methods(args, data, source: str, backend: str) -> int:
    from ..pipeline import METHODS, compare_methods

    n_obs = int(len(data.uv))
    log(
        args,
        f"sfm: {data.cameras.shape[0]} cameras, {n_obs} observations from {source}, all methods "
        f"({', '.join(METHODS)}), norm {args.norm}, delta {args.delta:g} px, backend {backend}"
        + (f", {args.time_limit:g} s cap per method" if args.time_limit is not None else ""),
    )
    with solver_output_to_stderr(args.quiet):
        table = compare_methods(
            data.cameras,
            data.cam_idx,
            data.point_idx,
            data.uv,
            methods=METHODS,
            backends=method_backends(backend),
            delta=args.delta,
            norm=args.norm,
            depth_bounds=tuple(args.depth_bounds),
            depth_weight=args.depth_weight,
            bundle_adjust=not args.no_ba,
            time_limit=args.time_limit,
            progress=lambda text: log(args, "  " + text),
        )
    payload = {
        "command": "sfm",
        "all_methods": True,
        "input": source,
        "backend": backend,
        "norm": args.norm,
        "delta": args.delta,
        "n_measurements": n_obs,
        "n_cameras": int(data.cameras.shape[0]),
        "n_points": int(np.max(data.point_idx)) + 1,
        "depth_bounds": list(args.depth_bounds),
        "depth_weight": args.depth_weight,
        "time_limit": args.time_limit,
        "all_residuals": table["all_residuals"],
        "rows": table["rows"],
    }
    if table_to_stdout(args):
        print(_sfm_methods_table(table))
    if args.json is not None:
        write_json(args, payload)
    return exit_code((f"sfm {row['method']}", row["status"], row["message"]) for row in table["rows"])


def _sfm_methods_table(table: dict) -> str:
    header = ("method", "removed", "remaining", "RMS after BA (px)", "programs", "time (s)", "status")
    lines = [header]
    first = table["all_residuals"]
    lines.append(("all residuals", "0", str(first["remaining"]), fmt(first["rms_after_ba"], 4), "-", "-", "-"))
    for row in table["rows"]:
        status = row["status"] + (" (capped)" if row["capped"] else "")
        lines.append(
            (
                SFM_METHOD_LABELS.get(row["method"], row["method"]),
                str(row["removed"]),
                str(row["remaining"]),
                fmt(row["rms_after_ba"], 4),
                str(row["programs"]),
                fmt(row["seconds"], 1),
                status,
            )
        )
    widths = [max(len(line[j]) for line in lines) for j in range(len(header))]
    text = [
        "  ".join(cell.ljust(w) if j == 0 else cell.rjust(w) for j, (cell, w) in enumerate(zip(line, widths)))
        for line in lines
    ]
    text.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(text)
