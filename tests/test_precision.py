"""float32 PDHG iterations with a float64 finish and float64 certificates (``PDHGBackend(dtype=jnp.float32)``)."""

import jax.numpy as jnp
import numpy as np
import pytest

from dualoutlier_jax.algorithms import iterated_dual_host, l1_host
from dualoutlier_jax.problems.fractional import stack_problems, with_dtype
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.solvers.backend import FLOAT32_TOL_FLOOR, PDHGBackend
from dualoutlier_jax.solvers.certificates import certify_feasible
from dualoutlier_jax.synthetic import paper_homography_scene

F32 = PDHGBackend(dtype=jnp.float32)
F64 = PDHGBackend()


@pytest.mark.parametrize("norm", ["linf", "l2"])
def test_float32_algorithm2_agrees_with_float64_and_is_certified_in_float64(norm):
    agree = total = 0
    for seed in range(3):
        scene = paper_homography_scene(seed, num_points=150)
        problem = homography_problem(scene.src, scene.dst, 5.0, norm)
        r32, r64 = l1_host(problem, F32), l1_host(problem, F64)
        agree += int(np.sum(r32.inliers == r64.inliers))
        total += problem.num_measurements
        assert r32.certified, r32.message
        # The certificate is recomputed here in float64 on the float64 problem, at the returned x.
        check = certify_feasible(problem, r32.inliers, np.asarray(r32.x, np.float64))
        assert check.valid and check.max_residual <= 5.0 * (1 + 1e-6)
        assert r32.x.dtype == np.float64
    assert agree >= 0.99 * total


def test_float32_algorithm1_is_certified():
    scene = paper_homography_scene(5, num_points=60)
    problem = homography_problem(scene.src, scene.dst, 5.0)
    result = iterated_dual_host(problem, F32)
    assert result.certified
    assert all(c.valid for c in result.certificates)
    assert max(len(r) for r in result.removed_per_iteration) <= problem.n + 1


def test_float32_iterates_really_are_float32():
    """The raw (unfinished) float32 solve stops at the accuracy floor and differs from float64 by about that."""
    scene = paper_homography_scene(1, num_points=150)
    problem = homography_problem(scene.src, scene.dst, 5.0)
    raw32 = PDHGBackend(dtype=jnp.float32, finish=False, tol=1e-12).solve(problem, "l1")
    raw64 = PDHGBackend(finish=False, tol=FLOAT32_TOL_FLOOR).solve(problem, "l1")
    assert raw32.status == raw64.status
    assert raw32.value == pytest.approx(raw64.value, rel=1e-3)
    assert raw32.value != raw64.value  # rounding differs: the iterations did run in float32
    assert "rel gap" in raw32.message


def test_float32_batch_matches_single_solves():
    scenes = [paper_homography_scene(seed, num_points=n) for seed, n in ((7, 40), (8, 55))]
    problems = [homography_problem(s.src, s.dst, 5.0) for s in scenes]
    batch = F32.solve_batch(stack_problems(problems), "l1")
    for problem, solution in zip(problems, batch, strict=True):
        single = F32.solve(problem, "l1")
        np.testing.assert_allclose(solution.x, single.x, atol=1e-10)
        assert solution.value == pytest.approx(single.value, abs=1e-10)


def test_with_dtype_casts_floats_only():
    scene = paper_homography_scene(2, num_points=20)
    problem = homography_problem(scene.src, scene.dst, 5.0)
    cast = with_dtype(problem, jnp.float32)
    assert cast.A.dtype == jnp.float32 and cast.delta.dtype == jnp.float32
    assert cast.aux["T_src"].dtype == jnp.float32
    assert cast.cols.dtype == problem.cols.dtype and cast.mask.dtype == bool
    assert with_dtype(problem, jnp.float64) is not None and problem.A.dtype == jnp.float64


def test_float32_tolerance_is_clamped():
    assert F32._tol(1e-9) == FLOAT32_TOL_FLOOR
    assert F32._tol(1e-3) == 1e-3
    assert F64._tol(1e-9) == 1e-9
