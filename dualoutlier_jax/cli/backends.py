"""Which program solver a subcommand uses: the ``--backend`` default, and a one-line error (exit code 3)
when the chosen one cannot run here."""

from __future__ import annotations

import contextlib
import importlib
import importlib.util

from .report import EXIT_MISSING_DEPENDENCY, CLIError

BACKEND_NAMES = ("exact", "pdhg", "ipm", "rcs")


def pdhg_available() -> tuple[bool, str]:
    """Whether ``dualoutlier_jax.solvers.pdhg`` imports (and why not)."""
    try:
        importlib.import_module("dualoutlier_jax.solvers.pdhg")
    except Exception as error:  # a missing or half-written module: fall back, do not crash
        return False, f"{type(error).__name__}: {error}"
    return True, ""


def resolve_backend_name(args) -> str:
    if args.backend is not None:
        return args.backend
    ok, _ = pdhg_available()
    return "pdhg" if ok else "exact"


def exact_missing(norms) -> list[str]:
    """The modules the exact backend needs for programs of ``norms`` that are not installed."""
    needed = ["cvxpy"] + (["highspy"] if "linf" in norms else []) + (["clarabel"] if "l2" in norms else [])
    return [module for module in needed if importlib.util.find_spec(module) is None]


def check_backend(name: str, norms, known_rotation: bool = False) -> None:
    """Fail early, with one line, when the chosen backend cannot run here (``rcs`` solves only known-rotation
    problems, LP or SOCP: ``known_rotation`` says whether the subcommand builds them)."""
    if name == "exact":
        missing = exact_missing(norms)
        if missing:
            raise CLIError(
                f"the exact backend needs {', '.join(missing)}, "
                f"which {'is' if len(missing) == 1 else 'are'} not installed: "
                "pip install 'dualoutlier_jax[test]' (or '.[test]' in a checkout)",
                EXIT_MISSING_DEPENDENCY,
            )
    elif name == "pdhg":
        ok, why = pdhg_available()
        if not ok:
            raise CLIError(f"the pdhg backend is not available ({why}); use --backend exact", EXIT_MISSING_DEPENDENCY)
    elif name == "ipm" and "l2" in norms:
        raise CLIError("--backend ipm solves LPs only; use --norm linf, or --backend pdhg / exact for --norm l2")
    elif name == "rcs" and not known_rotation:
        raise CLIError("--backend rcs solves known-rotation structure and motion only (the sfm subcommand)")


def preload_backend(name: str) -> None:
    """Import the solver modules before anything is timed (the exact backend imports them lazily)."""
    modules = ["cvxpy", "highspy", "clarabel", "dualoutlier_jax.reference.exact"] if name == "exact" else []
    modules.append(
        {
            "pdhg": "dualoutlier_jax.solvers.pdhg",
            "ipm": "dualoutlier_jax.solvers.ipm",
            "rcs": "dualoutlier_jax.solvers.rcs",
        }.get(name, "dualoutlier_jax.algorithms")
    )
    for module in modules:
        with contextlib.suppress(ImportError):
            importlib.import_module(module)
