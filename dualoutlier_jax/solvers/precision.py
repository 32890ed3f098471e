"""The library's one precision rule: programs are solved in float64, and the caller's JAX configuration is theirs.

Importing :mod:`dualoutlier_jax` changes no JAX setting. The exact finishes test optimality to ``1e-12`` relative,
which float32 cannot represent, so every solving entry point asks for 64-bit floats to be enabled by the caller and
raises :class:`Float64Required` otherwise, saying how. (The PDHG backend's ``dtype=jnp.float32`` option runs only
its iterations in float32, inside a float64 program.)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

HOW = (
    "enable 64-bit floats before building the problem: jax.config.update('jax_enable_x64', True) at the start of "
    "the program, the environment variable JAX_ENABLE_X64=1, or `with jax.enable_x64(True):` around both the build "
    "and the solve (and any jax.jit of them)"
)


# For the entry points that take arrays, not a built problem (the bundle adjustment).
HOW_FOR_A_CALL = (
    "enable 64-bit floats: jax.config.update('jax_enable_x64', True) at the start of the program, the environment "
    "variable JAX_ENABLE_X64=1, or `with jax.enable_x64(True):` around the call"
)


class Float64Required(RuntimeError):
    """Raised by the solving entry points when 64-bit floats are disabled or the problem holds float32 data."""


def require_x64(caller: str, how: str = HOW_FOR_A_CALL) -> None:
    """Raise :class:`Float64Required` unless 64-bit floats are enabled in JAX (``how``: what the message advises)."""
    if not jax.config.jax_enable_x64:
        raise Float64Required(f"{caller} solves in float64 but 64-bit floats are disabled in JAX: {how}")


def require_float64(problem, caller: str) -> None:
    """Raise :class:`Float64Required` unless x64 is enabled and ``problem``'s coefficients are float64."""
    require_x64(caller, HOW)
    if jnp.dtype(problem.A.dtype) != jnp.dtype(jnp.float64):
        raise Float64Required(
            f"{caller}: problem holds {problem.A.dtype} coefficients; {HOW} "
            "(or cast with dualoutlier_jax.problems.fractional.with_dtype(problem, jnp.float64))"
        )
