"""The bundle adjustments' results and the helpers they share: the RMS, rotations, projection, inlier masks
and the one mapping of a Levenberg-Marquardt run's end onto :class:`~dualoutlier_jax.status.RESULTS`."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from ..status import RESULTS


class RefineResult(NamedTuple):
    """Refined homography ``H`` (``dst ~ H src``, Frobenius norm 1, same sign as ``H0``).

    ``status`` (here and in :class:`PointRefineResult`, :class:`StructureRefineResult`) is a
    :class:`~dualoutlier_jax.status.RESULTS` member, the same words for every bundle adjustment (:func:`_outcome`):
    ``optimal`` (converged), ``iteration_limit`` (``max_steps`` first) or ``numerical_error`` (stopped short of
    both: a diverging or stalled Levenberg-Marquardt iteration, or a failed linear solve).
    """

    H: np.ndarray
    rms_before: float
    rms_after: float
    steps: int
    converged: bool
    status: RESULTS
    num_residuals: int


class PointRefineResult(NamedTuple):
    """Refined 3D point ``X`` (world coordinates)."""

    X: np.ndarray
    rms_before: float
    rms_after: float
    steps: int
    converged: bool
    status: RESULTS
    num_residuals: int


class StructureRefineResult(NamedTuple):
    """Refined cameras ``(C, 3, 4)`` (the input's scale per camera) and points ``(P, 3)``.

    ``steps`` counts Levenberg-Marquardt iterations (accepted or rejected trial steps);
    ``num_residuals`` the inlier observations used. Points without inlier observations are returned
    unchanged.
    """

    cameras: np.ndarray
    points: np.ndarray
    rms_before: float
    rms_after: float
    steps: int
    converged: bool
    status: RESULTS
    num_residuals: int


# ----------------------------------------------------------------------------------------------
# small helpers


def rms(residuals) -> jnp.ndarray:
    """``sqrt(mean_i ||r_i||^2)`` for residual vectors ``r (m, 2)``."""
    r = jnp.asarray(residuals)
    return jnp.sqrt(jnp.mean(jnp.sum(r * r, axis=-1)))


def _skew(w: jnp.ndarray) -> jnp.ndarray:
    """``[w]_x`` with ``[w]_x v = w x v``."""
    zero = jnp.zeros_like(w[0])
    return jnp.array([[zero, -w[2], w[1]], [w[2], zero, -w[0]], [-w[1], w[0], zero]])


def rodrigues(w) -> jnp.ndarray:
    """``exp([w]_x) = I + sin(t)/t [w]_x + (1 - cos(t))/t^2 [w]_x^2`` with ``t = ||w||``.

    Differentiable at ``w = 0`` (Taylor coefficients below ``t^2 = 1e-12``, where the series error is
    below float64 precision; the double ``where`` keeps the unused branch's gradient finite).
    """
    w = jnp.asarray(w)
    t2 = jnp.dot(w, w)
    small = t2 < 1e-12
    t2_safe = jnp.where(small, 1.0, t2)
    t = jnp.sqrt(t2_safe)
    a = jnp.where(small, 1.0 - t2 / 6.0, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - t2 / 24.0, (1.0 - jnp.cos(t)) / t2_safe)
    W = _skew(w)
    return jnp.eye(3, dtype=w.dtype) + a * W + b * (W @ W)


def _project(P: jnp.ndarray, X: jnp.ndarray) -> jnp.ndarray:
    """``(P X~)_{1,2} / (P X~)_3`` for one camera and one point."""
    h = P[:, :3] @ X + P[:, 3]
    return h[:2] / h[2]


def _inlier_mask(inliers, length: int, name: str = "inliers") -> np.ndarray:
    """``inliers`` as a bool ``(length,)`` array (None = all), ValueError naming it otherwise."""
    if inliers is None:
        return np.ones(length, bool)
    raw = np.asarray(inliers)
    if raw.shape != (length,):
        raise ValueError(f"{name} must have shape ({length},), got {raw.shape}")
    if raw.dtype.kind == "b":
        return raw.astype(bool)
    if raw.dtype.kind in "iuf" and np.all(np.isin(raw, (0, 1))):
        return raw.astype(bool)
    raise ValueError(f"{name} must be a boolean mask (or 0/1), got dtype {raw.dtype}")


def _outcome(converged: bool, at_step_cap: bool):
    """The ``status`` of every refinement: ``optimal``, ``iteration_limit`` or ``numerical_error``."""
    if converged:
        return RESULTS.optimal
    return RESULTS.iteration_limit if at_step_cap else RESULTS.numerical_error


def _status(result) -> tuple[bool, RESULTS]:
    ok = bool(result.result == optx.RESULTS.successful)
    return ok, _outcome(ok, bool(result.result == optx.RESULTS.nonlinear_max_steps_reached))


def _lm_solver(rtol: float, atol: float) -> optx.LevenbergMarquardt:
    # Small dense problems: QR on the (2m x n) Jacobian. rms_norm keeps the step test scale-free.
    return optx.LevenbergMarquardt(rtol=rtol, atol=atol, norm=optx.rms_norm, linear_solver=lx.QR())
