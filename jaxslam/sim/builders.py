"""What the scenario builders and the simulator share: noise-free
trajectories and the number of observation slots a scan needs."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float
from scipy import stats

from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import SensorModel
from jaxslam.types import Scenario


def integrate(motion: MotionModel, initial_pose: Float[ArrayLike, " D"], controls: Float[ArrayLike, "T m"], dt: float) -> np.ndarray:
    """Noise-free trajectory (T, D) of `motion` from initial_pose (D,): the state after each
    control (T, m), step dt [s]; a `Scenario`'s truth_pose for a model with D = 3."""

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
    visible = _visible_counts(scenario.sensor, jnp.asarray(scenario.truth_pose), jnp.asarray(scenario.landmarks))
    return int(np.asarray(visible).max()) + clutter_slots(scenario.clutter_rate)


@functools.partial(jax.jit, static_argnums=0)
def _visible_counts(sensor: SensorModel, poses: Float[ArrayLike, "T 3"], landmarks: Float[ArrayLike, "L 2"]) -> jax.Array:
    """(T,) the landmarks in view from each pose: one compiled program per sensor and shapes
    (op by op, the vmapped test would compile each of its operations)."""
    return jnp.sum(jax.vmap(lambda x: jax.vmap(lambda m: sensor.in_view(x, m))(landmarks))(poses), axis=1)
