"""What Algorithm 1's programs name on a reconstruction with planted gross outliers (issue 22's fast Algorithm 1).

Runs the first ``--programs`` programs of Algorithm 1 (``rcs``) on seq20k with 3% planted outliers (the
``precise_removal.py`` planting) and reports, per program: the optimum ``s*``, the IPM iterations, the certified
support (measurements, planted outliers among them), its connected components (measurements linked through a shared
point or a shared camera other than the gauge camera 0: separate components would be supports that could be removed
separately), the support after Caratheodory purification of its duals on the columns it touches
(:func:`~dualoutlier_jax.algorithms.support.purify_vertex`: a vertex support, at most ``n + 1``), and the share of
the program's dual mass that already sits on the next program's support (what a warm start of the next program
from this one's duals would start from). Writes ``--out``/``alg1_supports.json``.

Run (repository root): ``python experiments/alg1_supports.py --programs 8``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np
from precise_removal import DELTA, ROOT, load_set


def components(point: np.ndarray, camera: np.ndarray, members: np.ndarray, num_points: int) -> int:
    """Connected components of ``members`` linked through shared points and shared non-gauge cameras."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = members.size
    nodes = np.concatenate([point[members], num_points + camera[members]])
    rows = np.concatenate([np.arange(n), np.arange(n)])
    keep = np.concatenate([np.ones(n, bool), camera[members] != 0])
    incidence = coo_matrix((np.ones(keep.sum()), (rows[keep], nodes[keep])), shape=(n, nodes.max() + 1)).tocsr()
    return int(connected_components(incidence @ incidence.T, directed=False)[0])


def purified_size(problem, solution, support: np.ndarray) -> int:
    """Measurements left in ``support`` after purifying its row duals to a vertex on its local columns."""
    from dualoutlier_jax.algorithms.support import purify_vertex
    from dualoutlier_jax.problems.rows import local_program, row_positions

    local = local_program(problem, support)
    owners, columns = row_positions(problem, local)
    y = np.clip(np.asarray(solution.row_dual)[owners, columns], 0.0, None)
    pure = purify_vertex(local.G, local.g, y, 1)
    return int(np.unique(owners[pure > 0]).size)


def main() -> None:
    from dualoutlier_jax.algorithms.support import CountedResolve, certified_support
    from dualoutlier_jax.problems.known_rotation import known_rotation_problem
    from dualoutlier_jax.solvers.rcs import RCSBackend, problem_layout
    from dualoutlier_jax.synthetic import plant_uniform_outliers

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--programs", type=int, default=8)
    parser.add_argument("--out", default=str(ROOT / "experiments/results/precise_removal"))
    args = parser.parse_args()
    base, image_size = load_set("seq20k", Path("."))
    scene, planted = plant_uniform_outliers(base, 0.03, seed=1, image_size=image_size)
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, DELTA)
    layout, num_points, _ = problem_layout(problem)
    point, camera = np.asarray(layout.point), np.asarray(layout.camera)
    solver = RCSBackend()
    resolve = CountedResolve(solver, problem)
    active = np.asarray(problem.mask, bool).copy()
    rows, previous = [], None
    for k in range(args.programs):
        started = time.perf_counter()
        solution = solver.solve(problem, "feasibility", active=active)
        seconds = time.perf_counter() - started
        support, certificate = certified_support(problem, solution, active, 1e-6, resolve=resolve)
        members = np.flatnonzero(support)
        if previous is not None:
            mass = previous.measurement_dual
            rows[-1]["mass_share_on_next_support"] = float(mass[support].sum() / mass.sum())
        rows.append(
            {
                "program": k,
                "s_star": float(solution.value),
                "iterations": int(solution.iterations),
                "seconds": seconds,
                "support": int(members.size),
                "planted_in_support": int(planted[members].sum()),
                "certified": bool(certificate is not None and certificate.valid),
                "components": components(point, camera, members, num_points),
                "cameras": int(np.unique(camera[members]).size),
                "after_purification": purified_size(problem, solution, support),
            }
        )
        print(json.dumps(rows[-1]), flush=True)
        previous, active = solution, active & ~support
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "alg1_supports.json").write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    main()
