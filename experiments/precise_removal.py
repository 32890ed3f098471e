"""Precise removal on known-rotation reconstructions with planted gross outliers (issue 22).

For each data set and planted fraction: ``plant_uniform_outliers`` replaces that share of the observations by pixels
uniform in the image; then Algorithm 2 (``l1``), ``l1-readmit`` (both on the sparse interior point ``ipm``, the
``sfm`` default when the study ran; since then ``sfm`` uses ``rcs`` from 100,000 observations, with the same removed
sets) and, where asked, Algorithm 1 (``iterated-dual`` on ``ipm`` or ``--alg1-backend rcs``, whose compile then
counts in its time, under a wall-time cap) run on the same
problem in the same process, one after another. Reported per run: planted-outlier recall, the share of the good
(not planted) observations removed, the time, the time relative to Algorithm 2 in the same run, the certificate
status, the RMS after bundle adjustment of the kept set (``pipeline.bundle_adjust_known_rotation``), and, for
Algorithm 2, the mechanism of its removals: how many good observations it removes through their depth rows (depth
below the lower bound at its ``x``) and how many sit in tracks that hold a planted outlier; for ``l1-readmit`` its
stages (re-admitted by the depth gauge, by the track re-solve and re-centring).

Data sets: ``seq20k`` = ``sequence_scene(0, 12 cameras, 3000 points)`` (21,022 observations), ``seq100k`` =
``sequence_scene(0, 24 cameras, 15000 points, arc 240 degrees)`` (about 105k), ``dino`` = the Oxford dinosaur
(16,432 observations; its own real outliers count as good here, so fraction 0 is run as its baseline).
delta 5 px, depth bounds [0.1, 100], planting seed 1.

``--reweight-rounds N`` adds ``l1-reweighted``: Algorithm 2 solved ``1 + N`` times, each time with the slacks
weighted by ``1 / depth`` at the previous solution (the issue's "slacks measured in pixels").
``--screen`` adds ``screen-l1``: the issue's per-track screen at the given cameras, before Algorithm 2
(:func:`track_screen`).
``--alg1-groups K ...`` runs Algorithm 1 once per ``K``, in ``K`` groups of tracks first
(:mod:`dualoutlier_jax.algorithms.groups`; 1, the default, is the paper's Algorithm 1).

Run (repository root): ``python experiments/precise_removal.py --sets seq20k dino`` (then ``--report`` to rebuild the
table and the plot from every ``results_*.json`` of ``--out``).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DELTA = 5.0


def load_set(name: str, data_dir: Path):
    """``(cameras, cam_idx, point_idx, uv, image_size)`` of a data set, before planting."""
    from dualoutlier_jax.io import load_dinosaur
    from dualoutlier_jax.synthetic import sequence_scene

    if name == "seq20k":
        s = sequence_scene(0, num_cameras=12, num_points=3000)
    elif name == "seq100k":
        s = sequence_scene(0, num_cameras=24, num_points=15000, arc_deg=240.0)
    elif name == "dino":
        d = load_dinosaur(data_dir / "viff.xy", data_dir / "dino_Ps.mat")
        return d, (720.0, 576.0)
    else:
        raise ValueError(name)
    return s, s.image_size


def mechanism(problem, scene, planted, result) -> dict:
    """How Algorithm 2 removed the good observations it removed (module docstring)."""
    from dualoutlier_jax.problems.fractional import denominators, depth_violations, residuals

    x = np.asarray(result.x)
    removed_good = ~result.inliers & ~planted
    depth_row = np.asarray(depth_violations(problem, x)) > 1e-6 * 0.1
    reproj = np.asarray(residuals(problem, x)) > DELTA * (1 + 1e-6)
    den = np.asarray(denominators(problem, x))
    in_outlier_track = (np.bincount(scene.point_idx, weights=planted) > 0)[scene.point_idx]
    lost = np.bincount(scene.point_idx, weights=result.inliers.astype(float)) == 0
    return {
        "good_removed": int(removed_good.sum()),
        "good_removed_depth_row": int((removed_good & depth_row).sum()),
        "good_removed_reprojection_only": int((removed_good & reproj & ~depth_row).sum()),
        "good_removed_in_outlier_tracks": int((removed_good & in_outlier_track).sum()),
        "good_in_outlier_tracks": int((~planted & in_outlier_track).sum()),
        "good_removed_in_clean_tracks": int((removed_good & ~in_outlier_track).sum()),
        "median_kept_depth": float(np.median(den[result.inliers])),
        "depth_lower_bound": 0.1,
        "points_losing_every_observation": int(lost.sum()),
    }


def rms_after_ba(scene, problem, result) -> tuple[float | None, float]:
    from dualoutlier_jax.pipeline import bundle_adjust_known_rotation
    from dualoutlier_jax.problems.known_rotation import decode_known_rotation

    if not result.inliers.any() or not np.all(np.isfinite(result.x)):
        return None, 0.0
    start = time.perf_counter()
    points, translations = (np.asarray(a) for a in decode_known_rotation(problem, result.x))
    refined = bundle_adjust_known_rotation(
        scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, points, translations, result.inliers
    )
    return float(refined.rms_after), time.perf_counter() - start


def l1_reweighted(problem, rounds: int):
    """Algorithm 2 with its slacks measured in pixels (issue 22's first candidate): the program solved again
    ``rounds`` times, each observation's slack weighted by ``1 / den`` at the previous solution's ``x`` (its depth,
    clipped to the depth bounds, weights normalised to mean 1); returns the last result and each round's removals."""
    from dualoutlier_jax.algorithms.entry import remove_outliers
    from dualoutlier_jax.problems.fractional import denominators

    result = remove_outliers(problem, "l1", "ipm")
    removed = [int(result.n_removed)]
    lower, upper = np.asarray(problem.depth_lower), np.asarray(problem.depth_upper)
    for _ in range(rounds):
        den = np.clip(np.asarray(denominators(problem, result.x)), np.maximum(lower, 1e-12), upper)
        weights = 1.0 / den
        result = remove_outliers(problem, "l1", "ipm", weights=weights / weights.mean())
        removed.append(int(result.n_removed))
    return result, removed


def given_camera_x(problem, cameras, point_idx) -> np.ndarray:
    """The known-rotation ``x`` of the given cameras' translations (points 0), its sign chosen so that the tracks'
    least-squares points (of their numerators, at those translations) lie in front of the cameras: ``x`` and ``-x``
    have the same residuals, and only one of them has positive depths."""
    from dualoutlier_jax.problems.known_rotation import known_rotation_x
    from dualoutlier_jax.sfm.track_fits import track_least_squares
    from dualoutlier_jax.sfm.tracks import track_batch

    num_points = int(problem.aux["num_points"])
    x = np.asarray(known_rotation_x(problem, np.zeros((num_points, 3)), np.asarray(cameras)[:, :, 3]))
    tracks = track_batch(problem, x, point_idx, np.arange(num_points))
    X = track_least_squares(tracks, tracks.mask.astype(np.float64))
    depth = (np.einsum("blq,bq->bl", tracks.c, X) + tracks.d)[tracks.mask]
    return x if np.median(depth) >= 0 else -x


def label(method: str, groups: int, noise: float) -> str:
    """The table's name of a run: the method, with its groups or its translation noise where set."""
    if groups > 1:
        return f"{method}, {groups} groups"
    return f"{method}, translations +{100 * noise:g}% noise" if noise else method


def noisy_translations(cameras, share: float, seed: int = 0) -> np.ndarray:
    """``cameras`` with Gaussian noise of ``share`` times the median translation entry added to ``P[:, :, 3]``."""
    cameras = np.array(cameras, dtype=np.float64)
    if share:
        scale = float(np.median(np.abs(cameras[:, :, 3])))
        cameras[:, :, 3] += share * scale * np.random.default_rng(seed).normal(size=cameras[:, :, 3].shape)
    return cameras


def track_screen(problem, cameras):
    """The issue's per-track screen: every track's triangulation at the given cameras (``cameras[:, :, 3]`` as the
    translations; the depth rows keep only ``depth >= 0``, the given cameras fixing the scale) by Algorithm 2, all
    tracks as one block-sparse program on ``ipm``; then Algorithm 2 on the survivors, and the final set every
    observation consistent at its ``x``, certified by ``certify_readmission`` (every kept observation consistent at
    that ``x``, every removed one not). Returns ``(stages, inliers, x, certified, message)``."""
    from dualoutlier_jax.algorithms.entry import remove_outliers
    from dualoutlier_jax.problems.fractional import with_mask
    from dualoutlier_jax.sfm.readmit import certify_readmission, consistent
    from dualoutlier_jax.sfm.tracks import joint_problem, track_batch
    from dualoutlier_jax.status import to_json

    point_idx = np.asarray(problem.cols)[:, 0] // 3
    num_points = int(problem.aux["num_points"])
    tracks = track_batch(problem, given_camera_x(problem, cameras, point_idx), point_idx, np.arange(num_points))
    upper = 1e3 * float(np.abs(tracks.d[tracks.mask]).max(initial=1.0))
    tracks = tracks._replace(
        depth_lower=np.zeros_like(tracks.depth_lower), depth_upper=np.full_like(tracks.depth_upper, upper)
    )
    screen = remove_outliers(joint_problem(problem, tracks), "l1", "ipm")
    row, slot = np.nonzero(tracks.mask)
    survivors = np.zeros(problem.num_measurements, bool)
    survivors[tracks.obs[row, slot][np.asarray(screen.inliers, bool)]] = True
    second = remove_outliers(with_mask(problem, survivors), "l1", "ipm")
    x = np.asarray(second.x, np.float64)
    inliers = consistent(problem, x)
    certified, _, message = certify_readmission(problem, inliers, x)
    stages = {"screen_removed": int((~survivors).sum()), "screen_status": to_json(screen.status)}
    stages.update(algorithm2_removed=int(survivors.sum() - np.sum(second.inliers)), algorithm2=to_json(second.status))
    return stages, inliers, x, certified and second.certified, message


def _screen_result(problem, stages, inliers, x, certified, message):
    """``track_screen``'s outcome as an :class:`~dualoutlier_jax.algorithms.result.OutlierRemovalResult`."""
    from dualoutlier_jax.algorithms.result import OutlierRemovalResult
    from dualoutlier_jax.solvers.certificates import certify_feasible
    from dualoutlier_jax.status import RESULTS

    feasibility = certify_feasible(problem, inliers, x)
    return OutlierRemovalResult(
        method="screen-l1",
        norm=problem.norm,
        backend="ipm",
        inliers=inliers,
        x=x,
        removed_per_iteration=[np.flatnonzero(np.asarray(problem.mask, bool) & ~inliers)],
        n_solves=2,
        max_inlier_residual=feasibility.max_residual,
        delta=feasibility.delta,
        status=RESULTS.certified if certified else RESULTS.not_certified,
        certificates=[],
        feasibility=feasibility,
        seconds=0.0,
        message=message,
        stages=stages,
    )


def run_one(name, fraction, args, data_dir) -> list[dict]:
    from dualoutlier_jax.algorithms.entry import remove_outliers
    from dualoutlier_jax.pipeline import TimeCappedBackend
    from dualoutlier_jax.problems.known_rotation import known_rotation_problem
    from dualoutlier_jax.sfm import l1_readmit
    from dualoutlier_jax.status import to_json
    from dualoutlier_jax.synthetic import plant_uniform_outliers

    base, image_size = load_set(name, data_dir)
    scene, planted = plant_uniform_outliers(base, fraction, seed=1, image_size=image_size)
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, DELTA)
    methods = [("l1", {}), ("l1-readmit", {})]
    methods += [("iterated-dual", {"groups": k}) for k in args.alg1_groups] if name in args.alg1_sets else []
    methods += [("l1-reweighted", {})] if args.reweight_rounds else []
    methods += [("screen-l1", {"noise": share}) for share in args.screen_noise] if args.screen else []
    rows, l1_seconds = [], None
    for method, options in methods:
        groups, noise = options.get("groups", 1), options.get("noise", 0.0)
        start = time.perf_counter()
        if method == "l1":
            result = remove_outliers(problem, "l1", "ipm")
        elif method == "l1-readmit":
            result = l1_readmit(problem, "ipm")
        elif method == "l1-reweighted":
            result, per_round = l1_reweighted(problem, args.reweight_rounds)
        elif method == "screen-l1":
            stages, inliers, x, certified, message = track_screen(problem, noisy_translations(scene.cameras, noise))
            result = _screen_result(problem, stages, inliers, x, certified, message)
        else:
            backend = TimeCappedBackend(args.alg1_backend, args.alg1_cap)
            result = remove_outliers(problem, "iterated-dual", backend, **({"groups": groups} if groups > 1 else {}))
        seconds = time.perf_counter() - start
        l1_seconds = seconds if method == "l1" else l1_seconds
        removed = ~np.asarray(result.inliers, bool)
        rms, ba_seconds = rms_after_ba(scene, problem, result) if len(planted) <= args.ba_max else (None, 0.0)
        row = {
            "set": name,
            "observations": int(len(planted)),
            "planted_fraction": fraction,
            "planted": int(planted.sum()),
            "method": label(method, groups, noise),
            "translation_noise": noise,
            "removed": int(removed.sum()),
            "recall": float(removed[planted].mean()) if planted.any() else None,
            "good_removed": int(removed[~planted].sum()),
            "good_removed_fraction": float(removed[~planted].mean()),
            "seconds": seconds,
            "time_vs_l1": seconds / l1_seconds,
            "status": to_json(result.status),
            "certified": bool(result.certified),
            "message": result.message,
            "programs": int(result.n_solves),
            "rms_after_ba": rms,
            "ba_seconds": ba_seconds,
        }
        if method == "l1":
            row["mechanism"] = mechanism(problem, scene, planted, result)
        if method in ("l1-readmit", "screen-l1"):
            row["stages"] = result.stages
        if method == "l1-reweighted":
            row["removed_per_round"], row["programs"] = per_round, len(per_round)
        if method == "iterated-dual":
            row["capped"] = bool(backend.capped)
            row["backend"] = args.alg1_backend
            row["groups"] = groups
            row["phases"] = result.stages.get("groups")
        print(json.dumps({k: v for k, v in row.items() if k not in ("message",)}), flush=True)
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    head = "| set | obs | planted | method | removed | recall | good removed | time s | x Alg. 2 | status | RMS BA px |"
    lines = [head, "|---|---:|---:|---|---:|---:|---:|---:|---:|---|---:|"]
    for r in rows:
        recall = "-" if r["recall"] is None else f"{r['recall']:.3f}"
        rms = "-" if r["rms_after_ba"] is None else f"{r['rms_after_ba']:.4f}"
        status = r["status"] + (" (capped)" if r.get("capped") else "")
        lines.append(
            f"| {r['set']} | {r['observations']:,} | {100 * r['planted_fraction']:g}% | {r['method']} | "
            f"{r['removed']:,} | {recall} | {r['good_removed']:,} ({100 * r['good_removed_fraction']:.2f}%) | "
            f"{r['seconds']:.1f} | {r['time_vs_l1']:.2f} | {status} | {rms} |"
        )
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sets = sorted({r["set"] for r in rows})
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    markers = {"l1": "o", "l1-readmit": "s", "iterated-dual": "^", "l1-reweighted": "D", "screen-l1": "P"}
    markers.update({r["method"]: "v" for r in rows if r.get("groups", 1) > 1})
    for name in sets:
        for method, marker in markers.items():
            sel = [r for r in rows if r["set"] == name and r["method"] == method and r["planted_fraction"] > 0]
            if not sel:
                continue
            f = [100 * r["planted_fraction"] for r in sel]
            label = f"{name} {method}"
            axes[0].plot(f, [100 * r["good_removed_fraction"] for r in sel], marker=marker, label=label)
            axes[1].plot(f, [r["recall"] for r in sel], marker=marker, label=label)
    axes[0].axhline(2.0, color="k", ls="--", lw=0.8)
    axes[0].set(xlabel="planted outliers (%)", ylabel="good observations removed (%)", yscale="log")
    axes[1].axhline(0.95, color="k", ls="--", lw=0.8)
    axes[1].set(xlabel="planted outliers (%)", ylabel="planted-outlier recall")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def report(out: Path) -> None:
    rows = []
    for path in sorted(out.glob("results_*.json")):
        rows += json.loads(path.read_text())["rows"]
    order = {"seq20k": 0, "seq100k": 1, "dino": 2}
    methods = {"l1": 0, "l1-reweighted": 1, "iterated-dual": 2, "l1-readmit": 3, "screen-l1": 4}
    rows.sort(
        key=lambda r: (order.get(r["set"], 9), r["planted_fraction"], methods.get(r["method"], 9), r.get("groups", 1))
    )
    (out / "precise_removal.md").write_text(table(rows) + "\n")
    plot(rows, out / "precise_removal.png")
    print(table(rows))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sets", nargs="+", default=["seq20k", "dino"], choices=["seq20k", "seq100k", "dino"])
    parser.add_argument("--fractions", nargs="+", type=float, default=[0.01, 0.03, 0.10])
    parser.add_argument("--alg1-sets", nargs="*", default=[], help="data sets on which Algorithm 1 also runs")
    parser.add_argument("--alg1-cap", type=float, default=300.0, help="Algorithm 1's wall-time cap (s)")
    parser.add_argument(
        "--alg1-backend", default="ipm", choices=["ipm", "rcs"], help="Algorithm 1's backend (rcs: its compile counts)"
    )
    parser.add_argument(
        "--alg1-groups",
        nargs="+",
        type=int,
        default=[1],
        help="Algorithm 1's groups (one run per value; 1 = the paper's Algorithm 1, K > 1 its grouped schedule)",
    )
    parser.add_argument(
        "--reweight-rounds",
        type=int,
        default=0,
        help="also run Algorithm 2 reweighted by 1 / depth this many times (l1-reweighted; 0: not run)",
    )
    parser.add_argument(
        "--screen", action="store_true", help="also run the per-track screen at the given cameras (screen-l1)"
    )
    parser.add_argument(
        "--screen-noise",
        nargs="+",
        type=float,
        default=[0.0],
        help="screen-l1 once per value, the given translations perturbed by this share of their median size",
    )
    parser.add_argument("--ba-max", type=int, default=30000, help="bundle adjustment only up to this many observations")
    parser.add_argument("--data", default=str(ROOT.parent / "shared/data/oxford_dinosaur"))
    parser.add_argument("--out", default=str(ROOT / "experiments/results/precise_removal"))
    parser.add_argument("--report", action="store_true", help="only rebuild the table and the plot from results_*.json")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.report:
        started = time.perf_counter()
        rows = []
        for name in args.sets:
            fractions = ([0.0] if name == "dino" else []) + list(args.fractions)
            for fraction in fractions:
                rows += run_one(name, fraction, args, Path(args.data))
        meta = {"argv": vars(args), "platform": platform.platform(), "jax": jax.__version__}
        meta["wall_seconds"] = time.perf_counter() - started
        path = out / f"results_{'_'.join(args.sets)}.json"
        path.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    report(out)


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    main()
