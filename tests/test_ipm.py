"""The sparse interior-point backend (``backend="ipm"``): the standard-form method against HiGHS, both programs
against the exact backend on the same rows, both algorithms certified, and errors (the dinosaur: test_rcs.py)."""

import numpy as np
import pytest
import scipy.optimize
import scipy.sparse as sp

from dualoutlier_jax.algorithms import iterated_dual_host, l1_host, resolve_backend
from dualoutlier_jax.algorithms.support import certified_support
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.problems.triangulation import triangulation_problem
from dualoutlier_jax.solvers.certificates import certify_infeasible
from dualoutlier_jax.solvers.ipm import IPMBackend, solve_standard_form
from dualoutlier_jax.solvers.standard_form import PROGRESS_WINDOW, STALL_WINDOW, stalled
from dualoutlier_jax.status import RESULTS
from dualoutlier_jax.synthetic import paper_homography_scene, triangulation_scene

pytest.importorskip("cvxpy")
pytest.importorskip("highspy")
from dualoutlier_jax.reference import ExactBackend  # noqa: E402


def relative(a, b):
    return abs(a - b) / (1.0 + abs(b))


@pytest.fixture(scope="module")
def homography():
    scene = paper_homography_scene(0, num_points=120)
    return homography_problem(scene.src, scene.dst, 5.0)


@pytest.fixture(scope="module")
def triangulation():
    scene = triangulation_scene(2, num_cameras=25)
    return triangulation_problem(scene.cameras, scene.points, 5.0)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("bounded", [True, False])
def test_standard_form_matches_highs(seed, bounded):
    """min c^T y s.t. A y = b, 0 <= y <= u on random feasible, bounded LPs."""
    rng = np.random.default_rng(seed)
    m, N = 12, 40
    A = sp.random(m, N, density=0.4, random_state=seed, format="csr") + sp.eye(m, N, format="csr")
    y_feasible = rng.uniform(0.1, 0.9, N)
    b = A @ y_feasible
    c = rng.normal(size=N) + (0.0 if bounded else 2.0)  # unbounded y needs c with a bounded minimum
    upper = np.ones(N) if bounded else np.full(N, np.inf)
    if not bounded:
        c = np.abs(c)
    ours = solve_standard_form(A, b, c, upper)
    ref = scipy.optimize.linprog(c, A_eq=A.toarray(), b_eq=b, bounds=list(zip(np.zeros(N), upper)), method="highs")
    assert ours.status == RESULTS.optimal, ours.message
    assert relative(c @ ours.y, ref.fun) <= 1e-8
    assert np.abs(A @ ours.y - b).max() <= 1e-8
    assert ours.y.min() >= 0 and np.all(ours.y <= upper)


@pytest.mark.parametrize("program", ["l1", "feasibility"])
@pytest.mark.parametrize("case", ["sfm_problem", "homography", "triangulation"])
def test_programs_match_exact(case, program, request):
    problem = request.getfixturevalue(case)
    ours = IPMBackend().solve(problem, program)
    ref = ExactBackend().solve(problem, program)
    assert ours.status == RESULTS.optimal, ours.message
    assert relative(ours.value, ref.value) <= 1e-6
    if program == "l1":
        tol = 1e-6 * float(problem.delta)
        agree = np.mean((ours.measurement_slack > tol) == (ref.measurement_slack > tol))
        assert agree >= 0.999
        assert np.all(ours.row_dual >= 0) and np.all(ours.row_dual <= 1.0)
    else:
        assert ours.measurement_dual.sum() == pytest.approx(1.0, abs=1e-6)  # s* > 0: the simplex cap is tight


def test_weights_active_and_slack_lower_match_exact(sfm_problem):
    rng = np.random.default_rng(3)
    m = sfm_problem.num_measurements
    weights = rng.uniform(0.2, 2.0, m)
    active = rng.uniform(size=m) > 0.2
    ours = IPMBackend().solve(sfm_problem, "l1", weights=weights, active=active)
    ref = ExactBackend().solve(sfm_problem, "l1", weights=weights, active=active)
    assert relative(ours.value, ref.value) <= 1e-6
    assert np.all(ours.row_dual[~active] == 0) and np.all(ours.row_slack[~active] == 0)
    assert np.all(ours.row_dual <= weights[:, None] + 1e-12)
    lower = -float(sfm_problem.delta)
    assert ours.status == RESULTS.optimal, ours.message
    for lower in (-float(sfm_problem.delta), -1e4):  # a large |L| must not loosen the accuracy
        ours = IPMBackend().solve(sfm_problem, "feasibility", active=active, slack_lower=lower)
        ref = ExactBackend().solve(sfm_problem, "feasibility", active=active, slack_lower=lower)
        assert ours.status == RESULTS.optimal, ours.message
        assert abs(ours.value - ref.value) <= 1e-8 * (1 + abs(ref.value - lower))


def test_unused_columns_are_left_at_zero(sfm_problem):
    """Deactivating every observation of a point leaves its three columns out of the program (no singular
    normal matrix); they come back as 0."""
    scene_points = np.asarray(sfm_problem.cols)[:, 0] // 3
    active = scene_points != 0
    solution = IPMBackend().solve(sfm_problem, "l1", active=active)
    assert solution.status == RESULTS.optimal, solution.message
    np.testing.assert_array_equal(solution.x[:3], 0.0)


@pytest.mark.parametrize("case", ["sfm_problem", "homography"])
def test_algorithms_certified_like_exact(case, request):
    problem = request.getfixturevalue(case)
    for run in (l1_host, iterated_dual_host):
        ours = run(problem, "ipm")
        ref = run(problem, "exact")
        assert ours.status == RESULTS.certified, ours.message
        assert ours.backend == "ipm"
        assert all(c.valid for c in ours.certificates)
        assert ours.max_inlier_residual <= ours.delta * (1 + 1e-6)
        assert abs(int(ours.inliers.sum()) - int(ref.inliers.sum())) <= max(1, 0.01 * ref.inliers.sum())
        if run is iterated_dual_host:
            assert all(1 <= len(r) <= problem.n + 1 for r in ours.removed_per_iteration)


def test_certified_support_resolves_on_the_support_alone(sfm_problem):
    """Interior-point duals are positive off the support; dropping them leaves an equality residual that the
    certificate rejects, and a smaller threshold names every measurement. The program on the support alone
    has no such residual and certifies the set."""
    active = np.asarray(sfm_problem.mask, bool).copy()
    solution = IPMBackend().solve(sfm_problem, "feasibility")
    assert solution.interior_duals
    mass = solution.measurement_dual
    support = mass > 1e-6 * mass.sum()
    rng = np.random.default_rng(0)
    noise = np.where(support[:, None], 0.0, 1e-6 * rng.uniform(size=solution.row_dual.shape))
    noisy = solution._replace(row_dual=solution.row_dual + noise)
    # A threshold just above the smallest supported mass drops one genuine member: the rest lose the dual
    # equality G^T y = 0, although (as the resolve shows) they are still infeasible on their own.
    share = np.sort(mass[support] / mass.sum())
    dual_tol = float(np.sqrt(share[0] * share[1]))
    support = mass > dual_tol * mass.sum()
    assert not certify_infeasible(sfm_problem, support, noisy).valid
    calls = []

    def resolve(subset):
        calls.append(subset.copy())
        return IPMBackend().solve(sfm_problem, "feasibility", active=subset)

    found, certificate = certified_support(sfm_problem, noisy, active, dual_tol, resolve=resolve)
    assert certificate.valid and certificate.lower_bound > 0
    assert len(calls) == 1 and np.array_equal(calls[0], support)
    assert found.any() and not np.any(found & ~support)  # the set's own support, within it
    # Read as vertex duals, every threshold (1e-12 too) is tried with the whole program's duals before any
    # resolve, and the 1e-12 set, noise and all, is certified: most of the measurements at once.
    calls.clear()
    whole, certificate = certified_support(
        sfm_problem, noisy._replace(interior_duals=False), active, dual_tol, resolve=resolve
    )
    assert certificate.valid and whole.sum() > 2 * support.sum() and not calls


def test_iteration_limit_is_reported(homography):
    solution = IPMBackend(max_iterations=2).solve(homography, "l1")
    assert solution.status == RESULTS.iteration_limit
    assert "2 interior-point iterations" in solution.message
    result = l1_host(homography, IPMBackend(max_iterations=2))
    assert result.status == RESULTS.solver_failed
    assert "iteration_limit" in result.message


def test_resolve_backend_by_name():
    assert isinstance(resolve_backend("ipm"), IPMBackend)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"tol": 0.0}, "tol"),
        ({"tol": 1e-8, "acceptable_tol": 1e-9}, "acceptable_tol"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"max_iterations": 2.5}, "max_iterations"),
        ({"regularisation": 1.0}, "regularisation"),
    ],
)
def test_bad_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        IPMBackend(**kwargs)


def test_bad_input(homography, sfm_problem):
    backend = IPMBackend()
    scene = paper_homography_scene(0, num_points=20)
    with pytest.raises(ValueError, match="norm"):
        backend.solve(homography_problem(scene.src, scene.dst, 5.0, norm="l2"), "l1")
    with pytest.raises(ValueError, match="program"):
        backend.solve(homography, "socp")
    with pytest.raises(ValueError, match="weights"):
        backend.solve(homography, "l1", weights=-np.ones(homography.num_measurements))
    with pytest.raises(ValueError, match="slack_lower"):
        backend.solve(homography, "feasibility", slack_lower=1.0)
    with pytest.raises(ValueError, match="empty"):
        backend.solve(homography, "l1", active=np.zeros(homography.num_measurements, bool))


# The dinosaur's two algorithms on ipm, certified: tests/test_rcs.py::test_dinosaur_matches_ipm runs them once for
# both backends (each run of ipm's Algorithm 1 there takes about 35 s).


def test_zero_weights_leave_the_l1_program(homography):
    """A weight of 0 gives its rows the dual box [0, 0]: they leave the program and cost nothing, as in the
    exact backend; all weights 0 is a program with value 0."""
    m = homography.num_measurements
    weights = np.ones(m)
    weights[::3] = 0.0
    ours = IPMBackend().solve(homography, "l1", weights=weights)
    ref = ExactBackend().solve(homography, "l1", weights=weights)
    assert ours.status == RESULTS.optimal, ours.message
    assert relative(ours.value, ref.value) <= 1e-6
    assert np.all(ours.row_dual[::3] == 0)
    nothing = IPMBackend().solve(homography, "l1", weights=np.zeros(m))
    assert nothing.status == RESULTS.optimal and nothing.value == 0.0


def test_standard_form_refuses_a_zero_upper_bound():
    A = sp.csr_matrix(np.array([[1.0, -1.0, 1.0, -1.0]]))
    with pytest.raises(ValueError, match="upper"):
        solve_standard_form(A, np.zeros(1), np.ones(4), np.array([1.0, 1.0, 0.0, 1.0]))


def test_degenerate_program_near_gamma_star_takes_the_cautious_pass(sfm_problem):
    """Just below the min-max residual gamma* the feasibility program has a tiny s* and is nearly degenerate:
    the long-step pass stalls, the cautious pass solves it, and the message says so."""
    from dualoutlier_jax.algorithms.linf import _at_level

    exact = ExactBackend()
    lo, hi = float(sfm_problem.delta), 10.0 * float(sfm_problem.delta)
    for _ in range(60):  # gamma* by bisection on the exact backend
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if exact.solve(_at_level(sfm_problem, mid), "feasibility").value > 1e-13 else (lo, mid)
    level = _at_level(sfm_problem, hi * (1 - 1e-6))
    ours = IPMBackend().solve(level, "feasibility")
    ref = exact.solve(level, "feasibility")
    assert ours.status == RESULTS.optimal, ours.message
    assert "cautious pass" in ours.message and "stalled" in ours.message
    assert abs(ours.value - ref.value) <= 1e-9
    assert IPMBackend(acceptable_tol=1e-10, max_iterations=20).solve(level, "feasibility").status != RESULTS.optimal


def test_certification_solves_in_the_json(sfm_problem):
    result = iterated_dual_host(sfm_problem, "ipm")
    assert result.to_dict()["certification_solves"] == result.certification_solves >= 0


def test_stall_rules():
    """A stall is judged on the worst of the three measures: a gap that stays while mu falls 10^4-fold (the
    primal residual being fine) stalls; steady progress does not; nor does a plateau shorter than
    ``PROGRESS_WINDOW`` while mu stays, but a longer one does, unless mu still falls."""
    gap_plateau = [(2.5e-10, 10.0**-k) for k in range(0, 4 * (STALL_WINDOW + 1), 4)]
    assert stalled(gap_plateau, 1e-10)
    assert not stalled(gap_plateau, 1e-9)  # the plateau is below tol: that is convergence, not a stall
    steady = [(0.5**k, 10.0**-k) for k in range(3 * STALL_WINDOW)]
    assert not stalled(steady, 1e-10)
    slow = [(1e-5 * 0.97**k, 1e-19) for k in range(PROGRESS_WINDOW)]  # 3% a step: not a stall
    assert not stalled(slow, 1e-10)
    plateau = [(5.2e-5, 2.2e-19)] * (PROGRESS_WINDOW + 1)
    assert not stalled(plateau[:-1], 1e-10) and stalled(plateau, 1e-10)
    falling_mu = [(5.2e-5, 0.5**k) for k in range(PROGRESS_WINDOW + 5)]  # mu still falls: the pass goes on
    assert not stalled(falling_mu, 1e-10)
