"""The ``rcs`` backend's two camera solvers side by side: Cholesky of the dense camera system against block-Jacobi
preconditioned CG (matrix-free), on Algorithm 2's LP of one synthetic known-rotation scene, in one process.

Run: ``python experiments/rcs_camera_solvers.py --cameras 1000 --points 25000`` (``known_rotation_scene(seed,
num_cameras, num_points)``: 2-6 views per point, 5% gross outliers, delta 5 px). Each solver first solves once
(compile and run, reported apart), then the timed solve. Reported: seconds, interior-point iterations, the value
and its relative difference, whether the row duals give the same Algorithm 2 removal, and the peak RSS so far.
"""

from __future__ import annotations

import argparse
import resource
import time

import jax
import numpy as np

from dualoutlier_jax.status import to_json


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cameras", type=int, default=1000)
    parser.add_argument("--points", type=int, default=25000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    jax.config.update("jax_enable_x64", True)
    from dualoutlier_jax.problems.known_rotation import known_rotation_problem
    from dualoutlier_jax.solvers.rcs import RCSBackend
    from dualoutlier_jax.synthetic import known_rotation_scene

    scene = known_rotation_scene(args.seed, num_cameras=args.cameras, num_points=args.points)
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 5.0)
    print(f"{args.cameras} cameras, {problem.num_measurements} observations, {problem.n} unknowns")
    results = {}
    for solver in ("cholesky", "cg"):
        backend = RCSBackend(camera_solver=solver)
        begin = time.perf_counter()
        backend.solve(problem, "l1")
        first = time.perf_counter() - begin
        begin = time.perf_counter()
        solution = backend.solve(problem, "l1")
        seconds = time.perf_counter() - begin
        results[solver] = solution
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(
            f"{solver}: {seconds:.2f} s (first call, with compile: {first:.2f} s), {solution.iterations} iterations, "
            f"value {solution.value:.10g}, status {to_json(solution.status)}, peak RSS so far {peak:.0f} MB"
        )
    a, b = results["cholesky"], results["cg"]
    removed = lambda s: s.measurement_slack > 1e-6 * 5.0  # noqa: E731
    print(
        f"relative value difference {abs(a.value - b.value) / (1 + abs(a.value)):.2e}; "
        f"the same removal: {bool(np.array_equal(removed(a), removed(b)))}"
    )


if __name__ == "__main__":
    main()
