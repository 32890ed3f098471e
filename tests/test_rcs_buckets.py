"""``rcs``'s shape buckets (issue 34 item 1): the bucket rule, padded solves equal to exact-shape ones (programs and
both algorithms' removed sets), and problems of nearby sizes sharing the compiled programs."""

import numpy as np
import pytest

from dualoutlier_jax import RESULTS
from dualoutlier_jax.algorithms import iterated_dual_host, l1_host
from dualoutlier_jax.problems.known_rotation import known_rotation_problem
from dualoutlier_jax.solvers import rcs, rcs_ipm, schur
from dualoutlier_jax.solvers.rcs import (
    BUCKET_STEPS,
    MIN_BUCKET,
    RCSBackend,
    bucket,
    problem_layout,
    program_rows,
    standard_form,
)
from dualoutlier_jax.synthetic import known_rotation_scene

PADDED, EXACT = RCSBackend(), RCSBackend(buckets=False)


def scene_problem(num_points, num_cameras=5):
    scene = known_rotation_scene(4, num_cameras=num_cameras, num_points=num_points, outlier_fraction=0.08, noise_px=0.3)
    return known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 3.0)


@pytest.fixture(scope="module")
def problem():
    """90 observations of 25 points in 5 cameras, 228 pairs: all four sizes pad (to 96, 28, 16 and 256)."""
    return scene_problem(25)


def test_bucket_rule():
    """``bucket(n)``: ``MIN_BUCKET`` up to it, then the smallest ``j 2^e >= n`` with ``j`` in ``4..7``; monotone,
    ``>= n``, below ``1.25 n``, a fixed point on its own values, and every size in ``(previous bucket, bucket]``
    mapped to that bucket."""
    assert [bucket(n) for n in (1, 15, 16, 17, 20, 21, 28, 29, 32, 33, 1000, 1025)] == [
        16, 16, 16, 20, 20, 24, 28, 32, 32, 40, 1024, 1280,
    ]  # fmt: skip
    sizes = np.arange(1, 200_000)
    padded = np.array([bucket(n) for n in sizes])
    assert np.all(padded >= sizes) and np.all(np.diff(padded) >= 0)
    assert np.all(padded[sizes > MIN_BUCKET] < 1.25 * sizes[sizes > MIN_BUCKET])
    values = np.unique(padded)
    assert all(bucket(v) == v for v in values)
    for v in values[values > MIN_BUCKET]:  # j 2^e, j in 4..7
        e = int(v).bit_length() - BUCKET_STEPS.bit_length()
        assert v % (1 << e) == 0 and BUCKET_STEPS <= v >> e < 2 * BUCKET_STEPS
    lower = np.concatenate([[0], values[:-1]])
    for low, high in zip(lower, values):  # stable: one padded size for the whole interval
        assert np.all(padded[(sizes > low) & (sizes <= high)] == high)
    assert {1 << k for k in range(4, 17)} <= set(values.tolist())


def test_padded_layout(problem):
    """The padded layout: observations, pairs and the camera count at their buckets; the padded observations on
    point 0 and camera 0; the real pairs the exact layout's, their blocks on the padded camera grid, and the
    padding pairs' block out of range."""
    exact, P, C = problem_layout(problem)
    padded, Pb, Cb = problem_layout(problem, buckets=True)
    m, K = problem.num_measurements, schur.pair_count(np.asarray(exact.point))
    assert (Pb, Cb, padded.point.shape[0]) == (bucket(P), bucket(C), bucket(m))
    assert padded.pair_a.size == bucket(K) > K  # one chunk here
    np.testing.assert_array_equal(padded.point[:m], exact.point)
    np.testing.assert_array_equal(padded.camera[:m], exact.camera)
    assert not np.any(padded.point[m:]) and not np.any(padded.camera[m:])
    flat = lambda layout: tuple(np.asarray(v).reshape(-1) for v in layout[2:])  # noqa: E731
    (a, b, block), (ea, eb, eblock) = flat(padded), flat(exact)
    real, exact_real = block < Cb * Cb, eblock < C * C
    assert real.sum() == exact_real.sum() == K
    np.testing.assert_array_equal(a[real], ea[exact_real])
    np.testing.assert_array_equal(b[real], eb[exact_real])
    camera = np.asarray(padded.camera)
    np.testing.assert_array_equal(block[real], camera[a[real]] * Cb + camera[b[real]])
    assert np.all(block[~real] == Cb * Cb)


def assert_same_solution(padded, exact, program):
    """The same status, iterations, value and duals to rounding. ``x`` and the slacks to rounding for ``"l1"``
    (its optimum is unique here); for ``"feasibility"`` the min-max point is not unique (the residuals below the
    maximum leave directions free), and the interior point's rounding moves it along the optimal face (by 1e-6
    here, as ``ipm``'s and ``rcs``'s differ), so ``x`` is held to 1e-5 and its optimality by the value (the largest
    residual at ``x``, computed from it) to 1e-12."""
    assert padded.status == exact.status == RESULTS.optimal
    assert padded.iterations == exact.iterations
    assert abs(padded.value - exact.value) <= 1e-12 * (1 + abs(exact.value))
    assert padded.x.shape == exact.x.shape and padded.row_dual.shape == exact.row_dual.shape
    np.testing.assert_allclose(padded.row_dual, exact.row_dual, atol=1e-10)
    atol = 1e-10 if program == "l1" else 1e-5
    np.testing.assert_allclose(padded.x, exact.x, atol=atol)
    np.testing.assert_allclose(padded.row_slack, exact.row_slack, atol=atol)


@pytest.mark.parametrize(
    "program, camera_solver",
    [("l1", "cholesky"), ("feasibility", "cholesky"), pytest.param("l1", "cg", marks=pytest.mark.slow)],
    ids=str,
)
def test_padded_programs_equal_exact_shapes(problem, program, camera_solver):
    """Padded (96 observations for 90, 28 points for 25, 16 cameras for 5, 256 pairs for 228) and exact-shape
    solves agree, also over an active subset with weights (Algorithm 1's and the weighted L1's calls)."""
    m = problem.num_measurements
    rng = np.random.default_rng(3)
    weights = rng.uniform(0.5, 2.0, m) if program == "l1" else None
    active = rng.uniform(size=m) > 0.2
    for kwargs in ({}, {"active": active, "weights": weights}):
        padded = RCSBackend(camera_solver=camera_solver).solve(problem, program, **kwargs)
        exact = RCSBackend(camera_solver=camera_solver, buckets=False).solve(problem, program, **kwargs)
        assert_same_solution(padded, exact, program)
        if kwargs:
            assert np.all(padded.row_dual[~active] == 0) and np.all(padded.row_slack[~active] == 0)


@pytest.mark.parametrize("algorithm", [l1_host, iterated_dual_host], ids=["alg2", "alg1"])
def test_both_algorithms_remove_the_same_padded_or_not(problem, algorithm):
    padded, exact = algorithm(problem, PADDED), algorithm(problem, EXACT)
    assert padded.status == exact.status == RESULTS.certified, padded.message
    np.testing.assert_array_equal(padded.inliers, exact.inliers)
    assert [list(r) for r in padded.removed_per_iteration] == [list(r) for r in exact.removed_per_iteration]
    assert padded.n_solves == exact.n_solves
    np.testing.assert_allclose(padded.x, exact.x, atol=1e-6)


def test_nearby_sizes_share_the_compiled_programs(problem):
    """25 and 26 points (90 and 96 observations, 228 and 245 pairs) pad to the same shapes (96 observations, 28
    points, 16 cameras, 256 pairs), so the second solve compiles neither the start nor the iteration; the second's
    exact shapes compile the start again."""
    first, second = problem, scene_problem(26)
    assert first.num_measurements != second.num_measurements
    shapes = lambda problem: jax_shapes(problem_layout(problem, buckets=True))  # noqa: E731
    assert shapes(first) == shapes(second)
    compiled = lambda: (rcs_ipm.start._cache_size(), rcs_ipm.iterate._cache_size())  # noqa: E731
    assert PADDED.solve(first, "l1").status == RESULTS.optimal
    before = compiled()
    assert PADDED.solve(second, "l1").status == RESULTS.optimal
    assert compiled() == before
    coef, rhs = program_rows(second)
    rows = rhs.T.shape
    prog, sizes = standard_form(problem_layout(second), "l1", coef, rhs, np.ones(rows), np.ones(rows, bool), 0.0)
    rcs_ipm.start(prog, sizes, 1e-15)
    assert rcs_ipm.start._cache_size() == before[0] + 1


def jax_shapes(structure):
    layout, P, C = structure
    return tuple(leaf.shape for leaf in layout), P, C


def test_backend_field_and_solver_choice_by_the_real_camera_count(problem, monkeypatch):
    """``buckets`` is on by default; ``"auto"`` chooses the camera solver by the problem's own cameras (5 here),
    not the padded count (16)."""
    assert RCSBackend().buckets and not RCSBackend(buckets=False).buckets
    used, original = [], rcs.solve_program

    def spy(prog, sizes, **options):
        used.append((sizes.cameras, sizes.camera_solver))
        return original(prog, sizes, **options)

    monkeypatch.setattr(rcs, "solve_program", spy)
    monkeypatch.setattr(rcs, "AUTO_CHOLESKY_CAMERAS", 5)
    PADDED.solve(problem, "l1")
    assert used == [(16, "cholesky")]
