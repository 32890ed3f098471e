"""The ``dualoutlier`` parser and its dispatch: each subcommand registers its options (``add_parser``) and runs
(``run``) in its own module; this one turns any error into one line on stderr and an exit code."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from pathlib import Path

from .. import __version__
from ..io.output import one_line
from . import accuracy, homogr, homography, sfm, table1
from .arguments import Parser, common_options, method_options
from .cache import compilation_cache
from .report import EXIT_FAILED, EXIT_MISSING_DEPENDENCY, EXIT_USAGE, PROG, CLIError

SUBCOMMANDS = ("demo", "table1", "homography", "homogr", "sfm", "accuracy")
RUNNERS = {
    "demo": table1.run,
    "table1": table1.run,
    "homography": homography.run,
    "homogr": homogr.run,
    "sfm": sfm.run,
    "accuracy": accuracy.run,
}


def build_parser() -> argparse.ArgumentParser:
    """The whole command line: ``dualoutlier [--version] {demo,table1,homography,homogr,sfm,accuracy} ...``."""
    parser = Parser(
        prog=PROG,
        description="Outlier removal for multiview geometry by duality (Olsson, Eriksson, Hartley, CVPR 2010). "
        "Without a subcommand, runs 'demo'.",
    )
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="{" + ",".join(SUBCOMMANDS) + "}", parser_class=Parser)
    common, single = common_options(), method_options()
    for module in (table1, homography, homogr, sfm):
        module.add_parser(sub, common, single)
    accuracy.add_parser(sub)
    return parser


def main(argv=None) -> int:
    """Run the ``dualoutlier`` command line; returns the exit code (never raises for bad input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or (argv[0] not in SUBCOMMANDS and argv[0] not in ("-h", "--help", "--version")):
        argv = ["demo", *argv]
    started = time.perf_counter()
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as stop:  # --help and --version
            return int(stop.code or 0) if not isinstance(stop.code, str) else EXIT_USAGE
        args.argv = argv
        json_path = getattr(args, "json", None)
        if json_path not in (None, "-") and not Path(json_path).parent.is_dir():
            raise CLIError(f"cannot write {json_path}: no such directory {Path(json_path).parent}")
        runner = RUNNERS[args.command]
        import jax

        # the command line is an application: float64 and the persistent compilation cache for its own run only
        with compilation_cache(args, started) as compiled, jax.enable_x64(True):
            code = runner(args)
        if not getattr(args, "quiet", False):
            print(f"done in {time.perf_counter() - started:.1f} s ({compiled.summary()})", file=sys.stderr, flush=True)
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
    print(f"{PROG}: error: {one_line(message)}", file=sys.stderr, flush=True)
    return code
