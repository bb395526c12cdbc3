"""Batched simulation: noisy controls and padded observation slots for R runs.

Run r draws all its noise from `jax.random.fold_in(key, r)`, so a run's data
do not depend on how the runs are chunked: simulating runs 0-99 at once or
as ten chunks of ten gives the same arrays.

Step t applies controls[:, t] (the noise-free control plus control noise)
and then observes at truth_pose[:, t] when t is an observation step
((t + 1) % obs_every == 0). Each landmark in the field of view is detected
with probability `detection_prob` and measured with noise N(0, meas_cov);
Poisson clutter (mean `clutter_rate`, uniform over the field of view, label
-1) is added; detections fill the slots nearest first, then clutter.

The compiled simulator takes the scenario's numbers as arguments and pads
runs and steps to the next power of two (at least 8 runs and 32 steps):
scenarios that differ only in their numbers, or in sizes of the same class,
share one program. The padding changes nothing: every random draw is a
prefix of the padded draw.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from jaxslam.linalg import wrap_angle
from jaxslam.models.sensors import RangeBearing, SensorModel, sample_clutter
from jaxslam.sim.builders import clutter_slots, slots_needed
from jaxslam.types import Scenario, SimData


def observation_slots(scenario: Scenario, max_obs: int | None = None) -> int:
    """K, the observation slots of every scan `simulate` makes: `max_obs` (default the scenario's),
    at most the landmarks plus the clutter tail."""
    k_slots = scenario.max_obs if max_obs is None else int(max_obs)
    return min(k_slots, len(scenario.landmarks) + clutter_slots(scenario.clutter_rate))


class _SimArrays(NamedTuple):
    """A scenario's numbers, as arguments of the compiled simulator (so that a new scenario
    of the same structure and size class reuses it): controls (T, m), truth (T, 3) and
    landmarks (L, 2) [m]; control_std (m,) and meas_std (2,) noise standard deviations;
    detection_prob and clutter_rate (mean points per scan) scalars."""

    controls: Float[Array, "T m"]
    truth: Float[Array, "T 3"]
    landmarks: Float[Array, "L 2"]
    control_std: Float[Array, " m"]
    meas_std: Float[Array, " 2"]
    detection_prob: Float[Array, ""]
    clutter_rate: Float[Array, ""]


def _simulate_run(key, arrays: _SimArrays, sensor: SensorModel, k_slots: int, c_slots: int, obs_every: int):
    truth, lms = arrays.truth, arrays.landmarks
    t_steps, n_lm = truth.shape[0], lms.shape[0]
    k_u, k_z, k_d, k_c = jax.random.split(key, 4)
    controls = arrays.controls + jax.random.normal(k_u, arrays.controls.shape) * arrays.control_std

    zs = jax.vmap(lambda x: jax.vmap(lambda m: sensor.h(x, m))(lms))(truth)  # (T, L, 2)
    seen = jax.vmap(lambda x: jax.vmap(lambda m: sensor.in_view(x, m))(lms))(truth)
    seen = seen & (jax.random.uniform(k_d, (t_steps, n_lm)) < arrays.detection_prob)
    zs = zs + jax.random.normal(k_z, zs.shape) * arrays.meas_std
    if isinstance(sensor, RangeBearing):  # bearings in (-pi, pi]; other sensors' second entry is no angle
        zs = zs.at[..., 1].set(wrap_angle(zs[..., 1]))
    labels = jnp.broadcast_to(jnp.arange(n_lm, dtype=jnp.int32), (t_steps, n_lm))

    if c_slots:
        cz, cvalid = jax.vmap(lambda k: sample_clutter(k, sensor, arrays.clutter_rate, c_slots))(jax.random.split(k_c, t_steps))
        zs = jnp.concatenate([zs, cz], axis=1)
        seen = jnp.concatenate([seen, cvalid], axis=1)
        labels = jnp.concatenate([labels, jnp.full((t_steps, c_slots), -1, jnp.int32)], axis=1)
    # detections nearest first, then clutter, then empty slots
    rank = jnp.where(seen, zs[..., 0] + jnp.where(labels < 0, 1e9, 0.0), jnp.inf)
    order = jnp.argsort(rank, axis=1)[:, :k_slots]
    take = lambda a: jnp.take_along_axis(a, order if a.ndim == 2 else order[..., None], axis=1)  # noqa: E731
    z, valid, label = take(zs), take(seen), take(labels)
    obs_step = (jnp.arange(t_steps) + 1) % obs_every == 0
    valid = valid & obs_step[:, None]
    z = jnp.where(valid[..., None], z, 0.0)
    label = jnp.where(valid, label, -1)
    return controls, z, valid, label


@functools.partial(jax.jit, static_argnums=(2, 3, 4, 5))
def _simulate_batch(keys, arrays: _SimArrays, sensor: SensorModel, k_slots: int, c_slots: int, obs_every: int):
    return jax.vmap(lambda k: _simulate_run(k, arrays, sensor, k_slots, c_slots, obs_every))(keys)


def _size_class(n: int, smallest: int) -> int:
    """The next power of two >= max(n, smallest): runs and steps are padded to it, so that
    one compiled simulator serves every size in the class."""
    return 1 << (max(n, smallest) - 1).bit_length()


def _padded_arrays(scenario: Scenario) -> _SimArrays:
    """The scenario's arrays with its T steps padded to their size class (the last control
    and pose repeated; the padded steps are dropped after simulation)."""
    t_pad = _size_class(scenario.steps, 32) - scenario.steps
    pad = lambda a: np.concatenate([a, np.repeat(a[-1:], t_pad, axis=0)])  # noqa: E731
    return _SimArrays(
        pad(np.asarray(scenario.controls, float)),
        pad(np.asarray(scenario.truth_pose, float)),
        np.asarray(scenario.landmarks, float),
        np.sqrt(np.diag(scenario.control_cov)),
        np.sqrt(np.diag(scenario.meas_cov)),
        np.asarray(scenario.detection_prob, float),
        np.asarray(scenario.clutter_rate, float),
    )


def simulate(scenario: Scenario, runs: int, key: PRNGKeyArray, first_run: int = 0, max_obs: int | None = None) -> SimData:
    """Simulate runs first_run .. first_run + runs - 1 of `scenario`.

    max_obs overrides the scenario's K. Unless the scenario keeps the nearest
    K by design, K must hold every visible landmark (and the clutter tail): a
    smaller K is a ValueError.
    """
    if runs < 1:
        raise ValueError(f"runs must be positive, got {runs}")
    k_slots = scenario.max_obs if max_obs is None else int(max_obs)
    if k_slots < 1:
        raise ValueError(f"max_obs must be positive, got {k_slots}")
    if not scenario.truncate_nearest:
        need = slots_needed(scenario)
        if k_slots < need:
            raise ValueError(f"max_obs={k_slots} is smaller than needed for scenario {scenario.name!r}: up to {need} observations per scan")
    c_slots = clutter_slots(scenario.clutter_rate)
    keys = jax.vmap(lambda r: jax.random.fold_in(key, r))(jnp.arange(first_run, first_run + _size_class(runs, 8)))
    batch = _simulate_batch(keys, _padded_arrays(scenario), scenario.sensor, k_slots, c_slots, int(scenario.obs_every))
    controls, z, valid, label = (np.asarray(a)[:runs, : scenario.steps] for a in batch)
    rep = lambda a: np.broadcast_to(np.asarray(a, float), (runs,) + np.shape(a)).copy()  # noqa: E731
    return SimData(controls, z, valid, label, rep(scenario.initial_pose), rep(scenario.truth_pose), rep(scenario.landmarks), float(scenario.dt))

