"""The first-order vs exact accuracy study (``dualoutlier accuracy``) as a script.

    python experiments/accuracy.py --reps 5 --out experiments/results/accuracy

See :mod:`dualoutlier_jax.accuracy` for the options, the metrics and the outputs.
"""

import argparse
import sys

from dualoutlier_jax import accuracy


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="accuracy.py", description=(accuracy.__doc__ or "").split("\n")[0])
    accuracy.add_arguments(parser)
    return accuracy.run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
