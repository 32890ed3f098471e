"""The ``rcs`` backend: the LPs of both algorithms on known-rotation problems by an interior-point method in JAX
whose Newton systems are solved through the reduced camera system.

Same programs, tolerances, statuses and interior duals as the host ``ipm`` backend
(:class:`~dualoutlier_jax.solvers.ipm.IPMBackend`): the dual standard form of Algorithm 2's L1 LP or of
Algorithm 1's feasibility LP (with the bound ``s >= slack_lower``), Mehrotra's predictor-corrector, stopping when
the relative primal residual, dual residual and gap are all ``<= tol`` (``acceptable_tol`` after a stall), its duals
in the relative interior of the optimal face (``interior_duals``), which Algorithm 1's support rule and
certificates consume as they consume ``ipm``'s. Each iteration is jit-compiled (:mod:`.rcs_ipm`); its normal
equations ``G^T D G`` are solved by eliminating the points (3x3 blocks) and factorising the ``3C x 3C`` camera
system by Cholesky (:mod:`.schur`), so the work per iteration is linear in the observations plus ``O(C^3)``
(``camera_solver="cg"``, the default beyond ``AUTO_CHOLESKY_CAMERAS`` cameras: preconditioned conjugate gradients
on that system, matrix-free, instead).
Only known-rotation problems with max-norm residuals (``kind == "known_rotation"``, ``norm == "linf"``) are
solved; float64 must be enabled (:mod:`.precision`). Programs on fewer than ``1 / SMALL_FRACTION`` of the
measurements (Algorithm 1's certification solves on a removed set alone) are handed to the host ``ipm`` (same
program, same tolerances, on the active rows only).

Sharding: ``RCSBackend(mesh=device_mesh("obs"))`` splits the observations (rows, their duals and every sum over
them) over the devices of a 1-D :class:`jax.sharding.Mesh`; the per-point and per-camera sums and ``S`` are then
combined across devices by XLA's all-reduce (the camera system is replicated, being small). The values equal one
device's to rounding. Multi-host: in every process, before any other JAX call, run
``jax.distributed.initialize(coordinator_address="host0:1234", num_processes=N, process_id=i)`` (on Cloud TPU and
SLURM / Open MPI clusters ``jax.distributed.initialize()`` finds them itself); ``jax.devices()`` then lists every
process's devices, ``device_mesh("obs")`` spans them, and every process runs the same solve on the same problem
(built from the same files) and gets the same result.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from ..problems.fractional import Problem
from ..problems.rows import linear_rows
from ..status import RESULTS
from . import schur
from .ipm import WEIGHT_FLOOR, IPMBackend, StandardFormSolution, checked_weights, interior_solution
from .precision import require_float64
from .rcs_ipm import Program, Rows, Sizes, solve_program, with_constants
from .results import PROGRAMS, ProgramSolution

# A program on fewer than 1 / SMALL_FRACTION of the problem's measurements (Algorithm 1's certification solves on a
# removed set alone) goes to the host ipm: the same program and tolerances on the active rows only, where the
# compiled iteration would carry every frozen row of the problem.
SMALL_FRACTION = 16
# camera_solver="auto" factorises the dense camera system up to this many cameras and takes conjugate gradients beyond:
# S is (3C)^2 float64 (288 MB at 2,000 cameras) and its Cholesky (3C)^3 / 3 flops (7e10) every iteration.
AUTO_CHOLESKY_CAMERAS = 2000
CAMERA_SOLVER_CHOICES = ("auto", *schur.CAMERA_SOLVERS)


def problem_layout(problem: Problem) -> tuple[schur.Layout, int, int]:
    """``(layout, P, C)``: the observations' points and cameras from the problem's columns (camera 0, the gauge,
    has zero translation coefficients)."""
    num_points = int(problem.aux["num_points"])
    num_cameras = int(problem.aux["Q"].shape[-3])
    cols = np.asarray(problem.cols)
    point = cols[:, 0] // 3
    t_col = cols[:, 3]
    camera = np.where(t_col >= 3 * num_points, (t_col - 3 * num_points) // 3 + 1, 0)
    return schur.make_layout(point, camera, num_cameras), num_points, num_cameras


def check_known_rotation(problem: Problem, backend: str = "rcs") -> None:
    """ValueError unless ``problem`` is one known-rotation LP (the only kind the reduced camera system fits)."""
    if problem.batch_shape:
        raise ValueError(f"the {backend} backend solves one problem at a time; index the batch first")
    if problem.kind != "known_rotation":
        raise ValueError(
            f"the {backend} backend solves known-rotation structure and motion only; got a {problem.kind!r} problem "
            "(use 'ipm', 'pdhg' or 'exact')"
        )
    if problem.norm != "linf":
        raise ValueError(f"the {backend} backend solves LPs only (norm 'linf'); got norm {problem.norm!r}")


@dataclasses.dataclass(frozen=True)
class RCSBackend:
    """Both algorithms' LPs on known-rotation problems by the JAX interior-point method (module docstring).

    Attributes:
        tol, acceptable_tol, max_iterations, regularisation: as :class:`~dualoutlier_jax.solvers.ipm.IPMBackend`
            (the same defaults and meaning).
        mesh: a 1-D :class:`jax.sharding.Mesh` to split the observations over (``None``: default device).
        camera_solver: ``"auto"`` (default: ``"cholesky"`` up to ``AUTO_CHOLESKY_CAMERAS`` cameras, ``"cg"``
            beyond), ``"cholesky"`` (the dense camera system, factorised) or ``"cg"`` (block-Jacobi preconditioned
            conjugate gradients, matrix-free: ``S`` is not formed; :mod:`.schur`). CG needs ever more steps as the
            interior point nears the optimum and its normal equations grow ill-conditioned, and where points are
            left with nearly singular blocks (seen twice by one camera, the rest of their rows frozen) its
            matrix-free products lose digits and it can stall short of the direction Cholesky finds (a known limit,
            tested as such; the interior point's own measures then judge the iterate): it is for camera systems too
            large to hold dense, not for speed.
    """

    tol: float = 1e-10
    acceptable_tol: float = 1e-8
    max_iterations: int = 200
    regularisation: float = 1e-15
    mesh: Mesh | None = None
    camera_solver: str = "auto"
    name: str = "rcs"

    def __post_init__(self):
        IPMBackend(self.tol, self.acceptable_tol, self.max_iterations, self.regularisation)  # the same checks
        if self.mesh is not None and len(self.mesh.axis_names) != 1:
            raise ValueError(f"mesh must be 1-D, got axes {self.mesh.axis_names}")
        if self.camera_solver not in CAMERA_SOLVER_CHOICES:
            raise ValueError(f"camera_solver must be one of {CAMERA_SOLVER_CHOICES}, got {self.camera_solver!r}")

    def solves(self, problem: Problem) -> bool:
        """Whether this backend takes ``problem``: one known-rotation LP (``kind == "known_rotation"``, ``"linf"``)."""
        return not problem.batch_shape and problem.kind == "known_rotation" and problem.norm == "linf"

    def solve(
        self, problem: Problem, program: str, *, active=None, weights=None, warm_start=None, slack_lower: float = 0.0
    ) -> ProgramSolution:
        """Solve ``program`` over ``mask & active``; ``weights`` weight the slacks of ``"l1"``, ``slack_lower``
        replaces the bound ``s >= 0`` of ``"feasibility"``; ``warm_start`` is accepted and ignored (as ``ipm``).
        ValueError for any problem but a single known-rotation LP."""
        if program not in PROGRAMS:
            raise ValueError(f"program must be one of {PROGRAMS}, got {program!r}")
        check_known_rotation(problem)
        require_float64(problem, "the rcs backend")
        m = problem.num_measurements
        weights = checked_weights(m, weights, slack_lower)
        begin = time.perf_counter()
        active = np.asarray(problem.mask) & (np.ones(m, bool) if active is None else np.asarray(active, bool))
        if not active.any():
            raise ValueError("no active measurements: the program is empty")
        if active.sum() * SMALL_FRACTION < int(np.sum(problem.mask)):
            host = IPMBackend(self.tol, self.acceptable_tol, self.max_iterations, self.regularisation)
            return host.solve(problem, program, active=active, weights=weights, slack_lower=slack_lower)
        coef, rhs = program_rows(problem)
        structure = problem_layout(problem)
        r = coef.shape[1]
        costs = np.repeat(weights[:, None], r, axis=1) if program == "l1" else np.ones((m, r))
        active_rows = np.repeat(active[:, None], r, axis=1)
        largest = float(costs[active_rows].max(initial=0.0))
        live = active_rows & (costs > WEIGHT_FLOOR * largest)
        _, num_points, num_cameras = structure
        if not live.any():  # every weight is 0: any x is optimal, with value 0
            solution = StandardFormSolution(None, None, RESULTS.optimal, 0, 0.0, 0.0, 0.0)
            X, T, y_rows = np.zeros((num_points, 3)), np.zeros((num_cameras, 3)), np.zeros((m, r))
        else:
            prog, sizes = standard_form(structure, program, coef, rhs, costs, live, slack_lower)
            if self.mesh is not None:  # the sharded copy of the rows is the program's: this one is not held
                prog = shard_program(prog, self.mesh)
                del coef, rhs
            solution, X, T, y_rows = self._solve(prog, sizes, program, costs, live)
            del prog
            if self.mesh is not None:
                coef, rhs = program_rows(problem)
        residual = np.asarray(_row_residuals(coef, structure[0], jnp.asarray(X.T), jnp.asarray(T.T), rhs)).T
        return _packaged(problem, program, solution, (X, T, y_rows), (residual, costs, active_rows), slack_lower, begin)

    def _solve(self, prog, sizes, program, costs, live):
        """The interior-point solve of ``prog`` (sharded by the caller when there is a mesh) on the device(s):
        ``(solution, X, T, row duals (m, r))`` on the host."""
        sizes = sizes._replace(camera_solver=camera_solver_for(self.camera_solver, sizes.cameras))
        solution = solve_program(
            prog,
            sizes,
            tol=self.tol,
            acceptable_tol=self.acceptable_tol,
            max_iterations=self.max_iterations,
            regularisation=self.regularisation,
        )
        X, T, _ = (np.asarray(part).T for part in jax.device_get(solution.multipliers))
        y_obs = np.asarray(jax.device_get(solution.y.obs)).T[: live.shape[0]]
        upper = costs if program == "l1" else np.inf
        return solution, X, T, np.where(live, np.clip(y_obs, 0.0, upper), 0.0)


def camera_solver_for(choice: str, num_cameras: int) -> str:
    """The camera solver ``choice`` names for a problem of ``num_cameras`` cameras (``"auto"``: ``"cholesky"`` up to
    ``AUTO_CHOLESKY_CAMERAS``, ``"cg"`` beyond)."""
    if choice != "auto":
        return choice
    return "cholesky" if num_cameras <= AUTO_CHOLESKY_CAMERAS else "cg"


@jax.jit
def program_rows(problem: Problem) -> tuple[jax.Array, jax.Array]:
    """The problem's :func:`~dualoutlier_jax.problems.rows.linear_rows` in :mod:`.rcs_ipm`'s layout (observations
    last): coefficients ``(6, r, m)`` and right-hand sides ``(r, m)``, derived on the device (one fused pass, where
    a host copy and its transpose would hold several ``(m, r, 6)`` temporaries: 288 MB each at a million
    observations)."""
    coef, rhs = linear_rows(problem)
    return jnp.transpose(coef, (2, 1, 0)), rhs.T


@jax.jit
def _row_residuals(coef, layout, X, T, rhs) -> jax.Array:
    """``G_r x - g_r`` of every row as ``(r, m)``, for ``x = (X (3, P), T (3, C))`` and :func:`program_rows`."""
    return schur.forward(coef, layout, X, T) - rhs


def standard_form(structure, program, coef, rhs, costs, live, slack_lower) -> tuple[Program, Sizes]:
    """``(Program, Sizes)`` of the standard form of ``program`` on the rows ``coef (6, r, m)``, ``rhs (r, m)``
    (:func:`program_rows`) of a problem whose :func:`problem_layout` is ``structure``: costs ``rhs`` (and
    ``-slack_lower`` on the feasibility program's extra variable), upper bounds ``costs (m, r)`` on the ``"l1"`` rows
    (unbounded otherwise), rows outside ``live (m, r)`` frozen."""
    layout, num_points, num_cameras = structure
    l1 = program == "l1"
    dtype = coef.dtype
    extra = 0 if l1 else 1
    last = lambda rows: jnp.asarray(np.ascontiguousarray(rows.T))
    prog = Program(
        coef=coef,
        layout=layout,
        c=Rows(rhs, jnp.full((extra,), -float(slack_lower), dtype)),
        upper=Rows(last(np.where(live & l1, costs, 0.0)), jnp.zeros(extra, dtype)),
        live=Rows(last(live), jnp.ones(extra, bool)),
        bounded=Rows(last(live & l1), jnp.zeros(extra, bool)),
    )
    return with_constants(prog), Sizes(num_points, num_cameras, extra)


def shard_program(prog: Program, mesh: Mesh) -> Program:
    """``prog`` with its observation axis padded to a multiple of the mesh size (frozen rows on point 0 and camera
    0) and split over ``mesh``; the pairs of the camera system and the extra column are replicated."""
    axis = mesh.axis_names[0]
    m = prog.coef.shape[-1]
    extra = (-m) % mesh.size
    pad = lambda leaf, value=0: jnp.pad(leaf, [(0, 0)] * (leaf.ndim - 1) + [(0, extra)], constant_values=value)
    split = lambda leaf: jax.device_put(leaf, NamedSharding(mesh, P(*[None] * (leaf.ndim - 1), axis)))
    whole = lambda leaf: jax.device_put(leaf, NamedSharding(mesh, P()))
    rows = lambda r, value=0: Rows(split(pad(r.obs, value)), whole(r.extra))
    layout = prog.layout._replace(point=split(pad(prog.layout.point)), camera=split(pad(prog.layout.camera)))
    layout = layout._replace(pair_a=whole(layout.pair_a), pair_b=whole(layout.pair_b))
    layout = layout._replace(pair_block=whole(layout.pair_block))
    return Program(
        coef=split(pad(prog.coef)),
        layout=layout,
        c=rows(prog.c),
        upper=rows(prog.upper),
        live=rows(prog.live, False),
        bounded=rows(prog.bounded, False),
        count=whole(prog.count),
        cost_scale=whole(prog.cost_scale),
        cost_norm=whole(prog.cost_norm),
    )


def _packaged(problem, program, solution, duals, rows, slack_lower, begin):
    """The :class:`ProgramSolution` of ``ipm``'s layout: ``x = (X, T[1:])``, slacks and value from ``x``, for
    ``duals = (X, T, y_rows)`` and ``rows = (residual, costs, active_rows)`` (``residual (m, r)``: ``G_r x - g_r``)."""
    (X, T, y_rows), (residual, costs, active_rows) = duals, rows
    x = np.concatenate([X.reshape(-1), T[1:].reshape(-1)])
    row_slack = np.where(active_rows, np.maximum(0.0, residual), 0.0)
    if program == "l1":
        value = float(np.sum(costs * row_slack))
    else:
        value = max(float(slack_lower), float(residual[active_rows].max()))
    return interior_solution(problem, solution, x, value, y_rows, row_slack, begin)
