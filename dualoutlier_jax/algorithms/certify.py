"""Host re-check of a traced removal, in numpy float64 and independent of the solver that produced it."""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

from ..problems.fractional import Problem
from ..solvers.certificates import (
    FeasibilityCertificate,
    InfeasibilityCertificate,
    certify_feasible,
    certify_infeasible,
)
from ..solvers.precision import require_float64
from .removal import Removal


class Certification(NamedTuple):
    """The host's verdict on one :class:`~dualoutlier_jax.algorithms.removal.Removal`.

    Attributes:
        valid: every removed set of Algorithm 1 is certified infeasible and the kept set is consistent at ``x``.
        certificates: one :class:`~dualoutlier_jax.solvers.certificates.InfeasibilityCertificate` per removed set of
            Algorithm 1, in removal order (empty for Algorithm 2, whose removal is not a sequence of such sets).
        feasibility: the :class:`~dualoutlier_jax.solvers.certificates.FeasibilityCertificate` of the kept set at ``x``.
        removed_sets: the indices removed together, in removal order (one set for Algorithm 2).
        message: why ``valid`` is False (empty when it is True).
    """

    valid: bool
    certificates: list[InfeasibilityCertificate]
    feasibility: FeasibilityCertificate
    removed_sets: list[np.ndarray]
    message: str = ""


class _Duals(NamedTuple):
    row_dual: np.ndarray
    cone_z: np.ndarray
    cone_w: np.ndarray


def removed_sets(removed_at: np.ndarray) -> list[np.ndarray]:
    """The indices removed after each program, in program order (``removed_at`` as in ``Removal``)."""
    steps = np.unique(removed_at[removed_at >= 0])
    return [np.flatnonzero(removed_at == step) for step in steps]


def _certify_one(problem: Problem, removal: Removal, rtol: float) -> Certification:
    host = jax.device_get(removal)
    removed_at = np.asarray(host.removed_at)
    sets = removed_sets(removed_at)
    certificates = []
    if removal.method == "iterated-dual":
        duals = _Duals(*(np.asarray(a, np.float64) for a in (host.row_dual, host.cone_z, host.cone_w)))
        for members in sets:
            subset = np.zeros(removed_at.shape, bool)
            subset[members] = True
            certificates.append(certify_infeasible(problem, subset, duals))
    inliers = np.asarray(host.inliers, bool)
    feasibility = certify_feasible(problem, inliers, np.asarray(host.x, np.float64), rtol=rtol)
    bad = [i for i, c in enumerate(certificates) if not c.valid]
    if bad:
        message = f"removed sets {bad} not certified infeasible: {certificates[bad[0]].message}"
    elif inliers.any() and not feasibility.valid:
        message = feasibility.explanation
    else:
        message = ""
    return Certification(not message, certificates, feasibility, sets, message)


def certify(problem: Problem, removal: Removal, *, rtol: float = 1e-6):
    """Re-check ``removal`` on the host: every removed set of Algorithm 1 by its duals (Farkas: ``y >= 0`` and
    ``||w_i|| <= z_i`` after clipping, the equality ``e = 0`` after a least-squares correction, a positive lower
    bound; :func:`~dualoutlier_jax.solvers.certificates.certify_infeasible`) and the kept set by its residuals at
    ``x`` (:func:`~dualoutlier_jax.solvers.certificates.certify_feasible`, within ``rtol``). A
    :class:`Certification` for one problem, a list of them for a batch (one leading axis)."""
    if not isinstance(removal, Removal):
        raise ValueError(f"removal must be a Removal (from dualoutlier_jax.l1 / iterated_dual), got {type(removal)}")
    require_float64(problem, "dualoutlier_jax.certify")
    if problem.batch_shape:
        if len(problem.batch_shape) != 1 or removal.inliers.shape[:1] != problem.batch_shape:
            raise ValueError(
                f"problem and removal must share one batch axis, got {problem.batch_shape} and "
                f"{removal.inliers.shape[:-1]}"
            )
        from ..problems.fractional import unstack_problems

        members = [jax.tree_util.tree_map(lambda leaf, i=i: leaf[i], removal) for i in range(problem.batch_shape[0])]
        return [_certify_one(p, r, rtol) for p, r in zip(unstack_problems(problem), members)]
    if removal.inliers.shape != (problem.num_measurements,):
        raise ValueError(f"removal holds {removal.inliers.shape} inliers for a problem of {problem.num_measurements}")
    return _certify_one(problem, removal, rtol)
