"""A sparse primal-dual interior-point method for the LPs of both algorithms (host: numpy / scipy).

PDHG needs tens of thousands of iterations on the large sparse known-rotation LP (the dinosaur: 98,592
rows, 15,054 unknowns) and still misses the optimum by percents; an interior-point method needs a few dozen
iterations there, each one sparse factorisation of the normal matrix ``G^T Theta G``. The rows of one
observation touch 3 point columns and 3 camera columns, so that matrix is block-arrow shaped: its sparse LU
(SuperLU, minimum-degree ordering on ``N + N^T``, no pivoting) stays as sparse as the matrix itself.

Both programs are solved through their duals, written in the bounded standard form

    min_y c^T y   s.t.   A y = b,   0 <= y <= u      (u_j = inf allowed),

whose own dual multipliers ``lambda`` (of ``A y = b``) are the primal ``x`` of the program:

* ``"l1"`` (Algorithm 2): ``A = G^T``, ``b = 0``, ``c = g``, ``u_r = w_i`` (the weight of the row's
  measurement). The dual of this is ``min_x sum_r w_r max(0, G_r x - g_r)``, with ``x = lambda``.
* ``"feasibility"`` (Algorithm 1) with the bound ``s >= L``: ``A = [G^T 0; 1^T 1]``, ``b = (0, 1)``,
  ``c = (g + L, 0)``, ``u = inf``; its dual is ``max_{x, t} t`` s.t. ``G x + t <= g + L``, ``t <= 0``, i.e.
  ``min s`` with ``s = L - t`` and ``x = lambda_x``.

The method is Mehrotra's predictor-corrector on the KKT conditions of the standard form (``A y = b``,
``A^T lambda + z - w = c``, ``y z = mu``, ``(u - y) w = mu``), started from the least-squares multipliers.
The normal equations ``A D A^T dlambda = r`` (``D = (z / y + w / (u - y))^-1``, capped by a small primal
regularisation) are regularised by ``1e-15`` of their diagonal and solved by the LU plus iterative refinement
against the unregularised matrix. A first pass takes long separate primal and dual steps; when it stalls
(nearly degenerate programs), a cautious pass with one shorter step kept near the central path starts over.
It stops when the relative primal residual ``||A y - b|| / (1 + ||b||)``, the relative dual residual
``||c - A^T lambda - z + w|| / (1 + ||c||)`` and the relative gap
``|c^T y - b^T lambda + u^T w| / (1 + |c^T y|)`` are all ``<= tol`` (see :func:`solve_standard_form` for the
statuses). Its duals lie in the relative interior of the optimal face (not at a vertex): Algorithm 1 then
removes every measurement that some optimal dual uses, as the paper's SeDuMi did.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..problems.fractional import Problem, num_rows_per_measurement
from ..problems.rows import explicit_program, row_positions
from ..status import RESULTS
from .results import PROGRAMS, ProgramSolution
from .standard_form import (
    CAUTIOUS_NEIGHBOURHOOD,
    CAUTIOUS_STEP_FRACTION,
    PRIMAL_REG,
    REFINE_STEPS,
    REFINE_TOL,
    REGULARISATION_FLOOR,
    START_MARGIN,
    STEP_FRACTION,
    WEIGHT_FLOOR,
    StandardFormSolution,
    checked_weights,
    combine_passes,
    interior_solution,
    refinement_floor,
    stall_message,
    stalled,
)


def _max_step(value: np.ndarray, direction: np.ndarray) -> float:
    """Largest ``alpha <= 1`` with ``value + alpha direction >= 0`` (``value > 0``)."""
    falling = direction < 0
    if not falling.any():
        return 1.0
    return float(min(1.0, np.min(-value[falling] / direction[falling])))


class _NormalSolver:
    """``(A D A^T + R) v = r`` by one sparse LU per interior-point iteration, in a fill-reducing order.

    ``R`` is diagonal: ``regularisation`` times the matrix's own diagonal (raised 1e3-fold, then 1e6-fold,
    when the factorisation fails), plus ``REGULARISATION_FLOOR`` times its largest diagonal entry. The floor
    freezes the multipliers whose rows all have ``D -> 0`` (a point that no optimal row pins down), whose block
    would otherwise fall below rounding against the rest. ``natural=False`` lets SuperLU choose a
    minimum-degree order (its cost is most of the factorisation's); the solver then runs on a matrix whose rows
    were permuted by :func:`_ordered_start` once, with ``natural=True``.
    """

    def __init__(self, A: sp.csr_matrix, D: np.ndarray, regularisation: float, natural: bool = True):
        N = (A @ sp.diags(D) @ A.T).tocsc()
        diagonal = N.diagonal()
        floor = REGULARISATION_FLOOR * max(float(diagonal.max(initial=0.0)), 1e-300)
        self.factor = None
        self.matrix = N  # unregularised: the refinement's reference
        for reg in (regularisation, 1e3 * regularisation, 1e6 * regularisation):
            matrix = (N + sp.diags(reg * diagonal + floor)).tocsc()
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", spla.MatrixRankWarning)
                    factor = spla.splu(
                        matrix,
                        permc_spec="NATURAL" if natural else "MMD_AT_PLUS_A",
                        diag_pivot_thresh=0.0,
                        options={"SymmetricMode": True},
                    )
            except RuntimeError:
                continue
            self.factor = factor
            break

    def solve(self, rhs: np.ndarray, floor: float = 0.0) -> np.ndarray:
        """The solution, refined against the unregularised matrix while that lowers the residual (an LU
        without pivoting loses digits when ``D`` spans many orders of magnitude, and the primal residual would
        inherit the error; a regularised solve alone leaves an error of the regularisation's size), until the
        residual is ``REFINE_TOL`` of ``rhs`` or below ``floor`` (:func:`refinement_floor`).

        One function on purpose: it assembles one standard form and maps its solution back (x, duals, status) for
        both programs, which share the row layout.
        """
        solution = self.factor.solve(rhs)
        target = max(REFINE_TOL * max(float(np.linalg.norm(rhs)), 1e-300), floor)
        best, best_norm = solution, float(np.linalg.norm(rhs - self.matrix @ solution))
        for _ in range(REFINE_STEPS):
            if best_norm <= target:
                break
            solution = best + self.factor.solve(rhs - self.matrix @ best)
            norm = float(np.linalg.norm(rhs - self.matrix @ solution))
            if not norm < best_norm:
                break
            best, best_norm = solution, norm
        return best


def _centred_step(alpha, point, d_y, d_z, d_w, n_comp, neighbourhood) -> float:
    """The longest step ``<= alpha`` (shrunk by 0.8 at a time) whose products ``y z`` and ``(u - y) w`` all stay
    ``>= neighbourhood`` times their mean: a wide neighbourhood of the central path."""
    y, z, w, v, bounded = point
    for _ in range(40):
        products = (y + alpha * d_y) * (z + alpha * d_z)
        if bounded.any():
            products = np.concatenate([products, ((v - alpha * d_y) * (w + alpha * d_w))[bounded]])
        if products.min(initial=np.inf) >= neighbourhood * products.sum() / n_comp:
            return alpha
        alpha *= 0.8
    return alpha


def _ordered_start(A: sp.csr_matrix, c: np.ndarray, regularisation: float) -> tuple[np.ndarray, np.ndarray]:
    """``(order, lambda_ls)``: a minimum-degree order of the rows of ``A`` for factorising ``A D A^T`` (SuperLU's,
    on ``D = 1``), and from the same factor the least-squares multipliers ``(A A^T)^-1 A c`` of the start, in
    that order (zeros when the factorisation fails)."""
    solver = _NormalSolver(A, np.ones(A.shape[1]), regularisation, natural=False)
    if solver.factor is None:
        return np.arange(A.shape[0]), np.zeros(A.shape[0])
    order = np.argsort(solver.factor.perm_c)
    return order, solver.solve(A @ c)[order]


def solve_standard_form(
    A: sp.csr_matrix,
    b: np.ndarray,
    c: np.ndarray,
    upper: np.ndarray,
    *,
    tol: float = 1e-10,
    acceptable_tol: float = 1e-8,
    max_iterations: int = 200,
    regularisation: float = 1e-15,
) -> StandardFormSolution:
    """Mehrotra predictor-corrector for ``min c^T y`` s.t. ``A y = b``, ``0 <= y <= upper`` (see module docstring).

    A first pass takes long separate primal and dual steps (``STEP_FRACTION``). On nearly degenerate programs
    (a tiny ``s*``, near ``gamma*`` in the L-infinity bisection) the normal equations lose the rank that
    ``A y = b`` needs while ``mu`` still falls, and the primal residual (or with it the gap) stops decreasing:
    the pass is then stopped as stalled (see :func:`stalled`; ``numerical_error``, as for a singular normal
    matrix), and unless it already reached ``acceptable_tol`` a second, cautious pass (one step length for both
    sides, half the way to the boundary, products kept above 0.1 of their mean) starts over with the iterations
    left. The better pass is returned: ``optimal`` when its measures are ``<= tol``, or ``<= acceptable_tol``
    after a stall (the message then says so and names both passes); ``numerical_error`` after a stall that
    neither pass overcame; ``iteration_limit`` when the first pass used every iteration without stalling. ``A``
    must have no all-zero row; ``upper`` must be positive (``inf`` allowed).
    """
    upper = np.asarray(upper, np.float64)
    if np.any(~(upper > 0)):
        raise ValueError("upper must be positive (inf allowed): a variable with upper bound 0 is fixed; remove it")
    A = sp.csr_matrix(A, dtype=np.float64)
    b = np.asarray(b, np.float64)
    c = np.asarray(c, np.float64)
    # One minimum-degree order for every iteration (the pattern of A D A^T does not change with D).
    order, start = _ordered_start(A, c, regularisation)
    A, b = A[order], b[order]
    result = combine_passes(
        lambda cautious, iterations: _mehrotra(A, b, c, upper, start, tol, iterations, regularisation, cautious),
        tol=tol,
        acceptable_tol=acceptable_tol,
        max_iterations=max_iterations,
    )
    multipliers = np.empty_like(result.multipliers)
    multipliers[order] = result.multipliers
    return result._replace(multipliers=multipliers)


class _Point(NamedTuple):
    """An interior iterate: ``y``, its duals ``z`` (of ``y >= 0``) and ``w`` (of ``y <= u``), and ``v = u - y``."""

    y: np.ndarray
    z: np.ndarray
    w: np.ndarray
    v: np.ndarray
    bounded: np.ndarray


class _Newton(NamedTuple):
    """What every Newton direction of one iteration shares: the factorised normal matrix and the residuals."""

    A: sp.csr_matrix
    AT: sp.csr_matrix
    normal: _NormalSolver
    D: np.ndarray
    r_p: np.ndarray
    r_d: np.ndarray
    floor: float


def _direction(newton: _Newton, point: _Point, r_yz: np.ndarray, r_vw: np.ndarray):
    """``(dy, dlambda, dz, dw)`` for the complementarity targets ``r_yz``, ``r_vw`` (normal equations)."""
    y, z, w, v, bounded = point
    rho = newton.r_d - r_yz / y + np.where(bounded, r_vw / v, 0.0)
    d_lam = newton.normal.solve(newton.r_p + newton.A @ (newton.D * rho), newton.floor)
    d_y = newton.D * (newton.AT @ d_lam - rho)
    d_z = (r_yz - z * d_y) / y
    d_w = np.where(bounded, (r_vw + w * d_y) / v, 0.0)
    return d_y, d_lam, d_z, d_w


def _step_lengths(point: _Point, d_y, d_z, d_w) -> tuple[float, float]:
    """The longest primal and dual steps that keep ``y, u - y`` and ``z, w`` nonnegative."""
    y, z, w, v, bounded = point
    alpha_p = min(_max_step(y, d_y), _max_step(v[bounded], -d_y[bounded]))
    alpha_d = min(_max_step(z, d_z), _max_step(w[bounded], d_w[bounded]))
    return alpha_p, alpha_d


def _mehrotra(A, b, c, upper, start, tol, max_iterations, regularisation, cautious: bool):
    """One pass of the predictor-corrector from the standard start (``start``: the least-squares multipliers),
    in the row order of ``A`` as given: long separate primal and dual steps, or (``cautious``) one shorter step
    kept in a neighbourhood of the path.

    One function on purpose: one predictor-corrector loop whose iterate and factor the predictor, the corrector and
    the step lengths share.
    """
    step_fraction = CAUTIOUS_STEP_FRACTION if cautious else STEP_FRACTION
    N = A.shape[1]
    bounded = np.isfinite(upper)
    u = np.where(bounded, upper, 0.0)
    AT = A.T.tocsr()
    scale_c = max(1.0, float(np.abs(c).max(initial=0.0)))
    # Start: y inside its box (the middle of [0, u], or 1 / N for unbounded y), the least-squares multipliers,
    # and z, w the positive and negative parts of c - A^T lambda plus a margin, so that the products are of
    # one size.
    y = np.where(bounded, 0.5 * u, 1.0 / max(N, 1))
    lam = start
    fit = c - AT @ lam
    margin = START_MARGIN * max(float(np.mean(np.abs(fit))), 1e-12 * scale_c)
    z = np.maximum(fit, 0.0) + margin
    w = np.where(bounded, np.maximum(-fit, 0.0) + margin, 0.0)
    n_comp = N + int(bounded.sum())
    norm_b = 1.0 + float(np.linalg.norm(b))
    norm_c = 1.0 + float(np.linalg.norm(c))
    status, message = RESULTS.iteration_limit, f"no convergence to {tol:g} in {max_iterations} iterations"
    iteration = 0
    primal_residual = dual_residual = gap = float("inf")
    history = []
    for iteration in range(max_iterations + 1):
        v = np.where(bounded, u - y, 1.0)
        r_p = b - A @ y
        r_d = c - AT @ lam - z + w
        primal_value = float(c @ y)
        dual_value = float(b @ lam - u @ w)
        primal_residual = float(np.linalg.norm(r_p)) / norm_b
        dual_residual = float(np.linalg.norm(r_d)) / norm_c
        gap = abs(primal_value - dual_value) / (1.0 + abs(primal_value))
        if not all(np.isfinite((primal_residual, dual_residual, gap))):
            status, message = RESULTS.numerical_error, f"non-finite iterate at iteration {iteration}"
            break
        if max(primal_residual, dual_residual, gap) <= tol:
            status, message = RESULTS.optimal, ""
            break
        mu = (float(y @ z) + float(v[bounded] @ w[bounded])) / n_comp
        history.append((max(primal_residual, dual_residual, gap), mu))
        if stalled(history, tol):
            status, message = RESULTS.numerical_error, stall_message(iteration, primal_residual, dual_residual, gap)
            break
        if iteration == max_iterations:
            break
        inv_D = z / y + np.where(bounded, w / v, 0.0)
        D = 1.0 / (inv_D + PRIMAL_REG * scale_c)
        normal = _NormalSolver(A, D, regularisation)
        if normal.factor is None:
            status, message = RESULTS.numerical_error, f"singular normal matrix at iteration {iteration}"
            break

        point = _Point(y, z, w, v, bounded)
        newton = _Newton(A, AT, normal, D, r_p, r_d, refinement_floor(primal_residual, norm_b, tol))
        d_y, d_lam, d_z, d_w = _direction(newton, point, -y * z, np.where(bounded, -v * w, 0.0))
        alpha_p, alpha_d = _step_lengths(point, d_y, d_z, d_w)
        y_a, z_a, w_a = y + alpha_p * d_y, z + alpha_d * d_z, w + alpha_d * d_w
        mu_affine = (float(y_a @ z_a) + float((u - y_a)[bounded] @ w_a[bounded])) / n_comp
        sigma = min(1.0, (mu_affine / mu) ** 3) if mu > 0 else 0.0
        r_yz = sigma * mu - y * z - d_y * d_z
        r_vw = np.where(bounded, sigma * mu - v * w + d_y * d_w, 0.0)
        d_y, d_lam, d_z, d_w = _direction(newton, point, r_yz, r_vw)
        alpha_p, alpha_d = _step_lengths(point, d_y, d_z, d_w)
        if cautious:
            # One step length for both sides, kept in the neighbourhood: with separate long steps,
            # complementarity can reach 0 before A y = b does (degenerate programs near gamma*).
            alpha = _centred_step(
                step_fraction * min(alpha_p, alpha_d), point, d_y, d_z, d_w, n_comp, CAUTIOUS_NEIGHBOURHOOD
            )
            alpha_p = alpha_d = alpha
        else:
            alpha_p, alpha_d = step_fraction * alpha_p, step_fraction * alpha_d
        y = y + alpha_p * d_y
        lam = lam + alpha_d * d_lam
        z = z + alpha_d * d_z
        w = np.where(bounded, w + alpha_d * d_w, 0.0)
        z = np.maximum(z, 1e-300)
        y = np.clip(y, 1e-300, None)
        y = np.where(bounded, np.minimum(y, u * (1 - 1e-16) - 1e-300), y)
        w = np.where(bounded, np.maximum(w, 1e-300), 0.0)
    return StandardFormSolution(
        y=y,
        multipliers=lam,
        status=status,
        iterations=iteration,
        primal_residual=primal_residual,
        dual_residual=dual_residual,
        gap=gap,
        message=message,
    )


@dataclasses.dataclass(frozen=True)
class IPMBackend:
    """The LPs (``norm == "linf"``) of both algorithms by the sparse interior-point method of this module.

    Meant for the large sparse known-rotation problems, where PDHG does not converge in a useful time; it
    serves small dense problems too (the normal matrix is then ``n x n``). SOCPs (``norm == "l2"``) are not
    supported: use ``"pdhg"`` or ``"exact"``. Its duals are interior (``interior_duals``): Algorithm 1 removes
    every measurement some optimal dual uses (all copies of a duplicated one, for instance). The iterated
    L-infinity baselines (:func:`~dualoutlier_jax.algorithms.linf.iterated_linf`) run on it too: their programs
    near ``gamma*`` are degenerate (``s*`` of order ``rel_tol``), where it often stalls short of ``tol`` and
    its duals miss the certificate by rounding; ``iterated_linf`` then certifies the support on its own at
    ``delta``.

    Attributes:
        tol: relative primal residual, dual residual and gap at which it stops.
        acceptable_tol: the same measures accepted as ``optimal`` when both passes stall short of ``tol``
            (the solution's message then gives the accuracy reached).
        max_iterations: interior-point iterations (both passes together) before ``iteration_limit``.
        regularisation: relative diagonal regularisation of the normal matrix.
    """

    tol: float = 1e-10
    acceptable_tol: float = 1e-8
    max_iterations: int = 200
    regularisation: float = 1e-15
    name: str = "ipm"

    def __post_init__(self):
        if not (0 < self.tol < 1):
            raise ValueError(f"tol must be in (0, 1), got {self.tol}")
        if not (self.tol <= self.acceptable_tol < 1):
            raise ValueError(f"acceptable_tol must be in [tol, 1), got {self.acceptable_tol}")
        if isinstance(self.max_iterations, bool) or not isinstance(self.max_iterations, (int, np.integer)):
            raise ValueError(f"max_iterations must be an integer, got {self.max_iterations!r}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations}")
        if not (0 <= self.regularisation < 1):
            raise ValueError(f"regularisation must be in [0, 1), got {self.regularisation}")

    def solve(
        self, problem: Problem, program: str, *, active=None, weights=None, warm_start=None, slack_lower: float = 0.0
    ) -> ProgramSolution:
        """Solve ``program`` over ``mask & active``; ``weights`` weight the slacks of ``"l1"``, ``slack_lower``
        replaces the bound ``s >= 0`` of ``"feasibility"``. ``warm_start`` is accepted and ignored (an
        interior-point method gains little from a start near the boundary).

        One function on purpose: it assembles one standard form and maps its solution back (x, duals, status) for
        both programs, which share the row layout.
        """
        if program not in PROGRAMS:
            raise ValueError(f"program must be one of {PROGRAMS}, got {program!r}")
        if problem.batch_shape:
            raise ValueError("the ipm backend solves one problem at a time; index the batch first")
        if problem.norm != "linf":
            raise ValueError(f"the ipm backend solves LPs only (norm 'linf'); got norm {problem.norm!r}")
        m = problem.num_measurements
        weights = checked_weights(m, weights, slack_lower)
        start = time.perf_counter()
        ep = explicit_program(problem, active)
        G, g = ep.G.tocsr(), ep.g
        R, n = G.shape
        if R == 0:
            raise ValueError("no active measurements: the program is empty")
        # Rows of weight <= 1e-12 of the largest cost next to nothing and have the dual box [0, ~0]: they leave
        # the program (y = 0 there; their slacks still count in the value). Columns no remaining row touches
        # (stored zeros aside) are not determined by it and come back as 0.
        costs = weights[ep.row_owner] if program == "l1" else np.ones(R)
        priced = costs > WEIGHT_FLOOR * float(costs.max(initial=0.0))
        G_priced = G[priced]
        G_priced.eliminate_zeros()
        used = np.flatnonzero(np.diff(G_priced.tocsc().indptr) > 0)
        G_used = G_priced[:, used]
        if program == "l1":
            A, b, c, upper = G_used.T.tocsr(), np.zeros(used.size), g[priced], costs[priced]
        else:
            A = sp.vstack(
                [sp.hstack([G_used.T, sp.csr_matrix((used.size, 1))]), sp.csr_matrix(np.ones((1, R + 1)))],
                format="csr",
            )
            b = np.concatenate([np.zeros(used.size), [1.0]])
            # Cost g on the rows and -L on the bound's multiplier y_0: equal to (g + L, 0) on 1^T y + y_0 = 1 up
            # to the constant L, without L in every row's cost (which would loosen the relative tolerances).
            c = np.concatenate([g[priced], [-slack_lower]])
            upper = np.full(R + 1, np.inf)
        if priced.any():
            solution = solve_standard_form(
                A,
                b,
                c,
                upper,
                tol=self.tol,
                acceptable_tol=self.acceptable_tol,
                max_iterations=self.max_iterations,
                regularisation=self.regularisation,
            )
        else:  # every weight is 0: any x is optimal, with value 0
            solution = StandardFormSolution(np.zeros(0), np.zeros(0), RESULTS.optimal, 0, 0.0, 0.0, 0.0)
        x = np.zeros(n)
        x[used] = solution.multipliers[: used.size]
        residual = G @ x - g
        row_slack_flat = np.maximum(0.0, residual)
        y = np.zeros(R)
        if program == "l1":
            y[priced] = np.clip(solution.y, 0.0, upper)
            value = float(costs @ row_slack_flat)
        else:
            y = np.clip(solution.y[:R], 0.0, None)
            value = max(float(slack_lower), float(residual.max()))
        owners, columns = row_positions(problem, ep)
        r = num_rows_per_measurement(problem)
        row_dual = np.zeros((m, r))
        row_slack = np.zeros((m, r))
        row_dual[owners, columns] = y
        row_slack[owners, columns] = row_slack_flat
        return interior_solution(problem, solution, x, value, row_dual, row_slack, start)
