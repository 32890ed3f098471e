"""``rcs``'s cautious step rule alone: the longest step ``<= alpha`` (shrunk by 0.8) whose complementarity products
all stay ``>= 0.1`` times their mean, against the host ``ipm``'s numpy rule on the same point and direction. Issue
33 item 5, mutation 10 (experiments/mutations.py): tests/test_rcs.py passes without the neighbourhood test, and so
do the cautious iterates from the start of both programs here (measured: the products' min/mean ratio never fell
below 0.3 in 25 iterations, so the test never bound; see experiments/results/mutations/README.md)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from dualoutlier_jax.solvers import ipm, rcs_ipm
from dualoutlier_jax.solvers.rcs import problem_layout, program_rows, standard_form
from dualoutlier_jax.solvers.rcs_ipm import Rows

_tm = jax.tree_util.tree_map
_centred_step = jax.jit(rcs_ipm._centred_step)


@pytest.mark.parametrize("program", ["l1", "feasibility"])
def test_cautious_step_keeps_the_products_in_the_neighbourhood_as_ipm_does(sfm_problem, program):
    """From an interior point (``y`` inside its box, positive ``z``, ``w``) along a random direction, with
    ``alpha`` 0.99 of the step to the boundary (where some products nearly vanish): the step is the host ``ipm``'s
    ``_centred_step`` on the same data, shorter than ``alpha``, and its products are within the neighbourhood
    (checked in numpy)."""
    coef, rhs = program_rows(sfm_problem)
    r, m = rhs.shape
    prog, sizes = standard_form(
        problem_layout(sfm_problem), program, coef, rhs, np.ones((m, r)), np.ones((m, r), bool), 0.0
    )
    rng = np.random.default_rng(11)
    positive = lambda rows, mask: _tm(lambda a, k: np.where(k, rng.uniform(0.5, 2.0, a.shape), 0.0), rows, mask)  # noqa: E731
    fraction = _tm(lambda a: rng.uniform(0.2, 0.8, a.shape), prog.upper)
    y = Rows(
        *_tm(lambda u, b, f: np.where(b, f * u, rng.uniform(0.5, 2.0, u.shape)), prog.upper, prog.bounded, fraction)
    )
    z, w = positive(prog.c, prog.live), positive(prog.c, prog.bounded)
    y, z, w = (_tm(jax.numpy.asarray, a) for a in (y, z, w))
    v = rcs_ipm._gap_slack(prog, y)
    scaled = lambda a: _tm(lambda leaf: leaf * rng.normal(size=leaf.shape), a)  # noqa: E731
    d_y, d_z, d_w = scaled(y), scaled(z), scaled(w)

    flat = lambda rows: np.concatenate([np.asarray(rows.obs).reshape(-1), np.asarray(rows.extra).reshape(-1)])  # noqa: E731
    live = flat(prog.live).astype(bool)
    bounded = flat(prog.bounded).astype(bool)
    assert not np.any(bounded & ~live)
    Y, Z, W, V, DY, DZ, DW = (flat(a)[live] for a in (y, z, w, v, d_y, d_z, d_w))
    B = bounded[live]
    n_comp = live.sum() + bounded.sum()
    steps = [-Y / DY, -Z / DZ, V[B] / DY[B], -W[B] / DW[B]]
    to_boundary = min(float(np.min(s[s > 0], initial=np.inf)) for s in steps)
    alpha = 0.99 * to_boundary

    ours = float(_centred_step(prog, alpha, (y, z, w, v), d_y, d_z, d_w))
    host = ipm._centred_step(alpha, (Y, Z, W, V, B), DY, DZ, DW, n_comp, ipm.CAUTIOUS_NEIGHBOURHOOD)
    assert ours < 0.9 * alpha  # the neighbourhood binds here
    np.testing.assert_allclose(ours, host, rtol=1e-12)
    products = np.concatenate([(Y + ours * DY) * (Z + ours * DZ), ((V - ours * DY) * (W + ours * DW))[B]])
    assert products.min() >= ipm.CAUTIOUS_NEIGHBOURHOOD * products.sum() / n_comp
