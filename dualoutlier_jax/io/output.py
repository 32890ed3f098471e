"""Plain-text and JSON output of results: number formats, two-column tables, strict JSON, and keeping
C-level solver banners off stdout. Shared by the command line and the studies."""

from __future__ import annotations

import contextlib
import math
import os
import sys

import numpy as np


def fmt(value, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    value = float(value)
    if not math.isfinite(value):
        return "nan" if math.isnan(value) else "inf"
    return f"{value:.{digits}f}"


def kv_table(rows) -> str:
    width = max(len(label) for label, _ in rows)
    return "\n".join(f"{label:<{width}}  {text}" for label, text in rows)


def one_line(text: str) -> str:
    return " ".join(str(text).split())


def fmt_spec(value, spec: str = ".3g") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return format(value, spec)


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
