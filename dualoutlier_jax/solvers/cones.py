"""Second-order cones of dimension 3, one per observation: the Jordan algebra and the Nesterov-Todd scaling
(``jnp``, every function on ``(3, N)`` arrays, the observations on the last axis as in :mod:`.schur`).

For ``x = (x_0, x_1, x_2)`` in ``Q = {x_0 >= ||(x_1, x_2)||}``:

* Jordan product ``x o y = (x^T y, x_0 y_1 + y_0 x_1, x_0 y_2 + y_0 x_2)``, identity ``e = (1, 0, 0)``;
* ``det x = x_0^2 - ||(x_1, x_2)||^2`` (``> 0`` inside ``Q``), ``J = diag(1, -1, -1)``;
* the Nesterov-Todd scaling of ``y, z`` inside ``Q`` is the symmetric positive definite ``W`` with
  ``W z = W^-1 y = lambda``: ``W = eta H(wbar)``, ``eta = (det y / det z)^(1/4)``, ``wbar = (ybar + J zbar) /
  (2 gamma)`` for ``ybar = y / sqrt(det y)``, ``zbar = z / sqrt(det z)``, ``gamma = sqrt((1 + ybar^T zbar) / 2)``,
  and ``H(w) = [[w_0, w_1^T], [w_1, I + w_1 w_1^T / (1 + w_0)]]`` (``det wbar = 1``; ``H(w)^-1 = H(J w)``,
  ``H(w)^2 = 2 w w^T - J``), so ``W^2 z = y``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

IDENTITY = (1.0, 0.0, 0.0)


def det(x: jax.Array) -> jax.Array:
    """``x_0^2 - x_1^2 - x_2^2`` per cone: ``(N,)`` for ``x (3, N)``."""
    return x[0] * x[0] - x[1] * x[1] - x[2] * x[2]


def dot(x: jax.Array, y: jax.Array) -> jax.Array:
    """``x^T y`` per cone."""
    return x[0] * y[0] + x[1] * y[1] + x[2] * y[2]


def product(x: jax.Array, y: jax.Array) -> jax.Array:
    """The Jordan product ``x o y`` per cone."""
    return jnp.stack([dot(x, y), x[0] * y[1] + y[0] * x[1], x[0] * y[2] + y[0] * x[2]])


def divide(x: jax.Array, r: jax.Array) -> jax.Array:
    """``u`` with ``x o u = r`` for ``x`` inside ``Q``: ``u_0 = (x_0 r_0 - x_1^T r_1) / det x``,
    ``u_1 = (r_1 - u_0 x_1) / x_0``."""
    u0 = (x[0] * r[0] - x[1] * r[1] - x[2] * r[2]) / det(x)
    return jnp.stack([u0, (r[1] - u0 * x[1]) / x[0], (r[2] - u0 * x[2]) / x[0]])


def _hyperbolic(w: jax.Array, v: jax.Array, sign: float) -> jax.Array:
    """``H(w) v`` (``sign`` 1) or ``H(J w) v = H(w)^-1 v`` (``sign`` -1) per cone, for ``det w = 1``."""
    w1, w2 = sign * w[1], sign * w[2]
    tail = (w1 * v[1] + w2 * v[2]) / (1.0 + w[0])
    return jnp.stack([w[0] * v[0] + w1 * v[1] + w2 * v[2], w1 * v[0] + v[1] + w1 * tail, w2 * v[0] + v[2] + w2 * tail])


class Scaling(NamedTuple):
    """The Nesterov-Todd scaling ``W = eta H(wbar)`` of each cone (module docstring)."""

    wbar: jax.Array  # (3, N), det wbar = 1
    eta: jax.Array  # (N,)


def scaling(y: jax.Array, z: jax.Array) -> Scaling:
    """The Nesterov-Todd scaling of ``y, z`` inside ``Q`` (module docstring)."""
    ny, nz = jnp.sqrt(det(y)), jnp.sqrt(det(z))
    ybar, zbar = y / ny, z / nz
    gamma = jnp.sqrt(0.5 * (1.0 + dot(ybar, zbar)))
    wbar = jnp.stack([ybar[0] + zbar[0], ybar[1] - zbar[1], ybar[2] - zbar[2]]) / (2.0 * gamma)
    return Scaling(wbar, jnp.sqrt(ny / nz))


def times_W(s: Scaling, v: jax.Array) -> jax.Array:
    """``W v`` per cone."""
    return s.eta * _hyperbolic(s.wbar, v, 1.0)


def times_W_inverse(s: Scaling, v: jax.Array) -> jax.Array:
    """``W^-1 v`` per cone."""
    return _hyperbolic(s.wbar, v, -1.0) / s.eta


def max_step(x: jax.Array, d: jax.Array) -> jax.Array:
    """``(N,)``: the largest ``alpha >= 0`` with ``x + alpha d`` in ``Q`` (``inf`` where the ray stays inside),
    for ``x`` inside ``Q``: the first root of ``det(x + alpha d) = a alpha^2 + 2 b alpha + c``, written
    ``c / (-b + sqrt(b^2 - a c))`` (no cancellation), where that denominator is positive."""
    a, b, c = det(d), x[0] * d[0] - x[1] * d[1] - x[2] * d[2], det(x)
    denominator = -b + jnp.sqrt(jnp.maximum(b * b - a * c, 0.0))
    return jnp.where(denominator > 0, c / jnp.where(denominator > 0, denominator, 1.0), jnp.inf)


def identity_like(x: jax.Array) -> jax.Array:
    """``e`` in every cone, shaped as ``x (3, N)``."""
    return jnp.stack([jnp.ones_like(x[0]), jnp.zeros_like(x[0]), jnp.zeros_like(x[0])])


class Root(NamedTuple):
    """``(W^-2 + delta I)^-1/2`` per cone in the eigenbasis of ``W^2 = eta^2 (2 wbar wbar^T - J)``: eigenvectors
    ``(1, n) / sqrt 2``, ``(1, -n) / sqrt 2`` and ``(0, n_perp)`` (``n = wbar_1 / ||wbar_1||``, any unit vector where
    ``wbar_1 = 0``), eigenvalues ``eta^2 (wbar_0 + r)^2``, ``eta^2 / (wbar_0 + r)^2`` (``r = ||wbar_1||``,
    ``det wbar = 1``) and ``eta^2``; ``scale`` holds ``sqrt(l / (1 + delta l))`` for each eigenvalue ``l``."""

    n: jax.Array  # (2, N)
    scale: jax.Array  # (3, N)


def regularised_root(s: Scaling, delta) -> Root:
    """The :class:`Root` of ``W^-2 + delta I`` (``delta >= 0``; ``delta = 0``: ``W`` itself)."""
    r = jnp.sqrt(s.wbar[1] ** 2 + s.wbar[2] ** 2)
    safe = jnp.where(r > 0, r, 1.0)
    n = jnp.stack([jnp.where(r > 0, s.wbar[1] / safe, 1.0), jnp.where(r > 0, s.wbar[2] / safe, 0.0)])
    big = s.eta * (s.wbar[0] + r)
    values = jnp.stack([big * big, (s.eta * s.eta / big) ** 2, s.eta * s.eta])
    return Root(n, jnp.sqrt(values / (1.0 + delta * values)))


def times_root(root: Root, v: jax.Array) -> jax.Array:
    """``(W^-2 + delta I)^-1/2 v`` per cone."""
    n1, n2 = root.n
    half = 0.7071067811865476
    along = n1 * v[1] + n2 * v[2]
    plus, minus = half * (v[0] + along) * root.scale[0], half * (v[0] - along) * root.scale[1]
    across = (-n2 * v[1] + n1 * v[2]) * root.scale[2]
    mixed = half * (plus - minus)
    return jnp.stack([half * (plus + minus), mixed * n1 - across * n2, mixed * n2 + across * n1])
