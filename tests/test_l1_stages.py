"""Derivatives of ``dj.l1`` through the public function (not through ``diff.l1_solution``), against central
differences: of ``dj.l1`` itself for the exact rule, and of an independent smoothed program (numpy objective,
minimised by scipy) for ``smoothing=eps``. Issue 33 item 5, mutations 1 and 2 (experiments/mutations.py).

Every derivative is a JVP along a fixed random direction in the image points and the weights, taken by the same
compiled function that gives the forward values for the differences (one compile per case); that function also
gives the reverse-mode gradient (``jax.vjp``, what ``jax.grad`` uses) of a fixed combination of the outputs, whose
product with the direction must be the same number."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

import dualoutlier_jax as dj
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.synthetic import paper_homography_scene

DELTA = 5.0
EPS = 1e-2  # smoothing, internal units (delta is 0.20 here)


@functools.cache
def _scene():
    scene = paper_homography_scene(1, num_points=20)  # 20 inliers + 2 gross outliers
    m = scene.dst.shape[0]
    weights = np.linspace(0.5, 1.5, m)
    rng = np.random.default_rng(7)
    return jnp.asarray(scene.src), jnp.asarray(scene.dst), jnp.asarray(weights), rng.normal(size=scene.dst.shape), rng


@functools.cache
def _jvp(norm: str, smoothing: float):
    """``(dst, w, t_dst, t_w, c) -> (outputs, tangents, (status, regular), (c^T J_dst, c^T J_w))`` with outputs
    ``[value, x...]`` of ``dj.l1`` and ``J`` their Jacobians."""
    src = _scene()[0]

    def outputs(dst, weights):
        removal = dj.l1(homography_problem(src, dst, DELTA, norm), weights=weights, smoothing=smoothing)
        return jnp.concatenate([removal.value[None], removal.x]), (removal.status, removal.regular)

    def both(d, w, td, tw, c):
        out, tangent, aux = jax.jvp(outputs, (d, w), (td, tw), has_aux=True)
        _, pullback, _ = jax.vjp(outputs, d, w, has_aux=True)
        return out, tangent, aux, pullback(c)

    return jax.jit(both)


def _cotangent():
    return jnp.asarray(np.random.default_rng(9).normal(size=9))


def _directions():
    _, dst, weights, t_dst, rng = _scene()
    t_w = np.random.default_rng(8).normal(size=weights.shape)
    zero_d, zero_w = np.zeros(dst.shape), np.zeros(weights.shape)
    return {"points": (t_dst, zero_w), "weights": (zero_d, t_w)}


@pytest.mark.parametrize("norm", ["linf", "l2"])
def test_l1_gradients_through_the_public_function_match_central_differences(norm):
    """d value and d x of ``dj.l1`` with respect to the image points and the weights, from the implicit rule at
    the finish's active set, match central differences of ``dj.l1``'s own forward values (locally the active set
    is fixed, so the solution is smooth there)."""
    _, dst, weights, _, _ = _scene()
    f = _jvp(norm, 0.0)
    c = _cotangent()
    _, _, (status, regular), _ = f(dst, weights, jnp.zeros_like(dst), jnp.zeros_like(weights), c)
    assert status == dj.RESULTS.certified
    assert bool(regular)  # a nondegenerate active set: the implicit rule is the classical derivative
    h = 1e-6
    for name, (td, tw) in _directions().items():
        td, tw = jnp.asarray(td), jnp.asarray(tw)
        _, tangent, _, (g_dst, g_w) = f(dst, weights, td, tw, c)
        plus = f(dst + h * td, weights + h * tw, td, tw, c)[0]
        minus = f(dst - h * td, weights - h * tw, td, tw, c)[0]
        fd = (np.asarray(plus) - np.asarray(minus)) / (2 * h)
        tangent = np.asarray(tangent)
        assert abs(fd[0]) > 1e-3, name  # the value moves with the points and with the weights
        if name == "points":
            assert np.max(np.abs(fd[1:])) > 1e-4  # x moves with the points
        np.testing.assert_allclose(tangent, fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(fd)), err_msg=name)
        reverse = float(jnp.sum(g_dst * td) + jnp.sum(g_w * tw))
        np.testing.assert_allclose(reverse, float(np.asarray(c) @ fd), rtol=1e-5, atol=1e-6 * np.max(np.abs(fd)))


def _smoothed_reference(src, dst, weights, x0):
    """``(f_eps*, x_eps)`` of the entropically smoothed L1 LP, ``min_x sum_i w_i sum_r eps softplus(rho_r(x) / eps)``
    with ``rho_r = +-(A_ij x + b_ij) - delta (c_i^T x + d_i)``, written here in numpy and minimised
    by scipy's trust-region Newton method from ``x0``."""
    p = homography_problem(np.asarray(src), np.asarray(dst), DELTA, "linf")
    A, b, c, d, delta = (np.asarray(a, np.float64) for a in (p.A, p.b, p.c, p.d, p.delta))
    m, k, n = A.shape
    G = np.concatenate([A - delta * c[:, None], -A - delta * c[:, None]], axis=1).reshape(-1, n)
    g = np.concatenate([delta * d[:, None] - b, delta * d[:, None] + b], axis=1).reshape(-1)
    u = np.repeat(np.asarray(weights, np.float64), 2 * k)

    def parts(x):
        t = (G @ x - g) / EPS
        sig = 0.5 * (1 + np.tanh(t / 2))
        value = EPS * np.sum(u * np.logaddexp(0.0, t))
        return value, G.T @ (u * sig), (G.T * (u * sig * (1 - sig) / EPS)) @ G

    res = scipy.optimize.minimize(
        lambda x: parts(x)[0],
        np.asarray(x0, np.float64),
        jac=lambda x: parts(x)[1],
        hess=lambda x: parts(x)[2],
        method="trust-exact",
        options={"gtol": 1e-13, "maxiter": 500},
    )
    assert np.linalg.norm(res.jac) < 1e-10, res.message
    return res.fun, res.x


def test_smoothed_l1_gradients_through_the_public_function_match_the_smoothed_program():
    """``dj.l1(..., smoothing=eps)``: its value and x stay the exact program's, and its derivatives are those of the
    smoothed program, checked against central differences of an independent solve of that program. In the weights
    these differ from the exact LP's (where dx/dw = 0), so a smoothing that is ignored fails this too."""
    src, dst, weights, _, _ = _scene()
    f = _jvp("linf", EPS)
    c = _cotangent()
    exact = _jvp("linf", 0.0)(dst, weights, jnp.zeros_like(dst), jnp.zeros_like(weights), c)[0]
    x0 = np.asarray(exact[1:])
    h = 1e-4
    for name, (td, tw) in _directions().items():
        out, tangent, _, (g_dst, g_w) = f(dst, weights, jnp.asarray(td), jnp.asarray(tw), c)
        np.testing.assert_allclose(np.asarray(out), np.asarray(exact), rtol=1e-12, atol=1e-12)  # exact values
        plus = _smoothed_reference(src, np.asarray(dst) + h * td, np.asarray(weights) + h * tw, x0)
        minus = _smoothed_reference(src, np.asarray(dst) - h * td, np.asarray(weights) - h * tw, x0)
        fd = (np.concatenate([[plus[0]], plus[1]]) - np.concatenate([[minus[0]], minus[1]])) / (2 * h)
        assert np.max(np.abs(fd[1:])) > 1e-4, name  # x_eps moves with the points and with the weights
        np.testing.assert_allclose(np.asarray(tangent), fd, rtol=1e-4, atol=1e-5 * np.max(np.abs(fd)), err_msg=name)
        reverse = float(jnp.sum(g_dst * td) + jnp.sum(g_w * tw))
        np.testing.assert_allclose(reverse, float(np.asarray(c) @ fd), rtol=1e-4, atol=1e-5 * np.max(np.abs(fd)))
