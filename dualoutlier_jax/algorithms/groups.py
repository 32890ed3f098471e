"""Algorithm 1's grouped schedule: several certified removals for the work of one program.

A set of measurements that is infeasible on its own is infeasible inside every larger set, and its certificate
(:func:`~dualoutlier_jax.solvers.certificates.certify_infeasible`) uses its own rows only. So Algorithm 1 may run on
a partition of the active measurements into ``K`` groups: each program is the feasibility program of one group
alone, and its dual support, certified as usual, is removed. A round over the groups removes up to ``K`` sets, and
where a program's cost grows with its rows (the host ``ipm``, whose programs hold the active rows only) it costs a
small multiple of one program over every measurement. When every group's program is feasible, the groups are merged
(``K -> K // 2``, labels taken modulo the new ``K``) and the loop goes on; at ``K = 1`` it is Algorithm 1 itself, so
the final set is certified by a program over all of it, as without groups. ``K`` is capped at the number of points
(measurements), beyond which groups would be empty.

Known-rotation problems are split by point (a track's observations stay in one group, so each group's program holds
whole tracks and every camera); other problems by measurement. The split is a random permutation (seed 0) dealt out
in turn, so group sizes differ by at most one point or measurement.

Measured (``experiments/results/precise_removal/README.md``): groups make Algorithm 1 faster and remove more good
measurements (likely because a group's program constrains the shared unknowns, the cameras, with fewer tracks).
"""

from __future__ import annotations

import numpy as np

from ..problems.fractional import Problem


def group_labels(problem: Problem, groups: int, seed: int = 0) -> np.ndarray:
    """``(m,)`` int labels in ``[0, groups)``: by point for known-rotation problems, by measurement otherwise."""
    owner = _owner(problem)
    deal = np.empty(_owners(problem), np.int64)
    deal[np.random.default_rng(seed).permutation(deal.size)] = np.arange(deal.size) % groups
    return deal[owner]


def _owner(problem: Problem) -> np.ndarray:
    """``(m,)``: the point of each observation (known rotation), else the measurement itself."""
    if problem.kind == "known_rotation":
        return np.asarray(problem.cols)[:, 0] // 3
    return np.arange(problem.num_measurements)


def _owners(problem: Problem) -> int:
    return int(_owner(problem).max()) + 1


def checked_groups(groups) -> int:
    """``groups`` as an int ``>= 1``; ValueError naming the field otherwise."""
    if isinstance(groups, bool) or not isinstance(groups, (int, np.integer)) or groups < 1:
        raise ValueError(f"groups must be an integer >= 1, got {groups!r}")
    return int(groups)


class GroupSchedule:
    """Which measurements the next program of a grouped run covers (module docstring); host state of one run.

    ``subset(active)`` is the next group's active measurements (all of ``active`` once ``K = 1``) and ``current`` its
    ``(K, group)``; ``feasible()`` records that the group's program was feasible and moves on; ``phases`` counts the
    programs and their seconds (``solved(seconds)``) and the removed measurements (``removed(count)``) of each ``K``.
    ``extra_programs = 2 (K - 1)`` bounds the feasible programs the schedule adds to Algorithm 1's.
    """

    def __init__(self, problem: Problem, groups: int):
        self.groups = min(checked_groups(groups), _owners(problem))
        self.labels = group_labels(problem, self.groups) if self.groups > 1 else None
        self.pending = list(range(self.groups))
        self.phases = [self._phase()]
        self.extra_programs = 2 * (self.groups - 1)
        self.current = (self.groups, 0)

    @property
    def whole(self) -> bool:
        """True once the programs cover every active measurement (``K = 1``)."""
        return self.groups == 1

    def subset(self, active: np.ndarray) -> np.ndarray:
        """The active measurements of the next group with any (merging the groups when every one is done)."""
        while not self.whole:
            if not self.pending:
                self.groups //= 2
                self.pending = list(range(self.groups))
                self.phases.append(self._phase())
                continue
            subset = active & (self.labels % self.groups == self.pending[0])
            if subset.any():
                self.current = (self.groups, self.pending[0])
                return subset
            self.pending.pop(0)
        self.current = (1, 0)
        return active

    def _phase(self) -> dict:
        return {"groups": self.groups, "programs": 0, "removed": 0, "seconds": 0.0}

    def solved(self, seconds: float) -> None:
        """Count one program of the current phase, and its wall time (s)."""
        self.phases[-1]["programs"] += 1
        self.phases[-1]["seconds"] += float(seconds)

    def removed(self, count: int) -> None:
        """Count ``count`` measurements removed in the current phase."""
        self.phases[-1]["removed"] += int(count)

    def feasible(self) -> None:
        """The current group's program was feasible: go on to the next group."""
        if not self.whole:
            self.pending.pop(0)
