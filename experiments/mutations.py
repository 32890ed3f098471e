"""The deliberate bugs of issue 33 (item 5), and the tests that kill them.

Each mutation is one exact text replacement in one library file. ``python experiments/mutations.py`` applies each in
turn, runs its killing tests (``--old``: the area's older tests instead, which it survived), reverts the file with
``git checkout -- FILE`` and prints a Markdown table of the outcomes. ``apply N`` applies mutation ``N`` and leaves it
(revert with ``git checkout -- FILE``); ``list`` prints the table of mutations. Run from the repository root, with a
clean working tree for the mutated files (the script refuses a file with local changes).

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
        "4: traced Algorithm 1 never sets _CERTIFICATE_FAILED",
        "dualoutlier_jax/algorithms/iterated_dual.py",
        "jnp.where(unproved, _CERTIFICATE_FAILED, _RUNNING)",
        "jnp.where(unproved, _RUNNING, _RUNNING)",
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
        "dualoutlier_jax/sfm/readmit.py",
        "1.0 / np.where(den > 0, den, 1.0) ** 2",
        "1.0 / np.where(den > 0, den, 1.0)",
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
