"""How a per-problem solver runs under ``jax.vmap``: vectorised, or one member after another.

The solvers are written for one problem and batched by ``jax.vmap``. A vectorised loop runs every member until the
slowest is done (each nested ``while_loop`` as long as its slowest lane), which suits accelerators; on a CPU the
same batch solved member by member (``lax.map``, inside one compiled call) measured several times faster.
:func:`batched_by` wraps a per-problem function so that ``jax.vmap`` of it does either, as the settings'
``batch_mode`` says (``"auto"``: ``map`` on a CPU, ``vmap`` elsewhere); the results are the same.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap


def resolved_mode(mode: str) -> str:
    """``mode`` with ``"auto"`` resolved for the default JAX backend."""
    if mode != "auto":
        return mode
    return "map" if jax.default_backend() == "cpu" else "vmap"


def _broadcast(tree, batched, size: int):
    """Every leaf of ``tree`` with a leading axis of ``size`` (``batched`` says which leaves have one already)."""
    return jax.tree_util.tree_map(
        lambda leaf, b: leaf if b else jnp.broadcast_to(leaf, (size,) + jnp.shape(leaf)), tree, batched
    )


def batched_by(mode: str, fn):
    """``fn`` (a function of array pytrees, for one problem) whose batching rule under ``jax.vmap`` is ``lax.map``
    (``mode="map"``) or ``jax.vmap`` (``"vmap"``), ``"auto"`` resolved at trace time. ``fn`` must not be
    differentiated through (call it on inputs whose derivatives are stopped) and must not close over traced
    values."""

    @custom_vmap
    def batched(*args):
        return fn(*args)

    @batched.def_vmap
    def _rule(axis_size, in_batched, *args):
        args = _broadcast(tuple(args), tuple(in_batched), axis_size)
        if resolved_mode(mode) == "vmap":
            out = jax.vmap(fn)(*args)
        else:
            out = jax.lax.map(lambda member: fn(*member), args)
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return batched
