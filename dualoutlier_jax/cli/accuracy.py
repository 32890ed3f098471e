"""``dualoutlier accuracy``: the options of the accuracy study (:mod:`dualoutlier_jax.studies.accuracy`), their
checks, and its table and files."""

from __future__ import annotations

import argparse
import importlib.util
import math
import time
from pathlib import Path

import numpy as np

from ..studies.accuracy import (
    DEFAULT_BUDGETS,
    DEFAULT_FAMILIES,
    DEFAULT_TOLS,
    FAMILIES,
    PROGRAMS,
    REPEAT_BELOW_S,
    run_study,
    table_lines,
    write_outputs,
)
from .arguments import positive_float, positive_int
from .cache import add_cache_arguments
from .report import EXIT_MISSING_DEPENDENCY, EXIT_OK, EXIT_USAGE, CLIError, log


def add_parser(sub) -> None:
    """Register ``accuracy`` (its options are its own: it shares none of the common ones)."""
    parser = sub.add_parser(
        "accuracy",
        help="first-order (PDHG) against exact solvers: agreement, gaps and time",
        description="The accuracy study of dualoutlier_jax.studies.accuracy: raw and finished PDHG against "
        "HiGHS and Clarabel on the paper's two programs.",
    )
    add_arguments(parser)
    add_cache_arguments(parser)


def _list_of(convert, what: str):
    def parse(text: str):
        items = [item.strip() for item in str(text).split(",") if item.strip()]
        if not items:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list of {what}, got {text!r}")
        try:
            return tuple(convert(item) for item in items)
        except argparse.ArgumentTypeError as error:
            raise argparse.ArgumentTypeError(f"{what}: {error}") from None

    return parse


def _tolerance(text: str) -> float:
    value = positive_float(text)
    if value >= 1:
        raise argparse.ArgumentTypeError(f"expected a tolerance in (0, 1), got {text!r}")
    return value


def _family(text: str) -> str:
    if text not in FAMILIES:
        raise argparse.ArgumentTypeError(f"unknown family {text!r} (choose from {', '.join(FAMILIES)})")
    return text


def _program(text: str) -> str:
    if text not in PROGRAMS:
        raise argparse.ArgumentTypeError(f"unknown program {text!r} (choose from {', '.join(PROGRAMS)})")
    return text


def _add(parser: argparse.ArgumentParser, *flags, **kwargs) -> None:
    """Add an option unless the parser (e.g. through a parent with common options) already has it."""
    if any(flag in parser._option_string_actions for flag in flags):
        return
    parser.add_argument(*flags, **kwargs)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dualoutlier accuracy`` (options the parser already has are left as they are)."""
    _add(parser, "--reps", type=positive_int, default=5, help="problems per family (default 5)")
    _add(parser, "--seed", type=int, default=0, help="seed of the first scene; scene i uses seed + i (default 0)")
    _add(
        parser,
        "--out",
        metavar="DIR",
        default=None,
        help="write accuracy.json, accuracy.csv, accuracy.md and the plots to DIR (default: none, the table only)",
    )
    _add(parser, "--quiet", action="store_true", help="no progress lines on stderr")
    _add(
        parser,
        "--families",
        type=_list_of(_family, "families"),
        default=None,
        help=f"comma-separated subset of {', '.join(DEFAULT_FAMILIES)} (default all four; dinosaur-lp is "
        "added when --dinosaur is given)",
    )
    _add(
        parser,
        "--programs",
        type=_list_of(_program, "programs"),
        default=PROGRAMS,
        help="comma-separated subset of l1 (Algorithm 2) and feasibility (Algorithm 1's first program); default both",
    )
    _add(
        parser,
        "--dinosaur",
        metavar="DIR",
        default=None,
        help="directory with viff.xy and dino_Ps.mat: adds the dinosaur known-rotation LP (one problem; the "
        "exact LPs alone take a minute or more each)",
    )
    _add(parser, "--delta", type=positive_float, default=5.0, help="inlier threshold in pixels (default 5)")
    _add(
        parser,
        "--points",
        type=positive_int,
        default=600,
        help="inlier correspondences per synthetic homography (default 600, + 10%% outliers)",
    )
    _add(
        parser,
        "--cameras",
        type=positive_int,
        default=20,
        help="cameras per synthetic triangulation (default 20, 20%% outliers)",
    )
    _add(
        parser,
        "--tols",
        type=_list_of(_tolerance, "tolerances"),
        default=DEFAULT_TOLS,
        help="PDHG tolerances of the raw tolerance sweep, run with the largest budget "
        f"(default {','.join(f'{t:g}' for t in DEFAULT_TOLS)})",
    )
    _add(
        parser,
        "--budgets",
        type=_list_of(positive_int, "iteration budgets"),
        default=DEFAULT_BUDGETS,
        help="PDHG iteration budgets of the raw budget sweep, run with tol 0 "
        f"(default {','.join(str(b) for b in DEFAULT_BUDGETS)})",
    )
    _add(
        parser,
        "--repeats",
        type=positive_int,
        default=3,
        help="time each solve as the minimum of up to this many runs, repeating only solves under "
        f"{REPEAT_BELOW_S:g} s (default 3)",
    )
    _add(parser, "--no-plots", action="store_true", help="do not write the PNG plots")


def _validate(args) -> tuple[list[str], list[str]]:
    families = getattr(args, "families", None)
    dinosaur = getattr(args, "dinosaur", None)
    if families is None:
        families = list(DEFAULT_FAMILIES) + (["dinosaur-lp"] if dinosaur else [])
    families = list(dict.fromkeys(families))
    for family in families:
        if family not in FAMILIES:
            raise CLIError(
                "accuracy: " + f"--families: unknown family {family!r} (choose from {', '.join(FAMILIES)})", EXIT_USAGE
            )
    if "dinosaur-lp" in families:
        if not dinosaur:
            raise CLIError(
                "accuracy: " + "--families dinosaur-lp needs --dinosaur DIR (the folder with viff.xy and dino_Ps.mat)",
                EXIT_USAGE,
            )
        for name in ("viff.xy", "dino_Ps.mat"):
            if not (Path(dinosaur) / name).is_file():
                raise CLIError("accuracy: " + f"--dinosaur {dinosaur}: no {name} there", EXIT_USAGE)
    programs = list(dict.fromkeys(getattr(args, "programs", PROGRAMS) or PROGRAMS))
    for program in programs:
        if program not in PROGRAMS:
            raise CLIError(
                "accuracy: " + f"--programs: unknown program {program!r} (choose from {', '.join(PROGRAMS)})",
                EXIT_USAGE,
            )
    for name in ("reps", "points", "cameras", "repeats"):
        value = getattr(args, name)
        if not isinstance(value, (int, np.integer)) or value < 1:
            raise CLIError("accuracy: " + f"--{name} must be a positive integer, got {value!r}", EXIT_USAGE)
    if any(f.startswith("homography") for f in families) and args.points < 9:
        raise CLIError("accuracy: " + f"--points must be at least 9 for a homography, got {args.points}", EXIT_USAGE)
    if any(f.startswith("triangulation") for f in families) and args.cameras < 4:
        raise CLIError(
            "accuracy: " + f"--cameras must be at least 4 for a triangulation, got {args.cameras}", EXIT_USAGE
        )
    if not args.tols or any(not (0 < t < 1) for t in args.tols):
        raise CLIError("accuracy: " + f"--tols must be tolerances in (0, 1), got {args.tols!r}", EXIT_USAGE)
    if not args.budgets or any(int(b) < 1 for b in args.budgets):
        raise CLIError("accuracy: " + f"--budgets must be positive integers, got {args.budgets!r}", EXIT_USAGE)
    if not (math.isfinite(args.delta) and args.delta > 0):
        raise CLIError("accuracy: " + f"--delta must be a positive number, got {args.delta!r}", EXIT_USAGE)
    if args.out is not None and Path(args.out).exists() and not Path(args.out).is_dir():
        raise CLIError("accuracy: " + f"--out {args.out}: exists and is not a directory", EXIT_USAGE)
    return families, programs


def _missing_dependencies(families) -> list[str]:
    needed = ["cvxpy", "highspy", "clarabel"] if any(not f.startswith("dinosaur") for f in families) else ["highspy"]
    return [name for name in needed if importlib.util.find_spec(name) is None]


def _command_text(args) -> str:
    parts = ["dualoutlier accuracy"]
    for name in ("reps", "seed", "out", "delta", "points", "cameras", "repeats"):
        if getattr(args, name) is not None:
            parts.append(f"--{name} {getattr(args, name)}")
    if getattr(args, "families", None):
        parts.append("--families " + ",".join(args.families))
    parts.append("--programs " + ",".join(getattr(args, "programs", PROGRAMS)))
    parts.append("--tols " + ",".join(f"{t:g}" for t in args.tols))
    parts.append("--budgets " + ",".join(str(b) for b in args.budgets))
    if getattr(args, "dinosaur", None):
        parts.append(f"--dinosaur {args.dinosaur}")
    if getattr(args, "no_plots", False):
        parts.append("--no-plots")
    if getattr(args, "quiet", False):
        parts.append("--quiet")
    return " ".join(parts)


def run(args) -> int:
    """Run the study described by ``args`` (see :func:`add_arguments`); returns the exit code. Bad settings
    raise :class:`CLIError` (exit code 2), missing exact solvers exit code 3."""
    defaults = argparse.ArgumentParser(add_help=False)
    add_arguments(defaults)
    for action in defaults._actions:  # fill options the caller's parser did not define
        if action.dest != "help" and not hasattr(args, action.dest):
            setattr(args, action.dest, action.default)
    families, programs = _validate(args)
    missing = _missing_dependencies(families)
    if missing:
        raise CLIError(
            f"accuracy needs {', '.join(missing)} (the exact solvers): pip install 'dualoutlier_jax[bench]'",
            EXIT_MISSING_DEPENDENCY,
        )
    started = time.perf_counter()
    payload = run_study(args, families, programs, _command_text(args), log=lambda text: log(args, text))
    written = []
    if args.out is not None:
        try:
            written = write_outputs(Path(args.out), payload, plots=not args.no_plots)
        except OSError as error:
            raise CLIError(f"accuracy: cannot write {args.out}: {error.strerror or error}") from None
    print("\n".join(table_lines(payload["summary"], markdown=False)))
    print("Where first-order wins and where it does not:")
    for statement in payload["statements"]:
        print(f"- {statement['text']}")
    print(payload["overall"])
    if written:
        log(
            args,
            f"wrote {', '.join(str(Path(args.out) / n) for n in written)} in {time.perf_counter() - started:.1f} s",
        )
    return EXIT_OK
