"""The ``dualoutlier`` command line.

Subcommands (``demo`` is the default when none is given)::

    dualoutlier demo [--reps 3] [--seed 0]            # a short Table 1 on synthetic homographies
    dualoutlier table1 [--reps 100] [--out DIR]       # the paper's Table 1 and Figure 2 (right)
    dualoutlier homography PAIRS.txt                  # x1 y1 x2 y2 per line, residual in image 2
    dualoutlier homogr --data DIR [--out DIR]         # the CMP homogr pairs against their ground-truth H
    dualoutlier sfm --tracks viff.xy --cameras dino_Ps.mat
    dualoutlier sfm --cameras P.npz --observations obs.csv
    dualoutlier accuracy ...                          # dualoutlier_jax.accuracy (exit 3 when it does not import)

Results go to stdout (a table), progress lines to stderr (none with ``--quiet``), errors to stderr as one
line. Exit codes: 0 the run finished and every result is certified, 1 bad input or an unexpected error, 2 bad
command-line arguments, 3 a missing optional dependency, 4 the run finished but a result is not certified (a
solver failure, an iteration limit or a failed certificate: one line per such result on stderr; the table and
the JSON are still written).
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

from .cli_support import json_ready as _json_ready
from .cli_support import nonnegative_float as _nonnegative_float
from .cli_support import positive_float as _positive_float
from .cli_support import positive_int as _positive_int
from .cli_support import solver_output_to_stderr as _solver_output_to_stderr

PROG = "dualoutlier"
SUBCOMMANDS = ("demo", "table1", "homography", "homogr", "sfm", "accuracy")
METHODS = ("iterated-dual", "l1")
NORMS = ("linf", "l2")
BACKEND_NAMES = ("exact", "pdhg", "ipm")
NOISE_IN = ("both", "dst")

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_MISSING_DEPENDENCY = 3
EXIT_NOT_CERTIFIED = 4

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


def _fraction(text: str) -> float:
    value = _nonnegative_float(text)
    if value > 10:
        raise argparse.ArgumentTypeError(f"expected a fraction of the inliers (0 to 10), got {text!r}")
    return value


def _add_table1_arguments(parser, default_reps: int) -> None:
    parser.add_argument(
        "--reps", type=_positive_int, default=default_reps, help=f"number of synthetic scenes (default {default_reps})"
    )
    parser.add_argument("--method", choices=METHODS, default=None, help="run only this method (default both)")
    parser.add_argument("--norm", choices=NORMS, default=None, help="run only this norm (default both)")
    parser.add_argument(
        "--points",
        type=_positive_int,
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
        type=_nonnegative_float,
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
    _add_out_arguments(parser, "table1.json, table1.csv, table1_runs.csv, table1.md, fig2_histogram.png")


def _add_out_arguments(parser, files: str) -> None:
    parser.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help=f"write {files} and manifest.json (versions, machine, parameters) to DIR (created if needed)",
    )
    parser.add_argument("--no-plots", action="store_true", help="with --out: do not draw the PNGs (no matplotlib)")


RANSAC_SCOPES = ("consensus", "all")
RANSAC_FRONT_ENDS = ("jax", "opencv")


def _add_ransac_arguments(parser) -> None:
    group = parser.add_argument_group("RANSAC front end (dualoutlier_jax.ransac_pipeline)")
    group.add_argument(
        "--ransac",
        action="store_true",
        help="run RANSAC first, then the dual method, then bundle adjustment; the JSON labels each measurement "
        "with the stage that removed it ('ransac', 'dual') or 'kept'",
    )
    group.add_argument(
        "--ransac-scope",
        choices=RANSAC_SCOPES,
        default="consensus",
        help="with --ransac: the dual method runs over RANSAC's consensus set (default) or all measurements",
    )
    group.add_argument(
        "--ransac-delta",
        type=_positive_float,
        default=None,
        metavar="PX",
        help="with --ransac: RANSAC's threshold, >= --delta (default 2 x --delta; at --delta itself the dual "
        "stage has nothing to remove)",
    )
    group.add_argument(
        "--ransac-iterations",
        type=_positive_int,
        default=10_000,
        metavar="N",
        help="with --ransac: at most N minimal samples (default 10000; fewer when the confidence 0.999 is reached)",
    )
    group.add_argument(
        "--ransac-front-end",
        choices=RANSAC_FRONT_ENDS,
        default="jax",
        help="with --ransac: batched JAX RANSAC (default) or OpenCV's USAC_MAGSAC (the 'opencv' extra)",
    )


def build_parser() -> argparse.ArgumentParser:
    common = _Parser(add_help=False)
    group = common.add_argument_group("common options")
    group.add_argument("--delta", type=_positive_float, default=5.0, help="inlier threshold in pixels (default 5)")
    group.add_argument(
        "--backend",
        choices=BACKEND_NAMES,
        default=None,
        help="program solver: 'exact' (cvxpy / HiGHS / Clarabel), 'pdhg' (JAX) or 'ipm' (sparse interior point, "
        "LPs only: --norm linf); default 'pdhg' when dualoutlier_jax.solvers.pdhg imports, else 'exact' "
        "(sfm: 'ipm' for --norm linf)",
    )
    group.add_argument(
        "--json",
        metavar="PATH",
        default=None,
        help="write the results as JSON to PATH ('-' for stdout, instead of the table)",
    )
    group.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    group.add_argument(
        "--seed", type=int, default=0, help="random seed (synthetic scenes; recorded in every manifest; default 0)"
    )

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
    sub = parser.add_subparsers(dest="command", metavar="{" + ",".join(SUBCOMMANDS) + "}", parser_class=_Parser)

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
    _add_ransac_arguments(homography)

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
        type=_positive_float,
        default=5.0,
        help="a match is correct when ||xA - H_gt xB|| <= this many pixels (default 5)",
    )
    homogr.add_argument(
        "--plot-scene", metavar="NAME", default=None, help="scene drawn as <NAME>_matches.png (default: the first)"
    )
    _add_out_arguments(homogr, "homogr.json, homogr.csv, homogr.md, <scene>_matches.png")
    _add_ransac_arguments(homogr)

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
        type=_positive_float,
        default=None,
        metavar="SECONDS",
        help="with --all-methods: wall-time cap per method; a capped method reports the progress it made",
    )

    module, _ = accuracy_module()
    accuracy = sub.add_parser(
        "accuracy",
        help="the accuracy study (dualoutlier_jax.accuracy)",
        description="The accuracy study of dualoutlier_jax.accuracy (its own options below).",
    )
    if module is not None:
        module.add_arguments(accuracy)
    return parser


def accuracy_module():
    """``(dualoutlier_jax.accuracy, "")`` when it imports and its ``add_arguments`` accepts a parser, else
    ``(None, why)``; the ``accuracy`` subcommand then exits with code 3."""
    try:
        module = importlib.import_module("dualoutlier_jax.accuracy")
        if not (callable(getattr(module, "add_arguments", None)) and callable(getattr(module, "run", None))):
            return None, "it has no add_arguments(parser) and run(args)"
        module.add_arguments(_Parser(prog=f"{PROG} accuracy"))  # a scratch parser: fail here, not in build_parser
    except Exception as error:  # a missing or half-written module must not break the other subcommands
        return None, f"{type(error).__name__}: {error}"
    return module, ""


# ----------------------------------------------------------------------------------------------------------------
# helpers


def _log(args, message: str) -> None:
    if not args.quiet:
        print(message, file=sys.stderr, flush=True)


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


def _exact_missing(norms) -> list[str]:
    """The modules the exact backend needs for programs of ``norms`` that are not installed."""
    needed = ["cvxpy"] + (["highspy"] if "linf" in norms else []) + (["clarabel"] if "l2" in norms else [])
    return [module for module in needed if importlib.util.find_spec(module) is None]


def _check_backend(name: str, norms) -> None:
    """Fail early, with one line, when the chosen backend cannot run here."""
    if name == "exact":
        missing = _exact_missing(norms)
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
    elif name == "ipm" and "l2" in norms:
        raise CLIError("--backend ipm solves LPs only; use --norm linf, or --backend pdhg / exact for --norm l2")


def _preload_backend(name: str) -> None:
    """Import the solver modules before anything is timed (the exact backend imports them lazily)."""
    modules = ["cvxpy", "highspy", "clarabel", "dualoutlier_jax.reference.exact"] if name == "exact" else []
    modules.append(
        {"pdhg": "dualoutlier_jax.solvers.pdhg", "ipm": "dualoutlier_jax.solvers.ipm"}.get(
            name, "dualoutlier_jax.algorithms"
        )
    )
    for module in modules:
        with contextlib.suppress(ImportError):
            importlib.import_module(module)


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


def _exit_code(results) -> int:
    """``EXIT_OK`` when every ``(label, status, message)`` of the run is ``certified``; otherwise one line per
    failure on stderr (the first five, then a count) and ``EXIT_NOT_CERTIFIED``. Called after the outputs
    are written, so a failed run still leaves its table and JSON."""
    failed = [(label, status, message) for label, status, message in results if status != "certified"]
    if not failed:
        return EXIT_OK
    for label, status, message in failed[:5]:
        detail = f": {_one_line(message)}" if message else ""
        print(f"{PROG}: error: {label}: not certified ({status}){detail}", file=sys.stderr, flush=True)
    if len(failed) > 5:
        print(f"{PROG}: error: ... and {len(failed) - 5} more runs not certified", file=sys.stderr, flush=True)
    return EXIT_NOT_CERTIFIED


def _run_method(args, method: str, problem, backend: str, progress=None):
    from .algorithms.entry import remove_outliers

    with _solver_output_to_stderr(args.quiet):
        return remove_outliers(problem, method, backend, progress=progress)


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
# progress, output folders, manifests


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def _duration(seconds: float) -> str:
    seconds = max(0.0, float(seconds))
    if seconds < 60:
        return f"{seconds:.0f}s"
    minutes, seconds = divmod(int(round(seconds)), 60)
    if minutes < 60:
        return f"{minutes}m{seconds:02d}s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m"


class _Progress:
    """A minimal progress line on stderr (no dependency): ``label done/total ... [elapsed, ETA]``.

    On a terminal one line is rewritten in place, with transient notes (Algorithm 1's programs) between
    steps; otherwise every step prints a full line and notes are dropped. Nothing with ``--quiet``.
    """

    def __init__(self, args, total: int, label: str):
        self.enabled = not args.quiet
        self.tty = _isatty(sys.stderr)
        self.total = int(total)
        self.label = label
        self.done = 0
        self.started = time.perf_counter()
        self._dirty = False

    def _status(self) -> str:
        elapsed = time.perf_counter() - self.started
        text = f"[{_duration(elapsed)} elapsed"
        if 0 < self.done < self.total:
            text += f", ETA {_duration(elapsed / self.done * (self.total - self.done))}"
        return text + "]"

    def note(self, text: str) -> None:
        """A transient update within the current step (terminal only)."""
        if self.enabled and self.tty:
            sys.stderr.write(f"\r\x1b[K{self.label} {self.done + 1}/{self.total} {text}")
            sys.stderr.flush()
            self._dirty = True

    def advance(self, text: str) -> None:
        self.done += 1
        if not self.enabled:
            return
        line = f"{self.label} {self.done}/{self.total} {text} {self._status()}"
        if self.tty:
            sys.stderr.write(f"\r\x1b[K{line}" + ("\n" if self.done >= self.total else ""))
            self._dirty = self.done < self.total
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled and self.tty and self._dirty:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self._dirty = False


def _out_dir(args) -> Path | None:
    if getattr(args, "out", None) is None:
        return None
    path = Path(args.out)
    if path.exists() and not path.is_dir():
        raise CLIError(f"cannot write to {path}: it is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise CLIError(f"cannot create {path}: {error.strerror or error}") from None
    return path


def _wants_plots(args) -> bool:
    return getattr(args, "out", None) is not None and not getattr(args, "no_plots", False)


def _check_matplotlib() -> None:
    if importlib.util.find_spec("matplotlib") is None:
        raise CLIError(
            "the plots need matplotlib, which is not installed: pip install 'dualoutlier_jax[bench]' "
            "(or run with --no-plots)",
            EXIT_MISSING_DEPENDENCY,
        )


def _write_text(path: Path, text: str) -> Path:
    try:
        path.write_text(text)
    except OSError as error:
        raise CLIError(f"cannot write {path}: {error.strerror or error}") from None
    return path


def _write_json_file(path: Path, payload: dict) -> Path:
    return _write_text(path, json.dumps(_json_ready(payload), indent=1, allow_nan=False) + "\n")


def _write_csv(path: Path, header, rows) -> Path:
    import csv
    import io

    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow(["" if v is None else (_fmt(v, 6) if isinstance(v, float) else v) for v in row])
    return _write_text(path, buffer.getvalue())


def _versions() -> dict:
    from importlib import metadata

    names = (
        "dualoutlier_jax",
        "jax",
        "jaxlib",
        "numpy",
        "scipy",
        "equinox",
        "cvxpy",
        "highspy",
        "clarabel",
        "matplotlib",
    )
    versions = {"python": sys.version.split()[0]}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def _machine() -> dict:
    import platform

    info = {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor() or None,
        "cpu_count": os.cpu_count(),
    }
    with contextlib.suppress(Exception):
        import jax

        info["jax_backend"] = jax.default_backend()
        info["jax_devices"] = [str(d) for d in jax.devices()]
    return info


def _git() -> dict:
    import subprocess

    root = Path(__file__).resolve().parent.parent
    info = {"commit": None, "dirty": None}
    with contextlib.suppress(Exception):
        run = lambda *cmd: subprocess.run(  # noqa: E731
            ["git", "-C", str(root), *cmd], capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        info["commit"] = run("rev-parse", "HEAD") or None
        info["dirty"] = bool(run("status", "--porcelain", "--untracked-files=no"))
    return info


def _write_manifest(args, out: Path, files, started_at: float, seconds: float) -> Path:
    """``manifest.json``: the command, every parameter, versions, machine, git state and the files written."""
    import datetime
    import hashlib
    import shlex

    argv = getattr(args, "argv", None) or []
    parameters = {k: v for k, v in vars(args).items() if k != "argv"}
    manifest = {
        "command": shlex.join([PROG, *argv]),
        "argv": argv,
        "subcommand": args.command,
        "parameters": parameters,
        "started": datetime.datetime.fromtimestamp(started_at, datetime.timezone.utc).isoformat(timespec="seconds"),
        "seconds": seconds,
        "versions": _versions(),
        "machine": _machine(),
        "git": _git(),
        "files": {
            Path(f).name: {"bytes": Path(f).stat().st_size, "sha256": hashlib.sha256(Path(f).read_bytes()).hexdigest()}
            for f in files
        },
    }
    path = _write_json_file(out / "manifest.json", manifest)
    _log(args, f"wrote {len(files) + 1} files to {out}")
    return path


# ----------------------------------------------------------------------------------------------------------------
# demo and table1 (the paper's Table 1 and Figure 2, right)


def _run_table1(args) -> int:
    from .problems.homography import homography_problem
    from .synthetic import paper_homography_scene

    started_at, started = time.time(), time.perf_counter()
    columns = [c for c in DEMO_COLUMNS if (args.method in (None, c[2])) and (args.norm in (None, c[3]))]
    backend = _resolve_backend_name(args)
    _check_backend(backend, {c[3] for c in columns})
    plots = _wants_plots(args) and any(method == "iterated-dual" for _, _, method, _ in columns)
    if plots:
        _check_matplotlib()
    out = _out_dir(args)
    paper_setting = _paper_setting(args)
    _log(args, f"{args.command}: {_scene_text(args)}, delta {args.delta:g} px, backend {backend}")
    _preload_backend(backend)
    runs = {key: [] for key, *_ in columns}
    bar = _Progress(args, args.reps, "scene")
    for rep in range(args.reps):
        seed = args.seed + rep
        scene = paper_homography_scene(
            seed,
            num_points=args.points,
            outlier_fraction=args.outlier_fraction,
            noise_px=args.noise,
            noise_in=args.noise_in,
        )
        planted = np.asarray(scene.is_outlier, bool)
        done = []
        for key, label, method, norm in columns:
            problem = homography_problem(scene.src, scene.dst, args.delta, norm=norm)

            def note(iteration, removed, label=label, seed=seed):
                bar.note(f"(seed {seed}) {label}: program {iteration}, {removed} removed")

            result = _run_method(args, method, problem, backend, progress=note)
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
                removed_per_iteration_sizes=[len(r) for r in record["removed_per_iteration"]],
            )
            runs[key].append(record)
            flag = "" if record["status"] == "certified" else f" {record['status']}"
            done.append(f"{label} {record['n_removed']}/{record['n_solves']}/{record['seconds']:.2f}s{flag}")
        bar.advance(f"(seed {seed}) removed/programs/time: " + ", ".join(done))
    bar.close()
    summary = {key: _column_summary(runs[key], label, method, norm) for key, label, method, norm in columns}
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
        "paper": {key: PAPER_TABLE1[key] for key, *_ in columns} if paper_setting else None,
        "runs": [record for key, *_ in columns for record in runs[key]],
    }
    if _table_to_stdout(args):
        print(_table1_text(args, backend, columns, summary, paper_setting))
    if args.json is not None:
        _write_json(args, payload)
    if out is not None:
        files = _write_table1_files(args, out, backend, columns, payload, paper_setting, plots)
        _write_manifest(args, out, files, started_at, time.perf_counter() - started)
    return _exit_code((f"{r['column']} seed {r['seed']}", r["status"], r["message"]) for r in payload["runs"])


def _paper_setting(args) -> bool:
    return (
        args.points == PAPER_SETTINGS["points"]
        and args.outlier_fraction == PAPER_SETTINGS["outlier_fraction"]
        and args.noise == PAPER_SETTINGS["noise"]
    )


def _column_summary(records, label, method, norm) -> dict:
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
        "certified": int(sum(r["status"] == "certified" for r in records)),
        "reps": len(records),
        "removed_per_iteration_histogram": histogram,
        "max_removed_per_iteration": int(max(sizes)) if sizes else None,
        "not_certified": [
            {"seed": r["seed"], "status": r["status"], "message": r["message"]}
            for r in records
            if r["status"] != "certified"
        ],
    }


def _scene_text(args) -> str:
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


def _table1_text(args, backend, columns, summary, paper_setting) -> str:
    cell = 10
    lines = [
        f"Table 1: {_scene_text(args)}, delta = {args.delta:g} px, backend {backend}",
        "",
    ]
    head1 = f"{'':<16}" + "".join(f"{label:^{2 * cell}}" for _, label, *_ in columns)
    head2 = f"{'':<16}" + "".join(f"{'ours':>{cell}}{'paper':>{cell}}" for _ in columns)
    lines += [head1.rstrip(), head2.rstrip()]
    for label, field, digits in TABLE1_ROWS:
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
                f"seed {first['seed']}: {_one_line(first['message'])[:160]}"
            )
    return "\n".join(lines)


def _table1_markdown(args, backend, columns, summary, paper_setting) -> str:
    head = ["", *[f"{label} {who}" for _, label, *_ in columns for who in ("(ours)", "(paper)")]]
    lines = [
        f"Table 1: {_scene_text(args)}, delta = {args.delta:g} px, backend `{backend}`, seeds "
        f"{args.seed}-{args.seed + args.reps - 1}; means per scene.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|",
    ]
    for label, field, digits in TABLE1_ROWS:
        cells = [label]
        for key, *_ in columns:
            cells += [_fmt(summary[key][field], digits), _fmt(PAPER_TABLE1[key][field] if paper_setting else None, 2)]
        lines.append("| " + " | ".join(cells) + " |")
    for label, field, digits in (
        ("planted inliers removed", "planted_inliers_removed", 2),
        ("outlier recall", "outlier_recall", 3),
    ):
        cells = [label]
        for key, *_ in columns:
            cells += [_fmt(summary[key][field], digits), "-"]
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


def _write_table1_files(args, out, backend, columns, payload, paper_setting, plots) -> list[Path]:
    summary = payload["summary"]
    bulky = ("inliers", "x", "removed_per_iteration", "certificates")
    compact = dict(payload, runs=[{k: v for k, v in r.items() if k not in bulky} for r in payload["runs"]])
    files = [_write_json_file(out / "table1.json", compact)]
    fields = ("removed", "remaining", "programs", "seconds")
    files.append(
        _write_csv(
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
        _write_csv(
            out / "table1_runs.csv",
            ["column", "rep", "seed", *run_fields],
            [[r["column"], r["rep"], r["seed"], *[r[f] for f in run_fields]] for r in payload["runs"]],
        )
    )
    files.append(_write_text(out / "table1.md", _table1_markdown(args, backend, columns, summary, paper_setting)))
    if plots:
        from .plots import removed_per_iteration_histogram

        histograms = {
            summary[key]["label"]: summary[key]["removed_per_iteration_histogram"]
            for key, *_ in columns
            if summary[key]["method"] == "iterated-dual"
        }
        files.append(
            removed_per_iteration_histogram(
                out / "fig2_histogram.png", histograms, title=f"{_scene_text(args)}, delta {args.delta:g} px"
            )
        )
    return files


# ----------------------------------------------------------------------------------------------------------------
# homography


def _run_homography(args) -> int:
    from .io.datasets import load_pairs_txt
    from .problems.homography import homography_from_x, homography_problem

    backend = _resolve_backend_name(args)
    _check_backend(backend, {args.norm})
    x1, x2 = _load(load_pairs_txt, args.file)
    if args.ransac:
        return _run_homography_ransac(args, x1, x2, backend)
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
    _print_advice("", result.advice)
    if args.json is not None:
        _write_json(args, payload)
    return _exit_code([(f"homography {args.file}", payload["status"], payload["message"])])


def _ransac_pipeline(args, src, dst, method: str, backend: str, bundle_adjust: bool = True):
    """:func:`~dualoutlier_jax.ransac_pipeline.ransac_homography_pipeline` with the command's options."""
    from .ransac_pipeline import ransac_homography_pipeline

    if args.ransac_delta is not None and args.ransac_delta < args.delta:
        raise CLIError(f"--ransac-delta {args.ransac_delta:g} must be >= --delta {args.delta:g}", EXIT_USAGE)
    with _solver_output_to_stderr(args.quiet):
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


def _print_advice(label: str, advice) -> None:
    """Advice where the data is out of a method's range: always on stderr (``--quiet`` too)."""
    for line in advice:
        print(f"{PROG}: warning: {label}{line}", file=sys.stderr, flush=True)


def _run_homography_ransac(args, x1, x2, backend: str) -> int:
    _log(
        args,
        f"homography: {len(x1)} correspondences from {args.file}, RANSAC ({args.ransac_front_end}, scope "
        f"{args.ransac_scope}) then method {args.method}, norm {args.norm}, delta {args.delta:g} px, "
        f"backend {backend}",
    )
    run = _ransac_pipeline(args, x1, x2, args.method, backend)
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
        status=run.status,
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
    if _table_to_stdout(args):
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
                ("BA RMS before / after (px)", f"{_fmt(run.refined.rms_before)} / {_fmt(run.refined.rms_after)}")
            )
        print(_result_table(payload, "correspondences", extra))
        if run.H is not None:
            print("H (x2 ~ H x1, unit Frobenius norm, after bundle adjustment):")
            for row in run.H:
                print("  " + "  ".join(f"{v: .6e}" for v in row))
    _print_advice("", run.advice)
    if args.json is not None:
        _write_json(args, payload)
    return _exit_code([(f"homography {args.file}", payload["status"], payload.get("message", ""))])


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
# homogr (real pairs with a ground-truth H)

HOMOGR_METHODS = (("iterated-dual", "Alg.1"), ("l1", "Alg.2"))
HOMOGR_RANSAC_METHODS = (("ransac", "RANSAC"), ("ransac+iterated-dual", "R+Alg.1"), ("ransac+l1", "R+Alg.2"))


class _StatusValue:
    def __init__(self, value: str):
        self.value = value


class _HomogrRansacRun:
    """The fields of an :class:`OutlierRemovalResult` that the homogr table reads, for RANSAC alone (at
    ``--delta``, its set checked by its residuals) or a RANSAC pipeline run."""

    def __init__(self, inliers, n_solves, seconds, max_residual, status, message, advice, stage, removed_by_ransac):
        self.inliers, self.n_solves, self.seconds = inliers, n_solves, seconds
        self.max_inlier_residual, self.message, self.advice = max_residual, message, advice
        self.status = _StatusValue(status)
        self.stage, self.removed_by_ransac = stage, removed_by_ransac


def _homogr_ransac_method(args, method: str, src, dst, problem, backend: str) -> _HomogrRansacRun:
    """One --ransac column of homogr: ``"ransac"`` alone at --delta, or the pipeline with Algorithm 1 or 2."""
    from .problems.fractional import residuals
    from .ransac import ransac_homography
    from .solvers.certificates import certify_feasible

    if method == "ransac":
        start = time.perf_counter()
        if args.ransac_front_end == "opencv":
            from .problems.homography import x_from_homography
            from .ransac import opencv_homography

            H, _ = opencv_homography(src, dst, args.delta, max_hypotheses=args.ransac_iterations)
            x = np.full(problem.n, np.nan) if H is None else np.asarray(x_from_homography(problem, H))
            about = "OpenCV USAC_MAGSAC" + (" found no model" if H is None else "")
        else:
            result, _ = ransac_homography(
                src, dst, args.delta, norm=args.norm, seed=args.seed, max_hypotheses=args.ransac_iterations
            )
            x = np.asarray(result.x)
            about = f"RANSAC {result.status_name}, {int(result.num_hypotheses)} hypotheses"
        res = np.asarray(residuals(problem, x))
        kept = np.asarray(problem.mask, bool) & (res <= float(problem.delta_user))
        check = certify_feasible(problem, kept, x)
        return _HomogrRansacRun(
            kept,
            0,
            time.perf_counter() - start,
            float(res[kept].max(initial=0.0)),
            "certified" if check.valid else "not_certified",
            about,
            [],
            None,
            int((~kept).sum()),
        )
    run = _ransac_pipeline(args, src, dst, method.split("+", 1)[1], backend)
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


def _run_homogr(args) -> int:
    from .io.datasets import load_homogr_model, load_homogr_pair
    from .problems.homography import homography_problem, transfer

    started_at, started = time.time(), time.perf_counter()
    data, scenes = _homogr_scenes(args)
    backend = _resolve_backend_name(args)
    _check_backend(backend, {args.norm})
    plots = _wants_plots(args)
    if plots:
        _check_matplotlib()
    out = _out_dir(args)
    plot_scene = args.plot_scene or scenes[0]
    methods = HOMOGR_RANSAC_METHODS if args.ransac else HOMOGR_METHODS
    _log(
        args,
        f"homogr: {len(scenes)} pairs from {data}, "
        f"{'RANSAC, RANSAC + Algorithms 1 and 2' if args.ransac else 'Algorithms 1 and 2'}, "
        f"norm {args.norm}, delta {args.delta:g} px, "
        f"ground truth within {args.gt_threshold:g} px, backend {backend}",
    )
    _preload_backend(backend)
    records, drawn = [], {}
    bar = _Progress(args, len(scenes), "pair")
    for scene in scenes:
        xA, xB, is_gt = _load(load_homogr_pair, data / f"{scene}_pts.txt")
        H_gt = _load(load_homogr_model, data / f"{scene}_model.txt")
        xA, xB = xA[~is_gt], xB[~is_gt]
        xB_in_A = transfer(H_gt, xB)
        gt_error = np.linalg.norm(xA - xB_in_A, axis=1)
        gt_error = np.where(np.isfinite(gt_error), gt_error, np.inf)
        correct = gt_error <= args.gt_threshold
        base = {"scene": scene, "tentative": int(len(xA)), "correct": int(correct.sum())}
        try:
            problem = homography_problem(xB, xA, args.delta, norm=args.norm)  # dst = xA ~ H src = xB
        except ValueError as error:
            for method, label in methods:
                records.append(dict(base, method=method, label=label, status="input_rejected", message=str(error)))
            bar.advance(f"{scene}: rejected ({_one_line(error)[:80]})")
            continue
        done, kept_masks = [], {}
        for method, label in methods:

            def note(iteration, removed, label=label, scene=scene):
                bar.note(f"{scene} {label}: program {iteration}, {removed} removed")

            if args.ransac:
                result = _homogr_ransac_method(args, method, xB, xA, problem, backend)
            else:
                result = _run_method(args, method, problem, backend, progress=note)
            _print_advice(f"{scene} {label}: ", result.advice)
            kept = np.asarray(result.inliers, bool)
            kept_masks[f"{label} ({method}), kept {int(kept.sum())}"] = kept
            kept_errors = gt_error[kept]
            record = dict(
                base,
                method=method,
                label=label,
                kept=int(kept.sum()),
                kept_correct=int((kept & correct).sum()),
                kept_wrong=int((kept & ~correct).sum()),
                removed_correct=int((~kept & correct).sum()),
                removed_wrong=int((~kept & ~correct).sum()),
                kept_gt_error_median=float(np.median(kept_errors)) if kept.any() else None,
                kept_gt_error_max=float(np.max(kept_errors)) if kept.any() else None,
                n_solves=int(result.n_solves),
                seconds=float(result.seconds),
                max_inlier_residual=float(result.max_inlier_residual),
                status=result.status.value,
                message=result.message,
                inliers=kept,
                gt_error=gt_error,
            )
            if args.ransac:
                record.update(stage=result.stage, removed_by_ransac=result.removed_by_ransac)
            records.append(record)
            done.append(f"{label} kept {record['kept']} ({record['kept_wrong']} wrong)")
        if plots and scene == plot_scene:
            drawn = {"scene": scene, "xA": xA, "xB_in_A": xB_in_A, "correct": correct, "kept": kept_masks}
        bar.advance(f"{scene}: {base['tentative']} tentative, {base['correct']} correct; " + ", ".join(done))
    bar.close()
    summary = {}
    for method, label in methods:
        rows = [r for r in records if r["method"] == method and "kept" in r]
        summary[method] = {"label": label, "pairs": len(rows)}
        for field in ("tentative", "correct", "kept", "kept_correct", "kept_wrong", "removed_correct"):
            summary[method][field] = int(sum(r[field] for r in rows))
        summary[method]["certified"] = int(sum(r["status"] == "certified" for r in rows))
        summary[method]["seconds"] = float(sum(r["seconds"] for r in rows))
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
    if _table_to_stdout(args):
        print(_homogr_text(payload))
    if args.json is not None:
        _write_json(args, payload)
    if out is not None:
        files = [_write_json_file(out / "homogr.json", payload)]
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
            _write_csv(
                out / "homogr.csv",
                ["scene", "method", *fields],
                [[r["scene"], r["method"], *[r.get(f) for f in fields]] for r in records],
            )
        )
        files.append(_write_text(out / "homogr.md", _homogr_markdown(payload)))
        if drawn:
            from .plots import homogr_matches

            files.append(
                homogr_matches(
                    out / f"{drawn['scene']}_matches.png",
                    drawn["scene"],
                    drawn["xA"],
                    drawn["xB_in_A"],
                    drawn["correct"],
                    drawn["kept"],
                    args.gt_threshold,
                )
            )
        _write_manifest(args, out, files, started_at, time.perf_counter() - started)
    return _exit_code((f"{r['scene']} {r['method']}", r["status"], r["message"]) for r in records if "status" in r)


HOMOGR_CELLS = (
    ("kept", "kept"),
    ("correct kept", "kept_correct"),
    ("wrong kept", "kept_wrong"),
    ("correct removed", "removed_correct"),
)
HOMOGR_SHORT = {"kept": "kept", "kept_correct": "ok", "kept_wrong": "wrong", "removed_correct": "ok-removed"}


def _homogr_rows(payload):
    """``(scene, tentative, correct, {method: record})`` per pair, in run order."""
    order, by_scene = [], {}
    for r in payload["pairs"]:
        if r["scene"] not in by_scene:
            order.append(r["scene"])
            by_scene[r["scene"]] = {}
        by_scene[r["scene"]][r["method"]] = r
    for scene in order:
        first = next(iter(by_scene[scene].values()))
        yield scene, first["tentative"], first["correct"], by_scene[scene]


def _homogr_cell(record, field):
    if "kept" not in record:
        return "-"
    text = str(record[field])
    if field == "kept" and record["status"] != "certified":
        text += "*"
    return text


def _homogr_text(payload) -> str:
    labelled = payload.get("methods", HOMOGR_METHODS)
    methods = [m for m, _ in labelled]
    head = ["scene", "tentative", "correct"] + [
        f"{lab} {HOMOGR_SHORT[field]}" for _, lab in labelled for _, field in HOMOGR_CELLS
    ]
    rows = []
    for scene, tentative, correct, recs in _homogr_rows(payload):
        rows.append(
            [scene, str(tentative), str(correct)] + [_homogr_cell(recs[m], f) for m in methods for _, f in HOMOGR_CELLS]
        )
    total = ["total", str(payload["summary"][methods[0]]["tentative"]), str(payload["summary"][methods[0]]["correct"])]
    total += [str(payload["summary"][m][f]) for m in methods for _, f in HOMOGR_CELLS]
    rows.append(total)
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    fmt = lambda cells: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))
    lines = [
        f"homogr: {len(rows) - 1} pairs, norm {payload['norm']}, delta {payload['delta']:g} px, backend "
        f"{payload['backend']}; correct = within {payload['gt_threshold']:g} px of the ground-truth H",
        "",
        fmt(head).rstrip(),
        *[fmt(r).rstrip() for r in rows],
        "",
        "kept: matches an algorithm keeps (* = run not certified); ok / wrong: kept matches within / beyond the",
        "threshold of x_A ~ H_gt x_B; ok-removed: correct matches the algorithm removed.",
    ]
    for r in payload["pairs"]:
        if r["status"] != "certified":
            lines.append(f"{r['scene']} {r['label']}: {r['status']}: {_one_line(r['message'])[:160]}")
    return "\n".join(lines)


def _homogr_markdown(payload) -> str:
    labelled = payload.get("methods", HOMOGR_METHODS)
    methods = [m for m, _ in labelled]
    head = ["scene", "tentative", "correct"] + [f"{lab} {name}" for _, lab in labelled for name, _ in HOMOGR_CELLS]
    lines = [
        f"Real homographies (CMP homogr), norm {payload['norm']}, delta {payload['delta']:g} px, backend "
        f"`{payload['backend']}`; correct = transfer distance ||x_A - H_gt x_B|| <= {payload['gt_threshold']:g} px.",
        "",
        "| " + " | ".join(head) + " |",
        "|---|" + "---:|" * (len(head) - 1),
    ]
    for scene, tentative, correct, recs in _homogr_rows(payload):
        cells = [scene, str(tentative), str(correct)] + [
            _homogr_cell(recs[m], f) for m in methods for _, f in HOMOGR_CELLS
        ]
        lines.append("| " + " | ".join(cells) + " |")
    s = payload["summary"]
    cells = ["**total**", str(s[methods[0]]["tentative"]), str(s[methods[0]]["correct"])]
    cells += [str(s[m][f]) for m in methods for _, f in HOMOGR_CELLS]
    lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "`*`: the run was not certified (see homogr.json for its status and message)."]
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------------------------
# accuracy (dualoutlier_jax.accuracy, written separately)


def _run_accuracy(args) -> int:
    module, why = accuracy_module()
    if module is None:
        raise CLIError(_accuracy_missing(why), EXIT_MISSING_DEPENDENCY)
    return int(module.run(args) or 0)


def _accuracy_missing(why: str) -> str:
    return f"the accuracy study is not available: dualoutlier_jax.accuracy does not import ({why})"


# ----------------------------------------------------------------------------------------------------------------
# sfm


def _sfm_backend(args):
    """The sfm default for LPs (``--norm linf``) is ``ipm``: PDHG does not converge on sequences of the
    dinosaur's size (and its exact finish stops at n = 400 unknowns), while the sparse interior point method
    solves the dinosaur's Algorithm 2 LP in about 4 s, 8x faster than HiGHS. For ``--norm l2`` the
    default is ``exact`` when its solvers are installed, else ``pdhg``. With ``exact``, Algorithm 2's LP uses
    HiGHS's interior point method (no vertex duals are needed, and it is 2-4x faster there)."""
    name = args.backend
    if name is None and args.norm == "linf":
        name = "ipm"
    elif name is None:
        name = "exact" if not _exact_missing(NORMS) else _resolve_backend_name(args)
    _check_backend(name, {args.norm})
    if name == "exact" and args.method == "l1" and args.norm == "linf":
        from .reference.exact import ExactBackend

        return name, ExactBackend(lp_options=(("solver", "ipm"),))
    return name, name


def _run_sfm(args) -> int:
    from .problems.fractional import residuals, with_norm
    from .problems.known_rotation import decode_known_rotation, known_rotation_problem

    backend, solver = _sfm_backend(args)
    from .io.datasets import load_dinosaur, load_known_rotation

    if args.tracks is not None:
        data = _load(load_dinosaur, args.tracks, args.cameras)
        source = f"{args.tracks} + {args.cameras}"
    else:
        data = _load(load_known_rotation, args.cameras, args.observations)
        source = f"{args.cameras} + {args.observations}"
    if args.all_methods:
        return _run_sfm_all_methods(args, data, source, backend)
    if args.time_limit is not None:
        raise CLIError("--time-limit needs --all-methods", EXIT_USAGE)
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
    result = _run_method(args, args.method, problem, solver, progress=_progress(args))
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
    if not args.no_ba and points is not None and inliers.any():
        from .pipeline import bundle_adjust_known_rotation

        _log(args, "  bundle adjustment of cameras and points on the inliers")
        started = time.perf_counter()
        refined = bundle_adjust_known_rotation(
            data.cameras, data.cam_idx, data.point_idx, data.uv, points, translations, inliers
        )
        ba_seconds = time.perf_counter() - started
        rms_after_ba = float(refined.rms_after)
        points = np.asarray(refined.points)
        payload["cameras_after_ba"] = np.asarray(refined.cameras)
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
    if _table_to_stdout(args):
        extra = (
            ("rms inliers at x (px)", _fmt(rms, 4)),
            ("rms after BA (px)", _fmt(rms_after_ba, 4) if rms_after_ba is not None else "- (--no-ba)"),
        )
        print(_result_table(payload, "observations", extra))
    if args.json is not None:
        _write_json(args, payload)
    return _exit_code([(f"sfm {source}", payload["status"], payload["message"])])


SFM_METHOD_LABELS = {
    "l1": "Algorithm 2 (L1)",
    "iterated-dual": "Algorithm 1 (iterated dual)",
    "linf-bisection": "iterated L-inf (bisection)",
    "linf-gugat": "iterated L-inf (Gugat)",
}


def _sfm_method_backends(name: str) -> dict:
    """Per-method backends of ``sfm --all-methods``: with ``exact``, HiGHS IPM for Algorithm 2 (no vertex duals
    needed) and dual simplex (vertex duals, Lemma 1's support) for the others; ``pdhg`` for all but Gugat's
    method, whose programs need a lower bound on ``s`` that PDHG does not take: it runs on the exact backend
    (the row's ``backend`` says so; a missing exact extra exits 3 before any work); ``ipm`` for every method
    (its programs near ``gamma*``, degenerate, are certified at delta on the support alone where their interior
    duals fall short: ``algorithms.linf``)."""
    from .pipeline import METHODS
    from .reference.exact import ExactBackend

    if name == "ipm":
        return {method: name for method in METHODS}
    if name != "exact":
        return {method: ExactBackend() if method == "linf-gugat" else name for method in METHODS}

    return {
        method: ExactBackend(lp_options=(("solver", "ipm"),)) if method == "l1" else ExactBackend()
        for method in METHODS
    }


def _run_sfm_all_methods(args, data, source: str, backend: str) -> int:
    from .pipeline import METHODS, compare_methods

    n_obs = int(len(data.uv))
    _log(
        args,
        f"sfm: {data.cameras.shape[0]} cameras, {n_obs} observations from {source}, all methods "
        f"({', '.join(METHODS)}), norm {args.norm}, delta {args.delta:g} px, backend {backend}"
        + (f", {args.time_limit:g} s cap per method" if args.time_limit is not None else ""),
    )
    with _solver_output_to_stderr(args.quiet):
        table = compare_methods(
            data.cameras,
            data.cam_idx,
            data.point_idx,
            data.uv,
            methods=METHODS,
            backends=_sfm_method_backends(backend),
            delta=args.delta,
            norm=args.norm,
            depth_bounds=tuple(args.depth_bounds),
            depth_weight=args.depth_weight,
            bundle_adjust=not args.no_ba,
            time_limit=args.time_limit,
            progress=lambda text: _log(args, "  " + text),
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
    if _table_to_stdout(args):
        print(_sfm_methods_table(table))
    if args.json is not None:
        _write_json(args, payload)
    return _exit_code((f"sfm {row['method']}", row["status"], row["message"]) for row in table["rows"])


def _sfm_methods_table(table: dict) -> str:
    header = ("method", "removed", "remaining", "RMS after BA (px)", "programs", "time (s)", "status")
    lines = [header]
    first = table["all_residuals"]
    lines.append(("all residuals", "0", str(first["remaining"]), _fmt(first["rms_after_ba"], 4), "-", "-", "-"))
    for row in table["rows"]:
        status = row["status"] + (" (capped)" if row["capped"] else "")
        lines.append(
            (
                SFM_METHOD_LABELS.get(row["method"], row["method"]),
                str(row["removed"]),
                str(row["remaining"]),
                _fmt(row["rms_after_ba"], 4),
                str(row["programs"]),
                _fmt(row["seconds"], 1),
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


# ----------------------------------------------------------------------------------------------------------------
# entry point


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def main(argv=None) -> int:
    """Run the ``dualoutlier`` command line; returns the exit code (never raises for bad input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or (argv[0] not in SUBCOMMANDS and argv[0] not in ("-h", "--help", "--version")):
        argv = ["demo", *argv]
    started = time.perf_counter()
    try:
        if argv[0] == "accuracy":
            module, why = accuracy_module()
            if module is None:  # its options are unknown: say so before argparse rejects them
                raise CLIError(_accuracy_missing(why), EXIT_MISSING_DEPENDENCY)
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as stop:  # --help and --version
            return int(stop.code or 0) if not isinstance(stop.code, str) else EXIT_USAGE
        args.argv = argv
        json_path = getattr(args, "json", None)
        if json_path not in (None, "-") and not Path(json_path).parent.is_dir():
            raise CLIError(f"cannot write {json_path}: no such directory {Path(json_path).parent}")
        runner = {
            "demo": _run_table1,
            "table1": _run_table1,
            "homography": _run_homography,
            "homogr": _run_homogr,
            "sfm": _run_sfm,
            "accuracy": _run_accuracy,
        }[args.command]
        import jax

        with jax.enable_x64(True):  # the command line is an application: float64 for its own run only
            code = runner(args)
        if not getattr(args, "quiet", False):
            print(f"done in {time.perf_counter() - started:.1f} s", file=sys.stderr, flush=True)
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
