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
Only known-rotation problems (``kind == "known_rotation"``) are solved; float64 must be enabled
(:mod:`.precision`). LP programs (``norm == "linf"``) on fewer than ``1 / SMALL_FRACTION`` of the measurements
(Algorithm 1's certification solves on a removed set alone) are handed to the host ``ipm`` (same program, same
tolerances, on the active rows only). SOCPs (``norm == "l2"``: each observation's cone ``||A_i x + b_i|| <= delta
(c_i^T x + d_i) + s``, and its depth rows) are solved by the same predictor-corrector with the Nesterov-Todd scaling
of each cone (:mod:`.rcs_cones`), at every size (no host interior point takes cones), not sharded (``mesh`` must be
``None``); the statuses, tolerances and interior duals are the LP's.

Shape buckets (``RCSBackend(buckets=True)``, the default): the compiled start and iteration take their shapes from
the observations ``N``, points ``P``, cameras ``C`` and the observation pairs ``K`` of the camera system's sums
(:class:`~.schur.Layout`), so every new size compiled them again (9-13 s on a CPU). Each of the four is padded to
its bucket (:func:`bucket`): the smallest ``j 2^e >= n`` with ``j`` in ``4..7``, and at least ``MIN_BUCKET`` = 16
(..., 16, 20, 24, 28, 32, 40, 48, 56, 64, 80, ...: four sizes an octave), so a problem whose four sizes fall in the
same buckets as an earlier one's runs the programs already compiled (in memory, and from one run to the next
through a persistent compilation cache, as the ``dualoutlier`` command keeps). The padding changes nothing: padded
observations have zero rows and are frozen (weight 0, the rows of inactive measurements), padded points and cameras
have no observation, so their blocks are empty and replaced by identities (as the gauge camera's is) and their
unknowns solve to 0, and padded pairs add to the out-of-range block ``C^2``, which the scatter-adds drop. The
solution (``x``, duals, slacks, value, iterations) is the problem's own, equal to the exact-shape solve's to
rounding, and ``camera_solver="auto"`` chooses by the real camera count. Overhead: each size is padded by less than
25% (9% on average over sizes spread evenly on a log scale), so the work and memory linear in the observations and
pairs grow by at most 1.25x; the dense camera system ``(3C)^2`` by at most 1.56x and its Cholesky ``(3C)^3`` by at
most 1.95x (1.3x on average); a million observations pad to 1,048,576 (+5%). Not bucketed: the problem's rows
(:func:`program_rows`, 0.2 s to compile) and the small operations around the solve, compiled once per problem shape.
``buckets=False`` keeps the exact shapes.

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
from . import rcs_cones, rcs_socp, schur
from .ipm import IPMBackend
from .precision import require_float64
from .rcs_ipm import Program, Rows, Sizes, solve_program, with_constants
from .results import PROGRAMS, ProgramSolution
from .standard_form import WEIGHT_FLOOR, StandardFormSolution, checked_weights, interior_solution

# A program on fewer than 1 / SMALL_FRACTION of the problem's measurements (Algorithm 1's certification solves on a
# removed set alone) goes to the host ipm: the same program and tolerances on the active rows only, where the
# compiled iteration would carry every frozen row of the problem.
SMALL_FRACTION = 16
# camera_solver="auto" factorises the dense camera system up to this many cameras and takes conjugate gradients beyond:
# S is (3C)^2 float64 (288 MB at 2,000 cameras) and its Cholesky (3C)^3 / 3 flops (7e10) every iteration.
AUTO_CHOLESKY_CAMERAS = 2000
CAMERA_SOLVER_CHOICES = ("auto", *schur.CAMERA_SOLVERS)
# Shape buckets (RCSBackend(buckets=True), module docstring): sizes padded to j 2^e, j in 4..7, at least MIN_BUCKET.
BUCKET_STEPS = 4
MIN_BUCKET = 16


def bucket(n: int) -> int:
    """The padded size of ``n``: the smallest ``j 2^e >= n`` with ``j`` in ``4..7`` (``BUCKET_STEPS`` steps an
    octave: ..., 16, 20, 24, 28, 32, 40, 48, 56, 64, ...), and at least ``MIN_BUCKET``. Monotone, ``>= n``, and
    below ``1.25 n`` from ``MIN_BUCKET`` on (a size just above ``4 2^e`` pads to ``5 2^e``)."""
    n = int(n)
    if n <= MIN_BUCKET:
        return MIN_BUCKET
    step = 1 << (n.bit_length() - BUCKET_STEPS.bit_length())  # 2^e with 4 2^e <= n < 8 2^e
    return -(-n // step) * step


def problem_sizes(problem: Problem) -> tuple[int, int, int]:
    """``(m, P, C)``: the problem's measurements (padding included), points and cameras."""
    return problem.num_measurements, int(problem.aux["num_points"]), int(problem.aux["Q"].shape[-3])


def problem_layout(problem: Problem, buckets: bool = False) -> tuple[schur.Layout, int, int]:
    """``(layout, P, C)``: the observations' points and cameras from the problem's columns (camera 0, the gauge,
    has zero translation coefficients). ``buckets``: the observations, points, cameras and pairs padded to their
    :func:`bucket` sizes (module docstring; ``P``, ``C`` are then the padded counts)."""
    m, num_points, num_cameras = problem_sizes(problem)
    cols = np.asarray(problem.cols)
    point = cols[:, 0] // 3
    t_col = cols[:, 3]
    camera = np.where(t_col >= 3 * num_points, (t_col - 3 * num_points) // 3 + 1, 0)
    if not buckets:
        return schur.make_layout(point, camera, num_cameras), num_points, num_cameras
    padded_points, padded_cameras = bucket(num_points), bucket(num_cameras)
    layout = schur.make_layout(point, camera, padded_cameras, bucket(m), bucket(schur.pair_count(point)))
    return layout, padded_points, padded_cameras


def check_known_rotation(problem: Problem, backend: str = "rcs") -> None:
    """ValueError unless ``problem`` is one known-rotation LP (the only kind the reduced camera system fits)."""
    if problem.batch_shape:
        raise ValueError(f"the {backend} backend solves one problem at a time; index the batch first")
    if problem.kind != "known_rotation":
        raise ValueError(
            f"the {backend} backend solves known-rotation structure and motion only; got a {problem.kind!r} problem "
            "(use 'ipm', 'pdhg' or 'exact')"
        )
    if problem.norm not in ("linf", "l2"):
        raise ValueError(f"the {backend} backend solves norms 'linf' and 'l2'; got norm {problem.norm!r}")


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
        buckets: pad the observations, points, cameras and observation pairs to :func:`bucket` sizes (default
            True), so that problems of nearby sizes share compiled programs (module docstring); False: the exact
            shapes. The solution is the same either way (to rounding; it is for the real problem only).
    """

    tol: float = 1e-10
    acceptable_tol: float = 1e-8
    max_iterations: int = 200
    regularisation: float = 1e-15
    mesh: Mesh | None = None
    camera_solver: str = "auto"
    buckets: bool = True
    name: str = "rcs"

    def __post_init__(self):
        IPMBackend(self.tol, self.acceptable_tol, self.max_iterations, self.regularisation)  # the same checks
        if self.mesh is not None and len(self.mesh.axis_names) != 1:
            raise ValueError(f"mesh must be 1-D, got axes {self.mesh.axis_names}")
        if self.camera_solver not in CAMERA_SOLVER_CHOICES:
            raise ValueError(f"camera_solver must be one of {CAMERA_SOLVER_CHOICES}, got {self.camera_solver!r}")

    def solves(self, problem: Problem) -> bool:
        """Whether this backend takes ``problem``: one known-rotation LP or SOCP (``kind == "known_rotation"``)."""
        return not problem.batch_shape and problem.kind == "known_rotation" and problem.norm in ("linf", "l2")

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
        if problem.norm == "l2":
            return self._solve_cones(problem, program, active, weights, slack_lower, begin)
        if active.sum() * SMALL_FRACTION < int(np.sum(problem.mask)):
            host = IPMBackend(self.tol, self.acceptable_tol, self.max_iterations, self.regularisation)
            return host.solve(problem, program, active=active, weights=weights, slack_lower=slack_lower)
        structure = problem_layout(problem, self.buckets)
        size = structure[0].point.shape[0]  # the observations, padded to their bucket (m without buckets)
        coef, rhs = padded_rows(problem, size)
        r = coef.shape[1]
        costs = np.repeat(weights[:, None], r, axis=1) if program == "l1" else np.ones((m, r))
        active_rows = np.repeat(active[:, None], r, axis=1)
        largest = float(costs[active_rows].max(initial=0.0))
        live = active_rows & (costs > WEIGHT_FLOOR * largest)
        _, num_points, num_cameras = problem_sizes(problem)
        if not live.any():  # every weight is 0: any x is optimal, with value 0
            solution = StandardFormSolution(None, None, RESULTS.optimal, 0, 0.0, 0.0, 0.0)
            X, T, y_rows = np.zeros((structure[1], 3)), np.zeros((structure[2], 3)), np.zeros((m, r))
        else:
            grow = lambda rows, fill: np.pad(rows, [(0, size - m), (0, 0)], constant_values=fill)  # noqa: E731
            prog, sizes = standard_form(structure, program, coef, rhs, grow(costs, 0.0), grow(live, False), slack_lower)
            if self.mesh is not None:  # the sharded copy of the rows is the program's: this one is not held
                prog = shard_program(prog, self.mesh)
                del coef, rhs
            solution, X, T, y_rows = self._solve(prog, sizes, program, costs, live, num_cameras)
            del prog
            if self.mesh is not None:
                coef, rhs = padded_rows(problem, size)
        residual = np.asarray(_row_residuals(coef, structure[0], jnp.asarray(X.T), jnp.asarray(T.T), rhs)).T[:m]
        X, T = X[:num_points], T[:num_cameras]  # the padded points and cameras (zero, unobserved) are dropped
        return _packaged(problem, program, solution, (X, T, y_rows), (residual, costs, active_rows), slack_lower, begin)

    def _solve_cones(self, problem, program, active, weights, slack_lower, begin) -> ProgramSolution:
        """The SOCP path (:mod:`.rcs_cones`): every program on the compiled iteration, the inactive measurements
        frozen (no host interior point takes cones)."""
        if self.mesh is not None:
            raise ValueError("the rcs backend does not shard second-order cones (norm 'l2') yet; use mesh=None")
        structure = problem_layout(problem, self.buckets)
        size = structure[0].point.shape[0]
        coef, costs = padded_rows(problem, size, rcs_socp.program_rows)
        m, r = problem.num_measurements, coef.shape[1]
        live = np.zeros(size, bool)
        live[:m] = active & (weights > WEIGHT_FLOOR * weights[active].max(initial=0.0) if program == "l1" else True)
        _, num_points, num_cameras = problem_sizes(problem)
        if not live.any():  # every weight is 0: any x is optimal, with value 0
            solution = StandardFormSolution(None, None, RESULTS.optimal, 0, 0.0, 0.0, 0.0)
            X, T, y = np.zeros((structure[1], 3)), np.zeros((structure[2], 3)), np.zeros((m, r))
        else:
            prog, sizes = rcs_socp.standard_form(structure, program, coef, costs, weights, live, slack_lower)
            sizes = sizes._replace(camera_solver=camera_solver_for(self.camera_solver, num_cameras))
            solution = solve_program(prog, sizes, method=rcs_cones.METHOD, **self._limits())
            X, T, _ = (np.asarray(part).T for part in jax.device_get(solution.multipliers))
            y = np.where(live[:m, None], np.asarray(jax.device_get(solution.y.obs)).T[:m], 0.0)
        residual = np.asarray(_row_residuals(coef, structure[0], jnp.asarray(X.T), jnp.asarray(T.T), costs)).T[:m]
        return rcs_socp.packaged(problem, program, solution, (X[:num_points], T[:num_cameras], y),
                                  (residual, weights, active), slack_lower, begin)  # fmt: skip

    def _limits(self) -> dict:
        return dict(
            tol=self.tol,
            acceptable_tol=self.acceptable_tol,
            max_iterations=self.max_iterations,
            regularisation=self.regularisation,
        )

    def _solve(self, prog, sizes, program, costs, live, num_cameras):
        """The interior-point solve of ``prog`` (sharded by the caller when there is a mesh) on the device(s):
        ``(solution, X, T, row duals (m, r))`` on the host (``X``, ``T`` with the padded points and cameras, the
        duals of the ``m`` rows of ``costs``, ``live`` only); ``num_cameras``: the problem's own cameras, by which
        ``"auto"`` chooses the camera solver (padded or not, the same one)."""
        sizes = sizes._replace(camera_solver=camera_solver_for(self.camera_solver, num_cameras))
        solution = solve_program(prog, sizes, **self._limits())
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


def padded_rows(problem: Problem, size: int, rows=None) -> tuple[jax.Array, jax.Array]:
    """:func:`program_rows` (or ``rows``, e.g. :func:`.rcs_socp.program_rows`) with the observation axis padded
    with zeros to ``size`` (the rows of padded observations: zero coefficients and right-hand sides, frozen by the
    caller)."""
    coef, rhs = (program_rows if rows is None else rows)(problem)
    extra = size - coef.shape[-1]
    if extra == 0:
        return coef, rhs
    pad = lambda leaf: jnp.pad(leaf, [(0, 0)] * (leaf.ndim - 1) + [(0, extra)])  # noqa: E731
    return pad(coef), pad(rhs)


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
