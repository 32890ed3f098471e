"""The status of a traced outlier-removal run: one enumeration whose messages say what happened and what to do."""

from __future__ import annotations

import equinox as eqx


class RESULTS(eqx.Enumeration):
    """Outcome of :func:`~dualoutlier_jax.algorithms.l1.l1` or :func:`~dualoutlier_jax.algorithms.iterated_dual.
    iterated_dual` for one problem (an array of them under ``vmap``).

    The checks behind ``certified`` are those a trace can make: every program was finished exactly, each removed set
    of Algorithm 1 has nonnegative duals whose equality residual is below ``1e-9`` and whose lower bound on the
    set's own feasibility program is positive, and the kept measurements' residuals at ``x`` are at most
    ``delta (1 + rtol)``. :func:`~dualoutlier_jax.algorithms.certify.certify` repeats them on the host in float64,
    independently of the solver.
    """

    certified = (
        "Every program was finished exactly, every removed set passed the Farkas check and the kept measurements' "
        "residuals at x are <= delta (1 + rtol)."
    )
    approximate = (
        "No exact finish applies to this problem (block-sparse, or an SOCP with depth rows): x and the removal come "
        "from PDHG at its tolerance. Use dualoutlier_jax.remove_outliers(problem, backend='ipm') (LPs) for an exact, "
        "certified answer."
    )
    finish_failed = (
        "The compiled exact finish gave up on a program and PDHG's point was used. dualoutlier_jax.remove_outliers "
        "re-solves such problems with the host finish; or raise PDHG(max_iterations=...)."
    )
    certificate_failed = (
        "A removed set's duals failed the Farkas check inside the trace (equality residual or a lower bound that is "
        "not positive), so the removal is not proved; dualoutlier_jax.remove_outliers re-solves the problem on the "
        "host."
    )
    program_limit = (
        "max_programs programs were solved before the remaining measurements became consistent; raise max_programs."
    )
    inliers_not_certified = (
        "The kept measurements' residuals at x exceed delta (1 + rtol) (e.g. a denominator at 0 on the boundary of "
        "the consistent set); dualoutlier_jax.remove_outliers re-solves the problem on the host."
    )
    invalid_input = (
        "The problem holds a non-finite coefficient or a threshold delta <= 0 (checked inside the trace); build it "
        "with the library's builders, which validate concrete inputs and name the bad field."
    )


#: The statuses after which :func:`~dualoutlier_jax.algorithms.entry.remove_outliers` re-solves on the host.
HOST_RETRY = ("finish_failed", "certificate_failed", "inliers_not_certified")


def status_names(status) -> list[str]:
    """The member names of a (possibly batched) :class:`RESULTS` value, flattened, on the host."""
    import numpy as np

    values = np.asarray(status._value).reshape(-1)
    names = list(RESULTS._name_to_item)
    return [names[int(v)] for v in values]
