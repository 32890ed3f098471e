"""The exact vertex finish (``solvers/finish.py``) on its own, against HiGHS on the same rows.

The L1 finish works on a working set of rows near their breakpoint; these tests start it from
points of every quality (exact, rough, far away) so that the working set is wrong, too small or
unbounded, and check the value, the vertex duals and the optimality conditions every time.
"""

import numpy as np
import pytest
import scipy.sparse as sp

from dualoutlier_jax.solvers.finish import finish_l1
from dualoutlier_jax.solvers.finish.host_rows import has_duplicate_rows as _has_duplicate_rows
from dualoutlier_jax.solvers.finish.host_rows import line_min as _line_min

pytest.importorskip("highspy")
from dualoutlier_jax.reference.highs_direct import solve_lp_highs  # noqa: E402


def l1_rows(seed, R=600, n=6, outliers=60, duplicate=False, unused=0):
    rng = np.random.default_rng(seed)
    x_true = rng.normal(size=n)
    G = rng.normal(size=(R, n))
    g = G @ x_true + rng.uniform(0.0, 0.05, R)
    g[:outliers] -= rng.uniform(0.5, 3.0, outliers)
    if duplicate:
        G, g = np.vstack([G, G[: R // 3]]), np.concatenate([g, g[: R // 3]])
    if unused:
        G = np.hstack([G, np.zeros((G.shape[0], unused))])
    u = rng.uniform(0.5, 2.0, G.shape[0])
    return G, g, u, np.concatenate([x_true, np.zeros(unused)])


def highs_l1(G, g, u):
    x, value, *_ = solve_lp_highs(sp.csr_matrix(G), g, u, False, {})
    return value


def check_optimal(G, g, u, pol, reference):
    assert pol.ok, pol.message
    assert pol.value == pytest.approx(reference, rel=1e-9, abs=1e-10)
    primal = float(np.sum(u * np.maximum(0.0, G @ pol.x - g)))
    assert primal == pytest.approx(pol.value, rel=1e-12, abs=1e-12)
    assert np.all(pol.y >= -1e-12) and np.all(pol.y <= u + 1e-12)  # dual feasible: 0 <= y <= u
    assert np.abs(G.T @ pol.y).max() <= 1e-8 * (1 + np.abs(G).max() * u.max())  # G^T y = 0
    assert float(-g @ pol.y) == pytest.approx(pol.value, rel=1e-9, abs=1e-10)  # zero gap


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("start", ["truth", "rough", "far"])
def test_finish_l1_matches_highs_from_any_start(seed, start):
    G, g, u, x_true = l1_rows(seed)
    rng = np.random.default_rng(100 + seed)
    x0 = {"truth": x_true, "rough": x_true + 0.05 * rng.normal(size=x_true.size), "far": 10 * rng.normal(size=6)}
    pol = finish_l1(G, g, u, x0[start])
    check_optimal(G, g, u, pol, highs_l1(G, g, u))


def test_finish_l1_with_duplicate_rows_and_unused_columns():
    G, g, u, x_true = l1_rows(7, duplicate=True, unused=2)
    assert _has_duplicate_rows(np.column_stack([G, g]))
    pol = finish_l1(G, g, u, x_true + 0.01)
    check_optimal(G, g, u, pol, highs_l1(G, g, u))


def test_finish_l1_when_the_working_rows_alone_are_unbounded():
    """The rows near x0 are satisfied and stay so as x decreases; the rows that stop x (violated
    by 50 at x0) are far from their breakpoints. On the near rows with the far rows' constant
    gradient the program is unbounded, so the working set must grow before a vertex exists."""
    rng = np.random.default_rng(3)
    n = 3
    x0 = np.ones(n)
    near = np.abs(rng.normal(size=(200, n)))
    far = np.abs(rng.normal(size=(20, n)))
    G = np.vstack([near, far])
    g = np.concatenate([near @ x0 + 1e-3, far @ x0 - 50.0])
    u = np.ones(G.shape[0])
    pol = finish_l1(G, g, u, x0)
    check_optimal(G, g, u, pol, highs_l1(G, g, u))
    assert pol.value == pytest.approx(0.0, abs=1e-12)


def test_duplicate_row_check_is_exact():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(50, 4))
    assert not _has_duplicate_rows(M)
    assert _has_duplicate_rows(np.vstack([M, M[7]]))
    assert not _has_duplicate_rows(M[:1])


def test_line_min_matches_a_full_sort():
    """The partial sort finds the breakpoint a full stable sort finds, ties included."""
    rng = np.random.default_rng(1)
    for _ in range(50):
        R = 500
        res = np.round(rng.normal(size=R), 1)  # many ties
        a = rng.choice([-1.0, 1.0], R) * rng.uniform(0.1, 1.0, R)
        u = rng.uniform(0.5, 1.5, R)
        future = rng.random(R) < 0.9
        slope0 = -rng.uniform(0, 1.2) * float(np.sum(u * np.abs(a)))
        idx = np.flatnonzero(future)
        t = -res[idx] / a[idx]
        order = np.argsort(t, kind="stable")
        slope = slope0 + np.cumsum(u[idx[order]] * np.abs(a[idx[order]]))
        hit = np.flatnonzero(slope >= -1e-12 * (abs(slope0) + np.sum(u[idx] * np.abs(a[idx]))))
        expected = (None, -1) if hit.size == 0 else (float(t[order[hit[0]]]), int(idx[order[hit[0]]]))
        assert _line_min(res, a, u, slope0, future) == expected


@pytest.mark.parametrize("seed", [73, 89, 271, 279, 291])
def test_finish_l1_on_degenerate_integer_data(seed):
    """Small integer coefficients put many rows through each vertex; these seeds made the pivots
    cycle (hundreds of zero steps) until the perturbation fallback. All must end optimal."""
    rng = np.random.default_rng(seed)
    R, n = int(rng.integers(10, 800)), int(rng.integers(1, 6))
    G = rng.integers(-3, 4, size=(R, n)).astype(float)
    g = rng.integers(-5, 6, size=R).astype(float)
    u = np.ones(R) if seed % 2 else rng.integers(1, 3, R).astype(float)
    x0 = rng.integers(-2, 3, n).astype(float) if seed % 3 else rng.normal(size=n)
    pol = finish_l1(G, g, u, x0)
    check_optimal(G, g, u, pol, highs_l1(G, g, u))


@pytest.mark.parametrize("seed", range(8))
def test_finish_feasibility_matches_highs(seed):
    """The min-max finish (primal simplex; square bases through one inverse) against HiGHS, on random
    and on degenerate integer rows, from a random start."""
    from dualoutlier_jax.solvers.finish import finish_feasibility

    rng = np.random.default_rng(seed)
    R, n = int(rng.integers(20, 600)), int(rng.integers(1, 9))
    if seed % 2:
        G, g = rng.integers(-3, 4, size=(R, n)).astype(float), rng.integers(-5, 6, size=R).astype(float)
    else:
        G, g = rng.normal(size=(R, n)), rng.normal(size=R) + 1.0
    pol = finish_feasibility(G, g, rng.normal(size=n))
    _, reference, *_ = solve_lp_highs(sp.csr_matrix(G), g, np.ones(1), True, {})
    assert pol.ok, pol.message
    assert pol.value == pytest.approx(reference, rel=1e-9, abs=1e-12)
    assert float(max(0.0, (G @ pol.x - g).max())) == pytest.approx(pol.value, rel=1e-12, abs=1e-12)
    if pol.value > 0:  # vertex duals: y >= 0, sum 1, G^T y = 0, -g^T y = value, at most n + 1 of them
        assert np.all(pol.y >= 0) and pol.y.sum() == pytest.approx(1.0)
        assert np.abs(G.T @ pol.y).max() <= 1e-9 * (1 + np.abs(G).max())
        assert float(-g @ pol.y) == pytest.approx(pol.value, rel=1e-9)
        assert np.count_nonzero(pol.y) <= n + 1


@pytest.mark.parametrize("seed", range(4))
def test_finish_feasibility_with_repeated_rows_an_unused_column_and_a_zero_optimum(seed):
    """Every row twice (degenerate vertices: a row and its copy tie at every point), a column no row touches
    (the row-space coordinates), and a consistent system (s = 0 reached on an edge): HiGHS's value, vertex duals
    that prove it, and for s = 0 a point that satisfies every row."""
    from dualoutlier_jax.solvers.finish import finish_feasibility

    rng = np.random.default_rng(100 + seed)
    R, n = 60, 6
    base = rng.integers(-3, 4, size=(R, n - 1)).astype(float)
    G = np.hstack([np.vstack([base, base]), np.zeros((2 * R, 1))])
    g = np.tile(rng.integers(-5, 6, size=R).astype(float), 2)
    if seed % 2:
        g = g + 10.0  # consistent: the optimum is s = 0, reached after a few pivots from x0
    x0 = 5.0 * rng.normal(size=n)
    pol = finish_feasibility(G, g, x0)
    _, reference, *_ = solve_lp_highs(sp.csr_matrix(G), g, np.ones(1), True, {})
    assert pol.ok, pol.message
    assert pol.value == pytest.approx(max(reference, 0.0), rel=1e-9, abs=1e-12)
    assert float(max(0.0, (G @ pol.x - g).max())) == pytest.approx(pol.value, rel=1e-12, abs=1e-12)
    assert pol.x[-1] == x0[-1]  # the untouched unknown keeps its start
    if pol.value > 0:
        assert np.all(pol.y >= 0) and pol.y.sum() == pytest.approx(1.0)
        assert np.abs(G.T @ pol.y).max() <= 1e-9 * (1 + np.abs(G).max())
        assert float(-g @ pol.y) == pytest.approx(pol.value, rel=1e-9)
    else:
        assert seed % 2 and np.all(G @ pol.x - g <= 1e-9)


def test_finish_l1_mixed_random_and_integer_rows_from_near_and_far_starts():
    """60 programs in one seeded stream (a third with integer rows in {-2..2}); case 27 used to cycle in the
    perturbed solve (its near-ties fell under the tie tolerance) until that solve classified rows by sign."""
    rng = np.random.default_rng(1)
    for case in range(60):
        n, R = int(rng.integers(2, 6)), int(rng.integers(100, 400))
        if case % 3 == 0:
            G, g = rng.integers(-2, 3, (R, n)).astype(float), rng.integers(-2, 3, R).astype(float)
        else:
            G, g = rng.standard_normal((R, n)), rng.standard_normal(R)
        u = rng.uniform(0.5, 2, R)
        x0 = rng.standard_normal(n) * (3 if case % 2 else 0.01)
        check_optimal(G, g, u, finish_l1(G, g, u, x0, 1000), highs_l1(G, g, u))


@pytest.mark.parametrize("seed", range(4))
def test_finish_feasibility_with_nearly_dependent_rows_is_exact_or_says_it_failed(seed):
    """Rows that are combinations of others up to 1e-10..1e-7 (the edge's Gram-Schmidt basis then joins a nearly
    dependent row and its edge is checked against the least-squares one): every answer that claims success has
    HiGHS's value and a point at that value."""
    from dualoutlier_jax.solvers.finish import finish_feasibility

    for case in range(25):
        rng = np.random.default_rng(1000 * seed + case)
        n = int(rng.integers(3, 9))
        R = int(rng.integers(2 * n, 60))
        G = rng.normal(size=(R, n))
        eps = 10.0 ** rng.uniform(-10, -7)
        for _ in range(R // 2):
            j, k = rng.integers(0, R, 2)
            G[rng.integers(0, R)] = G[j] + G[k] * rng.normal() + eps * rng.normal(size=n)
        g = rng.normal(size=R) + (3.0 if case % 3 == 0 else 0.0)
        pol = finish_feasibility(G, g, 3.0 * rng.normal(size=n))
        if not pol.ok:
            continue
        _, reference, *_ = solve_lp_highs(sp.csr_matrix(G), g, np.ones(1), True, {})
        assert pol.value == pytest.approx(max(reference, 0.0), rel=1e-7, abs=1e-9)
        assert float(max(0.0, (G @ pol.x - g).max())) == pytest.approx(pol.value, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("seed", range(9))
def test_socp_feasibility_by_cuts_matches_clarabel_from_far_starts(seed):
    """The feasibility SOCP from a point alone (cut LPs, then Newton) against Clarabel on the same cones:
    the same value, and multipliers that are a certificate (z >= 0, sum 1, ||w_i|| <= z_i, at most n + 1
    cones); on a consistent set (seeds 3-8: the cut LPs reach s = 0 on the boundary of the cut region and must
    look inside it), value 0 and a point inside every cone, within the default 8 rounds."""
    from dualoutlier_jax.problems.homography import homography_problem
    from dualoutlier_jax.reference import ExactBackend
    from dualoutlier_jax.solvers.finish import socp_feasibility_by_cuts
    from dualoutlier_jax.synthetic import paper_homography_scene

    scene = paper_homography_scene(seed, num_points=80)
    problem = homography_problem(scene.src, scene.dst, 5.0, "l2")
    active = np.asarray(problem.mask, bool)
    if seed >= 3:  # the measurements within 0.8-1.0 delta of the true homography: consistent
        from dualoutlier_jax.problems.fractional import residuals
        from dualoutlier_jax.problems.homography import x_from_homography

        within = (4.0, 4.75, 5.0)[seed % 3]
        active = active & (np.asarray(residuals(problem, x_from_homography(problem, scene.H_true))) <= within)
    idx = np.flatnonzero(active)
    A, b, c, d = (np.asarray(getattr(problem, name))[idx] for name in ("A", "b", "c", "d"))
    delta = float(problem.delta)
    x0 = np.random.default_rng(seed).normal(size=problem.n)
    x, value, z, w, ok, message = socp_feasibility_by_cuts(A, b, c, d, delta, x0)
    exact = ExactBackend().solve(problem, "feasibility", active=active)
    assert ok, message
    h = np.linalg.norm(np.einsum("mkn,n->mk", A, x) + b, axis=1) - delta * (c @ x + d)
    assert max(0.0, float(h.max())) == pytest.approx(value, rel=1e-9, abs=1e-12)
    if exact.value <= 1e-9:
        assert value == 0.0 and h.max() <= 1e-12  # inside every cone, to rounding
        return
    assert value == pytest.approx(exact.value, rel=1e-6)
    assert np.all(z >= 0) and z.sum() == pytest.approx(1.0) and np.count_nonzero(z) <= problem.n + 1
    assert np.all(np.linalg.norm(w, axis=1) <= z * (1 + 1e-12))
