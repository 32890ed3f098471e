"""``manifest.json`` beside every ``--out`` folder: the command, its parameters, the versions, the machine,
the git state and a checksum of every file written."""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path

from .report import PROG, log, with_compilation, write_json_file


def _versions() -> dict:
    from importlib import metadata

    names = (
        "dualoutlier_jax",
        "jax",
        "jaxlib",
        "numpy",
        "scipy",
        "equinox",
        "cvxpy",
        "highspy",
        "clarabel",
        "matplotlib",
    )
    versions = {"python": sys.version.split()[0]}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def _machine() -> dict:
    import platform

    info = {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor() or None,
        "cpu_count": os.cpu_count(),
    }
    with contextlib.suppress(Exception):
        import jax

        info["jax_backend"] = jax.default_backend()
        info["jax_devices"] = [str(d) for d in jax.devices()]
    return info


def _git() -> dict:
    import subprocess

    root = Path(__file__).resolve().parent.parent
    info = {"commit": None, "dirty": None}
    with contextlib.suppress(Exception):
        run = lambda *cmd: subprocess.run(  # noqa: E731
            ["git", "-C", str(root), *cmd], capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        info["commit"] = run("rev-parse", "HEAD") or None
        info["dirty"] = bool(run("status", "--porcelain", "--untracked-files=no"))
    return info


def write_manifest(args, out: Path, files, started_at: float, seconds: float) -> Path:
    """``manifest.json``: the command, every parameter, versions, machine, git state and the files written."""
    import datetime
    import hashlib
    import shlex

    argv = getattr(args, "argv", None) or []
    parameters = {k: v for k, v in vars(args).items() if k not in ("argv", "compilation")}
    manifest = {
        "command": shlex.join([PROG, *argv]),
        "argv": argv,
        "subcommand": args.command,
        "parameters": parameters,
        "started": datetime.datetime.fromtimestamp(started_at, datetime.timezone.utc).isoformat(timespec="seconds"),
        "seconds": seconds,
        "versions": _versions(),
        "machine": _machine(),
        "git": _git(),
        "files": {
            Path(f).name: {"bytes": Path(f).stat().st_size, "sha256": hashlib.sha256(Path(f).read_bytes()).hexdigest()}
            for f in files
        },
    }
    path = write_json_file(out / "manifest.json", with_compilation(args, manifest))
    log(args, f"wrote {len(files) + 1} files to {out}")
    return path
