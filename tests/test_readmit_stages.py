"""``l1-readmit``'s stages, each alone, against computations written here in numpy and scipy: the gauge
(``readmit.rescaled``), the per-track programs (their depth rows, and the joint program's L1 optimum against HiGHS)
and the re-centring least squares (``1 / depth^2`` weights, against ``scipy.linalg.lstsq``). Issue 33 item 5,
mutations 7-9 (experiments/mutations.py): the end-to-end precise-removal tests pass with each of them."""

from __future__ import annotations

import jax
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

import dualoutlier_jax as dj
from dualoutlier_jax.problems.fractional import denominators, depth_violations
from dualoutlier_jax.sfm import readmit, track_fits, tracks


@pytest.fixture(scope="module")
def stage(sfm_problem):
    """Algorithm 2's solution (host interior point) of the shared small known-rotation problem, and the data in
    numpy: ``A (N, 2, 6)``, ``b``, ``c (N, 6)``, ``d``, ``cols (N, 6)``, the depth bounds and each observation's
    point."""
    problem = sfm_problem
    first = dj.remove_outliers(problem, "l1", "ipm")
    assert first.certified
    host = jax.device_get(problem)
    data = {name: np.asarray(getattr(host, name), np.float64) for name in ("A", "b", "c", "d", "delta")}
    data.update(
        cols=np.asarray(host.cols),
        lower=np.asarray(host.depth_lower, np.float64),
        upper=np.asarray(host.depth_upper, np.float64),
        weight=float(np.asarray(host.depth_weight)),
    )
    data["point"] = data["cols"][:, 0] // 3
    return problem, first, data


def _depths(data, x):
    return np.sum(data["c"] * x[data["cols"]], axis=1) + data["d"]


def _ratios(data, x):
    """Max-norm residuals in internal units, ``||A_k x_k + b_k||_inf / depth_k``."""
    num = np.einsum("nkq,nq->nk", data["A"], x[data["cols"]]) + data["b"]
    return np.max(np.abs(num), axis=1) / _depths(data, x)


def _all_tracks(problem, data, x):
    points = np.flatnonzero(np.bincount(data["point"]) >= 2)
    return points, tracks.track_batch(problem, x, data["point"], points)


def _with_points(x, points, X):
    out = np.array(x, copy=True)
    out[(3 * points[:, None] + np.arange(3)).reshape(-1)] = X.reshape(-1)
    return out


def test_gauge_puts_the_kept_depths_mid_bounds(stage):
    """``x -> lambda x`` multiplies every depth by ``lambda`` and leaves every residual; ``lambda`` puts the kept
    depths' extremes at the geometric middle of the bounds, ``min d / lower = upper / max d``."""
    problem, first, data = stage
    x0, kept = np.asarray(first.x, np.float64), np.asarray(first.inliers, bool)
    x, factor = readmit.rescaled(problem, x0, kept)
    np.testing.assert_allclose(x, factor * x0, rtol=1e-15)
    np.testing.assert_allclose(_depths(data, x), factor * _depths(data, x0), rtol=1e-12)
    np.testing.assert_allclose(_ratios(data, x), _ratios(data, x0), rtol=1e-12)
    depth = _depths(data, x)[kept]
    lower, upper = data["lower"][kept].max(), data["upper"][kept].min()
    assert lower < depth.min() and depth.max() < upper
    np.testing.assert_allclose(depth.min() / lower, upper / depth.max(), rtol=1e-12)
    assert _depths(data, x0)[kept].min() < 1.01 * lower  # Algorithm 2 left the scene on the lower bound


def test_track_programs_keep_the_depth_rows(stage):
    """The joint track program and the traced batch of track problems have, at any points, the depth violations of
    the known-rotation problem with those points put in (numpy): here points pushed past both bounds."""
    problem, first, data = stage
    x, _ = readmit.rescaled(problem, first.x, first.inliers)
    points, batch = _all_tracks(problem, data, x)
    X = x[(3 * points[:, None] + np.arange(3)).reshape(-1)].reshape(-1, 3)
    X = X * np.resize([1e-3, 1.0, 300.0, -1.0], points.size)[:, None]  # too near, fine, too far, behind
    depth = _depths(data, _with_points(x, points, X))
    expected = np.maximum(0.0, np.maximum(data["lower"] - depth, depth - data["upper"]))
    assert np.any(depth < data["lower"]) and np.any(depth > data["upper"]) and np.any(expected == 0)

    joint = tracks.joint_problem(problem, batch)
    row, slot = np.nonzero(batch.mask)
    obs = batch.obs[row, slot]
    np.testing.assert_allclose(np.asarray(denominators(joint, X.reshape(-1))), depth[obs], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(depth_violations(joint, X.reshape(-1))), expected[obs], rtol=1e-12)

    many = tracks.batch_problem(problem, batch, slice(None))
    got = np.asarray(jax.vmap(depth_violations)(many, X))
    np.testing.assert_allclose(got[batch.mask], expected[batch.obs[batch.mask]], rtol=1e-12)


def _track_l1(data, obs):
    """HiGHS's optimum of one track's L1 LP at fixed cameras: ``min sum s`` over the rows
    ``+-(A_k X + b_k) - delta depth_k <= s``, ``w (lower - depth_k) <= s``, ``w (depth_k - upper) <= s``, ``s >= 0``;
    ``A_k, b_k, depth_k`` of ``X`` from the problem's data with the translations of ``x`` (given in ``data["t"]``)."""
    A, b, c, d = data["tA"][obs], data["tb"][obs], data["tc"][obs], data["td"][obs]
    delta, w = data["delta"], data["weight"]
    lower, upper = data["lower"][obs], data["upper"][obs]
    G = np.concatenate([A - delta * c[:, None], -A - delta * c[:, None], -w * c[:, None], w * c[:, None]], axis=1)
    g = np.concatenate(
        [delta * d[:, None] - b, delta * d[:, None] + b, (w * (d - lower))[:, None], (w * (upper - d))[:, None]], axis=1
    )
    G, g = G.reshape(-1, 3), g.reshape(-1)
    R = G.shape[0]
    res = scipy.optimize.linprog(
        np.concatenate([np.zeros(3), np.ones(R)]),
        A_ub=np.hstack([G, -np.eye(R)]),
        b_ub=g,
        bounds=[(None, None)] * 3 + [(0, None)] * R,
        method="highs",
    )
    assert res.status == 0, res.message
    return res.fun, G, g


def test_joint_track_program_reaches_highs_l1_optimum(stage):
    """Algorithm 2's points shrunk onto the lower depth bound, every track re-solved at its cameras (the joint
    program, host interior point): each track's L1 objective, depth rows included, at the returned point is the
    optimum HiGHS finds for that track's LP written out here; the depth rows are active at some optima."""
    problem, first, data = stage
    x = np.asarray(first.x, np.float64)
    points, batch = _all_tracks(problem, data, x)
    X, certified = tracks.solve_joint(problem, batch, "l1", "ipm")
    assert certified
    t = x[data["cols"][:, 3:]]
    data = dict(
        data,
        tA=data["A"][:, :, :3],
        tb=np.einsum("nkq,nq->nk", data["A"][:, :, 3:], t) + data["b"],
        tc=data["c"][:, :3],
        td=np.sum(data["c"][:, 3:] * t, axis=1) + data["d"],
    )
    depth_paid = 0.0
    for j, point in enumerate(points):
        obs = np.flatnonzero(data["point"] == point)
        optimum, G, g = _track_l1(data, obs)
        rows = G @ X[j] - g
        np.testing.assert_allclose(np.sum(np.maximum(rows, 0.0)), optimum, rtol=1e-6, atol=1e-9, err_msg=str(point))
        depth_paid += np.sum(np.maximum(rows.reshape(obs.size, -1)[:, 4:], 0.0))
    assert depth_paid > 1e-6  # the depth rows shape the optima here


def test_refit_is_the_inverse_depth_squared_least_squares(stage):
    """Each track's re-centred point: ``irls_steps`` rounds of ``argmin_X sum_{k kept} ||A_k X + b_k||^2 /
    depth_k^2`` (depths from the previous round), computed here with ``scipy.linalg.lstsq`` on the scaled rows."""
    problem, first, data = stage
    x, _ = readmit.rescaled(problem, first.x, first.inliers)
    points, batch = _all_tracks(problem, data, x)
    keep = readmit.consistent(problem, x)[np.maximum(batch.obs, 0)] & batch.mask
    X0 = x[(3 * points[:, None] + np.arange(3)).reshape(-1)].reshape(-1, 3)
    steps = 3
    got = track_fits._refit(batch, X0, keep, steps)
    expected = X0.copy()
    for j in range(points.size):
        if keep[j].sum() < 2:
            continue
        A, b, c, d = batch.A[j][keep[j]], batch.b[j][keep[j]], batch.c[j][keep[j]], batch.d[j][keep[j]]
        for _ in range(steps):
            depth = c @ expected[j] + d
            assert np.all(depth > 0)
            scaled_A = (A / depth[:, None, None]).reshape(-1, 3)
            scaled_b = (b / depth[:, None]).reshape(-1)
            expected[j] = scipy.linalg.lstsq(scaled_A, -scaled_b)[0]
    moved = np.linalg.norm(expected - X0, axis=1)
    assert moved.max() > 1e-6 * np.linalg.norm(X0, axis=1).max()  # the refit moves points
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12 * np.abs(X0).max())


def test_track_least_squares_is_each_tracks_minimum_norm_least_squares():
    """The batched least squares (a direct solve where the normal matrix is well conditioned, the pseudo-inverse
    elsewhere) against ``scipy.linalg.lstsq`` per track on ``sqrt(w) (A X + b)``, including tracks whose weighted
    observations do not fix ``X`` (one observation: rank 2; none: rank 0), where it is the minimum-norm solution."""
    rng = np.random.default_rng(5)
    A, b, w = rng.normal(size=(40, 4, 2, 3)), rng.normal(size=(40, 4, 2)), rng.random((40, 4))
    w[:6, 1:] = 0.0  # one observation
    w[6:9] = 0.0  # none
    A[9, :, :, 2] = A[9, :, :, 1]  # two columns equal: rank 2 with every observation
    batch = track_fits.TrackBatch(*(None,) * 2, A, b, *(None,) * 6)
    got = track_fits.track_least_squares(batch, w)
    for k in range(40):
        rows = np.sqrt(w[k])[:, None, None] * A[k]
        direct = scipy.linalg.lstsq(rows.reshape(-1, 3), -(np.sqrt(w[k])[:, None] * b[k]).reshape(-1))[0]
        np.testing.assert_allclose(got[k], direct, rtol=1e-8, atol=1e-10)
