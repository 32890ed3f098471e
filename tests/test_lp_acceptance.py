"""Issue 3's acceptance checks of the LP PDHG against the exact reference (HiGHS) on the same problems:
triangulations and 1D triangulations (homographies and random LPs are in ``test_pdhg.py``), a 200-problem
batch whose members differ in size, and Algorithm 1's removal path."""

import numpy as np
import pytest

from dualoutlier_jax.algorithms import iterated_dual_host, l1_host
from dualoutlier_jax.problems.fractional import stack_problems
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.problems.triangulation import triangulation_1d_problem, triangulation_problem
from dualoutlier_jax.solvers.backend import PDHGBackend
from dualoutlier_jax.status import RESULTS
from dualoutlier_jax.synthetic import figure1_scene, paper_homography_scene, triangulation_scene

pytest.importorskip("cvxpy")
from dualoutlier_jax.reference import ExactBackend  # noqa: E402

EXACT = ExactBackend()
PDHG = PDHGBackend()


def triangulation(seed, num_cameras=20):
    scene = triangulation_scene(seed, num_cameras=num_cameras)
    return triangulation_problem(scene.cameras, scene.points, 2.0)


def one_dimensional(seed, m=12):
    """A 2D point seen by ``m`` 1D cameras on a circle, a quarter of the bearings off by 5-20 degrees."""
    rng = np.random.default_rng(seed)
    angles = rng.uniform(0, 2 * np.pi, m)
    centers = 10.0 * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    point = rng.normal(size=2)
    ray = point - centers
    bearings = np.degrees(np.arctan2(ray[:, 1], ray[:, 0])) + rng.normal(scale=0.5, size=m)
    bad = rng.choice(m, size=m // 4, replace=False)
    bearings[bad] += rng.choice([-1, 1], size=bad.size) * rng.uniform(5, 20, size=bad.size)
    return triangulation_1d_problem(centers, bearings, 1.5)


def removed(problem, solution):
    return np.asarray(problem.mask) & (solution.measurement_slack > 1e-7 * float(problem.delta))


def assert_same_program(problem, program):
    """Objective within 1e-6 relative; for ``"l1"`` the removed sets agree on at least 99.9% of measurements."""
    exact = EXACT.solve(problem, program)
    pdhg = PDHG.solve(problem, program)
    assert pdhg.status == RESULTS.optimal, pdhg.message
    if abs(exact.value) < 1e-9:
        assert abs(pdhg.value) <= 1e-9
    else:
        assert pdhg.value == pytest.approx(exact.value, rel=1e-6)
    if program == "l1":
        assert np.mean(removed(problem, pdhg) == removed(problem, exact)) >= 0.999


PROBLEMS = {
    "triangulation": [triangulation(seed) for seed in range(4)],
    "1d": [one_dimensional(seed) for seed in range(4)]
    + [
        triangulation_1d_problem(
            figure1_scene(seed).centers, figure1_scene(seed).bearings_deg, figure1_scene(seed).delta_deg
        )
        for seed in range(2)
    ],
}


@pytest.mark.parametrize("program", ["feasibility", "l1"])
@pytest.mark.parametrize("family", sorted(PROBLEMS))
def test_pdhg_matches_exact_on_triangulations_and_1d_problems(family, program):
    for problem in PROBLEMS[family]:
        assert_same_program(problem, program)


@pytest.mark.parametrize("family", sorted(PROBLEMS))
def test_algorithm1_with_pdhg_follows_the_exact_run(family):
    """Algorithm 1 never removes more than n + 1 per step, certifies every step and ends with an inlier set
    of the exact run's size within 1%; Algorithm 2's removed set agrees on at least 99.9% of measurements."""
    for problem in PROBLEMS[family]:
        ours, exact = iterated_dual_host(problem, PDHG), iterated_dual_host(problem, EXACT)
        assert ours.status == RESULTS.certified, ours.message
        assert all(1 <= len(r) <= problem.n + 1 for r in ours.removed_per_iteration)
        assert all(c.valid for c in ours.certificates)
        assert abs(int(ours.inliers.sum()) - int(exact.inliers.sum())) <= 0.01 * problem.num_measurements
        ours2, exact2 = l1_host(problem, PDHG), l1_host(problem, EXACT)
        assert ours2.certified
        assert np.mean(ours2.inliers == exact2.inliers) >= 0.999


def test_algorithm1_with_pdhg_on_homographies_ends_within_one_percent_of_exact():
    for seed in range(3):
        scene = paper_homography_scene(seed, num_points=200)
        problem = homography_problem(scene.src, scene.dst, 5.0)
        ours, exact = iterated_dual_host(problem, PDHG), iterated_dual_host(problem, EXACT)
        assert ours.status == RESULTS.certified, ours.message
        assert max(len(r) for r in ours.removed_per_iteration) <= problem.n + 1
        assert abs(int(ours.inliers.sum()) - int(exact.inliers.sum())) <= 0.01 * problem.num_measurements


@pytest.mark.parametrize("program", ["feasibility", "l1"])
def test_a_200_problem_batch_of_different_sizes_solves_as_each_alone(program):
    """200 triangulations with 8, 13, 21 and 34 cameras (padded to 34 in the batch): solve_batch gives every
    member the value, the removed set (l1_host) and the dual support (feasibility) of its own solve, and the
    exact value."""
    sizes = (8, 13, 21, 34)
    problems = [triangulation(100 + i, num_cameras=sizes[i % len(sizes)]) for i in range(200)]
    batched = PDHG.solve_batch(stack_problems(problems), program)
    assert len(batched) == 200
    for index, (problem, got) in enumerate(zip(problems, batched)):
        m = problem.num_measurements
        alone = PDHG.solve(problem, program)
        assert got.status == RESULTS.optimal, (index, got.message)
        assert got.value == pytest.approx(alone.value, rel=1e-9, abs=1e-12)
        assert np.all(got.row_dual[m:] == 0.0)
        if program == "l1":
            threshold = 1e-7 * float(problem.delta)
            np.testing.assert_array_equal(got.measurement_slack[:m] > threshold, removed(problem, alone))
            assert np.all(got.measurement_slack[m:] == 0.0)
        else:
            np.testing.assert_array_equal(got.measurement_dual[:m] > 0, alone.measurement_dual > 0)
        if index % 20 == 0:
            exact = EXACT.solve(problem, program)
            assert got.value == pytest.approx(exact.value, rel=1e-6, abs=1e-9)
