"""Loaders of real data sets into the data-file arrays of jaxslam (`SimData`,
`DataMeta`): UTIAS MRCLAM (known association, Vicon truth) and Victoria Park
(unknown association, GPS reference). Compact copies ship in jaxslam/data:
`MRCLAM6_SLICE` (a folder) and `VICTORIA_PARK` (an `.npz`)."""

from __future__ import annotations

from jaxslam.datasets.mrclam import SHIPPED as MRCLAM6_SLICE
from jaxslam.datasets.mrclam import load_mrclam
from jaxslam.datasets.victoria_park import SHIPPED as VICTORIA_PARK
from jaxslam.datasets.victoria_park import (
    GpsTrack,
    VictoriaParkRaw,
    load_victoria_park,
    read_victoria_park_raw,
    write_victoria_park_raw,
)

__all__ = [
    "MRCLAM6_SLICE",
    "VICTORIA_PARK",
    "GpsTrack",
    "VictoriaParkRaw",
    "load_mrclam",
    "load_victoria_park",
    "read_victoria_park_raw",
    "write_victoria_park_raw",
]
