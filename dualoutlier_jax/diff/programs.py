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

from ..problems.fractional import Problem
from ..solvers.sets import safe_norm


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
    """``G (m * 2k, n)`` and ``g (m * 2k,)`` of the max-norm rows (see module docstring)."""
    A, b, c, d, delta = data.A, data.b, data.c, data.d, data.delta
    m, k, n = A.shape
    plus = A - delta * c[:, None, :]
    minus = -A - delta * c[:, None, :]
    G = jnp.stack([plus, minus], axis=2).reshape(m * 2 * k, n)
    g = jnp.stack([delta * d[:, None] - b, delta * d[:, None] + b], axis=2).reshape(m * 2 * k)
    return G, g


def cone_residuals(data: ProgramData, x: jax.Array) -> jax.Array:
    """``||A_i x + b_i||_2 - delta (c_i^T x + d_i)`` for every measurement, ``(m,)``."""
    num = jnp.einsum("mkn,n->mk", data.A, x) + data.b
    return safe_norm(num) - data.delta * (data.c @ x + data.d)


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


def hartley_transform_jax(points: jax.Array) -> jax.Array:
    """The Hartley similarity of ``(m, 2)`` points (centroid 0, mean distance sqrt(2)), differentiable."""
    centroid = jnp.mean(points, axis=0)
    spread = jnp.mean(safe_norm(points - centroid))
    scale = jnp.sqrt(2.0) / spread
    zero, one = jnp.zeros((), points.dtype), jnp.ones((), points.dtype)
    return jnp.stack(
        [
            jnp.stack([scale, zero, -scale * centroid[0]]),
            jnp.stack([zero, scale, -scale * centroid[1]]),
            jnp.stack([zero, zero, one]),
        ]
    )


def _dense_problem(A, b, c, d, *, delta_px, scale, dtype, aux: dict, norm: str, kind: str) -> Problem:
    """The dense, depth-free :class:`Problem` of the traceable builders; ``scale`` maps pixels to
    internal units (the Hartley scale of the observations), ``dtype`` is that of the observations."""
    m, _, n = A.shape
    zero = jnp.zeros(m, dtype)
    return Problem(
        A=A,
        b=b,
        c=c,
        d=d,
        cols=jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32), (m, n)),
        mask=jnp.ones(m, bool),
        delta=jnp.asarray(delta_px, dtype) * scale,
        residual_scale=jnp.full(m, 1.0, dtype) / scale,
        depth_lower=zero,
        depth_upper=zero,
        depth_weight=jnp.ones((), dtype),
        aux=aux,
        n=n,
        norm=norm,
        dense=True,
        has_depth=False,
        kind=kind,
    )


def homography_problem_jax(src, dst, delta_px, norm: str = "linf") -> Problem:
    """A traceable twin of :func:`dualoutlier_jax.problems.homography.homography_problem`.

    Same normalisation, chart (``h'_33 = 1``), row layout and units, but written in ``jnp`` without
    input checks or numpy, so the problem's coefficients are differentiable functions of the point
    coordinates ``src, dst (m, 2)`` (pixels) and of ``delta_px`` (destination pixels), and the builder
    works under ``jit`` and ``vmap``. The Hartley transforms are differentiated too. Validate real
    inputs with the library builder first (collinear or coincident points give non-finite data here).
    """
    if norm not in ("linf", "l2"):
        raise ValueError(f"norm must be 'linf' or 'l2', got {norm!r}")
    src = jnp.asarray(src)
    dst = jnp.asarray(dst)
    if src.ndim != 2 or src.shape[1] != 2 or dst.shape != src.shape:
        raise ValueError(f"src and dst must both have shape (m, 2), got {src.shape} and {dst.shape}")
    m = src.shape[0]
    T_src = hartley_transform_jax(src)
    T_dst = hartley_transform_jax(dst)
    p = src @ T_src[:2, :2].T + T_src[:2, 2]
    q = dst @ T_dst[:2, :2].T + T_dst[:2, 2]
    px, py, u, v = p[:, 0], p[:, 1], q[:, 0], q[:, 1]
    one, zero = jnp.ones(m, src.dtype), jnp.zeros(m, src.dtype)
    row_u = jnp.stack([px, py, one, zero, zero, zero, -u * px, -u * py], axis=1)
    row_v = jnp.stack([zero, zero, zero, px, py, one, -v * px, -v * py], axis=1)
    return _dense_problem(
        A=jnp.stack([row_u, row_v], axis=1),
        b=jnp.stack([-u, -v], axis=1),
        c=jnp.stack([zero, zero, zero, zero, zero, zero, px, py], axis=1),
        d=one,
        delta_px=delta_px,
        scale=T_dst[0, 0],
        dtype=src.dtype,
        aux={"T_src": T_src, "T_dst": T_dst},
        norm=norm,
        kind="homography",
    )


def triangulation_problem_jax(cameras, points, delta_px, norm: str = "linf") -> Problem:
    """A traceable twin of :func:`dualoutlier_jax.problems.triangulation.triangulation_problem`.

    Same camera scaling (each ``P_i`` times ``sign(det M_i) / ||P_i^3_{1:3}||``, so the denominator is the
    depth), Hartley normalisation of the observations, row layout and units, in ``jnp`` without input
    checks, so the coefficients are differentiable functions of the cameras ``(m, 3, 4)`` (e.g. their
    calibration or pose), the observations ``points (m, 2)`` (pixels) and ``delta_px``. The sign of
    ``det M_i`` is piecewise constant (derivative zero). Validate real inputs with the library builder
    first: singular cameras give non-finite data here.
    """
    if norm not in ("linf", "l2"):
        raise ValueError(f"norm must be 'linf' or 'l2', got {norm!r}")
    cameras = jnp.asarray(cameras)
    points = jnp.asarray(points)
    if cameras.ndim != 3 or cameras.shape[1:] != (3, 4) or points.shape != (cameras.shape[0], 2):
        raise ValueError(f"cameras must be (m, 3, 4) and points (m, 2), got {cameras.shape} and {points.shape}")
    M = cameras[:, :, :3]
    scale = jnp.sign(jax.lax.stop_gradient(jnp.linalg.det(M))) / safe_norm(M[:, 2, :])
    T = hartley_transform_jax(points)
    P = jnp.einsum("ab,mbc->mac", T, cameras * scale[:, None, None])
    uv = points @ T[:2, :2].T + T[:2, 2]
    return _dense_problem(
        A=P[:, :2, :3] - uv[:, :, None] * P[:, 2:3, :3],
        b=P[:, :2, 3] - uv * P[:, 2:3, 3],
        c=P[:, 2, :3],
        d=P[:, 2, 3],
        delta_px=delta_px,
        scale=T[0, 0],
        dtype=points.dtype,
        aux={"T": T},
        norm=norm,
        kind="triangulation",
    )
