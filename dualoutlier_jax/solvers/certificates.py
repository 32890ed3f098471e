"""Certificates that make every removal checkable, independent of the solver that produced it.

Infeasibility of a measurement set S (the set removed by one Algorithm 1 step). For dual multipliers
``y_r >= 0`` on the linear rows of S and ``(z_i, w_i)`` with ``||w_i||_2 <= z_i`` on its cones, every
``(x, s)`` feasible for the feasibility program restricted to S satisfies

    F(x) = sum_i [delta z_i (c_i^T x + d_i) + w_i^T (A_i x + b_i)] - sum_r y_r (G_r x - g_r) >= -s (1^T y + 1^T z).

``F(x) = e^T x + kappa`` is affine. If ``e = 0`` and ``kappa < 0`` then ``s >= -kappa / (1^T y + 1^T z) > 0``
for every x: S cannot be made consistent (no x has all residuals of S <= delta), so S contains at least
one outlier (the paper's Section 2.2). The solver's duals are cleaned first: signs clipped, ``w``
pulled into its cone, and ``e`` driven to zero by a least-squares correction of ``w`` and of the
supported ``y`` (the correction is checked, not trusted). The certificate is valid when the corrected
multipliers satisfy every sign and cone condition exactly and ``||e||_inf <= equality_tol`` times the
size of the data; ``lower_bound = -kappa / (1^T y + 1^T z)`` is then a lower bound on the optimal ``s``.

Feasibility of the kept set: an ``x`` whose residuals are all ``<= delta (1 + rtol)`` in the user's
units, with depth bounds held within ``rtol``; checked on the residuals themselves, not on a gap.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..problems.fractional import Problem, denominators, depth_violations, host_copy, residuals, user_delta
from ..problems.rows import local_program, row_positions
from .results import ProgramSolution


class InfeasibilityCertificate(NamedTuple):
    """Proof that a measurement set has no common solution within delta.

    Attributes:
        valid: True when the multipliers prove ``min s >= lower_bound > 0``.
        lower_bound: lower bound on the optimal ``s`` of the restricted feasibility program
            (internal units); <= 0 means nothing was proved.
        equality_residual: ``||e||_inf`` after the correction, relative to the data's size.
        measurements: indices of the set S.
        message: why the certificate failed (empty when valid).
    """

    valid: bool
    lower_bound: float
    equality_residual: float
    measurements: np.ndarray
    message: str = ""


class FeasibilityCertificate(NamedTuple):
    """Check of an inlier set at a point ``x``.

    Attributes:
        valid: True when every inlier residual is ``<= delta (1 + rtol)`` and depth bounds hold.
        max_residual: largest inlier residual in the user's units (pixels).
        max_depth_violation: largest depth-bound violation among the inliers (internal units).
        delta: the threshold in the user's units.
        min_denominator: smallest ``c_i^T x + d_i`` among the inliers (internal units); a value near 0
            means the set is consistent only in the limit of points mapped to infinity.
    """

    valid: bool
    max_residual: float
    max_depth_violation: float
    delta: float
    min_denominator: float = float("nan")

    @property
    def explanation(self) -> str:
        """Why the check failed (empty when valid)."""
        if self.valid:
            return ""
        text = f"max inlier residual {self.max_residual:.6g} exceeds delta {self.delta:.6g}"
        if not np.isfinite(self.min_denominator) or self.min_denominator <= 1e-9:
            text += (
                f"; a kept measurement has denominator {self.min_denominator:.3g} at x (consistent only with "
                "points mapped to infinity: a degenerate configuration for this model)"
            )
        return text


def _flat_row_duals(problem: Problem, ep, row_dual: np.ndarray) -> np.ndarray:
    """The ``(m, r)`` dual layout of :class:`ProgramSolution` in the flat order of ``explicit_program``."""
    owners, columns = row_positions(problem, ep)
    return np.asarray(row_dual)[owners, columns]


def certify_infeasible(
    problem: Problem,
    subset,
    solution: ProgramSolution,
    *,
    equality_tol: float = 1e-9,
    support_tol: float = 1e-12,
) -> InfeasibilityCertificate:
    """Certify that the measurements in ``subset`` (bool ``(m,)``) are jointly infeasible.

    Uses the feasibility-program duals of ``solution`` restricted to ``subset``; see the module
    docstring for the inequality that is verified. Single problem, numpy.
    """
    subset = np.asarray(subset, bool) & np.asarray(problem.mask, bool)
    idx = np.flatnonzero(subset)
    if idx.size == 0:
        return InfeasibilityCertificate(False, 0.0, 0.0, idx, "empty set")
    # Only the columns the set touches enter F's coefficient e; the others are zero (dense work stays small).
    ep = local_program(problem, subset)
    G = ep.G
    y = np.clip(_flat_row_duals(problem, ep, np.asarray(solution.row_dual)), 0.0, None)
    delta = ep.delta
    k = ep.k
    if ep.cone_owner.size:
        z = np.clip(np.asarray(solution.cone_z)[ep.cone_owner], 0.0, None)
        w = np.asarray(solution.cone_w)[ep.cone_owner].reshape(-1, k).copy()
        norms = np.linalg.norm(w, axis=1)
        shrink = np.where(norms > z, z / np.where(norms > 0, norms, 1.0), 1.0)
        w *= shrink[:, None]
    else:
        z = np.zeros(0)
        w = np.zeros((0, k))
    cone_A, cone_C = ep.cone_A, ep.cone_c
    total = y.sum() + z.sum()
    if total <= 0:
        return InfeasibilityCertificate(False, 0.0, 0.0, idx, "the duals vanish on this set")
    scale = max(np.abs(G).max(initial=0.0), np.abs(cone_A).max(initial=0.0), delta * np.abs(cone_C).max(initial=0.0))
    scale = max(scale, 1e-300)

    def coefficient(y, z, w):
        return delta * cone_C.T @ z + cone_A.T @ w.reshape(-1) - G.T @ y

    support = y > support_tol * total
    for _ in range(20):
        e = coefficient(y, z, w)
        if np.abs(e).max(initial=0.0) <= 1e-15 * scale * total:
            break
        # Least-squares correction of the supported y, of w and of z: [-G_S^T, A^T, delta C^T] step = -e,
        # then restore the signs (y >= 0) and the cones (z_i >= ||w_i||) and repeat.
        M = np.hstack([-G[support].T, cone_A.T, delta * cone_C.T])
        step = np.linalg.lstsq(M, -e, rcond=None)[0]
        ns, nw = int(support.sum()), w.size
        y[support] += step[:ns]
        w = w + step[ns : ns + nw].reshape(w.shape)
        z = z + step[ns + nw :]
        y = np.clip(y, 0.0, None)
        if w.size:
            z = np.maximum(z, np.linalg.norm(w, axis=1))
    e = coefficient(y, z, w)
    total = y.sum() + z.sum()
    if not (np.isfinite(total) and total > 0):
        return InfeasibilityCertificate(False, 0.0, float("inf"), idx, "the corrected duals vanish")
    residual = float(np.abs(e).max(initial=0.0) / (scale * total))
    kappa = float(delta * ep.cone_d @ z + ep.cone_b @ w.reshape(-1) + ep.g @ y)
    lower = -kappa / total
    if residual > equality_tol:
        return InfeasibilityCertificate(
            False, lower, residual, idx, f"dual equality residual {residual:.2e} above {equality_tol:.0e}"
        )
    if lower <= 0:
        return InfeasibilityCertificate(False, lower, residual, idx, "the dual bound is not positive")
    return InfeasibilityCertificate(True, lower, residual, idx)


def depth_tolerance(problem: Problem, rtol, xp=np):
    """The largest depth violation the kept-set rule allows: ``rtol * max(1, max |lower|)`` (the bounds' size), with
    ``xp`` numpy (host leaves) or ``jax.numpy`` (inside a trace)."""
    if not problem.has_depth:
        return rtol
    return rtol * xp.max(xp.abs(xp.asarray(problem.depth_lower)), initial=1.0)


def certify_feasible(problem: Problem, inliers, x, *, rtol: float = 1e-6) -> FeasibilityCertificate:
    """Check that ``x`` has residual ``<= delta (1 + rtol)`` on every inlier (user's units), and that
    the depth bounds hold within ``rtol`` (times the bound's size) on the inliers."""
    problem = host_copy(problem)  # numpy from here: float64, and nothing to compile for a new problem's shapes
    inliers = np.asarray(inliers, bool) & np.asarray(problem.mask, bool)
    x = np.asarray(x, dtype=np.float64)
    delta = float(user_delta(problem, np))
    if not np.all(np.isfinite(x)):
        return FeasibilityCertificate(False, float("inf"), float("inf"), delta, float("nan"))
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # an inf residual is an answer, not a fault
        res = residuals(problem, x, np)
        depth = depth_violations(problem, x, np)
        den = denominators(problem, x, np)
    max_res = float(res[inliers].max(initial=0.0))
    max_depth = float(depth[inliers].max(initial=0.0))
    valid = max_res <= delta * (1.0 + rtol) and max_depth <= float(depth_tolerance(problem, rtol))
    min_den = float(den[inliers].min(initial=np.inf))
    return FeasibilityCertificate(bool(valid), max_res, max_depth, delta, min_den)
