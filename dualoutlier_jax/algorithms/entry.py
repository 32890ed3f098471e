"""The host entry point: run an algorithm, certify every result on the host, and re-solve what the trace could not.

:func:`remove_outliers` is what the command line and the pipelines call. With the JAX solver on problems a compiled
finish applies to, it runs the traced algorithm (:func:`~dualoutlier_jax.algorithms.l1.l1`,
:func:`~dualoutlier_jax.algorithms.iterated_dual.iterated_dual`) over the whole batch in one compiled call, re-checks
each result with :func:`~dualoutlier_jax.algorithms.certify.certify`, and solves again with the host loop
(:mod:`~dualoutlier_jax.algorithms.host_l1`, :mod:`~dualoutlier_jax.algorithms.host_iterated_dual` over
:class:`~dualoutlier_jax.solvers.backend.PDHGBackend`, whose host finishes handle what the compiled ones give up on)
every problem whose trace did not finish, prove or pass its checks. Other backends (``"exact"``, ``"ipm"``, or a
backend object) and block-sparse problems go to the host loop directly.
"""

from __future__ import annotations

import time

import jax
import numpy as np

from ..problems.fractional import Problem, unstack_problems
from ..solvers.backend import PDHGBackend
from ..solvers.precision import require_float64
from ..solvers.settings import PDHG
from ..solvers.traced import finish_kind
from ..status import RESULTS, to_json
from .certify import Certification, certify
from .groups import checked_groups
from .host_iterated_dual import iterated_dual_host
from .host_l1 import l1_host
from .iterated_dual import iterated_dual
from .l1 import l1
from .removal import Removal
from .result import OutlierRemovalResult

METHODS = ("l1", "iterated-dual")
#: The traced run's statuses after which :func:`remove_outliers` re-solves on the host: the trace could not finish or
#: prove the answer, or it refused the input.
HOST_RETRY = (RESULTS.finish_failed, RESULTS.certificate_failed, RESULTS.inliers_not_certified, RESULTS.invalid_input)
OPTIONS = {
    "l1": ("weights", "slack_tol", "rtol"),
    "iterated-dual": ("max_programs", "dual_tol", "feasible_tol", "rtol", "groups"),
}


def _traced(problem: Problem, backend) -> bool:
    return isinstance(backend, str) and backend == "pdhg" and finish_kind(problem) is not None


def _checked_options(method: str, options: dict) -> dict:
    unknown = sorted(set(options) - set(OPTIONS[method]))
    if unknown:
        raise ValueError(f"options {unknown} do not apply to method {method!r} (it takes {list(OPTIONS[method])})")
    return options


def _host(problem: Problem, method: str, backend, options: dict, progress=None) -> OutlierRemovalResult | list:
    """The host loop of ``method`` (``max_programs`` is the host's ``max_iterations``)."""
    if method == "l1":
        return l1_host(problem, backend, **options)
    host = {"max_iterations" if key == "max_programs" else key: value for key, value in options.items()}
    return iterated_dual_host(problem, backend, progress=progress, **host)


def as_result(problem: Problem, removal: Removal, check: Certification, seconds: float) -> OutlierRemovalResult:
    """The :class:`~dualoutlier_jax.algorithms.result.OutlierRemovalResult` of one traced run and its host check."""
    host = jax.device_get(removal)
    if host.status == RESULTS.iteration_limit:
        status, message = RESULTS.iteration_limit, RESULTS[RESULTS.iteration_limit]
    elif check.valid:
        status, message = RESULTS.certified, ""
    else:
        status, message = RESULTS.not_certified, check.message
    return OutlierRemovalResult(
        method=removal.method,
        norm=problem.norm,
        backend="pdhg",
        inliers=np.asarray(host.inliers, bool),
        x=np.asarray(host.x, np.float64),
        removed_per_iteration=check.removed_sets,
        n_solves=int(host.n_programs),
        max_inlier_residual=check.feasibility.max_residual,
        delta=check.feasibility.delta,
        status=status,
        certificates=check.certificates,
        feasibility=check.feasibility,
        seconds=seconds,
        message=message,
        solver_iterations=[int(host.iterations)],
    )


def remove_outliers(
    problem: Problem, method: str = "l1", backend="pdhg", *, solver: PDHG | None = None, progress=None, **options
):
    """Algorithm 2 (``method="l1"``) or 1 (``"iterated-dual"``) on ``problem``, every result certified on the host.

    Args:
        problem: a single problem or a batch (one leading axis), built with 64-bit floats enabled.
        method: ``"l1"`` or ``"iterated-dual"``.
        backend: ``"pdhg"`` (default: the traced algorithms where a compiled finish applies, the host loop over
            :class:`~dualoutlier_jax.solvers.backend.PDHGBackend` elsewhere and for what the trace leaves), ``"ipm"``
            (LPs), ``"exact"`` (needs the test extra) or a backend object.
        solver: the :class:`~dualoutlier_jax.solvers.settings.PDHG` settings of the traced path.
        progress: optional ``progress(programs, n_removed)``, called by Algorithm 1 after each program on the host
            path and once per problem on the traced one.
        **options: passed to the algorithm: ``weights``, ``slack_tol`` (Algorithm 2), ``max_programs``,
            ``dual_tol``, ``feasible_tol``, ``groups`` (Algorithm 1; ``groups > 1`` runs the host loop's grouped
            schedule, :mod:`~dualoutlier_jax.algorithms.groups`), ``rtol`` (both).

    Returns:
        An :class:`~dualoutlier_jax.algorithms.result.OutlierRemovalResult` (a list of them for a batch), with the
        status of the host's check.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    options = _checked_options(method, options)
    if "groups" in options and checked_groups(options["groups"]) == 1:
        del options["groups"]  # the paper's Algorithm 1, on whichever path applies
    require_float64(problem, "dualoutlier_jax.remove_outliers")
    if not _traced(problem, backend) or "groups" in options:  # the traced Algorithm 1 has no groups
        return _host(problem, method, backend, options, progress)
    solver = PDHG() if solver is None else solver
    start = time.perf_counter()
    run = jax.block_until_ready((l1 if method == "l1" else iterated_dual)(problem, solver, **options))
    checks = certify(problem, run, rtol=options.get("rtol", 1e-6))
    if progress is not None and method == "iterated-dual":
        for programs, removed in zip(np.atleast_1d(run.n_programs), np.atleast_1d(run.n_removed), strict=True):
            progress(int(programs), int(removed))
    seconds = (time.perf_counter() - start) / (problem.batch_shape[0] if problem.batch_shape else 1)
    if not problem.batch_shape:
        return _result_or_host(problem, method, run, checks, seconds, options, solver)
    weights = options.get("weights")
    out = []
    for i, (member, check) in enumerate(zip(unstack_problems(problem), checks, strict=True)):
        member_run = jax.tree_util.tree_map(lambda leaf, i=i: leaf[i], run)
        member_options = options if weights is None else dict(options, weights=np.asarray(weights)[i])
        out.append(_result_or_host(jax.device_put(member), method, member_run, check, seconds, member_options, solver))
    return out


def _result_or_host(problem, method, run: Removal, check: Certification, seconds, options, solver: PDHG):
    """The traced result, or the host loop's where the trace could not finish or prove it."""
    status = jax.device_get(run.status)
    retry = any(bool(status == member) for member in HOST_RETRY)
    if retry or not (check.valid or status == RESULTS.iteration_limit):
        start = time.perf_counter()
        result = _host(problem, method, PDHGBackend.from_settings(solver), options)
        note = f"re-solved on the host after the traced run ended with '{to_json(status)}'"
        result.seconds = seconds + time.perf_counter() - start
        result.message = f"{result.message}; {note}" if result.message else note
        return result
    return as_result(problem, run, check, seconds)
