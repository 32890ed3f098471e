"""The exact finish of a PDHG point on the host (float64 numpy), packaged as a :class:`ProgramSolution`.

For the active measurements of one problem and a PDHG point ``out`` (its ``x``, row duals ``y`` and cone duals
``z``; a warm start has only ``x``):

* LPs (``norm == "linf"``, any problem): the active-set simplex of :mod:`.host_l1` / :mod:`.host_feasibility` on the
  dense explicit rows, to a vertex with vertex duals (:func:`finish_lp`);
* SOCPs without depth rows: the feasibility program by cut LPs from ``x`` then, or otherwise, Newton's method on
  the cones PDHG's duals name, verified (:func:`finish_socp`).

Each returns ``(solution, "")`` or ``(None, why)``; the solution's ``finish`` field is ``"host"``.
:func:`pdhg_solution` packages an unfinished PDHG point with its own status.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ...problems.fractional import Problem
from ...problems.rows import explicit_program, host_rows
from ...status import RESULTS
from ..results import ProgramSolution, lp_solution
from .host_cones import finish_socp_feasibility, finish_socp_l1
from .host_cuts import socp_feasibility_by_cuts
from .host_feasibility import finish_feasibility
from .host_l1 import finish_l1


class StartPoint(NamedTuple):
    """A starting point for the exact finish that did not come from PDHG (a warm start; no duals, and no
    cone ``z``: the LP finish and the SOCP feasibility finish by cuts take it)."""

    x: np.ndarray
    y: None


def slacks(problem: Problem, active: np.ndarray, x: np.ndarray, rows=None):
    """``max(0, G_r x - g_r)`` ``(m, r)`` and cone slacks ``(m,)`` at ``x``, zero for inactive measurements, on the
    rows ``(coef, rhs)`` of :func:`~dualoutlier_jax.problems.rows.host_rows` (derived when ``rows`` is None)."""
    coef, rhs = host_rows(problem) if rows is None else rows
    cols = np.asarray(problem.cols)
    xl = x[cols]
    row = np.maximum(0.0, np.einsum("mrq,mq->mr", coef, xl) - rhs) * active[:, None]
    cone = np.zeros(problem.num_measurements)
    if problem.norm == "l2":
        num = np.einsum("mkq,mq->mk", np.asarray(problem.A), xl) + np.asarray(problem.b)
        den = float(problem.delta) * (np.sum(np.asarray(problem.c) * xl, axis=1) + np.asarray(problem.d))
        cone = np.maximum(0.0, np.linalg.norm(num, axis=1) - den) * active
    return row, cone


def dense_rows(problem: Problem, rows=None):
    """Dense ``G (m r, n)`` and ``g (m r,)`` in the ``(m, r)`` layout, from ``rows = host_rows(problem)`` (derived
    when None)."""
    coef, rhs = host_rows(problem) if rows is None else rows
    m, r, q = coef.shape
    if problem.dense:
        return coef.reshape(m * r, q), rhs.reshape(-1)
    G = np.zeros((m * r, problem.n))
    row_index = np.repeat(np.arange(m * r), q)
    cols = np.repeat(np.asarray(problem.cols), r, axis=0).reshape(-1)
    np.add.at(G, (row_index, cols), coef.reshape(-1))
    return G, rhs.reshape(-1)


def finish_lp(problem: Problem, program: str, ok, weights, out, max_pivots: int):
    """The vertex finish of an LP from ``out`` (module docstring)."""
    rows = host_rows(problem)
    G, g = dense_rows(problem, rows)
    m = problem.num_measurements
    r = G.shape[0] // m
    row_ok = np.repeat(ok, r)
    x0 = np.asarray(out.x, float)
    if not np.all(np.isfinite(x0)):
        return None, "non-finite PDHG point"
    if program == "l1":
        pol = finish_l1(G[row_ok], g[row_ok], np.repeat(weights, r)[row_ok], x0, max_pivots)
    else:
        y0 = None if out.y is None else np.asarray(out.y).reshape(-1)[row_ok]
        pol = finish_feasibility(G[row_ok], g[row_ok], x0, max_pivots, y0=y0)
    if not pol.ok:
        return None, pol.message
    y = np.zeros(G.shape[0])
    y[row_ok] = pol.y
    row_slack, _ = slacks(problem, ok, pol.x, rows)
    solution = lp_solution(
        pol.x,
        float(pol.value),
        y.reshape(m, r),
        row_slack,
        measurement_dim=problem.measurement_dim,
        status=RESULTS.optimal,
        iterations=0,
        seconds=0.0,
        message=f"exact vertex finish: {pol.pivots} pivots",
    )
    return solution._replace(finish="host"), ""


def _dense_cones(problem: Problem, ok):
    """``(A, b, c, d)`` of the active cones on all ``n`` columns (sparse problems through the explicit program)."""
    idx = np.flatnonzero(ok)
    if problem.dense:
        return tuple(np.asarray(getattr(problem, name))[idx] for name in ("A", "b", "c", "d"))
    ep = explicit_program(problem, ok)
    k = problem.measurement_dim
    return (
        ep.cone_A.toarray().reshape(idx.size, k, problem.n),
        ep.cone_b.reshape(idx.size, k),
        ep.cone_c.toarray(),
        ep.cone_d,
    )


def finish_socp(problem: Problem, program: str, ok, weights, out, cut_rounds: int, max_pivots: int, by_cuts=False):
    """The SOCP finish from ``out``: the feasibility program by cut LPs from ``out.x`` (when ``cut_rounds > 0``),
    then, or otherwise, Newton on the cones that ``out``'s ``z`` names; with ``by_cuts`` (a warm start: ``out`` has
    no ``z``) the cut LPs alone (module docstring)."""
    idx = np.flatnonzero(ok)
    A, b, c, d = _dense_cones(problem, ok)
    x0 = np.asarray(out.x, float)
    if not np.all(np.isfinite(x0)):
        return None, "non-finite PDHG point"
    delta = float(problem.delta)
    cuts = by_cuts or (program == "feasibility" and cut_rounds > 0)
    result, cut_failure = None, ""
    if cuts:
        result = socp_feasibility_by_cuts(A, b, c, d, delta, x0, cut_rounds, max_pivots=max_pivots)
        cut_failure = "" if result[4] else f"cut LPs: {result[5]}"
    if not by_cuts and (result is None or not result[4]):
        cuts = False
        z0 = np.asarray(out.z)[idx]
        if program == "l1":
            result = finish_socp_l1(A, b, c, d, delta, np.asarray(weights, float)[idx], x0, z0)
        else:
            result = finish_socp_feasibility(A, b, c, d, delta, x0, z0)
    x, value, z, w, good, message = result
    if not good:
        return None, "; ".join(part for part in (cut_failure, message if not by_cuts else "") if part)
    if value == 0.0 and not np.any(z):
        how = "a point inside every cone (value 0)" + (" after cut LPs" if cuts else "")
    else:
        how = ("cut LPs and " if cuts else "") + f"exact KKT finish on {int(np.sum(z > 0))} cones"
    if cut_failure:
        how += f" ({cut_failure}; Newton from PDHG's duals)"
    m, k = problem.num_measurements, problem.measurement_dim
    cone_z, cone_w = np.zeros(m), np.zeros((m, k))
    cone_z[idx], cone_w[idx] = z, w
    row_slack, cone_slack = slacks(problem, ok, x)
    solution = ProgramSolution(
        x=x,
        value=float(value),
        row_dual=np.zeros((m, 0)),
        row_slack=row_slack,
        cone_z=cone_z,
        cone_w=cone_w,
        cone_slack=cone_slack,
        status=RESULTS.optimal,
        iterations=0,
        seconds=0.0,
        message=how,
        finish="host",
    )
    return solution, ""


def pdhg_solution(problem: Problem, ok, out, iterations: int, seconds: float, message: str) -> ProgramSolution:
    """PDHG's own point ``out`` (host arrays) as a :class:`ProgramSolution` with PDHG's status (no finish)."""
    x = np.asarray(out.x, float)
    row_slack, cone_slack = slacks(problem, ok, x)
    detail = f"PDHG: rel gap {float(out.rel_gap):.1e}, rel dual residual {float(out.rel_dual):.1e}"
    return ProgramSolution(
        x=x,
        value=float(out.primal),
        row_dual=np.asarray(out.y, np.float64) * ok[:, None],
        row_slack=row_slack,
        cone_z=np.asarray(out.z, np.float64) * ok,
        cone_w=np.asarray(out.w, np.float64) * ok[:, None],
        cone_slack=cone_slack,
        status=out.status,
        iterations=iterations,
        seconds=seconds,
        message=f"{message}; {detail}" if message else detail,
    )
