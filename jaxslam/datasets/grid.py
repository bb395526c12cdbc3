"""The uniform time grid shared by the data-set loaders.

A grid of T steps starts at time t0 [s] with spacing dt [s]. Step k covers
[t0 + k dt, t0 + (k + 1) dt] and ends at its grid time t0 + (k + 1) dt, the
time of the pose it produces (the SimData convention: step k applies
controls[k], then observes at truth_pose[k]); the initial pose is at t0.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Bool, Float, Int


def step_times(t0: float, dt: float, steps: int) -> Float[np.ndarray, " steps"]:
    """Grid times (steps,) [s] at which the steps end: t0 + (k + 1) dt."""
    return t0 + dt * np.arange(1, steps + 1)


def hold_means(times: Float[np.ndarray, " N"], values: Float[np.ndarray, "N m"], t0: float, dt: float, steps: int) -> Float[np.ndarray, "steps m"]:
    """Time-weighted means of zero-order-held records over each grid step.

    times (N,) non-decreasing [s], values (N, m): record i holds from times[i]
    until times[i + 1] (the last one from times[-1] on); the grid must start
    at or after times[0]. Returns (steps, m): the integral of the held signal
    over step k divided by dt.
    """
    times = np.asarray(times, float)
    values = np.asarray(values, float)
    edges = t0 + dt * np.arange(steps + 1)
    cum = np.concatenate([np.zeros((1, values.shape[1])), np.cumsum(values[:-1] * np.diff(times)[:, None], axis=0)])
    i = np.clip(np.searchsorted(times, edges, side="right") - 1, 0, None)
    integral = cum[i] + values[i] * (edges - times[i])[:, None]
    return np.diff(integral, axis=0) / dt


def nearest_step(times: Float[np.ndarray, " N"], t0: float, dt: float, steps: int) -> Int[np.ndarray, " N"]:
    """Step whose grid time is nearest to each time (int (N,)); -1 for times
    nearer to t0 or beyond the last step."""
    k = np.rint((np.asarray(times, float) - t0) / dt).astype(np.int64) - 1
    return np.where((k >= 0) & (k < steps), k, -1)


def pack_slots(
    step: Int[np.ndarray, " N"], priority: Float[np.ndarray, " N"] | Int[np.ndarray, " N"], steps: int, max_slots: int | None
) -> tuple[Int[np.ndarray, " N"], int]:
    """Slot of each item in its step's padded scan, best priority first.

    step (N,) int (-1 = not placed), priority (N,) (smaller is better). Returns
    (slot (N,) int, -1 for items not placed or beyond `max_slots` slots;
    K, the slot count: the fullest step's count, or `max_slots` when given).
    """
    step = np.asarray(step, np.int64)
    order = np.lexsort((np.asarray(priority, float), step))
    sorted_step = step[order]
    rank = np.arange(step.size) - np.searchsorted(sorted_step, sorted_step, side="left")
    slot = np.full(step.size, -1, np.int64)
    placed = sorted_step >= 0
    slot[order[placed]] = rank[placed]
    fullest = int(rank[placed].max()) + 1 if placed.any() else 0
    k = fullest if max_slots is None else int(max_slots)
    slot[slot >= k] = -1
    return slot, k


def scatter_slots(
    step: Int[np.ndarray, " N"], slot: Int[np.ndarray, " N"], z: Float[np.ndarray, "N 2"], label: Int[np.ndarray, " N"], steps: int, k: int
) -> tuple[Float[np.ndarray, "steps k 2"], Bool[np.ndarray, "steps k"], Int[np.ndarray, "steps k"]]:
    """Padded scans from placed items: step, slot (N,) (-1 = not placed),
    z (N, 2), label (N,). Returns z (steps, k, 2), valid (steps, k), label (steps, k)."""
    out_z = np.zeros((steps, k, 2))
    out_valid = np.zeros((steps, k), bool)
    out_label = np.full((steps, k), -1, np.int32)
    keep = (np.asarray(step) >= 0) & (np.asarray(slot) >= 0)
    s, j = np.asarray(step)[keep], np.asarray(slot)[keep]
    out_z[s, j] = np.asarray(z)[keep]
    out_valid[s, j] = True
    out_label[s, j] = np.asarray(label)[keep]
    return out_z, out_valid, out_label
