"""The result of an outlier-removal algorithm, shared by Algorithm 1, Algorithm 2 and the baselines."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..solvers.certificates import FeasibilityCertificate, InfeasibilityCertificate
from ..status import RESULTS, to_json


def checked_status(status, message: str, inliers, feasibility, certificates):
    """Downgrade a ``certified`` run (a :class:`~dualoutlier_jax.status.RESULTS` member) to ``not_certified``
    when the inlier check or a removal certificate failed, with the reason as the message."""
    if status != RESULTS.certified:
        return status, message
    if np.any(inliers) and not feasibility.valid:
        return RESULTS.not_certified, feasibility.explanation
    bad = [i for i, c in enumerate(certificates) if not c.valid]
    if bad:
        return (
            RESULTS.not_certified,
            f"removed sets {bad} not certified infeasible: {certificates[bad[0]].message}",
        )
    return status, message


_METHOD_NAMES = {"iterated-dual": "Algorithm 1", "l1": "Algorithm 2"}


@dataclass
class OutlierRemovalResult:
    """What an outlier-removal run returns (numpy arrays, single problem).

    Attributes:
        method: ``"iterated-dual"`` (Algorithm 1) or ``"l1"`` (Algorithm 2), or a baseline's name.
        norm: ``"linf"`` or ``"l2"``.
        backend: name of the program solver.
        inliers: ``(m,)`` bool, True for kept measurements (False for removed ones and padding).
        x: the solution for the inliers (internal parametrisation of the problem class).
        removed_per_iteration: indices removed by each step (one entry for Algorithm 2).
        n_solves: number of programs solved.
        max_inlier_residual: largest inlier residual at ``x`` in the user's units.
        delta: threshold in the user's units.
        status: a :class:`~dualoutlier_jax.status.RESULTS` member: ``certified``, ``not_certified``,
            ``solver_failed`` or ``iteration_limit``.
        certificates: infeasibility certificate of each removed set (Algorithm 1).
        feasibility: the check of the inlier set at ``x``.
        seconds: wall time of the run.
        message: details when the status is not ``certified``.
        solver_iterations: iterations of each program solve.
        certification_solves: programs solved on a removed set alone to certify it, when the whole
            program's duals did not (interior-point duals; see
            :func:`~dualoutlier_jax.algorithms.support.certified_support`); not counted in ``n_solves``.
        stages: per-stage counts and times of a composite method (``l1-readmit``: see
            :func:`~dualoutlier_jax.sfm.readmit.l1_readmit`; Algorithm 1 with ``groups > 1``: ``"groups"``, the
            programs and removals of each phase); empty for the paper's algorithms as stated.
    """

    method: str
    norm: str
    backend: str
    inliers: np.ndarray
    x: np.ndarray
    removed_per_iteration: list[np.ndarray]
    n_solves: int
    max_inlier_residual: float
    delta: float
    status: RESULTS
    certificates: list[InfeasibilityCertificate]
    feasibility: FeasibilityCertificate
    seconds: float
    message: str = ""
    solver_iterations: list[int] = field(default_factory=list)
    certification_solves: int = 0
    stages: dict = field(default_factory=dict)

    @property
    def n_removed(self) -> int:
        return int(sum(len(r) for r in self.removed_per_iteration))

    @property
    def removed(self) -> np.ndarray:
        """Indices of all removed measurements, in removal order."""
        if not self.removed_per_iteration:
            return np.zeros(0, dtype=int)
        return np.concatenate(self.removed_per_iteration).astype(int)

    @property
    def certified(self) -> bool:
        return bool(self.status == RESULTS.certified)

    @property
    def advice(self) -> list[str]:
        """Messages where the data looks out of the method's range (empty when none): more than half of the
        measurements removed (the dual methods break down at large outlier shares, where RANSAC belongs
        first), or a kept set too small to constrain ``x``. Diagnostics, not Python warnings."""
        kept = int(np.sum(self.inliers))
        seen = kept + self.n_removed
        if not seen:
            return []
        name = _METHOD_NAMES.get(self.method, self.method)
        messages = []
        if 2 * self.n_removed > seen:
            messages.append(
                f"{name} removed {self.n_removed} of {seen} measurements (more than half): the outlier share is "
                "probably beyond the method's breakdown point, where the kept set need not be the true inliers; "
                "run RANSAC first (--ransac; dualoutlier_jax.ransac_pipeline)"
            )
        n = np.asarray(self.x).size
        if 0 < kept <= n + 1 and kept < seen:
            messages.append(
                f"{name} kept only {kept} measurements (at most n + 1 = {n + 1}): the "
                "set is consistent for almost any data, so keeping it says little"
            )
        return messages

    def to_dict(self) -> dict:
        """JSON-ready summary (plain Python types)."""
        return {
            "method": self.method,
            "norm": self.norm,
            "backend": self.backend,
            "inliers": [bool(v) for v in self.inliers],
            "n_removed": self.n_removed,
            "n_remaining": int(np.sum(self.inliers)),
            "n_solves": int(self.n_solves),
            "certification_solves": int(self.certification_solves),
            "seconds": float(self.seconds),
            "max_inlier_residual": float(self.max_inlier_residual),
            "delta": float(self.delta),
            "status": to_json(self.status),
            "message": self.message,
            "advice": self.advice,
            "removed_per_iteration": [[int(i) for i in r] for r in self.removed_per_iteration],
            "certificates": [
                {"valid": bool(c.valid), "lower_bound": float(c.lower_bound), "size": int(len(c.measurements))}
                for c in self.certificates
            ],
            "x": [float(v) for v in np.asarray(self.x).reshape(-1)],
            **({"stages": self.stages} if self.stages else {}),
        }
