"""One run of the accuracy study, from validated settings to the payload that :func:`write_outputs` writes."""

from __future__ import annotations

import time

from .outputs import environment
from .records import DUAL_TOL, GAP_TOL, REPEAT_BELOW_S, SLACK_TOL, run_family
from .summary import overall, statements, summarise


def run_study(settings, families, programs, command: str, log=lambda message: None) -> dict:
    """Solve every family's problems with every setting and summarise them.

    ``settings`` has the attributes ``reps, seed, delta, points, cameras, tols, budgets, repeats, dinosaur,
    quiet`` (an ``argparse.Namespace`` from ``dualoutlier accuracy`` or any object with them); ``families``
    and ``programs`` are validated names. Returns the payload: ``command``, ``config``, ``environment``,
    ``seconds_total``, ``statements``, ``overall``, ``summary`` and ``records`` (one per solve)."""
    started = time.perf_counter()
    records: list[dict] = []
    for family in families:
        run_family(settings, family, programs, records, log)
    summary = summarise(records)
    found = statements(summary)
    config = dict(
        families=list(families),
        programs=list(programs),
        reps=settings.reps,
        seed=settings.seed,
        delta=settings.delta,
        points=settings.points,
        cameras=settings.cameras,
        tols=list(settings.tols),
        budgets=list(settings.budgets),
        repeats=settings.repeats,
        repeat_below_s=REPEAT_BELOW_S,
        dinosaur=settings.dinosaur,
        gap_tol=GAP_TOL,
        slack_tol=SLACK_TOL,
        dual_tol=DUAL_TOL,
    )
    return dict(
        command=command,
        config=config,
        environment=environment(),
        seconds_total=time.perf_counter() - started,
        statements=found,
        overall=overall(found),
        summary=summary,
        records=[{k: v for k, v in rec.items() if not k.startswith("_")} for rec in records],
    )
