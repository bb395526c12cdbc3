"""Filters by name: the families the filter modules declare, read by the command line, `bench`,
the Monte-Carlo runner and the experiments.

Every filter module declares a `jaxslam.filters.base.Family` (its filter
names, how to make one, its options); this module only collects them, so a
new family is one module and one line here. `make_filter` builds a filter by
name; `FILTERS` maps every name to its family; `OPTIONS` holds every
declared option by name (an option shared by several families, such as
`particles`, is one entry).
"""

from __future__ import annotations

from typing import Any

from jaxtyping import ArrayLike, Float

from jaxslam.filters import dslam, dualmap, eif, ekf, fastslam, mh_fastslam, rbphd, relmap
from jaxslam.filters.base import Built, Family, Option
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import SensorModel

FAMILIES: tuple[Family, ...] = (ekf.FAMILY, eif.FAMILY, fastslam.FAMILY, mh_fastslam.FAMILY, rbphd.FAMILY, dslam.FAMILY, relmap.FAMILY, dualmap.FAMILY)
FILTERS: dict[str, Family] = {name: family for family in FAMILIES for name in family.names}
"""Every filter name, with the family that builds it."""


def _collect_options() -> dict[str, tuple[Option, ...]]:
    """Every option name with its declarations (one per family that has it); they must agree on the type."""
    options: dict[str, tuple[Option, ...]] = {}
    for family in FAMILIES:
        for option in family.options:
            same = options.get(option.name, ())
            if same and same[0].type is not option.type:
                raise TypeError(f"option {option.name!r} is declared as {same[0].type.__name__} and {option.type.__name__}")
            if option not in same:
                options[option.name] = same + (option,)
    return options


OPTIONS: dict[str, tuple[Option, ...]] = _collect_options()


def family(name: str) -> Family:
    """The family of filter `name`; a ValueError naming the known filters otherwise."""
    if name not in FILTERS:
        raise ValueError(f"unknown filter {name!r}; known filters: {', '.join(sorted(FILTERS))}")
    return FILTERS[name]


def option_for(name: str, option: str) -> Option:
    """The declaration of `option` for filter `name`; a ValueError when it does not apply."""
    declared = family(name).option(option)
    if declared is None or not declared.applies_to(name):
        users = sorted(n for n, f in FILTERS.items() if (o := f.option(option)) is not None and o.applies_to(n))
        raise ValueError(f"option {option!r} does not apply to {name}" + (f" (it applies to {', '.join(users)})" if users else ""))
    return declared


def make_filter(
    name: str,
    motion: MotionModel,
    sensor: SensorModel,
    num_landmarks: int,
    dt: float,
    control_cov: Float[ArrayLike, "m m"],
    meas_cov: Float[ArrayLike, "2 2"],
    *,
    slots: int | None = None,
    **options: Any,
) -> Built:
    """The named filter and its params for the given models, map capacity L, step dt [s],
    noise covariances and K = `slots` observation slots per scan.

    options: the family's declared options (`FILTERS[name].options`); None
    means the option's default. An option the filter does not declare, or
    a value outside its choices, is a ValueError.
    """
    chosen = family(name)
    if num_landmarks < 1:
        raise ValueError(f"the map capacity must be positive, got {num_landmarks}")
    given = {}
    for key, value in options.items():
        declared = option_for(name, key)
        if value is None:
            continue
        if declared.choices is not None and isinstance(value, str) and value not in declared.choices:
            raise ValueError(f"{key} for {name} must be one of {', '.join(declared.choices)}, got {value!r}")
        given[key] = value
    return chosen.make(name, motion, sensor, num_landmarks, dt, control_cov, meas_cov, slots=slots, **given)


def scenario_options(name: str, sensing: dict) -> dict:
    """The options of filter `name` whose defaults come from a scenario's sensing
    ({"detection_prob", "clutter_rate", "gates"}), with those defaults (None-valued ones left out)."""
    out = {}
    for option in family(name).options:
        if option.from_scenario is not None and option.applies_to(name):
            value = option.from_scenario(sensing)
            if value is not None:
                out[option.name] = value
    return out
