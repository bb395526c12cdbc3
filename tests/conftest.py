import os

import jax
import pytest

jax.config.update("jax_enable_x64", True)
# The tests check what the compiled programs compute, not how fast they run: XLA's backend
# optimisation (LLVM) is most of the time it takes to compile a filter on CPU, so the test
# session, and the programs it starts, compile without it (JAX_DISABLE_MOST_OPTIMIZATIONS=0
# switches it back on).
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
jax.config.update("jax_disable_most_optimizations", os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] not in ("0", "false", "False"))
# One on-disk cache of compiled programs for the test session (and for later sessions on the
# same checkout): tests that build the same program (the same filter, shapes and options)
# compile it once, also across xdist workers. JAXSLAM_TEST_COMPILATION_CACHE overrides the
# place; an empty value switches the cache off.
_CACHE = os.environ.get("JAXSLAM_TEST_COMPILATION_CACHE", os.path.join(os.path.dirname(__file__), "..", ".pytest_cache", "jax-compilation"))
if _CACHE:
    jax.config.update("jax_compilation_cache_dir", os.path.abspath(_CACHE))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)

