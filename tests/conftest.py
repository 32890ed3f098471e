import collections
import os
import tempfile

# XLA's CPU backend at its lowest optimisation level: the suite's time is mostly compiling programs that then run for
# milliseconds, and this level compiles them faster (measured: README, "Development"). The programs compute the same
# thing; only their machine code is less optimised. Set before JAX starts its backend; subprocesses (the CLI, the
# four-device checks) inherit it.
os.environ["XLA_FLAGS"] = " ".join(filter(None, [os.environ.get("XLA_FLAGS"), "--xla_backend_optimization_level=0"]))

import jax  # noqa: E402
import pytest  # noqa: E402

# The tests are the library's caller: they enable float64 for themselves (the library changes no JAX setting).
jax.config.update("jax_enable_x64", True)
# Compiled programs are kept on disk for the session, so a module that compiles what an earlier one did (after the
# cache is dropped below, or in the other xdist worker, or in a subprocess) loads it in a fraction of the compile
# time. A fresh directory per run, made by the first process (pytest itself, before it starts the workers, which
# inherit its environment) and removed when that process ends: no state is kept from one run to the next.
_SESSION_CACHE = "DUALOUTLIER_TEST_SESSION_CACHE"
if _SESSION_CACHE not in os.environ:
    _CACHE = tempfile.TemporaryDirectory(prefix="dualoutlier-jax-cache-")
    os.environ[_SESSION_CACHE] = _CACHE.name
jax.config.update("jax_compilation_cache_dir", os.environ[_SESSION_CACHE])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
# The command line run in a subprocess keeps its cache there too, not in the user's ~/.cache.
os.environ["DUALOUTLIER_CACHE_DIR"] = os.environ[_SESSION_CACHE]


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs after each test module.

    XLA's CPU JIT maps a few hundred memory regions per compiled program (about 300 for a PDHG core, 850 for
    the compiled vertex finish), and the suite compiles programs for many problem sizes: kept all session they
    exceed the kernel's per-process limit (vm.max_map_count, 65530 here) and XLA aborts in the middle of a
    compile. Modules rarely share sizes, so this costs few recompiles (and the disk cache above serves those).
    """
    yield
    jax.clear_caches()


@pytest.fixture(scope="module")
def sfm_problem():
    """A small known-rotation problem (5 cameras, 30 points, 8% outliers, delta 3 px), shared by the interior-point
    backends' tests (test_ipm, test_rcs; test_rcs's four-device subprocess builds the same one)."""
    from dualoutlier_jax.problems.known_rotation import known_rotation_problem
    from dualoutlier_jax.synthetic import known_rotation_scene

    scene = known_rotation_scene(4, num_cameras=5, num_points=30, outlier_fraction=0.08, noise_px=0.3)
    return known_rotation_problem(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, 3.0)


def pytest_collection_modifyitems(config, items):
    """Modules in the order the workers should take them: those that hold ``slow`` tests first, then by their number
    of tests (xdist's own default order), each module's tests together and in order. xdist's ``--dist loadfile``
    hands modules out in this order (``--no-loadscope-reorder`` in pyproject.toml), so the longest modules start at
    once instead of ending the run on one worker while the other is idle."""
    slow = {item.path for item in items if item.get_closest_marker("slow")}
    count = collections.Counter(item.path for item in items)
    items.sort(key=lambda item: (item.path not in slow, -count[item.path]))  # stable: each module's order is kept
