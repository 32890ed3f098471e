"""The tolerances and acceptance rules every exact finish shares, host (numpy) and compiled (``jnp``) alike.

A finish's answer is accepted only when its own certificate holds: duals inside their sets and annihilating the
rows or cone gradients (:data:`DUAL_TOL`, :data:`CONE_STATIONARITY_TOL`), and a primal-dual gap below
:data:`GAP_TOL`; rows or cones within :func:`classify_tol` of their breakpoint are ties, decided by the duals.
The rules take numpy or JAX arrays (:func:`array_module`), so the host and compiled methods apply the same test.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

CLASSIFY_TOL = 1e-12  # relative distance to a breakpoint below which a row or cone is a tie (rounding level)
DUAL_TOL = 1e-9  # dual feasibility and G^T y = 0, relative to the duals' and the data's size
GAP_TOL = 1e-9  # the primal-dual gap, relative to 1 + |value|
CONE_STATIONARITY_TOL = 1e-10  # ||sum_i z_i grad h_i||, relative to the data's scale and 1 + sum z


def array_module(*arrays):
    """``jnp`` when one of ``arrays`` is a JAX array or tracer, else ``numpy``."""
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np


def classify_tol(abs_G, abs_g, x):
    """Rows within this of their breakpoint are ties: ``CLASSIFY_TOL (|G| |x| + |g|)`` (``|G|``, ``|g|`` given)."""
    return CLASSIFY_TOL * (abs_G @ abs(x) + abs_g + 1e-300)


def gap_ok(value, dual):
    """Whether the primal-dual gap is within ``GAP_TOL (1 + |value|)``."""
    return abs(value - dual) <= GAP_TOL * (1.0 + abs(value))


def newton_converged(step, x, previous, strict):
    """Whether Newton's method stops after ``step``.

    While the active set may still change, it stops at rounding level: a step below ``1e-13`` relative, or below
    ``1e-11`` relative and no longer halving (quadratic convergence has reached the noise floor). Once the set has
    settled (``strict``) it runs until a step is below ``1e-15`` relative (or the step cap), as the accepted point
    should be as exact as float64 allows.
    """
    xp = array_module(step, x)
    size, scale = xp.max(xp.abs(step)), 1.0 + xp.max(xp.abs(x))
    loose = (size <= 1e-13 * scale) | ((size <= 1e-11 * scale) & (size > 0.5 * previous))
    return xp.where(strict, size <= 1e-15 * scale, loose)
