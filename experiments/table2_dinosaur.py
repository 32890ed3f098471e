"""The paper's Table 2 on the Oxford dinosaur: outlier removal on the known-rotation LP, then bundle
adjustment on the inliers; residuals removed, remaining, RMS after BA, programs solved, time.

    python experiments/table2_dinosaur.py --data ../shared/data/oxford_dinosaur \
        --methods l1,iterated-dual --backend exact --out experiments/results/table2

The paper's numbers (NOTES.md section 4; SeDuMi, 2010) are printed beside ours.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

import dualoutlier_jax
from dualoutlier_jax.io import load_dinosaur
from dualoutlier_jax.pipeline import METHODS, rms_all_residuals, structure_and_motion

PAPER = {
    "all": {"removed": 0, "rms": 1.281},
    "l1": {"removed": 179, "rms": 0.2831, "programs": 1, "seconds": 24},
    "iterated-dual": {"removed": 783, "rms": 0.2553, "programs": 18, "seconds": 231},
    "linf-bisection": {"removed": 706, "programs": 332, "seconds": 3889},
    "linf-gugat": {"removed": 853, "programs": 102, "seconds": 821},
}


def backend_for(name: str, method: str):
    """The exact backend uses HiGHS IPM for Algorithm 2 (no vertex duals needed) and dual simplex else."""
    if name != "exact":
        return name
    from dualoutlier_jax.reference import ExactBackend

    return ExactBackend(lp_options=(("solver", "ipm"),)) if method == "l1" else ExactBackend()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared/data/oxford_dinosaur"))
    parser.add_argument("--methods", default="l1,iterated-dual")
    parser.add_argument("--backend", default="exact", choices=("exact", "pdhg"))
    parser.add_argument("--delta", type=float, default=5.0)
    parser.add_argument("--out", default="experiments/results/table2")
    args = parser.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    for method in methods:
        if method not in METHODS:
            parser.error(f"--methods: {method!r} is not one of {METHODS}")
    data_dir = Path(args.data)
    data = load_dinosaur(data_dir / "viff.xy", data_dir / "dino_Ps.mat")
    rows = []
    inlier_sets = {}
    start = time.perf_counter()
    rms_all = rms_all_residuals(data.cameras, data.cam_idx, data.point_idx, data.uv)
    rows.append(
        {
            "method": "all",
            "removed": 0,
            "remaining": len(data.uv),
            "rms_after_ba": rms_all,
            "programs": 0,
            "seconds": time.perf_counter() - start,
            "status": "-",
        }
    )
    print(f"all residuals: RMS after BA {rms_all:.4f} px", flush=True)
    for method in methods:
        t0 = time.perf_counter()
        result = structure_and_motion(
            data.cameras,
            data.cam_idx,
            data.point_idx,
            data.uv,
            delta=args.delta,
            method=method,
            backend=backend_for(args.backend, method),
        )
        seconds = time.perf_counter() - t0
        removal = result.removal
        inlier_sets[method] = np.asarray(removal.inliers, bool)
        rows.append(
            {
                "method": method,
                "removed": removal.n_removed,
                "remaining": int(np.sum(removal.inliers)),
                "rms_after_ba": result.rms_after_ba,
                "programs": removal.n_solves,
                "seconds": seconds,
                "removal_seconds": removal.seconds,
                "ba_seconds": result.ba_seconds,
                "status": removal.status.value,
                "ba_converged": result.ba_converged,
                "max_removed_per_step": max((len(r) for r in removal.removed_per_iteration), default=0),
            }
        )
        print(
            f"{method}: removed {removal.n_removed}, RMS {result.rms_after_ba:.4f} px, {removal.n_solves} programs, "
            f"{seconds:.1f} s, {removal.status.value}",
            flush=True,
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    manifest = {
        "command": "python experiments/table2_dinosaur.py " + " ".join(argv or []),
        "delta_px": args.delta,
        "backend": args.backend,
        "version": dualoutlier_jax.__version__,
        "python": platform.python_version(),
        "machine": platform.platform(),
    }
    np.savez_compressed(out / "table2_inliers.npz", **{m.replace("-", "_"): v for m, v in inlier_sets.items()})
    (out / "table2.json").write_text(json.dumps({"rows": rows, "paper": PAPER, "manifest": manifest}, indent=2))
    lines = [
        "RMS is sqrt(mean ||r||^2) over the residual vectors; the per-coordinate RMS is that / sqrt(2).",
        "",
        "| method | removed (paper) | remaining | RMS after BA px | per-coordinate RMS (paper) | programs (paper) "
        "| time s (paper) | status |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        paper = PAPER.get(row["method"], {})
        rms = "-" if row["rms_after_ba"] is None else f"{row['rms_after_ba']:.4f}"
        rms_coord = "-" if row["rms_after_ba"] is None else f"{row['rms_after_ba'] / np.sqrt(2):.4f}"
        lines.append(
            f"| {row['method']} | {row['removed']} ({paper.get('removed', '-')}) | {row['remaining']} | "
            f"{rms} | {rms_coord} ({paper.get('rms', '-')}) | {row['programs']} ({paper.get('programs', '-')}) | "
            f"{row['seconds']:.1f} ({paper.get('seconds', '-')}) | {row['status']} |"
        )
    (out / "table2.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
