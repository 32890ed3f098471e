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

Compiled JAX programs are kept between runs in a persistent cache (:mod:`dualoutlier_jax.cli.cache`: default
``~/.cache/dualoutlier_jax/jax``, ``$DUALOUTLIER_CACHE_DIR``, ``--cache-dir DIR``, ``--no-cache``), set for the
command's own run only; the JSON reports ``seconds_total`` and what the run spent compiling (``compilation``).
"""

from .main import RUNNERS, SUBCOMMANDS, build_parser, main
from .report import (
    EXIT_FAILED,
    EXIT_MISSING_DEPENDENCY,
    EXIT_NOT_CERTIFIED,
    EXIT_OK,
    EXIT_USAGE,
    OUTCOMES,
    PROG,
    CLIError,
    Progress,
    exit_code,
    outcome,
)

__all__ = [
    "EXIT_FAILED",
    "EXIT_MISSING_DEPENDENCY",
    "EXIT_NOT_CERTIFIED",
    "EXIT_OK",
    "EXIT_USAGE",
    "OUTCOMES",
    "PROG",
    "RUNNERS",
    "SUBCOMMANDS",
    "CLIError",
    "Progress",
    "build_parser",
    "exit_code",
    "main",
    "outcome",
]
