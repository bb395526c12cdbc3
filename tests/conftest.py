import os

import jax

jax.config.update("jax_enable_x64", True)
# The tests check what the compiled programs compute, not how fast they run, and on CPU most
# of their time is XLA compiling programs: the test session, and the programs it starts,
# compile without the backend's optimisation (LLVM) and with XLA's classic loop emitters
# instead of the newer fusion emitters, which together take about a tenth of the compile
# time of the defaults on the filters' programs. Set before the first program starts the
# backend; JAX_DISABLE_MOST_OPTIMIZATIONS=0 and an XLA_FLAGS naming
# xla_cpu_use_fusion_emitters put the defaults back.
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
jax.config.update("jax_disable_most_optimizations", os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] not in ("0", "false", "False"))
if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_use_fusion_emitters=false").strip()
# One on-disk cache of compiled programs for the test session (and for later sessions on the
# same checkout): tests that build the same program (the same filter, shapes and options)
# compile it once, also across xdist workers. JAXSLAM_TEST_COMPILATION_CACHE overrides the
# place; an empty value switches the cache off.
_CACHE = os.environ.get("JAXSLAM_TEST_COMPILATION_CACHE", os.path.join(os.path.dirname(__file__), "..", ".pytest_cache", "jax-compilation"))
if _CACHE:
    # every program, however small (the single operations of the eager tests too), and in the
    # command-line programs the tests start as well
    os.environ["JAX_COMPILATION_CACHE_DIR"] = os.path.abspath(_CACHE)
    jax.config.update("jax_compilation_cache_dir", os.path.abspath(_CACHE))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

