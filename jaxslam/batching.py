"""Mapping a per-run function over many runs: cache-sized chunks on every local device.

`map_runs(fn, *batched_args, chunk=...)` evaluates `fn` on each run (the
leading axis of every leaf of `batched_args`) and stacks the outputs. Runs
are processed in dispatches of `chunk` runs per device, vmapped, so that a
chunk's working set (for EKF-SLAM, `chunk` covariance matrices) stays in
cache; each dispatch shards its runs over `jax.local_devices()` (a 1-D mesh
with axis name "runs"). One compiled program serves every dispatch and any
number of runs: the last dispatch is padded by repeating its last run, and
the padding is dropped from the outputs. With a single device the code path
is the same.
"""
from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from jaxtyping import PyTree

RUNS_AXIS = "runs"


def num_runs(batched_args: PyTree) -> int:
    """The common leading size R of all leaves of `batched_args` (ValueError if they differ or are scalars)."""
    sizes = {np.shape(leaf)[0] if np.ndim(leaf) else None for leaf in jax.tree.leaves(batched_args)}
    if not sizes:
        raise ValueError("map_runs needs at least one batched argument")
    if None in sizes or len(sizes) != 1:
        raise ValueError(f"all batched arguments must share a leading runs axis, got leading sizes {sorted(s for s in sizes if s is not None)}" + (" and scalars" if None in sizes else ""))
    size = sizes.pop()
    if size < 1:
        raise ValueError("map_runs needs at least one run")
    return size


@functools.lru_cache(maxsize=32)
def _compiled(fn, devices: tuple):
    """jit(shard_map(vmap(fn))) over the runs axis of `devices`, and the input sharding."""
    mesh = Mesh(np.array(devices), (RUNS_AXIS,))
    spec = PartitionSpec(RUNS_AXIS)
    # check_vma=False: the per-run function need not annotate which of its values vary across devices
    mapped = jax.shard_map(jax.vmap(fn), mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)
    return jax.jit(mapped), NamedSharding(mesh, spec)


def map_runs(fn: Callable[..., PyTree], *batched_args: PyTree, chunk: int = 50, devices: Sequence[jax.Device] | None = None) -> PyTree:
    """fn applied to every run of `batched_args` (pytrees with leading axis R); outputs stacked over R.

    chunk: runs vmapped together on a device (cache-sized; capped at the runs
    per device). devices: the devices to shard the runs over (default
    `jax.local_devices()`). The compiled program is cached per (fn, devices)
    and chunk shape: pass the same `fn` object to reuse it.
    """
    runs = num_runs(batched_args)
    if int(chunk) < 1:
        raise ValueError(f"chunk must be positive, got {chunk}")
    devices = tuple(jax.local_devices() if devices is None else devices)
    if not devices:
        raise ValueError("map_runs needs at least one device")
    per_dispatch = len(devices) * min(int(chunk), math.ceil(runs / len(devices)))
    program, sharding = _compiled(fn, devices)
    parts = []
    for start in range(0, runs, per_dispatch):
        window = slice(start, start + per_dispatch)
        part = jax.tree.map(lambda a, window=window: _pad_runs(np.asarray(a[window]), per_dispatch), batched_args)
        parts.append(program(*jax.device_put(part, sharding)))
    return jax.tree.map(lambda *p: jnp.concatenate(p)[:runs], *parts)


def _pad_runs(a: np.ndarray, size: int) -> np.ndarray:
    """a with its last run repeated up to `size` runs."""
    extra = size - a.shape[0]
    return a if extra == 0 else np.concatenate([a, np.repeat(a[-1:], extra, axis=0)])
