"""``dualoutlier accuracy``: the first-order (PDHG) versus exact (simplex / interior-point) study.

For every problem of a family (synthetic homographies and triangulations, LP and SOCP; the dinosaur's
known-rotation LP when ``--dinosaur DIR`` is given) the two programs of the paper are solved by

* the PDHG backend without its exact finish (``polish=False``: raw first-order accuracy), along two
  sweeps: the tolerance (``--tols`` at the largest iteration budget) and the iteration budget
  (``--budgets`` at ``tol = 0``, i.e. run to the budget);
* the PDHG backend with its default settings (exact vertex / KKT finish), as its own curve;
* the exact solvers: HiGHS dual simplex, HiGHS interior point (with crossover) and Clarabel (through
  cvxpy) for LPs, Clarabel for SOCPs. The reference is HiGHS simplex for LPs (vertex duals), Clarabel
  with tolerances 1e-9 for SOCPs, HiGHS IPM for the dinosaur.

Programs: Algorithm 2's ``"l1"`` program, and Algorithm 1's first ``"feasibility"`` program (all
measurements active). Metrics of each solve, against the reference on the same ``Problem`` (same rows,
same chart, same normalisation):

* ``rel_gap = |P(x) - P(x_ref)| / (1 + |P(x_ref)|)`` with ``P(x)`` the program's objective at the
  returned ``x`` (slacks set optimally for ``x``, so ``P(x)`` is exact: the max residual for
  ``"feasibility"``, the sum of slacks for ``"l1"``);
* ``primal_residual = max(0, P(x) - value) / (1 + |value|)``: how far the reported ``(x, s)`` is from
  feasible (for ``"feasibility"`` exactly the largest constraint violation of ``(x, s)``); the saddle
  form of PDHG reports ``value = P(x)``, so it is 0 there by construction;
* ``dual_residual``: the largest of the relative dual equality residual
  ``||G^T y - delta C^T z - A^T w||_inf / (scale (1 + 1^T y + 1^T z))`` and the violation of the dual set
  (box for ``"l1"``, capped simplex for ``"feasibility"``, cones ``||w_i|| <= z_i``); ``self_gap`` is the
  solution's own duality gap ``(P - D) / (1 + |P| + |D|)`` with ``D = -(g^T y + b^T w + delta d^T z)``;
* ``"l1"``: the removed set (slack above ``1e-7 delta``, the rule of :func:`~dualoutlier_jax.algorithms.l1`)
  and its Jaccard index against the reference's removed set;
* ``"feasibility"``: Algorithm 1's dual support (its own threshold rule) and whether
  :func:`~dualoutlier_jax.solvers.certificates.certify_infeasible` certifies it, its size (Lemma 1: at
  most ``n + 1`` at a vertex) and its Jaccard index against the reference's support;
* wall time of the ``solve`` call. JAX compilation is excluded: every jitted path (both programs, raw and
  polished) is compiled on the family's first problem before anything is timed (``tol`` and
  ``max_iterations`` are traced arguments, so one compilation serves the whole sweep); every exact
  solver also solves that problem once untimed (imports, cvxpy's first-call overhead).

Outputs under ``--out``: ``accuracy.json`` (configuration, environment, every record, the summary and
the statements), ``accuracy.csv`` (one row per solve), ``accuracy.md`` (summary tables and
statements) and, with matplotlib, ``agreement_vs_time.png`` and ``gap_vs_time.png``. The table and the
statements go to stdout, progress to stderr. Exit codes: 0 done, 1 a failure while running, 2 bad
arguments, 3 a missing optional dependency (cvxpy / highspy / clarabel).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import importlib.util
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from .cli_support import json_ready as _json_ready
from .cli_support import positive_float as _positive_float
from .cli_support import positive_int as _positive_int
from .cli_support import solver_output_to_stderr as _fd1_to_stderr

PROG = "dualoutlier"
FAMILIES = ("homography-lp", "homography-socp", "triangulation-lp", "triangulation-socp", "dinosaur-lp")
DEFAULT_FAMILIES = FAMILIES[:4]
PROGRAMS = ("l1", "feasibility")
DEFAULT_TOLS = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
DEFAULT_BUDGETS = (256, 512, 1024, 2048, 4096, 8192, 20000)
GAP_TOL = 1e-6  # "agrees with exact": every removed set / certificate matches and rel_gap <= GAP_TOL
SLACK_TOL = 1e-7  # removal rule of algorithms.l1
LOOSE_SLACK_TOL = 1e-4  # the same rule blind to near-boundary slacks (interior-point noise)
DUAL_TOL = 1e-6  # support rule of algorithms.iterated_dual
REPEAT_BELOW_S = 0.2  # repeat a solve (for the timing) only while one run takes less than this
CERTIFY_MAX_ENTRIES = 5e7  # skip certify_infeasible when its dense rows would exceed this many entries

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_MISSING_DEPENDENCY = 0, 1, 2, 3

CURVE_TOL = "pdhg-raw (tol sweep)"
CURVE_BUDGET = "pdhg-raw (budget sweep)"
CURVE_POLISHED = "pdhg-polished (default)"
CURVE_ORDER = (CURVE_TOL, CURVE_BUDGET, CURVE_POLISHED, "highs-simplex", "highs-ipm", "clarabel")
_TIGHT_CLARABEL = (("tol_gap_abs", 1e-9), ("tol_gap_rel", 1e-9), ("tol_feas", 1e-9))
_HIGHS_TOLS = (("primal_feasibility_tolerance", 1e-10), ("dual_feasibility_tolerance", 1e-10))


class UsageError(ValueError):
    """A bad argument: reported as one line, exit code 2."""


# ------------------------------------------------------------------------------------------------------------
# arguments


def _list_of(convert, what: str):
    def parse(text: str):
        items = [item.strip() for item in str(text).split(",") if item.strip()]
        if not items:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list of {what}, got {text!r}")
        try:
            return tuple(convert(item) for item in items)
        except argparse.ArgumentTypeError as error:
            raise argparse.ArgumentTypeError(f"{what}: {error}") from None

    return parse


def _tolerance(text: str) -> float:
    value = _positive_float(text)
    if value >= 1:
        raise argparse.ArgumentTypeError(f"expected a tolerance in (0, 1), got {text!r}")
    return value


def _family(text: str) -> str:
    if text not in FAMILIES:
        raise argparse.ArgumentTypeError(f"unknown family {text!r} (choose from {', '.join(FAMILIES)})")
    return text


def _program(text: str) -> str:
    if text not in PROGRAMS:
        raise argparse.ArgumentTypeError(f"unknown program {text!r} (choose from {', '.join(PROGRAMS)})")
    return text


def _add(parser: argparse.ArgumentParser, *flags, **kwargs) -> None:
    """Add an option unless the parser (e.g. through a parent with common options) already has it."""
    if any(flag in parser._option_string_actions for flag in flags):
        return
    parser.add_argument(*flags, **kwargs)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dualoutlier accuracy`` (options the parser already has are left as they are)."""
    _add(parser, "--reps", type=_positive_int, default=5, help="problems per family (default 5)")
    _add(parser, "--seed", type=int, default=0, help="seed of the first scene; scene i uses seed + i (default 0)")
    _add(
        parser,
        "--out",
        metavar="DIR",
        default="experiments/results/accuracy",
        help="output directory (default experiments/results/accuracy)",
    )
    _add(parser, "--quiet", action="store_true", help="no progress lines on stderr")
    _add(
        parser,
        "--families",
        type=_list_of(_family, "families"),
        default=None,
        help=f"comma-separated subset of {', '.join(DEFAULT_FAMILIES)} (default all four; dinosaur-lp is "
        "added when --dinosaur is given)",
    )
    _add(
        parser,
        "--programs",
        type=_list_of(_program, "programs"),
        default=PROGRAMS,
        help="comma-separated subset of l1 (Algorithm 2) and feasibility (Algorithm 1's first program); default both",
    )
    _add(
        parser,
        "--dinosaur",
        metavar="DIR",
        default=None,
        help="directory with viff.xy and dino_Ps.mat: adds the dinosaur known-rotation LP (one problem; the "
        "exact LPs alone take a minute or more each)",
    )
    _add(parser, "--delta", type=_positive_float, default=5.0, help="inlier threshold in pixels (default 5)")
    _add(
        parser,
        "--points",
        type=_positive_int,
        default=600,
        help="inlier correspondences per synthetic homography (default 600, + 10%% outliers)",
    )
    _add(
        parser,
        "--cameras",
        type=_positive_int,
        default=20,
        help="cameras per synthetic triangulation (default 20, 20%% outliers)",
    )
    _add(
        parser,
        "--tols",
        type=_list_of(_tolerance, "tolerances"),
        default=DEFAULT_TOLS,
        help="PDHG tolerances of the raw tolerance sweep, run with the largest budget "
        f"(default {','.join(f'{t:g}' for t in DEFAULT_TOLS)})",
    )
    _add(
        parser,
        "--budgets",
        type=_list_of(_positive_int, "iteration budgets"),
        default=DEFAULT_BUDGETS,
        help="PDHG iteration budgets of the raw budget sweep, run with tol 0 "
        f"(default {','.join(str(b) for b in DEFAULT_BUDGETS)})",
    )
    _add(
        parser,
        "--repeats",
        type=_positive_int,
        default=3,
        help="time each solve as the minimum of up to this many runs, repeating only solves under "
        f"{REPEAT_BELOW_S:g} s (default 3)",
    )
    _add(parser, "--no-plots", action="store_true", help="do not write the PNG plots")


# ------------------------------------------------------------------------------------------------------------
# small helpers


def _log(args, message: str) -> None:
    if not getattr(args, "quiet", False):
        print(message, file=sys.stderr, flush=True)


def _jaccard(a: np.ndarray, b: np.ndarray) -> float:
    union = int(np.sum(a | b))
    return 1.0 if union == 0 else float(np.sum(a & b)) / union


def _fmt(value, spec: str = ".3g") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return format(value, spec)


def _median(values) -> float:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.median(values)) if values else float("nan")


def _mean(values) -> float:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


# ------------------------------------------------------------------------------------------------------------
# problems and solvers


def _build_problems(args, family: str) -> list[tuple[int, object]]:
    """``[(seed, problem)]`` of a family (seed -1 for the dinosaur)."""
    if family == "dinosaur-lp":
        from .io.datasets import load_dinosaur
        from .problems.known_rotation import known_rotation_problem

        folder = Path(args.dinosaur)
        data = load_dinosaur(folder / "viff.xy", folder / "dino_Ps.mat")
        problem = known_rotation_problem(data.cameras, data.cam_idx, data.point_idx, data.uv, args.delta)
        return [(-1, problem)]
    norm = "linf" if family.endswith("-lp") else "l2"
    out = []
    for rep in range(args.reps):
        seed = args.seed + rep
        if family.startswith("homography"):
            from .problems.homography import homography_problem
            from .synthetic import paper_homography_scene

            scene = paper_homography_scene(seed, num_points=args.points)
            out.append((seed, homography_problem(scene.src, scene.dst, args.delta, norm=norm)))
        else:
            from .problems.triangulation import triangulation_problem
            from .synthetic import triangulation_scene

            scene = triangulation_scene(seed, num_cameras=args.cameras)
            out.append((seed, triangulation_problem(scene.cameras, scene.points, args.delta, norm=norm)))
    return out


def _settings(args, family: str) -> list[dict]:
    """Every solver setting of a family: ``{"curve", "label", "backend", "kind", "reference", ...}``."""
    from .reference.exact import ExactBackend
    from .solvers.backend import PDHGBackend

    cap = max(args.budgets)
    out = []
    for tol in args.tols:
        out.append(
            dict(
                curve=CURVE_TOL,
                label=f"raw tol={tol:g}",
                kind="pdhg",
                tol=tol,
                max_iterations=cap,
                polish=False,
                backend=PDHGBackend(tol=tol, max_iterations=cap, polish=False),
            )
        )
    for budget in args.budgets:
        out.append(
            dict(
                curve=CURVE_BUDGET,
                label=f"raw it={budget}",
                kind="pdhg",
                tol=0.0,
                max_iterations=budget,
                polish=False,
                backend=PDHGBackend(tol=0.0, max_iterations=budget, polish=False),
            )
        )
    default = PDHGBackend()
    out.append(
        dict(
            curve=CURVE_POLISHED,
            label="polished (default)",
            kind="pdhg",
            tol=default.tol,
            max_iterations=default.max_iterations,
            polish=True,
            backend=default,
        )
    )
    simplex = ExactBackend()
    ipm = ExactBackend(lp_options=(("solver", "ipm"), ("output_flag", False)) + _HIGHS_TOLS)
    clarabel_lp = ExactBackend(lp_interface="cvxpy", lp_solver="CLARABEL", lp_options=_TIGHT_CLARABEL)
    if family == "dinosaur-lp":
        exact = [("highs-ipm", ipm, True)]
    elif family.endswith("-lp"):
        exact = [("highs-simplex", simplex, True), ("highs-ipm", ipm, False), ("clarabel", clarabel_lp, False)]
    else:
        exact = [("clarabel", simplex, True)]  # SOCPs go to Clarabel (tolerances 1e-9) in ExactBackend
    for name, backend, reference in exact:
        out.append(
            dict(
                curve=name,
                label=name,
                kind="exact",
                tol=None,
                max_iterations=None,
                polish=None,
                backend=backend,
                reference=reference,
            )
        )
    for setting in out:
        setting.setdefault("reference", False)
    return out


class _Rows:
    """The explicit rows and cones of one problem (all measurements active), for solver-independent metrics."""

    def __init__(self, problem):
        from .problems.rows import explicit_program

        self.problem = problem
        self.ep = ep = explicit_program(problem)
        self.delta = float(ep.delta)
        self.k = ep.k
        self.M = ep.cone_owner.shape[0]
        scales = [abs(ep.G).max() if ep.G.nnz else 0.0]
        if self.M:
            scales += [abs(ep.cone_A).max(), self.delta * abs(ep.cone_c).max()]
        self.scale = max(max(scales), 1e-300)
        self.res_rows = 2 * ep.k if problem.norm == "linf" else 0

    def flat_rows(self, row_dual: np.ndarray) -> np.ndarray:
        idx = self.ep.measurements
        parts = []
        if self.res_rows:
            parts.append(row_dual[idx, : self.res_rows].reshape(-1))
        if self.problem.has_depth:
            parts.append(row_dual[idx, self.res_rows : self.res_rows + 2].reshape(-1))
        return np.concatenate(parts) if parts else np.zeros(0)

    def primal_value(self, program: str, x: np.ndarray) -> float:
        ep = self.ep
        rows = ep.G @ x - ep.g if ep.G.shape[0] else np.zeros(0)
        cones = np.zeros(0)
        if self.M:
            num = (ep.cone_A @ x + ep.cone_b).reshape(self.M, self.k)
            cones = np.linalg.norm(num, axis=1) - self.delta * (ep.cone_c @ x + ep.cone_d)
        if program == "l1":
            return float(np.sum(np.maximum(rows, 0.0)) + np.sum(np.maximum(cones, 0.0)))
        return float(max(0.0, np.max(rows, initial=-np.inf), np.max(cones, initial=-np.inf)))

    def dual_metrics(self, program: str, sol) -> tuple[float, float]:
        """``(dual_residual, dual_value)`` of a solution's duals (see the module docstring)."""
        ep = self.ep
        y = self.flat_rows(np.asarray(sol.row_dual, float))
        if self.M:
            z = np.asarray(sol.cone_z, float)[ep.cone_owner]
            w = np.asarray(sol.cone_w, float)[ep.cone_owner].reshape(self.M, self.k)
        else:
            z, w = np.zeros(0), np.zeros((0, self.k))
        e = -(ep.G.T @ y) if y.size else np.zeros(ep.n)
        if self.M:
            e = e + ep.cone_A.T @ w.reshape(-1) + self.delta * (ep.cone_c.T @ z)
        mass = float(np.sum(np.abs(y)) + np.sum(np.abs(z)))
        equality = float(np.abs(e).max(initial=0.0)) / (self.scale * (1.0 + mass))
        violation = max(0.0, -float(np.min(y, initial=0.0)), -float(np.min(z, initial=0.0)))
        if self.M:
            violation = max(violation, float(np.max(np.linalg.norm(w, axis=1) - z, initial=0.0)))
        if program == "l1":
            violation = max(violation, float(np.max(y, initial=0.0)) - 1.0, float(np.max(z, initial=0.0)) - 1.0)
        else:
            violation = max(violation, float(np.sum(y) + np.sum(z)) - 1.0)
        kappa = float(ep.g @ y) if y.size else 0.0
        if self.M:
            kappa += float(ep.cone_b @ w.reshape(-1) + self.delta * (ep.cone_d @ z))
        return max(equality, violation), -kappa


def _removed(problem, sol, slack_tol: float = SLACK_TOL) -> np.ndarray:
    mask = np.asarray(problem.mask, bool)
    return mask & (np.asarray(sol.measurement_slack) > slack_tol * float(problem.delta))


def _support(problem, sol, rows_per_measurement: int):
    """Algorithm 1's certified support of a feasibility solution: ``(support, certified, note)``."""
    from .algorithms.support import certified_support

    mask = np.asarray(problem.mask, bool)
    if sol.value <= 1e-9 * float(problem.delta):
        return np.zeros_like(mask), False, "s* = 0: no outlier to remove"
    mass = np.asarray(sol.measurement_dual) * mask
    first = mask & (mass > DUAL_TOL * mass.sum())
    if first.sum() * rows_per_measurement * problem.n > CERTIFY_MAX_ENTRIES:
        return first, False, f"support of {int(first.sum())} measurements too large to certify densely"
    support, certificate = certified_support(problem, sol, mask.copy(), DUAL_TOL)
    if certificate is None:
        return support, False, "no positive dual"
    return support, bool(certificate.valid), certificate.message


def _solve(setting: dict, problem, program: str, quiet: bool, repeats: int = 1):
    """``(solution, seconds)``: the minimum wall time over up to ``repeats`` identical solves (repeated only
    while a solve takes under ``REPEAT_BELOW_S``; the solvers are deterministic, the last solution is kept)."""
    best = float("inf")
    with _fd1_to_stderr(quiet):
        for _ in range(max(1, repeats)):
            start = time.perf_counter()
            sol = setting["backend"].solve(problem, program)
            seconds = time.perf_counter() - start
            best = min(best, seconds)
            if seconds >= REPEAT_BELOW_S:
                break
    return sol, best


# ------------------------------------------------------------------------------------------------------------
# the study


def _validate(args) -> tuple[list[str], list[str]]:
    families = getattr(args, "families", None)
    dinosaur = getattr(args, "dinosaur", None)
    if families is None:
        families = list(DEFAULT_FAMILIES) + (["dinosaur-lp"] if dinosaur else [])
    families = list(dict.fromkeys(families))
    for family in families:
        if family not in FAMILIES:
            raise UsageError(f"--families: unknown family {family!r} (choose from {', '.join(FAMILIES)})")
    if "dinosaur-lp" in families:
        if not dinosaur:
            raise UsageError("--families dinosaur-lp needs --dinosaur DIR (the folder with viff.xy and dino_Ps.mat)")
        for name in ("viff.xy", "dino_Ps.mat"):
            if not (Path(dinosaur) / name).is_file():
                raise UsageError(f"--dinosaur {dinosaur}: no {name} there")
    programs = list(dict.fromkeys(getattr(args, "programs", PROGRAMS) or PROGRAMS))
    for program in programs:
        if program not in PROGRAMS:
            raise UsageError(f"--programs: unknown program {program!r} (choose from {', '.join(PROGRAMS)})")
    for name in ("reps", "points", "cameras", "repeats"):
        value = getattr(args, name)
        if not isinstance(value, (int, np.integer)) or value < 1:
            raise UsageError(f"--{name} must be a positive integer, got {value!r}")
    if any(f.startswith("homography") for f in families) and args.points < 9:
        raise UsageError(f"--points must be at least 9 for a homography, got {args.points}")
    if any(f.startswith("triangulation") for f in families) and args.cameras < 4:
        raise UsageError(f"--cameras must be at least 4 for a triangulation, got {args.cameras}")
    if not args.tols or any(not (0 < t < 1) for t in args.tols):
        raise UsageError(f"--tols must be tolerances in (0, 1), got {args.tols!r}")
    if not args.budgets or any(int(b) < 1 for b in args.budgets):
        raise UsageError(f"--budgets must be positive integers, got {args.budgets!r}")
    if not (math.isfinite(args.delta) and args.delta > 0):
        raise UsageError(f"--delta must be a positive number, got {args.delta!r}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    return families, programs


def _missing_dependencies(families) -> list[str]:
    needed = ["cvxpy", "highspy", "clarabel"] if any(not f.startswith("dinosaur") for f in families) else ["highspy"]
    return [name for name in needed if importlib.util.find_spec(name) is None]


def _record_head(family, seed, rep, program, setting, problem) -> dict:
    """The fields that name a solve (family, seed, repetition, program, solver setting, problem size)."""
    return dict(
        family=family,
        seed=seed,
        rep=rep,
        program=program,
        curve=setting["curve"],
        label=setting["label"],
        kind=setting["kind"],
        reference=bool(setting["reference"]),
        tol=setting["tol"],
        max_iterations=setting["max_iterations"],
        polish=setting["polish"],
        m=int(problem.num_measurements),
        n=int(problem.n),
    )


def _record(family, seed, rep, program, setting, problem, rows, sol, seconds, ref) -> dict:
    """Metrics of one solve against the reference solve ``ref`` (a record of the same problem, or None)."""
    x = np.asarray(sol.x, float)
    finite = bool(np.all(np.isfinite(x)))
    P = rows.primal_value(program, x) if finite else float("nan")
    dual_residual, D = rows.dual_metrics(program, sol)
    value = float(sol.value)
    rec = _record_head(family, seed, rep, program, setting, problem)
    rec.update(
        seconds=float(seconds),
        solver_seconds=float(sol.seconds),
        iterations=int(sol.iterations),
        status=sol.status.name,
        message=str(sol.message)[:200],
        value=value,
        primal_value=P,
        primal_residual=max(0.0, P - value) / (1.0 + abs(value)) if math.isfinite(value) else float("nan"),
        dual_residual=dual_residual,
        dual_value=D,
        self_gap=(P - D) / (1.0 + abs(P) + abs(D)),
    )
    if program == "l1":
        none = np.zeros(problem.num_measurements, bool)
        removed = _removed(problem, sol) if finite else none
        rec.update(
            n_removed=int(removed.sum()),
            _set=removed,
            _loose=_removed(problem, sol, LOOSE_SLACK_TOL) if finite else none,
        )
        if finite:
            from .solvers.certificates import certify_feasible

            rec["kept_certified"] = bool(certify_feasible(problem, ~removed, x).valid)
    else:
        r = rows.res_rows + (2 if problem.has_depth else 0)
        support, certified, note = (
            _support(problem, sol, r) if finite else (np.zeros(problem.num_measurements, bool), False, "non-finite x")
        )
        rec.update(
            support_size=int(support.sum()),
            support_le_n1=bool(support.sum() <= problem.n + 1),
            certified=bool(certified),
            certificate_note=note,
            _set=support,
        )
    if ref is None:
        rec.update(ref_value=P, rel_gap=0.0, objective_diff=0.0, jaccard=1.0)
    else:
        rec.update(
            ref_value=ref["primal_value"],
            objective_diff=P - ref["primal_value"],
            rel_gap=abs(P - ref["primal_value"]) / (1.0 + abs(ref["primal_value"])),
            jaccard=_jaccard(rec["_set"], ref["_set"]),
        )
    if program == "l1":
        rec["ref_n_removed"] = int(ref["_set"].sum()) if ref is not None else rec["n_removed"]
        rec["jaccard_loose"] = _jaccard(rec["_loose"], ref["_loose"]) if ref is not None else 1.0
        # Agreement: the same removed set at both thresholds, or the same one at 1e-4 delta with an objective no
        # worse than the reference's (the difference below 1e-4 delta is then the reference's own rounding).
        rec["agrees"] = bool(rec["jaccard_loose"] == 1.0 and (rec["jaccard"] == 1.0 or rec["objective_diff"] <= 0.0))
    else:
        rec["agrees"] = bool(rec["certified"])
    return rec


def _failure_record(family, seed, rep, program, setting, problem, error) -> dict:
    return dict(
        _record_head(family, seed, rep, program, setting, problem),
        seconds=float("nan"),
        status="EXCEPTION",
        message=f"{type(error).__name__}: {error}"[:200],
        jaccard=float("nan"),
        rel_gap=float("nan"),
    )


def _warm_up(problem, programs, settings, quiet) -> None:
    """Compile every jitted path on ``problem`` and run each exact solver once (untimed)."""
    from .solvers.backend import PDHGBackend

    check = PDHGBackend().check_every
    warm = [PDHGBackend(max_iterations=check, polish=False), PDHGBackend(max_iterations=check)]
    warm += [s["backend"] for s in settings if s["kind"] == "exact"]
    for program in programs:
        for backend in warm:
            with contextlib.suppress(Exception), _fd1_to_stderr(quiet):
                backend.solve(problem, program)


def _run_family(args, family, programs, records) -> None:
    problems = _build_problems(args, family)
    settings = _settings(args, family)
    problem0 = problems[0][1]
    _log(
        args,
        f"{family}: {len(problems)} problem(s), m = {problem0.num_measurements} measurements, "
        f"n = {problem0.n} unknowns, {len(settings)} settings x {len(programs)} programs",
    )
    t0 = time.perf_counter()
    _warm_up(problem0, programs, settings, args.quiet)
    _log(args, f"  warm-up (JAX compilation, solver imports) {time.perf_counter() - t0:.1f} s")
    reference = next(s for s in settings if s["reference"])
    others = [s for s in settings if not s["reference"]]
    for rep, (seed, problem) in enumerate(problems):
        rows = _Rows(problem)
        for program in programs:
            t_start = time.perf_counter()
            try:
                sol, seconds = _solve(reference, problem, program, args.quiet, args.repeats)
                ref = _record(family, seed, rep, program, reference, problem, rows, sol, seconds, None)
            except Exception as error:  # noqa: BLE001 - a failed reference skips this problem, not the study
                records.append(_failure_record(family, seed, rep, program, reference, problem, error))
                _log(args, f"  {family} rep {rep} {program}: reference failed: {error}")
                continue
            records.append(ref)
            for setting in others:
                try:
                    sol, seconds = _solve(setting, problem, program, args.quiet, args.repeats)
                    records.append(_record(family, seed, rep, program, setting, problem, rows, sol, seconds, ref))
                except Exception as error:  # noqa: BLE001 - record the failure and go on
                    records.append(_failure_record(family, seed, rep, program, setting, problem, error))
            mine = [r for r in records if r["family"] == family and r["rep"] == rep and r["program"] == program]
            polished = next((r for r in mine if r["curve"] == CURVE_POLISHED), None)
            _log(
                args,
                f"  {family} rep {rep + 1}/{len(problems)} {program}: reference {reference['label']} "
                f"{ref['seconds'] * 1e3:.0f} ms; polished PDHG jaccard {_fmt(polished and polished['jaccard'])}"
                f", gap {_fmt(polished and polished['rel_gap'], '.1e')}; "
                f"{time.perf_counter() - t_start:.1f} s for {len(settings)} solves",
            )


def _summarise(records) -> list[dict]:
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
            polish=recs[0]["polish"],
            problems=len(recs),
            failures=len(recs) - len(ok),
            seconds_median=_median([r["seconds"] for r in ok]),
            agrees_fraction=_mean([r["agrees"] for r in ok]) if ok else float("nan"),
            below_reference_fraction=_mean([r["objective_diff"] < 0.0 for r in ok]) if ok else float("nan"),
            objective_diff_median=_median([r["objective_diff"] for r in ok]),
            seconds_mean=_mean([r["seconds"] for r in ok]),
            iterations_median=_median([r["iterations"] for r in ok]),
            optimal_fraction=_mean([r["status"] == "OPTIMAL" for r in ok]) if ok else float("nan"),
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


def _statements(summary) -> list[dict]:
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
        for scope, cands in (("pdhg", pdhg), ("raw pdhg", [r for r in pdhg if not r["polish"]])):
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
        within = [r for r in pdhg if not r["polish"] and r["seconds_median"] <= t_exact]
        if within:
            best = max(within, key=lambda r: (r["agreement"], -r["rel_gap_median"]))
            parts.append(
                f"within the exact solver's time raw pdhg reaches agreement {best['agreement']:.3f} "
                f"(median gap {best['rel_gap_median']:.1e}, {best['label']})"
            )
        else:
            parts.append("no raw pdhg setting is as fast as the exact solver")
        polished = next((r for r in pdhg if r["polish"]), None)
        if program == "l1" and polished and polished["jaccard_min"] < 1 and polished["below_reference_fraction"] > 0:
            parts.append(
                f"note: polished pdhg's objective is below the reference's on "
                f"{polished['below_reference_fraction']:.0%} of problems and its strict Jaccard is "
                f"{polished['jaccard_mean']:.3f} ({polished['jaccard_loose_mean']:.3f} ignoring slacks below "
                f"{LOOSE_SLACK_TOL:g} delta): the reference's removed set carries its own rounding"
            )
        if verdicts.get("raw pdhg"):
            head = "first-order WINS (raw PDHG alone)"
        elif verdicts.get("pdhg"):
            head = "first-order WINS only with the exact finish (polished PDHG)"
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


def _overall(statements) -> str:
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


# ------------------------------------------------------------------------------------------------------------
# output


_TABLE_COLUMNS = (
    ("setting", lambda r: r["label"]),
    ("ms", lambda r: _fmt(r["seconds_median"] * 1e3, ".1f")),
    ("iters", lambda r: _fmt(r["iterations_median"], ".0f") if r["kind"] == "pdhg" else "-"),
    ("agree", lambda r: _fmt(r["agreement"], ".3f")),
    ("J min", lambda r: _fmt(r["jaccard_min"], ".3f")),
    ("J loose", lambda r: _fmt(r.get("jaccard_loose_mean"), ".3f")),
    ("agrees", lambda r: _fmt(r["agrees_fraction"], ".2f")),
    ("obj<ref", lambda r: _fmt(r["below_reference_fraction"], ".2f")),
    ("gap med", lambda r: _fmt(r["rel_gap_median"], ".1e")),
    ("gap max", lambda r: _fmt(r["rel_gap_max"], ".1e")),
    ("p.res", lambda r: _fmt(r["primal_residual_max"], ".0e")),
    ("d.res med", lambda r: _fmt(r["dual_residual_median"], ".0e")),
    ("own gap", lambda r: _fmt(r["self_gap_median"], ".0e")),
    (
        "extra",
        lambda r: (
            f"removed {_fmt(r['n_removed_mean'], '.1f')}/{_fmt(r['ref_n_removed_mean'], '.1f')}"
            if r["program"] == "l1"
            else f"support {_fmt(r['support_size_mean'], '.1f')}, <=n+1 {_fmt(r['support_le_n1_fraction'], '.2f')}"
        ),
    ),
)


def _table_lines(summary, markdown: bool) -> list[str]:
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


def _write_outputs(args, out: Path, payload: dict, records, summary, statements) -> list[str]:
    out.mkdir(parents=True, exist_ok=True)
    (out / "accuracy.json").write_text(json.dumps(_json_ready(payload), indent=1, allow_nan=False) + "\n")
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
    plots = []
    if not getattr(args, "no_plots", False):
        plots = _plot(out, summary)
    md = [
        "# Accuracy: first-order (PDHG) vs exact solvers",
        "",
        f"Command: `{payload['command']}`",
        "",
        _config_text(payload),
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
    md += _table_lines(summary, markdown=True)
    md += [f"![{name}]({name})" for name in plots]
    (out / "accuracy.md").write_text("\n".join(md) + "\n")
    return written + ["accuracy.md"] + plots


def _config_text(payload) -> str:
    c = payload["config"]
    return (
        f"Families {', '.join(c['families'])}; programs {', '.join(c['programs'])}; {c['reps']} problem(s) per "
        f"synthetic family from seed {c['seed']}; delta {c['delta']:g} px; homographies {c['points']} points + 10% "
        f"outliers; triangulations {c['cameras']} cameras. Raw PDHG (polish=False): tolerances "
        f"{', '.join(f'{t:g}' for t in c['tols'])} at {max(c['budgets'])} iterations, and budgets "
        f"{', '.join(str(b) for b in c['budgets'])} at tol 0. Times: median over problems of the wall time of one "
        f"solve call (minimum of up to {c['repeats']} runs, repeated only under {c['repeat_below_s']:g} s), after "
        f"warm-up (JAX compilation excluded), on {payload['environment']['machine']}. Gap: "
        "|P(x) - P(x_ref)| / (1 + |P(x_ref)|)."
    )


def _plot(out: Path, summary) -> list[str]:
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
        CURVE_POLISHED: ("*", "C2"),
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


def _environment() -> dict:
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


def _command_text(args) -> str:
    parts = ["dualoutlier accuracy"]
    for name in ("reps", "seed", "out", "delta", "points", "cameras", "repeats"):
        parts.append(f"--{name} {getattr(args, name)}")
    if getattr(args, "families", None):
        parts.append("--families " + ",".join(args.families))
    parts.append("--programs " + ",".join(getattr(args, "programs", PROGRAMS)))
    parts.append("--tols " + ",".join(f"{t:g}" for t in args.tols))
    parts.append("--budgets " + ",".join(str(b) for b in args.budgets))
    if getattr(args, "dinosaur", None):
        parts.append(f"--dinosaur {args.dinosaur}")
    if getattr(args, "no_plots", False):
        parts.append("--no-plots")
    if getattr(args, "quiet", False):
        parts.append("--quiet")
    return " ".join(parts)


def run(args) -> int:
    """Run the study described by ``args`` (see :func:`add_arguments`); returns the exit code."""
    defaults = argparse.ArgumentParser(add_help=False)
    add_arguments(defaults)
    for action in defaults._actions:  # fill options the caller's parser did not define
        if action.dest != "help" and not hasattr(args, action.dest):
            setattr(args, action.dest, action.default)
    try:
        families, programs = _validate(args)
    except UsageError as error:
        print(f"{PROG}: error: accuracy: {error}", file=sys.stderr, flush=True)
        return EXIT_USAGE
    missing = _missing_dependencies(families)
    if missing:
        print(
            f"{PROG}: error: accuracy needs {', '.join(missing)} (the exact solvers): "
            "pip install 'dualoutlier_jax[bench]'",
            file=sys.stderr,
            flush=True,
        )
        return EXIT_MISSING_DEPENDENCY
    started = time.perf_counter()
    records: list[dict] = []
    try:
        for family in families:
            _run_family(args, family, programs, records)
    except (OSError, ValueError) as error:
        print(f"{PROG}: error: accuracy: {' '.join(str(error).split())}", file=sys.stderr, flush=True)
        return EXIT_FAILED
    summary = _summarise(records)
    statements = _statements(summary)
    overall = _overall(statements)
    payload = dict(
        command=_command_text(args),
        config=dict(
            families=families,
            programs=programs,
            reps=args.reps,
            seed=args.seed,
            delta=args.delta,
            points=args.points,
            cameras=args.cameras,
            tols=list(args.tols),
            budgets=list(args.budgets),
            repeats=args.repeats,
            repeat_below_s=REPEAT_BELOW_S,
            dinosaur=args.dinosaur,
            gap_tol=GAP_TOL,
            slack_tol=SLACK_TOL,
            dual_tol=DUAL_TOL,
        ),
        environment=_environment(),
        seconds_total=time.perf_counter() - started,
        statements=statements,
        overall=overall,
        summary=summary,
        records=[{k: v for k, v in rec.items() if not k.startswith("_")} for rec in records],
    )
    out = Path(args.out)
    try:
        written = _write_outputs(args, out, payload, records, summary, statements)
    except OSError as error:
        print(f"{PROG}: error: accuracy: cannot write {out}: {error.strerror or error}", file=sys.stderr, flush=True)
        return EXIT_FAILED
    print("\n".join(_table_lines(summary, markdown=False)))
    print("Where first-order wins and where it does not:")
    for statement in statements:
        print(f"- {statement['text']}")
    print(overall)
    _log(args, f"wrote {', '.join(str(out / name) for name in written)} in {time.perf_counter() - started:.1f} s")
    return EXIT_OK
