"""Small helpers shared by the command-line front ends (``cli``, ``accuracy``): argument types, strict JSON,
and keeping C-level solver banners off stdout."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys

import numpy as np


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def nonnegative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative number, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative number, got {text!r}")
    return value


def json_ready(value):
    """Plain JSON types; non-finite floats become null (strict JSON has no NaN or Infinity)."""
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    return value


def has_fileno(stream) -> bool:
    try:
        stream.fileno()
    except (OSError, ValueError, AttributeError):
        return False
    return True


@contextlib.contextmanager
def solver_output_to_stderr(quiet: bool = False):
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
            os.dup2(sys.stderr.fileno() if has_fileno(sys.stderr) else 2, fd)
        yield
    finally:
        with contextlib.suppress(Exception):
            sys.__stdout__.flush()
        os.dup2(saved, fd)
        os.close(saved)
