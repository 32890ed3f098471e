"""The PDHG backend against the exact backend (cvxpy + HiGHS / Clarabel) on the same Problem."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dualoutlier_jax.algorithms import iterated_dual_host
from dualoutlier_jax.problems.fractional import make_problem, stack_problems, with_norm
from dualoutlier_jax.problems.rows import explicit_program
from dualoutlier_jax.solvers.backend import PDHGBackend
from dualoutlier_jax.solvers.certificates import certify_infeasible
from dualoutlier_jax.solvers.operators import adjoint, build_operator, forward, operator_norm
from dualoutlier_jax.solvers.pdhg import pdhg_core
from dualoutlier_jax.solvers.sets import project_capped_simplex, project_coupled_simplex_soc
from dualoutlier_jax.status import RESULTS

pytest.importorskip("cvxpy")
from dualoutlier_jax.reference import ExactBackend  # noqa: E402

EXACT = ExactBackend()
PDHG = PDHGBackend()


def random_problem(seed, m=60, n=4, outliers=6, norm="linf", delta=0.03, noise=0.01, duplicate=False, unused=0):
    """Fractional residuals ``||A_i x + b_i|| / (c_i^T x + 1)`` around a true x with planted outliers.

    ``duplicate`` repeats every measurement (degenerate LP); ``unused`` appends columns no row touches
    (rank-deficient G).
    """
    rng = np.random.default_rng(seed)
    x_true = rng.normal(size=n)
    A = rng.normal(size=(m, 2, n))
    c = 0.05 * rng.normal(size=(m, n))
    den = c @ x_true + 1.0
    b = -(A @ x_true) + noise * rng.uniform(-1, 1, size=(m, 2)) * den[:, None]
    b[:outliers] += rng.normal(size=(outliers, 2)) * 2.0
    d = np.ones(m)
    if duplicate:
        A, b, c, d = (np.concatenate([v, v]) for v in (A, b, c, d))
    if unused:
        A = np.concatenate([A, np.zeros(A.shape[:2] + (unused,))], axis=2)
        c = np.concatenate([c, np.zeros((c.shape[0], unused))], axis=1)
    return make_problem(A, b, c, d, delta=delta, norm=norm, kind="test")


def sparse_problem(seed, m=40, n=9, q=3, outliers=4):
    """Each measurement touches ``q`` of ``n`` columns (``cols`` given): exercises the gather/scatter."""
    rng = np.random.default_rng(seed)
    x_true = rng.normal(size=n)
    cols = np.stack([rng.choice(n, q, replace=False) for _ in range(m)])
    A = rng.normal(size=(m, 2, q))
    c = 0.05 * rng.normal(size=(m, q))
    den = np.sum(c * x_true[cols], axis=1) + 1.0
    b = -np.einsum("mkq,mq->mk", A, x_true[cols]) + 0.01 * rng.uniform(-1, 1, (m, 2)) * den[:, None]
    b[:outliers] += 2.0 * rng.normal(size=(outliers, 2))
    return make_problem(A, b, c, np.ones(m), delta=0.03, norm="linf", kind="test", cols=cols, n=n)


def homography(seed=0, num_points=150, norm="linf"):
    from dualoutlier_jax.problems.homography import homography_problem
    from dualoutlier_jax.synthetic import paper_homography_scene

    scene = paper_homography_scene(seed, num_points=num_points)
    return homography_problem(scene.src, scene.dst, 5.0, norm)


def assert_value_close(pdhg, exact):
    if abs(exact.value) < 1e-9:
        assert abs(pdhg.value) <= 1e-9
    else:
        assert pdhg.value == pytest.approx(exact.value, rel=1e-6)


def removed(problem, solution, threshold=1e-7):
    return np.asarray(problem.mask) & (solution.measurement_slack > threshold * float(problem.delta))


def support(solution, active=None):
    mass = solution.measurement_dual if active is None else solution.measurement_dual * active
    return mass > 1e-7 * mass.sum()


def check_against_exact(problem, program, active=None):
    exact = EXACT.solve(problem, program, active=active)
    pdhg = PDHG.solve(problem, program, active=active)
    assert pdhg.status == RESULTS.optimal, pdhg.message
    assert_value_close(pdhg, exact)
    if program == "l1":
        # Clarabel (interior point) leaves boundary cones with slacks near 1e-7 delta; HiGHS is exact.
        threshold = 1e-7 if problem.norm == "linf" else 1e-5
        assert np.mean(removed(problem, pdhg, threshold) == removed(problem, exact, threshold)) >= 0.999
    elif pdhg.value > 1e-9:
        assert support(pdhg).sum() <= problem.n + 1
        cert = certify_infeasible(problem, support(pdhg), pdhg)
        assert cert.valid, cert.message
        assert cert.lower_bound == pytest.approx(pdhg.value, rel=1e-6)
    return pdhg, exact


@pytest.mark.parametrize("program", ["feasibility", "l1"])
@pytest.mark.parametrize("seed", range(3))
def test_random_infeasible_matches_exact(program, seed):
    pdhg, exact = check_against_exact(random_problem(seed), program)
    assert exact.value > 1e-6


@pytest.mark.parametrize("program", ["feasibility", "l1"])
def test_random_feasible_has_value_zero(program):
    problem = random_problem(7, outliers=0)
    pdhg, exact = check_against_exact(problem, program)
    assert abs(exact.value) < 1e-9
    assert np.all(pdhg.row_dual == 0.0)
    assert np.all(pdhg.row_slack <= 1e-9 * float(problem.delta))


@pytest.mark.parametrize("program", ["feasibility", "l1"])
@pytest.mark.parametrize("kind", ["duplicate", "unused"])
def test_degenerate_matches_exact(program, kind):
    problem = random_problem(
        3, m=30 if kind == "duplicate" else 60, duplicate=kind == "duplicate", unused=2 if kind == "unused" else 0
    )
    check_against_exact(problem, program)


@pytest.mark.parametrize("program", ["feasibility", "l1"])
def test_sparse_problem_matches_exact(program):
    check_against_exact(sparse_problem(0), program)


def test_sparse_operator_matches_explicit_rows():
    problem = sparse_problem(1)
    op = build_operator(
        problem, jnp.ones(problem.num_measurements, bool), jnp.ones(problem.num_measurements), scaled=False
    )
    ep = explicit_program(problem)
    G = ep.G.toarray()
    x = np.random.default_rng(0).normal(size=problem.n)
    gx, _, _ = forward(problem, op, jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(gx).reshape(-1), G @ x - ep.g, atol=1e-12)
    y = np.random.default_rng(1).uniform(size=G.shape[0])
    m = problem.num_measurements
    back = adjoint(problem, op, jnp.asarray(y.reshape(m, -1)), jnp.zeros(m), jnp.zeros((m, 0)))
    np.testing.assert_allclose(np.asarray(back), G.T @ y, atol=1e-12)
    assert float(operator_norm(problem, op)) == pytest.approx(np.linalg.norm(G, 2), rel=0.02)


@pytest.mark.parametrize("norm", ["linf", "l2"])
@pytest.mark.parametrize("kind", ["dense", "sparse"])
def test_operator_norm_small_gram_equals_matrix_free_power_iteration(norm, kind):
    """For small n the power iteration runs on the formed n x n K^T K; it must give the matrix-free value."""
    problem = with_norm(random_problem(4) if kind == "dense" else sparse_problem(4), norm)
    m = problem.num_measurements
    op = build_operator(problem, jnp.ones(m, bool), jnp.ones(m))
    gram = float(operator_norm(problem, op))
    matrix_free = float(operator_norm(problem, op, gram_max_n=0))
    assert gram == pytest.approx(matrix_free, rel=1e-12)


@pytest.mark.parametrize("program", ["feasibility", "l1"])
def test_warm_start_finish_skips_pdhg_and_matches_a_cold_solve(program):
    """Algorithm 1's chain: the next program from the previous solution is finished from the warm start
    alone (no PDHG iterations), with the cold solve's value; warm_finish_pivots=0 runs PDHG as before."""
    problem = random_problem(5)
    first = PDHG.solve(problem, program)
    active = np.ones(problem.num_measurements, bool)
    active[np.argsort(-np.asarray(first.measurement_slack))[:3]] = False
    cold = PDHG.solve(problem, program, active=active)
    warm = PDHG.solve(problem, program, active=active, warm_start=first)
    assert warm.status == RESULTS.optimal and warm.iterations == 0
    assert "from the warm start" in warm.message
    assert warm.value == pytest.approx(cold.value, rel=1e-9, abs=1e-12)
    no_shortcut = dataclasses.replace(PDHG, warm_finish_pivots=0).solve(
        problem, program, active=active, warm_start=first
    )
    assert no_shortcut.iterations > 0 and no_shortcut.value == pytest.approx(cold.value, rel=1e-9, abs=1e-12)
    with pytest.raises(ValueError, match="warm_finish_pivots"):
        PDHGBackend(warm_finish_pivots=-1)


@pytest.mark.parametrize("program", ["feasibility", "l1"])
def test_active_subset_has_zero_duals_outside(program):
    problem = random_problem(4)
    active = np.arange(problem.num_measurements) % 3 != 0
    pdhg, _ = check_against_exact(problem, program, active=active)
    assert np.all(pdhg.row_dual[~active] == 0.0)
    assert np.all(pdhg.row_slack[~active] == 0.0)


def test_weights_in_l1():
    problem = random_problem(5)
    weights = np.random.default_rng(0).uniform(0.5, 2.0, problem.num_measurements)
    exact = EXACT.solve(problem, "l1", weights=weights)
    pdhg = PDHG.solve(problem, "l1", weights=weights)
    assert_value_close(pdhg, exact)
    assert np.all(pdhg.row_dual <= weights[:, None] + 1e-12)


@pytest.mark.parametrize("program", ["feasibility", "l1"])
def test_homography_matches_exact(program):
    problem = homography()
    pdhg, exact = check_against_exact(problem, program)
    assert exact.value > 0


def test_iterated_dual_with_pdhg_is_certified_and_respects_lemma1():
    problem = homography(1, num_points=100)
    result = iterated_dual_host(problem, PDHG)
    assert result.status == RESULTS.certified, result.message
    assert all(1 <= len(r) <= problem.n + 1 for r in result.removed_per_iteration)
    assert all(c.valid for c in result.certificates)
    reference = iterated_dual_host(problem, EXACT)
    assert result.n_solves == reference.n_solves
    assert np.mean(result.inliers == reference.inliers) >= 0.99


@pytest.mark.parametrize("mode", ["vmap", "map"])
@pytest.mark.parametrize("program", ["feasibility", "l1"])
def test_padding_invariance_of_solve_batch(program, mode):
    problems = [random_problem(s, m=m) for s, m in ((0, 40), (1, 60), (2, 60))]
    batch = stack_problems(problems)
    batched = dataclasses.replace(PDHG, batch_mode=mode).solve_batch(batch, program)
    for problem, got in zip(problems, batched):
        alone = PDHG.solve(problem, program)
        m = problem.num_measurements
        assert got.status == RESULTS.optimal
        assert got.value == pytest.approx(alone.value, rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(got.x, alone.x, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(got.row_dual[:m], alone.row_dual, atol=1e-9)
        assert np.all(got.row_dual[m:] == 0.0)


def test_vmapped_core_statuses_and_iteration_counts():
    problems = [random_problem(s, m=40) for s in range(3)]
    batch = stack_problems(problems)
    B, m = 3, 40
    core = jax.vmap(lambda p, a, w, x, y: pdhg_core(p, a, w, x, y, 1e-6, 20000, program="l1"))
    out = core(batch, jnp.ones((B, m), bool), jnp.ones((B, m)), jnp.zeros((B, 4)), jnp.zeros((B, m, 4)))
    assert np.all(out.status == RESULTS.optimal)
    assert np.all(np.asarray(out.iterations) % 64 == 0)
    for i, problem in enumerate(problems):
        exact = EXACT.solve(problem, "l1")
        assert float(out.primal[i]) == pytest.approx(exact.value, rel=1e-4)


def test_iteration_limit_status_without_finish():
    backend = PDHGBackend(finish=False, tol=1e-14, max_iterations=128)
    solution = backend.solve(random_problem(0), "feasibility")
    assert solution.status == RESULTS.iteration_limit
    assert solution.iterations == 128


@pytest.mark.parametrize("program", ["feasibility", "l1"])
def test_l2_socp_matches_exact(program):
    problem = with_norm(random_problem(2, m=40), "l2")
    pdhg, exact = check_against_exact(problem, program)
    assert "exact KKT finish" in pdhg.message
    assert ("cut LPs" in pdhg.message) == (program == "feasibility")
    if program == "feasibility":
        np.testing.assert_allclose(pdhg.cone_z, exact.cone_z, atol=1e-6)
        np.testing.assert_allclose(pdhg.cone_w, exact.cone_w, atol=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_l2_warm_feasibility_by_cuts_skips_pdhg_and_matches_exact(seed):
    """Algorithm 1's SOCP chain: the next feasibility program from the previous solution is solved from the
    warm start's x alone by cut LPs and Newton (no PDHG iterations), with Clarabel's value and a certified
    support; socp_cut_rounds=0 runs PDHG and its Newton finish instead, to the same value."""
    problem = homography(seed, num_points=120, norm="l2")
    first = PDHG.solve(problem, "feasibility")
    active = np.asarray(problem.mask, bool) & ~support(first)
    warm = PDHG.solve(problem, "feasibility", active=active, warm_start=first)
    exact = EXACT.solve(problem, "feasibility", active=active)
    assert warm.status == RESULTS.optimal and warm.iterations == 0, warm.message
    assert "from the warm start" in warm.message and "cut LPs" in warm.message
    assert_value_close(warm, exact)
    if warm.value > 1e-9:
        assert support(warm, active).sum() <= problem.n + 1
        cert = certify_infeasible(problem, support(warm, active), warm)
        assert cert.valid, cert.message
    by_pdhg = dataclasses.replace(PDHG, socp_cut_rounds=0).solve(
        problem, "feasibility", active=active, warm_start=first
    )
    assert by_pdhg.iterations > 0 and by_pdhg.value == pytest.approx(warm.value, rel=1e-9, abs=1e-12)
    with pytest.raises(ValueError, match="socp_cut_rounds"):
        PDHGBackend(socp_cut_rounds=-1)


def test_l2_feasibility_falls_back_to_newton_from_the_pdhg_duals(monkeypatch):
    """Where the cut LPs fail, the feasibility SOCP is finished by Newton from PDHG's cone duals (PDHG going on
    to socp_screen_tol's accuracy if the rough screen's duals do not do), to Clarabel's value."""
    import dualoutlier_jax.solvers.finish.host as finish_module

    problem = with_norm(random_problem(2, m=40), "l2")
    exact = EXACT.solve(problem, "feasibility")

    def failing(A, b, c, d, delta, x0, *args, **kwargs):
        M, k = b.shape
        return x0, np.nan, np.zeros(M), np.zeros((M, k)), False, "cut LPs failed (test)"

    monkeypatch.setattr(finish_module, "socp_feasibility_by_cuts", failing)
    sol = PDHG.solve(problem, "feasibility")
    assert sol.status == RESULTS.optimal, sol.message
    assert "exact KKT finish" in sol.message and "cut LPs failed (test); Newton from PDHG's duals" in sol.message
    assert_value_close(sol, exact)


def test_l2_without_finish_reaches_tolerance():
    problem = with_norm(random_problem(2, m=40), "l2")
    exact = EXACT.solve(problem, "l1")
    pdhg = PDHGBackend(finish=False).solve(problem, "l1")
    assert pdhg.status == RESULTS.optimal, pdhg.message
    assert pdhg.value == pytest.approx(exact.value, rel=1e-6)


def test_iterated_dual_l2_with_pdhg():
    problem = homography(2, num_points=60, norm="l2")
    result = iterated_dual_host(problem, PDHG)
    assert result.status == RESULTS.certified, result.message
    assert all(1 <= len(r) <= problem.n + 1 for r in result.removed_per_iteration)
    assert all(c.valid for c in result.certificates)


@pytest.mark.parametrize("seed,cut_rounds", [(24, 8), (87, 8), (24, 0)])
def test_iterated_dual_l2_with_pdhg_matches_exact_on_paper_scenes(seed, cut_rounds):
    """Paper Table 1 scenes whose SOCP feasibility finish used to fail (seed 24: more than n + 1 tight cones
    left a primal-dual gap; seed 87: adding every violated cone at once made the support diverge), so the
    run stopped uncertified. Now the whole removal path is the exact one, with the warm programs solved by
    cut LPs (the default) or by PDHG and its Newton finish (``socp_cut_rounds=0``)."""
    problem = homography(seed, num_points=600, norm="l2")
    pdhg = iterated_dual_host(problem, dataclasses.replace(PDHG, socp_cut_rounds=cut_rounds))
    exact = iterated_dual_host(problem, EXACT)
    assert pdhg.status == RESULTS.certified, pdhg.message
    assert pdhg.n_solves == exact.n_solves
    np.testing.assert_array_equal(pdhg.inliers, exact.inliers)


def test_capped_simplex_projection_matches_sorting():
    rng = np.random.default_rng(0)
    for scale in (0.01, 1.0, 10.0):
        v = rng.normal(size=50) * scale
        ok = rng.uniform(size=50) > 0.2
        got = np.asarray(project_capped_simplex(jnp.asarray(v), jnp.asarray(ok)))
        w = np.where(ok, v, -np.inf)
        if np.maximum(w, 0).sum() <= 1:
            expected = np.maximum(w, 0)
        else:
            u = np.sort(w[ok])[::-1]
            css = np.cumsum(u)
            rho = np.nonzero(u - (css - 1) / np.arange(1, u.size + 1) > 0)[0][-1]
            expected = np.maximum(w - (css[rho] - 1) / (rho + 1), 0)
        np.testing.assert_allclose(got, expected, atol=1e-12)


def test_coupled_projection_is_the_euclidean_projection():
    cp = pytest.importorskip("cvxpy")
    rng = np.random.default_rng(1)
    y0, z0, w0 = rng.normal(size=6), rng.normal(size=4), rng.normal(size=(4, 2))
    y, z, w = (
        np.asarray(a)
        for a in project_coupled_simplex_soc(
            jnp.asarray(y0), jnp.ones(6, bool), jnp.asarray(z0), jnp.asarray(w0), jnp.ones(4, bool)
        )
    )
    Y, Z, W = cp.Variable(6), cp.Variable(4), cp.Variable((4, 2))
    cons = [Y >= 0, cp.sum(Y) + cp.sum(Z) <= 1] + [cp.SOC(Z[i], W[i]) for i in range(4)]
    cp.Problem(cp.Minimize(cp.sum_squares(Y - y0) + cp.sum_squares(Z - z0) + cp.sum_squares(W - w0)), cons).solve(
        solver="CLARABEL"
    )
    np.testing.assert_allclose(y, Y.value, atol=1e-6)
    np.testing.assert_allclose(z, Z.value, atol=1e-6)
    np.testing.assert_allclose(w, W.value, atol=1e-6)


@pytest.mark.parametrize("program", ["feasibility", "l1"])
def test_sparse_l2_matches_exact(program):
    pdhg, _ = check_against_exact(with_norm(sparse_problem(2), "l2"), program)
    assert "exact KKT finish" in pdhg.message


def test_host_backend_keeps_its_own_defaults_unless_the_settings_name_others():
    """``screen_tol`` and ``warm_finish_pivots`` default to ``None``, each path's own default (PATH_DEFAULTS); a value
    the caller set is passed on as it is, even one equal to the other path's default (it used to be replaced)."""
    from dualoutlier_jax.solvers.backend import HOST_SCREEN_TOL, HOST_WARM_FINISH_PIVOTS
    from dualoutlier_jax.solvers.settings import PATH_DEFAULTS, resolved
    from dualoutlier_jax.solvers.settings import PDHG as Settings

    traced = PATH_DEFAULTS["traced"]
    assert traced["screen_tol"] != HOST_SCREEN_TOL and traced["warm_finish_pivots"] != HOST_WARM_FINISH_PIVOTS
    assert (Settings().screen_tol, Settings().warm_finish_pivots) == (None, None)
    on_trace = resolved(Settings(), "traced")
    assert (on_trace.screen_tol, on_trace.warm_finish_pivots) == (traced["screen_tol"], traced["warm_finish_pivots"])
    plain = PDHGBackend()
    assert (plain.screen_tol, plain.warm_finish_pivots) == (HOST_SCREEN_TOL, HOST_WARM_FINISH_PIVOTS)
    derived = PDHGBackend.from_settings(Settings())
    assert (derived.screen_tol, derived.warm_finish_pivots) == (HOST_SCREEN_TOL, HOST_WARM_FINISH_PIVOTS)
    named = PDHGBackend.from_settings(Settings(screen_tol=0.05, warm_finish_pivots=6, tol=1e-7))
    assert (named.screen_tol, named.warm_finish_pivots, named.tol) == (0.05, 6, 1e-7)
    explicit = Settings(screen_tol=traced["screen_tol"], warm_finish_pivots=traced["warm_finish_pivots"])
    kept = PDHGBackend.from_settings(explicit)
    assert (kept.screen_tol, kept.warm_finish_pivots) == (traced["screen_tol"], traced["warm_finish_pivots"])
    assert resolved(Settings(screen_tol=HOST_SCREEN_TOL), "traced").screen_tol == HOST_SCREEN_TOL


@pytest.mark.parametrize(
    "field, value",
    [
        ("tol", -1.0),
        ("screen_tol", float("nan")),
        ("max_iterations", 0),
        ("warm_finish_pivots", -1),
        ("batch_mode", "loop"),
    ],
)
def test_settings_validated_once_with_one_message_per_field(field, value):
    """PDHG and the host backend share one validation: the same rule and message for each shared field."""
    from dualoutlier_jax.solvers.settings import PDHG as Settings

    messages = []
    for owner in (Settings, PDHGBackend):
        with pytest.raises(ValueError, match=f"{owner.__name__}.{field} must be") as error:
            owner(**{field: value})
        messages.append(str(error.value).split(".", 1)[1])
    assert messages[0] == messages[1]
