"""The homogr evaluation: Algorithms 1 and 2 (or RANSAC and its pipelines) on the CMP homogr pairs, each
match called correct when its transfer distance to the ground-truth H is within a threshold; per-pair
records, per-method totals, and the table as text or Markdown."""

from __future__ import annotations

import numpy as np

from ..io.output import one_line
from ..status import RESULTS, from_json, to_json

HOMOGR_METHODS = (("iterated-dual", "Alg.1"), ("l1", "Alg.2"))

HOMOGR_RANSAC_METHODS = (("ransac", "RANSAC"), ("ransac+iterated-dual", "R+Alg.1"), ("ransac+l1", "R+Alg.2"))

HOMOGR_CELLS = (
    ("kept", "kept"),
    ("correct kept", "kept_correct"),
    ("wrong kept", "kept_wrong"),
    ("correct removed", "removed_correct"),
)

HOMOGR_SHORT = {"kept": "kept", "kept_correct": "ok", "kept_wrong": "wrong", "removed_correct": "ok-removed"}


def homogr_rows(payload):
    """``(scene, tentative, correct, {method: record})`` per pair, in run order."""
    order, by_scene = [], {}
    for r in payload["pairs"]:
        if r["scene"] not in by_scene:
            order.append(r["scene"])
            by_scene[r["scene"]] = {}
        by_scene[r["scene"]][r["method"]] = r
    for scene in order:
        first = next(iter(by_scene[scene].values()))
        yield scene, first["tentative"], first["correct"], by_scene[scene]


def homogr_cell(record, field):
    if "kept" not in record:
        return "-"
    text = str(record[field])
    if field == "kept" and from_json(record["status"]) != RESULTS.certified:
        text += "*"
    return text


def homogr_text(payload) -> str:
    labelled = payload.get("methods", HOMOGR_METHODS)
    methods = [m for m, _ in labelled]
    head = ["scene", "tentative", "correct"] + [
        f"{lab} {HOMOGR_SHORT[field]}" for _, lab in labelled for _, field in HOMOGR_CELLS
    ]
    rows = []
    for scene, tentative, correct, recs in homogr_rows(payload):
        rows.append(
            [scene, str(tentative), str(correct)] + [homogr_cell(recs[m], f) for m in methods for _, f in HOMOGR_CELLS]
        )
    total = ["total", str(payload["summary"][methods[0]]["tentative"]), str(payload["summary"][methods[0]]["correct"])]
    total += [str(payload["summary"][m][f]) for m in methods for _, f in HOMOGR_CELLS]
    rows.append(total)
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    fmt = lambda cells: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))
    lines = [
        f"homogr: {len(rows) - 1} pairs, norm {payload['norm']}, delta {payload['delta']:g} px, backend "
        f"{payload['backend']}; correct = within {payload['gt_threshold']:g} px of the ground-truth H",
        "",
        fmt(head).rstrip(),
        *[fmt(r).rstrip() for r in rows],
        "",
        "kept: matches an algorithm keeps (* = run not certified); ok / wrong: kept matches within / beyond the",
        "threshold of x_A ~ H_gt x_B; ok-removed: correct matches the algorithm removed.",
    ]
    for r in payload["pairs"]:
        if from_json(r["status"]) != RESULTS.certified:
            lines.append(f"{r['scene']} {r['label']}: {r['status']}: {one_line(r['message'])[:160]}")
    return "\n".join(lines)


def homogr_markdown(payload) -> str:
    labelled = payload.get("methods", HOMOGR_METHODS)
    methods = [m for m, _ in labelled]
    head = ["scene", "tentative", "correct"] + [f"{lab} {name}" for _, lab in labelled for name, _ in HOMOGR_CELLS]
    lines = [
        f"Real homographies (CMP homogr), norm {payload['norm']}, delta {payload['delta']:g} px, backend "
        f"`{payload['backend']}`; correct = transfer distance ||x_A - H_gt x_B|| <= {payload['gt_threshold']:g} px.",
        "",
        "| " + " | ".join(head) + " |",
        "|---|" + "---:|" * (len(head) - 1),
    ]
    for scene, tentative, correct, recs in homogr_rows(payload):
        cells = [scene, str(tentative), str(correct)] + [
            homogr_cell(recs[m], f) for m in methods for _, f in HOMOGR_CELLS
        ]
        lines.append("| " + " | ".join(cells) + " |")
    s = payload["summary"]
    cells = ["**total**", str(s[methods[0]]["tentative"]), str(s[methods[0]]["correct"])]
    cells += [str(s[m][f]) for m in methods for _, f in HOMOGR_CELLS]
    lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "`*`: the run was not certified (see homogr.json for its status and message)."]
    return "\n".join(lines) + "\n"


def ground_truth(H_gt, xA, xB, threshold: float):
    """``(xB_in_A, gt_error, correct)``: ``xB`` mapped into image A by ``H_gt`` (``x_A ~ H_gt x_B``), the
    transfer distance of every match in pixels (``inf`` where it is undefined), and ``gt_error <= threshold``."""
    from ..problems.homography import transfer

    xB_in_A = transfer(H_gt, xB)
    gt_error = np.linalg.norm(xA - xB_in_A, axis=1)
    gt_error = np.where(np.isfinite(gt_error), gt_error, np.inf)
    return xB_in_A, gt_error, gt_error <= threshold


def pair_record(base: dict, method: str, label: str, result, correct, gt_error) -> dict:
    """One (pair, method) record: what ``result`` (an outlier-removal result or a RANSAC run) kept and removed
    among the correct and the wrong matches, its ground-truth errors, programs, time and status."""
    kept = np.asarray(result.inliers, bool)
    kept_errors = gt_error[kept]
    return dict(
        base,
        method=method,
        label=label,
        kept=int(kept.sum()),
        kept_correct=int((kept & correct).sum()),
        kept_wrong=int((kept & ~correct).sum()),
        removed_correct=int((~kept & correct).sum()),
        removed_wrong=int((~kept & ~correct).sum()),
        kept_gt_error_median=float(np.median(kept_errors)) if kept.any() else None,
        kept_gt_error_max=float(np.max(kept_errors)) if kept.any() else None,
        n_solves=int(result.n_solves),
        seconds=float(result.seconds),
        max_inlier_residual=float(result.max_inlier_residual),
        status=to_json(result.status),
        message=result.message,
        inliers=kept,
        gt_error=gt_error,
    )


def method_summary(records, methods) -> dict:
    """Per method: pairs run, the sums of the match counts, runs certified and the total time."""
    summary = {}
    for method, label in methods:
        rows = [r for r in records if r["method"] == method and "kept" in r]
        summary[method] = {"label": label, "pairs": len(rows)}
        for field in ("tentative", "correct", "kept", "kept_correct", "kept_wrong", "removed_correct"):
            summary[method][field] = int(sum(r[field] for r in rows))
        summary[method]["certified"] = int(sum(bool(from_json(r["status"]) == RESULTS.certified) for r in rows))
        summary[method]["seconds"] = float(sum(r["seconds"] for r in rows))
    return summary
