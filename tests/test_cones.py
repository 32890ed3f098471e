"""Second-order cones of dimension 3 (:mod:`dualoutlier_jax.solvers.cones`) and the cone interior point's Newton
weights and complementarity targets (:mod:`dualoutlier_jax.solvers.rcs_cones`) against dense references (the whole
interior point against Clarabel: test_rcs_socp)."""

import jax.numpy as jnp
import numpy as np
import pytest

from dualoutlier_jax.solvers import cone_newton, cones, rcs_cones
from dualoutlier_jax.solvers.rcs_ipm import Program, Rows

J = np.diag([1.0, -1.0, -1.0])


def interior(rng, count, lowest=-8):
    """``(3, count)`` points inside the cone, some within ``10^lowest`` (relative) of its boundary."""
    x = rng.normal(size=(3, count))
    tail = np.linalg.norm(x[1:], axis=0)
    x[0] = tail * (1.0 + 10.0 ** rng.uniform(lowest, 0.5, count))
    return x


def dense(apply, count):
    """``(count, 3, 3)``: the matrices of a per-cone linear map ``apply((3, count)) -> (3, count)``."""
    out = np.zeros((count, 3, 3))
    for i in range(3):
        e = np.zeros((3, count))
        e[i] = 1.0
        out[:, :, i] = np.asarray(apply(jnp.asarray(e))).T
    return out


def test_jordan_product_and_its_inverse():
    """``x o y`` is ``Arw(x) y`` (``Arw(x) = [[x0, x1^T], [x1, x0 I]]``) and :func:`cones.divide` inverts it."""
    rng = np.random.default_rng(0)
    x, y = interior(rng, 20, lowest=-3), rng.normal(size=(3, 20))
    arrow = np.zeros((20, 3, 3))
    arrow[:, 0, :] = x.T
    arrow[:, 1:, 0] = x[1:].T
    arrow[:, 1, 1] = arrow[:, 2, 2] = x[0]
    product = np.asarray(cones.product(jnp.asarray(x), jnp.asarray(y)))
    np.testing.assert_allclose(product.T, np.einsum("nij,jn->ni", arrow, y), rtol=1e-12, atol=1e-12)
    back = np.asarray(cones.divide(jnp.asarray(x), jnp.asarray(product)))
    np.testing.assert_allclose(back, y, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(np.asarray(cones.det(jnp.asarray(x))), np.einsum("in,ij,jn->n", x, J, x), rtol=1e-12)


def test_nesterov_todd_scaling_maps_z_to_y():
    """``W`` is symmetric positive definite with ``W z = W^-1 y`` (so ``W^2 z = y``), ``W^-1`` is its inverse, and
    ``W^2 = eta^2 (2 wbar wbar^T - J)``, for points at every distance from the boundary."""
    rng = np.random.default_rng(1)
    y, z = interior(rng, 40, lowest=-6), interior(rng, 40, lowest=-6)
    s = cones.scaling(jnp.asarray(y), jnp.asarray(z))
    W = dense(lambda v: cones.times_W(s, v), 40)
    W_inv = dense(lambda v: cones.times_W_inverse(s, v), 40)
    np.testing.assert_allclose(W, np.transpose(W, (0, 2, 1)), rtol=0, atol=1e-9 * np.abs(W).max())
    assert np.all(np.linalg.eigvalsh(W) > 0)
    np.testing.assert_allclose(np.einsum("nij,njk->nik", W, W_inv), np.broadcast_to(np.eye(3), W.shape), atol=1e-7)
    Wz, Winv_y = np.einsum("nij,jn->in", W, z), np.einsum("nij,jn->in", W_inv, y)
    np.testing.assert_allclose(Wz, Winv_y, rtol=1e-7, atol=1e-9)
    wbar, eta = np.asarray(s.wbar), np.asarray(s.eta)
    W2 = eta[:, None, None] ** 2 * (2 * np.einsum("in,jn->nij", wbar, wbar) - J)
    np.testing.assert_allclose(np.einsum("nij,njk->nik", W, W), W2, rtol=1e-7, atol=1e-9 * np.abs(W2).max())


@pytest.mark.parametrize("delta", [0.0, 1e-3])
def test_regularised_root_is_the_root_of_the_regularised_inverse(delta):
    """:func:`cones.times_root` applies the symmetric ``(W^-2 + delta I)^-1/2`` (``W`` itself for ``delta = 0``)."""
    rng = np.random.default_rng(2)
    s = cones.scaling(jnp.asarray(interior(rng, 30, -4)), jnp.asarray(interior(rng, 30, -4)))
    R = dense(lambda v: cones.times_root(cones.regularised_root(s, delta), v), 30)
    W = dense(lambda v: cones.times_W(s, v), 30)
    expected = np.linalg.inv(np.linalg.inv(W @ W) + delta * np.eye(3))
    scale = np.abs(expected).max(axis=(1, 2))[:, None, None]
    np.testing.assert_allclose((R @ R) / scale, expected / scale, atol=1e-8)
    np.testing.assert_allclose(R, np.transpose(R, (0, 2, 1)), atol=1e-9 * np.abs(R).max())


def test_max_step_reaches_the_boundary():
    """The step of :func:`cones.max_step` ends on the boundary (``det = 0``, head ``>= 0``), every shorter step is
    inside, and a ray that never leaves gets ``inf``."""
    rng = np.random.default_rng(3)
    x, d = interior(rng, 200, lowest=-3), rng.normal(size=(3, 200)) * 3.0
    alpha = np.asarray(cones.max_step(jnp.asarray(x), jnp.asarray(d)))
    finite = np.isfinite(alpha)
    assert finite.any() and (~finite).any()
    end = x[:, finite] + alpha[finite] * d[:, finite]
    scale = np.sum(x[:, finite] ** 2 + (alpha[finite] * d[:, finite]) ** 2, axis=0)
    assert np.all(np.abs(np.einsum("in,ij,jn->n", end, J, end)) <= 1e-9 * scale)
    assert np.all(end[0] >= -1e-9 * np.sqrt(scale))
    for fraction in (0.5, 0.999):
        inside = x[:, finite] + fraction * alpha[finite] * d[:, finite]
        assert np.all(inside[0] > np.linalg.norm(inside[1:], axis=0))
    for t in (1.0, 10.0, 1e3):  # rays that stay inside
        ray = x[:, ~finite] + t * d[:, ~finite]
        assert np.all(ray[0] >= np.linalg.norm(ray[1:], axis=0) * (1 - 1e-12))


def _weights(rng, count):

    s = cones.scaling(jnp.asarray(interior(rng, count, -5)), jnp.asarray(interior(rng, count, -5)))
    beta = jnp.asarray(np.where(rng.uniform(size=count) < 0.5, 10.0 ** rng.uniform(-3, 5, count), 0.0))
    root = cones.regularised_root(s, 1e-6)
    q = cones.times_root(root, cones.identity_like(s.wbar))
    live = jnp.asarray(rng.uniform(size=count) < 0.8)
    return cone_newton.Weights(None, s, root, beta, q, live), s, np.asarray(beta), np.asarray(live)


def test_newton_weights_are_the_inverse_of_the_scaled_barrier_and_its_factor():
    """``Theta = (W^-2 + beta e e^T + delta I)^-1`` per live cone (0 on frozen ones), and the rows handed to the
    reduced camera system, ``M R G``, give ``G^T Theta G`` (``R`` the regularised root, ``M`` the bound's factor)."""

    rng = np.random.default_rng(4)
    wt, s, beta, live = _weights(rng, 30)
    W = dense(lambda v: cones.times_W(s, v), 30)
    e = np.zeros((3, 3))
    e[0, 0] = 1.0
    expected = np.linalg.inv(np.linalg.inv(W @ W) + beta[:, None, None] * e + 1e-6 * np.eye(3))
    expected[~live] = 0.0
    Theta = dense(lambda v: cone_newton._theta_cone(wt, v), 30)
    scale = np.maximum(np.abs(expected).max(axis=(1, 2)), 1e-300)[:, None, None]
    np.testing.assert_allclose(Theta / scale, expected / scale, atol=1e-7)
    G = rng.normal(size=(30, 3, 6))  # each cone's three rows on six unknowns
    rows = np.stack(
        [np.asarray(cone_newton._root_M(wt, cones.times_root(wt.root, jnp.asarray(G[:, :, j].T)))) for j in range(6)]
    )
    rows = np.transpose(rows, (2, 1, 0))  # (cone, row k, unknown j)
    normal = np.einsum("nkj,nkl->njl", rows, rows)[live]
    reference = np.einsum("nkj,nkm,nml->njl", G, expected, G)[live]
    scale = np.abs(reference).max(axis=(1, 2))[:, None, None]
    np.testing.assert_allclose(normal / scale, reference / scale, atol=1e-7)


def test_complementarity_targets_are_the_scaled_centring_and_correction():
    """The cones' target of ``W dz + W^-1 dy`` is ``lambda \\ (sigma mu e - lambda o lambda - (W^-1 dy) o (W dz))``
    (``lambda = W z``), computed without dividing ``lambda o lambda`` (checked where the division is accurate)."""

    rng = np.random.default_rng(5)
    count = 25
    y, z = interior(rng, count, -2), interior(rng, count, -2)
    d_y, d_z = rng.normal(size=(3, count)), rng.normal(size=(3, count))
    rows = lambda v: Rows(jnp.asarray(v), jnp.zeros(0))  # noqa: E731
    live = Rows(jnp.ones((3, count), bool), jnp.zeros(0, bool))
    prog = Program(None, None, None, None, live, Rows(jnp.zeros((3, count), bool), jnp.zeros(0, bool)))
    sizes = cone_newton.ConeSizes(0, 0, 0, 0)
    s = cones.scaling(jnp.asarray(y), jnp.asarray(z))
    wt = cone_newton.Weights(None, s, None, None, None, None)
    point = (rows(y), rows(z), rows(np.zeros_like(y)), rows(np.ones_like(y)))
    sigma_mu = 0.3
    got, _ = rcs_cones._targets(prog, sizes, wt, point, sigma_mu, rows(d_y), rows(d_z), rows(np.zeros_like(y)))
    lam = cones.times_W(s, jnp.asarray(z))
    corr = cones.product(cones.times_W_inverse(s, jnp.asarray(d_y)), cones.times_W(s, jnp.asarray(d_z)))
    target = sigma_mu * cones.identity_like(lam) - cones.product(lam, lam) - corr
    expected = np.asarray(cones.divide(lam, target))
    np.testing.assert_allclose(np.asarray(got.obs), expected, rtol=1e-6, atol=1e-9 * np.abs(expected).max())
