"""The paper's claims, checked with vertex duals (exact backend) on seeded synthetic data."""

import numpy as np
import pytest

from dualoutlier_jax.algorithms import iterated_dual_host, l1_host
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.problems.triangulation import triangulation_1d_problem, triangulation_problem
from dualoutlier_jax.status import RESULTS
from dualoutlier_jax.synthetic import figure1_scene, paper_homography_scene, triangulation_scene

pytest.importorskip("cvxpy")
from dualoutlier_jax.reference import ExactBackend  # noqa: E402

SEEDS = range(20)


def homography(seed, norm):
    scene = paper_homography_scene(seed, num_points=150)
    return homography_problem(scene.src, scene.dst, 5.0, norm=norm), scene.is_outlier


def triangulation(seed, norm):
    scene = triangulation_scene(seed)
    return triangulation_problem(scene.cameras, scene.points, 2.0, norm=norm), scene.is_outlier


def check_alg1_alg2(problem, is_outlier):
    """Lemma 1 (<= n + 1 per step), certificates, Section 2.2 (Algorithm 2 hits every Algorithm 1 set)."""
    res1 = iterated_dual_host(problem, "exact")
    assert res1.status == RESULTS.certified, res1.message
    sizes = [len(r) for r in res1.removed_per_iteration]
    assert all(1 <= size <= problem.n + 1 for size in sizes), sizes
    assert all(c.valid for c in res1.certificates)
    assert res1.max_inlier_residual <= res1.delta * (1 + 1e-6)
    res2 = l1_host(problem, "exact")
    assert res2.status == RESULTS.certified, res2.message
    assert res2.max_inlier_residual <= res2.delta * (1 + 1e-6)
    removed2 = set(res2.removed.tolist())
    for removed in res1.removed_per_iteration:
        assert removed2 & set(removed.tolist()), "Algorithm 2 kept a whole infeasible set of Algorithm 1"
    recall1 = np.mean(~res1.inliers[is_outlier]) if is_outlier.any() else 1.0
    recall2 = np.mean(~res2.inliers[is_outlier]) if is_outlier.any() else 1.0
    return recall1, recall2, sizes


@pytest.mark.parametrize("norm", ["linf", "l2"])
def test_homography_lemma1_and_recall(norm):
    recalls = []
    for seed in SEEDS:
        problem, is_outlier = homography(seed, norm)
        recall1, recall2, sizes = check_alg1_alg2(problem, is_outlier)
        assert max(sizes) <= 9
        recalls.append((recall1, recall2))
    recalls = np.array(recalls)
    print(f"homography {norm}: planted-outlier recall Alg1 {recalls[:, 0].mean():.3f}, Alg2 {recalls[:, 1].mean():.3f}")
    # Uniform outliers over a 100 px image against delta = 5 px: almost all are far from H.
    assert recalls.mean(axis=0).min() >= 0.9


@pytest.mark.parametrize("norm", ["linf", "l2"])
def test_triangulation_lemma1_and_recall(norm):
    recalls = []
    for seed in SEEDS:
        problem, is_outlier = triangulation(seed, norm)
        recall1, recall2, sizes = check_alg1_alg2(problem, is_outlier)
        assert max(sizes, default=0) <= 4
        recalls.append((recall1, recall2))
    recalls = np.array(recalls)
    print(f"triangulation {norm}: recall Alg1 {recalls[:, 0].mean():.3f}, Alg2 {recalls[:, 1].mean():.3f}")
    assert recalls.mean(axis=0).min() >= 0.9


def test_removed_sets_are_infeasible_alone():
    problem, _ = homography(0, "linf")
    result = iterated_dual_host(problem, "exact")
    for removed in result.removed_per_iteration:
        subset = np.zeros(problem.num_measurements, bool)
        subset[removed] = True
        assert ExactBackend().solve(problem, "feasibility", active=subset).value > 1e-9


def test_figure1_l1_keeps_outlier_alg1_removes_it():
    scene = figure1_scene()
    problem = triangulation_1d_problem(scene.centers, scene.bearings_deg, scene.delta_deg)
    outlier = int(np.flatnonzero(scene.is_outlier)[0])
    res2 = l1_host(problem, "exact")
    assert res2.inliers[outlier], "L1 should keep the outlier (the paper's Figure 1)"
    assert (~res2.inliers & ~scene.is_outlier).sum() == 4, "L1 should remove four inliers"
    res1 = iterated_dual_host(problem, "exact")
    assert not res1.inliers[outlier]
    assert res1.n_removed == 3 and res1.n_solves == 2  # the outlier and two inliers, in one step (n + 1 = 3)
    assert res1.certified and res2.certified
