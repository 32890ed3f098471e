"""The accuracy study's solves: the problems of each family, the solver settings (raw PDHG sweeps,
finished PDHG, the exact solvers), one record per solve with its metrics against the reference."""

from __future__ import annotations

import contextlib
import math
import time
from pathlib import Path

import numpy as np

from ...io.output import fmt_spec, solver_output_to_stderr
from ...status import to_json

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

CURVE_TOL = "pdhg-raw (tol sweep)"

CURVE_BUDGET = "pdhg-raw (budget sweep)"

CURVE_FINISHED = "pdhg-finished (default)"

CURVE_ORDER = (CURVE_TOL, CURVE_BUDGET, CURVE_FINISHED, "highs-simplex", "highs-ipm", "clarabel")

_TIGHT_CLARABEL = (("tol_gap_abs", 1e-9), ("tol_gap_rel", 1e-9), ("tol_feas", 1e-9))

_HIGHS_TOLS = (("primal_feasibility_tolerance", 1e-10), ("dual_feasibility_tolerance", 1e-10))


def _jaccard(a: np.ndarray, b: np.ndarray) -> float:
    union = int(np.sum(a | b))
    return 1.0 if union == 0 else float(np.sum(a & b)) / union


def _build_problems(args, family: str) -> list[tuple[int, object]]:
    """``[(seed, problem)]`` of a family (seed -1 for the dinosaur)."""
    if family == "dinosaur-lp":
        from ...io.datasets import load_dinosaur
        from ...problems.known_rotation import known_rotation_problem

        folder = Path(args.dinosaur)
        data = load_dinosaur(folder / "viff.xy", folder / "dino_Ps.mat")
        problem = known_rotation_problem(data.cameras, data.cam_idx, data.point_idx, data.uv, args.delta)
        return [(-1, problem)]
    norm = "linf" if family.endswith("-lp") else "l2"
    out = []
    for rep in range(args.reps):
        seed = args.seed + rep
        if family.startswith("homography"):
            from ...problems.homography import homography_problem
            from ...synthetic import paper_homography_scene

            scene = paper_homography_scene(seed, num_points=args.points)
            out.append((seed, homography_problem(scene.src, scene.dst, args.delta, norm=norm)))
        else:
            from ...problems.triangulation import triangulation_problem
            from ...synthetic import triangulation_scene

            scene = triangulation_scene(seed, num_cameras=args.cameras)
            out.append((seed, triangulation_problem(scene.cameras, scene.points, args.delta, norm=norm)))
    return out


def _settings(args, family: str) -> list[dict]:
    """Every solver setting of a family: ``{"curve", "label", "backend", "kind", "reference", ...}``."""
    from ...reference.exact import ExactBackend
    from ...solvers.backend import PDHGBackend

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
                finish=False,
                backend=PDHGBackend(tol=tol, max_iterations=cap, finish=False),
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
                finish=False,
                backend=PDHGBackend(tol=0.0, max_iterations=budget, finish=False),
            )
        )
    default = PDHGBackend()
    out.append(
        dict(
            curve=CURVE_FINISHED,
            label="finished (default)",
            kind="pdhg",
            tol=default.tol,
            max_iterations=default.max_iterations,
            finish=True,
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
                finish=None,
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
        from ...problems.rows import explicit_program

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
    from ...algorithms.support import certified_support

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
    with solver_output_to_stderr(quiet):
        for _ in range(max(1, repeats)):
            start = time.perf_counter()
            sol = setting["backend"].solve(problem, program)
            seconds = time.perf_counter() - start
            best = min(best, seconds)
            if seconds >= REPEAT_BELOW_S:
                break
    return sol, best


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
        finish=setting["finish"],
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
        status=to_json(sol.status),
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
            from ...solvers.certificates import certify_feasible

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
    from ...solvers.backend import PDHGBackend

    check = PDHGBackend().check_every
    warm = [PDHGBackend(max_iterations=check, finish=False), PDHGBackend(max_iterations=check)]
    warm += [s["backend"] for s in settings if s["kind"] == "exact"]
    for program in programs:
        for backend in warm:
            with contextlib.suppress(Exception), solver_output_to_stderr(quiet):
                backend.solve(problem, program)


def run_family(args, family, programs, records, log=lambda message: None) -> None:
    """Solve every problem of ``family`` with every setting (the reference first) and append one record per
    solve to ``records``; ``args`` holds the study's settings (reps, seed, delta, points, cameras, tols,
    budgets, repeats, dinosaur, quiet); ``log`` receives one line per problem."""
    problems = _build_problems(args, family)
    settings = _settings(args, family)
    problem0 = problems[0][1]
    log(
        f"{family}: {len(problems)} problem(s), m = {problem0.num_measurements} measurements, "
        f"n = {problem0.n} unknowns, {len(settings)} settings x {len(programs)} programs",
    )
    t0 = time.perf_counter()
    _warm_up(problem0, programs, settings, args.quiet)
    log(f"  warm-up (JAX compilation, solver imports) {time.perf_counter() - t0:.1f} s")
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
                log(f"  {family} rep {rep} {program}: reference failed: {error}")
                continue
            records.append(ref)
            for setting in others:
                try:
                    sol, seconds = _solve(setting, problem, program, args.quiet, args.repeats)
                    records.append(_record(family, seed, rep, program, setting, problem, rows, sol, seconds, ref))
                except Exception as error:  # noqa: BLE001 - record the failure and go on
                    records.append(_failure_record(family, seed, rep, program, setting, problem, error))
            mine = [r for r in records if r["family"] == family and r["rep"] == rep and r["program"] == program]
            finished = next((r for r in mine if r["curve"] == CURVE_FINISHED), None)
            log(
                f"  {family} rep {rep + 1}/{len(problems)} {program}: reference {reference['label']} "
                f"{ref['seconds'] * 1e3:.0f} ms; finished PDHG jaccard {fmt_spec(finished and finished['jaccard'])}"
                f", gap {fmt_spec(finished and finished['rel_gap'], '.1e')}; "
                f"{time.perf_counter() - t_start:.1f} s for {len(settings)} solves",
            )
