import jax
import pytest

jax.config.update("jax_enable_x64", True)


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs after each test module.

    XLA's CPU JIT maps a few hundred memory regions per compiled program (about 300 for a PDHG core, 850 for
    the compiled vertex finish), and the suite compiles programs for many problem sizes: kept all session they
    exceed the kernel's per-process limit (vm.max_map_count, 65530 here) and XLA aborts in the middle of a
    compile. Modules rarely share sizes, so this costs few recompiles.
    """
    yield
    jax.clear_caches()
