"""The paper's Table 2 on the Oxford dinosaur: outlier removal on the known-rotation LP, then bundle
adjustment on the inliers; residuals removed, remaining, RMS after BA, programs solved, time.

    python experiments/table2_dinosaur.py --data ../shared/data/oxford_dinosaur \
        --methods l1,iterated-dual --backend exact --out experiments/results/table2
    python experiments/table2_dinosaur.py --linf-only --time-limit 1200 --out experiments/results/table2

``--linf-only`` runs the iterated L-infinity baselines only (Gugat first, then bisection), skips the
all-residuals row unless ``--all-residuals`` is given, and writes ``table2_linf.{json,md}`` and
``table2_linf_inliers.npz`` beside the Algorithm 1/2 files (``--tag`` names the suffix). ``--time-limit``
caps each method's wall time (``pipeline.TimeCappedBackend``): a capped method reports the programs it
solved and the measurements it removed until then, with status ``solver_failed`` and ``capped`` true; its
RMS after BA is then that of a set that is not yet outlier-free. Progress (programs, seconds) is printed
every ``--progress-every`` programs.

The paper's numbers (its Table 2; SeDuMi, 2010) are printed beside ours.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax
import numpy as np

import dualoutlier_jax
from dualoutlier_jax.io import load_dinosaur
from dualoutlier_jax.pipeline import METHODS, TimeCappedBackend, bundle_adjust_all, structure_and_motion
from dualoutlier_jax.status import to_json

LINF_METHODS = "linf-gugat,linf-bisection"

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
    parser.add_argument("--backend", default="exact", choices=("exact", "pdhg", "ipm", "rcs"))
    parser.add_argument("--delta", type=float, default=5.0)
    parser.add_argument("--out", default="experiments/results/table2")
    parser.add_argument("--linf-only", action="store_true", help=f"--methods {LINF_METHODS}, output tag _linf")
    parser.add_argument("--time-limit", type=float, default=None, help="wall-time cap per method, seconds")
    parser.add_argument("--all-residuals", action="store_true", help="with --linf-only: also the all-residuals row")
    parser.add_argument("--tag", default=None, help="output file suffix (default '' or '_linf' with --linf-only)")
    parser.add_argument("--progress-every", type=int, default=5, help="programs between progress lines")
    args = parser.parse_args(argv)
    if args.linf_only:
        args.methods = LINF_METHODS
    tag = args.tag if args.tag is not None else ("_linf" if args.linf_only else "")
    methods = [m for m in args.methods.split(",") if m]
    for method in methods:
        if method not in METHODS:
            parser.error(f"--methods: {method!r} is not one of {METHODS}")
    data_dir = Path(args.data)
    data = load_dinosaur(data_dir / "viff.xy", data_dir / "dino_Ps.mat")
    rows = []
    inlier_sets = {}
    start = time.perf_counter()
    if not args.linf_only or args.all_residuals:
        everything = bundle_adjust_all(data.cameras, data.cam_idx, data.point_idx, data.uv)
        rms_all = float(everything.rms_after)
        rows.append(
            {
                "method": "all",
                "removed": 0,
                "remaining": len(data.uv),
                "rms_after_ba": rms_all,
                "ba_converged": bool(everything.converged),
                "programs": 0,
                "seconds": time.perf_counter() - start,
                "status": "-",
            }
        )
        print(f"all residuals: RMS after BA {rms_all:.4f} px", flush=True)
    for method in methods:
        t0 = time.perf_counter()
        backend = backend_for(args.backend, method)
        if args.time_limit is not None:
            backend = TimeCappedBackend(
                backend, args.time_limit, progress=progress_printer(method, args.progress_every)
            )
        result = structure_and_motion(
            data.cameras,
            data.cam_idx,
            data.point_idx,
            data.uv,
            delta=args.delta,
            method=method,
            backend=backend,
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
                "certification_solves": removal.certification_solves,
                "seconds": seconds,
                "removal_seconds": removal.seconds,
                "ba_seconds": result.ba_seconds,
                "status": to_json(removal.status),
                "ba_converged": result.ba_converged,
                "max_removed_per_step": max((len(r) for r in removal.removed_per_iteration), default=0),
                "removal_steps": len(removal.removed_per_iteration),
                "capped": bool(getattr(backend, "capped", False)),
                "time_limit_s": args.time_limit,
                "message": removal.message,
            }
        )
        rms_text = "-" if result.rms_after_ba is None else f"{result.rms_after_ba:.4f}"
        print(
            f"{method}: removed {removal.n_removed}, RMS {rms_text} px, {removal.n_solves} programs, "
            f"{seconds:.1f} s, {to_json(removal.status)}" + (" (capped)" if rows[-1]["capped"] else ""),
            flush=True,
        )
        write_outputs(args, argv, rows, inlier_sets, tag)
    write_outputs(args, argv, rows, inlier_sets, tag)
    return 0


def progress_printer(method: str, every: int):
    def progress(programs: int, seconds: float) -> None:
        if programs % max(1, every) == 0:
            print(f"  {method}: {programs} programs, {seconds:.0f} s", flush=True)

    return progress


def write_outputs(args, argv, rows, inlier_sets, tag: str) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    manifest = {
        "command": "python experiments/table2_dinosaur.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "delta_px": args.delta,
        "backend": args.backend,
        "version": dualoutlier_jax.__version__,
        "python": platform.python_version(),
        "machine": platform.platform(),
    }
    np.savez_compressed(out / f"table2{tag}_inliers.npz", **{m.replace("-", "_"): v for m, v in inlier_sets.items()})
    (out / f"table2{tag}.json").write_text(json.dumps({"rows": rows, "paper": PAPER, "manifest": manifest}, indent=2))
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
            f"{row['seconds']:.1f} ({paper.get('seconds', '-')}) | {row['status']}"
            + (f" (capped at {row['time_limit_s']:g} s)" if row.get("capped") else "")
            + " |"
        )
    (out / f"table2{tag}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)  # a benchmark is an application: it runs in float64
    raise SystemExit(main())
