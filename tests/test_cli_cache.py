"""The command line's persistent compilation cache (dualoutlier_jax.cli.cache): where it lives (--no-cache >
--cache-dir > JAX's own setting > $DUALOUTLIER_CACHE_DIR > the XDG default), that a run fills it and the next
run loads from it, that main() called in-process leaves JAX's options, its cache object and its monitoring
listeners as it found them, that an unusable directory is one warning line, and the JSON's timing fields."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np
import pytest
from jax._src import monitoring as jax_monitoring
from jax.experimental.compilation_cache import compilation_cache as jax_cache

from dualoutlier_jax import cli, synthetic
from dualoutlier_jax.cli import cache as cli_cache

CACHE_OPTIONS = sorted(name for name in jax.config.values if "cache" in name)

COMPILATION_KEYS = {
    "cache_dir",
    "cache_source",
    "cache_error",
    "compile_seconds",
    "trace_seconds",
    "lower_seconds",
    "backend_compile_seconds",
    "executables",
    "cache_requests",
    "cache_hits",
    "cache_misses",
    "cache_writes",
    "compile_seconds_saved",
}


def _jax_state() -> dict:
    """JAX's cache options and the number of monitoring listeners of each kind."""
    state = {name: getattr(jax.config, name) for name in CACHE_OPTIONS}
    state["listeners"] = (
        len(jax_monitoring.get_event_listeners()),
        len(jax_monitoring.get_event_duration_listeners()),
        len(jax_monitoring.get_event_time_span_listeners()),
    )
    return state


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    scene = synthetic.paper_homography_scene(3, num_points=30, outlier_fraction=0.1)
    path = tmp_path_factory.mktemp("pairs") / "pairs.txt"
    np.savetxt(path, np.concatenate([scene.src, scene.dst], axis=1))
    return path


@pytest.fixture
def cli_owns_cache(monkeypatch):
    """No cache configured by the caller (conftest configures one for the session): the CLI chooses its own."""
    monkeypatch.delenv(cli_cache.ENV_VAR, raising=False)
    previous = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", None)
    jax_cache.reset_cache()
    yield
    jax.config.update("jax_compilation_cache_dir", previous)
    jax_cache.reset_cache()


def _run(pairs, tmp_path, capsys, *extra, quiet=True):
    """``homography`` on the small pairs file with the ipm backend (a few small JAX programs, about 1 s cold)."""
    out = tmp_path / "out.json"
    argv = ["homography", str(pairs), "--backend", "ipm", "--json", str(out), *(["--quiet"] if quiet else []), *extra]
    rc = cli.main(argv)
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    return json.loads(out.read_text()), captured.err


def test_cache_dir_resolution():
    resolve = cli_cache.resolve_cache_dir
    xdg = {"XDG_CACHE_HOME": "/xdg"}
    assert resolve(environ=xdg) == cli_cache.CacheChoice("/xdg/dualoutlier_jax/jax", "default")
    home = str(Path.home() / ".cache" / "dualoutlier_jax" / "jax")
    assert resolve(environ={}).directory == home
    assert resolve(environ={"XDG_CACHE_HOME": "relative/dir"}).directory == home  # XDG: a relative one is ignored
    env = {**xdg, cli_cache.ENV_VAR: "/env"}
    assert resolve(environ=env) == cli_cache.CacheChoice("/env", "DUALOUTLIER_CACHE_DIR")
    assert resolve("/flag", environ=env) == cli_cache.CacheChoice("/flag", "--cache-dir")
    # A cache the caller configured in JAX is used as it is, ahead of the variable and the default ...
    assert resolve(environ=env, jax_dir="/jax") == cli_cache.CacheChoice("/jax", "jax.config")
    jax_env = {**env, cli_cache.JAX_ENV_VAR: "/jax"}
    assert resolve(environ=jax_env, jax_dir="/jax") == cli_cache.CacheChoice("/jax", "JAX_COMPILATION_CACHE_DIR")
    assert resolve(environ=jax_env, jax_dir="/jax").caller_owned
    # ... and the flags win over everything.
    assert resolve("/flag", environ=jax_env, jax_dir="/jax").directory == "/flag"
    assert resolve("/flag", True, environ=jax_env, jax_dir="/jax") == cli_cache.CacheChoice(None, "--no-cache")


def test_run_fills_the_cache_the_next_loads_it_and_jax_is_restored(cli_owns_cache, pairs, tmp_path, capsys):
    before = _jax_state()
    cache = tmp_path / "cache"
    jax.clear_caches()  # compile afresh: earlier tests may hold these programs in memory
    first, _ = _run(pairs, tmp_path, capsys, "--cache-dir", str(cache))
    written = sorted(path.name for path in cache.iterdir())
    compilation = first["compilation"]
    assert set(compilation) == COMPILATION_KEYS
    assert compilation["cache_dir"] == str(cache) and compilation["cache_source"] == "--cache-dir"
    assert compilation["executables"] > 0 and compilation["cache_writes"] > 0
    assert len([name for name in written if name.endswith("-cache")]) == compilation["cache_writes"]
    assert 0 < compilation["compile_seconds"] <= first["seconds_total"]
    assert compilation["backend_compile_seconds"] <= compilation["compile_seconds"]
    # main() put JAX back: its options, its listeners, and its cache object (a new program, however small, is
    # not written to the run's directory).
    assert _jax_state() == before
    threshold = jax.config.jax_persistent_cache_min_compile_time_secs
    try:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.jit(lambda x: x * 3.0 + 1.0)(np.arange(3.0)).block_until_ready()
    finally:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", threshold)
    assert sorted(path.name for path in cache.iterdir()) == written
    # A second run that compiles the same programs (in-memory caches dropped) loads every one from disk.
    jax.clear_caches()
    second, _ = _run(pairs, tmp_path, capsys, "--cache-dir", str(cache))
    again = second["compilation"]
    assert again["cache_hits"] == again["cache_requests"] == compilation["cache_requests"]
    assert again["cache_misses"] == 0 and again["cache_writes"] == 0
    assert second["inliers"] == first["inliers"]
    assert _jax_state() == before


def test_variable_default_and_no_cache(cli_owns_cache, pairs, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv(cli_cache.ENV_VAR, str(tmp_path / "from-env"))
    data, _ = _run(pairs, tmp_path, capsys)
    assert data["compilation"]["cache_dir"] == str(tmp_path / "from-env")
    assert data["compilation"]["cache_source"] == "DUALOUTLIER_CACHE_DIR"
    assert (tmp_path / "from-env").is_dir()
    data, _ = _run(pairs, tmp_path, capsys, "--no-cache")
    assert data["compilation"]["cache_dir"] is None and data["compilation"]["cache_source"] == "--no-cache"
    assert data["compilation"]["cache_hits"] is None  # no cache, no counts
    monkeypatch.delenv(cli_cache.ENV_VAR)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    data, _ = _run(pairs, tmp_path, capsys)
    assert data["compilation"]["cache_dir"] == str(tmp_path / "xdg" / "dualoutlier_jax" / "jax")
    assert data["compilation"]["cache_source"] == "default"


def test_unusable_cache_dir_is_one_warning(cli_owns_cache, pairs, tmp_path, capsys):
    before = _jax_state()
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory\n")
    data, err = _run(pairs, tmp_path, capsys, "--cache-dir", str(blocker / "cache"))
    lines = [line for line in err.splitlines() if "compilation cache" in line]
    assert len(lines) == 1 and lines[0].startswith("dualoutlier: warning: cannot use the compilation cache "), err
    assert "running without it" in lines[0] and "Traceback" not in err
    assert data["compilation"]["cache_dir"] is None and data["compilation"]["cache_error"]
    assert data["status"] == "certified"
    assert _jax_state() == before


def test_cache_the_caller_configured_is_used_as_is(pairs, tmp_path, capsys):
    """conftest configured JAX's cache (the tests are the caller): the command says so and changes nothing."""
    configured = jax.config.jax_compilation_cache_dir
    assert configured
    before = _jax_state()
    data, err = _run(pairs, tmp_path, capsys, quiet=False)
    assert data["compilation"]["cache_dir"] == configured
    assert data["compilation"]["cache_source"] == "jax.config"
    done = [line for line in err.splitlines() if line.startswith("done in ")]
    assert len(done) == 1 and f"compilation cache {configured} (from jax.config, as configured)" in done[0], err
    assert _jax_state() == before
    data, _ = _run(pairs, tmp_path, capsys, "--no-cache")  # off for this run, the caller's setting after it
    assert data["compilation"]["cache_dir"] is None
    assert _jax_state() == before
