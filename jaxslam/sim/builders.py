"""What the scenario builders and the simulator share: noise-free
trajectories and the number of observation slots a scan needs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float
from scipy import stats

from jaxslam.models.motion import MotionModel
from jaxslam.types import Scenario


def integrate(motion: MotionModel, initial_pose: Float[ArrayLike, " D"], controls: Float[ArrayLike, "T m"], dt: float) -> np.ndarray:
    """Noise-free trajectory (T, 3): pose after each control (T, m)."""

    def body(x, u):
        x = motion(x, u, dt)
        return x, x

    _, xs = jax.lax.scan(body, jnp.asarray(initial_pose, float), jnp.asarray(controls, float))
    return np.asarray(xs)


def clutter_slots(rate: float, tail: float = 1e-9) -> int:
    """Slots that hold Poisson(rate) clutter except with probability < tail."""
    return 0 if rate <= 0 else int(stats.poisson.isf(tail, rate)) + 1


def slots_needed(scenario: Scenario) -> int:
    """Slots a scan needs for every visible landmark plus the clutter tail."""
    sensor = scenario.sensor
    vis = jax.vmap(lambda x: jax.vmap(lambda m: sensor.in_view(x, m))(jnp.asarray(scenario.landmarks)))(jnp.asarray(scenario.truth_pose))
    return int(np.asarray(vis).sum(1).max()) + clutter_slots(scenario.clutter_rate)
