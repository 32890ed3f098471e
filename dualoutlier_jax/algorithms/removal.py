"""The result of a traced outlier-removal run (a pytree: a leading batch axis on every leaf under ``vmap``)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..status import RESULTS


class Removal(eqx.Module):
    """What :func:`~dualoutlier_jax.algorithms.l1.l1` (Algorithm 2) and :func:`~dualoutlier_jax.algorithms.
    iterated_dual.iterated_dual` (Algorithm 1) return for one problem.

    Attributes:
        inliers: ``(m,)`` bool, True for the kept measurements (False for removed ones and padding).
        x: ``(n,)`` a point at which every kept residual is at most ``delta (1 + rtol)`` (when ``status`` is
            ``certified``), in the problem class's internal parametrisation (e.g. the normalised homography).
        removed_at: ``(m,)`` int32, the program after which each measurement was removed (1 for the first program;
            Algorithm 2 removes everything after its one program), ``-1`` for kept measurements and padding.
        value: Algorithm 2: the optimum of the weighted L1 program; Algorithm 1: the optimum ``s*`` of the last
            program (0 when the kept set is consistent). Internal units.
        n_programs: int32, the programs solved (the deepest-point program of a boundary solution included).
        status: a :class:`~dualoutlier_jax.status.RESULTS` member (an array of them under ``vmap``): ``certified``,
            ``approximate``, ``finish_failed``, ``certificate_failed``, ``iteration_limit``, ``inliers_not_certified``
            or ``invalid_input``.
        max_inlier_residual: the largest kept residual at ``x`` in the user's units (pixels; degrees for angular
            problems), 0 when nothing is kept.
        lower_bound: ``(m,)`` Algorithm 1: the lower bound on ``min s`` over the set each removed measurement was
            removed with, proved by the duals below (``> 0`` certifies the set infeasible); NaN elsewhere.
        row_dual, cone_z, cone_w: ``(m, r)``, ``(m,)``, ``(m, k)``: Algorithm 1: the duals of the program that
            removed each measurement (zero for kept ones); Algorithm 2: the duals of its program. Layout and signs of
            :class:`~dualoutlier_jax.solvers.results.ProgramSolution`.
        slack: ``(m,)`` the measurement's slack at ``x``: its largest row or cone excess ``max(0, .)`` in internal
            units (Algorithm 2 removes where it exceeds ``slack_tol * delta``).
        regular: bool, True when the derivatives of ``x`` and ``value`` are classical (Algorithm 2 on a dense problem
            at a nondegenerate optimum; see :mod:`dualoutlier_jax.diff`); False elsewhere.
        iterations: int32, PDHG iterations over every program.
        method: ``"l1"`` or ``"iterated-dual"`` (static).
    """

    inliers: jax.Array
    x: jax.Array
    removed_at: jax.Array
    value: jax.Array
    n_programs: jax.Array
    status: RESULTS
    max_inlier_residual: jax.Array
    lower_bound: jax.Array
    row_dual: jax.Array
    cone_z: jax.Array
    cone_w: jax.Array
    slack: jax.Array
    regular: jax.Array
    iterations: jax.Array
    method: str = eqx.field(static=True)

    @property
    def n_removed(self) -> jax.Array:
        """Removed measurements (per problem under a batch axis)."""
        return jnp.sum(self.removed_at >= 0, axis=-1)

    @property
    def certified(self) -> jax.Array:
        """``status == RESULTS.certified`` (per problem)."""
        return self.status == RESULTS.certified
