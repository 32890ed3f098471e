"""Argument types and the options shared by several subcommands (common options, method and norm, ``--out``,
the RANSAC front end). Bad values raise one-line errors (exit code 2)."""

from __future__ import annotations

import argparse
import math

from .backends import BACKEND_NAMES
from .cache import add_cache_arguments
from .report import EXIT_USAGE, CLIError

METHODS = ("iterated-dual", "l1")

NORMS = ("linf", "l2")


class Parser(argparse.ArgumentParser):
    """argparse that raises instead of printing the usage and exiting, so errors stay one line."""

    def error(self, message):
        raise CLIError(f"{message} (see '{self.prog} --help')", EXIT_USAGE)


def add_out_arguments(parser, files: str) -> None:
    parser.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help=f"write {files} and manifest.json (versions, machine, parameters) to DIR (created if needed)",
    )
    parser.add_argument("--no-plots", action="store_true", help="with --out: do not draw the PNGs (no matplotlib)")


RANSAC_SCOPES = ("consensus", "all")

RANSAC_FRONT_ENDS = ("jax", "opencv")


def add_ransac_arguments(parser) -> None:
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
        type=positive_float,
        default=None,
        metavar="PX",
        help="with --ransac: RANSAC's threshold, >= --delta (default 2 x --delta; at --delta itself the dual "
        "stage has nothing to remove)",
    )
    group.add_argument(
        "--ransac-iterations",
        type=positive_int,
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


def _number(text: str, convert, admissible, what: str):
    """``convert(text)`` when it parses and ``admissible`` holds, else argparse's one-line error naming ``what``."""
    try:
        value = convert(text)
    except ValueError:
        value = None
    if value is None or not admissible(value):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    return _number(text, int, lambda v: v >= 1, "a positive integer")


def positive_float(text: str) -> float:
    return _number(text, float, lambda v: math.isfinite(v) and v > 0, "a positive number")


def nonnegative_float(text: str) -> float:
    return _number(text, float, lambda v: math.isfinite(v) and v >= 0, "a non-negative number")


def common_options() -> argparse.ArgumentParser:
    """The parent parser of the options every subcommand but ``accuracy`` takes."""
    common = Parser(add_help=False)
    group = common.add_argument_group("common options")
    group.add_argument("--delta", type=positive_float, default=5.0, help="inlier threshold in pixels (default 5)")
    group.add_argument(
        "--backend",
        choices=BACKEND_NAMES,
        default=None,
        help="program solver: 'exact' (cvxpy / HiGHS / Clarabel), 'pdhg' (JAX), 'ipm' (sparse interior point, "
        "LPs only: --norm linf) or 'rcs' (JAX interior point on the reduced camera system, LPs and SOCPs: sfm "
        "only); default 'pdhg' when dualoutlier_jax.solvers.pdhg imports, else 'exact' (sfm with --norm linf: "
        "'ipm' below 100,000 observations, 'rcs' from there; sfm with --norm l2: 'rcs')",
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
    add_cache_arguments(common)
    return common


def method_options() -> argparse.ArgumentParser:
    """The parent parser of ``--method`` and ``--norm`` (the single-problem subcommands)."""
    single = Parser(add_help=False)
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
    return single
