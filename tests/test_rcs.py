"""The ``rcs`` backend (JAX interior point on the reduced camera system): its Newton systems against a dense solve,
its programs against ``ipm`` and HiGHS, both algorithms' removed sets, errors, and the dinosaur."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

from dualoutlier_jax.algorithms import iterated_dual_host, l1_host, resolve_backend
from dualoutlier_jax.problems.homography import homography_problem
from dualoutlier_jax.problems.known_rotation import known_rotation_problem
from dualoutlier_jax.problems.rows import host_rows
from dualoutlier_jax.solvers import rcs, rcs_ipm, schur
from dualoutlier_jax.solvers.ipm import IPMBackend, _NormalSolver
from dualoutlier_jax.solvers.precision import Float64Required
from dualoutlier_jax.solvers.rcs import RCSBackend, problem_layout, program_rows, standard_form
from dualoutlier_jax.solvers.rcs_ipm import Rows, apply_A, apply_AT, iterate, measures, normal_solver, start
from dualoutlier_jax.solvers.standard_form import REFINE_SHARE, refinement_floor
from dualoutlier_jax.status import RESULTS
from dualoutlier_jax.synthetic import paper_homography_scene

pytest.importorskip("cvxpy")
pytest.importorskip("highspy")
from dualoutlier_jax.reference import ExactBackend  # noqa: E402

_tm = jax.tree_util.tree_map
DINO = Path(__file__).resolve().parents[2] / "shared" / "data" / "oxford_dinosaur"
RCS = RCSBackend()
CAMERA_SOLVERS = list(schur.CAMERA_SOLVERS)


def relative(a, b):
    return abs(a - b) / (1.0 + abs(b))


def dense_rows(problem):
    """The rows ``G``, dense ``(m r, 3P + 3C)``, on the unknowns ``(X, T)`` (camera 0's ``T`` included, zero)."""
    coef, _ = host_rows(problem)
    m, r, _ = coef.shape
    P = int(problem.aux["num_points"])
    C = int(problem.aux["Q"].shape[0])
    cols = np.asarray(problem.cols)
    camera = np.where(cols[:, 3] >= 3 * P, (cols[:, 3] - 3 * P) // 3 + 1, 0)
    G = np.zeros((m * r, 3 * P + 3 * C))
    for i in range(m):
        rows = slice(i * r, (i + 1) * r)
        G[rows, cols[i, 0] : cols[i, 0] + 3] = coef[i, :, :3]
        G[rows, 3 * P + 3 * camera[i] : 3 * P + 3 * camera[i] + 3] = coef[i, :, 3:]
    return G, P, C


@pytest.fixture(scope="module")
def repeated_views():
    """The shared scene with ten observations seen twice (the same point in the same camera, another pixel): pairs
    of distinct observations of one point in one camera, which add to a camera's own block of ``S``."""
    from dualoutlier_jax.synthetic import known_rotation_scene

    scene = known_rotation_scene(4, num_cameras=5, num_points=30, outlier_fraction=0.08, noise_px=0.3)
    again = np.arange(10)
    uv = np.concatenate([scene.uv, scene.uv[again] + 0.5])
    cam_idx = np.concatenate([scene.cam_idx, scene.cam_idx[again]])
    point_idx = np.concatenate([scene.point_idx, scene.point_idx[again]])
    return known_rotation_problem(scene.cameras, cam_idx, point_idx, uv, 3.0)


@pytest.mark.parametrize("pair_chunk", [None, 7])
@pytest.mark.parametrize("scene", ["sfm_problem", "repeated_views"])
@pytest.mark.parametrize("camera_solver", CAMERA_SOLVERS)
@pytest.mark.parametrize("program", ["l1", "feasibility"])
def test_reduced_system_direction_equals_dense_normal_solve(
    request, monkeypatch, scene, program, camera_solver, pair_chunk
):
    """The Schur-complement solve of ``A D A^T v = r`` (bordered for the feasibility column) equals a dense solve of
    the full normal matrix, with weights spanning twelve orders of magnitude and a third of the rows frozen, for
    both camera solvers (Cholesky of the dense ``S``, preconditioned CG on ``S`` matrix-free), also where a point is
    seen twice by one camera, and with the observation pairs summed in many padded chunks (``pair_chunk``)."""
    if pair_chunk is not None:
        monkeypatch.setattr(schur, "PAIR_CHUNK", pair_chunk)
    if scene == "repeated_views" and camera_solver == "cg":
        request.applymarker(
            pytest.mark.xfail(
                strict=True,
                reason="known limit of the CG camera solver (the default above 2,000 cameras): with a third of the "
                "rows frozen, points left with nearly singular blocks make the matrix-free product of S lose digits "
                "(3e-11 relative) and CG stall or diverge (measured: 1,000 steps, errors of 6e-7 to 1e8 relative); "
                "Cholesky is exact here",
            )
        )
    sfm_problem = request.getfixturevalue(scene)
    rng = np.random.default_rng(0)
    coef, rhs = program_rows(sfm_problem)
    r, m = rhs.shape
    live = rng.uniform(size=(m, r)) > 0.3
    prog, sizes = standard_form(problem_layout(sfm_problem), program, coef, rhs, np.ones((m, r)), live, 0.0)
    sizes = sizes._replace(camera_solver=camera_solver)
    C = sizes.cameras
    padding = int(np.sum(np.asarray(prog.layout.pair_block) == C * C))
    assert (prog.layout.pair_a.shape[0] > 1 and padding > 0) if pair_chunk else prog.layout.pair_a.shape[0] == 1
    D_obs = np.where(live, 10.0 ** rng.uniform(-6, 6, size=(m, r)), 0.0)
    D = Rows(jnp.asarray(D_obs.T), jnp.full((sizes.extra,), 0.7))  # observations last, as the program's rows
    G, P, C = dense_rows(sfm_problem)
    A = G.T
    d = D_obs.reshape(-1)
    if program == "feasibility":
        A = np.block([[A, np.zeros((A.shape[0], 1))], [np.ones((1, A.shape[1])), np.ones((1, 1))]])
        d = np.concatenate([d, [0.7]])
    N = A @ (d[:, None] * A.T)
    empty = np.flatnonzero(np.abs(N).sum(axis=1) == 0)  # camera 0 (the gauge) and any untouched column
    N[empty, empty] = 1.0
    rhs_vec = rng.normal(size=N.shape[0])
    rhs_vec[empty] = 0.0
    expected = np.linalg.solve(N, rhs_vec)
    parts = (rhs_vec[: 3 * P].reshape(P, 3).T, rhs_vec[3 * P : 3 * P + 3 * C].reshape(C, 3).T, rhs_vec[3 * P + 3 * C :])
    solve = jax.jit(lambda prog, D, parts: normal_solver(prog, sizes, D, 0.0)(parts))
    X, T, theta = solve(prog, D, tuple(jnp.asarray(p) for p in parts))
    got = np.concatenate([np.ravel(X.T), np.ravel(T.T), np.ravel(theta)])
    assert np.linalg.norm(got - expected) <= 1e-8 * np.linalg.norm(expected)


def test_refinement_floor_is_a_tenth_of_the_larger_of_the_primal_residual_and_tol():
    """One formula for numpy floats and traced scalars: ``REFINE_SHARE (1 + ||b||) max(primal residual, tol)``."""
    assert REFINE_SHARE == 0.1
    assert refinement_floor(1e-3, 2.0, 1e-10) == pytest.approx(2e-4, rel=1e-12)
    assert refinement_floor(1e-12, 2.0, 1e-10) == pytest.approx(2e-11, rel=1e-12)
    traced = jax.jit(refinement_floor)(jnp.asarray(1e-3), jnp.asarray(2.0), jnp.asarray(1e-10))
    assert float(traced) == pytest.approx(2e-4, rel=1e-12)


@pytest.mark.parametrize("program", ["l1", "feasibility"])
def test_refinement_stops_below_the_floor(sfm_problem, program):
    """A solve refines until its residual is at most ``stop_below``: with an infinite floor it is the single reduced
    solve, unrefined; with none its residual is far smaller (the rows' weights span twelve orders, so one solve is
    not exact); the host ``ipm``'s solver follows the same rule."""
    prog, sizes = _program(sfm_problem, program)
    rng = np.random.default_rng(3)
    live = np.asarray(prog.live.obs)
    D = Rows(jnp.asarray(np.where(live, 10.0 ** rng.uniform(-6, 6, live.shape), 0.0)), jnp.full((sizes.extra,), 0.7))
    rT = rng.normal(size=(3, sizes.cameras))
    rT[:, 0] = 0.0  # the gauge camera has no columns
    r = (jnp.asarray(rng.normal(size=(3, sizes.points))), jnp.asarray(rT), jnp.ones((sizes.extra,)))

    @jax.jit
    def residual(D, r, stop_below):
        solve = normal_solver(prog, sizes, D, 1e-15)
        solution = solve(r, stop_below)
        applied = apply_A(prog, sizes, _tm(jnp.multiply, D, apply_AT(prog, sizes, solution)))
        return jnp.sqrt(sum(jnp.sum((a - b) ** 2) for a, b in zip(applied, r)))

    refined, unrefined = float(residual(D, r, 0.0)), float(residual(D, r, jnp.inf))
    assert refined < 1e-3 * unrefined  # measured: 2e-12 against 8e-9
    between = float(np.sqrt(refined * unrefined))
    assert float(residual(D, r, between)) <= between  # a floor between the two is met

    G, _, _ = dense_rows(sfm_problem)
    A = sp.csr_matrix(G[:, np.abs(G).sum(axis=0) > 0].T)
    d = 10.0 ** rng.uniform(-6, 6, A.shape[1])
    normal = _NormalSolver(A, d, 1e-15)
    rhs = rng.normal(size=A.shape[0])
    assert np.array_equal(normal.solve(rhs, np.inf), normal.factor.solve(rhs))
    host_residual = lambda floor: np.linalg.norm(rhs - normal.matrix @ normal.solve(rhs, floor))  # noqa: E731
    assert host_residual(0.0) < 0.5 * host_residual(np.inf)  # measured: 3.5e-10 against 2.7e-9


def _program(problem, program):
    coef, rhs = program_rows(problem)
    r, m = rhs.shape
    costs, live = np.ones((m, r)), np.ones((m, r), bool)
    return standard_form(problem_layout(problem), program, coef, rhs, costs, live, 0.0)


@pytest.mark.parametrize("program", ["l1", "feasibility"])
def test_iterate_reports_the_measures_of_the_state_it_steps_from(sfm_problem, program):
    """The host judges an iterate by the measures :func:`iterate` returns with the step from it: those of the given
    state (from the residuals of its own step), not of the new one."""
    prog, sizes = _program(sfm_problem, program)
    state = start(prog, sizes, 1e-15)
    for _ in range(3):
        new, values, finite = iterate(prog, sizes, state, 1e-15, 1e-10, False)
        assert bool(finite)
        np.testing.assert_allclose(values, measures(prog, sizes, state), rtol=1e-10, atol=1e-300)
        assert not np.allclose(values, measures(prog, sizes, new), rtol=1e-3)
        state = new


@pytest.mark.parametrize("program", ["l1", "feasibility"])
def test_measures_equal_a_dense_evaluation(sfm_problem, program):
    """The termination measures of an iterate, against the standard form evaluated with the dense rows ``G``:
    ``||b - A y|| / (1 + ||b||)``, ``||c - A^T lambda - z + w|| / (1 + ||c||)``, the relative gap and ``mu``
    (``b`` is 0 but for the feasibility program's 1, so its primal residual is scaled by 2)."""
    prog, sizes = _program(sfm_problem, program)
    state = start(prog, sizes, 1e-15)
    for _ in range(2):  # an iterate off the start, where every residual is nonzero
        state, _, _ = iterate(prog, sizes, state, 1e-15, 1e-10, False)
    ours = np.asarray(measures(prog, sizes, state))

    G, P, C = dense_rows(sfm_problem)
    m, E = sfm_problem.num_measurements, sizes.extra
    flat = lambda rows: np.concatenate([np.asarray(rows.obs)[:, :m].T.reshape(-1), np.asarray(rows.extra)])  # noqa: E731
    y, z, w, c, u = (flat(v) for v in (state.y, state.z, state.w, prog.c, prog.upper))
    bounded = flat(prog.bounded).astype(bool)
    X, T, theta = (np.asarray(part) for part in state.lam)
    lam = np.concatenate([X.T.reshape(-1), T.T.reshape(-1), theta])
    A = np.block([[G.T, np.zeros((G.shape[1], E))], [np.ones((E, G.shape[0] + E))]])
    b = np.concatenate([np.zeros(G.shape[1]), np.ones(E)])
    primal = c @ y
    gap = abs(primal - (b @ lam - u[bounded] @ w[bounded])) / (1.0 + abs(primal))
    mu = (y @ z + (u - y)[bounded] @ w[bounded]) / (y.size + bounded.sum())
    dense = [
        np.linalg.norm(b - A @ y) / (1.0 + np.linalg.norm(b)),
        np.linalg.norm(c - A.T @ lam - z + w) / (1.0 + np.linalg.norm(c)),
        gap,
        mu,
    ]
    assert dense[0] > 1e-6  # an iterate off the primal constraints, where the residual's scale shows
    np.testing.assert_allclose(ours, dense, rtol=1e-9, atol=1e-13)


@pytest.mark.parametrize("program", ["l1", "feasibility"])
def test_iteration_limit_matches_ipm_step_for_step(sfm_problem, program):
    """Stopped at the iteration limit, ``rcs`` returns the iterate after that many steps, judged by its own measures
    (the host loop's last pass measures the state it does not step from), as the host ``ipm`` does."""
    ours = RCSBackend(max_iterations=3).solve(sfm_problem, program)
    ipm = IPMBackend(max_iterations=3).solve(sfm_problem, program)
    assert ours.status == ipm.status == RESULTS.iteration_limit
    assert ours.iterations == ipm.iterations == 3
    np.testing.assert_allclose(ours.row_dual, ipm.row_dual, rtol=1e-6, atol=1e-9)
    assert ours.message == ipm.message


def test_a_factorisation_failing_at_every_regularisation_ends_the_pass(sfm_problem):
    """Where the step is not finite at the regularisation, 1e3 and 1e6 times it (in that order, from the same state),
    the pass stops with the host ipm's status and message, and returns the iterate it could not step from."""
    prog, sizes = _program(sfm_problem, "l1")
    first = start(prog, sizes, 1e-15)
    expected = first
    for _ in range(2):
        expected = iterate(prog, sizes, expected, 1e-15, 1e-10, False)[0]
    calls, states = [], []

    def failing_from_the_third(prog, sizes, state, regularisation, tol, cautious):
        calls.append(regularisation)
        states.append(state)
        new, values, finite = iterate(prog, sizes, state, regularisation, tol, cautious)
        return new, values, finite & (len(calls) <= 2)

    method = rcs_ipm.Method(start, failing_from_the_third, measures)
    solution = rcs_ipm._one_pass(prog, sizes, first, 1e-15, 1e-10, 50, False, method)
    assert solution.status == RESULTS.numerical_error
    assert solution.message == "singular normal matrix at iteration 2"
    assert solution.iterations == 2
    assert calls == [1e-15, 1e-15, 1e-15, 1e-12, 1e-9]
    assert states[2] is states[3] is states[4]  # every retry from the state it could not step from
    np.testing.assert_array_equal(np.asarray(solution.y.obs), np.asarray(expected.y.obs))


def test_an_indefinite_normal_matrix_is_reported_singular(sfm_problem):
    """Unmocked: from a state whose duals ``z`` are all negative the weights ``D`` are negative, no regularisation
    makes the normal matrix definite, and the pass stops with "singular normal matrix" at that iterate (its measures
    being finite), returning it."""
    prog, sizes = _program(sfm_problem, "l1")
    state = start(prog, sizes, 1e-15)
    state = state._replace(z=Rows(-state.z.obs, -state.z.extra))
    assert np.all(np.isfinite(measures(prog, sizes, state)))
    for reg in (1e-15, 1e-12, 1e-9):
        assert not bool(iterate(prog, sizes, state, reg, 1e-10, False)[2])
    solution = rcs_ipm._one_pass(prog, sizes, state, 1e-15, 1e-10, 50, False, rcs_ipm.LP)
    assert solution.status == RESULTS.numerical_error
    assert solution.message == "singular normal matrix at iteration 0"
    np.testing.assert_array_equal(np.asarray(solution.y.obs), np.asarray(state.y.obs))


def test_auto_camera_solver_is_cholesky_up_to_the_threshold_and_cg_beyond(sfm_problem, monkeypatch):
    """``camera_solver="auto"`` (the default) factorises the camera system of up to ``AUTO_CHOLESKY_CAMERAS`` cameras
    and takes conjugate gradients beyond, with CG's own result."""
    used, original = [], rcs.solve_program

    def spy(prog, sizes, **options):
        used.append(sizes.camera_solver)
        return original(prog, sizes, **options)

    monkeypatch.setattr(rcs, "solve_program", spy)
    cameras = problem_layout(sfm_problem)[2]
    monkeypatch.setattr(rcs, "AUTO_CHOLESKY_CAMERAS", cameras)
    at = RCSBackend().solve(sfm_problem, "l1")
    monkeypatch.setattr(rcs, "AUTO_CHOLESKY_CAMERAS", cameras - 1)
    beyond = RCSBackend().solve(sfm_problem, "l1")
    cg = RCSBackend(camera_solver="cg").solve(sfm_problem, "l1")
    cholesky = RCSBackend(camera_solver="cholesky").solve(sfm_problem, "l1")
    assert used == ["cholesky", "cg", "cg", "cholesky"]
    assert at.status == RESULTS.optimal and beyond.status == RESULTS.optimal
    np.testing.assert_array_equal(at.row_dual, cholesky.row_dual)
    np.testing.assert_array_equal(beyond.row_dual, cg.row_dual)


def test_auto_camera_solver_threshold():
    """The documented threshold: Cholesky up to 2,000 cameras, CG from 2,001; an explicit choice is kept."""
    assert rcs.camera_solver_for("auto", 2000) == "cholesky" and rcs.camera_solver_for("auto", 2001) == "cg"
    assert rcs.camera_solver_for("cg", 10) == "cg" and rcs.camera_solver_for("cholesky", 10**5) == "cholesky"


@pytest.mark.parametrize("camera_solver", CAMERA_SOLVERS)
@pytest.mark.parametrize("program", ["l1", "feasibility"])
def test_programs_match_ipm_and_highs(sfm_problem, program, camera_solver):
    ours = RCSBackend(camera_solver=camera_solver).solve(sfm_problem, program)
    ipm = IPMBackend().solve(sfm_problem, program)
    exact = ExactBackend().solve(sfm_problem, program)
    assert ours.status == RESULTS.optimal and ours.interior_duals
    assert relative(ours.value, ipm.value) <= 1e-8
    assert relative(ours.value, exact.value) <= 1e-8
    assert ours.iterations == ipm.iterations  # the same method, step for step
    np.testing.assert_allclose(ours.row_dual, ipm.row_dual, atol=1e-7)


def test_weights_active_and_slack_lower_match_ipm(sfm_problem):
    m = sfm_problem.num_measurements
    rng = np.random.default_rng(1)
    weights = rng.uniform(0.5, 2.0, m)
    weights[:3] = 0.0
    active = rng.uniform(size=m) > 0.2
    cases = [
        ("l1", {"weights": weights}),
        ("l1", {"active": active}),
        ("feasibility", {"active": active}),
        ("feasibility", {"active": active, "slack_lower": -float(sfm_problem.delta)}),
    ]
    for program, kwargs in cases:
        ours, ipm = RCS.solve(sfm_problem, program, **kwargs), IPMBackend().solve(sfm_problem, program, **kwargs)
        assert ours.status == RESULTS.optimal and ipm.status == RESULTS.optimal
        assert relative(ours.value, ipm.value) <= 1e-8, (program, kwargs.keys())
        if "active" in kwargs:
            assert np.all(ours.row_dual[~active] == 0) and np.all(ours.row_slack[~active] == 0)


@pytest.mark.parametrize("camera_solver", CAMERA_SOLVERS)
def test_both_algorithms_remove_what_ipm_and_highs_remove(sfm_problem, camera_solver):
    for algorithm in (l1_host, iterated_dual_host):
        ours = algorithm(sfm_problem, RCSBackend(camera_solver=camera_solver))
        assert ours.status == RESULTS.certified, ours.message
        assert ours.backend == "rcs"
        np.testing.assert_array_equal(ours.inliers, algorithm(sfm_problem, "ipm").inliers)
        np.testing.assert_array_equal(ours.inliers, algorithm(sfm_problem, ExactBackend()).inliers)
        if algorithm is iterated_dual_host:
            assert all(c.valid for c in ours.certificates)


def test_backends_say_which_problems_they_solve(sfm_problem):
    """``rcs`` takes single known-rotation LPs only (what readmit's track program consults); a backend without a
    ``solves`` method takes every problem."""
    from dualoutlier_jax.algorithms.backends import solves
    from dualoutlier_jax.problems.fractional import stack_problems

    scene = paper_homography_scene(0, num_points=20)
    homography = homography_problem(scene.src, scene.dst, 5.0)
    assert solves("rcs", sfm_problem) and RCS.solves(sfm_problem)
    assert not solves("rcs", homography)
    assert not solves(RCS, stack_problems([sfm_problem, sfm_problem]))
    assert not solves(RCS, homography_problem(scene.src, scene.dst, 5.0, norm="l2"))
    assert solves("ipm", homography) and solves(IPMBackend(), sfm_problem)


def test_errors(sfm_problem):
    assert resolve_backend("rcs").name == "rcs"
    scene = paper_homography_scene(0, num_points=20)
    with pytest.raises(ValueError, match="known-rotation.*'homography'"):
        RCS.solve(homography_problem(scene.src, scene.dst, 5.0), "l1")
    with pytest.raises(ValueError, match="program must be"):
        RCS.solve(sfm_problem, "socp")
    with pytest.raises(ValueError, match="no active"):
        RCS.solve(sfm_problem, "l1", active=np.zeros(sfm_problem.num_measurements, bool))
    with pytest.raises(ValueError, match="tol"):
        RCSBackend(tol=2.0)
    with pytest.raises(ValueError, match="camera_solver"):
        RCSBackend(camera_solver="lu")
    with jax.enable_x64(False), pytest.raises(Float64Required, match="rcs"):
        RCS.solve(sfm_problem, "l1")


def test_eliminate_refuses_unknown_solvers_and_cg_on_wide_camera_blocks():
    """``schur.eliminate`` takes ``"cholesky"`` for camera blocks of any size and ``"cg"`` for 3x3 ones only (its
    preconditioner inverts 3x3 blocks in closed form); anything else is an error naming the choice."""
    layout = schur.make_layout(np.array([0, 0, 1, 1]), np.array([0, 1, 0, 1]), 2)
    coef = jnp.asarray(np.random.default_rng(5).normal(size=(3 + 6, 2, 4)))
    D = jnp.ones((2, 4))
    blocks = schur.normal_blocks(coef, layout, D, 2, 2)
    assert blocks.U.shape == (3, 3, 2) and blocks.V.shape == (6, 6, 2) and blocks.W.shape == (3, 6, 4)
    U, V = (schur.regularised(b, 0.1, 1.0) for b in blocks[:2])
    assert schur.eliminate(coef, layout, D, blocks, U, V, "cholesky").chol.shape == (12, 12)
    with pytest.raises(ValueError, match="'cg' takes 3x3 camera blocks.*6x6"):
        schur.eliminate(coef, layout, D, blocks, U, V, "cg")
    with pytest.raises(ValueError, match="camera_solver must be one of"):
        schur.eliminate(coef, layout, D, blocks, U, V, "lu")


@pytest.mark.slow
@pytest.mark.skipif(not (DINO / "viff.xy").is_file(), reason="dinosaur data not present")
def test_dinosaur_matches_ipm(monkeypatch):
    """The dinosaur (16,432 observations, 36 cameras, 98,592 rows, where PDHG does not converge): Algorithm 2's
    objective and removed set equal ``ipm``'s (and Algorithm 1's removed sets, step by step), every set of both
    backends certified. (This is also ``ipm``'s dinosaur test: one run of its two algorithms serves both.)"""
    from dualoutlier_jax.io import load_dinosaur

    data = load_dinosaur(DINO / "viff.xy", DINO / "dino_Ps.mat")
    problem = known_rotation_problem(data.cameras, data.cam_idx, data.point_idx, data.uv, 5.0)
    # Algorithm 2's L1 program on the whole problem, as each backend solves it inside l1_host (one solve per backend,
    # not a second one outside it): its objective is compared below.
    l1_programs = {}
    for name, cls in (("ipm", IPMBackend), ("rcs", RCSBackend)):

        def recording(self, problem, program, *, _solve=cls.solve, _name=name, **kwargs):
            solution = _solve(self, problem, program, **kwargs)
            if program == "l1" and kwargs.get("active") is None:
                l1_programs.setdefault(_name, solution)
            return solution

        monkeypatch.setattr(cls, "solve", recording)
    for backend in ("ipm", "rcs"):
        alg2, alg1 = l1_host(problem, backend), iterated_dual_host(problem, backend)
        for result in (alg2, alg1):
            assert result.status == RESULTS.certified, (backend, result.message)
        assert 100 <= alg2.n_removed <= 120  # the exact optimum removes 108 (experiments/results/table2)
        assert all(c.valid for c in alg1.certificates)
        assert alg1.max_inlier_residual <= 5.0 * (1 + 1e-6)
        if backend == "ipm":
            reference = alg2, alg1
    ours, ipm = l1_programs["rcs"], l1_programs["ipm"]
    assert ours.status == RESULTS.optimal and relative(ours.value, ipm.value) <= 1e-8
    np.testing.assert_array_equal(alg2.inliers, reference[0].inliers)
    assert [list(r) for r in alg1.removed_per_iteration] == [list(r) for r in reference[1].removed_per_iteration]


FOUR_DEVICES = """
import json
import jax
import numpy as np
jax.config.update("jax_enable_x64", True)
from dualoutlier_jax.algorithms import iterated_dual_host, l1_host
from dualoutlier_jax.problems.known_rotation import known_rotation_problem
from dualoutlier_jax.sharding import device_mesh
from dualoutlier_jax.solvers.rcs import RCSBackend, problem_layout, program_rows, shard_program, standard_form
from dualoutlier_jax.status import to_json
from dualoutlier_jax.synthetic import known_rotation_scene

scene = known_rotation_scene(4, num_cameras=5, num_points=30, outlier_fraction=0.08, noise_px=0.3)
problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 3.0)
mesh = device_mesh("obs")
four = RCSBackend(mesh=mesh)
coef, rhs = program_rows(problem)
rows = rhs.T.shape
prog, _ = standard_form(problem_layout(problem), "l1", coef, rhs, np.ones(rows), np.ones(rows, bool), 0.0)
report = {"devices": len(jax.devices()), "shards": len(shard_program(prog, mesh).coef.sharding.device_set)}
for program in ("l1", "feasibility"):
    b = four.solve(problem, program)
    report[program] = {"value": b.value, "x": b.x.tolist(), "row_dual": b.row_dual.tolist(),
                       "status": to_json(b.status)}
for name, algorithm in (("alg2", l1_host), ("alg1", iterated_dual_host)):
    b = algorithm(problem, four)
    report[name] = {"inliers": b.inliers.tolist(), "steps": [list(map(int, r)) for r in b.removed_per_iteration],
                    "status": to_json(b.status)}
print("REPORT" + json.dumps(report))
"""


@pytest.mark.slow  # a fresh process compiles both programs for the mesh
def test_sharded_over_four_devices_equals_one_device(sfm_problem):
    """The observations split over 4 simulated CPU devices (a subprocess) give one device's values to rounding and
    the same removed sets, step by step (the one-device runs are this process's)."""
    import json
    import os
    import subprocess
    import sys

    env = dict(
        os.environ, XLA_FLAGS=os.environ["XLA_FLAGS"] + " --xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu"
    )
    proc = subprocess.run([sys.executable, "-c", FOUR_DEVICES], capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(next(line for line in proc.stdout.splitlines() if line.startswith("REPORT"))[6:])
    assert report["devices"] == 4 and report["shards"] == 4
    for program in ("l1", "feasibility"):
        one, four = RCS.solve(sfm_problem, program), report[program]
        assert four["status"] == "optimal"
        assert relative(four["value"], one.value) <= 1e-10
        np.testing.assert_allclose(four["x"], one.x, atol=1e-6)
        np.testing.assert_allclose(four["row_dual"], one.row_dual, atol=1e-6)
    for name, algorithm in (("alg2", l1_host), ("alg1", iterated_dual_host)):
        one, four = algorithm(sfm_problem, RCS), report[name]
        assert four["status"] == "certified"
        np.testing.assert_array_equal(four["inliers"], one.inliers)
        assert four["steps"] == [list(map(int, r)) for r in one.removed_per_iteration]
