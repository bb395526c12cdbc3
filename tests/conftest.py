import os

import jax
import pytest

jax.config.update("jax_enable_x64", True)
# One on-disk cache of compiled programs for the test session (and for later sessions on the
# same checkout): tests that build the same program (the same filter, shapes and options)
# compile it once, also across xdist workers. JAXSLAM_TEST_COMPILATION_CACHE overrides the
# place; an empty value switches the cache off.
_CACHE = os.environ.get("JAXSLAM_TEST_COMPILATION_CACHE", os.path.join(os.path.dirname(__file__), "..", ".pytest_cache", "jax-compilation"))
if _CACHE:
    jax.config.update("jax_compilation_cache_dir", os.path.abspath(_CACHE))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's in-memory caches of compiled programs after each test module, so that one
    long test process does not keep every executable of the suite alive (the on-disk cache
    keeps them for the next module that needs them)."""
    yield
    jax.clear_caches()
