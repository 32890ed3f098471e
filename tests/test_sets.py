"""Projections onto the dual sets: cone identities, exactness against references, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dualoutlier_jax.solvers.sets import (
    project_box,
    project_capped_simplex,
    project_capped_soc,
    project_coupled_simplex_soc,
    project_soc,
)

RNG = np.random.default_rng(0)


def soc(z, w):
    zo, wo = project_soc(jnp.asarray(z), jnp.asarray(w))
    return np.asarray(zo), np.asarray(wo)


def test_soc_cases_inside_outside_polar():
    z = np.array([2.0, 1.0, -3.0, 0.0])
    w = np.array([[1.0, 0.0], [3.0, 4.0], [1.0, 1.0], [0.0, 0.0]])
    zo, wo = soc(z, w)
    np.testing.assert_allclose((zo[0], *wo[0]), (2.0, 1.0, 0.0))  # inside: unchanged
    np.testing.assert_allclose((zo[1], *wo[1]), (3.0, 1.8, 2.4))  # outside: (z+|w|)/2 on the boundary
    np.testing.assert_allclose((zo[2], *wo[2]), (0.0, 0.0, 0.0))  # in the polar cone: the apex
    np.testing.assert_allclose((zo[3], *wo[3]), (0.0, 0.0, 0.0))  # the apex itself


def test_soc_idempotent_and_moreau():
    z = RNG.normal(size=200) * 2
    w = RNG.normal(size=(200, 3))
    zp, wp = soc(z, w)
    zpp, wpp = soc(zp, wp)
    np.testing.assert_allclose(zpp, zp, atol=1e-12)
    np.testing.assert_allclose(wpp, wp, atol=1e-12)
    assert np.all(np.linalg.norm(wp, axis=1) <= zp + 1e-12)
    # Moreau: v = P_K(v) + P_{K polar}(v), with K self-dual so P_{K polar}(v) = -P_K(-v), and the parts orthogonal.
    zn, wn = soc(-z, -w)
    np.testing.assert_allclose(zp - zn, z, atol=1e-12)
    np.testing.assert_allclose(wp - wn, w, atol=1e-12)
    np.testing.assert_allclose(zp * zn + np.sum(wp * wn, axis=1), 0.0, atol=1e-10)


def test_soc_gradient_finite_at_apex():
    def total(v):
        z, w = project_soc(v[:1], v[1:].reshape(1, 2))
        return jnp.sum(z) + jnp.sum(w)

    for point in ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]):
        grad = jax.grad(total)(jnp.asarray(point))
        assert np.all(np.isfinite(np.asarray(grad))), (point, grad)


def test_capped_simplex_matches_sort_based_projection():
    def reference(v):
        y = np.maximum(v, 0.0)
        if y.sum() <= 1.0:
            return y
        u = np.sort(v)[::-1]
        css = np.cumsum(u)
        rho = np.nonzero(u * np.arange(1, v.size + 1) > (css - 1))[0][-1]
        theta = (css[rho] - 1) / (rho + 1.0)
        return np.maximum(v - theta, 0.0)

    for scale in (0.01, 0.3, 3.0):
        v = RNG.normal(size=57) * scale
        ok = np.ones(57, bool)
        np.testing.assert_allclose(
            np.asarray(project_capped_simplex(jnp.asarray(v), jnp.asarray(ok))), reference(v), atol=1e-12
        )
    ok = RNG.random(57) > 0.5
    out = np.asarray(project_capped_simplex(jnp.asarray(v), jnp.asarray(ok)))
    assert np.all(out[~ok] == 0)
    np.testing.assert_allclose(out[ok], reference(v[ok]), atol=1e-12)


def test_box_and_capped_soc():
    np.testing.assert_allclose(
        np.asarray(project_box(jnp.array([-1.0, 0.5, 2.0]), jnp.array([1.0, 1.0, 1.5]))), [0.0, 0.5, 1.5]
    )
    z = RNG.normal(size=100) * 3
    w = RNG.normal(size=(100, 2)) * 3
    upper = np.full(100, 1.0)
    zc, wc = (np.asarray(a) for a in project_capped_soc(jnp.asarray(z), jnp.asarray(w), jnp.asarray(upper)))
    assert np.all(zc <= upper + 1e-12) and np.all(np.linalg.norm(wc, axis=1) <= zc + 1e-12)
    # Optimality of the projection onto a closed convex set: <v - p, q - p> <= 0 for sampled q in the set.
    for _ in range(200):
        qz = RNG.uniform(0, 1, size=100)
        qw = RNG.normal(size=(100, 2))
        qw *= (qz * RNG.uniform(0, 1, size=100) / np.linalg.norm(qw, axis=1))[:, None]
        inner = (z - zc) * (qz - zc) + np.sum((w - wc) * (qw - wc), axis=1)
        assert np.all(inner <= 1e-10)


def test_coupled_projection_against_cvxpy():
    cp = pytest.importorskip("cvxpy")
    y = RNG.normal(size=6)
    z = RNG.normal(size=4)
    w = RNG.normal(size=(4, 2))
    yo, zo, wo = (
        np.asarray(a)
        for a in project_coupled_simplex_soc(
            jnp.asarray(y), jnp.ones(6, bool), jnp.asarray(z), jnp.asarray(w), jnp.ones(4, bool)
        )
    )
    Y, Z, W = cp.Variable(6), cp.Variable(4), cp.Variable((4, 2))
    constraints = [Y >= 0, cp.sum(Y) + cp.sum(Z) <= 1, cp.SOC(Z, W, axis=1)]
    objective = cp.sum_squares(Y - y) + cp.sum_squares(Z - z) + cp.sum_squares(W - w)
    cp.Problem(cp.Minimize(objective), constraints).solve(solver="CLARABEL")
    np.testing.assert_allclose(yo, Y.value, atol=1e-6)
    np.testing.assert_allclose(zo, Z.value, atol=1e-6)
    np.testing.assert_allclose(wo, W.value, atol=1e-6)
