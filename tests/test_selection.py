"""The small selection of the finishes and derivative rules equals ``jax.lax.top_k``."""

import jax
import numpy as np
import pytest

from dualoutlier_jax.solvers.selection import PASSES_UP_TO, top_k


def _keys(seed: int, size: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    key = np.round(rng.standard_normal(size), 1)  # many equal entries
    key[rng.random(size) < 0.3] = -np.inf
    key[rng.random(size) < 0.05] = np.inf
    return key


@pytest.mark.parametrize("count", [0, 1, 9, PASSES_UP_TO, PASSES_UP_TO + 1, 200])
@pytest.mark.parametrize("seed", [0, 1])
def test_top_k_is_lax_top_k(seed, count):
    key = jax.numpy.asarray(_keys(seed, 200))
    values, index = jax.jit(top_k, static_argnums=1)(key, count)
    expected_values, expected_index = jax.lax.top_k(key, count)
    np.testing.assert_array_equal(np.asarray(index), np.asarray(expected_index))
    np.testing.assert_array_equal(np.asarray(values), np.asarray(expected_values))


def test_top_k_all_minus_inf_takes_each_index_once():
    key = jax.numpy.full(6, -np.inf)
    _, index = top_k(key, 4)
    np.testing.assert_array_equal(np.asarray(index), [0, 1, 2, 3])


def test_top_k_under_vmap():
    keys = jax.numpy.asarray(np.stack([_keys(s, 50) for s in range(3)]))
    index = jax.vmap(lambda k: top_k(k, 5)[1])(keys)
    np.testing.assert_array_equal(np.asarray(index), np.asarray(jax.lax.top_k(keys, 5)[1]))


def test_top_k_count_out_of_range():
    with pytest.raises(ValueError, match="count must be in"):
        top_k(jax.numpy.zeros(3), 4)


def test_top_k_puts_nan_first_as_lax_top_k_does():
    key = jax.numpy.asarray([1.0, np.nan, 2.0, -np.inf, 0.5, np.nan])
    for count in (1, 2, 3, 6):
        values, index = top_k(key, count)
        expected_values, expected_index = jax.lax.top_k(key, count)
        np.testing.assert_array_equal(np.asarray(index), np.asarray(expected_index))
        np.testing.assert_array_equal(np.asarray(values), np.asarray(expected_values))
