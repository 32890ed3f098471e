"""``reference/clarabel_direct.py``: Clarabel called directly gives the programs of ``ExactBackend`` (cvxpy +
Clarabel) on the same explicit rows and cones: values, removed sets, dual layout and certificates."""

import numpy as np
import pytest

from dualoutlier_jax.algorithms import iterated_dual_host, l1_host
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.problems.known_rotation import known_rotation_problem
from dualoutlier_jax.solvers.certificates import certify_infeasible
from dualoutlier_jax.status import RESULTS
from dualoutlier_jax.synthetic import known_rotation_scene, paper_homography_scene

pytest.importorskip("clarabel")
pytest.importorskip("cvxpy")

from dualoutlier_jax.reference.clarabel_direct import ClarabelDirectBackend  # noqa: E402
from dualoutlier_jax.reference.exact import ExactBackend  # noqa: E402


def _socp_homography(seed=3, num_points=120):
    scene = paper_homography_scene(seed, num_points=num_points)
    return homography_problem(scene.src, scene.dst, 5.0, norm="l2")


@pytest.mark.parametrize("program", ["l1", "feasibility"])
def test_matches_cvxpy_clarabel_on_socp(program):
    problem = _socp_homography()
    direct = ClarabelDirectBackend().solve(problem, program)
    reference = ExactBackend().solve(problem, program)
    assert direct.status == RESULTS.optimal
    assert abs(direct.value - reference.value) <= 1e-6 * (1 + abs(reference.value))
    tol = 1e-6 * float(problem.delta)
    np.testing.assert_array_equal(direct.measurement_slack > tol, reference.measurement_slack > tol)
    if program == "feasibility":
        # Dual layout (z_i, w_i) as cvxpy's: the dual-supported set is certified infeasible by these duals.
        mass = direct.measurement_dual
        support = mass > 1e-6 * mass.sum()
        assert 1 <= support.sum() <= problem.n + 1
        assert certify_infeasible(problem, support, direct).valid


def test_lp_rows_and_slack_lower():
    scene = known_rotation_scene(0, num_cameras=4, num_points=15)
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 3.0)
    direct = ClarabelDirectBackend().solve(problem, "l1")
    reference = ExactBackend().solve(problem, "l1")
    assert abs(direct.value - reference.value) <= 1e-6 * (1 + abs(reference.value))
    low = ClarabelDirectBackend().solve(problem, "feasibility", slack_lower=-0.5)
    assert low.status == RESULTS.optimal and low.value >= -0.5 - 1e-7
    with pytest.raises(ValueError, match="slack_lower"):
        ClarabelDirectBackend().solve(problem, "feasibility", slack_lower=1.0)
    with pytest.raises(ValueError, match="program"):
        ClarabelDirectBackend().solve(problem, "l2")


def test_algorithms_run_on_it():
    problem = _socp_homography(seed=5, num_points=80)
    for result in (l1_host(problem, ClarabelDirectBackend()), iterated_dual_host(problem, ClarabelDirectBackend())):
        assert result.certified, result.message
    assert l1_host(problem, ClarabelDirectBackend()).n_removed == l1_host(problem, ExactBackend()).n_removed
