"""The algorithms as JAX functions (dualoutlier_jax.l1, dualoutlier_jax.iterated_dual): against the exact backend,
under jit / vmap / lax.map, their statuses, certify, and the host entry point's fallback."""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dualoutlier_jax as dj
import dualoutlier_jax.problems.fractional
from dualoutlier_jax.synthetic import known_rotation_scene, paper_homography_scene

pytest.importorskip("cvxpy")

SEEDS = (0, 1, 2)


@functools.cache
def _problem(seed: int, norm: str = "linf", num_points: int = 100):
    scene = paper_homography_scene(seed, num_points=num_points)
    return dj.homography_problem(scene.src, scene.dst, 5.0, norm)


def _exact(seed: int, norm: str, method: str, num_points: int = 100):
    return _exact_run(seed, norm, method, num_points)  # one cache key whether num_points is given or not


@functools.cache
def _exact_run(seed: int, norm: str, method: str, num_points: int):
    run = dj.l1_host if method == "l1" else dj.iterated_dual_host
    return run(_problem(seed, norm, num_points), "exact")


def _is(removal, *members) -> bool:
    """Whether the (unbatched) status of ``removal`` is one of ``members``."""
    status = jax.device_get(removal.status)
    return any(bool(status == member) for member in members)


@functools.cache
def _traced(method: str, seed: int, norm: str = "linf"):
    """``dj.l1`` or ``dj.iterated_dual`` with its default settings on ``_problem(seed, norm)``, run once for the tests
    that check it."""
    return jax.device_get(getattr(dj, method)(_problem(seed, norm)))


@pytest.mark.parametrize("norm", ["linf", "l2"])
def test_l1_matches_the_exact_backend(norm):
    for seed in SEEDS:
        removal = _traced("l1", seed, norm)
        exact = _exact(seed, norm, "l1")
        assert _is(removal, dj.RESULTS.certified)
        np.testing.assert_array_equal(removal.inliers, exact.inliers)
        assert float(removal.max_inlier_residual) <= 5.0 * (1 + 1e-6)
        np.testing.assert_allclose(float(removal.value), _exact_value(seed, norm), rtol=1e-7)
        check = dj.certify(_problem(seed, norm), removal)
        assert check.valid and check.certificates == [] and len(check.removed_sets) == 1


def _exact_value(seed: int, norm: str) -> float:
    from dualoutlier_jax.reference.exact import ExactBackend

    return ExactBackend().solve(_problem(seed, norm), "l1").value


def test_iterated_dual_matches_the_exact_backend_lp():
    """Same final sets as the exact backend; every removed set at most n + 1 and certified on the host."""
    for seed in SEEDS:
        problem = _problem(seed)
        removal = _traced("iterated_dual", seed)
        exact = _exact(seed, "linf", "iterated-dual")
        assert _is(removal, dj.RESULTS.certified)
        np.testing.assert_array_equal(removal.inliers, exact.inliers)
        check = dj.certify(problem, removal)
        assert check.valid, check.message
        assert [list(s) for s in check.removed_sets] == [list(r) for r in exact.removed_per_iteration]
        assert all(c.valid and c.lower_bound > 0 for c in check.certificates)
        assert all(1 <= len(s) <= problem.n + 1 for s in check.removed_sets)
        removed = removal.removed_at >= 0
        assert np.all(removal.lower_bound[removed] > 0) and np.all(np.isnan(removal.lower_bound[~removed]))


def test_iterated_dual_retries_a_program_whose_warm_finish_gives_up():
    """Warm finishes allowed n + 1 pivots give up on some programs; those are solved again with PDHG first (the
    next tier), and the removals are still the exact backend's, each certified."""
    problem = _problem(0)
    removal = jax.device_get(dj.iterated_dual(problem, dj.PDHG(warm_finish_pivots=1)))
    default = _traced("iterated_dual", 0)
    exact = _exact(0, "linf", "iterated-dual")
    assert _is(removal, dj.RESULTS.certified) and int(removal.iterations) > int(default.iterations)
    assert int(removal.n_programs) > int(default.n_programs)  # each retry is a program
    check = dj.certify(problem, removal)
    assert check.valid, check.message
    assert [list(s) for s in check.removed_sets] == [list(r) for r in exact.removed_per_iteration]


def test_iterated_dual_matches_the_exact_backend_socp():
    problem = _problem(1, "l2", num_points=60)
    removal = jax.device_get(dj.iterated_dual(problem))
    exact = dj.iterated_dual_host(problem, "exact")
    assert _is(removal, dj.RESULTS.certified)
    np.testing.assert_array_equal(removal.inliers, exact.inliers)
    check = dj.certify(problem, removal)
    assert check.valid, check.message
    assert len(check.certificates) == len(exact.certificates)


@pytest.mark.parametrize("method", ["l1", "iterated_dual"])
def test_jit_vmap_map_and_one_by_one_agree(method):
    """A padded batch of three sizes: jit(vmap(f)), f on the batch (lax.map on a CPU) and f on each padded member
    give the same removals, the padding is never an inlier, and each member equals the unpadded problem's."""
    f = getattr(dj, method)
    sizes = (100, 80, 90)
    problems = [_problem(seed, num_points=size) for seed, size in enumerate(sizes)]
    batch = dj.stack_problems(problems)
    vmapped = jax.device_get(jax.jit(jax.vmap(f))(batch))
    mapped = jax.device_get(f(batch))
    for i, (member, problem) in enumerate(zip(dj.problems.fractional.unstack_problems(batch), problems, strict=True)):
        alone = jax.device_get(f(jax.device_put(member)))
        m = problem.num_measurements
        for run in (vmapped, mapped):
            np.testing.assert_array_equal(run.inliers[i], alone.inliers)
            np.testing.assert_array_equal(run.removed_at[i], alone.removed_at)
        assert not alone.inliers[m:].any() and np.all(alone.removed_at[m:] == -1)
        exact = _exact(i, "linf", method.replace("_", "-"), sizes[i])
        np.testing.assert_array_equal(alone.inliers[:m], exact.inliers)
        np.testing.assert_allclose(vmapped.x[i], alone.x, rtol=1e-9, atol=1e-12)
    assert np.all(vmapped.status == dj.RESULTS.certified) and np.all(mapped.status == dj.RESULTS.certified)
    assert all(check.valid for check in dj.certify(batch, mapped))


def test_no_host_callback_in_the_jaxprs():
    problem = _problem(0)
    scene = paper_homography_scene(0, num_points=100)
    value = lambda dst: dj.l1(dj.homography_problem(scene.src, dst, 5.0)).value  # noqa: E731
    for jaxpr in (
        jax.make_jaxpr(dj.l1)(problem),
        jax.make_jaxpr(dj.iterated_dual)(problem),
        jax.make_jaxpr(jax.grad(value))(jnp.asarray(scene.dst)),
        jax.make_jaxpr(jax.vmap(jax.grad(value)))(jnp.stack([jnp.asarray(scene.dst)] * 2)),
    ):
        assert "callback" not in str(jaxpr)


def test_a_finish_that_gives_up_says_so_and_the_host_entry_point_recovers(monkeypatch):
    """A compiled vertex finish that refuses every point: the trace reports ``finish_failed`` (x is PDHG's), and
    remove_outliers re-solves that problem on the host, certified and equal to the exact backend."""
    from dualoutlier_jax.solvers import traced as traced_module

    real = traced_module.l1_vertex_finish

    def refuse(*args, **kwargs):
        finish = real(*args, **kwargs)
        return finish._replace(ok=jnp.zeros((), bool), reason=dj.FINISH.pivot_cap)

    monkeypatch.setattr(traced_module, "l1_vertex_finish", refuse)
    solver = dj.PDHG(check_every=32)  # settings of its own: a fresh trace, which sees the refusing finish
    removal = jax.device_get(dj.l1(_problem(0), solver))
    assert _is(removal, dj.RESULTS.finish_failed) and removal.iterations > 0
    result = dj.remove_outliers(_problem(0), "l1", solver=solver)
    assert result.certified and "re-solved on the host" in result.message
    np.testing.assert_array_equal(result.inliers, _exact(0, "linf", "l1").inliers)


def test_program_limit_keeps_the_certified_removals():
    problem = _problem(0)
    removal = jax.device_get(dj.iterated_dual(problem, max_programs=3))
    assert removal.status == dj.RESULTS.iteration_limit and int(removal.n_programs) == 3
    check = dj.certify(problem, removal)
    assert check.certificates and all(c.valid for c in check.certificates)
    result = dj.remove_outliers(problem, "iterated-dual", max_programs=3)
    assert result.status == dj.RESULTS.iteration_limit


def test_invalid_input_is_a_status_under_a_trace():
    problem = _problem(0)
    bad = eqx.tree_at(lambda p: p.A, problem, problem.A.at[3, 0, 0].set(jnp.nan))
    assert _is(dj.l1(bad), dj.RESULTS.invalid_input)  # dj.l1 is jitted: the check runs inside the trace


def test_a_block_sparse_problem_is_approximate_and_the_entry_point_goes_to_the_host():
    scene = known_rotation_scene(0, num_cameras=4, num_points=30)
    problem = dj.known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 5.0)
    removal = dj.l1(problem, dj.PDHG(max_iterations=256))
    assert _is(removal, dj.RESULTS.approximate, dj.RESULTS.inliers_not_certified)
    result = dj.remove_outliers(problem, "l1", backend="ipm")
    assert result.certified and result.backend == "ipm"


def test_remove_outliers_checks_its_arguments():
    problem = _problem(0)
    with pytest.raises(ValueError, match="method"):
        dj.remove_outliers(problem, "l2")
    with pytest.raises(ValueError, match="dual_tol"):
        dj.remove_outliers(problem, "l1", dual_tol=1e-3)
    with pytest.raises(ValueError, match="weights"):
        dj.l1(problem, weights=jnp.ones(3))
    with pytest.raises(ValueError, match=r"weights\[7\]"):
        dj.l1(problem, weights=np.where(np.arange(problem.num_measurements) == 7, -1.0, 1.0))
    with pytest.raises(ValueError, match="max_programs"):
        dj.iterated_dual(problem, max_programs=0)
    with pytest.raises(ValueError, match="max_iterations"):
        dj.PDHG(max_iterations=0)
    with pytest.raises(ValueError, match="removal"):
        dj.certify(problem, dj.l1_host(problem))


def test_weighted_l1_matches_the_exact_backend():
    """Algorithm 2's weights change the program (here: five removed measurements made free); the traced run keeps
    what the exact backend's weighted run keeps."""
    problem = _problem(0)
    base = _traced("l1", 0)
    weights = np.ones(problem.num_measurements)
    weights[np.flatnonzero(~base.inliers)[:5]] = 0.0
    weighted = jax.device_get(dj.l1(problem, weights=weights))
    exact = dj.l1_host(problem, "exact", weights=weights)
    np.testing.assert_array_equal(weighted.inliers, exact.inliers)
    assert _is(weighted, dj.RESULTS.certified)
