"""The library's generic filter run compiled once for the whole test session: tests that run the
same filter (equal configs) on the same shapes, in any test file of a worker, share one program."""

import jax

from jaxslam.filters.base import run

run_jit = jax.jit(run, static_argnums=0)
