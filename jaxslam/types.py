"""Shared pytrees: the containers every filter, simulator and loader speaks."""

from __future__ import annotations

from typing import NamedTuple

import jax


class Observations(NamedTuple):
    """The measurements of one scan (or a batch of scans, with leading axes).

    z:     (..., K, 2) measurement per slot (range [m], bearing [rad] for the
           range-bearing sensor).
    valid: (..., K) bool, True where the slot holds a measurement.
    label: (..., K) int32, true landmark index, -1 for clutter or unknown.
           Filters that solve association themselves ignore it.
    """

    z: jax.Array
    valid: jax.Array
    label: jax.Array


class Gaussian(NamedTuple):
    """A Gaussian density: mean (..., n), cov (..., n, n)."""

    mean: jax.Array
    cov: jax.Array
