"""The differentiable data of a dense problem, its LP rows and SOCP cone residuals, in pure JAX.

For measurement ``i`` with ``A_i (k, n)``, ``b_i (k,)``, ``c_i (n,)``, ``d_i`` and threshold ``delta``:

* LP (``norm == "linf"``): ``2k`` rows ``rho_r(x) = G_r x - g_r`` with
  ``G_r = +-A_ij - delta c_i`` and ``g_r = delta d_i -+ b_ij``, in the row order of
  :mod:`dualoutlier_jax.problems.rows` (``+e_0, -e_0, +e_1, -e_1, ...``), so ``rho_r(x) <= 0`` for all
  rows of ``i`` iff the max-norm residual of ``i`` is at most ``delta``;
* SOCP (``norm == "l2"``): one cone residual ``rho_i(x) = ||A_i x + b_i||_2 - delta (c_i^T x + d_i)``.

Everything here is a smooth function of :class:`ProgramData` (the leaves we differentiate with respect
to) and works on one problem; ``jax.vmap`` it for a batch. Only dense problems (``q == n``: homography,
triangulation) are supported; depth rows are not part of these programs.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..problems.fractional import Problem, assemble_problem
from ..problems.rows import max_norm_rows
from ..solvers.finish.compiled_cones import cone_heights


class ProgramData(NamedTuple):
    """The differentiable inputs of one program (float arrays; one problem, or a batch under vmap).

    Attributes:
        A: ``(m, k, n)`` numerator coefficients.
        b: ``(m, k)`` numerator constants.
        c: ``(m, n)`` denominator coefficients.
        d: ``(m,)`` denominator constants.
        delta: scalar threshold (internal units).
        weights: ``(m,)`` positive measurement weights of Algorithm 2 (ignored by the feasibility program).
    """

    A: jax.Array
    b: jax.Array
    c: jax.Array
    d: jax.Array
    delta: jax.Array
    weights: jax.Array


def check_problem(problem: Problem) -> None:
    """ValueError unless ``problem`` is one of the dense problems without depth rows handled here."""
    if not isinstance(problem, Problem):
        raise ValueError(f"problem must be a Problem, got {type(problem).__name__}")
    if not problem.dense:
        raise ValueError("problem: only dense problems (q == n, e.g. homography, triangulation) are supported")
    if problem.has_depth:
        raise ValueError("problem: depth rows are not supported by the differentiable programs")


def program_data(problem: Problem, weights=None, delta=None) -> ProgramData:
    """The :class:`ProgramData` of ``problem`` (single or batched), with optional ``weights`` and
    ``delta`` overriding the problem's (both may be traced, e.g. the output of a model)."""
    check_problem(problem)
    m = problem.num_measurements
    batch = problem.batch_shape
    dtype = problem.A.dtype
    w = jnp.ones(batch + (m,), dtype) if weights is None else jnp.asarray(weights, dtype)
    if w.shape[-1:] != (m,):
        raise ValueError(f"weights must have last axis of length {m}, got shape {w.shape}")
    dl = problem.delta if delta is None else jnp.asarray(delta, dtype)
    if dl.shape != problem.delta.shape:
        raise ValueError(f"delta must have the problem's delta shape {problem.delta.shape}, got {dl.shape}")
    return ProgramData(A=problem.A, b=problem.b, c=problem.c, d=problem.d, delta=dl, weights=w)


def lp_rows(data: ProgramData) -> tuple[jax.Array, jax.Array]:
    """``G (m * 2k, n)`` and ``g (m * 2k,)`` of the max-norm rows (see module docstring;
    :func:`~dualoutlier_jax.problems.rows.max_norm_rows`)."""
    coef, rhs = max_norm_rows(data.A, data.b, data.c, data.d, data.delta)
    return coef.reshape(-1, coef.shape[-1]), rhs.reshape(-1)


def cone_residuals(data: ProgramData, x: jax.Array) -> jax.Array:
    """``||A_i x + b_i||_2 - delta (c_i^T x + d_i)`` for every measurement, ``(m,)``
    (:func:`~dualoutlier_jax.solvers.finish.compiled_cones.cone_heights`)."""
    return cone_heights(data.A, data.b, data.c, data.d, data.delta, x)[2]


def program_residuals(data: ProgramData, x: jax.Array, norm: str) -> jax.Array:
    """The constraint functions ``rho(x) <= slack`` of the program: LP rows ``(m * 2k,)`` or cones ``(m,)``."""
    if norm == "linf":
        G, g = lp_rows(data)
        return G @ x - g
    return cone_residuals(data, x)


def per_measurement(rows: jax.Array, m: int, reduce) -> jax.Array:
    """``reduce`` over each measurement's rows: ``(m * r,) -> (m,)``."""
    return reduce(rows.reshape(m, -1), axis=-1)


def measurement_scores(rho: jax.Array, mask: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``margin`` (max of the measurement's rows, 0 for padding) and ``slack`` (sum of their positive
    parts) of :class:`~dualoutlier_jax.diff.result.DiffSolution` from ``rho`` (LP rows or cones)."""
    m = mask.shape[0]
    row_mask = jnp.repeat(mask, rho.shape[0] // m)
    margin = jnp.where(mask, per_measurement(rho, m, jnp.max), 0.0)
    slack = per_measurement(jnp.where(row_mask, jnp.maximum(rho, 0.0), 0.0), m, jnp.sum)
    return margin, slack


def data_problem(data: ProgramData, mask, norm: str) -> Problem:
    """The dense :class:`~dualoutlier_jax.problems.fractional.Problem` of ``data`` (internal units throughout)."""
    return assemble_problem(data.A, data.b, data.c, data.d, delta=data.delta, norm=norm, kind="diff", mask=mask)
