"""Where the ``rcs`` backend's memory goes: peak resident memory after each stage of one Algorithm 2 program on a
scaling_sfm sequence, and XLA's own account of one compiled iteration (``memory_analysis``).

Run: ``python experiments/rcs_memory.py 1000000`` (one size per process: ``ru_maxrss`` is the process's peak).
Stages: the scene, the problem, the rows (derived on the device) and the observation layout, the device program, the
starting point, the compile of one iteration (XLA's temporaries, arguments and outputs reported apart), one iteration
run.
"""

from __future__ import annotations

import argparse
import resource
import time

import jax
import numpy as np


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kilobytes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("observations", type=int)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    jax.config.update("jax_enable_x64", True)
    from bench_rcs import scene_size

    from dualoutlier_jax.problems.known_rotation import known_rotation_problem
    from dualoutlier_jax.solvers import rcs, rcs_ipm
    from dualoutlier_jax.synthetic import known_rotation_scene

    num_cameras, num_points = scene_size(args.observations)
    scene = known_rotation_scene(args.seed, num_cameras=num_cameras, num_points=num_points)
    print(f"scene: peak {peak_mb():.0f} MB")
    problem = known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 5.0)
    del scene
    print(f"problem ({problem.num_measurements} observations): peak {peak_mb():.0f} MB")
    coef, rhs = rcs.program_rows(problem)
    structure = rcs.problem_layout(problem)
    print(f"device rows and layout ({structure[0].pair_a.size} observation pairs): peak {peak_mb():.0f} MB")
    r, m = rhs.shape
    prog, sizes = rcs.standard_form(structure, "l1", coef, rhs, np.ones((m, r)), np.ones((m, r), bool), 0.0)
    print(f"device program: peak {peak_mb():.0f} MB")
    state = rcs_ipm.start(prog, sizes, 1e-15)
    print(f"start: peak {peak_mb():.0f} MB")
    analysis = rcs_ipm.iterate.lower(prog, sizes, state, 1e-15, 1e-10, False).compile().memory_analysis()
    mb = lambda n: n / 2**20  # noqa: E731
    print(
        f"compiled iteration: XLA temporaries {mb(analysis.temp_size_in_bytes):.0f} MB, arguments "
        f"{mb(analysis.argument_size_in_bytes):.0f} MB, outputs {mb(analysis.output_size_in_bytes):.0f} MB; "
        f"peak {peak_mb():.0f} MB"
    )
    begin = time.perf_counter()
    jax.block_until_ready(rcs_ipm.iterate(prog, sizes, state, 1e-15, 1e-10, False))
    print(f"one iteration: {time.perf_counter() - begin:.2f} s; peak {peak_mb():.0f} MB")


if __name__ == "__main__":
    main()
