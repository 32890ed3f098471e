"""Gradients through the LP / SOCP programs (dualoutlier_jax.diff): finite differences, cvxpylayers,
jit(vmap(grad)), jvp/vjp consistency, smoothing -> exact as eps -> 0, degenerate flags."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dualoutlier_jax.algorithms import l1_host
from dualoutlier_jax.diff import (
    feasibility_solution,
    l1_solution,
    program_data,
    solve_data,
)
from dualoutlier_jax.diff.programs import lp_rows
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.problems.triangulation import triangulation_problem
from dualoutlier_jax.status import RESULTS
from dualoutlier_jax.synthetic import paper_homography_scene, triangulation_scene

DELTA = 5.0
SLOW = pytest.mark.slow  # SOCP host solves take ~0.5 s each on 2 cores: the many-solve checks are slow
CASES = [
    ("linf", "l1"),
    ("linf", "feasibility"),
    pytest.param("l2", "l1", marks=SLOW),
    pytest.param("l2", "feasibility", marks=SLOW),
]


@functools.cache
def _scene(seed: int = 1, num_points: int = 30):
    scene = paper_homography_scene(seed, num_points=num_points)
    return jnp.asarray(scene.src), jnp.asarray(scene.dst)


def _solve(src, dst, weights, delta_px, norm, program, smoothing=0.0):
    problem = homography_problem(src, dst, delta_px, norm)
    if program == "l1":
        return l1_solution(problem, weights, smoothing=smoothing)
    return feasibility_solution(problem, smoothing=smoothing)


# Every compiled function below is shared by the tests (one compile per norm and program): the traced solver takes
# seconds to compile, a solve milliseconds.
_solution = jax.jit(_solve, static_argnames=("norm", "program", "smoothing"))


def _scalar(src, dst, weights, delta_px, probe, *, norm, program, smoothing=0.0):
    """``(value, probe . x*)``: the two scalar outputs whose derivatives the tests check."""
    sol = _solution(src, dst, weights, delta_px, norm=norm, program=program, smoothing=smoothing)
    return jnp.stack([sol.value, sol.x @ probe])


@functools.partial(jax.jit, static_argnames=("norm", "program", "smoothing"))
def _scalar_jacobian(src, dst, weights, delta_px, probe, *, norm, program, smoothing=0.0):
    """Reverse-mode derivatives of :func:`_scalar` w.r.t. ``dst``, ``weights`` and ``delta_px``."""

    def scalar(src, dst, weights, delta_px, probe):
        sol = _solve(src, dst, weights, delta_px, norm, program, smoothing)
        return jnp.stack([sol.value, sol.x @ probe])

    return jax.jacrev(scalar, argnums=(1, 2, 3))(src, dst, weights, delta_px, probe)


def _probe(seed: int = 0) -> jax.Array:
    return jnp.asarray(np.random.default_rng(seed).normal(size=8))


def _central_differences(f, x, coords, h):
    """Central differences of ``f`` (scalar or vector valued) at ``x`` along the flat ``coords``:
    shape ``f(x).shape + (len(coords),)``."""
    out = []
    for i in coords:
        step = np.zeros(x.size)
        step[i] = h
        step = jnp.asarray(step.reshape(x.shape))
        out.append((np.asarray(f(x + step)) - np.asarray(f(x - step))) / (2 * h))
    return np.stack(out, axis=-1)


def test_homography_builder_traced_matches_concrete():
    """One builder: traced under jit (differentiable inputs) it gives the concrete call's problem."""
    src, dst = _scene()
    traced = jax.jit(lambda s, d: homography_problem(s, d, DELTA, "l2"))(src, dst)
    lib = homography_problem(np.asarray(src), np.asarray(dst), DELTA, "l2")
    for name in ("A", "b", "c", "d", "delta", "residual_scale"):
        np.testing.assert_allclose(getattr(traced, name), getattr(lib, name), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(traced.aux["T_dst"], lib.aux["T_dst"], rtol=1e-12)


def test_exact_l1_solution_matches_algorithm_2():
    src, dst = _scene()
    sol = _solution(src, dst, jnp.ones(dst.shape[0]), jnp.asarray(DELTA), norm="linf", program="l1")
    res = l1_host(homography_problem(np.asarray(src), np.asarray(dst), DELTA), "pdhg")
    np.testing.assert_array_equal(np.asarray(sol.removed), ~res.inliers)
    assert bool(sol.regular) and sol.status == RESULTS.optimal


@pytest.mark.parametrize(("norm", "program"), CASES)
def test_gradients_match_central_differences(norm, program):
    """d value / d dst and d (v . x*) / d dst on a nondegenerate instance, against central differences."""
    src, dst = _scene()
    probe = _probe()
    weights = jnp.ones(dst.shape[0])
    delta = jnp.asarray(DELTA)
    sol = _solution(src, dst, weights, delta, norm=norm, program=program)
    assert bool(sol.regular), "the test instance must be nondegenerate"
    jac_dst = np.asarray(_scalar_jacobian(src, dst, weights, delta, probe, norm=norm, program=program)[0])
    coords = np.random.default_rng(3).choice(dst.size, 3, replace=False)
    fd = _central_differences(
        lambda d: _scalar(src, d, weights, delta, probe, norm=norm, program=program), dst, coords, 1e-6
    )
    grad = jac_dst.reshape(2, -1)[:, coords]
    assert np.min(np.max(np.abs(grad), axis=1)) > 1e-4, "degenerate test: a derivative vanishes"
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-8 * np.max(np.abs(fd)))


@pytest.mark.parametrize("norm", ["linf", "l2"])
def test_l1_gradients_in_weights_and_delta(norm):
    """Algorithm 2 with per-measurement weights: d/dw and d/ddelta of the value and of x* against FD.
    The LP vertex does not move with the weights (dx/dw = 0 exactly); the SOCP solution does."""
    src, dst = _scene()
    m = dst.shape[0]
    probe = _probe()
    weights = jnp.asarray(np.random.default_rng(4).uniform(0.5, 1.5, size=m))
    delta = jnp.asarray(DELTA)
    sol = _solution(src, dst, weights, delta, norm=norm, program="l1")
    assert bool(sol.regular)
    _, jac_w, jac_delta = _scalar_jacobian(src, dst, weights, delta, probe, norm=norm, program="l1")
    f = functools.partial(_scalar, norm=norm, program="l1")
    coords = np.array([0, 7, 14, 21, 28])
    # Both outputs (value, probe . x*) from each pair of solves: shape (2, len(coords)).
    fd_w = _central_differences(lambda w: f(src, dst, w, delta, probe), weights, coords, 1e-6)
    np.testing.assert_allclose(np.asarray(jac_w)[:, coords], fd_w, rtol=1e-5, atol=1e-9)
    fd_delta = _central_differences(lambda dl: f(src, dst, weights, dl, probe), delta, [0], 1e-6)[:, 0]
    np.testing.assert_allclose(np.asarray(jac_delta), fd_delta, rtol=1e-5, atol=1e-9)
    # Envelope theorem: dV/dw_i is the measurement's slack.
    np.testing.assert_allclose(jac_w[0], sol.slack, rtol=1e-9, atol=1e-12)
    if norm == "linf":
        assert float(jnp.max(jnp.abs(jac_w[1]))) == 0.0
    else:
        assert float(jnp.max(jnp.abs(jac_w[1]))) > 1e-6


@pytest.mark.parametrize(("norm", "program"), [("linf", "l1"), pytest.param("l2", "feasibility", marks=SLOW)])
def test_jvp_agrees_with_vjp(norm, program):
    """Dot-product test: <J v, u> == <v, J^T u> for x*(dst) and slack(dst)."""
    src, dst = _scene()
    rng = np.random.default_rng(5)
    v = jnp.asarray(rng.normal(size=dst.shape))
    u = jnp.asarray(rng.normal(size=8 + dst.shape[0]))

    def outputs(d):
        sol = _solve(src, d, None, DELTA, norm, program)
        return jnp.concatenate([sol.x, sol.slack])

    _, jv = jax.jit(lambda d, t: jax.jvp(outputs, (d,), (t,)))(dst, v)
    vu = jax.jit(lambda d, w: jax.vjp(outputs, d)[1](w)[0])(dst, u)
    np.testing.assert_allclose(float(jv @ u), float(jnp.sum(v * vu)), rtol=1e-10)


@pytest.mark.parametrize("norm", ["linf", "l2"])
def test_jit_vmap_grad_equals_per_problem_gradients(norm):
    scenes = [_scene(seed) for seed in (1, 2, 3)]
    src = jnp.stack([sc[0] for sc in scenes])
    dst = jnp.stack([sc[1] for sc in scenes])
    weights = jnp.ones(dst.shape[:2])
    delta = jnp.asarray(DELTA)
    probe = _probe()
    f = functools.partial(_unjitted_scalar, norm=norm)
    batched = jax.jit(jax.vmap(jax.jacrev(f, argnums=(1, 2, 3)), in_axes=(0, 0, 0, None, None)))(
        src, dst, weights, delta, probe
    )
    for i in range(len(scenes)):
        single = _scalar_jacobian(src[i], dst[i], weights[i], delta, probe, norm=norm, program="l1")
        for b, s in zip(batched, single, strict=True):
            np.testing.assert_allclose(b[i], s, rtol=1e-9, atol=1e-12)


def _unjitted_scalar(src, dst, weights, delta_px, probe, *, norm):
    sol = _solve(src, dst, weights, delta_px, norm, "l1")
    return jnp.stack([sol.value, sol.x @ probe])


def test_smoothed_gradient_converges_to_exact_gradient():
    """Entropic smoothing: at a nondegenerate LP vertex, d x_eps / d dst -> d x* / d dst, error O(eps)."""
    src, dst = _scene()
    probe = _probe()
    grad = jax.jit(jax.grad(lambda d, eps: _solve(src, d, None, DELTA, "linf", "l1", smoothing=eps).x @ probe))
    weights, delta = jnp.ones(dst.shape[0]), jnp.asarray(DELTA)
    exact = _scalar_jacobian(src, dst, weights, delta, probe, norm="linf", program="l1")[0][1]
    errors = []
    for eps in (1e-3, 1e-4, 1e-5):  # eps traced: one compile for the three
        errors.append(float(jnp.max(jnp.abs(grad(dst, jnp.asarray(eps)) - exact)) / jnp.max(jnp.abs(exact))))
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 1e-3


@pytest.mark.parametrize(("norm", "program"), [("linf", "l1"), pytest.param("l2", "feasibility", marks=SLOW)])
def test_smoothed_gradients_match_central_differences(norm, program):
    """The smoothed program is smooth: its gradients (here w.r.t. weights or dst) match FD everywhere,
    including dx/dw for the LP, which is zero without smoothing."""
    src, dst = _scene()
    m = dst.shape[0]
    probe = _probe(3)
    eps = 1e-2
    weights = jnp.linspace(0.5, 1.5, m)
    if program == "l1":
        f = jax.jit(lambda w: _solve(src, dst, w, DELTA, norm, program, smoothing=eps).x @ probe)
        point, coords = weights, np.arange(0, m, 9)
    else:
        f = jax.jit(lambda d: _solve(src, d, None, DELTA, norm, program, smoothing=eps).x @ probe)
        point, coords = dst, np.arange(0, dst.size, 25)
    grad = np.asarray(jax.grad(f)(point)).reshape(-1)[coords]
    # The smoothed solve is Newton on f_eps to its rounding floor (x to about 1e-13), so a step of 1e-6
    # would leave 1e-7 of noise in each difference; f_eps is smooth on the scale of eps, and at 1e-4 the
    # differences agreed with the analytic gradient to 1e-6 relative or better (measured, h = 1e-4 to 1e-3).
    fd = _central_differences(f, point, coords, 1e-4)
    assert np.max(np.abs(grad)) > 1e-5
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-7 * np.max(np.abs(fd)))


def test_feasible_program_is_flagged_and_has_zero_value_gradient():
    """A consistent problem (no outliers, large delta): s* = 0, the minimiser is not unique."""
    # 30 points, as _scene: the compiled linf feasibility solve and its Jacobian are the other tests'.
    scene = paper_homography_scene(0, num_points=30, outlier_fraction=0.0)
    src, dst = jnp.asarray(scene.src), jnp.asarray(scene.dst)
    sol = _solution(src, dst, jnp.ones(dst.shape[0]), jnp.asarray(50.0), norm="linf", program="feasibility")
    assert float(sol.value) == 0.0 and not bool(sol.regular)
    jac = _scalar_jacobian(
        src, dst, jnp.ones(dst.shape[0]), jnp.asarray(50.0), _probe(), norm="linf", program="feasibility"
    )
    grad_value, grad_x = jac[0][0], jac[0][1]
    assert float(jnp.max(jnp.abs(grad_value))) == 0.0
    assert bool(jnp.all(jnp.isfinite(grad_x)))


def test_exact_gradient_matches_cvxpylayers():
    """The same weighted L1 LP through cvxpylayers (diffcp + SCS at eps 1e-10)."""
    cp = pytest.importorskip("cvxpy")
    layers = pytest.importorskip("cvxpylayers.jax")
    src, dst = _scene()
    probe = _probe()
    m = dst.shape[0]
    weights = jnp.asarray(np.random.default_rng(6).uniform(0.5, 1.5, size=m))
    G0, _ = lp_rows(program_data(homography_problem(src, dst, DELTA)))
    rows, n = G0.shape
    G_par, g_par, w_par = cp.Parameter((rows, n)), cp.Parameter(rows), cp.Parameter(rows, nonneg=True)
    x_var, s_var = cp.Variable(n), cp.Variable(rows)
    program = cp.Problem(cp.Minimize(w_par @ s_var), [G_par @ x_var - g_par <= s_var, s_var >= 0])
    layer = layers.CvxpyLayer(program, parameters=[G_par, g_par, w_par], variables=[x_var])

    def theirs(d, w):
        G, g = lp_rows(program_data(homography_problem(src, d, DELTA)))
        (x,) = layer(G, g, jnp.repeat(w, 4), solver_args={"eps": 1e-10, "max_iters": 100000})
        return x @ probe

    delta = jnp.asarray(DELTA)
    ours = _scalar(src, dst, weights, delta, probe, norm="linf", program="l1")[1]
    np.testing.assert_allclose(float(theirs(dst, weights)), float(ours), rtol=1e-6)
    g_theirs = jax.grad(theirs)(dst, weights)
    g_ours = _scalar_jacobian(src, dst, weights, delta, probe, norm="linf", program="l1")[0][1]
    scale = float(jnp.max(jnp.abs(g_ours)))
    assert float(jnp.max(jnp.abs(g_theirs - g_ours))) <= 1e-4 * scale


def test_bad_inputs_raise_value_error():
    src, dst = _scene()
    problem = homography_problem(src, dst, DELTA)
    with pytest.raises(ValueError, match="smoothing"):
        l1_solution(problem, smoothing=-1.0)
    with pytest.raises(ValueError, match="weights"):
        l1_solution(problem, jnp.ones(3))
    with pytest.raises(ValueError, match="program"):
        solve_data(program_data(problem), problem.mask, "linf", "lp")
    with pytest.raises(ValueError, match="src and dst"):
        homography_problem(src, dst[:5], DELTA)
    with pytest.raises(ValueError, match="src and dst"):
        jax.jit(lambda d: homography_problem(src, d, DELTA))(dst[:5])


def test_gradients_reach_the_cameras_of_a_triangulation():
    """Traceable triangulation builder equals the library's; d(L1 value)/d(camera entries) and
    d(v . X*)/d(camera entries) match central differences (gradients w.r.t. camera parameters)."""
    scene = triangulation_scene(2, num_cameras=12, outlier_fraction=0.25)
    cameras, points = jnp.asarray(scene.cameras), jnp.asarray(scene.points)
    ours = jax.jit(lambda c: triangulation_problem(c, points, DELTA, "linf"))(cameras)
    lib = triangulation_problem(scene.cameras, scene.points, DELTA, "linf")
    for name in ("A", "b", "c", "d", "delta", "residual_scale"):
        np.testing.assert_allclose(getattr(ours, name), getattr(lib, name), rtol=1e-12, atol=1e-12)
    probe = jnp.asarray([0.3, -0.5, 0.8])

    solve = jax.jit(lambda cams: l1_solution(triangulation_problem(cams, points, DELTA, "linf")))

    def scalars(cams):
        sol = solve(cams)
        return jnp.stack([sol.value, sol.x @ probe])

    sol = solve(cameras)
    assert bool(sol.regular) and sol.status == RESULTS.optimal
    np.testing.assert_array_equal(np.asarray(sol.removed), ~l1_host(lib, "exact").inliers)
    jac = np.asarray(jax.jit(jax.jacrev(scalars))(cameras)).reshape(2, -1)
    coords = np.random.default_rng(5).choice(cameras.size, 4, replace=False)
    fd = _central_differences(scalars, cameras, coords, 1e-6)
    assert np.max(np.abs(jac[:, coords])) > 1e-6, "degenerate test: the derivatives vanish"
    np.testing.assert_allclose(jac[:, coords], fd, rtol=1e-5, atol=1e-7 * np.max(np.abs(fd)))
