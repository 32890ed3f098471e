"""The host PDHG backend: the PDHG core, then the exact finish on the host (the verifier and fallback path).

:class:`PDHGBackend` solves one program at a time (or a batch's PDHG cores in one call) for the host loops of
:mod:`dualoutlier_jax.algorithms` (``l1_host``, ``iterated_dual_host``, ``iterated_linf``) and the fallback of
:func:`~dualoutlier_jax.algorithms.entry.remove_outliers`. A program runs PDHG (:func:`~dualoutlier_jax.solvers.
pdhg.pdhg_core`) to a screening tolerance and finishes it on the host (:mod:`~dualoutlier_jax.solvers.finish.host`):
LPs (any problem with ``n <= finish_max_n``) to a vertex, SOCPs without depth rows to a verified KKT point. If the
finish fails, PDHG continues to ``tol`` and the finish is tried again; if that fails too the PDHG solution is
returned with its own status and a message saying so. The traced path with the compiled finishes is
:mod:`dualoutlier_jax.solvers.traced`.

Precision: ``dtype=None`` (default) iterates in the problem's dtype (float64). ``dtype=jnp.float32`` casts the
problem for the PDHG iterations only and clamps every tolerance to ``FLOAT32_TOL_FLOOR`` (1e-5 relative gap and dual
residual: a gap measured in float32 over sums of thousands of rows is itself only good to about 1e-6). The exact
finish, the slacks and every certificate are computed in float64 on the original problem, so a float32 solve that is
finished is exact; an unfinished one is as accurate as the floor. A float32 core that stops on a non-finite iterate
is rerun once in float64, and the message says so. The caller's arrays are never modified.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from ..problems.fractional import Problem, unstack_problems, with_dtype
from ..status import RESULTS
from .batching import resolved_mode
from .finish.host import StartPoint, finish_lp, finish_socp, pdhg_solution
from .operators import rows_per_measurement
from .pdhg import batched_core, pdhg_core, to_host
from .results import PROGRAMS, ProgramSolution
from .settings import PATH_DEFAULTS, PDHG, check_fields

FLOAT32_TOL_FLOOR = 1e-5
_DTYPES = (None, jnp.dtype(jnp.float32), jnp.dtype(jnp.float64))


def _iteration_dtype(dtype):
    """``dtype`` (``None``, float32 or float64 in any spelling) as a numpy dtype or ``None``; ValueError otherwise."""
    try:
        resolved = None if dtype is None else jnp.dtype(dtype)
    except TypeError as error:
        raise ValueError(f"dtype must be None, float32 or float64, got {dtype!r}") from error
    if resolved not in _DTYPES:
        raise ValueError(f"dtype must be None, float32 or float64, got {dtype!r}")
    return resolved


def checked_vector(value, name: str, m: int, kind) -> np.ndarray:
    """``value`` (``None`` = all ones) as a fresh ``(m,)`` bool (``kind=bool``) or finite nonnegative float
    vector; ValueError naming ``name`` and the first offending index otherwise."""
    if value is None:
        return np.ones(m, kind)
    raw = np.asarray(value)
    if raw.shape != (m,):
        raise ValueError(f"{name} must have shape ({m},), got {raw.shape}")
    if kind is bool:
        if raw.dtype.kind not in "biu":
            raise ValueError(f"{name} must be boolean, got dtype {raw.dtype}")
        return raw.astype(bool)
    if raw.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be real numbers, got dtype {raw.dtype}")
    arr = raw.astype(np.float64)
    bad = ~np.isfinite(arr) | (arr < 0)
    if bad.any():
        index = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name}[{index}] = {float(arr[index])!r} must be finite and nonnegative")
    return arr


def _rows_of(value, name: str, B: int) -> list:
    """Split a per-problem ``(B, m)`` argument of a batch solve into ``B`` rows."""
    arr = np.asarray(value)
    if arr.ndim != 2 or arr.shape[0] != B:
        raise ValueError(f"{name} must have shape (B, m) = ({B}, m), got {arr.shape}")
    return list(arr)


HOST_SCREEN_TOL = PATH_DEFAULTS["host"]["screen_tol"]
HOST_WARM_FINISH_PIVOTS = PATH_DEFAULTS["host"]["warm_finish_pivots"]
# The PDHG settings the host backend shares with the traced solver (same meaning, same validation).
SHARED_SETTINGS = ("tol", "screen_tol", "feasibility_screen_tol", "socp_screen_tol", "max_iterations", "check_every")
SHARED_SETTINGS += ("max_pivots", "warm_finish_pivots", "batch_mode")


@dataclasses.dataclass(frozen=True)
class PDHGBackend:
    """Restarted PDHG (JAX) with the exact finish on the host; see the module docstring.

    The PDHG settings shared with the traced solver (:data:`SHARED_SETTINGS`) have its meaning, defaults and
    validation (:class:`~dualoutlier_jax.solvers.settings.PDHG`); ``screen_tol`` and ``warm_finish_pivots`` left
    at ``None`` take the host's defaults (:data:`~dualoutlier_jax.solvers.settings.PATH_DEFAULTS`), and
    :meth:`from_settings` builds a backend from such settings. The host's own:

    Attributes:
        finish: run the exact finish (``linf``; ``l2`` without depth rows).
        finish_max_n: largest ``n`` for the dense finish (larger problems return PDHG's solution).
        socp_cut_rounds: the feasibility SOCP (no depth rows) is finished from a point alone by LP outer
            approximations and Newton's method (:func:`~dualoutlier_jax.solvers.finish.socp_feasibility_by_cuts`,
            at most this many cut LPs): with a warm start from its ``x``, PDHG running only when that fails; without
            one from a PDHG screen at ``feasibility_screen_tol``, Newton from PDHG's cone duals being the fallback.
            ``0`` screens at ``socp_screen_tol`` and uses Newton only.
        dtype: floating type of the PDHG iterations: ``None`` (the problem's, float64), ``jnp.float32``
            or ``jnp.float64`` (module docstring).
    """

    tol: float = PDHG.tol
    screen_tol: float | None = None
    feasibility_screen_tol: float = PDHG.feasibility_screen_tol
    socp_screen_tol: float = PDHG.socp_screen_tol
    max_iterations: int = PDHG.max_iterations
    check_every: int = PDHG.check_every
    max_pivots: int = PDHG.max_pivots
    warm_finish_pivots: int | None = None
    batch_mode: str = PDHG.batch_mode
    finish: bool = True
    finish_max_n: int = 400
    socp_cut_rounds: int = 8
    dtype: object = None
    name: str = "pdhg"

    def __post_init__(self):
        check_fields("PDHGBackend", {name: getattr(self, name) for name in SHARED_SETTINGS})
        for name, value in PATH_DEFAULTS["host"].items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)  # frozen: the host's default, resolved once here
        _iteration_dtype(self.dtype)
        if not (isinstance(self.socp_cut_rounds, int) and self.socp_cut_rounds >= 0):
            raise ValueError(f"PDHGBackend.socp_cut_rounds must be an integer >= 0, got {self.socp_cut_rounds!r}")

    @classmethod
    def from_settings(cls, settings: PDHG, **host) -> PDHGBackend:
        """The backend with the traced solver's ``settings`` (and the host options ``host``): every shared setting
        as it is, those left at ``None`` taking the host's default."""
        return cls(**{name: getattr(settings, name) for name in SHARED_SETTINGS}, **host)

    @property
    def iteration_dtype(self):
        """The numpy dtype of the PDHG iterations, or ``None`` for the problem's own."""
        return _iteration_dtype(self.dtype)

    @property
    def low_precision(self) -> bool:
        """True when the iterations run in float32."""
        return self.iteration_dtype == jnp.dtype(jnp.float32)

    def _tol(self, tol: float) -> float:
        """``tol`` clamped to what the iteration dtype can reach."""
        return max(float(tol), FLOAT32_TOL_FLOOR) if self.low_precision else float(tol)

    def _core_problem(self, problem: Problem) -> Problem:
        """The problem the PDHG iterations see: cast to ``dtype`` when one is set."""
        return problem if self.iteration_dtype is None else with_dtype(problem, self.iteration_dtype)

    def _core(self, problem: Problem, core_problem: Problem, inputs, tol, max_iterations, program):
        """:func:`pdhg_core` in the iteration dtype, fetched to the host in float64; a float32 run that
        stops on a non-finite iterate is rerun in float64. Returns ``(output, note)``."""
        active, weights, x0, y0 = inputs
        dtype = core_problem.A.dtype

        def run(p, dt):
            return to_host(
                pdhg_core(  # numpy arguments: jit's own transfer is cheaper than jnp.asarray's
                    p,
                    np.asarray(active),
                    np.asarray(weights, dt),
                    np.asarray(x0, dt),
                    np.asarray(y0, dt),
                    tol,
                    max_iterations,
                    program=program,
                    check_every=self.check_every,
                )
            )

        out = run(core_problem, dtype)
        if bool(out.status == RESULTS.numerical_error) and dtype != jnp.float64:
            out = run(with_dtype(problem, jnp.float64), jnp.float64)
            return out, "float32 iterate became non-finite; rerun in float64"
        return out, ""

    def _inputs(self, problem: Problem, active, weights, warm_start):
        """``(active, weights, x0, y0)`` of one problem, checked; ``warm_start`` gives ``x0`` and ``y0``."""
        m, r = problem.num_measurements, rows_per_measurement(problem)
        active = checked_vector(active, "active", m, bool)
        weights = checked_vector(weights, "weights", m, float)
        x0, y0 = np.zeros(problem.n), np.zeros((m, r))
        if warm_start is not None:
            wx, wy = np.asarray(warm_start.x, float), np.asarray(warm_start.row_dual, float)
            if wx.shape == (problem.n,) and np.all(np.isfinite(wx)):
                x0 = wx
            if wy.shape == (m, r) and np.all(np.isfinite(wy)):
                y0 = wy
        return active, weights, x0, y0

    def solve(self, problem: Problem, program: str, *, active=None, weights=None, warm_start=None) -> ProgramSolution:
        """Solve ``program`` (``"feasibility"`` or ``"l1"``) over ``mask & active`` of one problem.

        ``weights (m,)`` weight each measurement's slacks in ``"l1"``; ``warm_start`` (a
        :class:`ProgramSolution`) provides the starting ``x`` and row duals.
        """
        if program not in PROGRAMS:
            raise ValueError(f"program must be one of {PROGRAMS}, got {program!r}")
        if problem.batch_shape:
            raise ValueError("solve takes a single problem; use solve_batch for a batch")
        start = time.perf_counter()
        inputs = self._inputs(problem, active, weights, warm_start)
        ok = inputs[0] & np.asarray(problem.mask, bool)
        if not ok.any():
            raise ValueError("no active measurements: the program is empty")
        if self._finishes(problem) and warm_start is not None:
            sol = self._warm_finish(problem, program, ok, inputs, warm_start)
            if sol is not None:
                text = f"{sol.message} from the warm start (no PDHG iterations)"
                return sol._replace(seconds=time.perf_counter() - start, message=text)
        return self._solve_cold(problem, program, ok, inputs, start)

    def _warm_finish(self, problem: Problem, program: str, ok, inputs, warm_start):
        """The finish from the warm start's ``x`` alone, or ``None``: LPs with pivots capped at
        ``warm_finish_pivots * (n + 1)``, feasibility SOCPs by cut LPs."""
        _, weights, x0, _ = inputs
        if not np.array_equal(x0, np.asarray(warm_start.x, float)):
            return None
        start_point = StartPoint(x=x0, y=None)
        if problem.norm == "linf" and self.warm_finish_pivots > 0:
            cap = self.warm_finish_pivots * (problem.n + 1)
            return finish_lp(problem, program, ok, weights, start_point, cap)[0]
        if problem.norm == "l2" and program == "feasibility" and self.socp_cut_rounds > 0:
            cut = finish_socp(problem, program, ok, weights, start_point, self.socp_cut_rounds, self.max_pivots, True)
            return cut[0]
        return None

    def _solve_cold(self, problem: Problem, program: str, ok, inputs, start: float) -> ProgramSolution:
        """PDHG to the screen, the finish; PDHG on to ``tol`` and the finish again where it fails."""
        finishing = self._finishes(problem)
        core_problem = self._core_problem(problem)
        first_tol = self._tol(self._screen(problem, program) if finishing else self.tol)
        out, note = self._core(problem, core_problem, inputs, first_tol, self.max_iterations, program)
        iterations = int(out.iterations)
        if not finishing:
            return pdhg_solution(problem, ok, out, iterations, time.perf_counter() - start, note)
        sol, message = self._finish(problem, program, ok, inputs[1], out)
        if sol is None and bool(out.status != RESULTS.numerical_error) and iterations < self.max_iterations:
            more = (inputs[0], inputs[1], out.x, out.y)
            out, note2 = self._core(
                problem, core_problem, more, self._tol(self.tol), self.max_iterations - iterations, program
            )
            note = note or note2
            iterations += int(out.iterations)
            sol, message = self._finish(problem, program, ok, inputs[1], out)
        if sol is not None:
            text = f"{sol.message}; {note}" if note else sol.message
            return sol._replace(iterations=iterations, seconds=time.perf_counter() - start, message=text)
        failed = f"exact finish failed ({message}); PDHG solution returned"
        text = f"{failed}; {note}" if note else failed
        return pdhg_solution(problem, ok, out, iterations, time.perf_counter() - start, text)

    def _screen(self, problem: Problem, program: str) -> float:
        if problem.norm != "linf":
            by_cuts = program == "feasibility" and self.socp_cut_rounds > 0
            return self.feasibility_screen_tol if by_cuts else self.socp_screen_tol
        return self.feasibility_screen_tol if program == "feasibility" else self.screen_tol

    def _finishes(self, problem: Problem) -> bool:
        """Whether the exact finish applies: LPs, and SOCPs without linear (depth) rows."""
        if not self.finish or problem.n > self.finish_max_n:
            return False
        return problem.norm == "linf" or not problem.has_depth

    def _finish(self, problem: Problem, program: str, ok, weights, out):
        """The host finish of a PDHG point: ``(solution, "")`` or ``(None, why)``."""
        if problem.norm == "l2":
            return finish_socp(problem, program, ok, weights, out, self.socp_cut_rounds, self.max_pivots)
        return finish_lp(problem, program, ok, weights, out, self.max_pivots)

    def solve_batch(self, problem_batch: Problem, program: str, active=None, weights=None) -> list[ProgramSolution]:
        """Solve ``program`` for every problem of a batch (one leading axis): the PDHG cores over the batch in one
        call (``lax.map`` or ``vmap``, ``batch_mode``), then the finish per problem on the host; a problem whose
        finish fails is solved again alone by :meth:`solve`."""
        if program not in PROGRAMS:
            raise ValueError(f"program must be one of {PROGRAMS}, got {program!r}")
        if len(problem_batch.batch_shape) != 1:
            raise ValueError(f"expected one batch axis, got {problem_batch.batch_shape}")
        start = time.perf_counter()
        problems = unstack_problems(problem_batch)
        B = len(problems)
        actives = [None] * B if active is None else _rows_of(active, "active", B)
        weights_list = [None] * B if weights is None else _rows_of(weights, "weights", B)
        inputs = [self._inputs(p, a, w, None) for p, a, w in zip(problems, actives, weights_list, strict=True)]
        dtype = self.iteration_dtype or np.dtype(problem_batch.A.dtype)
        act, wts, x0, y0 = (np.stack(column) for column in zip(*inputs, strict=True))
        finishing = self._finishes(problem_batch)
        tol = self._tol(self._screen(problem_batch, program) if finishing else self.tol)
        outs = to_host(
            batched_core(
                self._core_problem(problem_batch),
                act,
                wts.astype(dtype),
                x0.astype(dtype),
                y0.astype(dtype),
                tol,
                self.max_iterations,
                program=program,
                check_every=self.check_every,
                mode=resolved_mode(self.batch_mode),
            )
        )
        seconds = (time.perf_counter() - start) / B
        return [self._finish_member(p, program, i, inputs[i], outs, seconds) for i, p in enumerate(problems)]

    def _finish_member(self, problem: Problem, program: str, i: int, inputs, outs, seconds: float):
        """Member ``i`` of a batched core's outputs, finished on the host (or solved again alone)."""
        out = jax.tree_util.tree_map(lambda leaf: leaf[i], outs)
        ok = inputs[0] & np.asarray(problem.mask, bool)
        if bool(out.status == RESULTS.numerical_error) and self.low_precision:
            return self.solve(problem, program, active=inputs[0], weights=inputs[1])
        if not self._finishes(problem):
            return pdhg_solution(problem, ok, out, int(out.iterations), seconds, "")
        start = time.perf_counter()
        sol, _ = self._finish(problem, program, ok, inputs[1], out)
        if sol is None:
            return self.solve(problem, program, active=inputs[0], weights=inputs[1])
        return sol._replace(iterations=int(out.iterations), seconds=seconds + time.perf_counter() - start)
