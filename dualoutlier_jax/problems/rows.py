"""The rows of a :class:`Problem`: written once (:func:`linear_rows`, in ``jnp``, and in numpy for host copies),
and explicit (numpy / scipy.sparse) rows and cones taken from them for the host.

For a single problem and a set of active measurements, the constraint ``r_i(x) <= delta + slack``
is written as

* linear rows ``G_r x - g_r <= s_r`` with ``owner[r] = i``:
    - max-norm residual rows (``norm == "linf"``), ``2k`` per measurement,
      ``(+-A_ij - delta c_i) x <= delta d_i -+ b_ij + s``;
    - depth rows (``has_depth``), 2 per measurement, ``w (lower_i - c_i x - d_i) <= s`` and
      ``w (c_i x + d_i - upper_i) <= s`` with ``w = depth_weight``;
* second-order cones (``norm == "l2"``), one per measurement,
  ``||A_i x + b_i||_2 <= delta (c_i^T x + d_i) + s``.

:func:`linear_rows` is the one source of the rows' coefficients: the JAX solvers apply it matrix-free, and the
explicit programs the exact references and the certificates consume are built from a host copy of its output.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from .fractional import Problem


def rows_per_measurement(problem: Problem) -> int:
    """Linear rows per measurement: ``2k`` max-norm rows (``linf``) then 2 depth rows (``has_depth``)."""
    return (2 * problem.measurement_dim if problem.norm == "linf" else 0) + (2 if problem.has_depth else 0)


def max_norm_rows(A, b, c, d, delta, xp=jnp) -> tuple[jax.Array, jax.Array]:
    """The ``2k`` rows of each measurement's max-norm residual: coefficients ``(m, 2k, q)`` ``+-A_ij - delta c_i``
    and right-hand sides ``(m, 2k)`` ``delta d_i -+ b_ij``, in the order ``+e_0, -e_0, +e_1, -e_1, ...``: every row
    ``<= 0`` iff the residual is at most ``delta``. (The one source of these rows: the host's explicit rows in
    :mod:`dualoutlier_jax.problems.rows` are taken from :func:`linear_rows`.)"""
    m, k, q = A.shape
    plus = A - delta * c[:, None, :]
    minus = -A - delta * c[:, None, :]
    coef = xp.stack([plus, minus], axis=2).reshape(m, 2 * k, q)
    rhs = xp.stack([delta * d[:, None] - b, delta * d[:, None] + b], axis=2).reshape(m, 2 * k)
    return coef, rhs


def linear_rows(problem: Problem) -> tuple[jax.Array, jax.Array]:
    """Local row coefficients ``(m, r, q)`` and right-hand sides ``(m, r)``, ordered as
    :mod:`dualoutlier_jax.problems.rows` (``+e_0, -e_0, +e_1, -e_1, ...``, then depth ``lower, upper``).

    In ``jnp`` for a :class:`Problem` (whatever its leaves: device arrays, tracers or numpy); in numpy for the host
    copies :func:`_numpy` passes (a :class:`_HostLeaves`), so the host takes its rows from this one source without a
    device trip. Both are written against the functions ``jnp`` and numpy share (``xp``)."""
    A, b, c, d = problem.A, problem.b, problem.c, problem.d
    xp = np if isinstance(problem, _HostLeaves) else jnp
    m, k, q = A.shape
    coefs, rhss = [], []
    if problem.norm == "linf":
        coef, rhs = max_norm_rows(A, b, c, d, problem.delta, xp)
        coefs.append(coef)
        rhss.append(rhs)
    if problem.has_depth:
        weight = problem.depth_weight
        coefs.append(xp.stack([-weight * c, weight * c], axis=1))
        rhss.append(xp.stack([weight * (d - problem.depth_lower), weight * (problem.depth_upper - d)], axis=1))
    if not coefs:
        return xp.zeros((m, 0, q), A.dtype), xp.zeros((m, 0), A.dtype)
    return xp.concatenate(coefs, axis=1), xp.concatenate(rhss, axis=1)


ROW_RESIDUAL = 0
ROW_DEPTH = 1


class ExplicitProgram(NamedTuple):
    """Rows and cones of the active measurements of one problem (see module docstring)."""

    G: sp.csr_matrix
    g: np.ndarray
    row_owner: np.ndarray
    row_kind: np.ndarray
    cone_A: sp.csr_matrix
    cone_b: np.ndarray
    cone_c: sp.csr_matrix
    cone_d: np.ndarray
    cone_owner: np.ndarray
    measurements: np.ndarray
    delta: float
    n: int
    k: int


def _numpy(problem: Problem) -> dict:
    """The problem's leaves and :func:`linear_rows` as host arrays (fresh copies, derived on every call: no state
    is kept between calls), with ``delta`` and ``depth_weight`` as floats."""
    names = ("A", "b", "c", "d", "cols", "mask", "depth_lower", "depth_upper")
    arrays = {name: np.array(getattr(problem, name)) for name in names}
    arrays["delta"] = float(problem.delta)
    arrays["depth_weight"] = float(problem.depth_weight)
    host = _HostLeaves(*(arrays[name] for name in _HostLeaves._fields[:-2]), problem.norm, problem.has_depth)
    arrays["coef"], arrays["rhs"] = linear_rows(host)
    return arrays


class _HostLeaves(NamedTuple):
    """The leaves :func:`linear_rows` reads, as host arrays (numpy computes their rows)."""

    A: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    depth_lower: np.ndarray
    depth_upper: np.ndarray
    delta: float
    depth_weight: float
    norm: str
    has_depth: bool


def host_rows(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """:func:`linear_rows` of a single problem on the host, ``(m, r, q)`` and ``(m, r)`` (fresh copies)."""
    arrays = _numpy(problem)
    return arrays["coef"], arrays["rhs"]


class LocalProgram(NamedTuple):
    """The rows and cones of :class:`ExplicitProgram` on the columns they touch, as dense arrays.

    ``G (rows, t)``, ``cone_A (cones k, t)`` and ``cone_c (cones, t)`` hold the coefficients of the unknowns
    ``columns (t,)`` (sorted; every other unknown has a zero coefficient); the other fields are those of
    :class:`ExplicitProgram`. For small sets (a removed set of Algorithm 1) this is what the certificates
    need, without the cost of sparse matrices.
    """

    G: np.ndarray
    g: np.ndarray
    cone_A: np.ndarray
    cone_b: np.ndarray
    cone_c: np.ndarray
    cone_d: np.ndarray
    cone_owner: np.ndarray
    measurements: np.ndarray
    columns: np.ndarray
    delta: float
    n: int
    k: int


class _Blocks(NamedTuple):
    """Local coefficients of every row and cone row: ``(coef (rows, q), rhs, owner, kind)`` per row block and
    the cone blocks, with the measurements' local columns ``cols (M, q)``."""

    idx: np.ndarray
    cols: np.ndarray
    delta: float
    row_blocks: list
    cone_A: np.ndarray | None
    cone_b: np.ndarray | None
    cone_c: np.ndarray | None
    cone_d: np.ndarray | None


def _blocks(problem: Problem, active) -> _Blocks:
    """The rows and cones of the measurements in ``problem.mask & active`` in local coordinates (module
    docstring for the formulas)."""
    if problem.batch_shape:
        raise ValueError("explicit_program and local_program take a single problem; index the batch first")
    arr = _numpy(problem)
    mask = arr["mask"] if active is None else arr["mask"] & np.asarray(active, bool)
    idx = np.flatnonzero(mask)
    A, b, c, d, cols = arr["A"][idx], arr["b"][idx], arr["c"][idx], arr["d"][idx], arr["cols"][idx]
    M, k, q = A.shape
    coef, rhs = arr["coef"][idx], arr["rhs"][idx]
    residual_rows = 2 * k if problem.norm == "linf" else 0
    row_blocks = []
    for kind, part in ((ROW_RESIDUAL, slice(0, residual_rows)), (ROW_DEPTH, slice(residual_rows, coef.shape[1]))):
        count = part.stop - part.start
        if count:  # measurement-major: every measurement's rows of this kind, in the order of linear_rows
            block = coef[:, part].reshape(M * count, q), rhs[:, part].reshape(M * count)
            row_blocks.append((*block, np.repeat(idx, count), np.full(M * count, kind, np.int8)))
    if problem.norm == "l2":
        return _Blocks(idx, cols, arr["delta"], row_blocks, A.reshape(M * k, q), b.reshape(M * k), c, d)
    return _Blocks(idx, cols, arr["delta"], row_blocks, None, None, None, None)


def _row_columns(cols: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """The columns ``(rows, q)`` of the rows ``coef (rows, q)`` of a block with the same number of rows per
    measurement, from the measurements' columns ``cols (M, q)``."""
    M = cols.shape[0]
    return np.repeat(cols, coef.shape[0] // M, axis=0) if M else np.zeros((0, cols.shape[1]), int)


def _assembled(blocks: _Blocks, matrix, empty) -> tuple:
    """``(G, g, cone_A, cone_b, cone_c, cone_d, cone_owner)`` from ``blocks``, every coefficient block turned into a
    matrix by ``matrix(coef)`` (sparse or dense, see the two callers); ``empty()`` is a matrix with no rows."""
    if blocks.row_blocks:
        parts = [matrix(coef) for coef, *_ in blocks.row_blocks]
        if len(parts) == 1:
            G = parts[0]
        else:
            G = sp.vstack(parts, format="csr") if sp.issparse(parts[0]) else np.vstack(parts)
        g = np.concatenate([rhs for _, rhs, *_ in blocks.row_blocks])
    else:
        G, g = empty(), np.zeros(0)
    if blocks.cone_A is None:
        return G, g, empty(), np.zeros(0), empty(), np.zeros(0), np.zeros(0, int)
    return G, g, matrix(blocks.cone_A), blocks.cone_b, matrix(blocks.cone_c), blocks.cone_d, blocks.idx


def explicit_program(problem: Problem, active=None) -> ExplicitProgram:
    """Rows and cones of the measurements in ``problem.mask & active`` (single problem)."""
    blocks = _blocks(problem, active)
    cols = blocks.cols
    q = cols.shape[1]
    n = problem.n

    def block_matrix(coef: np.ndarray) -> sp.csr_matrix:
        """Rows with local coefficients ``coef (rows, q)`` on columns ``cols`` repeated per row."""
        col_idx = _row_columns(cols, coef)
        # Every row has exactly q entries: build the CSR arrays directly (duplicate columns within a row, if a
        # measurement lists one twice, are summed like the COO constructor does).
        indptr = np.arange(0, coef.shape[0] * q + 1, q)
        matrix = sp.csr_matrix((coef.reshape(-1), col_idx.reshape(-1), indptr), shape=(coef.shape[0], n))
        matrix.sum_duplicates()
        return matrix

    G, g, cone_A, cone_b, cone_c, cone_d, cone_owner = _assembled(blocks, block_matrix, lambda: sp.csr_matrix((0, n)))
    if blocks.row_blocks:
        row_owner = np.concatenate([owner for _, _, owner, _ in blocks.row_blocks])
        row_kind = np.concatenate([kind for *_, kind in blocks.row_blocks])
    else:
        row_owner, row_kind = np.zeros(0, int), np.zeros(0, np.int8)
    return ExplicitProgram(
        G=G,
        g=g,
        row_owner=row_owner,
        row_kind=row_kind,
        cone_A=cone_A,
        cone_b=cone_b,
        cone_c=cone_c,
        cone_d=cone_d,
        cone_owner=cone_owner,
        measurements=blocks.idx,
        delta=blocks.delta,
        n=n,
        k=problem.measurement_dim,
    )


def local_program(problem: Problem, active=None) -> LocalProgram:
    """:func:`explicit_program` on the columns the measurements in ``problem.mask & active`` touch, dense."""
    blocks = _blocks(problem, active)
    q = blocks.cols.shape[1]
    columns = np.unique(blocks.cols)
    local_cols = np.searchsorted(columns, blocks.cols)

    def dense(coef: np.ndarray) -> np.ndarray:
        out = np.zeros((coef.shape[0], columns.size))
        place = _row_columns(local_cols, coef)
        np.add.at(out, (np.repeat(np.arange(coef.shape[0]), q), place.reshape(-1)), coef.reshape(-1))
        return out

    G, g, cone_A, cone_b, cone_c, cone_d, cone_owner = _assembled(blocks, dense, lambda: np.zeros((0, columns.size)))
    return LocalProgram(
        G=G,
        g=g,
        cone_A=cone_A,
        cone_b=cone_b,
        cone_c=cone_c,
        cone_d=cone_d,
        cone_owner=cone_owner,
        measurements=blocks.idx,
        columns=columns,
        delta=blocks.delta,
        n=problem.n,
        k=problem.measurement_dim,
    )


def row_positions(problem: Problem, ep) -> tuple[np.ndarray, np.ndarray]:
    """``(measurement, column)`` in the ``(m, r)`` dual layout of :class:`ProgramSolution` of every row of
    ``ep = explicit_program(problem, ...)`` (or ``local_program``), in its flat order (residual rows of every
    measurement, then depth rows)."""
    idx = ep.measurements
    res_rows = 2 * ep.k if problem.norm == "linf" else 0
    owners, columns = [], []
    if res_rows:
        owners.append(np.repeat(idx, res_rows))
        columns.append(np.tile(np.arange(res_rows), idx.size))
    if problem.has_depth:
        owners.append(np.repeat(idx, 2))
        columns.append(np.tile(res_rows + np.arange(2), idx.size))
    if not owners:
        return np.zeros(0, int), np.zeros(0, int)
    return np.concatenate(owners), np.concatenate(columns)
