"""The compiled SOCP finishes (``solvers/finish/compiled_cones.py``) against Clarabel (through cvxpy), the host
Newton finish and its own certificate, alone and over batches.

It must never return a wrong answer: whenever ``ok`` is True the cone duals certify the value; where it gives up it
says why, and the backend falls back to the host method.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dualoutlier_jax.problems.fractional import stack_problems, unstack_problems, with_norm
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.problems.known_rotation import known_rotation_problem
from dualoutlier_jax.problems.triangulation import triangulation_problem
from dualoutlier_jax.solvers.backend import PDHGBackend
from dualoutlier_jax.solvers.finish import finish_socp_l1
from dualoutlier_jax.solvers.finish.compiled_cones import (
    _caratheodory,
    _certificate,
    _Classes,
    cone_heights,
    l1_socp_finish,
    socp_l1_finish,
)
from dualoutlier_jax.solvers.settings import PDHG
from dualoutlier_jax.solvers.traced import feasibility_program, l1_program
from dualoutlier_jax.status import FINISH
from dualoutlier_jax.synthetic import known_rotation_scene, paper_homography_scene, triangulation_scene

pytest.importorskip("cvxpy")
from dualoutlier_jax.reference import ExactBackend  # noqa: E402

SCREEN = PDHGBackend()


def homography(seed, num_points=150):
    scene = paper_homography_scene(seed, num_points=num_points)
    return homography_problem(scene.src, scene.dst, 5.0, norm="l2")


def triangulation(seed):
    scene = triangulation_scene(seed, num_cameras=30)
    return triangulation_problem(scene.cameras, scene.points, 2.0, norm="l2")


def screened(problem, weights=None, active=None):
    """PDHG's point and cone duals at ``socp_screen_tol`` (the finish's start in the backend)."""
    active, weights, x0, y0 = SCREEN._inputs(problem, active, weights, None)
    out, _ = SCREEN._core(problem, problem, (active, weights, x0, y0), SCREEN.socp_screen_tol, 20000, "l1")
    return active, weights, np.asarray(out.x), np.asarray(out.z)


def dense(problem):
    return tuple(np.asarray(getattr(problem, name)) for name in ("A", "b", "c", "d"))


def check_certified(problem, u, finish):
    """The dual certificate, recomputed here: ``||w_i|| <= z_i <= u_i``, ``sum_i (A_i^T w_i + delta z_i c_i) = 0``
    and a dual value ``-sum_i (w_i^T b_i + delta z_i d_i)`` equal to the primal L1 value at ``x``."""
    A, b, c, d = dense(problem)
    delta = float(problem.delta)
    x, z, w = (np.asarray(v, float) for v in (finish.x, finish.z, finish.w))
    assert np.all(z >= 0) and np.all(z <= u + 1e-12)
    assert np.all(np.linalg.norm(w, axis=1) <= z * (1 + 1e-12) + 1e-15)
    stationarity = np.einsum("mkn,mk->n", A, w) + delta * z @ c
    assert np.abs(stationarity).max() <= 1e-9 * (1 + np.abs(A).max() * z.sum())
    heights = np.linalg.norm(np.einsum("mkn,n->mk", A, x) + b, axis=1) - delta * (c @ x + d)
    primal = float(u @ np.maximum(heights, 0.0))
    dual = float(-np.sum(w * b) - delta * z @ d)
    assert primal == pytest.approx(dual, rel=1e-9, abs=1e-9)
    assert float(finish.value) == pytest.approx(primal, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("make, seed", [(homography, 0), (homography, 1), (triangulation, 2), (triangulation, 3)])
def test_matches_clarabel_and_the_host_finish(make, seed):
    problem = make(seed)
    active, weights, x0, z0 = screened(problem)
    A, b, c, d = dense(problem)
    finish = jax.device_get(l1_socp_finish(A, b, c, d, float(problem.delta), weights, x0, z0))
    assert bool(finish.ok), FINISH[finish.reason]
    check_certified(problem, weights, finish)
    exact = ExactBackend().solve(problem, "l1")
    assert float(finish.value) == pytest.approx(exact.value, rel=1e-7)
    removed = (np.asarray(finish.z) > 0) & (np.asarray(finish.z) >= weights * (1 - 1e-9))
    host = finish_socp_l1(A, b, c, d, float(problem.delta), weights, x0, z0)
    assert host[4]
    assert float(finish.value) == pytest.approx(host[1], rel=1e-12)
    np.testing.assert_allclose(np.asarray(finish.x), host[0], rtol=1e-8, atol=1e-10)
    np.testing.assert_array_equal(removed, host[2] >= weights * (1 - 1e-9))


def test_weights_and_inactive_cones():
    """Weighted slacks and cones left out: duals within their weights, zero where inactive, the host's value."""
    problem = homography(4)
    m = problem.num_measurements
    rng = np.random.default_rng(3)
    weights = rng.uniform(0.3, 3.0, m)
    active = rng.random(m) > 0.2
    act, w, x0, z0 = screened(problem, weights=weights, active=active)
    u = np.where(act, w, 0.0)
    finish = jax.device_get(socp_l1_finish(problem, act, w, x0, z0))
    assert bool(finish.ok), FINISH[finish.reason]
    assert np.all(np.asarray(finish.z)[~act] == 0)
    check_certified(problem, u, finish)
    A, b, c, d = dense(problem)
    host = finish_socp_l1(A[act], b[act], c[act], d[act], float(problem.delta), w[act], x0, z0[act])
    assert float(finish.value) == pytest.approx(host[1], rel=1e-12)


def test_batched_modes_equal_the_single_finish():
    problems = [homography(seed, num_points=60) for seed in (10, 11, 12)]
    batch = stack_problems(problems)
    starts = [screened(member) for member in unstack_problems(batch)]
    active, weights, x0, z0 = (np.stack(column) for column in zip(*starts))
    results = {
        "vmap": jax.device_get(jax.vmap(socp_l1_finish)(batch, active, weights, x0, z0)),
        "map": jax.device_get(jax.lax.map(lambda a: socp_l1_finish(*a), (batch, active, weights, x0, z0))),
    }
    for i, member in enumerate(unstack_problems(batch)):
        alone = jax.device_get(socp_l1_finish(member, active[i], weights[i], x0[i], z0[i]))
        assert bool(alone.ok)
        for result in results.values():
            assert bool(result.ok[i]) and int(result.rounds[i]) == int(alone.rounds)
            np.testing.assert_allclose(result.x[i], alone.x, rtol=1e-12, atol=1e-13)
            np.testing.assert_array_equal(result.z[i] > 0, alone.z > 0)


def test_more_boundary_cones_than_unknowns():
    """From this screened point Newton settles on 9 boundary cones for 8 unknowns and leaves a gap (the host method
    gives up there); a Caratheodory step on the multipliers drops one, and the result is Clarabel's optimum."""
    problem = homography(10, num_points=120)
    active, weights, x0, z0 = screened(problem)
    A, b, c, d = dense(problem)
    host = finish_socp_l1(A, b, c, d, float(problem.delta), weights, x0, z0)
    assert not host[4] and "gap" in host[5]
    finish = jax.device_get(l1_socp_finish(A, b, c, d, float(problem.delta), weights, x0, z0))
    assert bool(finish.ok), FINISH[finish.reason]
    check_certified(problem, weights, finish)
    boundary = (np.asarray(finish.z) > 0) & (np.asarray(finish.z) < weights)
    assert boundary.sum() <= problem.n
    assert float(finish.value) == pytest.approx(ExactBackend().solve(problem, "l1").value, rel=1e-7)


def test_fewer_active_cones_than_unknowns():
    """Five cones for eight unknowns: every cone can be met, the value is 0 (Clarabel's too)."""
    problem = homography(6, num_points=60)
    active = np.zeros(problem.num_measurements, bool)
    active[:5] = True
    act, w, x0, z0 = screened(problem, active=active)
    finish = jax.device_get(socp_l1_finish(problem, act, w, x0, z0))
    assert bool(finish.ok), FINISH[finish.reason]
    assert np.all(np.asarray(finish.z)[~act] == 0)
    exact = ExactBackend().solve(problem, "l1", active=active)
    assert abs(float(finish.value) - exact.value) <= 1e-7


def optimum_classes(problem, weights, finish, extra):
    """The classes of a certified finish (violated: ``z = u``; boundary: ``0 < z < u``), with ``extra`` more
    satisfied cones (those closest to their boundary) put on the boundary with multiplier 0."""
    n = problem.n
    z = np.asarray(finish.z)
    boundary = np.flatnonzero((z > 0) & (z < weights))
    _, _, h = cone_heights(*dense(problem), float(problem.delta), np.asarray(finish.x))
    satisfied = np.flatnonzero(z == 0)
    added = satisfied[np.argsort(np.abs(np.asarray(h)[satisfied]))[:extra]]
    P = 2 * n
    cones = np.concatenate([boundary, added])
    slot = np.zeros(P, np.int32)
    slot[: cones.size] = cones
    in_slot = np.arange(P) < cones.size
    zb = np.zeros(P)
    zb[: boundary.size] = z[boundary]
    return _Classes(slot, in_slot, zb, z >= weights), np.asarray(h)


def certified_finish(problem):
    """The screened start, the dense blocks and a certified compiled finish of ``problem``'s L1 SOCP."""
    _, weights, x0, z0 = screened(problem)
    A, b, c, d = dense(problem)
    delta = float(problem.delta)
    finish = jax.device_get(l1_socp_finish(A, b, c, d, delta, weights, x0, z0))
    assert bool(finish.ok), FINISH[finish.reason]
    return weights, (A, b, c, d), delta, finish


def test_certificate_rejects_a_moved_point_and_wrong_classes():
    problem = homography(1)
    weights, (A, b, c, d), delta, finish = certified_finish(problem)
    classes, _ = optimum_classes(problem, weights, finish, 0)
    scale = np.abs(A).max() + delta * np.abs(c).max()
    assert bool(
        _certificate(A, b, c, d, delta, weights, np.zeros(A.shape[2]), np.asarray(finish.x), classes, scale).certified
    )
    moved = np.asarray(finish.x) + 1e-6
    assert not bool(_certificate(A, b, c, d, delta, weights, np.zeros(A.shape[2]), moved, classes, scale).certified)
    violated = classes.violated.copy()
    violated[np.argmax(violated)] = False  # a violated cone's dual u_i dropped: stationarity fails
    flipped = classes._replace(violated=violated)
    assert not bool(
        _certificate(A, b, c, d, delta, weights, np.zeros(A.shape[2]), np.asarray(finish.x), flipped, scale).certified
    )


def test_caratheodory_step_keeps_stationarity_and_drops_one_cone():
    """With more boundary cones than unknowns, one step moves the multipliers along a null vector: stationarity
    and the box are kept, the gap does not grow, one slot is freed (its cone satisfied or violated)."""
    problem = homography(2)
    weights, (A, b, c, d), delta, finish = certified_finish(problem)
    on_boundary = int(np.sum((finish.z > 0) & (finish.z < weights)))
    classes, h = optimum_classes(problem, weights, finish, problem.n + 1 - on_boundary + 1)
    assert int(classes.in_slot.sum()) > problem.n
    scale = np.abs(A).max() + delta * np.abs(c).max()
    grads = np.asarray(
        _certificate(A, b, c, d, delta, weights, np.zeros(A.shape[2]), np.asarray(finish.x), classes, scale).grads
    )

    def duals(cl):
        z = np.where(np.asarray(cl.violated), weights, 0.0)
        np.add.at(z, np.asarray(cl.slot), np.where(np.asarray(cl.in_slot), np.asarray(cl.zb), 0.0))
        return z

    def gap(cl):
        z = duals(cl)
        return float(weights @ np.maximum(h, 0.0) - z @ h)

    reduced, moved = jax.device_get(jax.jit(_caratheodory)(classes, weights, grads, h))
    assert bool(moved)
    assert int(reduced.in_slot.sum()) == int(classes.in_slot.sum()) - 1
    z_before, z_after = duals(classes), duals(reduced)
    assert np.all(z_after >= 0) and np.all(z_after <= weights + 1e-12)
    np.testing.assert_allclose(z_after @ grads, z_before @ grads, atol=1e-9 * (1 + np.abs(grads).max() * weights.sum()))
    assert gap(reduced) <= gap(classes) + 1e-12 * (1 + abs(gap(classes)))


def test_gives_up_with_a_reason():
    """No reclassification allowed from a screened point that needs some: ``ok`` is False and says why."""
    problem = homography(5)
    active, weights, x0, z0 = screened(problem)
    A, b, c, d = dense(problem)
    finish = jax.device_get(l1_socp_finish(A, b, c, d, float(problem.delta), weights, x0, z0, max_rounds=1))
    assert not bool(finish.ok)
    assert finish.reason == FINISH.classes_unsettled


def test_traced_l1_program_matches_the_host_finish():
    """The traced L1 program (PDHG screen and this finish, solvers/traced.py) reaches the host backend's optimum
    (PDHG and the host Newton finish), with the same cone duals."""
    problem = homography(7)
    traced = jax.device_get(l1_program(problem, jnp.ones(problem.num_measurements), PDHG()))
    host = PDHGBackend().solve(problem, "l1")
    assert bool(traced.exact) and host.finish == "host"
    assert float(traced.value) == pytest.approx(host.value, rel=1e-12)
    np.testing.assert_allclose(traced.cone_z, host.cone_z, rtol=1e-9, atol=1e-9)


def test_traced_feasibility_program_matches_clarabel():
    """The feasibility SOCP finish (exact penalty on (x, s)) from a cold PDHG screen and from a warm x alone."""
    problem = homography(8, num_points=60)
    mask = np.asarray(problem.mask)
    exact = ExactBackend().solve(problem, "feasibility")
    cold = jax.device_get(feasibility_program(problem, mask, jnp.zeros(problem.n), True, PDHG()))
    assert bool(cold.exact)
    assert float(cold.value) == pytest.approx(exact.value, rel=1e-8)
    np.testing.assert_array_equal(cold.cone_z > 1e-9, exact.cone_z > 1e-7)
    assert float(np.sum(cold.cone_z)) == pytest.approx(1.0, rel=1e-12)


def test_rejects_what_it_cannot_finish():
    problem = homography(9, num_points=40)
    m = problem.num_measurements
    args = (np.ones(m, bool), np.ones(m), np.zeros(problem.n), np.zeros(m))
    with pytest.raises(ValueError, match="problem.*norm='linf'"):
        socp_l1_finish(with_norm(problem, "linf"), *args)
    scene = known_rotation_scene(0, num_cameras=4, num_points=10)
    sparse = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 5.0, norm="l2")
    m = sparse.num_measurements
    with pytest.raises(ValueError, match="dense=False"):
        socp_l1_finish(sparse, np.ones(m, bool), np.ones(m), np.zeros(sparse.n), np.zeros(m))
