"""The scenarios by name: `SCENARIOS` and `get_scenario`."""

from __future__ import annotations

from typing import Any

from jaxslam.sim.cluttered import clutter_carpark, phdslam3
from jaxslam.sim.scenarios import bench, dslam_grid, dualmap_pioneer, dualmap_square, huang_circle, webmap, webmap_clutter
from jaxslam.types import Scenario

SCENARIOS = {
    "bench": bench,
    "huang_circle": huang_circle,
    "webmap": webmap,
    "webmap_clutter": webmap_clutter,
    "clutter_carpark": clutter_carpark,
    "phdslam3": phdslam3,
    "dslam_grid": dslam_grid,
    "dualmap_square": dualmap_square,
    "dualmap_pioneer": dualmap_pioneer,
}
"""Scenario name -> builder (its options are the builder's arguments)."""


def get_scenario(name: str, steps: int | None = None, **options: Any) -> Scenario:
    """Build the named scenario; `steps` limits or sets its length."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known scenarios: {', '.join(sorted(SCENARIOS))}")
    builder = SCENARIOS[name]
    if steps is not None and name in ("bench", "huang_circle", "dualmap_square", "dualmap_pioneer"):
        if steps < 1:
            raise ValueError(f"steps must be positive, got {steps}")
        return builder(steps=steps, **options)
    return builder(**options).truncated(steps)
