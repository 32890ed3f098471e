"""Homography estimation with one-sided transfer error in the destination image.

For correspondences ``src_i <-> dst_i`` (pixels) with ``dst ~ H src``, both point sets are Hartley
normalised separately, ``p_i = T_src src_i`` and ``(u'_i, v'_i) = T_dst dst_i``, and the unknown is the
normalised homography ``H' = T_dst H T_src^{-1}`` in the affine chart ``h'_33 = 1``:
``x = (h'_11, h'_12, h'_13, h'_21, h'_22, h'_23, h'_31, h'_32)``. With ``h'_j`` the rows of ``H'``,

    r_i(x) = || (h'_1 p - u' h'_3 p,  h'_2 p - v' h'_3 p) ||_p / (h'_3 p),

i.e. ``A_i = [[px, py, 1, 0, 0, 0, -u' px, -u' py], [0, 0, 0, px, py, 1, -v' px, -v' py]]``,
``b_i = (-u', -v')``, ``c_i = (0, 0, 0, 0, 0, 0, px, py)``, ``d_i = 1``. This is the distance between
``dst_i`` and ``H src_i`` in normalised units; dividing by the scale ``s_dst`` of ``T_dst`` gives pixels,
so ``residual_scale = 1 / s_dst`` and the internal threshold is ``delta_px * s_dst``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .fractional import NORMS, Problem, assemble_problem
from .normalise import (
    apply_similarity,
    as_finite_array,
    as_mask,
    check_collinear,
    check_delta,
    hartley_transform,
    is_concrete,
    similarity,
)

NUM_UNKNOWNS = 8


def homography_problem(src, dst, delta, norm: str = "linf", mask=None) -> Problem:
    """The :class:`Problem` for ``dst ~ H src`` with the residual ``||dst_i - H src_i||`` in pixels.

    Traceable in its float inputs: under ``jit``, ``vmap`` or ``grad`` the coefficients, ``delta`` and the Hartley
    transforms are differentiable functions of ``src``, ``dst`` and ``delta``. Concrete inputs are checked first.

    Args:
        src: ``(m, 2)`` points in the source image (pixels).
        dst: ``(m, 2)`` matching points in the destination image (pixels).
        delta: inlier threshold in destination-image pixels (max-norm for ``"linf"``, Euclidean for
            ``"l2"``).
        norm: ``"linf"`` (LP) or ``"l2"`` (SOCP).
        mask: optional ``(m,)`` bool; False marks padding. The normalisations are computed from the
            masked-in points only.

    Raises:
        ValueError: (concrete inputs) on non-finite or mis-shaped points, different lengths, fewer than
            ``n + 1 = 9`` (masked-in) correspondences, or coincident / collinear point sets; (always) on a bad
            ``norm`` or mismatched shapes.
    """
    if norm not in NORMS:
        raise ValueError(f"norm must be one of {NORMS}, got {norm!r}")
    if is_concrete(src, dst, delta, mask):
        mask = _check_homography(src, dst, delta, mask)
    elif jnp.shape(src) != jnp.shape(dst) or len(jnp.shape(src)) != 2 or jnp.shape(src)[1] != 2:
        raise ValueError(f"src and dst must both have shape (m, 2), got {jnp.shape(src)} and {jnp.shape(dst)}")
    m = jnp.shape(src)[0]
    mask = jnp.ones(m, bool) if mask is None else mask
    return _homography(src, dst, delta, mask, norm=norm)


def _check_homography(src, dst, delta, mask) -> np.ndarray:
    """The checks of :func:`homography_problem` on concrete inputs; returns the mask."""
    src = as_finite_array(src, "src", (None, 2))
    dst = as_finite_array(dst, "dst", (None, 2))
    if src.shape[0] != dst.shape[0]:
        raise ValueError(f"src and dst must have the same length, got {src.shape[0]} and {dst.shape[0]}")
    m = src.shape[0]
    mask = np.ones(m, bool) if mask is None else as_mask(mask, "mask", m)
    active = int(mask.sum())
    if active < NUM_UNKNOWNS + 1:
        raise ValueError(
            f"src/dst: need at least n + 1 = {NUM_UNKNOWNS + 1} correspondences for a homography "
            f"(8 unknowns), got {active}"
        )
    check_delta(delta)
    for name, points in (("src", src), ("dst", dst)):
        T = hartley_transform(points[mask], name)
        check_collinear(apply_similarity(T, points[mask]), name)
    return mask


@functools.partial(jax.jit, static_argnames="norm")
def _homography(src, dst, delta, mask, *, norm: str) -> Problem:
    """The formula of the module docstring (``jnp``; padding keeps its finite coefficients, the mask excludes it)."""
    src, dst = jnp.asarray(src), jnp.asarray(dst)
    dtype = jnp.result_type(src.dtype, dst.dtype, float)
    src, dst = src.astype(dtype), dst.astype(dtype)
    T_src, T_dst = similarity(src, mask), similarity(dst, mask)
    p, q = apply_similarity(T_src, src), apply_similarity(T_dst, dst)
    px, py, u, v = p[:, 0], p[:, 1], q[:, 0], q[:, 1]
    one, zero = jnp.ones_like(px), jnp.zeros_like(px)
    row_u = jnp.stack([px, py, one, zero, zero, zero, -u * px, -u * py], axis=1)
    row_v = jnp.stack([zero, zero, zero, px, py, one, -v * px, -v * py], axis=1)
    s_dst = T_dst[0, 0]
    return assemble_problem(
        jnp.stack([row_u, row_v], axis=1),
        jnp.stack([-u, -v], axis=1),
        jnp.stack([zero, zero, zero, zero, zero, zero, px, py], axis=1),
        one,
        delta=jnp.asarray(delta, dtype) * s_dst,
        norm=norm,
        kind="homography",
        mask=mask,
        residual_scale=one / s_dst,
        aux={"T_src": T_src, "T_dst": T_dst},
    )


def homography_from_x(problem: Problem, x) -> jnp.ndarray:
    """The pixel homography ``H = T_dst^{-1} H' T_src`` (``dst ~ H src``) with ``H' = [x, 1]`` as 3x3.

    Works with jnp arrays (jit / vmap); for a batch, pass the batched problem and ``x (B, 8)``.
    """
    x = jnp.asarray(x)
    H_norm = jnp.concatenate([x, jnp.ones(x.shape[:-1] + (1,), x.dtype)], axis=-1)
    H_norm = H_norm.reshape(x.shape[:-1] + (3, 3))
    return jnp.linalg.inv(problem.aux["T_dst"]) @ H_norm @ problem.aux["T_src"]


def x_from_homography(problem: Problem, H) -> jnp.ndarray:
    """The chart coordinates ``x`` of a pixel homography ``H`` (``dst ~ H src``, any scale or sign).

    ``H' = T_dst H T_src^{-1}`` is divided by ``H'_33`` and its first 8 entries returned.

    Raises:
        ValueError: when ``H`` is not a finite 3x3 matrix or ``|H'_33|`` is tiny relative to ``||H'||``
            (``H`` is outside the chart ``h'_33 = 1``). Single problem only.
    """
    H = as_finite_array(H, "H", (3, 3))
    T_src = np.asarray(problem.aux["T_src"])
    T_dst = np.asarray(problem.aux["T_dst"])
    if T_src.shape != (3, 3):
        raise ValueError("x_from_homography takes a single problem; index the batch first")
    H_norm = T_dst @ H @ np.linalg.inv(T_src)
    if abs(H_norm[2, 2]) <= 1e-10 * np.linalg.norm(H_norm):
        raise ValueError("H: normalised H'_33 is (nearly) zero, so H is outside the chart h'_33 = 1")
    H_norm = H_norm / H_norm[2, 2]
    return jnp.asarray(H_norm.reshape(9)[:NUM_UNKNOWNS])


def transfer(H, points) -> np.ndarray:
    """``points (m, 2)`` mapped by the pixel homography ``H (3, 3)``: ``(H p~)_{1:2} / (H p~)_3`` with
    ``p~ = (p, 1)``; rows sent to infinity (third coordinate 0) give inf or NaN, without a warning."""
    points = np.asarray(points, dtype=np.float64)
    h = np.concatenate([points, np.ones((len(points), 1))], axis=1) @ np.asarray(H, dtype=np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[:, :2] / h[:, 2:3]
