"""Importing the library changes no global state; with 64-bit floats off the solving calls raise one clear error,
and the command line (an application) enables them for its own run only. Each setting runs in a fresh process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax
import pytest

IMPORT_ONLY = """
import logging, warnings, json
import jax, jax.numpy, numpy, scipy.sparse, scipy.sparse.linalg, equinox, optimistix  # the dependencies' own filters
from jax._src import xla_bridge
filters, handlers = list(warnings.filters), list(logging.root.handlers)
import dualoutlier_jax, dualoutlier_jax.cli
print(json.dumps({
    "x64": bool(jax.config.jax_enable_x64),
    "backend_started": xla_bridge.backends_are_initialized(),  # a caller may still choose jax_platforms
    "filters_unchanged": list(warnings.filters) == filters,
    "handlers_unchanged": list(logging.root.handlers) == handlers,
    "public": sorted(dualoutlier_jax.__all__),
}))
"""

X64_OFF = """
import json, tempfile, os
import jax
import numpy as np
import dualoutlier_jax as dj
from dualoutlier_jax import cli
from dualoutlier_jax.synthetic import paper_homography_scene

scene = paper_homography_scene(0, num_points=20)
problem = dj.homography_problem(scene.src, scene.dst, 5.0)
report = {"dtype": str(problem.A.dtype)}
for name, call in (("l1", lambda: dj.l1(problem)), ("iterated_dual", lambda: dj.iterated_dual(problem)),
                   ("remove_outliers", lambda: dj.remove_outliers(problem)),
                   ("iterated_linf", lambda: dj.iterated_linf(problem))):
    try:
        call()
        report[name] = "no error"
    except dj.Float64Required as error:
        report[name] = str(error)
path = os.path.join(tempfile.mkdtemp(), "pairs.txt")
np.savetxt(path, np.c_[scene.src, scene.dst])
report["cli"] = cli.main(["homography", path, "--quiet", "--json", os.path.join(os.path.dirname(path), "o.json")])
report["x64_after_cli"] = bool(jax.config.jax_enable_x64)
print(json.dumps(report))
"""

X64_ON = """
import json
import jax
import dualoutlier_jax as dj
from dualoutlier_jax.status import to_json
from dualoutlier_jax.synthetic import paper_homography_scene

scene = paper_homography_scene(0, num_points=20)
report = {}
if __import__("os").environ.get("SCOPED"):
    with jax.enable_x64(True):
        problem = dj.homography_problem(scene.src, scene.dst, 5.0)
        removal = dj.l1(problem)
        report["status"] = to_json(removal.status)
        report["dtype"] = str(removal.x.dtype)
    report["x64_after"] = bool(jax.config.jax_enable_x64)
else:
    problem = dj.homography_problem(scene.src, scene.dst, 5.0)
    removal = dj.l1(problem)
    report["status"] = to_json(removal.status)
    report["dtype"] = str(removal.x.dtype)
print(json.dumps(report))
"""


def _run(code: str, **env) -> dict:
    environment = {key: value for key, value in os.environ.items() if key != "JAX_ENABLE_X64"}
    environment.update(env)
    cache = jax.config.jax_compilation_cache_dir  # the session's compiled programs (tests/conftest.py)
    if cache:
        environment["JAX_COMPILATION_CACHE_DIR"] = cache
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=600, env=environment
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_import_changes_no_global_state():
    report = _run(IMPORT_ONLY)
    assert report == {
        "x64": False,
        "backend_started": False,
        "filters_unchanged": True,
        "handlers_unchanged": True,
        "public": report["public"],
    }
    for name in ("l1", "iterated_dual", "certify", "remove_outliers", "homography_problem", "stack_problems", "PDHG"):
        assert name in report["public"]


def test_with_x64_off_the_solvers_say_how_to_enable_it_and_the_cli_runs():
    report = _run(X64_OFF)
    assert report["dtype"] == "float32"
    for name in ("l1", "iterated_dual", "remove_outliers", "iterated_linf"):
        assert "jax_enable_x64" in report[name] and "enable_x64" in report[name], report[name]
    assert report["cli"] == 0  # the application enables float64 for its own run
    assert report["x64_after_cli"] is False


@pytest.mark.parametrize("how", ["environment", "scoped"])
def test_with_x64_on_the_solvers_run(how):
    env = {"JAX_ENABLE_X64": "1"} if how == "environment" else {"SCOPED": "1"}
    report = _run(X64_ON, **env)
    assert report["status"] == "certified" and report["dtype"] == "float64"
    if how == "scoped":
        assert report["x64_after"] is False
