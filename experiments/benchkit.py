"""Shared pieces of the benchmark scripts in experiments/: clocks, progress lines, removed-set agreement,
one summary row per solver, machine notes and Markdown tables. Imported by the scripts (run as
``python experiments/<script>.py``, so this folder is on ``sys.path``)."""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import platform
import subprocess
import time

import jax
import numpy as np


def now() -> float:
    """A monotonic clock in seconds."""
    return time.perf_counter()


def uptime() -> str:
    """The ``uptime`` line (load averages), to note the machine's load at the start and end of a run."""
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def log(*args) -> None:
    """A time-stamped progress line on stdout."""
    print(f"[{time.strftime('%H:%M:%S')}]", *args, flush=True)


def agreement(a, b) -> float:
    """Fraction of measurements on which two removed sets (bool arrays) make the same decision."""
    return float(np.mean(np.asarray(a, bool) == np.asarray(b, bool)))


def summarise(name, times, agree, values=None, ref_values=None, extra=None, n_total=None, note=""):
    """One row per solver: instances per second and ms per instance from the per-instance ``times`` (or their
    total over ``n_total`` instances solved as one batch), agreement of removed sets with the reference, and
    the largest relative objective difference ``|v - r| / (1 + |r|)`` (NaN-aware; non-finite values counted)."""
    times = np.asarray(times, dtype=np.float64)
    total = float(np.sum(times))
    count = len(times) if n_total is None else int(n_total)
    row = {
        "solver": name,
        "instances": int(count),
        "total_s": total,
        "instances_per_s": count / total if total > 0 else float("nan"),
        "ms_per_instance": 1e3 * total / max(count, 1),
        "median_ms": float(np.median(times) * 1e3) if n_total is None and len(times) else None,
        "agreement_mean": float(np.mean(agree)) if len(agree) else None,
        "agreement_min": float(np.min(agree)) if len(agree) else None,
        "identical_sets": int(np.sum(np.asarray(agree) == 1.0)),
        "note": note,
    }
    if values is not None and ref_values is not None:
        v, r = np.asarray(values, dtype=np.float64), np.asarray(ref_values, dtype=np.float64)
        rel = np.abs(v - r) / (1.0 + np.abs(r))
        row["max_rel_objective_diff"] = float(np.nanmax(rel)) if np.any(np.isfinite(rel)) else float("nan")
        row["non_finite_objectives"] = int(np.sum(~np.isfinite(v)))
    row.update(extra or {})
    return row


def machine_notes(modules=()) -> dict:
    """Platform, JAX devices, CPU model, load at start, and the versions of ``modules`` that import."""
    notes = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "devices": [str(d) for d in jax.devices()],
        "cpu_count": os.cpu_count(),
    }
    try:
        notes["uptime_start"] = uptime()
        with open("/proc/cpuinfo") as handle:
            notes["cpu"] = next((line.split(":", 1)[1].strip() for line in handle if "model name" in line), "")
    except OSError:
        pass
    for name in modules:
        try:
            notes[name] = importlib.metadata.version(name)  # highspy has no __version__
        except importlib.metadata.PackageNotFoundError:
            notes[name] = None
    return notes


def markdown_table(rows, cols) -> list[str]:
    """Markdown table lines of ``rows`` (dicts) over ``cols``; floats with 4 significant digits."""
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in rows:
        cells = [f"{row.get(c, ''):.4g}" if isinstance(row.get(c, ""), float) else str(row.get(c, "")) for c in cols]
        out.append("| " + " | ".join(cells) + " |")
    return out


def pdlp_l1(G, g, eps: float, time_limit: float | None = None, threads: int | None = None):
    """OR-Tools PDLP called directly (no cvxpy) on Algorithm 2's LP in columns ``(x, s)``: ``min 1^T s`` s.t.
    ``[G, -I] (x, s) <= g``, ``s >= 0``, to ``eps`` (absolute and relative). Returns ``(x, s, iterations,
    termination reason name)``."""
    import scipy.sparse as sp
    from ortools.pdlp import solve_log_pb2, solvers_pb2
    from ortools.pdlp.python import pdlp

    R, n = G.shape
    qp = pdlp.QuadraticProgram()
    qp.objective_vector = np.concatenate([np.zeros(n), np.ones(R)])
    qp.constraint_matrix = sp.hstack([G, -sp.identity(R)], format="csc")
    qp.constraint_lower_bounds = np.full(R, -np.inf)
    qp.constraint_upper_bounds = np.asarray(g, float)
    qp.variable_lower_bounds = np.concatenate([np.full(n, -np.inf), np.zeros(R)])
    qp.variable_upper_bounds = np.full(n + R, np.inf)
    params = solvers_pb2.PrimalDualHybridGradientParams()
    params.termination_criteria.simple_optimality_criteria.eps_optimal_absolute = eps
    params.termination_criteria.simple_optimality_criteria.eps_optimal_relative = eps
    if time_limit is not None:
        params.termination_criteria.time_sec_limit = float(time_limit)
    if threads is not None:
        params.num_threads = int(threads)
    params.verbosity_level = 0
    result = pdlp.primal_dual_hybrid_gradient(qp, params)
    col = np.asarray(result.primal_solution)
    reason = solve_log_pb2.TerminationReason.Name(result.solve_log.termination_reason)
    return col[:n], col[n:], int(result.solve_log.iteration_count), reason
