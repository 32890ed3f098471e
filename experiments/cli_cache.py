"""The command line's persistent compilation cache, measured as a user meets it: one process per run.

For each command, ``--repeats`` rounds of three fresh processes: ``--no-cache`` (the baseline), then a first run
into an empty cache directory (compiles and writes), then a second run with the same directory (loads). Each run's
wall time is measured from here (process start to exit: imports included); the JSON gives the removal seconds
(``seconds``; demo: the sum over its runs), ``seconds_total`` and ``compilation`` (dualoutlier_jax.cli.cache).

    python experiments/cli_cache.py --data /work/shared/data/oxford_dinosaur --out experiments/results/cli_cache
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def commands(data: Path) -> dict:
    sfm = ["sfm", "--tracks", str(data / "viff.xy"), "--cameras", str(data / "dino_Ps.mat"), "--backend", "rcs"]
    return {
        "sfm l1": [*sfm, "--method", "l1", "--no-ba"],
        "sfm iterated-dual": [*sfm, "--method", "iterated-dual", "--no-ba"],
        "demo": ["demo"],
    }


def _removal_seconds(payload: dict) -> float:
    if "runs" in payload:  # demo / table1: one record per (rep, method)
        return float(sum(run["seconds"] for run in payload["runs"]))
    return float(payload["seconds"])


def run_once(argv, cache: list[str]) -> dict:
    started = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "dualoutlier_jax.cli", *argv, *cache, "--json", "-", "--quiet"],
        capture_output=True,
        text=True,
        check=False,
        env={k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "DUALOUTLIER_CACHE_DIR")},
    )
    wall = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"{argv}: exit {done.returncode}: {done.stderr.strip()[-500:]}")
    payload = json.loads(done.stdout)
    return timing_row(payload, wall, _removal_seconds(payload))


def timing_row(payload: dict, wall: float, removal: float) -> dict:
    """One run's timings from its JSON (``seconds_total`` and the ``compilation`` record) and the wall time."""
    compilation = payload["compilation"]
    return {
        "wall": wall,
        "removal": removal,
        "seconds_total": payload["seconds_total"],
        "compile_seconds": compilation["compile_seconds"],
        "trace_seconds": compilation["trace_seconds"],
        "lower_seconds": compilation["lower_seconds"],
        "backend_compile_seconds": compilation["backend_compile_seconds"],
        "executables": compilation["executables"],
        "hits": compilation["cache_hits"],
        "writes": compilation["cache_writes"],
        "n_removed": payload.get("n_removed"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("/work/shared/data/oxford_dinosaur"))
    parser.add_argument("--out", type=Path, default=Path("experiments/results/cli_cache"))
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--only", nargs="*", default=None, help="command names (default: all)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    results = {"uptime_before": os.popen("uptime").read().strip(), "commands": {}}
    for name, argv in commands(args.data).items():
        if args.only and name not in args.only:
            continue
        rounds = []
        for repeat in range(args.repeats):
            folder = tempfile.mkdtemp(prefix="dualoutlier-cli-cache-")
            try:
                row = {
                    "no_cache": run_once(argv, ["--no-cache"]),
                    "first": run_once(argv, ["--cache-dir", folder]),
                    "second": run_once(argv, ["--cache-dir", folder]),
                    "cache_bytes": sum(p.stat().st_size for p in Path(folder).iterdir()),
                    "uptime": os.popen("uptime").read().strip(),
                }
            finally:
                shutil.rmtree(folder, ignore_errors=True)
            rounds.append(row)
            print(name, repeat, json.dumps(row), flush=True)
        results["commands"][name] = {"argv": argv, "rounds": rounds}
    results["uptime_after"] = os.popen("uptime").read().strip()
    (args.out / "cli_cache.json").write_text(json.dumps(results, indent=1) + "\n")

    lines = [
        "| command | run | wall s | removal s | compile s | executables | hits / writes |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    for name, entry in results["commands"].items():
        for kind in ("no_cache", "first", "second"):
            rows = [r[kind] for r in entry["rounds"]]
            med = {k: statistics.median(r[k] for r in rows) for k in ("wall", "removal", "compile_seconds")}
            hits = "/".join(str(r["hits"]) for r in rows)
            writes = "/".join(str(r["writes"]) for r in rows)
            lines.append(
                f"| {name} | {kind} | {med['wall']:.2f} | {med['removal']:.2f} | {med['compile_seconds']:.2f} | "
                f"{rows[0]['executables']} | {hits} / {writes} |"
            )
        first = statistics.median(r["first"]["wall"] for r in entry["rounds"])
        second = statistics.median(r["second"]["wall"] for r in entry["rounds"])
        first_r = statistics.median(r["first"]["removal"] for r in entry["rounds"])
        second_r = statistics.median(r["second"]["removal"] for r in entry["rounds"])
        lines.append(f"| {name} | first / second | {first / second:.2f}x | {first_r / second_r:.2f}x | | | |")
    (args.out / "cli_cache.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
