"""How well a filter with unknown association labelled a simulated run.

The filter's landmark slots are its own; a slot stands for the true landmark
whose observation created it (until the slot is freed and created again). A
valid observation of true landmark t (t = -1: clutter) is labelled right when
- it created a landmark and is the first sighting of t (t >= 0);
- it was paired with a slot created from t;
- it was given no landmark and is clutter (t = -1).
The counts also split the observations into detections of true landmarks
and clutter: detections labelled right, and clutter paired with a landmark
(clutter that creates a landmark, or is ignored, is not paired).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import ArrayLike, Bool, Int


class AssociationCounts(NamedTuple):
    """Per-step counts (T,) int32 of one run: right, observations (valid
    ones), mispaired (paired with a slot of another landmark, or clutter
    paired with any), detections (observations of true landmarks),
    detections_right, clutter, clutter_paired."""

    right: jax.Array
    observations: jax.Array
    mispaired: jax.Array
    detections: jax.Array
    detections_right: jax.Array
    clutter: jax.Array
    clutter_paired: jax.Array


def association_accuracy(
    true_labels: Int[ArrayLike, "T K"],
    valid: Bool[ArrayLike, "T K"],
    labels: Int[ArrayLike, "T K"],
    created: Bool[ArrayLike, "T K"],
    num_true: int,
    capacity: int,
) -> AssociationCounts:
    """Right labels of one run.

    true_labels (T, K) int (-1 clutter), valid (T, K) bool, labels (T, K) int
    the filter's slots (-1 none), created (T, K) bool; num_true: number of true
    landmarks; capacity: the filter's map slots. Returns the per-step
    `AssociationCounts`.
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
        detection, clutter = ok & is_lm, ok & ~is_lm
        counts = (right, ok, paired & ~from_truth, detection, detection & right, clutter, clutter & paired)
        return (creator, seen), tuple(jnp.sum(c).astype(jnp.int32) for c in counts)

    init = (jnp.full(capacity, -1, jnp.int32), jnp.zeros(num_true, bool))
    inputs = (jnp.asarray(true_labels, jnp.int32), jnp.asarray(valid, bool), jnp.asarray(labels, jnp.int32), jnp.asarray(created, bool))
    _, counts = jax.lax.scan(body, init, inputs)
    return AssociationCounts(*counts)
