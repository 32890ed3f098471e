"""The few largest entries of a vector, for the small selections the finishes and derivative rules make (pure JAX).

:func:`top_k` returns what ``jax.lax.top_k`` returns. For a handful of entries out of thousands (the ``n + 1``
rows nearest to active, with ``n`` a dozen unknowns) it takes ``count`` passes of a max and an argmax instead of
XLA's TopK, which sorts the whole vector on a CPU (measured in ``experiments/results/bench_traced/README.md``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

PASSES_UP_TO = 32


def top_k(key: jax.Array, count: int) -> tuple[jax.Array, jax.Array]:
    """``(values, indices)`` of the ``count`` largest entries of the vector ``key``, largest first, equal entries
    in increasing index order, NaN above everything: ``jax.lax.top_k(key, count)``, but that ``-0.0`` and ``0.0``
    count as equal here (``lax.top_k`` puts ``0.0`` first). Up to ``PASSES_UP_TO`` entries by ``count`` passes
    (each: the largest entry not yet taken, and the first index holding it); beyond, ``jax.lax.top_k`` itself."""
    size = key.shape[0]
    if not 0 <= count <= size:
        raise ValueError(f"count must be in [0, {size}], got {count}")
    if count == 0 or count > PASSES_UP_TO:
        return jax.lax.top_k(key, count)

    def take(i, carry):
        taken, index = carry
        free = jnp.where(taken, -jnp.inf, key)
        nan = jnp.isnan(free)
        largest = jnp.max(jnp.where(nan, -jnp.inf, free))
        j = jnp.argmax(jnp.where(jnp.any(nan), nan, ~taken & (key == largest))).astype(jnp.int32)
        return taken.at[j].set(True), index.at[i].set(j)

    start = (jnp.zeros(size, bool), jnp.zeros(count, jnp.int32))
    _, index = jax.lax.fori_loop(0, count, take, start)
    return key[index], index
