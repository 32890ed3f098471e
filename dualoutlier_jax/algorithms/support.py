"""Which measurements a dual solution names, decided with the certificate that they are infeasible."""

from __future__ import annotations

import numpy as np

from ..problems.fractional import Problem
from ..solvers.certificates import certify_infeasible


def certified_support(problem: Problem, solution, active: np.ndarray, dual_tol: float):
    """The measurements with nonzero dual mass, and the certificate that they are infeasible.

    A measurement is in the support when its mass exceeds ``tol`` times the total mass. The first
    ``tol`` of ``(dual_tol, 1e-9, 1e-12)`` whose set is certified wins: small but real vertex duals
    (simplex duals are exact to ~1e-10) join the set only when the certificate needs them, while the
    noise of an interior-point or first-order dual stays out.
    """
    mass = solution.measurement_dual * active
    total = mass.sum()
    first = None
    for tol in sorted({dual_tol, 1e-9, 1e-12}, reverse=True):
        if tol > dual_tol:
            continue
        support = active & (mass > tol * total)
        if not support.any():
            continue
        certificate = certify_infeasible(problem, support, solution)
        if certificate.valid:
            return support, certificate
        if first is None:
            first = (support, certificate)
    if first is None:
        return np.zeros_like(active), None
    return first
