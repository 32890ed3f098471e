"""Resolve a backend name or object to something with ``solve(problem, program, active=, weights=,
warm_start=) -> ProgramSolution`` and, optionally, ``solves(problem) -> bool`` (the problems it takes; a backend
without it takes every problem). The algorithms only call these; they never touch a solver's internals."""

from __future__ import annotations

from typing import Protocol

from ..problems.fractional import Problem
from ..solvers.results import ProgramSolution

BACKENDS = ("exact", "pdhg", "ipm", "rcs")


class Backend(Protocol):
    name: str

    def solve(self, problem: Problem, program: str, *, active=None, weights=None, warm_start=None) -> ProgramSolution:
        """Solve ``"feasibility"`` or ``"l1"`` on one problem restricted to ``mask & active``."""


def solves(backend, problem: Problem) -> bool:
    """Whether ``backend`` (a name or an object) takes ``problem``: its ``solves(problem)`` where it defines one
    (``rcs``: single known-rotation LPs), True otherwise."""
    check = getattr(resolve_backend(backend), "solves", None)
    return bool(check(problem)) if callable(check) else True


def resolve_backend(backend) -> Backend:
    """``"exact"`` (cvxpy: HiGHS / Clarabel, needs the test extra), ``"pdhg"`` (JAX), ``"ipm"`` (sparse
    interior point, LPs only), ``"rcs"`` (JAX interior point on the reduced camera system, known-rotation LPs
    and SOCPs only), or a backend object."""
    if not isinstance(backend, str):
        if not hasattr(backend, "solve"):
            raise TypeError(f"backend must be a name in {BACKENDS} or an object with a solve method, got {backend!r}")
        return backend
    if backend == "exact":
        from ..reference.exact import ExactBackend

        return ExactBackend()
    if backend == "pdhg":
        from ..solvers.backend import PDHGBackend

        return PDHGBackend()
    if backend == "ipm":
        from ..solvers.ipm import IPMBackend

        return IPMBackend()
    if backend == "rcs":
        from ..solvers.rcs import RCSBackend

        return RCSBackend()
    raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
