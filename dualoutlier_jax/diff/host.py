"""Exact forward solves on the host, reachable from traced code through ``jax.pure_callback``.

The library's own exact solver is used: :class:`~dualoutlier_jax.solvers.pdhg.PDHGBackend` (PDHG screen,
then the exact finish of :mod:`dualoutlier_jax.solvers.finish`: an active-set simplex to an LP vertex,
or Newton's method on the KKT system of the active cones). The callback is vectorised
(``vmap_method="expand_dims"``): under ``jax.vmap`` the whole batch goes to one ``solve_batch`` call.

The outputs are constants for differentiation (the derivative rules live in
:mod:`dualoutlier_jax.diff.lp` and :mod:`dualoutlier_jax.diff.socp`).
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..problems.fractional import Problem
from ..solvers.pdhg import PDHGBackend
from ..solvers.results import Status
from .programs import ProgramData

_BACKEND = PDHGBackend()


class HostSolution(NamedTuple):
    """Exact primal-dual solution of one program (a leading batch axis under vmap).

    ``row_dual (m, 2k)`` for LPs, ``cone_z (m,)`` for SOCPs (the other is zero); ``status`` an int
    :class:`~dualoutlier_jax.solvers.results.Status` (0 = optimal, exact finish succeeded).
    """

    x: jax.Array
    row_dual: jax.Array
    cone_z: jax.Array
    status: jax.Array
    exact: jax.Array


def _solve_on_host(program: str, norm: str, A, b, c, d, delta, mask, weights):
    base = {"A": 3, "b": 2, "c": 2, "d": 1, "delta": 0, "mask": 1, "weights": 1}
    arrays = {"A": A, "b": b, "c": c, "d": d, "delta": delta, "mask": mask, "weights": weights}
    arrays = {key: np.asarray(value) for key, value in arrays.items()}
    lead = np.broadcast_shapes(*(arr.shape[: arr.ndim - base[key]] for key, arr in arrays.items()))
    size = int(np.prod(lead)) if lead else 1
    flat = {}
    for key, arr in arrays.items():
        tail = arr.shape[arr.ndim - base[key] :]
        flat[key] = np.broadcast_to(arr, lead + tail).reshape((size,) + tail)
    m, k, n = flat["A"].shape[1:]
    batch = Problem(
        A=jnp.asarray(flat["A"], jnp.float64),
        b=jnp.asarray(flat["b"], jnp.float64),
        c=jnp.asarray(flat["c"], jnp.float64),
        d=jnp.asarray(flat["d"], jnp.float64),
        cols=jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32), (size, m, n)),
        mask=jnp.asarray(flat["mask"], bool),
        delta=jnp.asarray(flat["delta"], jnp.float64),
        residual_scale=jnp.ones((size, m)),
        depth_lower=jnp.zeros((size, m)),
        depth_upper=jnp.zeros((size, m)),
        depth_weight=jnp.ones((size,)),
        aux={},
        n=n,
        norm=norm,
        dense=True,
        has_depth=False,
        kind="diff",
    )
    weights = np.where(flat["mask"], flat["weights"], 0.0) if program == "l1" else None
    # The exact finish tries Newton steps that may overflow before it rejects them (its status says
    # so); those numpy RuntimeWarnings carry no information here and must not escape the callback.
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        solutions = _BACKEND.solve_batch(batch, program, weights=weights)
    r = 2 * k if norm == "linf" else 0
    x = np.stack([s.x for s in solutions]).astype(A.dtype)
    row = np.stack([s.row_dual.reshape(m, r) for s in solutions]).astype(A.dtype)
    cone = np.stack([s.cone_z for s in solutions]).astype(A.dtype)
    status = np.array([int(s.status) for s in solutions], np.int32)
    exact = np.array(
        [int(s.status) == Status.OPTIMAL and s.message.startswith(("exact vertex", "exact KKT")) for s in solutions]
    )
    shape = lambda arr: arr.reshape(lead + arr.shape[1:])
    return shape(x), shape(row), shape(cone), shape(status), shape(exact)


def host_solve(program: str, norm: str, data: ProgramData, mask: jax.Array) -> HostSolution:
    """Solve ``program`` (``"feasibility"`` or ``"l1"``) exactly for one problem (vmap for a batch)."""
    m, k, n = data.A.shape
    r = 2 * k if norm == "linf" else 0
    dtype = data.A.dtype
    shapes = (
        jax.ShapeDtypeStruct((n,), dtype),
        jax.ShapeDtypeStruct((m, r), dtype),
        jax.ShapeDtypeStruct((m,), dtype),
        jax.ShapeDtypeStruct((), jnp.int32),
        jax.ShapeDtypeStruct((), bool),
    )
    args = jax.lax.stop_gradient((data.A, data.b, data.c, data.d, data.delta, data.weights))
    A, b, c, d, delta, weights = args
    out = jax.pure_callback(
        lambda *a: _solve_on_host(program, norm, *a),
        shapes,
        A,
        b,
        c,
        d,
        delta,
        mask,
        weights,
        vmap_method="expand_dims",
    )
    return HostSolution(*out)
