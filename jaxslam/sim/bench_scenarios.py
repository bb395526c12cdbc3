"""The scenarios `jaxslam bench` times the filters on."""

from __future__ import annotations

import dataclasses
import functools

from jaxslam.sim.catalog import get_scenario
from jaxslam.types import Scenario

CLUTTER_DETECTION_PROB = 0.95
CLUTTER_RATE = 2.0
"""Mean clutter points per scan of the cluttered `bench`."""


def bench_scenario(steps: int, landmarks: int = 20) -> Scenario:
    """The `bench` scenario with T = `steps` steps and L = `landmarks` landmarks (at least 2)."""
    if landmarks < 2:
        raise ValueError(f"the bench scenario needs at least 2 landmarks, got {landmarks}")
    return get_scenario("bench", steps=steps, num_landmarks=landmarks)


@functools.lru_cache(maxsize=8)
def cluttered_bench(steps: int, landmarks: int = 20) -> Scenario:
    """`bench_scenario` with P_D = 0.95 and Poisson clutter of mean 2 points per scan, uniform over
    the field of view. The K = 8 nearest detections of a scan are kept and clutter gets only the
    slots they leave free, so a scan holds at most 8 measurements.

    One object per (steps, landmarks), so that the simulator's compiled program is reused.
    """
    return dataclasses.replace(bench_scenario(steps, landmarks), detection_prob=CLUTTER_DETECTION_PROB, clutter_rate=CLUTTER_RATE)
