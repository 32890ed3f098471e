"""Settings of the traced solver: restarted PDHG, then an exact compiled finish (an immutable module).

A :class:`PDHG` holds only static settings (Python numbers and strings), so it is a pytree without leaves: it
can be passed to a jitted or vmapped function like any other argument and two equal settings hash alike.
"""

from __future__ import annotations

import math

import equinox as eqx

from .finish.compiled_lp import MAX_ROUNDS

BATCH_MODES = ("auto", "vmap", "map")


class PDHG(eqx.Module):
    """Restarted PDHG (:func:`~dualoutlier_jax.solvers.pdhg.pdhg_core`) with the compiled exact finishes.

    One program (see :mod:`dualoutlier_jax.solvers.traced`) runs PDHG to a screening tolerance, hands its point to
    the compiled finish (an LP vertex by :mod:`~dualoutlier_jax.solvers.finish.compiled_lp`, or the KKT point of the
    active cones by :mod:`~dualoutlier_jax.solvers.finish.compiled_cones`), and where that gives up runs PDHG on to
    ``tol`` and finishes again. Problems no finish applies to (block-sparse problems, SOCPs with depth rows) get
    PDHG to ``tol`` alone.

    Attributes:
        tol: relative gap and dual-residual tolerance of PDHG's termination test where it runs to the end.
        screen_tol: PDHG's tolerance before the compiled finish of an L1 LP (the host backend's default is
            tighter: :class:`~dualoutlier_jax.solvers.backend.PDHGBackend`).
        feasibility_screen_tol: the same for the feasibility LP, whose vertex finish needs only a rough point.
        socp_screen_tol: the same for both SOCPs (Newton's method wants a closer start).
        max_iterations: PDHG iteration cap per program, over both phases.
        check_every: PDHG iterations between termination and restart checks.
        max_pivots: pivot cap of the compiled LP finish.
        warm_finish_pivots: Algorithm 1 first finishes each program from the previous program's ``x`` alone, capped
            at ``warm_finish_pivots * (n + 1)`` pivots (LPs), and runs PDHG only where that fails.
        finish_rounds: working-set rounds of the compiled LP finish before it gives up (each chooses the rows it
            pivots on again at the vertex reached).
        cone_rounds: reclassification rounds of the compiled SOCP finish.
        newton_steps: Newton steps per round of the compiled SOCP finish.
        batch_mode: how the algorithms run under ``jax.vmap`` (or on a batched problem): ``"vmap"`` (one
            vectorised loop; every member iterates until the slowest is done, which suits accelerators),
            ``"map"`` (``lax.map``, one member after another inside one compiled call; faster on a CPU), or
            ``"auto"`` (``map`` on CPU, ``vmap`` elsewhere). Both give the same results
            (:mod:`~dualoutlier_jax.solvers.batching`).
    """

    tol: float = eqx.field(static=True, default=1e-8)
    screen_tol: float = eqx.field(static=True, default=1e-2)
    feasibility_screen_tol: float = eqx.field(static=True, default=0.1)
    socp_screen_tol: float = eqx.field(static=True, default=1e-4)
    max_iterations: int = eqx.field(static=True, default=20000)
    check_every: int = eqx.field(static=True, default=64)
    max_pivots: int = eqx.field(static=True, default=1000)
    warm_finish_pivots: int = eqx.field(static=True, default=8)
    finish_rounds: int = eqx.field(static=True, default=MAX_ROUNDS)
    cone_rounds: int = eqx.field(static=True, default=60)
    newton_steps: int = eqx.field(static=True, default=30)
    batch_mode: str = eqx.field(static=True, default="auto")

    def __check_init__(self):
        for name in ("tol", "screen_tol", "feasibility_screen_tol", "socp_screen_tol"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"PDHG.{name} must be a finite number >= 0, got {value!r}")
        for name in ("max_iterations", "check_every", "max_pivots", "finish_rounds", "cone_rounds", "newton_steps"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"PDHG.{name} must be an integer >= 1, got {value!r}")
        if not (isinstance(self.warm_finish_pivots, int) and self.warm_finish_pivots >= 0):
            raise ValueError(f"PDHG.warm_finish_pivots must be an integer >= 0, got {self.warm_finish_pivots!r}")
        if self.batch_mode not in BATCH_MODES:
            raise ValueError(f"PDHG.batch_mode must be one of {BATCH_MODES}, got {self.batch_mode!r}")
