"""Explicit (numpy / scipy.sparse) rows and cones of a :class:`Problem`.

For a single problem and a set of active measurements, the constraint ``r_i(x) <= delta + slack``
is written as

* linear rows ``G_r x - g_r <= s_r`` with ``owner[r] = i``:
    - max-norm residual rows (``norm == "linf"``), ``2k`` per measurement,
      ``(+-A_ij - delta c_i) x <= delta d_i -+ b_ij + s``;
    - depth rows (``has_depth``), 2 per measurement, ``w (lower_i - c_i x - d_i) <= s`` and
      ``w (c_i x + d_i - upper_i) <= s`` with ``w = depth_weight``;
* second-order cones (``norm == "l2"``), one per measurement,
  ``||A_i x + b_i||_2 <= delta (c_i^T x + d_i) + s``.

This is what the exact reference solvers and the certificates consume; the JAX solvers apply the
same maps matrix-free.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from .fractional import Problem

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


def _numpy(problem: Problem) -> dict[str, np.ndarray]:
    names = ("A", "b", "c", "d", "cols", "mask", "depth_lower", "depth_upper")
    return {name: np.asarray(getattr(problem, name)) for name in names}


def explicit_program(problem: Problem, active=None) -> ExplicitProgram:
    """Rows and cones of the measurements in ``problem.mask & active`` (single problem)."""
    if problem.batch_shape:
        raise ValueError("explicit_program takes a single problem; index the batch first")
    arr = _numpy(problem)
    mask = arr["mask"] if active is None else arr["mask"] & np.asarray(active, bool)
    idx = np.flatnonzero(mask)
    A, b, c, d, cols = arr["A"][idx], arr["b"][idx], arr["c"][idx], arr["d"][idx], arr["cols"][idx]
    M, k, q = A.shape
    n = problem.n
    delta = float(problem.delta)
    weight = float(problem.depth_weight)

    def block_matrix(coef: np.ndarray) -> sp.csr_matrix:
        """Rows with local coefficients ``coef (rows, q)`` on columns ``cols`` repeated per row."""
        rows_per = coef.shape[0] // max(M, 1) if M else 0
        col_idx = np.repeat(cols, rows_per, axis=0) if M else np.zeros((0, q), int)
        # Every row has exactly q entries: build the CSR arrays directly (duplicate columns within a row, if a
        # measurement lists one twice, are summed like the COO constructor does).
        indptr = np.arange(0, coef.shape[0] * q + 1, q)
        matrix = sp.csr_matrix((coef.reshape(-1), col_idx.reshape(-1), indptr), shape=(coef.shape[0], n))
        matrix.sum_duplicates()
        return matrix

    row_blocks, rhs, owners, kinds = [], [], [], []
    if problem.norm == "linf":
        # For each measurement: rows (+A_j - delta c), (-A_j - delta c) for j = 0..k-1.
        plus = A - delta * c[:, None, :]
        minus = -A - delta * c[:, None, :]
        coef = np.stack([plus, minus], axis=2).reshape(M * 2 * k, q)
        g_plus = delta * d[:, None] - b
        g_minus = delta * d[:, None] + b
        rhs.append(np.stack([g_plus, g_minus], axis=2).reshape(M * 2 * k))
        row_blocks.append(block_matrix(coef))
        owners.append(np.repeat(idx, 2 * k))
        kinds.append(np.full(M * 2 * k, ROW_RESIDUAL, np.int8))
    if problem.has_depth:
        lower, upper = arr["depth_lower"][idx], arr["depth_upper"][idx]
        coef = np.stack([-weight * c, weight * c], axis=1).reshape(M * 2, q)
        rhs.append(np.stack([weight * (d - lower), weight * (upper - d)], axis=1).reshape(M * 2))
        row_blocks.append(block_matrix(coef))
        owners.append(np.repeat(idx, 2))
        kinds.append(np.full(M * 2, ROW_DEPTH, np.int8))
    if row_blocks:
        G = row_blocks[0] if len(row_blocks) == 1 else sp.vstack(row_blocks, format="csr")
        g = np.concatenate(rhs)
        row_owner = np.concatenate(owners)
        row_kind = np.concatenate(kinds)
    else:
        G = sp.csr_matrix((0, n))
        g = np.zeros(0)
        row_owner = np.zeros(0, int)
        row_kind = np.zeros(0, np.int8)

    if problem.norm == "l2":
        cone_A = block_matrix(A.reshape(M * k, q))
        cone_b = b.reshape(M * k)
        cone_c = block_matrix(c)
        cone_d = d.copy()
        cone_owner = idx
    else:
        cone_A = sp.csr_matrix((0, n))
        cone_b = np.zeros(0)
        cone_c = sp.csr_matrix((0, n))
        cone_d = np.zeros(0)
        cone_owner = np.zeros(0, int)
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
        measurements=idx,
        delta=delta,
        n=n,
        k=k,
    )
