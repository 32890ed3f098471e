"""The first-order vs exact accuracy study (``dualoutlier accuracy``) as a script.

    python experiments/accuracy.py --reps 5 --out experiments/results/accuracy

See :mod:`dualoutlier_jax.studies.accuracy` for the options, the metrics and the outputs.
"""

import sys

import jax

from dualoutlier_jax.cli.main import main as cli_main


def main(argv=None) -> int:
    """``dualoutlier accuracy ARGS``, with the command line's one-line errors and exit codes."""
    return cli_main(["accuracy", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)  # a benchmark is an application: it runs in float64
    sys.exit(main())
