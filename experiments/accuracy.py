"""The first-order vs exact accuracy study (``dualoutlier accuracy``) as a script.

    python experiments/accuracy.py --reps 5 --out experiments/results/accuracy

See :mod:`dualoutlier_jax.accuracy` for the options, the metrics and the outputs.
"""

import argparse
import sys

import jax

from dualoutlier_jax import accuracy


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="accuracy.py", description=(accuracy.__doc__ or "").split("\n")[0])
    accuracy.add_arguments(parser)
    return accuracy.run(parser.parse_args(argv))


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)  # a benchmark is an application: it runs in float64
    sys.exit(main())
