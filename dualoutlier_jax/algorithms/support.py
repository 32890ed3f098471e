"""Which measurements a dual solution names, decided with the certificate that they are infeasible."""

from __future__ import annotations

import numpy as np

from ..problems.fractional import Problem
from ..problems.rows import explicit_program, row_positions
from ..solvers.certificates import certify_infeasible
from ..status import RESULTS


class CountedResolve:
    """``resolve(support, level_problem=None)``: the feasibility program on ``support`` alone (of
    ``level_problem``, default the run's problem), for :func:`certified_support`; ``count`` is the number of
    such solves (``OutlierRemovalResult.certification_solves``)."""

    def __init__(self, solver, problem: Problem):
        self.solver, self.problem, self.count = solver, problem, 0

    def __call__(self, support: np.ndarray, level_problem: Problem | None = None):
        self.count += 1
        return self.solver.solve(
            self.problem if level_problem is None else level_problem, "feasibility", active=support
        )


def certified_support(problem: Problem, solution, active: np.ndarray, dual_tol: float, resolve=None):
    """The measurements with nonzero dual mass, and the certificate that they are infeasible.

    A measurement is in the support when its mass exceeds ``tol`` times the total mass. The first
    ``tol`` of ``(dual_tol, 1e-9, 1e-12)`` whose set is certified wins: small but real vertex duals
    (simplex duals are exact to ~1e-10) join the set only when the certificate needs them, while the
    noise of an interior-point or first-order dual stays out. A certified set of more than ``n + 1``
    measurements (duals that are not a vertex: an interior-point or unfinished first-order solution, or a
    degenerate optimum) is reduced by Caratheodory purification (:func:`purified_support`, LPs) to at most
    ``n + 1``, Lemma 1's bound, when the purified set is certified too.

    ``resolve(support) -> ProgramSolution`` (optional) solves the feasibility program on ``support`` alone,
    for duals that do not certify their own support. Interior-point duals (``solution.interior_duals``) are
    positive on every row, ``O(mu)`` off the support: dropping them leaves an equality residual of their size,
    which the program of the set alone does not have (it has the same optimum when the set holds an optimal
    dual's support), and the thresholds 1e-9 and 1e-12 would reach into that noise and name nearly every
    measurement. For such duals each threshold (``dual_tol``, then 1e-9) is tried with the whole program's
    duals and then with ``resolve`` before the next, smaller one; 1e-12 is not used. Vertex duals keep the
    order above, ``resolve`` coming after every threshold. A resolved set is narrowed to the support of its own
    program's duals (at ``dual_tol``) when that is certified.
    """
    mass = solution.measurement_dual * active
    total = mass.sum()
    interior = bool(getattr(solution, "interior_duals", False))
    thresholds = (dual_tol, 1e-9) if interior else (dual_tol, 1e-9, 1e-12)
    candidates = []
    for tol in sorted(set(thresholds), reverse=True):
        support = active & (mass > tol * total)
        if tol <= dual_tol and support.any() and not any(np.array_equal(support, c) for c in candidates):
            candidates.append(support)

    def own_certificate(support):
        """``(solution, support, certificate)`` from the program on ``support`` alone, or None. Its own duals
        name their own support, re-thresholded at ``dual_tol``: a candidate that picked up noise is infeasible
        too (it holds the true support), and would otherwise be removed whole."""
        own = resolve(support)
        if own is None or own.status != RESULTS.optimal:
            return None
        own_mass = own.measurement_dual * support
        own_support = support & (own_mass > dual_tol * own_mass.sum())
        for subset in (own_support, support) if own_support.any() else (support,):
            certificate = certify_infeasible(problem, subset, own)
            if certificate.valid:
                return own, subset, certificate
        return None

    first = None
    for support in candidates:
        certificate = certify_infeasible(problem, support, solution)
        if certificate.valid:
            return _at_most_n_plus_1(problem, solution, support, certificate)
        if first is None:
            first = (support, certificate)
        found = own_certificate(support) if (interior and resolve is not None) else None
        if found is not None:
            return _at_most_n_plus_1(problem, *found)
    late = candidates if (resolve is not None and not interior) else []
    for support in late:
        found = own_certificate(support)
        if found is not None:
            return _at_most_n_plus_1(problem, *found)
    if first is None:
        return np.zeros_like(active), None
    return first


def _at_most_n_plus_1(problem: Problem, solution, support: np.ndarray, certificate):
    """A certified set of more than ``n + 1`` measurements purified to at most ``n + 1`` when that stays certified."""
    if support.sum() > problem.n + 1:
        purified = purified_support(problem, solution, support)
        if purified is not None:
            return purified
    return support, certificate


def purify_vertex(G: np.ndarray, g: np.ndarray, y: np.ndarray, max_support: int) -> np.ndarray:
    """Caratheodory purification of LP duals: a ``y' >= 0`` with at most ``max_support`` nonzeros.

    ``y >= 0`` are multipliers of rows ``G x - g <= s`` (``G (R, n)``). While more than ``n + 1`` rows carry
    mass, a direction ``v`` with ``G^T v = 0`` and ``1^T v = 0`` (a null vector of ``[G^T; 1^T]`` on the
    supported rows) exists; ``y - t v`` with ``t = min_{v_r > 0} y_r / v_r`` zeroes a row, keeps ``G^T y``
    (the certificate's equality residual) and ``1^T y`` unchanged, and, with the sign of ``v`` chosen so
    that ``g^T v >= 0``, never raises ``kappa = g^T y`` (so the lower bound ``-kappa / 1^T y`` does not
    drop). Stops when the supported rows are at most ``max_support`` or their ``[G^T; 1^T]`` has full
    column rank (a vertex). Dense: meant for the ``<= 400`` unknowns of the small problems.
    """
    y = np.array(y, dtype=np.float64)
    scale = max(float(np.abs(G).max(initial=0.0)), 1e-300)
    for _ in range(y.size):
        rows = np.flatnonzero(y > 0)
        if rows.size <= max_support:
            break
        M = np.vstack([G[rows].T / scale, np.ones((1, rows.size))])
        _, sigma, vt = np.linalg.svd(M, full_matrices=True)
        rank = int(np.sum(sigma > 1e-12 * sigma[0])) if sigma.size else 0
        if rank >= rows.size:
            break
        v = vt[-1]
        if g[rows] @ v < 0:
            v = -v
        positive = v > 1e-14 * np.abs(v).max()
        if not positive.any():
            break
        ratios = y[rows[positive]] / v[positive]
        t = ratios.min()
        y[rows] = np.clip(y[rows] - t * v, 0.0, None)
        y[rows[positive][np.argmin(ratios)]] = 0.0
    return y


def purified_support(problem: Problem, solution, support: np.ndarray, max_unknowns: int = 400):
    """The support of Caratheodory-purified duals (at most ``n + 1`` measurements) and its certificate, or
    ``None`` when purification does not apply (SOCP cones, more than ``max_unknowns`` unknowns) or its set
    is not certified. Only the rows of ``support`` are used; see :func:`purify_vertex`."""
    if problem.norm != "linf" or problem.n > max_unknowns:
        return None
    ep = explicit_program(problem, support)
    owners, columns = row_positions(problem, ep)
    row_dual = np.asarray(solution.row_dual, dtype=np.float64)
    y = np.clip(row_dual[owners, columns], 0.0, None)
    y = purify_vertex(ep.G.toarray(), ep.g, y, problem.n + 1)
    purified = np.zeros_like(row_dual)
    purified[owners, columns] = y
    pure = solution._replace(row_dual=purified)
    pure_support = np.zeros_like(support)
    pure_support[owners[y > 0]] = True
    certificate = certify_infeasible(problem, pure_support, pure)
    return (pure_support, certificate) if certificate.valid else None
