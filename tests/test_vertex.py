"""The compiled L1 vertex finish (``solvers/finish/compiled_lp.py``) against HiGHS and the host finish on the same rows.

It must never return a wrong answer: whenever ``ok`` is True the value is HiGHS's optimum and the duals
certify it; where it gives up it says why, and the backend falls back to the host method.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

from dualoutlier_jax.problems.fractional import make_problem, stack_problems, unstack_problems, with_norm
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.problems.rows import explicit_program
from dualoutlier_jax.solvers.backend import PDHGBackend
from dualoutlier_jax.solvers.finish.compiled_lp import (
    feasibility_vertex_finish,
    l1_vertex_finish,
    vertex_finish,
    working_set_size,
)
from dualoutlier_jax.solvers.finish.line_search import (
    LONG_STEP_PASSES,
    _first_crossing_all_rows,
    _first_crossing_sorted,
)
from dualoutlier_jax.solvers.operators import rows_per_measurement
from dualoutlier_jax.solvers.pdhg import pdhg_core
from dualoutlier_jax.solvers.settings import PDHG
from dualoutlier_jax.solvers.traced import feasibility_program, l1_program
from dualoutlier_jax.status import FINISH, RESULTS
from dualoutlier_jax.synthetic import paper_homography_scene

pytest.importorskip("highspy")
from dualoutlier_jax.reference.highs_direct import solve_lp_highs  # noqa: E402


def random_problem(seed, m=80, n=4, outliers=8, duplicate=False):
    """Fractional max-norm residuals around a true x with planted outliers (as in test_pdhg)."""
    rng = np.random.default_rng(seed)
    x_true = rng.normal(size=n)
    A = rng.normal(size=(m, 2, n))
    c = 0.05 * rng.normal(size=(m, n))
    den = c @ x_true + 1.0
    b = -(A @ x_true) + 0.01 * rng.uniform(-1, 1, size=(m, 2)) * den[:, None]
    b[:outliers] += rng.normal(size=(outliers, 2)) * 2.0
    d = np.ones(m)
    if duplicate:
        A, b, c, d = (np.concatenate([v, v]) for v in (A, b, c, d))
    return make_problem(A, b, c, d, delta=0.03, norm="linf", kind="test"), x_true


def homography(seed, num_points=150):
    scene = paper_homography_scene(seed, num_points=num_points)
    return homography_problem(scene.src, scene.dst, 5.0)


def rows_and_weights(problem, active, weights):
    ep = explicit_program(problem)
    owner = np.asarray(ep.row_owner)
    u = np.where(np.asarray(active) & np.asarray(problem.mask), np.asarray(weights), 0.0)[owner]
    return ep.G.toarray(), ep.g, u


def highs_value(G, g, u):
    keep = u > 0
    _, value, *_ = solve_lp_highs(sp.csr_matrix(G[keep]), g[keep], u[keep], False, {})
    return value


def pdhg_point(problem, active, weights, tol=1e-3):
    m, r = problem.num_measurements, rows_per_measurement(problem)
    out = pdhg_core(
        problem,
        jnp.asarray(active),
        jnp.asarray(weights),
        jnp.zeros(problem.n),
        jnp.zeros((m, r)),
        tol,
        20000,
        program="l1",
    )
    return np.asarray(out.x)


def check_certified(problem, active, weights, finish):
    """The finish's own certificate, recomputed in numpy on the explicit rows, and HiGHS's value."""
    G, g, u = rows_and_weights(problem, active, weights)
    x, y = np.asarray(finish.x), np.asarray(finish.row_dual).reshape(-1)
    value = float(np.sum(u * np.maximum(0.0, G @ x - g)))
    assert float(finish.value) == pytest.approx(value, rel=1e-12, abs=1e-12)
    assert np.all(y >= 0) and np.all(y <= u)  # dual feasible, zero on inactive rows
    assert np.abs(G.T @ y).max() <= 1e-8 * (1 + np.abs(G).max() * u.max())  # G^T y = 0
    assert float(-g @ y) == pytest.approx(value, rel=1e-9, abs=1e-10)  # zero gap
    assert value == pytest.approx(highs_value(G, g, u), rel=1e-9, abs=1e-10)
    slack = np.where(u > 0, np.maximum(0.0, G @ x - g), 0.0)
    np.testing.assert_allclose(np.asarray(finish.row_slack).reshape(-1), slack, atol=1e-13)


@pytest.mark.parametrize("seed", range(8))
def test_paper_homographies_from_pdhg_points_match_highs(seed):
    problem = homography(seed)
    m = problem.num_measurements
    active, weights = np.ones(m, bool), np.ones(m)
    finish = l1_vertex_finish(problem, active, weights, pdhg_point(problem, active, weights))
    if bool(finish.ok):
        check_certified(problem, active, weights, finish)
    else:
        assert finish.reason != FINISH.none and FINISH[finish.reason]


def test_most_paper_homographies_finish_compiled():
    """The working set and its rounds suffice on most PDHG points (the rest go to the host method)."""
    oks = []
    for seed in range(20, 40):
        problem = homography(seed)
        m = problem.num_measurements
        active, weights = np.ones(m, bool), np.ones(m)
        finish = l1_vertex_finish(problem, active, weights, pdhg_point(problem, active, weights))
        oks.append(bool(finish.ok))
        assert bool(finish.ok) == bool(finish.reason == FINISH.none)
    assert sum(oks) >= 17, oks


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("start", ["truth", "rough", "zero"])
def test_weights_inactive_measurements_and_any_start(seed, start):
    """Random weights, a fifth of the measurements inactive, starts of every quality: when ok, optimal."""
    problem, x_true = random_problem(seed)
    m = problem.num_measurements
    rng = np.random.default_rng(50 + seed)
    active = rng.uniform(size=m) > 0.2
    weights = rng.uniform(0.5, 2.0, m)
    x0 = {"truth": x_true, "rough": x_true + 0.05 * rng.normal(size=x_true.size), "zero": np.zeros(x_true.size)}
    finish = l1_vertex_finish(problem, active, weights, x0[start])
    if start != "zero":
        assert bool(finish.ok), FINISH[finish.reason]
    if bool(finish.ok):
        check_certified(problem, active, weights, finish)


def test_duplicate_rows_are_certified_or_given_up():
    """Every measurement twice: a basis may hold two identical rows (singular); never a wrong answer."""
    problem, x_true = random_problem(3, duplicate=True)
    m = problem.num_measurements
    active, weights = np.ones(m, bool), np.ones(m)
    finish = l1_vertex_finish(problem, active, weights, x_true + 0.01)
    if bool(finish.ok):
        check_certified(problem, active, weights, finish)
    else:
        assert finish.reason == FINISH.degenerate_stall
    solution = PDHGBackend().solve(problem, "l1")  # through the host fallback, which merges duplicates
    assert solution.value == pytest.approx(highs_value(*rows_and_weights(problem, active, weights)), rel=1e-9)


def test_pivot_cap_and_round_cap_give_up_with_a_reason():
    problem = homography(4)
    m = problem.num_measurements
    active, weights = np.ones(m, bool), np.ones(m)
    x0 = pdhg_point(problem, active, weights, tol=0.1)
    full = l1_vertex_finish(problem, active, weights, x0)
    assert bool(full.ok) and int(full.pivots) > problem.n  # it needs pivots beyond the crash
    capped = l1_vertex_finish(problem, active, weights, x0, 0)
    assert not bool(capped.ok) and capped.reason == FINISH.pivot_cap


def test_round_cap_gives_up_with_a_reason():
    """A random problem and start that needs several working sets (found in a seeded search; rows enough that the
    working set is a quarter of them)."""
    for seed in range(6):
        problem, x_true = random_problem(seed, m=700, outliers=70)
        assert working_set_size(4 * problem.num_measurements, problem.n) < 4 * problem.num_measurements
        m = problem.num_measurements
        rng = np.random.default_rng(50 + seed)
        active, weights = rng.uniform(size=m) > 0.2, rng.uniform(0.5, 2.0, m)
        x0 = x_true + 0.05 * rng.normal(size=x_true.size)
        full = l1_vertex_finish(problem, active, weights, x0)
        if bool(full.ok) and int(full.rounds) > 1:
            break
    else:
        pytest.fail("no seed needed more than one working set")
    one_round = l1_vertex_finish(problem, active, weights, x0, 200, 1)
    assert not bool(one_round.ok) and one_round.reason == FINISH.working_sets_exhausted


def test_vmap_over_a_padded_batch_equals_each_problem_alone():
    problems = [homography(seed, num_points=num) for seed, num in zip(range(4), (60, 90, 120, 150))]
    batch = stack_problems(problems)
    m = batch.num_measurements
    actives = np.stack([np.asarray(p.mask) for p in unstack_problems(batch)])
    weights = np.ones((4, m))
    x0 = np.stack([pdhg_point(p, a, w) for p, a, w in zip(unstack_problems(batch), actives, weights)])
    batched = jax.vmap(l1_vertex_finish)(batch, actives, weights, x0)
    for i, member in enumerate(unstack_problems(batch)):
        alone = l1_vertex_finish(member, actives[i], weights[i], x0[i])
        assert bool(batched.ok[i]) == bool(alone.ok)
        np.testing.assert_allclose(np.asarray(batched.x[i]), np.asarray(alone.x), rtol=1e-12, atol=1e-12)
        assert float(batched.value[i]) == pytest.approx(float(alone.value), rel=1e-12)


def test_vmap_lanes_that_give_up_do_not_disturb_the_others():
    """A batch mixing a NaN start, a duplicated problem (stalls) and ordinary lanes: vmap, lax.map and one
    problem at a time agree lane by lane, and every certified lane is HiGHS's optimum."""
    base, x_true = random_problem(21)
    dup, x_dup = random_problem(22, m=40, duplicate=True)
    problems = [base, dup, random_problem(23)[0]]
    batch = stack_problems(problems)
    m = batch.num_measurements
    active = np.stack([np.asarray(p.mask) for p in unstack_problems(batch)])
    weights = np.ones((3, m))
    x0 = np.stack([np.full(base.n, np.nan), x_dup + 0.01, np.zeros(base.n)])
    vmapped = jax.vmap(l1_vertex_finish)(batch, active, weights, x0)
    mapped = jax.lax.map(lambda a: l1_vertex_finish(*a), (batch, active, weights, x0))
    for i, member in enumerate(unstack_problems(batch)):
        alone = l1_vertex_finish(member, active[i], weights[i], x0[i])
        for other in (vmapped, mapped):
            assert bool(other.ok[i]) == bool(alone.ok)
            assert jax.tree_util.tree_map(lambda leaf, i=i: leaf[i], other.reason) == alone.reason
            np.testing.assert_allclose(np.asarray(other.x[i]), np.asarray(alone.x), rtol=1e-12, atol=1e-12)
        if bool(alone.ok):
            check_certified(member, active[i], weights[i], alone)


def test_traced_programs_finish_as_the_host_does():
    """The traced program (PDHG screen and this finish, solvers/traced.py) and the host backend (PDHG and the host
    simplex) reach the same optimum of both LPs."""
    problem = homography(7)
    m = problem.num_measurements
    traced = jax.device_get(l1_program(problem, jnp.ones(m), PDHG()))
    host = PDHGBackend().solve(problem, "l1")
    assert bool(traced.exact) and host.finish == "host"
    assert float(traced.value) == pytest.approx(host.value, rel=1e-9)
    mask = np.asarray(problem.mask)
    feasibility = jax.device_get(feasibility_program(problem, mask, jnp.zeros(problem.n), True, PDHG()))
    assert bool(feasibility.exact)
    assert float(feasibility.value) == pytest.approx(PDHGBackend().solve(problem, "feasibility").value, rel=1e-9)


def test_a_warm_finish_that_gives_up_reports_its_own_reason():
    """A warm-started feasibility program runs no PDHG; where its finish gives up (here: one pivot allowed), the
    status is ``finish_failed`` with the finish's reason (the pivot cap), not PDHG's iteration limit; with pivots
    enough it certifies."""
    problem = homography(0, num_points=300)
    mask = np.asarray(problem.mask)
    x0 = jnp.ones(problem.n)
    capped = jax.device_get(feasibility_program(problem, mask, x0, False, PDHG(warm_finish_pivots=1)))
    assert not bool(capped.exact) and int(capped.iterations) == 0
    assert capped.status == RESULTS.finish_failed and capped.reason == FINISH.pivot_cap
    enough = jax.device_get(feasibility_program(problem, mask, x0, False, PDHG(warm_finish_pivots=1000)))
    assert bool(enough.exact) and enough.status == RESULTS.optimal and enough.reason == FINISH.none


def test_float32_batch_finish_uses_the_float64_weights():
    """The iterations run in float32, the finish in float64 on the caller's weights (not their float32
    rounding): duals within the true weights and the float64 optimum."""
    problems = [homography(seed, num_points=100) for seed in (30, 31)]
    batch = stack_problems(problems)
    m = batch.num_measurements
    weights = np.random.default_rng(5).uniform(0.3, 3.0, (2, m))
    solutions = PDHGBackend(dtype=jnp.float32).solve_batch(batch, "l1", weights=weights)
    for member, w, sol in zip(unstack_problems(batch), weights, solutions):
        assert sol.finish == "host"
        assert np.all(sol.row_dual <= w[:, None])
        reference = PDHGBackend().solve(member, "l1", weights=w)
        assert sol.value == pytest.approx(reference.value, rel=1e-10)


def test_rejects_what_it_cannot_finish():
    problem, _ = random_problem(0)
    m = problem.num_measurements
    with pytest.raises(ValueError, match="linf"):
        l1_vertex_finish(with_norm(problem, "l2"), np.ones(m, bool), np.ones(m), np.zeros(problem.n))
    with pytest.raises(ValueError, match="feasibility"):
        vertex_finish(problem, "linf", np.ones(m, bool), np.ones(m), np.zeros(problem.n))


def test_degenerate_integer_data_stream_is_never_wrong():
    """Small integer coefficients put many rows through one vertex (ties, degenerate pivots). Over a seeded
    stream every certified answer is HiGHS's optimum; the stalls (the host method perturbs, this one does
    not) say so, and the backend's answer, through the host fallback, is HiGHS's optimum too."""
    reasons = []
    for seed in range(12):
        rng = np.random.default_rng(900 + seed)
        m, n = 40, 3
        A = rng.integers(-3, 4, size=(m, 2, n)).astype(float)
        b = rng.integers(-3, 4, size=(m, 2)).astype(float)
        problem = make_problem(A, b, np.zeros((m, n)), np.ones(m), delta=1.0, norm="linf", kind="test")
        active, weights = np.ones(m, bool), np.ones(m)
        finish = l1_vertex_finish(problem, active, weights, rng.integers(-1, 2, size=n).astype(float))
        reasons.append(finish.reason)
        if bool(finish.ok):
            check_certified(problem, active, weights, finish)
        solution = PDHGBackend().solve(problem, "l1")
        assert solution.value == pytest.approx(highs_value(*rows_and_weights(problem, active, weights)), rel=1e-9)
    assert all(bool(r == FINISH.none) or bool(r == FINISH.degenerate_stall) for r in reasons), reasons
    assert any(bool(r == FINISH.none) for r in reasons), reasons


def highs_feasibility_value(G, g, u):
    keep = u > 0
    _, value, *_ = solve_lp_highs(sp.csr_matrix(G[keep]), g[keep], np.ones(1), True, {})
    return value


def check_feasibility_certified(problem, active, finish):
    """Algorithm 1's LP: s* = max(0, max residual) at x equals HiGHS's; the row duals are a vertex
    (at most n + 1 of them), sum to 1, annihilate G and give the value as -g^T y."""
    G, g, u = rows_and_weights(problem, active, np.ones(problem.num_measurements))
    x, y = np.asarray(finish.x), np.asarray(finish.row_dual).reshape(-1)
    value = max(0.0, float(np.max((G @ x - g)[u > 0])))
    assert float(finish.value) == pytest.approx(value, rel=1e-12, abs=1e-12)
    assert value == pytest.approx(highs_feasibility_value(G, g, u), rel=1e-9, abs=1e-10)
    if float(finish.value) > 0:  # (a value at rounding level is reported as 0)
        assert np.all(y >= 0) and np.all(y[u == 0] == 0) and y.sum() == pytest.approx(1.0, rel=1e-12)
        assert np.count_nonzero(y) <= problem.n + 1
        assert np.abs(G.T @ y).max() <= 1e-8 * (1 + np.abs(G).max())
        assert float(-g @ y) == pytest.approx(value, rel=1e-9)
    else:
        assert not y.any()


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("start", ["zero", "rough"])
def test_feasibility_finish_matches_highs(seed, start):
    """The exact-penalty form of min s s.t. G x - g <= s, on paper homographies and random problems with a
    fifth of the measurements inactive, from a zero and a rough start."""
    problem = homography(seed) if seed % 2 == 0 else random_problem(seed)[0]
    m = problem.num_measurements
    active = np.random.default_rng(70 + seed).uniform(size=m) > 0.2
    x0 = np.zeros(problem.n)
    if start == "rough":
        x0 = PDHGBackend().solve(problem, "feasibility", active=active).x
        x0 = x0 + 1e-3 * np.random.default_rng(seed).normal(size=problem.n)
    finish = feasibility_vertex_finish(problem, active, x0)
    assert bool(finish.ok), FINISH[finish.reason]
    check_feasibility_certified(problem, active, finish)


def test_feasibility_finish_of_a_feasible_set_has_value_zero_and_no_duals():
    problem, x_true = random_problem(11, outliers=0)
    m = problem.num_measurements
    finish = feasibility_vertex_finish(problem, np.ones(m, bool), np.zeros(problem.n))
    assert bool(finish.ok) and float(finish.value) == 0.0
    check_feasibility_certified(problem, np.ones(m, bool), finish)


def test_vmapped_feasibility_finish_equals_the_single_one():
    problems = [homography(seed, num_points=num) for seed, num in zip(range(20, 23), (80, 100, 120))]
    batch = stack_problems(problems)
    active = np.stack([np.asarray(p.mask) for p in unstack_problems(batch)])
    x0 = np.zeros((3, batch.n))
    vmapped = jax.vmap(feasibility_vertex_finish)(batch, active, x0)
    for i, member in enumerate(unstack_problems(batch)):
        alone = feasibility_vertex_finish(member, active[i], x0[i])
        assert bool(vmapped.ok[i]) and bool(alone.ok)
        assert float(vmapped.value[i]) == pytest.approx(float(alone.value), rel=1e-12)
        assert float(alone.value) == pytest.approx(PDHGBackend().solve(member, "feasibility").value, rel=1e-9)


@pytest.mark.parametrize("crossings", [1, 5, LONG_STEP_PASSES + 20, "none"])
def test_the_all_rows_line_search_equals_the_sort(crossings):
    """The line search on every row takes breakpoints one at a time up to ``LONG_STEP_PASSES`` and sorts beyond;
    either way the breakpoint (and whether one stops the line) is the sort's."""
    rng = np.random.default_rng(11)
    ahead = rng.uniform(0.0, 10.0, 3000)
    ahead[rng.uniform(size=3000) < 0.3] = np.inf
    weight = np.where(np.isfinite(ahead), rng.uniform(0.5, 1.5, 3000), 0.0)
    order = np.argsort(ahead, kind="stable")
    needed = weight[order].sum() + 1.0 if crossings == "none" else weight[order][:crossings].sum() - 0.25
    args = (jnp.asarray(-needed), jnp.asarray(ahead), jnp.asarray(weight))
    passes = jax.device_get(jax.jit(_first_crossing_all_rows)(*args))
    sort = jax.device_get(jax.jit(_first_crossing_sorted)(*args))
    assert bool(passes[2]) == bool(sort[2]) == (crossings != "none")
    assert int(passes[1]) == int(sort[1]) and float(passes[0]) == float(sort[0])
    if crossings != "none":
        assert int(sort[1]) == order[crossings - 1]
