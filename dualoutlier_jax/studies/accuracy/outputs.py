"""The accuracy study's files: accuracy.json, accuracy.csv, accuracy.md and the plots; and the environment
recorded with them."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import platform
from pathlib import Path

from ...io.output import json_ready
from .plots import accuracy_curves
from .summary import config_text, table_lines


def write_outputs(out: Path, payload: dict, plots: bool = True) -> list[str]:
    """Write ``accuracy.json`` (the whole payload), ``accuracy.csv`` (one row per solve), ``accuracy.md``
    (statements and summary tables) and, with ``plots`` and matplotlib, the figures into ``out`` (created);
    returns the file names written."""
    records, summary, statements = payload["records"], payload["summary"], payload["statements"]
    out.mkdir(parents=True, exist_ok=True)
    (out / "accuracy.json").write_text(json.dumps(json_ready(payload), indent=1, allow_nan=False) + "\n")
    fields = []
    for rec in records:
        fields += [k for k in rec if not k.startswith("_") and k not in fields]
    with (out / "accuracy.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        for rec in records:
            writer.writerow(
                {
                    k: ("" if isinstance(v, float) and not math.isfinite(v) else v)
                    for k, v in rec.items()
                    if not k.startswith("_")
                }
            )
    written = ["accuracy.json", "accuracy.csv"]
    figures = accuracy_curves(out, summary) if plots else []
    md = [
        "# Accuracy: first-order (PDHG) vs exact solvers",
        "",
        f"Command: `{payload['command']}`",
        "",
        config_text(payload),
        "",
        "## Where first-order wins and where it does not",
        "",
    ]
    md += [f"- {s['text']}" for s in statements] + [
        "",
        payload["overall"],
        "",
        "## Summary",
        "",
        "`*` marks the reference solver.",
        "",
    ]
    md += table_lines(summary, markdown=True)
    md += [f"![{name}]({name})" for name in figures]
    (out / "accuracy.md").write_text("\n".join(md) + "\n")
    return written + ["accuracy.md"] + figures


def environment() -> dict:
    import jax

    versions = {}
    for name in ("jax", "numpy", "scipy", "cvxpy", "highspy", "clarabel"):
        with contextlib.suppress(Exception):
            module = __import__(name)
            versions[name] = getattr(module, "__version__", "?")
    devices = [str(d) for d in jax.devices()]
    return dict(
        python=platform.python_version(),
        platform=platform.platform(),
        cpus=os.cpu_count(),
        jax_devices=devices,
        versions=versions,
        machine=f"{os.cpu_count()}-core CPU, JAX on {jax.devices()[0].platform}",
    )
