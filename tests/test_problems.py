"""Problem builders: residuals against direct numpy geometry, charts, stacking, input validation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dualoutlier_jax import synthetic
from dualoutlier_jax.problems.fractional import (
    denominators,
    depth_violations,
    host_copy,
    residuals,
    stack_problems,
    unstack_problems,
    user_delta,
)
from dualoutlier_jax.problems.homography import homography_from_x, homography_problem, x_from_homography
from dualoutlier_jax.problems.known_rotation import (
    decode_known_rotation,
    known_rotation_problem,
    known_rotation_x,
)
from dualoutlier_jax.problems.rows import explicit_program
from dualoutlier_jax.problems.triangulation import triangulation_1d_problem, triangulation_problem


def _transfer(H, src, dst, norm):
    h = np.c_[src, np.ones(len(src))] @ H.T
    diff = h[:, :2] / h[:, 2:3] - dst
    return np.abs(diff).max(axis=1) if norm == "linf" else np.linalg.norm(diff, axis=1)


def _reprojection(cameras, X, uv, norm):
    h = np.einsum("mab,mb->ma", cameras[:, :, :3], X) + cameras[:, :, 3]
    diff = h[:, :2] / h[:, 2:3] - uv
    return np.abs(diff).max(axis=1) if norm == "linf" else np.linalg.norm(diff, axis=1)


@pytest.fixture(scope="module")
def homography_scene():
    return synthetic.paper_homography_scene(0)


# ---------------------------------------------------------------- homography


@pytest.mark.parametrize("norm", ["linf", "l2"])
def test_homography_residuals_are_pixel_transfer_errors(homography_scene, norm):
    sc = homography_scene
    problem = homography_problem(sc.src, sc.dst, 5.0, norm=norm)
    assert (problem.n, problem.measurement_dim, problem.kind, problem.dense) == (8, 2, "homography", True)
    x = x_from_homography(problem, sc.H_true)
    r = np.asarray(residuals(problem, x))
    ahead = np.asarray(denominators(problem, x)) > 0
    assert ahead[~sc.is_outlier].all()
    np.testing.assert_allclose(r[ahead], _transfer(sc.H_true, sc.src, sc.dst, norm)[ahead], rtol=1e-9, atol=1e-9)
    assert np.all(np.isinf(r[~ahead]))
    np.testing.assert_allclose(float(problem.delta_user), 5.0, rtol=1e-12)


def test_homography_chart_round_trip(homography_scene):
    sc = homography_scene
    problem = homography_problem(sc.src, sc.dst, 5.0)
    x = x_from_homography(problem, -3.0 * sc.H_true)
    H = np.asarray(homography_from_x(problem, x))
    np.testing.assert_allclose(H / H[2, 2], sc.H_true / sc.H_true[2, 2], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(x_from_homography(problem, H)), np.asarray(x), rtol=1e-10, atol=1e-12)
    T_src, T_dst = np.asarray(problem.aux["T_src"]), np.asarray(problem.aux["T_dst"])
    for T, pts in ((T_src, sc.src), (T_dst, sc.dst)):
        q = pts @ T[:2, :2].T + T[:2, 2]
        np.testing.assert_allclose(q.mean(axis=0), 0.0, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(q, axis=1).mean(), np.sqrt(2.0), rtol=1e-12)


def test_homography_outside_chart_raises(homography_scene):
    sc = homography_scene
    problem = homography_problem(sc.src, sc.dst, 5.0)
    T_src, T_dst = np.asarray(problem.aux["T_src"]), np.asarray(problem.aux["T_dst"])
    H_norm = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="H'_33"):
        x_from_homography(problem, np.linalg.inv(T_dst) @ H_norm @ T_src)


def test_homography_rows_agree_with_residuals(homography_scene):
    sc = homography_scene
    problem = homography_problem(sc.src, sc.dst, 5.0)
    x = np.asarray(x_from_homography(problem, sc.H_true))
    program = explicit_program(problem)
    row_ok = program.G @ x - program.g <= 1e-12
    measurement_ok = np.ones(problem.num_measurements, bool)
    np.logical_and.at(measurement_ok, program.row_owner, row_ok)
    r = np.asarray(residuals(problem, x))
    np.testing.assert_array_equal(measurement_ok, r <= 5.0)


def test_homography_mask_is_padding():
    sc = synthetic.paper_homography_scene(1, num_points=30, outlier_fraction=0.0)
    src = np.concatenate([sc.src, np.zeros((5, 2))])
    dst = np.concatenate([sc.dst, np.zeros((5, 2))])
    mask = np.r_[np.ones(30, bool), np.zeros(5, bool)]
    padded = homography_problem(src, dst, 3.0, mask=mask)
    plain = homography_problem(sc.src, sc.dst, 3.0)
    np.testing.assert_allclose(np.asarray(padded.aux["T_src"]), np.asarray(plain.aux["T_src"]))
    x = x_from_homography(plain, sc.H_true)
    r = np.asarray(residuals(padded, x))
    np.testing.assert_allclose(r[:30], np.asarray(residuals(plain, x)), rtol=1e-12)
    assert np.all(r[30:] == 0.0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"src": np.full((9, 2), np.nan)}, r"src has a non-finite entry at index \(0, 0\)"),
        ({"dst": np.ones((10, 2))}, "same length"),
        ({"src": np.ones((9, 3))}, r"src must have shape \(m, 2\)"),
        ({"src": np.ones((8, 2)), "dst": np.ones((8, 2))}, "n \\+ 1 = 9"),
        ({"src": np.c_[np.arange(9.0), 2 * np.arange(9.0) + 1]}, "src: all points are collinear"),
        ({"dst": np.ones((9, 2))}, "dst: all points coincide"),
        ({"delta": -1.0}, "delta must be a positive"),
        ({"norm": "l1"}, "norm must be one of"),
        ({"mask": np.ones(4, bool)}, r"mask must have shape \(9,\)"),
        ({"mask": np.r_[np.zeros(1, bool), np.ones(8, bool)]}, "got 8"),
    ],
)
def test_homography_bad_input(kwargs, message):
    rng = np.random.default_rng(0)
    args = {"src": rng.uniform(size=(9, 2)), "dst": rng.uniform(size=(9, 2)), "delta": 1.0}
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        homography_problem(**args)


def test_stacking_homographies_of_different_sizes():
    scenes = [synthetic.paper_homography_scene(seed, num_points=n) for seed, n in ((2, 40), (3, 25), (4, 60))]
    problems = [homography_problem(sc.src, sc.dst, 5.0) for sc in scenes]
    batch = stack_problems(problems)
    sizes = [p.num_measurements for p in problems]
    assert batch.batch_shape == (3,) and batch.num_measurements == max(sizes)
    np.testing.assert_array_equal(np.asarray(batch.mask).sum(axis=1), sizes)
    xs = jnp.stack([x_from_homography(p, sc.H_true) for p, sc in zip(problems, scenes, strict=True)])
    r = np.asarray(jax.vmap(residuals)(batch, xs))
    for i, (p, sc) in enumerate(zip(problems, scenes, strict=True)):
        np.testing.assert_allclose(r[i, : sizes[i]], np.asarray(residuals(p, xs[i])), rtol=1e-12)
        assert np.all(r[i, sizes[i] :] == 0.0)
        H = np.asarray(homography_from_x(batch, xs))[i]
        np.testing.assert_allclose(H / H[2, 2], sc.H_true / sc.H_true[2, 2], rtol=1e-9, atol=1e-12)
    back = unstack_problems(batch)
    np.testing.assert_allclose(np.asarray(back[1].A)[: sizes[1]], np.asarray(problems[1].A))


def test_unstack_gives_host_views_that_restack_and_solve_alike():
    """``unstack_problems`` returns single problems with numpy leaves (views of one host copy; numpy scalars
    for the per-problem scalars); ``stack_problems`` of them is the batch again, leaf for leaf and dtype for
    dtype, and a jitted function gives the same value on a host-leaf problem as on the device one."""
    scenes = [synthetic.paper_homography_scene(seed, num_points=n) for seed, n in ((5, 30), (6, 45))]
    problems = [homography_problem(sc.src, sc.dst, 5.0) for sc in scenes]
    batch = stack_problems(problems)
    singles = unstack_problems(batch)
    assert all(isinstance(leaf, (np.ndarray, np.generic)) for leaf in jax.tree_util.tree_leaves(singles[0]))
    again = stack_problems(singles)
    for a, b in zip(jax.tree_util.tree_leaves(batch), jax.tree_util.tree_leaves(again), strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    x = x_from_homography(problems[1], scenes[1].H_true)
    device = jax.jit(residuals)(jax.tree_util.tree_map(jnp.asarray, singles[1]), x)
    np.testing.assert_array_equal(np.asarray(jax.jit(residuals)(singles[1], x)), np.asarray(device))


# ---------------------------------------------------------------- triangulation


@pytest.mark.parametrize("norm", ["linf", "l2"])
def test_triangulation_residuals_are_reprojection_errors(norm):
    sc = synthetic.triangulation_scene(0)
    rng = np.random.default_rng(1)
    scaled = sc.cameras * rng.choice([-1.0, 1.0], size=len(sc.cameras))[:, None, None] * 7.0
    problem = triangulation_problem(scaled, sc.points, 2.0, norm=norm)
    assert (problem.n, problem.measurement_dim, problem.kind) == (3, 2, "triangulation")
    r = np.asarray(residuals(problem, jnp.asarray(sc.X_true)))
    X = np.broadcast_to(sc.X_true, (len(sc.points), 3))
    np.testing.assert_allclose(r, _reprojection(sc.cameras, X, sc.points, norm), rtol=1e-9)
    depth = np.asarray(denominators(problem, jnp.asarray(sc.X_true)))
    forward = np.stack([np.linalg.qr(np.linalg.inv(P[:, :3]))[0][:, 2] for P in sc.cameras])
    centers = np.stack([-np.linalg.solve(P[:, :3], P[:, 3]) for P in sc.cameras])
    forward = forward * np.sign(np.sum(forward * (sc.X_true - centers), axis=1))[:, None]
    np.testing.assert_allclose(depth, np.sum(forward * (sc.X_true - centers), axis=1), rtol=1e-9)
    np.testing.assert_allclose(float(problem.delta_user), 2.0, rtol=1e-12)


def test_triangulation_bad_input():
    sc = synthetic.triangulation_scene(0, num_cameras=6)
    cams = sc.cameras.copy()
    cams[3, :, :3] = 0.0
    with pytest.raises(ValueError, match=r"cameras\[3\] has a singular"):
        triangulation_problem(cams, sc.points, 1.0)
    cams = sc.cameras.copy()
    cams[2, 1, 1] = np.inf
    with pytest.raises(ValueError, match="cameras has a non-finite entry at index \\(2, 1, 1\\)"):
        triangulation_problem(cams, sc.points, 1.0)
    with pytest.raises(ValueError, match="same length"):
        triangulation_problem(sc.cameras, sc.points[:5], 1.0)
    with pytest.raises(ValueError, match="n \\+ 1 = 4"):
        triangulation_problem(sc.cameras[:3], sc.points[:3], 1.0)
    with pytest.raises(ValueError, match="delta"):
        triangulation_problem(sc.cameras, sc.points, np.nan)


def test_triangulation_1d_residuals_are_angles():
    sc = synthetic.figure1_scene(0)
    problem = triangulation_1d_problem(sc.centers, sc.bearings_deg, sc.delta_deg)
    assert (problem.n, problem.measurement_dim, problem.angular) == (2, 1, True)
    x = np.array([0.3, -0.2])
    ray = x - sc.centers
    error = np.degrees(np.arctan2(ray[:, 1], ray[:, 0])) - sc.bearings_deg
    error = (error + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(np.asarray(residuals(problem, jnp.asarray(x))), np.abs(error), rtol=1e-9)
    np.testing.assert_allclose(float(problem.delta_user), sc.delta_deg, rtol=1e-12)
    with pytest.raises(ValueError, match="n \\+ 1 = 3"):
        triangulation_1d_problem(sc.centers[:2], sc.bearings_deg[:2], 1.0)
    with pytest.raises(ValueError, match="below 90"):
        triangulation_1d_problem(sc.centers, sc.bearings_deg, 90.0)
    with pytest.raises(ValueError, match="bearings_deg has a non-finite entry at index 4"):
        triangulation_1d_problem(sc.centers, np.r_[sc.bearings_deg[:4], np.nan, 0.0], 1.0)


# ---------------------------------------------------------------- known rotation


@pytest.mark.parametrize("norm", ["linf", "l2"])
def test_known_rotation_residuals_and_depths(norm):
    sc = synthetic.known_rotation_scene(0, num_cameras=8, num_points=150)
    problem = known_rotation_problem(sc.cameras, sc.cam_idx, sc.point_idx, sc.uv, 3.0, norm=norm)
    assert problem.n == 3 * 150 + 3 * 7 and not problem.dense and problem.has_depth
    assert problem.A.shape == (len(sc.uv), 2, 6)
    x = known_rotation_x(problem, sc.points, sc.translations)
    r = np.asarray(residuals(problem, x))
    expected = _reprojection(sc.cameras[sc.cam_idx], sc.points[sc.point_idx], sc.uv, norm)
    np.testing.assert_allclose(r, expected, rtol=1e-9, atol=1e-12)
    assert float(jnp.max(depth_violations(problem, x))) == 0.0
    depth = np.asarray(denominators(problem, x))
    assert depth.min() >= 4.0 - 1e-9 and depth.max() <= 6.0 + 1e-9
    program = explicit_program(problem)
    assert program.G.shape == (len(sc.uv) * (6 if norm == "linf" else 2), problem.n)


def test_known_rotation_decode_round_trip():
    sc = synthetic.known_rotation_scene(3, num_cameras=5, num_points=40)
    problem = known_rotation_problem(sc.cameras, sc.cam_idx, sc.point_idx, sc.uv, 2.0)
    x = known_rotation_x(problem, sc.points, sc.translations)
    points, translations = (np.asarray(a) for a in decode_known_rotation(problem, x))
    assert points.shape == (40, 3) and translations.shape == (5, 3)
    np.testing.assert_allclose(translations[0], 0.0, atol=1e-12)
    Q = sc.cameras[:, :, :3]
    shift = points - sc.points
    np.testing.assert_allclose(shift, np.broadcast_to(shift[0], shift.shape), atol=1e-9)
    np.testing.assert_allclose(translations, sc.translations - Q @ shift[0], rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(np.asarray(known_rotation_x(problem, points, translations)), np.asarray(x))


def test_known_rotation_bad_input():
    sc = synthetic.known_rotation_scene(0, num_cameras=4, num_points=20)
    args = (sc.cameras, sc.cam_idx, sc.point_idx, sc.uv, 2.0)
    cam = sc.cam_idx.copy()
    cam[7] = 4
    with pytest.raises(ValueError, match=r"cam_idx\[7\] = 4 is out of range \[0, 4\)"):
        known_rotation_problem(sc.cameras, cam, *args[2:])
    with pytest.raises(ValueError, match="point 20 is never observed"):
        known_rotation_problem(*args, num_points=21)
    pts = sc.point_idx.copy()
    pts[2] = -1
    with pytest.raises(ValueError, match=r"point_idx\[2\] = -1 is negative"):
        known_rotation_problem(sc.cameras, sc.cam_idx, pts, sc.uv, 2.0)
    uv = sc.uv.copy()
    uv[5, 1] = np.nan
    with pytest.raises(ValueError, match=r"uv has a non-finite entry at index \(5, 1\)"):
        known_rotation_problem(sc.cameras, sc.cam_idx, sc.point_idx, uv, 2.0)
    with pytest.raises(ValueError, match=r"cam_idx must have shape"):
        known_rotation_problem(sc.cameras, sc.cam_idx[:-1], sc.point_idx, sc.uv, 2.0)
    keep = sc.cam_idx != 2
    with pytest.raises(ValueError, match="camera 2 observes no point"):
        known_rotation_problem(sc.cameras, sc.cam_idx[keep], sc.point_idx[keep], sc.uv[keep], 2.0, num_points=20)
    cams = sc.cameras.copy()
    cams[1, 2, :3] = cams[1, 0, :3]
    with pytest.raises(ValueError, match=r"cameras\[1\] has a singular"):
        known_rotation_problem(cams, *args[1:])
    with pytest.raises(ValueError, match="depth_bounds"):
        known_rotation_problem(*args, depth_bounds=(5.0, 1.0))


def test_homography_transfer_maps_points_and_flags_points_at_infinity():
    from dualoutlier_jax.problems.homography import transfer

    H = np.array([[2.0, 0.0, 1.0], [0.0, 3.0, -1.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(transfer(H, [[1.0, 2.0]]), [[3.0, 5.0]])
    sends_to_infinity = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    assert not np.isfinite(transfer(sends_to_infinity, [[0.0, 5.0]])).all()  # no RuntimeWarning (an error here)


@pytest.mark.parametrize("kind", ["homography-linf", "homography-l2", "known-rotation-linf", "known-rotation-l2"])
def test_local_program_is_the_explicit_program_on_the_touched_columns(kind):
    """The dense rows and cones of a subset (what the certificates use) equal the sparse program's on the
    columns the subset touches, and every other column of the sparse program is zero there."""
    from dualoutlier_jax.problems.rows import local_program

    name, norm = kind.rsplit("-", 1)
    if name == "homography":
        sc = synthetic.paper_homography_scene(0, num_points=40)
        problem = homography_problem(sc.src, sc.dst, 5.0, norm=norm)
    else:
        sc = synthetic.known_rotation_scene(1, num_cameras=5, num_points=30)
        problem = known_rotation_problem(sc.cameras, sc.cam_idx, sc.point_idx, sc.uv, 3.0, norm=norm)
    subset = np.zeros(problem.num_measurements, bool)
    subset[[0, 3, 7, 11, 20]] = True
    full, local = explicit_program(problem, subset), local_program(problem, subset)
    np.testing.assert_array_equal(local.measurements, full.measurements)
    touched = np.unique(np.concatenate([full.G.indices, full.cone_A.indices, full.cone_c.indices]))
    assert set(touched) <= set(local.columns)
    others = np.setdiff1d(np.arange(problem.n), local.columns)
    for sparse, dense in ((full.G, local.G), (full.cone_A, local.cone_A), (full.cone_c, local.cone_c)):
        np.testing.assert_array_equal(sparse[:, local.columns].toarray(), dense)
        assert sparse[:, others].nnz == 0 or not np.any(sparse[:, others].toarray())
    for name in ("g", "cone_b", "cone_d", "cone_owner"):
        np.testing.assert_array_equal(getattr(full, name), getattr(local, name))
    assert (local.delta, local.n, local.k) == (full.delta, full.n, full.k)


def test_explicit_program_host_copies_are_per_problem_and_its_own():
    """The host arrays behind ``explicit_program`` are derived from the problem on every call: a problem with
    other data gets its own rows, a program's arrays are its own, and the module keeps no state between calls."""
    from dualoutlier_jax.problems import rows

    sc = synthetic.paper_homography_scene(2, num_points=30)
    first = homography_problem(sc.src, sc.dst, 5.0)
    second = homography_problem(sc.src, sc.dst + 1.0, 5.0)
    a, b = explicit_program(first), explicit_program(second)
    assert not np.array_equal(a.g, b.g)
    np.testing.assert_array_equal(explicit_program(first).g, a.g)
    a.g[:] = 0.0  # the program's arrays are its own
    assert np.any(explicit_program(first).g)
    rows.host_rows(first)[1][:] = 0.0  # so are host_rows'
    assert np.any(explicit_program(first).g)
    assert not [name for name, value in vars(rows).items() if isinstance(value, dict) and not name.startswith("__")]


def _formula_problems():
    """One problem of each form the formulas branch on: dense (homography), sparse with depth bounds (known
    rotation), angular (1D triangulation); both norms where the class has them."""
    hs = synthetic.paper_homography_scene(0)
    kr = synthetic.known_rotation_scene(0, num_cameras=5, num_points=40, outlier_fraction=0.1)
    fig = synthetic.figure1_scene(0)
    for norm in ("linf", "l2"):
        yield homography_problem(hs.src, hs.dst, 5.0, norm=norm)
        yield known_rotation_problem(kr.cameras, kr.cam_idx, kr.point_idx, kr.uv, 3.0, norm=norm)
    yield triangulation_1d_problem(fig.centers, fig.bearings_deg, fig.delta_deg)


@pytest.mark.parametrize("index", range(5))
def test_host_copy_runs_the_same_formulas_in_numpy(index):
    """The host's certificates evaluate residuals, denominators, depth violations and the user's delta on a numpy
    :func:`host_copy` with ``xp=np`` (nothing compiled): the same values as the JAX formulas, as numpy arrays. A
    problem with numpy leaves stays ``jnp`` without ``xp=np``: it traces under ``jit`` and ``grad``."""
    problem = list(_formula_problems())[index]
    host = host_copy(problem)
    assert isinstance(host.A, np.ndarray) and host.kind == problem.kind and host.angular == problem.angular
    x = np.random.default_rng(index).normal(size=problem.n) * 0.1
    for formula in (residuals, denominators, depth_violations):
        got = formula(host, x, np)
        assert isinstance(got, np.ndarray)
        expected = np.asarray(formula(problem, jnp.asarray(x)))
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
        traced = jax.jit(lambda x, formula=formula: formula(host, x))(jnp.asarray(x))
        np.testing.assert_allclose(np.asarray(traced), expected, rtol=1e-12, atol=1e-12)
    assert float(user_delta(host, np)) == pytest.approx(float(problem.delta_user), rel=1e-14)
    assert float(jax.grad(lambda x: jnp.sum(residuals(host, x) ** 2))(jnp.asarray(x))[0]) == pytest.approx(
        float(jax.grad(lambda x: jnp.sum(residuals(problem, x) ** 2))(jnp.asarray(x))[0]), rel=1e-9, abs=1e-12
    )
