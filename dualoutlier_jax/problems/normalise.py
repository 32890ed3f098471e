"""Shared input validation and the normalisations of the problem builders.

Hartley normalisation of image points ``u_i`` (pixels) is the similarity

    T = [[s, 0, -s cx], [0, s, -s cy], [0, 0, 1]],   s = sqrt(2) / mean_i ||u_i - c||,

with ``c`` the centroid, so that the normalised points have centroid 0 and mean distance sqrt(2).
A residual measured in normalised units is ``s`` times the residual in pixels. A camera ``P_i`` with left block
``M_i`` is normalised by the factor ``sign(det M_i) / ||m3_i||``, after which ``m3_i^T X + p34`` is the depth.

The formulas (:func:`similarity`, :func:`camera_scale`) are written once in ``jnp`` and are differentiable and
traceable; the host checks (:func:`hartley_transform`, :func:`normalised_camera_scale`) call them on concrete
inputs and raise ValueError naming the field where the normalisation is undefined.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def as_real_array(value, name: str) -> np.ndarray:
    """``value`` as a fresh float64 array; ValueError naming ``name`` for anything that is not an array of
    real numbers: ragged nesting, strings, complex numbers (their imaginary part would be dropped),
    booleans (a mask passed as coordinates) or ``dtype=object``."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be an array of real numbers: {error}") from error
    if raw.dtype.kind not in "iuf":
        what = {"c": "complex", "b": "boolean", "O": "object", "U": "string", "S": "bytes"}.get(
            raw.dtype.kind, str(raw.dtype)
        )
        raise ValueError(f"{name} must hold real numbers, got a {what} array (dtype {raw.dtype})")
    return np.array(raw, dtype=np.float64)


def as_finite_array(value, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a float64 array of ``shape`` (``None`` = any length), or ValueError naming ``name``
    and the first offending index (also for a non-real dtype, see :func:`as_real_array`)."""
    arr = as_real_array(value, name)
    wrong = arr.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(arr.shape, shape, strict=True)
    )
    if wrong:
        want = "(" + ", ".join("m" if w is None else str(w) for w in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        where = index[0] if len(index) == 1 else index
        raise ValueError(f"{name} has a non-finite entry at index {where}")
    return arr


def as_index_array(value, name: str, length: int, upper: int | None = None) -> np.ndarray:
    """``value`` as an int64 array of ``length`` integers in ``[0, upper)``; ValueError otherwise."""
    raw = np.asarray(value)
    if raw.ndim != 1 or raw.shape[0] != length:
        raise ValueError(f"{name} must have shape ({length},), got {raw.shape}")
    if raw.dtype.kind == "f":
        if not np.all(np.isfinite(raw)) or np.any(raw != np.round(raw)):
            index = int(np.flatnonzero(~np.isfinite(raw) | (raw != np.round(raw)))[0])
            raise ValueError(f"{name} must hold integers; entry {index} is {raw[index]!r}")
    elif raw.dtype.kind not in "iu":
        raise ValueError(f"{name} must hold integers, got dtype {raw.dtype}")
    arr = raw.astype(np.int64)
    if length and arr.min() < 0:
        index = int(np.flatnonzero(arr < 0)[0])
        raise ValueError(f"{name}[{index}] = {arr[index]} is negative")
    if upper is not None and length and arr.max() >= upper:
        index = int(np.flatnonzero(arr >= upper)[0])
        raise ValueError(f"{name}[{index}] = {arr[index]} is out of range [0, {upper})")
    return arr


def as_mask(value, name: str, length: int) -> np.ndarray:
    """``value`` as a fresh ``(length,)`` bool array; booleans, or integers that are all 0 or 1."""
    raw = np.asarray(value)
    if raw.shape != (length,):
        raise ValueError(f"{name} must have shape ({length},), got {raw.shape}")
    if raw.dtype.kind == "b":
        return raw.copy()
    if raw.dtype.kind in "iu" and np.all((raw == 0) | (raw == 1)):
        return raw.astype(bool)
    bad = np.flatnonzero(~((raw == 0) | (raw == 1))) if raw.dtype.kind in "iuf" else np.zeros(1, int)
    raise ValueError(f"{name} must be boolean (or 0/1 integers); entry {int(bad[0])} is {raw[bad[0]].item()!r}")


def check_delta(delta, name: str = "delta") -> float:
    """``delta`` as a positive finite float."""
    if isinstance(delta, (bool, np.bool_, complex, np.complexfloating)):
        raise ValueError(f"{name} must be a positive finite number, got {delta!r}")
    try:
        value = float(delta)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a positive finite number, got {delta!r}") from err
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {delta!r}")
    return value


def _safe_norm(w):
    squared = jnp.sum(w * w, axis=-1)
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def similarity(points, mask=None, allow_degenerate: bool = False):
    """The Hartley similarity ``T (3, 3)`` of the ``(m, 2)`` points where ``mask`` (default all) holds (module
    docstring), in ``jnp``; where they all coincide the scale is 1 with ``allow_degenerate`` (only the centroid is
    removed), and not finite otherwise."""
    points = jnp.asarray(points)
    weight = jnp.ones(points.shape[0], points.dtype) if mask is None else jnp.asarray(mask, points.dtype)
    total = jnp.maximum(jnp.sum(weight), 1.0)
    centroid = weight @ points / total
    spread = weight @ _safe_norm(points - centroid) / total
    size = jnp.maximum(1.0, jnp.max(jnp.abs(points) * weight[:, None], initial=0.0))
    degenerate = spread <= 1e-12 * size
    fallback = 1.0 if allow_degenerate else jnp.inf
    scale = jnp.where(degenerate, fallback, jnp.sqrt(2.0) / jnp.where(degenerate, 1.0, spread))
    zero, one = jnp.zeros((), points.dtype), jnp.ones((), points.dtype)
    return jnp.stack(
        [
            jnp.stack([scale, zero, -scale * centroid[0]]),
            jnp.stack([zero, scale, -scale * centroid[1]]),
            jnp.stack([zero, zero, one]),
        ]
    )


_similarity = jax.jit(similarity, static_argnames="allow_degenerate")


def hartley_transform(points: np.ndarray, name: str, *, allow_degenerate: bool = False) -> np.ndarray:
    """:func:`similarity` of concrete ``(m, 2)`` points as a numpy array; ValueError naming ``name`` when all
    points coincide (mean distance 0), unless ``allow_degenerate``."""
    with jax.ensure_compile_time_eval():  # concrete values even when a builder is called inside a trace
        T = np.asarray(_similarity(np.asarray(points, np.float64), allow_degenerate=allow_degenerate))
    if not np.isfinite(T).all():
        raise ValueError(f"{name}: all points coincide; the Hartley normalisation is undefined")
    return T


def apply_similarity(T, points):
    """``T`` (a Hartley similarity) applied to ``(m, 2)`` inhomogeneous points (numpy or jnp)."""
    return points @ T[:2, :2].T + T[:2, 2]


def check_collinear(normalised: np.ndarray, name: str) -> None:
    """ValueError when the (already centred) points lie on one line (rank-1 scatter)."""
    sv = np.linalg.svd(normalised - normalised.mean(axis=0), compute_uv=False)
    if sv[-1] <= 1e-9 * max(sv[0], 1e-300):
        raise ValueError(f"{name}: all points are collinear; a homography is not determined by them")


def camera_scale(M):
    """Per camera factor ``sign(det M_i) / ||m3_i||`` for ``M (C, 3, 3)``, in ``jnp`` (module docstring); the sign
    is piecewise constant (no derivative)."""
    M = jnp.asarray(M)
    return jnp.sign(jax.lax.stop_gradient(jnp.linalg.det(M))) / _safe_norm(M[:, 2, :])


_camera_scale = jax.jit(camera_scale)


def normalised_camera_scale(M: np.ndarray, name: str) -> np.ndarray:
    """:func:`camera_scale` of concrete cameras' blocks ``M (C, 3, 3)`` as a numpy array; ValueError naming the
    camera when ``M_i`` is singular (not a finite projective camera)."""
    M = np.asarray(M, np.float64)
    det = np.linalg.det(M)
    size = np.linalg.norm(M.reshape(M.shape[0], -1), axis=1)
    bad = np.abs(det) <= 1e-12 * np.maximum(size, 1e-300) ** 3
    if bad.any():
        index = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name}[{index}] has a singular left 3x3 block (not a finite projective camera)")
    with jax.ensure_compile_time_eval():
        return np.asarray(_camera_scale(M))


def is_concrete(*values) -> bool:
    """Whether none of ``values`` is a JAX tracer (so the host checks can read them)."""
    leaves = jax.tree_util.tree_leaves(values)
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)
