"""The accuracy study's figures: agreement and objective gap against wall time (matplotlib, when installed)."""

from __future__ import annotations

import math
from pathlib import Path

from .records import CURVE_BUDGET, CURVE_FINISHED, CURVE_TOL, GAP_TOL, PROGRAMS


def accuracy_curves(out: Path, summary) -> list[str]:
    """``agreement_vs_time.png`` and ``gap_vs_time.png`` (rows: programs, columns: families); [] without
    matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import matplotlib.ticker
    except ImportError:
        return []
    families = list(dict.fromkeys(r["family"] for r in summary))
    programs = [p for p in PROGRAMS if any(r["program"] == p for r in summary)]
    styles = {
        CURVE_TOL: ("o-", "C0"),
        CURVE_BUDGET: ("s--", "C1"),
        CURVE_FINISHED: ("*", "C2"),
        "highs-simplex": ("D", "C3"),
        "highs-ipm": ("^", "C4"),
        "clarabel": ("v", "C5"),
    }
    written = []
    for filename, key, ylabel in (
        ("agreement_vs_time.png", "agreement", None),
        ("gap_vs_time.png", "rel_gap_median", "median relative objective gap"),
    ):
        fig, axes = plt.subplots(
            len(programs), len(families), figsize=(4.2 * len(families), 3.4 * len(programs)), squeeze=False
        )
        for i, program in enumerate(programs):
            for j, family in enumerate(families):
                ax = axes[i][j]
                rows = [r for r in summary if r["family"] == family and r["program"] == program]
                for curve in dict.fromkeys(r["curve"] for r in rows):
                    pts = [r for r in rows if r["curve"] == curve and math.isfinite(r["seconds_median"])]
                    if curve == CURVE_BUDGET:
                        pts.sort(key=lambda r: r["max_iterations"])
                    elif curve == CURVE_TOL:
                        pts.sort(key=lambda r: -r["tol"])
                    xs = [r["seconds_median"] for r in pts]
                    ys = [r[key] for r in pts]
                    if key == "rel_gap_median":
                        ys = [max(y, 1e-16) if math.isfinite(y) else float("nan") for y in ys]
                    marker, color = styles.get(curve, (".", "k"))
                    label = curve + (" (reference)" if pts and pts[0]["reference"] else "")
                    ax.plot(xs, ys, marker, color=color, label=label, markersize=7 if "*" not in marker else 12)
                ax.set_xscale("log")
                ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
                if key == "rel_gap_median":
                    ax.set_yscale("log")
                    ax.axhline(GAP_TOL, color="grey", lw=0.6, ls=":")
                else:
                    ax.set_ylim(-0.03, 1.03)
                ax.set_title(f"{family}, {program}", fontsize=9)
                ax.set_xlabel("median wall time per solve (s)", fontsize=8)
                ax.set_ylabel(
                    ylabel or ("mean Jaccard vs reference" if program == "l1" else "fraction of supports certified"),
                    fontsize=8,
                )
                ax.tick_params(labelsize=7)
                ax.grid(True, which="both", alpha=0.3)
        handles, labels = {}, {}
        for ax in axes.flat:
            for h, lab in zip(*ax.get_legend_handles_labels()):
                handles.setdefault(lab, h)
                labels.setdefault(lab, lab)
        fig.legend(
            list(handles.values()),
            list(labels.values()),
            loc="lower center",
            ncol=min(6, len(handles)),
            fontsize=8,
            frameon=False,
        )
        fig.tight_layout(rect=(0, 0.06, 1, 1))
        fig.savefig(out / filename, dpi=110)
        plt.close(fig)
        written.append(filename)
    return written
