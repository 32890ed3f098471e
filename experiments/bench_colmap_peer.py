"""Ours against the peer a practitioner runs, side by side in one run, on COLMAP models (issue 32, item 2).

The scenes are synthetic COLMAP reconstructions: ``pycolmap.synthesize_dataset`` (seeded with
``pycolmap.set_random_seed``), 2 rigs of one ``SIMPLE_RADIAL`` camera each (f 1280 px, k 0.05, 1024x768 images),
points in the unit cube seen from 5 units away, tracks of ``track_length`` random views, and
``pycolmap.synthesize_noise`` pixel noise (``NOISE_PX`` px per coordinate). Outliers are planted by overwriting
``rec.images[image_id].points2D[idx].xy`` (the distorted measurement); the planted set is the ground truth of the
recall. Every side gets the same model folder: the (possibly perturbed) rotations, every camera centre and every
point moved to the origin (nothing of the true positions leaks), the cameras' intrinsics, and the tracks.

Ours: the command line, one process per run as a user runs it: ``python -m dualoutlier_jax.cli sfm --colmap IN
--out CLEAN --json out.json --method M`` (backend: the CLI's default, ``ipm`` below 100,000 observations, ``rcs``
from there). Its written model holds the bundle-adjusted poses and points, with every kept observation within delta
in COLMAP's metric (``io.colmap.clean_model``).

The peer, also one process per run (this script with ``--peer-worker``): COLMAP 4's global positioning
(``pycolmap.run_global_positioning``, GLOMAP's method: rotations held, camera positions and points from random
initial positions with ``random_seed`` fixed, CPU, ``min_num_view_per_track = 2`` so that 2-view tracks take part,
an empty ``PoseGraph``: the positioner reads the tracks and the rotations from the reconstruction), then
``PEER_ROUNDS`` rounds of COLMAP bundle adjustment (Cauchy loss of scale ``CAUCHY_PX`` px, intrinsics held, poses
and points free) followed by ``ObservationManager(rec).filter_all_points3D(delta, MIN_TRI_ANGLE)``, then a last
bundle adjustment of what is kept (its RMS and its "within delta" check are measured there).

Both sides are scored on the model they write, with the same code (:func:`score`): recall (planted observations
removed / planted), good observations removed (share of the non-planted ones no longer in a track; a point deleted
for its triangulation angle or for falling below two views counts), RMS per coordinate (px, COLMAP's reprojection
through the distortion, on the kept observations, at the written poses and points), the largest such error (the
peer's "within delta" check), and the wall time of the process.

Run (repository root): ``PYTHONPATH=. python experiments/bench_colmap_peer.py --out experiments/results/colmap_peer``
(``--quick``: three small regimes; ``--report``: rebuild the table from the JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DELTA = 5.0
NOISE_PX = 0.7
CAUCHY_PX = 1.0
MIN_TRI_ANGLE = 1.5  # degrees, COLMAP's mapper default (filter_min_tri_angle)
PEER_ROUNDS = 2
SEED = 0

# name -> scene and planting; "frames" images per rig (2 rigs), "points" 3D points, "track" views per point
# (pycolmap's track_length), "plant" ("uniform", share) or ("near", share, lo px, hi px), "rot_deg" a rotation of
# that angle about a random axis applied to every camera (centres kept), "drift_deg" a rotation drifting along the
# sequence (the "unrefined reconstruction"; with "centre_sd" and "point_sd" the model also keeps the true camera
# centres and points, each moved by Gaussian noise of that standard deviation, in scene units: the cameras are 5 units
# from the unit cube of points), "two_view" the share of points left with 2 views (one view deleted).
REGIMES = {
    "uniform-3": dict(frames=15, points=2000, track=5, plant=("uniform", 0.03)),
    "uniform-10": dict(frames=15, points=2000, track=5, plant=("uniform", 0.10)),
    "uniform-30": dict(frames=15, points=2000, track=5, plant=("uniform", 0.30)),
    "near-12-30": dict(frames=15, points=2000, track=5, plant=("near", 0.05, 12.0, 30.0)),
    "near-8-12": dict(frames=15, points=2000, track=5, plant=("near", 0.05, 8.0, 12.0)),
    "rot-0.1": dict(frames=15, points=2000, track=5, plant=("uniform", 0.03), rot_deg=0.1),
    "rot-0.5": dict(frames=15, points=2000, track=5, plant=("uniform", 0.03), rot_deg=0.5),
    "unrefined": dict(
        frames=15,
        points=2000,
        track=5,
        plant=("uniform", 0.03),
        rot_deg=0.1,
        drift_deg=0.05,
        centre_sd=0.05,
        point_sd=0.02,
    ),
    "short-tracks": dict(frames=15, points=3000, track=3, plant=("uniform", 0.03), two_view=0.5),
    "large-3": dict(frames=30, points=20000, track=5, plant=("uniform", 0.03)),
}
QUICK = ("uniform-10", "near-12-30", "rot-0.5")
QUICK_SIZE = dict(frames=8, points=400)


def _pycolmap():
    import pycolmap

    return pycolmap


# ----------------------------------------------------------------------------------------------------------------
# scenes


def _rotation(axis_angle: np.ndarray) -> np.ndarray:
    """The rotation matrix of an axis-angle vector (radians)."""
    angle = float(np.linalg.norm(axis_angle))
    if angle == 0.0:
        return np.eye(3)
    k = axis_angle / angle
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def make_scene(name: str, spec: dict, seed: int, out_dir: Path) -> dict:
    """Synthesise the scene of ``spec``, plant its outliers, perturb its rotations, write the input model (poses'
    centres and points at the origin) to ``out_dir`` and return its ground truth (planted pairs, all pairs)."""
    pycolmap = _pycolmap()
    rng = np.random.default_rng(seed)
    pycolmap.set_random_seed(seed)
    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs = 2
    options.num_cameras_per_rig = 1
    options.num_frames_per_rig = spec["frames"]
    options.num_points3D = spec["points"]
    options.track_length = spec["track"]
    options.num_points2D_without_point3D = 0
    options.camera_model_id = pycolmap.CameraModelId.SIMPLE_RADIAL
    rec = pycolmap.synthesize_dataset(options)
    noise = pycolmap.SyntheticNoiseOptions()
    noise.point2D_stddev = NOISE_PX
    pycolmap.synthesize_noise(noise, rec)
    if spec.get("two_view"):  # leave that share of the points with 2 views
        for point3D_id in sorted(rec.points3D):
            elements = [(e.image_id, e.point2D_idx) for e in rec.points3D[point3D_id].track.elements]
            if len(elements) > 2 and rng.random() < spec["two_view"]:
                image_id, idx = elements[rng.integers(len(elements))]
                rec.delete_observation(image_id, idx)
    pairs = sorted(
        (int(e.image_id), int(e.point2D_idx)) for p in rec.points3D.values() for e in p.track.elements
    )  # fmt: skip
    point_of = {
        (int(e.image_id), int(e.point2D_idx)): p for p, point in rec.points3D.items() for e in point.track.elements
    }
    true_xy = {pair: np.array(rec.images[pair[0]].points2D[pair[1]].xy, copy=True) for pair in pairs}
    kind = spec["plant"][0]
    share = spec["plant"][1]
    chosen = rng.choice(len(pairs), size=int(round(share * len(pairs))), replace=False)
    planted = sorted(pairs[k] for k in chosen)
    for image_id, idx in planted:
        image = rec.images[image_id]
        camera = rec.cameras[image.camera_id]
        point = image.points2D[idx]
        if kind == "uniform":
            point.xy = rng.uniform([0.0, 0.0], [camera.width, camera.height])
        else:
            lo, hi = spec["plant"][2], spec["plant"][3]
            angle = rng.uniform(0, 2 * np.pi)
            point.xy = np.asarray(point.xy) + rng.uniform(lo, hi) * np.array([np.cos(angle), np.sin(angle)])
    # rotations: a random-axis rotation of rot_deg per camera, and a drift growing along the image ids
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    rotation_error = []
    for step, image_id in enumerate(sorted(rec.images)):
        image = rec.images[image_id]
        pose = image.cam_from_world()
        R = np.asarray(pose.rotation.matrix())
        wrong = np.eye(3)
        if spec.get("rot_deg"):
            random_axis = rng.normal(size=3)
            wrong = _rotation(np.radians(spec["rot_deg"]) * random_axis / np.linalg.norm(random_axis))
        if spec.get("drift_deg"):
            wrong = _rotation(np.radians(spec["drift_deg"]) * step * axis) @ wrong
        R_new = wrong @ R
        rotation_error.append(float(np.degrees(np.arccos(np.clip((np.trace(wrong) - 1) / 2, -1, 1)))))
        centre = np.zeros(3)
        if "centre_sd" in spec:
            centre = np.asarray(image.projection_center()) + rng.normal(scale=spec["centre_sd"], size=3)
        frame = rec.frames[image.frame_id]
        frame.rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(R_new), -R_new @ centre)
    for point in rec.points3D.values():
        point.xyz = (
            np.asarray(point.xyz) + rng.normal(scale=spec["point_sd"], size=3) if "point_sd" in spec else np.zeros(3)
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    rec.write(str(out_dir))
    # what no method can keep or catch: a good observation left alone in its track (no point without a second view)
    # and a planted one that landed within delta of its true position
    planted_set = set(planted)
    good_per_point = {}
    for pair in pairs:
        if pair not in planted_set:
            good_per_point[point_of[pair]] = good_per_point.get(point_of[pair], 0) + 1
    offsets = [float(np.linalg.norm(np.asarray(rec.images[i].points2D[k].xy) - true_xy[(i, k)])) for i, k in planted]
    return {
        "regime": name,
        "spec": {k: list(v) if isinstance(v, tuple) else v for k, v in spec.items()},
        "images": len(rec.images),
        "points": len(rec.points3D),
        "observations": len(pairs),
        "planted": planted,
        "pairs": pairs,
        "two_view_share": float(np.mean([p.track.length() == 2 for p in rec.points3D.values()])),
        "rotation_error_deg_mean": float(np.mean(rotation_error)),
        "rotation_error_deg_max": float(np.max(rotation_error)),
        "good_alone_in_track": int(sum(1 for n in good_per_point.values() if n == 1)),
        "planted_within_delta": int(sum(1 for d in offsets if d <= DELTA)),
    }


# ----------------------------------------------------------------------------------------------------------------
# scoring


def model_errors(model_dir: Path):
    """``{(image_id, point2D_idx): reprojection error px}`` of every track element of the model in ``model_dir``
    (COLMAP's metric: through the camera model with its distortion; ``inf`` behind a camera)."""
    pycolmap = _pycolmap()
    rec = pycolmap.Reconstruction(str(model_dir))
    errors = {}
    for point in rec.points3D.values():
        for e in point.track.elements:
            image = rec.images[e.image_id]
            local = image.cam_from_world() * point.xyz
            if local[2] <= 0:
                errors[(int(e.image_id), int(e.point2D_idx))] = float("inf")
                continue
            projected = rec.cameras[image.camera_id].img_from_cam(np.asarray(local).reshape(1, 3))
            observed = np.asarray(image.points2D[e.point2D_idx].xy)
            errors[(int(e.image_id), int(e.point2D_idx))] = float(np.linalg.norm(np.ravel(projected) - observed))
    return errors


def score(truth: dict, model_dir: Path) -> dict:
    """Recall, good observations removed, RMS per coordinate and the largest error of the kept observations of the
    model written in ``model_dir``, against the scene's ground truth (module docstring)."""
    errors = model_errors(model_dir)
    planted = {tuple(p) for p in truth["planted"]}
    pairs = [tuple(p) for p in truth["pairs"]]
    kept = set(errors)
    good = [p for p in pairs if p not in planted]
    e = np.asarray(list(errors.values()))
    return {
        "kept": len(kept),
        "removed": len(pairs) - len(kept),
        "planted_removed": sum(1 for p in planted if p not in kept),
        "recall": sum(1 for p in planted if p not in kept) / len(planted) if planted else float("nan"),
        "good_removed": sum(1 for p in good if p not in kept),
        "good_removed_share": sum(1 for p in good if p not in kept) / len(good),
        "rms_px": float(np.sqrt(np.mean(e**2) / 2)) if e.size else float("nan"),
        "max_error_px": float(np.max(e)) if e.size else float("nan"),
        "within_delta": bool(e.size == 0 or np.max(e) <= DELTA * (1 + 1e-6)),
    }


# ----------------------------------------------------------------------------------------------------------------
# the two sides


def peer_worker(in_dir: str, out_dir: str, json_path: str, seed: int, positioning: bool = True) -> None:
    """The peer in its own process (module docstring); writes the model to ``out_dir`` and its stages to
    ``json_path``. With ``positioning=False`` the bundle adjustments start from the model's own poses and points
    (the "unrefined reconstruction" a user would refine directly)."""
    started = time.perf_counter()
    pycolmap = _pycolmap()
    rec = pycolmap.Reconstruction(in_dir)
    stages = []
    if positioning:
        options = pycolmap.GlobalPositionerOptions()
        options.random_seed = seed
        options.use_gpu = False
        options.min_num_view_per_track = 2
        t0 = time.perf_counter()
        ok = pycolmap.run_global_positioning(options, pycolmap.PoseGraph(), rec)
        stages.append({"stage": "global_positioning", "ok": bool(ok), "seconds": time.perf_counter() - t0})

    def bundle(loss: bool) -> float:
        ba = pycolmap.BundleAdjustmentOptions()
        ba.refine_focal_length = False
        ba.refine_principal_point = False
        ba.refine_extra_params = False
        ba.print_summary = False
        ba.ceres.use_gpu = False
        if loss:
            ba.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
            ba.ceres.loss_function_scale = CAUCHY_PX
        t = time.perf_counter()
        pycolmap.bundle_adjustment(rec, ba)
        return time.perf_counter() - t

    for round_ in range(PEER_ROUNDS):
        seconds = bundle(loss=True)
        t0 = time.perf_counter()
        filtered = pycolmap.ObservationManager(rec).filter_all_points3D(DELTA, MIN_TRI_ANGLE)
        stages.append(
            {"stage": f"round {round_ + 1}", "ba_seconds": seconds, "filtered": int(filtered),
             "filter_seconds": time.perf_counter() - t0}
        )  # fmt: skip
    stages.append({"stage": "final BA (Cauchy)", "ba_seconds": bundle(loss=True)})
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    rec.write(out_dir)
    Path(json_path).write_text(json.dumps({"stages": stages, "seconds": time.perf_counter() - started}))


# Our command's compilation cache for this run: a fresh folder (--cache-dir to share one), so the first regime pays
# the compiles as a first run on a machine does, and a later regime loads what an earlier one of the same shapes
# wrote, as a user's second data set would.
CACHE_DIR: str | None = None


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    if CACHE_DIR is not None:
        env["DUALOUTLIER_CACHE_DIR"] = CACHE_DIR
    return env


def run_peer(in_dir: Path, work: Path, seed: int, timeout: float, positioning: bool = True):
    """``(row, model folder or None)`` of the peer's process."""
    tag = "" if positioning else "_from_poses"
    out, js = work / f"peer_model{tag}", work / f"peer{tag}.json"
    started = time.perf_counter()
    cmd = [sys.executable, __file__, "--peer-worker", str(in_dir), str(out), str(js), "--seed", str(seed)]
    cmd += [] if positioning else ["--no-positioning"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=_env())
    except subprocess.TimeoutExpired:
        return {"wall_s": time.perf_counter() - started, "status": "capped", "certified": "no guarantee"}, None
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        return {"wall_s": wall, "status": f"failed rc {proc.returncode}: {proc.stderr[-400:]}"}, None
    info = json.loads(js.read_text())
    return {"wall_s": wall, "status": "ok", "certified": "no guarantee", "stages": info["stages"],
            "inner_s": info["seconds"]}, out  # fmt: skip


def run_ours(in_dir: Path, work: Path, method: str, timeout: float):
    """``(row, model folder or None)`` of our command line's process (``--method method``)."""
    out, js = work / f"ours_{method}", work / f"ours_{method}.json"
    cmd = [sys.executable, "-m", "dualoutlier_jax.cli", "sfm", "--colmap", str(in_dir), "--out", str(out),
           "--json", str(js), "--method", method, "--delta", str(DELTA), "--quiet"]  # fmt: skip
    started = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=_env())
    except subprocess.TimeoutExpired:
        return {"wall_s": time.perf_counter() - started, "status": f"capped at {timeout:g} s"}, None
    wall = time.perf_counter() - started
    if not js.is_file():
        return {"wall_s": wall, "status": f"failed rc {proc.returncode}: {proc.stderr[-400:]}"}, None
    payload = json.loads(js.read_text())
    record = payload.get("colmap", {})
    row = {
        "wall_s": wall,
        "rc": proc.returncode,
        "status": payload.get("status"),
        "backend": payload.get("backend"),
        "certified": record.get("certified"),
        "solver_s": payload.get("seconds"),
        "ba_s": payload.get("ba_seconds"),
        "rms_after_ba_lib": payload.get("rms_after_ba"),
        "n_over_delta": record.get("n_over_delta"),
        "dropped_with_point": record.get("n_dropped_with_point"),
        "readmitted_at_model": record.get("n_readmitted"),
        "removed_json": len(record.get("removed_observations", [])),
    }
    return row, out


# ----------------------------------------------------------------------------------------------------------------
# the run and the table


def run(args) -> None:
    import benchkit

    names = list(args.regimes or (QUICK if args.quick else REGIMES))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = {"uptime_start": benchkit.uptime(), "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
               "quick": bool(args.quick), "rows": [], "scenes": []}  # fmt: skip
    benchkit.log("start", results["uptime_start"])
    with tempfile.TemporaryDirectory(prefix="colmap_peer_") as tmp:
        global CACHE_DIR
        CACHE_DIR = args.cache_dir or str(Path(tmp) / "jax-cache")
        results["cache_dir"] = "fresh per run" if args.cache_dir is None else args.cache_dir
        for name in names:
            spec = dict(REGIMES[name])
            if args.quick:
                spec.update(QUICK_SIZE)
            work = Path(tmp) / name
            truth = make_scene(name, spec, args.seed, work / "input")
            scene = {k: v for k, v in truth.items() if k not in ("pairs", "planted")}
            scene["n_planted"] = len(truth["planted"])
            results["scenes"].append(scene)
            benchkit.log(f"{name}: {truth['observations']} observations, {len(truth['planted'])} planted")
            methods = ["l1-readmit"]
            if name not in args.no_l1:
                methods.append("l1")
            if name in args.alg1:
                methods.append("iterated-dual")
            sides = [("peer", lambda w=work: run_peer(w / "input", w, args.seed, args.peer_timeout))]
            if "centre_sd" in spec:
                sides.append(
                    ("peer, BA from the model's poses",
                     lambda w=work: run_peer(w / "input", w, args.seed, args.peer_timeout, positioning=False))
                )  # fmt: skip
            for method in methods:
                cap = args.alg1_cap if method == "iterated-dual" else args.timeout
                sides.append((method, lambda w=work, m=method, c=cap: run_ours(w / "input", w, m, c)))
            for label, call in sides:
                row, model_dir = call()
                row.update(regime=name, method=label, observations=truth["observations"])
                if model_dir is not None:
                    row.update(score(truth, model_dir))
                results["rows"].append(row)
                benchkit.log(
                    f"  {label}: {row['status']}, {row['wall_s']:.1f} s, recall {row.get('recall', float('nan')):.4f}, "
                    f"good removed {row.get('good_removed_share', float('nan')):.4%}, "
                    f"RMS {row.get('rms_px', float('nan')):.4f} px, max {row.get('max_error_px', float('nan')):.3f} px"
                )
            (out / args.json_name).write_text(json.dumps(results, indent=1, default=str))
    results["uptime_end"] = benchkit.uptime()
    results["finished"] = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    benchkit.log("end", results["uptime_end"])
    (out / args.json_name).write_text(json.dumps(results, indent=1, default=str))
    (out / args.json_name.replace(".json", ".md")).write_text(table(results))
    print(table(results))


def _cert(row: dict) -> str:
    if row["method"].startswith("peer"):
        if "within_delta" not in row:
            return row["status"]
        return "no guarantee; " + ("all kept within delta" if row["within_delta"] else "kept beyond delta")
    if "certified" not in row or row.get("certified") is None:
        return str(row["status"])
    return f"{row['status']}; colmap.certified {row['certified']}"


def table(results: dict) -> str:
    scenes = {s["regime"]: s for s in results["scenes"]}
    lines = [
        "| regime | obs | planted | method | removed | recall | good removed | RMS BA px | max err px | wall s | "
        "certified |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for row in results["rows"]:
        scene = scenes[row["regime"]]
        if "recall" in row:
            cells = (f"{row['removed']:,}", f"{row['recall']:.4f}",
                     f"{row['good_removed']:,} ({row['good_removed_share']:.2%})", f"{row['rms_px']:.4f}",
                     f"{row['max_error_px']:.3f}")  # fmt: skip
        else:
            cells = ("-",) * 5
        lines.append(
            f"| {row['regime']} | {scene['observations']:,} | {scene['n_planted']:,} | {row['method']} | "
            + " | ".join(cells)
            + f" | {row['wall_s']:.1f} | {_cert(row)} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--peer-worker", nargs=3, metavar=("IN", "OUT", "JSON"), help=argparse.SUPPRESS)
    parser.add_argument("--no-positioning", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--cache-dir", default=None, help="our command's compilation cache (default: a fresh folder)")
    parser.add_argument("--regimes", nargs="+", default=None, choices=list(REGIMES), help="default: all")
    parser.add_argument(
        "--quick", action="store_true", help=f"small scenes ({QUICK_SIZE}); only {', '.join(QUICK)} unless --regimes"
    )
    parser.add_argument("--alg1", nargs="*", default=["uniform-3", "near-12-30"], help="regimes that run Algorithm 1")
    parser.add_argument("--alg1-cap", type=float, default=120.0, help="wall-time cap of Algorithm 1's process (s)")
    parser.add_argument("--no-l1", nargs="*", default=["large-3"], help="regimes that skip Algorithm 2 (l1)")
    parser.add_argument("--timeout", type=float, default=900.0, help="cap of one of our processes (s)")
    parser.add_argument("--peer-timeout", type=float, default=900.0)
    parser.add_argument("--out", default=str(ROOT / "experiments" / "results" / "colmap_peer"))
    parser.add_argument("--json-name", default="results.json")
    parser.add_argument("--report", action="store_true", help="rebuild the table from --out's JSON")
    args = parser.parse_args()
    if args.peer_worker:
        peer_worker(*args.peer_worker, args.seed, positioning=not args.no_positioning)
        return
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    if args.report:
        results = json.loads((Path(args.out) / args.json_name).read_text())
        text = table(results)
        (Path(args.out) / args.json_name.replace(".json", ".md")).write_text(text)
        print(text)
        return
    run(args)


if __name__ == "__main__":
    main()
