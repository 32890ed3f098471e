"""The deliberate bugs of issue 33 (item 5), and the tests that kill them.

Each mutation is one exact text replacement in one library file (``1``-``10``: issue 33's; ``c1``-``c17``: the stages
issue 32 added, which have no older tests; ``s1``-``s7``: the 2026-12-25 session's; ``q1``-``q8``: issue 35's cone
interior point; ``r1``-``r9``: issue 32's step 5 choice, the re-admission from a stalled Algorithm 2, the tracks'
least squares and the one depth tolerance). ``python experiments/mutations.py`` applies each in turn, runs its
killing tests (``--old``: the area's older tests instead, which it survived), reverts the file with ``git checkout --
FILE`` and prints a Markdown table of the outcomes.
``apply N`` applies mutation ``N`` and leaves it (revert with ``git checkout -- FILE``); ``list`` prints the table of
mutations. Run from the repository root, with a clean working tree for the mutated files
(the script refuses a file with local changes).

Results: experiments/results/mutations/README.md.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parent.parent


class Mutation(NamedTuple):
    name: str
    path: str
    old: str
    new: str
    kill: tuple[str, ...]  # the tests written to kill it
    area: tuple[str, ...]  # the older tests of its area, which it survived


_STAGES = "tests/test_l1_stages.py"
_FINISH = "tests/test_finish_stages.py"
_ALG1 = "tests/test_iterated_dual_stages.py"
_READMIT = "tests/test_readmit_stages.py"
_RCS = "tests/test_rcs_stages.py"
_DEPTH = "tests/test_certify.py::test_depth_tolerance_is_one_rule_on_the_host_in_a_trace_and_in_the_readmission"
_CHOICE = "tests/test_readmit_least_squares.py::test_choice_by_cost_lowers_costs_and_catches_near_mismatches"

MUTATIONS = (
    Mutation(
        "1: dj.l1's derivative rule given the frozen problem",
        "dualoutlier_jax/algorithms/l1.py",
        "l1_derivatives(problem, weights, sol, smoothing)",
        "l1_derivatives(frozen, weights, sol, smoothing)",
        (_STAGES,),
        ("tests/test_traced.py", "tests/test_gradients.py", "tests/test_readme.py"),
    ),
    Mutation(
        "2: dj.l1(smoothing=eps) with the exact derivatives",
        "dualoutlier_jax/diff/derivatives.py",
        "    if smoothing > 0:",
        "    if smoothing < 0:",
        (_STAGES,),
        ("tests/test_traced.py", "tests/test_gradients.py", "tests/test_readme.py"),
    ),
    Mutation(
        "3: compiled vertex finish's bound s >= L sign-flipped",
        "dualoutlier_jax/solvers/finish/compiled_lp.py",
        "rhs = jnp.concatenate([g, -lower[None]])",
        "rhs = jnp.concatenate([g, lower[None]])",
        (_FINISH,),
        ("tests/test_vertex.py", "tests/test_finish.py"),
    ),
    Mutation(
        "4: traced Algorithm 1 never sets certificate_failed",
        "dualoutlier_jax/algorithms/iterated_dual.py",
        "RESULTS.where(unproved, RESULTS.certificate_failed, RESULTS.certified)",
        "RESULTS.where(unproved, RESULTS.certified, RESULTS.certified)",
        (_ALG1 + "::test_a_removal_without_a_valid_certificate_ends_certificate_failed",),
        ("tests/test_traced.py", "tests/test_core_algorithms.py", "tests/test_certify.py"),
    ),
    Mutation(
        "5: support rule tries its smaller dual levels in the wrong order",
        "dualoutlier_jax/algorithms/checks.py",
        "for level in reversed(levels[1:]):",
        "for level in levels[1:]:",
        (_ALG1 + "::test_support_takes_the_largest_smaller_level_that_certifies",),
        ("tests/test_traced.py", "tests/test_core_algorithms.py", "tests/test_certify.py"),
    ),
    Mutation(
        "6: traced kept-set check 1000x looser than rtol",
        "dualoutlier_jax/algorithms/checks.py",
        "max_res <= problem.delta_user * (1.0 + rtol)",
        "max_res <= problem.delta_user * (1.0 + 1000 * rtol)",
        (_ALG1 + "::test_kept_set_check_is_tight_at_rtol",),
        ("tests/test_traced.py", "tests/test_core_algorithms.py", "tests/test_certify.py"),
    ),
    Mutation(
        "7a: joint track program built without its depth rows",
        "dualoutlier_jax/sfm/tracks.py",
        "depth_lower=take(tracks.depth_lower) if problem.has_depth else None,\n"
        "        depth_upper=take(tracks.depth_upper) if problem.has_depth else None,",
        "depth_lower=None,\n        depth_upper=None,",
        (_READMIT,),
        ("tests/test_precise_removal.py",),
    ),
    Mutation(
        "7b: traced track programs built without their depth rows",
        "dualoutlier_jax/sfm/tracks.py",
        '        has_depth=problem.has_depth,\n        kind="track",',
        '        has_depth=False,\n        kind="track",',
        (_READMIT,),
        ("tests/test_precise_removal.py",),
    ),
    Mutation(
        "8: readmit.rescaled's gauge quadrupled",
        "dualoutlier_jax/sfm/readmit.py",
        "return factor * x, factor",
        "return 4 * factor * x, 4 * factor",
        (_READMIT,),
        ("tests/test_precise_removal.py",),
    ),
    Mutation(
        "9: refit weighted by 1/depth, not 1/depth^2",
        "dualoutlier_jax/sfm/track_fits.py",
        "w / np.where(den > 0, den, 1.0) ** 2",
        "w / np.where(den > 0, den, 1.0)",
        (_READMIT,),
        ("tests/test_precise_removal.py",),
    ),
    Mutation(
        "10: rcs cautious pass without its neighbourhood test",
        "dualoutlier_jax/solvers/rcs_ipm.py",
        "return low >= CAUTIOUS_NEIGHBOURHOOD * mean",
        "return jnp.ones((), bool)",
        (_RCS,),
        ("tests/test_rcs.py",),
    ),
    # Issue 32's new stages (COLMAP reader and writer, pair seeds, the least-squares criterion): no older tests.
    Mutation(
        "c1: reader: observations not undistorted",
        "dualoutlier_jax/io/colmap.py",
        "    if name in PINHOLE_MODELS or len(xy) == 0:",
        "    if True:",
        ("tests/test_colmap.py::test_distorted_observations_are_undistorted",),
        (),
    ),
    Mutation(
        "c2: reader: K left out of the cameras",
        "dualoutlier_jax/io/colmap.py",
        "cameras.append(K @ poses[-1])",
        "cameras.append(poses[-1])",
        ("tests/test_colmap.py::test_read_matches_the_model",),
        (),
    ),
    Mutation(
        "c3: writer: removed observations not deleted",
        "dualoutlier_jax/io/colmap.py",
        "            rec.delete_observation(image_id, int(model.point2D_idx[k]))\n",
        "            pass\n",
        ("tests/test_colmap.py::test_round_trip_keeps_the_kept_and_drops_the_removed",),
        (),
    ),
    Mutation(
        "c4: writer: whole point deleted instead of the observation",
        "dualoutlier_jax/io/colmap.py",
        "            rec.delete_observation(image_id, int(model.point2D_idx[k]))\n",
        "            rec.delete_point3D(point3D_id)\n",
        ("tests/test_colmap.py::test_round_trip_keeps_the_kept_and_drops_the_removed",),
        (),
    ),
    Mutation(
        "c5: alignment: no scale (s = 1)",
        "dualoutlier_jax/io/colmap.py",
        "    s = float(np.sum(new_c * old_c)) / denominator if denominator > 0 else 0.0",
        "    s = 1.0",
        ("tests/test_colmap.py::test_alignment_restores_the_model_frame",),
        (),
    ),
    Mutation(
        "c6: clean_model: nothing deleted beyond delta",
        "dualoutlier_jax/io/colmap.py",
        "    over = inliers & ~(errors <= delta)",
        "    over = inliers & False",
        ("tests/test_colmap.py::test_clean_model_deletes_what_reprojects_beyond_delta",),
        (),
    ),
    Mutation(
        "c7: clean_model: readmit ignored",
        "dualoutlier_jax/io/colmap.py",
        "    readmitted = ~inliers & (errors <= delta) if readmit else np.zeros_like(inliers)",
        "    readmitted = np.zeros_like(inliers)",
        ("tests/test_colmap.py::test_clean_model_readmits_what_reprojects_within_delta",),
        (),
    ),
    Mutation(
        "c8: deleted_with_point: a track of one kept counts as kept",
        "dualoutlier_jax/io/colmap.py",
        "    gone = (lost > 0) & (track - lost < 2)",
        "    gone = (lost > 0) & (track - lost < 1)",
        ("tests/test_colmap.py::test_round_trip_keeps_the_kept_and_drops_the_removed",),
        (),
    ),
    Mutation(
        "c9: pair seeds never adopted",
        "dualoutlier_jax/sfm/track_fits.py",
        "        better = new < low\n",
        "        better = new < -np.inf\n",
        ("tests/test_readmit_least_squares.py::test_pair_seeds_find_the_largest_consistent_pair_fit",),
        (),
    ),
    Mutation(
        "c10: pair slots: i == j",
        "dualoutlier_jax/sfm/track_fits.py",
        "        i, j = np.triu_indices(width, k=1)",
        "        i, j = np.triu_indices(width, k=0)",
        ("tests/test_readmit_least_squares.py::test_pair_slots_enumerate_or_sample_pairs",),
        (),
    ),
    Mutation(
        "c11: least squares: rotations not held",
        "dualoutlier_jax/refine/structure.py",
        "        free[:, :3] = 0.0",
        "        pass",
        ("tests/test_readmit_least_squares.py::test_fixed_rotations_bundle_adjustment_is_the_least_squares_optimum",),
        (),
    ),
    Mutation(
        "c12: refine: weights ignored",
        "dualoutlier_jax/refine/structure.py",
        "        weight = weight * weights",
        "        weight = weight * 1.0",
        ("tests/test_readmit_least_squares.py::test_bundle_adjustment_weights_are_scipys_weighted_least_squares",),
        (),
    ),
    Mutation(
        "c13: refine: unused rows multiplied, not masked",
        "dualoutlier_jax/refine/structure.py",
        "    return jnp.where(w[:, None] > 0, _obs_residuals(theta[cam], X[pt], M0[cam], t0[cam], uv) * w[:, None], 0.0)",  # noqa: E501
        "    return _obs_residuals(theta[cam], X[pt], M0[cam], t0[cam], uv) * w[:, None]",
        ("tests/test_readmit_least_squares.py::test_bundle_adjustment_weights_equal_the_sliced_observations",),
        (),
    ),
    Mutation(
        "c14: robust weights inverted",
        "dualoutlier_jax/sfm/readmit.py",
        "weights = 1.0 / (1.0 + (error / scale) ** 2)",
        "weights = (1.0 + (np.where(np.isfinite(error), error, 0.0) / scale) ** 2)",
        ("tests/test_readmit_least_squares.py::test_robust_round_is_iteratively_reweighted_least_squares",),
        (),
    ),
    Mutation(
        "c15: least-squares stage skipped",
        "dualoutlier_jax/sfm/readmit.py",
        '    if settings.criterion == "least-squares":',
        "    if False:",
        ("tests/test_readmit_least_squares.py::test_least_squares_criterion_removes_near_mismatches",),
        (),
    ),
    Mutation(
        "c16: observations read back with the wrong sign",
        "dualoutlier_jax/problems/known_rotation.py",
        '[-np.einsum("nq,nq->n", A[:, r, :3] - Qo[:, r], q3)',
        '[np.einsum("nq,nq->n", A[:, r, :3] - Qo[:, r], q3)',
        ("tests/test_readmit_least_squares.py::test_observations_read_back_from_the_rows",),
        (),
    ),
    Mutation(
        "c17: least-squares round: consistent set not recomputed",
        "dualoutlier_jax/sfm/readmit.py",
        "    return fitted, consistent(problem, fitted, rtol), fit",
        "    return fitted, inliers, fit",
        ("tests/test_readmit_least_squares.py::test_least_squares_round_keeps_what_is_consistent_at_the_fit",),
        (),
    ),
    # This session's changes (issue 33 items 2-4, issue 34's buckets, one-source mends): no older tests either.
    Mutation(
        "s1: from_settings replaces an explicit value equal to the traced default",
        "dualoutlier_jax/solvers/backend.py",
        "        return cls(**{name: getattr(settings, name) for name in SHARED_SETTINGS}, **host)",
        "        values = {name: getattr(settings, name) for name in SHARED_SETTINGS}\n"
        "        values = {k: (None if v == PATH_DEFAULTS['traced'].get(k) else v) for k, v in values.items()}\n"
        "        return cls(**values, **host)",
        ("tests/test_pdhg.py::test_host_backend_keeps_its_own_defaults_unless_the_settings_name_others",),
        (),
    ),
    Mutation(
        "s2: the host backend skips the shared validation",
        "dualoutlier_jax/solvers/backend.py",
        '        check_fields("PDHGBackend", {name: getattr(self, name) for name in SHARED_SETTINGS})',
        "        pass",
        ("tests/test_pdhg.py::test_settings_validated_once_with_one_message_per_field",),
        (),
    ),
    Mutation(
        "s3: track_consistent measures at the wrong points",
        "dualoutlier_jax/sfm/readmit.py",
        "*_measured(joint, X.reshape(-1))",
        "*_measured(joint, 0.5 * X.reshape(-1))",
        ("tests/test_readmit_least_squares.py::test_track_consistent_is_consistent_at_the_points_put_into_x",),
        (),
    ),
    Mutation(
        "s4: COLMAP's reprojection error against the undistorted observations",
        "dualoutlier_jax/io/colmap.py",
        "np.linalg.norm(projected - model.xy[mine], axis=1)",
        "np.linalg.norm(projected - model.data.uv[mine], axis=1)",
        ("tests/test_colmap.py::test_reprojection_errors_are_colmaps_through_the_distortion",),
        (),
    ),
    Mutation(
        "s5: a non-certified outcome exits 0",
        "dualoutlier_jax/cli/report.py",
        "    (RESULTS.approximate, EXIT_NOT_CERTIFIED),",
        "    (RESULTS.approximate, EXIT_OK),",
        ("tests/test_status.py",),
        (),
    ),
    Mutation(
        "s6: buckets: a size pads below itself",
        "dualoutlier_jax/solvers/rcs.py",
        "    return -(-n // step) * step",
        "    return (n // step) * step",
        ("tests/test_rcs_buckets.py::test_bucket_rule",),
        (),
    ),
    Mutation(
        "s7: traced programs read the None default",
        "dualoutlier_jax/solvers/traced.py",
        '    settings = resolved(settings, "traced")\n',
        "",
        ("tests/test_vertex.py::test_traced_programs_finish_as_the_host_does",),
        (),
    ),
    Mutation(
        "q1: NT scaling wbar with J applied to the wrong point",
        "dualoutlier_jax/solvers/cones.py",
        "ybar[1] - zbar[1], ybar[2] - zbar[2]",
        "ybar[1] + zbar[1], ybar[2] + zbar[2]",
        ("tests/test_cones.py",),
        (),
    ),
    Mutation(
        "q2: cone step length twice the boundary's",
        "dualoutlier_jax/solvers/cones.py",
        "    return jnp.where(denominator > 0, c / jnp.where(denominator > 0, denominator, 1.0), jnp.inf)",
        "    return jnp.where(denominator > 0, 2 * c / jnp.where(denominator > 0, denominator, 1.0), jnp.inf)",
        ("tests/test_cones.py::test_max_step_reaches_the_boundary",),
        (),
    ),
    Mutation(
        "q3: Theta's bound factor M with the wrong sign",
        "dualoutlier_jax/solvers/cone_newton.py",
        "    return v - kappa * cones.dot(wt.q, v) * wt.q",
        "    return v + kappa * cones.dot(wt.q, v) * wt.q",
        ("tests/test_cones.py::test_newton_weights_are_the_inverse_of_the_scaled_barrier_and_its_factor",),
        (),
    ),
    Mutation(
        "q4: cones' complementarity target without its centring",
        "dualoutlier_jax/solvers/rcs_cones.py",
        "    r_cone = sigma_mu * inverse - lam_c",
        "    r_cone = -lam_c",
        ("tests/test_cones.py::test_complementarity_targets_are_the_scaled_centring_and_correction",),
        ("tests/test_rcs_socp.py",),
    ),
    Mutation(
        "q5: no whole-system refinement of the Newton direction",
        "dualoutlier_jax/solvers/rcs_cones.py",
        "NEWTON_REFINE_STEPS = 2  #",
        "NEWTON_REFINE_STEPS = 0  #",
        ("tests/test_rcs_socp.py::test_newton_direction_solves_the_linearised_equations",),
        (),
    ),
    Mutation(
        "q6: the cones' tails bounded by the weight too",
        "dualoutlier_jax/solvers/rcs_socp.py",
        "    bounded = live_rows & (np.arange(r) <= r - 3)[:, None] & l1",
        "    bounded = live_rows & (np.arange(r) <= r - 1)[:, None] & l1",
        ("tests/test_rcs_socp.py::test_standard_form_bounds_the_heads_of_l1_only",),
        ("tests/test_rcs_socp.py::test_programs_match_clarabel",),
    ),
    Mutation(
        "q7: the feasibility equation without the cone heads",
        "dualoutlier_jax/solvers/cone_newton.py",
        "    return jnp.asarray([1.0] * sizes.linear + [1.0, 0.0, 0.0], dtype)[:, None]",
        "    return jnp.asarray([1.0] * sizes.linear + [0.0, 0.0, 0.0], dtype)[:, None]",
        ("tests/test_rcs_socp.py::test_programs_match_clarabel",),
        (),
    ),
    # Issue 32's step 5 choice by Cauchy cost and the re-admission from a stalled Algorithm 2 (2026-12-25, later).
    Mutation(
        "r1: the choice's candidates not refined by the robust refit",
        "dualoutlier_jax/sfm/readmit.py",
        "    refine = lambda X: _robust_refit(problem, tracks, X, scale, settings.robust_steps, settings.rtol, joint)",
        "    refine = lambda X: X",
        (_CHOICE,),
        (),
    ),
    Mutation(
        "r2: the robust refit without Cauchy's weights",
        "dualoutlier_jax/sfm/track_fits.py",
        "np.where(np.isfinite(r), 1.0 / (1.0 + (np.minimum(r, 1e150) / scale) ** 2), 0.0)",
        "np.where(np.isfinite(r), 1.0, 0.0)",
        ("tests/test_readmit_least_squares.py::test_robust_refit_is_cauchy_weighted_least_squares",),
        (),
    ),
    Mutation(
        "r3: the Cauchy cost of r / s instead of (r / s)^2",
        "dualoutlier_jax/sfm/track_fits.py",
        "np.log1p((r / scale) ** 2)",
        "np.log1p(r / scale)",
        ("tests/test_readmit_least_squares.py::test_cauchy_cost_from_the_whole_problems_residuals",),
        (),
    ),
    Mutation(
        "r4: step 5's choice computed and dropped",
        "dualoutlier_jax/sfm/readmit.py",
        "            x = choose_by_cost(problem, x, settings)",
        "            choose_by_cost(problem, x, settings)",
        (_CHOICE,),
        (),
    ),
    Mutation(
        "r5: no re-admission after a solver that stopped short",
        "dualoutlier_jax/sfm/readmit.py",
        "    if first.status != RESULTS.solver_failed or x.shape",
        "    if True or x.shape",
        ("tests/test_readmit_least_squares.py::test_readmission_from_a_solver_that_stopped_short",),
        (),
    ),
    Mutation(
        "r6: the COLMAP model written from a failed removal",
        "dualoutlier_jax/cli/sfm.py",
        "    if model is not None and result.status == RESULTS.solver_failed:",
        "    if False:",
        ("tests/test_colmap.py::test_cli_writes_no_model_from_a_failed_removal",),
        (),
    ),
    Mutation(
        "r7: the tracks' least squares without the pseudo-inverse for the ill-conditioned",
        "dualoutlier_jax/sfm/track_fits.py",
        '    X[~direct] = -np.einsum("bqr,br->bq", np.linalg.pinv(M[~direct]), r[~direct])',
        "    X[~direct] = 0.0",
        ("tests/test_readmit_stages.py::test_track_least_squares_is_each_tracks_minimum_norm_least_squares",),
        (),
    ),
    Mutation(
        "r8: the depth tolerance's scale 1e6 at least",
        "dualoutlier_jax/solvers/certificates.py",
        "    return rtol * xp.max(xp.abs(xp.asarray(problem.depth_lower)), initial=1.0)",
        "    return rtol * xp.max(xp.abs(xp.asarray(problem.depth_lower)), initial=1e6)",
        (_DEPTH,),
        (),
    ),
    Mutation(
        "r9: the traced kept-set check's depth tolerance 1000x looser",
        "dualoutlier_jax/algorithms/checks.py",
        "depth_tolerance(problem, rtol, jnp)",
        "depth_tolerance(problem, 1000 * rtol, jnp)",
        (_DEPTH,),
        (),
    ),
    Mutation(
        "q8: the cones' w_i duals returned with the wrong sign",
        "dualoutlier_jax/solvers/rcs_socp.py",
        "    cones_part = (np.maximum(y[:, L], 0.0), y[:, L + 1 :], cone_slack)",
        "    cones_part = (np.maximum(y[:, L], 0.0), -y[:, L + 1 :], cone_slack)",
        ("tests/test_rcs_socp.py::test_programs_match_clarabel",),
        (),
    ),
)


def apply(mutation: Mutation) -> None:
    path = ROOT / mutation.path
    if subprocess.run(["git", "diff", "--quiet", "--", mutation.path], cwd=ROOT).returncode:
        raise SystemExit(f"{mutation.path} has local changes: commit or revert them first")
    text = path.read_text()
    if text.count(mutation.old) != 1:
        raise SystemExit(f"{mutation.path}: expected the text {mutation.old!r} once, found {text.count(mutation.old)}")
    path.write_text(text.replace(mutation.old, mutation.new))


def revert(mutation: Mutation) -> None:
    subprocess.run(["git", "checkout", "--", mutation.path], cwd=ROOT, check=True)


PYTEST = ("-m", "pytest", "-q", "-rf", "-o", "addopts=", "-p", "no:xdist", "-p", "no:cacheprovider")


def run_tests(tests, log=None) -> tuple[int, int, list[str]]:
    """``(failed + errors, passed, the failed tests' names)`` of ``tests`` on one process (``log``: a file for pytest's
    output as it runs)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    lines = []
    with open(log or os.devnull, "w") as sink:
        with subprocess.Popen(
            [sys.executable, *PYTEST, *tests], cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True
        ) as proc:
            for line in proc.stdout:
                sink.write(line)
                sink.flush()
                lines.append(line)
    last = lines[-1].strip() if lines else ""
    count = lambda word: int(m.group(1)) if (m := re.search(rf"(\d+) {word}", last)) else 0  # noqa: E731
    failed = [line.split()[1].split("::", 1)[1] for line in lines if line.startswith(("FAILED ", "ERROR "))]
    return count("failed") + count("error"), count("passed"), failed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("action", nargs="?", default="run", choices=("run", "apply", "list"))
    parser.add_argument("which", nargs="*", type=str, help="mutation numbers (e.g. 3 7a); default all")
    parser.add_argument("--old", action="store_true", help="run the area's older tests instead of the killing ones")
    parser.add_argument("--log", help="a directory for each run's pytest output")
    args = parser.parse_args()
    number = {m.name.split(":")[0]: m for m in MUTATIONS}
    chosen = [number[n] for n in args.which] if args.which else list(MUTATIONS)
    if args.action == "list":
        for m in chosen:
            print(f"| {m.name} | `{m.path}` | `{m.old}` -> `{m.new}` | {', '.join(m.kill)} |")
        return
    if args.action == "apply":
        if len(chosen) != 1:
            raise SystemExit("apply takes one mutation number")
        apply(chosen[0])
        print(f"applied {chosen[0].name}; revert: git checkout -- {chosen[0].path}")
        return
    print("| mutation | tests | failed | passed | failing |\n|---|---|---:|---:|---|")
    for m in chosen:
        tests = m.area if args.old else m.kill
        apply(m)
        try:
            log = None if args.log is None else Path(args.log) / (m.name.split(":")[0] + ".log")
            failed, passed, names = run_tests(tests, log)
        finally:
            revert(m)
        print(f"| {m.name} | {', '.join(tests)} | {failed} | {passed} | {', '.join(names)} |", flush=True)


if __name__ == "__main__":
    main()
