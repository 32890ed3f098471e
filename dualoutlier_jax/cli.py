"""The ``dualoutlier`` command line.

Subcommands (``demo`` is the default when none is given)::

    dualoutlier demo [--reps 3] [--seed 0]            # the paper's Table 1 on synthetic homographies
    dualoutlier homography PAIRS.txt                  # x1 y1 x2 y2 per line, residual in image 2
    dualoutlier sfm --tracks viff.xy --cameras dino_Ps.mat
    dualoutlier sfm --cameras P.npz --observations obs.csv

Results go to stdout (a table), progress lines to stderr, errors to stderr as one line. Exit codes:
0 the run finished (its status says whether it was certified), 1 bad input or an unexpected error, 2 bad
command-line arguments, 3 a missing optional dependency.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

PROG = "dualoutlier"
SUBCOMMANDS = ("demo", "homography", "sfm")
METHODS = ("iterated-dual", "l1")
NORMS = ("linf", "l2")
BACKEND_NAMES = ("exact", "pdhg")

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_MISSING_DEPENDENCY = 3

# Table 1 of Olsson, Eriksson, Hartley (CVPR 2010): averages over 100 synthetic homographies (NOTES section 5).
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


class CLIError(Exception):
    """An error reported to the user as one line on stderr, with an exit code."""

    def __init__(self, message: str, code: int = EXIT_FAILED):
        super().__init__(message)
        self.code = code


class _Parser(argparse.ArgumentParser):
    """argparse that raises instead of printing the usage and exiting, so errors stay one line."""

    def error(self, message):
        raise CLIError(f"{message} (see '{self.prog} --help')", EXIT_USAGE)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _nonnegative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative number, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative number, got {text!r}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def _fraction(text: str) -> float:
    value = _nonnegative_float(text)
    if value > 10:
        raise argparse.ArgumentTypeError(f"expected a fraction of the inliers (0 to 10), got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    common = _Parser(add_help=False)
    group = common.add_argument_group("common options")
    group.add_argument("--delta", type=_positive_float, default=5.0, help="inlier threshold in pixels (default 5)")
    group.add_argument(
        "--backend",
        choices=BACKEND_NAMES,
        default=None,
        help="program solver: 'exact' (cvxpy / HiGHS / Clarabel) or 'pdhg' (JAX); default "
        "'pdhg' when dualoutlier_jax.solvers.pdhg imports, else 'exact'",
    )
    group.add_argument(
        "--json",
        metavar="PATH",
        default=None,
        help="write the results as JSON to PATH ('-' for stdout, instead of the table)",
    )
    group.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    group.add_argument("--seed", type=int, default=0, help="random seed (demo scenes; default 0)")

    single = _Parser(add_help=False)
    group = single.add_argument_group("method")
    group.add_argument(
        "--method",
        choices=METHODS,
        default="l1",
        help="'iterated-dual' (Algorithm 1) or 'l1' (Algorithm 2, one program; default)",
    )
    group.add_argument(
        "--norm", choices=NORMS, default="linf", help="residual norm: 'linf' (LP, default) or 'l2' (SOCP)"
    )

    parser = _Parser(
        prog=PROG,
        description="Outlier removal for multiview geometry by duality (Olsson, Eriksson, Hartley, CVPR 2010). "
        "Without a subcommand, runs 'demo'.",
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="{demo,homography,sfm}", parser_class=_Parser)

    demo = sub.add_parser(
        "demo",
        parents=[common],
        help="the paper's Table 1 on synthetic homographies",
        description="Algorithms 1 and 2 with LP (linf) and SOCP (l2) residuals on a batch of "
        "the paper's synthetic homographies (600 points, 10%% extra outliers, "
        "2 px noise), printed beside the paper's Table 1.",
    )
    demo.add_argument("--reps", type=_positive_int, default=3, help="number of synthetic scenes (default 3)")
    demo.add_argument("--method", choices=METHODS, default=None, help="run only this method (default both)")
    demo.add_argument("--norm", choices=NORMS, default=None, help="run only this norm (default both)")
    demo.add_argument(
        "--points",
        type=_positive_int,
        default=PAPER_SETTINGS["points"],
        help="inlier correspondences per scene (default 600, as in the paper)",
    )
    demo.add_argument(
        "--outlier-fraction",
        type=_fraction,
        default=PAPER_SETTINGS["outlier_fraction"],
        help="extra outliers as a fraction of the points (default 0.1)",
    )
    demo.add_argument(
        "--noise",
        type=_nonnegative_float,
        default=PAPER_SETTINGS["noise"],
        help="Gaussian noise sigma in pixels (default 2)",
    )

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

    sfm = sub.add_parser(
        "sfm",
        parents=[common, single],
        help="known-rotation structure and motion",
        description="Structure and motion with known camera rotations (Q_i = P_i[:, :3]); "
        "unknowns are the points and the camera translations. Input: the Oxford "
        "dinosaur files (--tracks viff.xy --cameras dino_Ps.mat) or the generic "
        "format (--cameras P.npz --observations obs.csv).",
    )
    sfm.add_argument(
        "--cameras",
        required=True,
        metavar="PATH",
        help="dino_Ps.mat (with --tracks) or an .npz with key P of shape (C, 3, 4)",
    )
    source = sfm.add_mutually_exclusive_group(required=True)
    source.add_argument("--tracks", metavar="PATH", help="viff.xy: one track per line, x y per view, -1 -1 = missing")
    source.add_argument("--observations", metavar="PATH", help="CSV with header camera,point,u,v")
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
        type=_positive_float,
        default=1.0,
        help="weight of the depth rows relative to the residual rows (default 1)",
    )
    return parser


# ----------------------------------------------------------------------------------------------------------------
# helpers


def _log(args, message: str) -> None:
    if not args.quiet:
        print(message, file=sys.stderr, flush=True)


@contextlib.contextmanager
def _solver_output_to_stderr(quiet: bool = False):
    """Send anything written to file descriptor 1 (solver banners from C code) to stderr instead (to
    ``os.devnull`` when ``quiet``), so that stdout carries only the results."""
    try:
        fd = sys.__stdout__.fileno() if sys.__stdout__ is not None else 1
        saved = os.dup(fd)
    except (OSError, ValueError, AttributeError):
        yield
        return
    try:
        sys.stdout.flush()
        with contextlib.suppress(Exception):
            sys.__stdout__.flush()
        if quiet:
            with open(os.devnull, "w") as sink:
                os.dup2(sink.fileno(), fd)
        else:
            os.dup2(sys.stderr.fileno() if _has_fileno(sys.stderr) else 2, fd)
        yield
    finally:
        with contextlib.suppress(Exception):
            sys.__stdout__.flush()
        os.dup2(saved, fd)
        os.close(saved)


def _has_fileno(stream) -> bool:
    try:
        stream.fileno()
    except (OSError, ValueError, AttributeError):
        return False
    return True


def pdhg_available() -> tuple[bool, str]:
    """Whether ``dualoutlier_jax.solvers.pdhg`` imports (and why not)."""
    try:
        importlib.import_module("dualoutlier_jax.solvers.pdhg")
    except Exception as error:  # a missing or half-written module: fall back, do not crash
        return False, f"{type(error).__name__}: {error}"
    return True, ""


def _resolve_backend_name(args) -> str:
    if args.backend is not None:
        return args.backend
    ok, _ = pdhg_available()
    return "pdhg" if ok else "exact"


def _check_backend(name: str, norms) -> None:
    """Fail early, with one line, when the chosen backend cannot run here."""
    if name == "exact":
        needed = ["cvxpy"]
        if "linf" in norms:
            needed.append("highspy")
        if "l2" in norms:
            needed.append("clarabel")
        missing = [module for module in needed if importlib.util.find_spec(module) is None]
        if missing:
            raise CLIError(
                f"the exact backend needs {', '.join(missing)}, "
                f"which {'is' if len(missing) == 1 else 'are'} not installed: "
                "pip install 'dualoutlier_jax[test]' (or '.[test]' in a checkout)",
                EXIT_MISSING_DEPENDENCY,
            )
    elif name == "pdhg":
        ok, why = pdhg_available()
        if not ok:
            raise CLIError(f"the pdhg backend is not available ({why}); use --backend exact", EXIT_MISSING_DEPENDENCY)


def _preload_backend(name: str) -> None:
    """Import the solver modules before anything is timed (the exact backend imports them lazily)."""
    modules = ["cvxpy", "highspy", "clarabel", "dualoutlier_jax.reference.exact"] if name == "exact" else []
    modules.append("dualoutlier_jax.solvers.pdhg" if name == "pdhg" else "dualoutlier_jax.algorithms")
    for module in modules:
        with contextlib.suppress(ImportError):
            importlib.import_module(module)


def _json_ready(value):
    """Plain JSON types; non-finite floats become null (strict JSON has no NaN or Infinity)."""
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_ready(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    return value


def _write_json(args, payload: dict) -> None:
    text = json.dumps(_json_ready(payload), indent=1, allow_nan=False)
    if args.json == "-":
        sys.stdout.write(text + "\n")
        return
    path = Path(args.json)
    try:
        path.write_text(text + "\n")
    except OSError as error:
        raise CLIError(f"cannot write {path}: {error.strerror or error}") from None
    _log(args, f"wrote {path}")


def _table_to_stdout(args) -> bool:
    return args.json != "-"


def _run_method(args, method: str, problem, backend: str, progress=None):
    from .algorithms import iterated_dual, l1

    with _solver_output_to_stderr(args.quiet):
        if method == "iterated-dual":
            return iterated_dual(problem, backend, progress=progress)
        return l1(problem, backend)


def _fmt(value, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    value = float(value)
    if not math.isfinite(value):
        return "nan" if math.isnan(value) else "inf"
    return f"{value:.{digits}f}"


def _kv_table(rows) -> str:
    width = max(len(label) for label, _ in rows)
    return "\n".join(f"{label:<{width}}  {text}" for label, text in rows)


# ----------------------------------------------------------------------------------------------------------------
# demo


def _run_demo(args) -> int:
    from .problems.homography import homography_problem
    from .synthetic import paper_homography_scene

    columns = [c for c in DEMO_COLUMNS if (args.method in (None, c[2])) and (args.norm in (None, c[3]))]
    backend = _resolve_backend_name(args)
    _check_backend(backend, {c[3] for c in columns})
    paper_setting = (
        args.points == PAPER_SETTINGS["points"]
        and args.outlier_fraction == PAPER_SETTINGS["outlier_fraction"]
        and args.noise == PAPER_SETTINGS["noise"]
    )
    _log(
        args,
        f"demo: {_scene_text(args)}, delta {args.delta:g} px, backend {backend}",
    )
    _preload_backend(backend)
    runs = {key: [] for key, *_ in columns}
    for rep in range(args.reps):
        seed = args.seed + rep
        scene = paper_homography_scene(
            seed, num_points=args.points, outlier_fraction=args.outlier_fraction, noise_px=args.noise
        )
        planted = np.asarray(scene.is_outlier, bool)
        for key, label, method, norm in columns:
            problem = homography_problem(scene.src, scene.dst, args.delta, norm=norm)
            result = _run_method(args, method, problem, backend)
            record = result.to_dict()
            inliers = np.asarray(result.inliers, bool)
            record.update(
                rep=rep,
                seed=seed,
                column=key,
                n_measurements=int(inliers.size),
                n_planted_outliers=int(planted.sum()),
                n_planted_outliers_removed=int((planted & ~inliers).sum()),
                n_planted_inliers_removed=int((~planted & ~inliers).sum()),
            )
            runs[key].append(record)
            _log(
                args,
                f"  scene {rep + 1}/{args.reps} (seed {seed}) {label}: removed {record['n_removed']}, "
                f"{record['n_solves']} programs, {record['seconds']:.2f} s, {record['status']}",
            )
    summary = {}
    for key, label, method, norm in columns:
        records = runs[key]
        planted_total = sum(r["n_planted_outliers"] for r in records)
        summary[key] = {
            "label": label,
            "method": method,
            "norm": norm,
            "removed": float(np.mean([r["n_removed"] for r in records])),
            "remaining": float(np.mean([r["n_remaining"] for r in records])),
            "programs": float(np.mean([r["n_solves"] for r in records])),
            "seconds": float(np.mean([r["seconds"] for r in records])),
            "outlier_recall": (
                sum(r["n_planted_outliers_removed"] for r in records) / planted_total if planted_total else None
            ),
            "certified": int(sum(r["status"] == "certified" for r in records)),
            "reps": len(records),
            "not_certified": [
                {"seed": r["seed"], "status": r["status"], "message": r["message"]}
                for r in records
                if r["status"] != "certified"
            ],
        }
    payload = {
        "command": "demo",
        "backend": backend,
        "delta": args.delta,
        "reps": args.reps,
        "seed": args.seed,
        "points": args.points,
        "outlier_fraction": args.outlier_fraction,
        "noise": args.noise,
        "summary": summary,
        "paper": {key: PAPER_TABLE1[key] for key, *_ in columns} if paper_setting else None,
        "runs": [record for key, *_ in columns for record in runs[key]],
    }
    if _table_to_stdout(args):
        print(_demo_table(args, backend, columns, summary, paper_setting))
    if args.json is not None:
        _write_json(args, payload)
    return EXIT_OK


def _scene_text(args) -> str:
    outliers = int(round(args.outlier_fraction * args.points))
    noun = "homography" if args.reps == 1 else "homographies"
    return f"{args.reps} synthetic {noun} ({args.points} points + {outliers} outliers, noise {args.noise:g} px)"


def _demo_table(args, backend, columns, summary, paper_setting) -> str:
    cell = 10
    lines = [
        f"Table 1: {_scene_text(args)}, delta = {args.delta:g} px, backend {backend}",
        "",
    ]
    head1 = f"{'':<16}" + "".join(f"{label:^{2 * cell}}" for _, label, *_ in columns)
    head2 = f"{'':<16}" + "".join(f"{'ours':>{cell}}{'paper':>{cell}}" for _ in columns)
    lines += [head1.rstrip(), head2.rstrip()]
    rows = (
        ("removed", "removed", 2),
        ("remaining", "remaining", 2),
        ("programs solved", "programs", 2),
        ("time (s)", "seconds", 3),
    )
    for label, field, digits in rows:
        text = f"{label:<16}"
        for key, *_ in columns:
            paper = PAPER_TABLE1[key][field] if paper_setting else None
            text += f"{_fmt(summary[key][field], digits):>{cell}}{_fmt(paper, 2):>{cell}}"
        lines.append(text.rstrip())
    text = f"{'outlier recall':<16}"
    for key, *_ in columns:
        text += f"{_fmt(summary[key]['outlier_recall'], 3):>{cell}}{'-':>{cell}}"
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
    if not paper_setting:
        lines.append("The paper's numbers are shown only for its setting (600 points, 0.1 outliers, 2 px noise).")
    for key, label, *_ in columns:
        failed = summary[key]["not_certified"]
        if failed:
            statuses = sorted({f["status"] for f in failed})
            first = failed[0]
            lines.append(
                f"{label}: {len(failed)} of {summary[key]['reps']} runs not certified ({', '.join(statuses)}); "
                f"seed {first['seed']}: {_one_line(first['message'])[:160]}"
            )
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------------------------
# homography


def _run_homography(args) -> int:
    from .io.datasets import load_pairs_txt
    from .problems.homography import homography_from_x, homography_problem

    backend = _resolve_backend_name(args)
    _check_backend(backend, {args.norm})
    x1, x2 = _load(load_pairs_txt, args.file)
    _log(
        args,
        f"homography: {len(x1)} correspondences from {args.file}, method {args.method}, norm {args.norm}, "
        f"delta {args.delta:g} px, backend {backend}",
    )
    problem = homography_problem(x1, x2, args.delta, norm=args.norm)
    result = _run_method(args, args.method, problem, backend, progress=_progress(args))
    payload = result.to_dict()
    H = None
    if np.all(np.isfinite(result.x)):
        H = np.asarray(homography_from_x(problem, result.x), dtype=np.float64)
        H = H / np.linalg.norm(H)
    payload.update(
        command="homography", input=str(args.file), n_measurements=len(x1), H=None if H is None else H.tolist()
    )
    if _table_to_stdout(args):
        print(_result_table(payload, "correspondences"))
        if H is not None:
            print("H (x2 ~ H x1, unit Frobenius norm):")
            for row in H:
                print("  " + "  ".join(f"{v: .6e}" for v in row))
    if args.json is not None:
        _write_json(args, payload)
    return EXIT_OK


def _load(loader, *paths):
    """Call a reader; errors it does not phrase itself (a corrupt .mat or .npz) become one line naming the files."""
    try:
        return loader(*paths)
    except Exception as error:  # the readers' own ValueError, or scipy / numpy / zipfile errors on a corrupt file
        message = str(error) or type(error).__name__
        if not any(str(p) in message for p in paths):
            kind = "" if isinstance(error, (OSError, ValueError)) else f"{type(error).__name__}: "
            message = f"cannot read {' / '.join(str(p) for p in paths)}: {kind}{message}"
        raise CLIError(message) from None


def _progress(args):
    if args.quiet:
        return None

    def report(iteration: int, removed: int) -> None:
        print(f"  program {iteration}: {removed} removed so far", file=sys.stderr, flush=True)

    return report


def _result_table(payload: dict, unit: str, extra=()) -> str:
    rows = [
        ("method", f"{payload['method']} ({'Algorithm 1' if payload['method'] == 'iterated-dual' else 'Algorithm 2'})"),
        ("norm", payload["norm"]),
        ("backend", payload["backend"]),
        (unit, str(payload["n_measurements"])),
        ("removed", str(payload["n_removed"])),
        ("remaining", str(payload["n_remaining"])),
        ("programs solved", str(payload["n_solves"])),
        ("time (s)", _fmt(payload["seconds"], 3)),
        ("delta (px)", _fmt(payload["delta"], 4)),
        ("max inlier residual (px)", _fmt(payload["max_inlier_residual"], 4)),
        *extra,
        ("status", payload["status"] + (f": {payload['message']}" if payload["message"] else "")),
    ]
    return _kv_table(rows)


# ----------------------------------------------------------------------------------------------------------------
# sfm


def _run_sfm(args) -> int:
    from .problems.fractional import residuals, with_norm
    from .problems.known_rotation import decode_known_rotation, known_rotation_problem

    backend = _resolve_backend_name(args)
    _check_backend(backend, {args.norm})
    from .io.datasets import load_dinosaur, load_known_rotation

    if args.tracks is not None:
        data = _load(load_dinosaur, args.tracks, args.cameras)
        source = f"{args.tracks} + {args.cameras}"
    else:
        data = _load(load_known_rotation, args.cameras, args.observations)
        source = f"{args.cameras} + {args.observations}"
    lower, upper = args.depth_bounds
    n_obs = int(len(data.uv))
    _log(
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
    _log(args, f"  {problem.n} unknowns")
    result = _run_method(args, args.method, problem, backend, progress=_progress(args))
    payload = result.to_dict()
    inliers = np.asarray(result.inliers, bool)
    rms = None
    points = translations = None
    if np.all(np.isfinite(result.x)):
        euclidean = np.asarray(residuals(with_norm(problem, "l2"), result.x))
        if inliers.any():
            rms = float(np.sqrt(np.mean(euclidean[inliers] ** 2)))
        points, translations = (np.asarray(a) for a in decode_known_rotation(problem, result.x))
    payload.update(
        command="sfm",
        input=source,
        n_measurements=n_obs,
        n_cameras=int(data.cameras.shape[0]),
        n_points=int(np.max(data.point_idx)) + 1,
        depth_bounds=[lower, upper],
        depth_weight=args.depth_weight,
        rms_inliers_at_x=rms,
        rms_after_ba=None,
        cam_idx=data.cam_idx,
        point_idx=data.point_idx,
        points=points,
        translations=translations,
    )
    if _table_to_stdout(args):
        extra = (
            ("rms inliers at x (px)", _fmt(rms, 4)),
            ("rms after BA (px)", "- (bundle adjustment not implemented)"),
        )
        print(_result_table(payload, "observations", extra))
    if args.json is not None:
        _write_json(args, payload)
    return EXIT_OK


# ----------------------------------------------------------------------------------------------------------------
# entry point


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def main(argv=None) -> int:
    """Run the ``dualoutlier`` command line; returns the exit code (never raises for bad input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or (argv[0] not in SUBCOMMANDS and argv[0] not in ("-h", "--help", "--version")):
        argv = ["demo", *argv]
    parser = build_parser()
    started = time.perf_counter()
    try:
        try:
            args = parser.parse_args(argv)
        except SystemExit as stop:  # --help and --version
            return int(stop.code or 0) if not isinstance(stop.code, str) else EXIT_USAGE
        if args.json not in (None, "-") and not Path(args.json).parent.is_dir():
            raise CLIError(f"cannot write {args.json}: no such directory {Path(args.json).parent}")
        runner = {"demo": _run_demo, "homography": _run_homography, "sfm": _run_sfm}[args.command]
        code = runner(args)
        _log(args, f"done in {time.perf_counter() - started:.1f} s")
        return code
    except CLIError as error:
        message, code = str(error), error.code
    except (FileNotFoundError, IsADirectoryError, PermissionError) as error:
        message, code = (f"{error.filename}: {error.strerror}" if error.filename else str(error)), EXIT_FAILED
    except ValueError as error:
        message, code = str(error), EXIT_FAILED
    except ImportError as error:
        message, code = f"missing optional dependency: {error}", EXIT_MISSING_DEPENDENCY
    except BrokenPipeError:  # the reader of stdout went away (``dualoutlier ... | head``): stop quietly
        with contextlib.suppress(OSError, ValueError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        return 141
    except KeyboardInterrupt:
        message, code = "interrupted", 130
    except Exception as error:  # noqa: BLE001 - the CLI reports, it does not dump a traceback
        if os.environ.get("DUALOUTLIER_TRACEBACK"):
            raise
        message = f"unexpected {type(error).__name__}: {error} (set DUALOUTLIER_TRACEBACK=1 for the traceback)"
        code = EXIT_FAILED
    sys.stdout.flush()
    print(f"{PROG}: error: {_one_line(message)}", file=sys.stderr, flush=True)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
