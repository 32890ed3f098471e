"""Algorithm 1's grouped schedule (dualoutlier_jax.algorithms.groups): groups of whole tracks, each group's program
alone, every removal certified, the final set certified by a program over all of it."""

import functools

import numpy as np
import pytest

from dualoutlier_jax.algorithms import iterated_dual_host
from dualoutlier_jax.algorithms.entry import remove_outliers
from dualoutlier_jax.algorithms.groups import GroupSchedule, group_labels
from dualoutlier_jax.problems.fractional import with_mask
from dualoutlier_jax.problems.triangulation import triangulation_problem
from dualoutlier_jax.status import RESULTS
from dualoutlier_jax.synthetic import triangulation_scene

GROUPS = 3


def point_of(problem):
    return np.asarray(problem.cols)[:, 0] // 3


def test_labels_keep_tracks_together_and_balance_them(sfm_problem):
    labels = group_labels(sfm_problem, GROUPS)
    point = point_of(sfm_problem)
    assert labels.shape == (sfm_problem.num_measurements,) and set(labels.tolist()) == set(range(GROUPS))
    for p in np.unique(point):
        assert np.unique(labels[point == p]).size == 1  # a track's observations stay in one group
    per_group = np.bincount([labels[point == p][0] for p in np.unique(point)], minlength=GROUPS)
    assert per_group.max() - per_group.min() <= 1
    np.testing.assert_array_equal(labels, group_labels(sfm_problem, GROUPS))  # seeded


def test_each_group_runs_algorithm_1_on_its_own(sfm_problem):
    """Within the first phase, group g's removals are Algorithm 1's on group g alone; every removal is certified
    and lies in one group; the final set is certified by a program over all of it."""
    result = iterated_dual_host(sfm_problem, "ipm", groups=GROUPS)
    assert result.status == RESULTS.certified, result.message
    assert all(c.valid for c in result.certificates) and len(result.certificates) == len(result.removed_per_iteration)
    assert result.feasibility.valid and np.any(result.inliers)
    phases = result.stages["groups"]
    assert [p["groups"] for p in phases] == [3, 1]
    assert sum(p["programs"] for p in phases) == result.n_solves
    assert sum(p["removed"] for p in phases) == result.n_removed
    labels = group_labels(sfm_problem, GROUPS)
    first = phases[0]["programs"] - GROUPS  # the first phase's removals (each group ends with a feasible program)
    grouped = [set(r.tolist()) for r in result.removed_per_iteration[:first]]
    assert all(np.unique(labels[list(r)]).size == 1 for r in grouped)
    alone = []
    for g in range(GROUPS):
        own = iterated_dual_host(with_mask(sfm_problem, np.asarray(sfm_problem.mask) & (labels == g)), "ipm")
        assert own.status == RESULTS.certified
        alone += [set(r.tolist()) for r in own.removed_per_iteration]
    assert sorted(map(sorted, grouped)) == sorted(map(sorted, alone)) and alone


def test_one_group_is_algorithm_1(sfm_problem):
    plain = iterated_dual_host(sfm_problem, "ipm")
    one = iterated_dual_host(sfm_problem, "ipm", groups=1)
    np.testing.assert_array_equal(one.inliers, plain.inliers)
    assert one.stages == {} and one.n_solves == plain.n_solves


def test_entry_point_and_other_problems_group_by_measurement():
    scene = triangulation_scene(2, num_cameras=12, outlier_fraction=0.25)
    problem = triangulation_problem(scene.cameras, scene.points, 2.0)
    labels = group_labels(problem, 4)
    assert np.bincount(labels).tolist() == [3, 3, 3, 3]
    result = remove_outliers(problem, "iterated-dual", "pdhg", groups=4)  # the traced path has no groups: host loop
    assert result.status == RESULTS.certified and result.stages["groups"][0]["groups"] == 4
    assert all(c.valid for c in result.certificates)


@pytest.mark.parametrize("groups", [0, -2, 1.5, True, "2"])
def test_bad_groups_name_the_field(sfm_problem, groups):
    with pytest.raises(ValueError, match="groups"):
        remove_outliers(sfm_problem, "iterated-dual", "ipm", groups=groups)
    with pytest.raises(ValueError, match="groups"):
        remove_outliers(sfm_problem, "l1", "ipm", groups=2)


def test_schedule_visits_every_group_then_merges_them(sfm_problem):
    """Each group alone until it is feasible, then K -> K // 2 with labels modulo K, down to all of them."""
    schedule = GroupSchedule(sfm_problem, 4)
    labels = group_labels(sfm_problem, 4)
    active = np.asarray(sfm_problem.mask, bool)
    visited = []
    while not schedule.whole:
        subset = schedule.subset(active)
        visited.append(schedule.current)
        np.testing.assert_array_equal(subset, active & (labels % schedule.groups == schedule.current[1]))
        schedule.solved(0.0)
        schedule.feasible()
    np.testing.assert_array_equal(schedule.subset(active), active)
    assert visited == [(4, 0), (4, 1), (4, 2), (4, 3), (2, 0), (2, 1), (1, 0)] and schedule.current == (1, 0)
    assert [(p["groups"], p["programs"]) for p in schedule.phases] == [(4, 4), (2, 2), (1, 1)]
    assert schedule.extra_programs == 6


def test_more_groups_than_points(sfm_problem):
    points = np.unique(point_of(sfm_problem)).size
    assert GroupSchedule(sfm_problem, 10 * points).groups == points
    result = iterated_dual_host(sfm_problem, "ipm", groups=10 * points)
    assert result.status == RESULTS.certified, result.message
    assert all(c.valid for c in result.certificates) and result.feasibility.valid
    assert all(p["programs"] <= p["groups"] + p["removed"] for p in result.stages["groups"])
    assert result.stages["groups"][0]["groups"] == points and not np.any(result.inliers & ~sfm_problem.mask)


@functools.cache
def _plain_traced_run():
    """The triangulation and Algorithm 1 on it through the entry point without ``groups`` (run once for both
    parametrizations below)."""
    scene = triangulation_scene(2, num_cameras=12, outlier_fraction=0.25)
    problem = triangulation_problem(scene.cameras, scene.points, 2.0)
    return problem, remove_outliers(problem, "iterated-dual", "pdhg")


@pytest.mark.parametrize("one", [1, np.int64(1)])
def test_one_group_keeps_the_traced_path(one):
    problem, plain = _plain_traced_run()
    ours = remove_outliers(problem, "iterated-dual", "pdhg", groups=one)
    np.testing.assert_array_equal(ours.inliers, plain.inliers)
    assert ours.stages == {} and ours.n_solves == plain.n_solves
