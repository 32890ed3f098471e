"""How many planted outliers no consistency rule can tell from the good observations of their track (issue 22).

In a track whose planted outliers are at least half of its observations (a 2-view track with one outlier, above
all), the cameras being fixed, each side is as consistent as the other: a method that keeps one side decides by
something other than the track's consistency, and on average keeps the outlier half the time. So keeping one side
caps the recall near ``1 - share / 2`` (``share``: the planted outliers in such tracks); a higher recall means
removing such tracks whole, at the cost of their good observations.

For each data set and planted fraction of ``precise_removal.py`` (same planting, seed 1), this prints and writes
(``--out``/``track_ambiguity.json``): the planted outliers, those in tracks without a good majority, those in
2-view tracks, the good observations of those tracks, and the recall cap ``1 - share / 2``.

Run (repository root): ``python experiments/track_ambiguity.py --sets dino seq20k seq100k``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from precise_removal import ROOT, load_set


def ambiguity(point_idx: np.ndarray, planted: np.ndarray) -> dict:
    """The counts of the module docstring for one planted scene."""
    point_idx = np.asarray(point_idx)
    length = np.bincount(point_idx)[point_idx]
    outliers = np.bincount(point_idx, weights=planted.astype(np.float64))[point_idx]
    no_majority = 2 * outliers >= length
    share = float((planted & no_majority).sum() / max(planted.sum(), 1))
    return {
        "observations": int(planted.size),
        "planted": int(planted.sum()),
        "planted_without_good_majority": int((planted & no_majority).sum()),
        "planted_in_2_view_tracks": int((planted & (length == 2)).sum()),
        "good_in_those_tracks": int((~planted & no_majority).sum()),
        "good_observations": int((~planted).sum()),
        "recall_cap_keeping_one_side": 1.0 - share / 2.0,
    }


def main() -> None:
    from dualoutlier_jax.synthetic import plant_uniform_outliers

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sets", nargs="+", default=["dino", "seq20k"], choices=["seq20k", "seq100k", "dino"])
    parser.add_argument("--fractions", nargs="+", type=float, default=[0.01, 0.03, 0.10])
    parser.add_argument("--data", default=str(ROOT.parent / "shared/data/oxford_dinosaur"))
    parser.add_argument("--out", default=str(ROOT / "experiments/results/precise_removal"))
    args = parser.parse_args()
    rows = []
    for name in args.sets:
        base, image_size = load_set(name, Path(args.data))
        for fraction in args.fractions:
            scene, planted = plant_uniform_outliers(base, fraction, seed=1, image_size=image_size)
            rows.append({"set": name, "planted_fraction": fraction, **ambiguity(scene.point_idx, planted)})
            print(json.dumps(rows[-1]), flush=True)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "track_ambiguity.json").write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
