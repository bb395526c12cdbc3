"""Computation time per step of a filter, compiled ahead of the timed calls."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxslam.filters.base import Filter, run
from jaxslam.types import Gaussian


def ms_per_step(filt: Filter, params, data, initial_cov, runs: int = 1) -> float:
    """Milliseconds per step of the filter (`jaxslam.filters.base.run`) on the first `runs` runs of `data` (SimData), one run at a time.

    The run is jitted and compiled on run 0 before any timed call; run r is
    filtered with the key PRNGKey(r) from data.initial_pose[r] and the prior
    covariance `initial_cov` (D, D). Returns the mean over the runs.
    """
    p0 = jnp.asarray(initial_cov)
    fn = jax.jit(lambda params, x0, u, obs, key: run(filt, params, Gaussian(x0, p0), u, obs, key if filt.uses_key else None))
    seconds = []
    for r in range(runs):
        args = (params, jnp.asarray(data.initial_pose[r]), jnp.asarray(data.controls[r]), jax.tree.map(lambda a: jnp.asarray(a[r]), data.observations), jax.random.PRNGKey(r))
        if r == 0:
            fn = fn.lower(*args).compile()
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        seconds.append(time.perf_counter() - t0)
    return 1e3 * float(np.mean(seconds)) / data.controls.shape[1]
