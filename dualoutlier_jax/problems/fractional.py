"""The problem pytree shared by every problem class: quasi-convex fractional residuals.

Every measurement ``i`` has a residual

    r_i(x) = ||A_i x + b_i||_p / (c_i^T x + d_i),     p = inf (LP) or 2 (SOCP),

that must satisfy ``r_i(x) <= delta``, optionally together with depth bounds
``lower_i <= c_i^T x + d_i <= upper_i`` (known-rotation structure and motion). ``A_i`` is ``k x n``
with ``k`` the measurement dimension (1 for 1D cameras, 2 for images).

Storage is block-sparse: measurement ``i`` touches the ``q`` columns ``cols[i]`` of ``x`` only, with
local coefficients ``A[i] (k, q)`` and ``c[i] (q,)``. Small dense problems use ``q == n`` and
``cols[i] == arange(n)`` (``dense=True``), so the same pytree serves a batch of ten thousand
homographies and one structure-and-motion problem with 15,000 unknowns.

A batch is the same pytree with a leading axis on every array leaf; padded measurements have
``mask == False`` and zero coefficients. Static fields (``n``, ``norm``, ...) are shared by the batch.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .normalise import as_mask, as_real_array, check_delta

Norm = Literal["linf", "l2"]
NORMS = ("linf", "l2")


class Problem(eqx.Module):
    """Measurements with fractional residuals, in the solver's internal (normalised) units.

    Attributes:
        A: ``(m, k, q)`` numerator coefficients on the local columns.
        b: ``(m, k)`` numerator constants.
        c: ``(m, q)`` denominator coefficients on the local columns.
        d: ``(m,)`` denominator constants.
        cols: ``(m, q)`` int32 global column of each local column.
        mask: ``(m,)`` bool, True for real measurements, False for padding.
        delta: scalar threshold in internal units.
        residual_scale: ``(m,)`` factor from internal residual units to the user's units (pixels).
        depth_lower, depth_upper: ``(m,)`` bounds on ``c_i^T x + d_i`` (used when ``has_depth``).
        depth_weight: scalar multiplying the depth rows in the programs (their cost relative to
            reprojection rows in the L1 objective).
        aux: dict of arrays a problem class needs to decode ``x`` (normalising transforms).
        n: number of unknowns (static).
        norm: ``"linf"`` (max-norm residual, LP) or ``"l2"`` (Euclidean, SOCP) (static).
        dense: True when ``cols[i] == arange(n)`` for every ``i`` (static).
        has_depth: True when the depth bounds are part of the problem (static).
        kind: name of the problem class, e.g. ``"homography"`` (static).
        angular: True when user units are degrees of angle, ``atan`` of the ratio (static).
    """

    A: jax.Array
    b: jax.Array
    c: jax.Array
    d: jax.Array
    cols: jax.Array
    mask: jax.Array
    delta: jax.Array
    residual_scale: jax.Array
    depth_lower: jax.Array
    depth_upper: jax.Array
    depth_weight: jax.Array
    aux: dict
    n: int = eqx.field(static=True)
    norm: str = eqx.field(static=True)
    dense: bool = eqx.field(static=True)
    has_depth: bool = eqx.field(static=True)
    kind: str = eqx.field(static=True)
    angular: bool = eqx.field(static=True, default=False)

    @property
    def num_measurements(self) -> int:
        """Padded number of measurements ``m`` (the last-but-two axis of ``A``)."""
        return self.A.shape[-3]

    @property
    def measurement_dim(self) -> int:
        """``k``: rows of each ``A_i`` (2 for image measurements)."""
        return self.A.shape[-2]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Leading batch axes (``()`` for a single problem)."""
        return self.A.shape[:-3]

    @property
    def delta_user(self) -> jax.Array:
        """The threshold in the user's units (pixels, or degrees for angular problems)."""
        return user_delta(self)


def make_problem(
    A,
    b,
    c,
    d,
    *,
    delta,
    norm: str,
    kind: str,
    cols=None,
    n: int | None = None,
    mask=None,
    residual_scale=None,
    depth_lower=None,
    depth_upper=None,
    depth_weight: float = 1.0,
    aux: dict | None = None,
    angular: bool = False,
) -> Problem:
    """Validate a single (unbatched) problem's arrays (ValueError naming the field) and :func:`assemble_problem`
    it."""
    if norm not in NORMS:
        raise ValueError(f"norm must be one of {NORMS}, got {norm!r}")
    A = as_real_array(A, "A")
    if A.ndim != 3:
        raise ValueError(f"A must have shape (m, k, q), got {A.shape}")
    m, k, q = A.shape
    b, c, d = as_real_array(b, "b"), as_real_array(c, "c"), as_real_array(d, "d")
    for name, arr, size in (("b", b, m * k), ("c", c, m * q), ("d", d, m)):
        if arr.size != size:
            raise ValueError(f"{name} must hold {size} entries for A of shape {A.shape}, got shape {arr.shape}")
    b, c, d = b.reshape(m, k), c.reshape(m, q), d.reshape(m)
    dense = cols is None
    if dense:
        n = q
        cols = np.broadcast_to(np.arange(q, dtype=np.int32), (m, q))
    else:
        cols = np.asarray(cols, dtype=np.int32).reshape(m, q)
        if n is None:
            raise ValueError("n is required with cols")
        if m and (cols.min() < 0 or cols.max() >= n):
            raise ValueError(f"cols must lie in [0, {n}); got range [{cols.min()}, {cols.max()}]")
    mask = np.ones(m, bool) if mask is None else as_mask(np.asarray(mask).reshape(-1), "mask", m)
    residual_scale = (
        np.ones(m) if residual_scale is None else np.broadcast_to(np.asarray(residual_scale, np.float64), (m,))
    )
    has_depth = depth_lower is not None or depth_upper is not None
    lower = np.broadcast_to(np.asarray(-np.inf if depth_lower is None else depth_lower, np.float64), (m,))
    upper = np.broadcast_to(np.asarray(np.inf if depth_upper is None else depth_upper, np.float64), (m,))
    if has_depth and not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise ValueError("depth_lower and depth_upper must both be finite when depth bounds are used")
    if has_depth and np.any(lower >= upper):
        raise ValueError("depth_lower must be < depth_upper")
    for name, arr in (("A", A), ("b", b), ("c", c), ("d", d)):
        bad = ~np.isfinite(arr)
        if bad.any():
            index = int(np.argwhere(bad.reshape(m, -1).any(axis=1))[0, 0])
            raise ValueError(f"{name} has a non-finite entry at measurement {index}")
    delta = check_delta(delta)
    if depth_weight <= 0 or not np.isfinite(depth_weight):
        raise ValueError(f"depth_weight must be positive, got {depth_weight}")
    return assemble_problem(
        A,
        b,
        c,
        d,
        delta=delta,
        norm=norm,
        kind=kind,
        cols=None if dense else cols,
        n=n,
        mask=mask,
        residual_scale=np.array(residual_scale),
        depth_lower=lower if has_depth else None,
        depth_upper=upper if has_depth else None,
        depth_weight=float(depth_weight),
        aux=aux,
        angular=angular,
    )


def assemble_problem(
    A,
    b,
    c,
    d,
    *,
    delta,
    norm: str,
    kind: str,
    cols=None,
    n: int | None = None,
    mask=None,
    residual_scale=None,
    depth_lower=None,
    depth_upper=None,
    depth_weight=1.0,
    aux: dict | None = None,
    angular: bool = False,
) -> Problem:
    """A single :class:`Problem` from arrays of the right shapes (numpy or ``jnp``, possibly traced), with no
    checks: the builders validate concrete inputs first (:func:`make_problem`), and every float leaf stays a
    differentiable function of the caller's inputs. ``cols=None`` is a dense problem on ``n = q`` unknowns;
    ``depth_lower``/``depth_upper`` (both or neither) add the depth rows."""
    A = jnp.asarray(A)
    m, _, q = A.shape
    dtype = A.dtype
    dense = cols is None
    if dense:
        n = q
        cols = jnp.broadcast_to(jnp.arange(q, dtype=jnp.int32), (m, q))
    has_depth = depth_lower is not None
    full = lambda value, fill: jnp.broadcast_to(jnp.asarray(fill if value is None else value, dtype), (m,))  # noqa: E731
    return Problem(
        A=A,
        b=jnp.asarray(b, dtype),
        c=jnp.asarray(c, dtype),
        d=jnp.asarray(d, dtype),
        cols=jnp.asarray(cols, jnp.int32),
        mask=jnp.ones(m, bool) if mask is None else jnp.asarray(mask, bool),
        delta=jnp.asarray(delta, dtype),
        residual_scale=full(residual_scale, 1.0),
        depth_lower=full(depth_lower, 0.0),
        depth_upper=full(depth_upper, 0.0),
        depth_weight=jnp.asarray(depth_weight, dtype),
        aux={key: jnp.asarray(value) for key, value in (aux or {}).items()},
        n=int(n),
        norm=norm,
        dense=dense,
        has_depth=has_depth,
        kind=kind,
        angular=angular,
    )


def with_norm(problem: Problem, norm: str) -> Problem:
    """The same measurements with the other residual norm (``"linf"`` or ``"l2"``)."""
    if norm not in NORMS:
        raise ValueError(f"norm must be one of {NORMS}, got {norm!r}")
    return dataclasses.replace(problem, norm=norm)


FLOAT_FIELDS = ("A", "b", "c", "d", "delta", "residual_scale", "depth_lower", "depth_upper", "depth_weight")


def with_dtype(problem: Problem, dtype) -> Problem:
    """The same problem with every floating-point leaf (coefficients, ``delta``, scales, depth bounds and
    the floating ``aux`` arrays) cast to ``dtype`` (``jnp.float32`` or ``jnp.float64``).

    Integer and boolean leaves (``cols``, ``mask``) are kept. Raises ValueError naming the field when the
    cast overflows (a finite value beyond the range of ``dtype``, e.g. ``|A| > 3.4e38`` for float32).
    """
    dtype = jnp.dtype(dtype)
    if dtype not in (jnp.dtype(jnp.float32), jnp.dtype(jnp.float64)):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")

    def cast(name, leaf):
        leaf = jnp.asarray(leaf)
        if not jnp.issubdtype(leaf.dtype, jnp.floating) or leaf.dtype == dtype:
            return leaf
        out = leaf.astype(dtype)
        overflow = jnp.isfinite(leaf) & ~jnp.isfinite(out)
        if bool(jnp.any(overflow)):
            raise ValueError(f"with_dtype: {name} has an entry outside the range of {dtype}")
        return out

    leaves = tuple(cast(name, getattr(problem, name)) for name in FLOAT_FIELDS)
    aux = {key: cast(f"aux[{key!r}]", value) for key, value in problem.aux.items()}
    problem = eqx.tree_at(lambda p: tuple(getattr(p, name) for name in FLOAT_FIELDS), problem, leaves)
    return eqx.tree_at(lambda p: p.aux, problem, aux)


def with_mask(problem: Problem, mask) -> Problem:
    """The problem restricted to ``mask & problem.mask``."""
    return eqx.tree_at(lambda p: p.mask, problem, jnp.logical_and(problem.mask, jnp.asarray(mask, bool)))


MEASUREMENT_FIELDS = ("A", "b", "c", "d", "cols", "mask", "residual_scale", "depth_lower", "depth_upper")


def pad_measurements(problem: Problem, multiple: int) -> Problem:
    """A single problem with its measurement axis padded to a multiple of ``multiple`` by masked
    measurements (zero coefficients, ``d = 1``, column 0), which every program and residual ignores."""
    if problem.batch_shape:
        raise ValueError("pad_measurements takes a single problem")
    m = problem.num_measurements
    extra = (-m) % int(multiple)
    if extra == 0:
        return problem
    fills = {"d": 1.0, "mask": False, "residual_scale": 1.0, "depth_upper": 1.0}

    def grow(name):
        leaf = getattr(problem, name)
        if name == "cols" and problem.dense:
            return jnp.broadcast_to(jnp.arange(problem.n, dtype=leaf.dtype), (m + extra, problem.n))
        widths = [(0, extra)] + [(0, 0)] * (leaf.ndim - 1)
        return jnp.pad(leaf, widths, constant_values=fills.get(name, 0))

    return eqx.tree_at(
        lambda p: tuple(getattr(p, name) for name in MEASUREMENT_FIELDS),
        problem,
        tuple(grow(name) for name in MEASUREMENT_FIELDS),
    )


def host_copy(problem: Problem) -> Problem:
    """``problem`` with numpy leaves, for the formulas below with ``xp=np``: float64 on the host and nothing compiled,
    as the host's certificates want them. (A problem with numpy leaves is still a :class:`Problem`: without
    ``xp=np`` the formulas stay ``jnp``, as they must under ``jit``, ``vmap`` and ``grad``.)"""
    return jax.tree_util.tree_map(np.asarray, problem)


def user_delta(problem: Problem, xp=jnp):
    """The threshold in the user's units (:attr:`Problem.delta_user`), in the array namespace ``xp``."""
    scale = xp.max(xp.where(problem.mask, problem.residual_scale, 0.0), axis=-1)
    if problem.angular:
        return xp.degrees(xp.arctan(problem.delta)) * xp.ones_like(scale)
    return problem.delta * scale


def numerators(problem: Problem, x: jax.Array, xp=jnp) -> jax.Array:
    """``A_i x + b_i`` for every measurement, shape ``(m, k)`` (single problem; ``xp``: the array namespace,
    ``np`` on a :func:`host_copy`, as for every formula below)."""
    if problem.dense:
        return xp.einsum("mkq,q->mk", problem.A, x) + problem.b
    return xp.einsum("mkq,mq->mk", problem.A, x[problem.cols]) + problem.b


def denominators(problem: Problem, x: jax.Array, xp=jnp) -> jax.Array:
    """``c_i^T x + d_i`` for every measurement, shape ``(m,)`` (single problem)."""
    if problem.dense:
        return problem.c @ x + problem.d
    return xp.sum(problem.c * x[problem.cols], axis=-1) + problem.d


def residual_ratios(problem: Problem, x: jax.Array, xp=jnp) -> jax.Array:
    """Residuals in internal units; ``inf`` where the denominator is not positive (point behind
    the camera, or on its principal plane), 0 for padding."""
    num = numerators(problem, x, xp)
    den = denominators(problem, x, xp)
    size = xp.max(xp.abs(num), axis=-1) if problem.norm == "linf" else xp.linalg.norm(num, axis=-1)
    ratio = xp.where(den > 0, size / xp.where(den > 0, den, 1.0), xp.inf)
    return xp.where(problem.mask, ratio, 0.0)


def residuals(problem: Problem, x: jax.Array, xp=jnp) -> jax.Array:
    """Residuals in the user's units (pixels; degrees for angular problems), shape ``(m,)``.

    Padded measurements get 0; a measurement whose denominator is not positive gets ``inf``.
    Works on a single problem; ``jax.vmap`` it for a batch (``xp=np`` on a :func:`host_copy`).
    """
    ratio = residual_ratios(problem, x, xp)
    if problem.angular:
        return xp.degrees(xp.arctan(ratio))
    return ratio * problem.residual_scale


def depth_violations(problem: Problem, x: jax.Array, xp=jnp) -> jax.Array:
    """``max(0, lower - depth, depth - upper)`` per measurement (0 without depth bounds)."""
    if not problem.has_depth:
        return xp.zeros(problem.num_measurements)
    den = denominators(problem, x, xp)
    viol = xp.maximum(0.0, xp.maximum(problem.depth_lower - den, den - problem.depth_upper))
    return xp.where(problem.mask, viol, 0.0)


def num_rows_per_measurement(problem: Problem) -> int:
    """LP rows per measurement: ``2k`` residual rows (linf only) plus 2 depth rows if present."""
    rows = 2 * problem.measurement_dim if problem.norm == "linf" else 0
    return rows + (2 if problem.has_depth else 0)


def stack_problems(problems: list[Problem]) -> Problem:
    """Pad a list of single problems to a common ``m`` and stack them along a new leading axis.

    All problems must share ``n``, ``k``, ``q`` and the static fields. Padded measurements have
    ``mask = False``, zero coefficients and ``d = 1``. A host function (numpy), not traceable.
    """
    if not problems:
        raise ValueError("problems must be a non-empty list (an empty batch has nothing to solve)")
    first = problems[0]
    for index, problem in enumerate(problems):
        if problem.batch_shape:
            raise ValueError(f"problems[{index}] is already batched")
        same = (problem.n, problem.norm, problem.dense, problem.has_depth, problem.kind, problem.angular)
        ref = (first.n, first.norm, first.dense, first.has_depth, first.kind, first.angular)
        if same != ref or problem.A.shape[1:] != first.A.shape[1:]:
            raise ValueError(f"problems[{index}] differs from problems[0] in size or static fields")
        if set(problem.aux) != set(first.aux):
            raise ValueError(f"problems[{index}] has different aux keys")
    m_max = max(p.num_measurements for p in problems)

    # On the host: jnp.pad and jnp.stack dispatch per leaf and per problem (about 5 ms a paper homography,
    # more than its whole batched solve); numpy pads and stacks, and each stacked leaf moves to the device once.
    def pad(problem: Problem) -> Problem:
        extra = m_max - problem.num_measurements
        if extra == 0:
            return problem

        def grow(leaf, fill):
            leaf = np.asarray(leaf)
            widths = [(0, extra)] + [(0, 0)] * (leaf.ndim - 1)
            return np.pad(leaf, widths, constant_values=fill)

        cols = np.asarray(problem.cols)
        return eqx.tree_at(
            lambda p: (p.A, p.b, p.c, p.d, p.cols, p.mask, p.residual_scale, p.depth_lower, p.depth_upper),
            problem,
            (
                grow(problem.A, 0.0),
                grow(problem.b, 0.0),
                grow(problem.c, 0.0),
                grow(problem.d, 1.0),
                grow(cols, 0)
                if not problem.dense
                else np.broadcast_to(np.arange(problem.n, dtype=cols.dtype), (m_max, problem.n)),
                grow(problem.mask, False),
                grow(problem.residual_scale, 1.0),
                grow(problem.depth_lower, 0.0),
                grow(problem.depth_upper, 1.0),
            ),
        )

    padded = [pad(p) for p in problems]
    return jax.tree_util.tree_map(
        lambda *leaves: jax.device_put(np.stack([np.asarray(leaf) for leaf in leaves])), *padded
    )


def map_over_batch(run, problem: Problem, **kwargs) -> list:
    """``[run(p, **kwargs) for p in device_problems(problem)]``: a per-problem function over a batch."""
    return [run(p, **kwargs) for p in device_problems(problem)]


def device_problems(batch: Problem) -> list[Problem]:
    """:func:`unstack_problems`, each problem put on the device once (its solves then do not copy it again)."""
    return [jax.device_put(p) for p in unstack_problems(batch)]


def unstack_problems(batch: Problem) -> list[Problem]:
    """Split a batch with one leading axis into single problems (padding kept). Their leaves are numpy views
    of one host copy of the batch (numpy scalars for per-problem scalars such as ``delta``): indexing each
    device leaf per problem costs about 0.1 ms a leaf (1.4 ms a paper homography, a third of its batched
    solve), a view microseconds. Jitted functions take them as they take device arrays, copying them to the
    device on each call: :func:`device_problems` puts each problem on the device once."""
    if len(batch.batch_shape) != 1:
        raise ValueError(f"expected one batch axis, got batch shape {batch.batch_shape}")
    host = jax.device_get(batch)
    return [jax.tree_util.tree_map(lambda leaf, i=i: leaf[i], host) for i in range(batch.batch_shape[0])]
