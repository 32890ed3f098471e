"""Algorithms 1 and 2 with the exact backend on generic fractional problems, and the certificates."""

import numpy as np
import pytest

from dualoutlier_jax.algorithms import iterated_dual_host, l1_host
from dualoutlier_jax.problems.fractional import make_problem, residuals, stack_problems
from dualoutlier_jax.solvers.certificates import certify_feasible, certify_infeasible
from dualoutlier_jax.status import RESULTS

pytest.importorskip("cvxpy")
from dualoutlier_jax.reference import ExactBackend  # noqa: E402


def random_problem(seed, m=60, n=3, outliers=6, norm="linf", delta=0.03, noise=0.01):
    """Affine residuals ||A_i x + b_i|| / (c_i^T x + 1) around a true x, with gross outliers planted."""
    rng = np.random.default_rng(seed)
    x_true = rng.normal(size=n)
    A = rng.normal(size=(m, 2, n))
    c = 0.05 * rng.normal(size=(m, n))
    den = c @ x_true + 1.0
    b = -(A @ x_true) + noise * rng.normal(size=(m, 2)) * den[:, None]
    b[:outliers] += rng.normal(size=(outliers, 2)) * 2.0
    problem = make_problem(A, b, c, np.ones(m), delta=delta, norm=norm, kind="test")
    is_outlier = np.zeros(m, bool)
    is_outlier[:outliers] = True
    return problem, is_outlier


@pytest.mark.parametrize("norm", ["linf", "l2"])
@pytest.mark.parametrize("seed", range(4))
def test_iterated_dual_certified_and_lemma1(norm, seed):
    problem, is_outlier = random_problem(seed, norm=norm)
    result = iterated_dual_host(problem, "exact")
    assert result.status == RESULTS.certified, result.message
    n = problem.n
    assert all(1 <= len(r) <= n + 1 for r in result.removed_per_iteration)
    assert all(c.valid and c.lower_bound > 0 for c in result.certificates)
    assert result.n_solves == len(result.removed_per_iteration) + 1
    assert result.max_inlier_residual <= result.delta * (1 + 1e-6)
    # Every gross outlier is gone.
    assert not np.any(result.inliers & is_outlier)
    # Each removed set really is infeasible: the exact feasibility program on it alone has s* > 0.
    for removed in result.removed_per_iteration:
        subset = np.zeros(problem.num_measurements, bool)
        subset[removed] = True
        assert ExactBackend().solve(problem, "feasibility", active=subset).value > 1e-9


@pytest.mark.parametrize("norm", ["linf", "l2"])
@pytest.mark.parametrize("seed", range(4))
def test_l1_keeps_consistent_set_and_hits_every_alg1_set(norm, seed):
    problem, is_outlier = random_problem(seed, norm=norm)
    res1 = iterated_dual_host(problem, "exact")
    res2 = l1_host(problem, "exact")
    assert res2.status == RESULTS.certified, res2.message
    assert res2.n_solves in (1, 2)
    assert res2.max_inlier_residual <= res2.delta * (1 + 1e-6)
    removed2 = set(res2.removed.tolist())
    # Section 2.2: each set removed by Algorithm 1 is infeasible, so Algorithm 2 removes one of its members.
    for removed in res1.removed_per_iteration:
        assert removed2 & set(removed.tolist())


def test_feasible_problem_removes_nothing():
    problem, _ = random_problem(0, outliers=0, noise=0.001)
    for run in (iterated_dual_host, l1_host):
        result = run(problem, "exact")
        assert result.status == RESULTS.certified
        assert result.n_removed == 0
        assert result.inliers.sum() == problem.num_measurements


def test_certificate_rejects_a_feasible_set_and_a_wrong_dual():
    problem, is_outlier = random_problem(1)
    solution = ExactBackend().solve(problem, "feasibility")
    support = solution.measurement_dual > 1e-7 * solution.measurement_dual.sum()
    assert certify_infeasible(problem, support, solution).valid
    # The same duals do not prove anything about a set of inliers only.
    inliers_only = ~is_outlier & ~support
    inliers_only[np.flatnonzero(inliers_only)[5:]] = False
    assert not certify_infeasible(problem, inliers_only, solution).valid
    # Tampered duals (sign flipped) must fail.
    bad = solution._replace(row_dual=-solution.row_dual)
    assert not certify_infeasible(problem, support, bad).valid


def test_certify_feasible_detects_violations():
    problem, is_outlier = random_problem(2)
    result = l1_host(problem, "exact")
    assert certify_feasible(problem, result.inliers, result.x).valid
    assert not certify_feasible(problem, np.ones(problem.num_measurements, bool), result.x).valid
    worst = np.asarray(residuals(problem, result.x))
    assert certify_feasible(problem, result.inliers, result.x).max_residual == pytest.approx(
        worst[result.inliers].max()
    )


def test_weighted_l1_heavy_weight_keeps_that_measurement():
    problem, is_outlier = random_problem(3)
    weights = np.ones(problem.num_measurements)
    weights[0] = 1e3  # make removing outlier 0 expensive: L1 then keeps it and fits around it
    result = l1_host(problem, "exact", weights=weights)
    assert result.status == RESULTS.certified
    assert not l1_host(problem, "exact").inliers[0]
    assert result.inliers[0]
    with pytest.raises(ValueError, match="weights"):
        l1_host(problem, "exact", weights=np.ones(3))
    with pytest.raises(ValueError, match="nonnegative"):
        l1_host(problem, "exact", weights=-weights)


def test_batched_problem_gives_per_problem_results():
    problems = [random_problem(s, m=40 + 10 * s)[0] for s in range(3)]
    batch = stack_problems(problems)
    results = iterated_dual_host(batch, "exact")
    assert len(results) == 3
    for problem, result in zip(problems, results):
        alone = iterated_dual_host(problem, "exact")
        m = problem.num_measurements
        np.testing.assert_array_equal(result.inliers[:m], alone.inliers)
        assert not result.inliers[m:].any()


def test_bad_input_errors():
    A = np.zeros((5, 2, 3))
    with pytest.raises(ValueError, match="delta"):
        make_problem(A, np.zeros((5, 2)), np.zeros((5, 3)), np.ones(5), delta=0.0, norm="linf", kind="t")
    with pytest.raises(ValueError, match="norm"):
        make_problem(A, np.zeros((5, 2)), np.zeros((5, 3)), np.ones(5), delta=1.0, norm="l3", kind="t")
    b = np.zeros((5, 2))
    b[3, 1] = np.nan
    with pytest.raises(ValueError, match="b has a non-finite entry at measurement 3"):
        make_problem(A, b, np.zeros((5, 3)), np.ones(5), delta=1.0, norm="linf", kind="t")
    with pytest.raises(ValueError, match="non-empty"):
        stack_problems([])
    with pytest.raises(ValueError, match="backend"):
        iterated_dual_host(random_problem(0)[0], "simplex")


@pytest.mark.parametrize("program", ["feasibility", "l1"])
def test_highspy_and_cvxpy_interfaces_agree(program):
    problem, _ = random_problem(5)
    direct = ExactBackend(lp_interface="highspy").solve(problem, program)
    via_cvxpy = ExactBackend(lp_interface="cvxpy").solve(problem, program)
    assert direct.value == pytest.approx(via_cvxpy.value, rel=1e-7, abs=1e-10)
    np.testing.assert_allclose(direct.measurement_slack, via_cvxpy.measurement_slack, atol=1e-7)
    if program == "feasibility":
        np.testing.assert_allclose(direct.measurement_dual, via_cvxpy.measurement_dual, atol=1e-7)
