"""The accuracy study's summary: medians per (family, program, curve), the statements of where first-order
wins and where it does not, and the summary table (text or Markdown)."""

from __future__ import annotations

import math

import numpy as np

from ...io.output import fmt_spec
from ...status import RESULTS, from_json
from .records import CURVE_ORDER, FAMILIES, GAP_TOL, LOOSE_SLACK_TOL, PROGRAMS


def _median(values) -> float:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.median(values)) if values else float("nan")


def _mean(values) -> float:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


def summarise(records) -> list[dict]:
    groups: dict[tuple, list[dict]] = {}
    for rec in records:
        groups.setdefault((rec["family"], rec["program"], rec["curve"], rec["label"]), []).append(rec)
    out = []
    for (family, program, curve, label), recs in groups.items():
        ok = [r for r in recs if r["status"] != "EXCEPTION"]
        jac = [r["jaccard"] for r in ok]
        gaps = [r["rel_gap"] for r in ok]
        row = dict(
            family=family,
            program=program,
            curve=curve,
            label=label,
            kind=recs[0]["kind"],
            reference=recs[0]["reference"],
            tol=recs[0]["tol"],
            max_iterations=recs[0]["max_iterations"],
            finish=recs[0]["finish"],
            problems=len(recs),
            failures=len(recs) - len(ok),
            seconds_median=_median([r["seconds"] for r in ok]),
            agrees_fraction=_mean([r["agrees"] for r in ok]) if ok else float("nan"),
            below_reference_fraction=_mean([r["objective_diff"] < 0.0 for r in ok]) if ok else float("nan"),
            objective_diff_median=_median([r["objective_diff"] for r in ok]),
            seconds_mean=_mean([r["seconds"] for r in ok]),
            iterations_median=_median([r["iterations"] for r in ok]),
            optimal_fraction=_mean([bool(from_json(r["status"]) == RESULTS.optimal) for r in ok])
            if ok
            else float("nan"),
            jaccard_mean=_mean(jac),
            jaccard_min=float(min(jac)) if jac else float("nan"),
            jaccard_one_fraction=_mean([j == 1.0 for j in jac]) if jac else float("nan"),
            rel_gap_median=_median(gaps),
            rel_gap_max=float(max(gaps)) if gaps else float("nan"),
            primal_residual_max=float(max((r["primal_residual"] for r in ok), default=float("nan"))),
            dual_residual_median=_median([r["dual_residual"] for r in ok]),
            self_gap_median=_median([r["self_gap"] for r in ok]),
        )
        if program == "l1":
            row["n_removed_mean"] = _mean([r["n_removed"] for r in ok])
            row["ref_n_removed_mean"] = _mean([r["ref_n_removed"] for r in ok])
            row["kept_certified_fraction"] = _mean([r.get("kept_certified", False) for r in ok]) if ok else math.nan
            row["jaccard_loose_mean"] = _mean([r["jaccard_loose"] for r in ok])
            row["agreement"] = row["jaccard_mean"]
            row["exact_agreement"] = (
                bool(ok) and len(ok) == len(recs) and all(r["agrees"] for r in ok) and row["rel_gap_max"] <= GAP_TOL
            )
        else:
            row["certified_fraction"] = _mean([r["certified"] for r in ok]) if ok else float("nan")
            row["support_size_mean"] = _mean([r["support_size"] for r in ok])
            row["support_le_n1_fraction"] = _mean([r["support_le_n1"] for r in ok]) if ok else float("nan")
            row["agreement"] = row["certified_fraction"]
            row["exact_agreement"] = (
                bool(ok) and len(ok) == len(recs) and row["certified_fraction"] == 1.0 and row["rel_gap_max"] <= GAP_TOL
            )
        out.append(row)
    order = {name: i for i, name in enumerate(CURVE_ORDER)}
    fam = {name: i for i, name in enumerate(FAMILIES)}
    out.sort(key=lambda r: (fam.get(r["family"], 99), PROGRAMS.index(r["program"]), order.get(r["curve"], 99)))
    return out


def _ratio_text(a: float, b: float) -> str:
    return f"{b / a:.1f}x faster" if a <= b else f"{a / b:.1f}x slower"


def statements(summary) -> list[dict]:
    """One data-driven verdict per (family, program): where first-order wins and where it does not."""
    out = []
    cells = dict.fromkeys((r["family"], r["program"]) for r in summary)
    for family, program in cells:
        rows = [r for r in summary if r["family"] == family and r["program"] == program]
        exact = [r for r in rows if r["kind"] == "exact" and math.isfinite(r["seconds_median"])]
        pdhg = [r for r in rows if r["kind"] == "pdhg" and math.isfinite(r["seconds_median"])]
        if not exact or not pdhg:
            continue
        best_exact = min(exact, key=lambda r: r["seconds_median"])
        t_exact = best_exact["seconds_median"]
        what = "removed set" if program == "l1" else "certified Alg. 1 support"
        name = f"{family} / {'Alg. 2 l1' if program == 'l1' else 'Alg. 1 feasibility'}"
        parts = [f"fastest exact: {best_exact['label']} {t_exact * 1e3:.1f} ms"]
        verdicts = {}
        for scope, cands in (("pdhg", pdhg), ("raw pdhg", [r for r in pdhg if not r["finish"]])):
            agreeing = [r for r in cands if r["exact_agreement"]]
            if agreeing:
                fast = min(agreeing, key=lambda r: r["seconds_median"])
                wins = fast["seconds_median"] < t_exact
                verdicts[scope] = wins
                ratio = _ratio_text(fast["seconds_median"], t_exact)
                parts.append(
                    f"{scope}: exact {what} and gap <= {GAP_TOL:g} on every problem with {fast['label']} "
                    f"in {fast['seconds_median'] * 1e3:.1f} ms ({ratio})"
                )
            else:
                verdicts[scope] = False
                best = max(cands, key=lambda r: (r["agrees_fraction"], r["agreement"], -r["rel_gap_median"]))
                parts.append(
                    f"{scope}: never exact on every problem in the sweep (best {best['label']}: exact on "
                    f"{best['agrees_fraction']:.0%}, agreement {best['agreement']:.3f}, median gap "
                    f"{best['rel_gap_median']:.1e}, "
                    f"{best['seconds_median'] * 1e3:.1f} ms)"
                )
        within = [r for r in pdhg if not r["finish"] and r["seconds_median"] <= t_exact]
        if within:
            best = max(within, key=lambda r: (r["agreement"], -r["rel_gap_median"]))
            parts.append(
                f"within the exact solver's time raw pdhg reaches agreement {best['agreement']:.3f} "
                f"(median gap {best['rel_gap_median']:.1e}, {best['label']})"
            )
        else:
            parts.append("no raw pdhg setting is as fast as the exact solver")
        finished = next((r for r in pdhg if r["finish"]), None)
        if program == "l1" and finished and finished["jaccard_min"] < 1 and finished["below_reference_fraction"] > 0:
            parts.append(
                f"note: finished pdhg's objective is below the reference's on "
                f"{finished['below_reference_fraction']:.0%} of problems and its strict Jaccard is "
                f"{finished['jaccard_mean']:.3f} ({finished['jaccard_loose_mean']:.3f} ignoring slacks below "
                f"{LOOSE_SLACK_TOL:g} delta): the reference's removed set carries its own rounding"
            )
        if verdicts.get("raw pdhg"):
            head = "first-order WINS (raw PDHG alone)"
        elif verdicts.get("pdhg"):
            head = "first-order WINS only with the exact finish (finished PDHG)"
        else:
            head = "first-order does NOT win"
        out.append(
            dict(
                family=family,
                program=program,
                verdict=head,
                wins=bool(verdicts.get("pdhg")),
                raw_wins=bool(verdicts.get("raw pdhg")),
                text=f"{name}: {head}; " + "; ".join(parts) + ".",
            )
        )
    return out


def overall(statements) -> str:
    if not statements:
        return "No comparison was possible (no successful solves)."
    wins = [s for s in statements if s["wins"]]
    raw = [s for s in statements if s["raw_wins"]]
    cell = lambda s: f"{s['family']}/{s['program']}"
    text = (
        f"PDHG reaches the exact answer faster than the fastest exact solver in {len(wins)} of "
        f"{len(statements)} (family, program) cells"
    )
    text += f" ({', '.join(cell(s) for s in wins)})" if wins else ""
    text += f"; without its exact finish in {len(raw)}"
    text += f" ({', '.join(cell(s) for s in raw)})" if raw else ""
    losses = [s for s in statements if not s["wins"]]
    text += f". It does not win in {', '.join(cell(s) for s in losses)}." if losses else "."
    return text


_TABLE_COLUMNS = (
    ("setting", lambda r: r["label"]),
    ("ms", lambda r: fmt_spec(r["seconds_median"] * 1e3, ".1f")),
    ("iters", lambda r: fmt_spec(r["iterations_median"], ".0f") if r["kind"] == "pdhg" else "-"),
    ("agree", lambda r: fmt_spec(r["agreement"], ".3f")),
    ("J min", lambda r: fmt_spec(r["jaccard_min"], ".3f")),
    ("J loose", lambda r: fmt_spec(r.get("jaccard_loose_mean"), ".3f")),
    ("agrees", lambda r: fmt_spec(r["agrees_fraction"], ".2f")),
    ("obj<ref", lambda r: fmt_spec(r["below_reference_fraction"], ".2f")),
    ("gap med", lambda r: fmt_spec(r["rel_gap_median"], ".1e")),
    ("gap max", lambda r: fmt_spec(r["rel_gap_max"], ".1e")),
    ("p.res", lambda r: fmt_spec(r["primal_residual_max"], ".0e")),
    ("d.res med", lambda r: fmt_spec(r["dual_residual_median"], ".0e")),
    ("own gap", lambda r: fmt_spec(r["self_gap_median"], ".0e")),
    (
        "extra",
        lambda r: (
            f"removed {fmt_spec(r['n_removed_mean'], '.1f')}/{fmt_spec(r['ref_n_removed_mean'], '.1f')}"
            if r["program"] == "l1"
            else f"support {fmt_spec(r['support_size_mean'], '.1f')}, "
            f"<=n+1 {fmt_spec(r['support_le_n1_fraction'], '.2f')}"
        ),
    ),
)


def table_lines(summary, markdown: bool) -> list[str]:
    lines = []
    cells = dict.fromkeys((r["family"], r["program"]) for r in summary)
    for family, program in cells:
        rows = [r for r in summary if r["family"] == family and r["program"] == program]
        agree = "mean Jaccard of the removed set" if program == "l1" else "fraction of Alg. 1 supports certified"
        title = f"{family}, {program} ({rows[0]['problems']} problem(s); agree = {agree})"
        table = [[name for name, _ in _TABLE_COLUMNS]]
        table += [
            [fn(r) + (" *" if c == 0 and r["reference"] else "") for c, (_, fn) in enumerate(_TABLE_COLUMNS)]
            for r in rows
        ]
        if markdown:
            lines += [
                f"### {title}",
                "",
                "| " + " | ".join(table[0]) + " |",
                "|" + "|".join("---" for _ in table[0]) + "|",
            ]
            lines += ["| " + " | ".join(row) + " |" for row in table[1:]]
        else:
            widths = [max(len(row[i]) for row in table) for i in range(len(table[0]))]
            lines += [title]
            lines += [
                "  "
                + "  ".join(
                    cell.ljust(w) if i == 0 or i == len(row) - 1 else cell.rjust(w)
                    for i, (cell, w) in enumerate(zip(row, widths))
                ).rstrip()
                for row in table
            ]
        lines.append("")
    return lines


def config_text(payload) -> str:
    c = payload["config"]
    return (
        f"Families {', '.join(c['families'])}; programs {', '.join(c['programs'])}; {c['reps']} problem(s) per "
        f"synthetic family from seed {c['seed']}; delta {c['delta']:g} px; homographies {c['points']} points + 10% "
        f"outliers; triangulations {c['cameras']} cameras. Raw PDHG (finish=False): tolerances "
        f"{', '.join(f'{t:g}' for t in c['tols'])} at {max(c['budgets'])} iterations, and budgets "
        f"{', '.join(str(b) for b in c['budgets'])} at tol 0. Times: median over problems of the wall time of one "
        f"solve call (minimum of up to {c['repeats']} runs, repeated only under {c['repeat_below_s']:g} s), after "
        f"warm-up (JAX compilation excluded), on {payload['environment']['machine']}. Gap: "
        "|P(x) - P(x_ref)| / (1 + |P(x_ref)|)."
    )
