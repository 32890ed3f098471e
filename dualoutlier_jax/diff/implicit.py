"""Implicit differentiation of a root ``F(z*, theta) = 0`` with a custom JVP (nothing unrolled).

``implicit_root(F, z_star, theta, aux)`` returns ``z_star`` unchanged in the forward pass; its tangent is
the implicit-function-theorem derivative

    dz = -J_z^{-1} (dF/dtheta . dtheta),     J_z = dF/dz (z*, theta),

computed with one dense ``jnp.linalg.solve`` (the systems here are ``n + K`` with ``n`` the number of
unknowns, at most a few dozen). The rule is linear in the tangents, so JAX transposes it for reverse
mode: ``jax.jvp``, ``jax.grad`` / ``jax.vjp``, ``jax.jit`` and ``jax.vmap`` all work. ``aux`` holds the
non-differentiable data that pin down the system (active-set indices, frozen multipliers); its
tangent is ignored, as is that of ``z_star`` (the solver output is treated as a constant).

When ``J_z`` is singular (a degenerate active set) the solve returns non-finite or huge values; the
callers report degeneracy in their status fields instead of hiding it.

Why not ``jaxopt.implicit_diff.custom_root``: it is the same rule, but jaxopt is no longer maintained and its
import raises ``DeprecationWarning: JAXopt is no longer maintained`` (jaxopt 0.8.5), which a library may not
put in its callers' way (and which this project's ``filterwarnings = error`` turns into an import error). The
rule is the dozen lines below; jaxopt is therefore not a dependency.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def implicit_root(residual, z_star, theta, aux):
    """``z_star``, differentiated as the root of ``residual(z, theta, aux) = 0`` (see module docstring)."""
    del theta, aux
    return z_star


@implicit_root.defjvp
def _implicit_root_jvp(residual, primals, tangents):
    z_star, theta, aux = primals
    _, theta_dot, _ = tangents
    z_star = jax.lax.stop_gradient(z_star)
    jac = jax.jacfwd(residual, argnums=0)(z_star, theta, aux)
    _, rhs = jax.jvp(lambda t: residual(z_star, t, aux), (theta,), (theta_dot,))
    return z_star, -jnp.linalg.solve(jac, rhs)


def guarded(residual):
    """``residual`` where the active system is usable (``aux[-1]``), else ``z`` (identity: zero tangent)."""

    def guarded_residual(z, theta, aux):
        return jnp.where(aux[-1], residual(z, theta, aux), z)

    return guarded_residual


def well_posed(matrix: jax.Array, cond_max: float) -> jax.Array:
    """Whether ``matrix`` (a constant) is finite and has condition number below ``cond_max``."""
    cond = jnp.linalg.cond(jax.lax.stop_gradient(matrix))
    return jnp.isfinite(cond) & (cond < cond_max)


def newton_refine(residual, z_start, theta, aux, steps: int = 4):
    """``steps`` Newton steps on ``residual(z, theta, aux) = 0`` from ``z_start``, each kept only when it
    lowers ``||residual||`` (a constant for differentiation). Turns a solver's point, accurate to its
    tolerance, into the root of the very system that :func:`implicit_root` differentiates."""
    theta = jax.lax.stop_gradient(theta)
    z_start = jax.lax.stop_gradient(z_start)

    def step(_, z):
        value = residual(z, theta, aux)
        jac = jax.jacfwd(residual, argnums=0)(z, theta, aux)
        candidate = z - jnp.linalg.solve(jac, value)
        better = jnp.linalg.norm(residual(candidate, theta, aux)) <= jnp.linalg.norm(value)
        keep = jnp.all(jnp.isfinite(candidate)) & better
        return jnp.where(keep, candidate, z)

    return jax.lax.fori_loop(0, steps, step, z_start)
