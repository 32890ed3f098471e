"""Settings of the traced solver: restarted PDHG, then an exact compiled finish (an immutable module).

A :class:`PDHG` holds only static settings (Python numbers and strings), so it is a pytree without leaves: it
can be passed to a jitted or vmapped function like any other argument and two equal settings hash alike.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx

from .finish.compiled_lp import MAX_ROUNDS

BATCH_MODES = ("auto", "vmap", "map")

#: The settings that default to ``None``, "this path's default", and their value per path (:func:`resolved`). The
#: host's simplex pivots in numpy and gains more from a closer start than the extra PDHG iterations cost, where the
#: compiled finish does not (a screen of 1e-2 measured slower on the host, 1e-3 slower in the trace).
PATH_DEFAULTS = {
    "traced": {"screen_tol": 1e-2, "warm_finish_pivots": 8},
    "host": {"screen_tol": 1e-3, "warm_finish_pivots": 4},
}
_TOLERANCES = ("tol", "screen_tol", "feasibility_screen_tol", "socp_screen_tol")
_COUNTS = ("max_iterations", "check_every", "max_pivots", "finish_rounds", "cone_rounds", "newton_steps")


def check_fields(owner: str, values: dict) -> None:
    """Validate the PDHG settings in ``values`` (the names present; ``None`` is "the path's default" for those of
    :data:`PATH_DEFAULTS`): one rule and one message per field, for :class:`PDHG` and the host backend alike."""
    for name, value in values.items():
        if value is None and name in PATH_DEFAULTS["host"]:
            continue
        if name in _TOLERANCES and not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ValueError(f"{owner}.{name} must be a finite number >= 0, got {value!r}")
        if name in _COUNTS and not (isinstance(value, int) and value >= 1):
            raise ValueError(f"{owner}.{name} must be an integer >= 1, got {value!r}")
        if name == "warm_finish_pivots" and not (isinstance(value, int) and value >= 0):
            raise ValueError(f"{owner}.{name} must be an integer >= 0, got {value!r}")
        if name == "batch_mode" and value not in BATCH_MODES:
            raise ValueError(f"{owner}.{name} must be one of {BATCH_MODES}, got {value!r}")


def resolved(settings, path: str):
    """``settings`` (a :class:`PDHG` or the host backend) with each field left at ``None`` given ``path``'s default
    (:data:`PATH_DEFAULTS`; ``path`` ``"traced"`` or ``"host"``). A value the caller set is kept, whatever it is."""
    defaults = PATH_DEFAULTS[path]
    missing = {name: value for name, value in defaults.items() if getattr(settings, name) is None}
    return dataclasses.replace(settings, **missing) if missing else settings


class PDHG(eqx.Module):
    """Restarted PDHG (:func:`~dualoutlier_jax.solvers.pdhg.pdhg_core`) with the compiled exact finishes.

    One program (see :mod:`dualoutlier_jax.solvers.traced`) runs PDHG to a screening tolerance, hands its point to
    the compiled finish (an LP vertex by :mod:`~dualoutlier_jax.solvers.finish.compiled_lp`, or the KKT point of the
    active cones by :mod:`~dualoutlier_jax.solvers.finish.compiled_cones`), and where that gives up runs PDHG on to
    ``tol`` and finishes again. Problems no finish applies to (block-sparse problems, SOCPs with depth rows) get
    PDHG to ``tol`` alone.

    Attributes:
        tol: relative gap and dual-residual tolerance of PDHG's termination test where it runs to the end.
        screen_tol: PDHG's tolerance before the compiled finish of an L1 LP; ``None`` (default): the path's
            (:data:`PATH_DEFAULTS`: 1e-2 traced, 1e-3 on the host).
        feasibility_screen_tol: the same for the feasibility LP, whose vertex finish needs only a rough point.
        socp_screen_tol: the same for both SOCPs (Newton's method wants a closer start).
        max_iterations: PDHG iteration cap per program, over both phases.
        check_every: PDHG iterations between termination and restart checks.
        max_pivots: pivot cap of the compiled LP finish.
        warm_finish_pivots: Algorithm 1 first finishes each program from the previous program's ``x`` alone, capped
            at ``warm_finish_pivots * (n + 1)`` pivots (LPs), and runs PDHG only where that fails; ``None``
            (default): the path's (:data:`PATH_DEFAULTS`: 8 traced, 4 on the host).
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
    screen_tol: float | None = eqx.field(static=True, default=None)
    feasibility_screen_tol: float = eqx.field(static=True, default=0.1)
    socp_screen_tol: float = eqx.field(static=True, default=1e-4)
    max_iterations: int = eqx.field(static=True, default=20000)
    check_every: int = eqx.field(static=True, default=64)
    max_pivots: int = eqx.field(static=True, default=1000)
    warm_finish_pivots: int | None = eqx.field(static=True, default=None)
    finish_rounds: int = eqx.field(static=True, default=MAX_ROUNDS)
    cone_rounds: int = eqx.field(static=True, default=60)
    newton_steps: int = eqx.field(static=True, default=30)
    batch_mode: str = eqx.field(static=True, default="auto")

    def __check_init__(self):
        check_fields("PDHG", {field.name: getattr(self, field.name) for field in dataclasses.fields(self)})
