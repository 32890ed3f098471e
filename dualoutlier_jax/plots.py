"""Figures for the command line (matplotlib, from the ``bench`` extra, imported only here and only when a
figure is drawn). Every function writes one PNG and returns its path."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def removed_per_iteration_histogram(path, histograms: dict, title: str = "", bound: int = 9) -> Path:
    """Figure 2 (right): for each label (``"Alg.1 LP"``, ``"Alg.1 SOCP"``) a bar per ``k``: how many
    Algorithm 1 iterations removed ``k`` measurements (``histograms[label] = {"k": count}``)."""
    plt = _pyplot()
    path = Path(path)
    labels = list(histograms)
    top = max([bound] + [int(k) for h in histograms.values() for k in h])
    ks = np.arange(1, top + 1)
    width = 0.8 / max(1, len(labels))
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for i, label in enumerate(labels):
        counts = [histograms[label].get(str(k), 0) for k in ks]
        ax.bar(ks + (i - (len(labels) - 1) / 2) * width, counts, width=width, label=label)
    ax.axvline(bound + 0.5, color="0.4", linestyle="--", linewidth=1)
    ax.text(bound + 0.45, ax.get_ylim()[1] * 0.95, f"n + 1 = {bound}", ha="right", va="top", fontsize=8)
    ax.set_xticks(ks)
    ax.set_xlabel("measurements removed in one Algorithm 1 iteration")
    ax.set_ylabel("iterations (all scenes)")
    ax.set_title(title, fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


CATEGORIES = (
    ("kept, correct", "tab:green", "o"),
    ("kept, wrong", "tab:red", "x"),
    ("removed, correct", "tab:orange", "s"),
    ("removed, wrong", "0.6", "."),
)


def homogr_matches(path, scene: str, xA, xB_in_A, correct, kept: dict, threshold: float) -> Path:
    """One homogr pair in image-A coordinates, a panel per method (``kept[title] = (m,) bool``): each match
    is drawn at ``xA`` with a segment to ``H_gt xB`` (its error against the ground truth), coloured by
    kept / removed and correct / wrong (``correct``: error at most ``threshold`` pixels)."""
    plt = _pyplot()
    path = Path(path)
    xA = np.asarray(xA, float)
    xB_in_A = np.asarray(xB_in_A, float)
    correct = np.asarray(correct, bool)
    fig, axes = plt.subplots(1, len(kept), figsize=(6.0 * len(kept), 5.4), dpi=110, squeeze=False)
    span = np.ptp(xA, axis=0).max() if len(xA) else 1.0
    lo, hi = xA.min(axis=0) - 0.05 * span, xA.max(axis=0) + 0.05 * span
    for ax, (title, keep) in zip(axes[0], kept.items()):
        keep = np.asarray(keep, bool)
        masks = (keep & correct, keep & ~correct, ~keep & correct, ~keep & ~correct)
        for (name, colour, marker), mask in zip(CATEGORIES, masks):
            if not mask.any():
                continue
            seg = np.stack([xA[mask], xB_in_A[mask]], axis=1)
            for a, b in seg:
                ax.plot([a[0], b[0]], [a[1], b[1]], color=colour, linewidth=0.6, alpha=0.7)
            ax.scatter(xA[mask, 0], xA[mask, 1], s=14, c=colour, marker=marker, label=f"{name} ({int(mask.sum())})")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(hi[1], lo[1])  # image coordinates: y down
        ax.set_aspect("equal")
        ax.set_title(f"{scene}: {title}", fontsize=10)
        ax.set_xlabel("x in image A (px)")
        ax.set_ylabel("y in image A (px)")
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(
        f"match at x_A, segment to H_gt x_B; correct = within {threshold:g} px of the ground-truth H", fontsize=9
    )
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
