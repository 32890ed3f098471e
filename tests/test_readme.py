"""The README's Python blocks run as written, each in a fresh interpreter (so that the block itself must enable
float64, as a user's script would), and its first lines give the two commands CI and a new user rely on."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import jax
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"^```python\n(.*?)^```$", README.read_text(), flags=re.S | re.M)
# The extras (exact solvers, plots, OpenCV) are hidden from the blocks: they must run on a plain `pip install .`.
EXTRAS = ("cvxpy", "highspy", "clarabel", "matplotlib", "cvxpylayers", "cv2", "hypothesis")
PLAIN_INSTALL = f"""
import importlib.abc, sys
class _NotInstalled(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {EXTRAS!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}} (hidden: a plain install has no extras)")
sys.meta_path.insert(0, _NotInstalled())
"""


def test_the_readme_opens_with_the_two_commands():
    head = README.read_text().split("\n## ", 1)[0]
    assert "pip install . && dualoutlier demo" in head
    assert "pip install -e '.[test]' && pytest -q" in head


def test_the_extras_are_hidden_from_the_blocks(tmp_path):
    code = PLAIN_INSTALL + "import cvxpy"
    run = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert run.returncode != 0 and "plain install" in run.stderr


def test_there_is_a_library_block():
    assert BLOCKS and any("dj.l1" in block for block in BLOCKS)


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_block_runs(index, tmp_path):
    if "import pycolmap" in BLOCKS[index]:  # the COLMAP section's block needs the colmap extra, and says so
        pytest.importorskip("pycolmap")
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("JAX_ENABLE_X64", None)  # the block must enable float64 itself
    cache = jax.config.jax_compilation_cache_dir  # share the suite's compiled programs (tests/conftest.py)
    if cache:
        env.update(JAX_COMPILATION_CACHE_DIR=cache, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="1")
    run = subprocess.run(
        [sys.executable, "-c", PLAIN_INSTALL + BLOCKS[index]],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert run.returncode == 0, run.stderr[-3000:]
