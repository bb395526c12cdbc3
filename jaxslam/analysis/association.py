"""How well a filter with unknown association labelled a simulated run.

The filter's landmark slots are its own; a slot stands for the true landmark
whose observation created it (until the slot is freed and created again). A
valid observation of true landmark t (t = -1: clutter) is labelled right when
- it created a landmark and is the first sighting of t (t >= 0);
- it was paired with a slot created from t;
- it was given no landmark and is clutter (t = -1).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def association_accuracy(true_labels, valid, labels, created, num_true: int, capacity: int):
    """Right labels of one run.

    true_labels (T, K) int (-1 clutter), valid (T, K) bool, labels (T, K) int
    the filter's slots (-1 none), created (T, K) bool; num_true: number of true
    landmarks; capacity: the filter's map slots. Returns (right (T,) int32,
    observations (T,) int32, mispaired (T,) int32: paired with a slot of
    another landmark, or clutter paired with any) per step.
    """

    def body(carry, inputs):
        creator, seen = carry  # (capacity,) true landmark of each slot, (num_true,) sighted before
        truth, ok, label, new = inputs
        is_lm = truth >= 0
        t = jnp.clip(truth, 0, num_true - 1)
        first = is_lm & ~seen[t]
        new = ok & new
        paired = ok & (label >= 0) & ~new
        from_truth = is_lm & (creator[jnp.clip(label, 0, capacity - 1)] == truth)
        right = ok & jnp.where(new, first, jnp.where(paired, from_truth, ~is_lm))
        creator = creator.at[jnp.where(new, label, capacity)].set(truth, mode="drop")
        seen = seen.at[jnp.where(ok & is_lm, t, num_true)].set(True, mode="drop")
        counts = (jnp.sum(right), jnp.sum(ok), jnp.sum(paired & ~from_truth))
        return (creator, seen), tuple(c.astype(jnp.int32) for c in counts)

    init = (jnp.full(capacity, -1, jnp.int32), jnp.zeros(num_true, bool))
    inputs = (jnp.asarray(true_labels, jnp.int32), jnp.asarray(valid, bool), jnp.asarray(labels, jnp.int32), jnp.asarray(created, bool))
    _, counts = jax.lax.scan(body, init, inputs)
    return counts
