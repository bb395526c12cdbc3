"""A particle filter over a whole sequence: `lax.scan` of its step over time."""

from __future__ import annotations

from typing import Callable

import jax
from jax import lax


def filter_sequence(init: Callable, step: Callable, controls, observations, key):
    """Scan `step` over T steps from the state `init` makes.

    init(key) -> state; step(state, control, obs, key) -> (state, output);
    controls (T, m), observations with leading axis T. `key` is split into
    the key of `init` and T step keys. Returns (final state, outputs stacked over T).
    """
    k_init, k_steps = jax.random.split(key)

    def body(state, inputs):
        u, obs, k = inputs
        return step(state, u, obs, k)

    return lax.scan(body, init(k_init), (controls, observations, jax.random.split(k_steps, controls.shape[0])))
