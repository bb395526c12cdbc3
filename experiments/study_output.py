"""What the experiment scripts write into their output folder: PNG figures, the study's JSON and the filtering time of their chunk stores.

Figures are drawn with `jaxslam.plotting`'s helpers (re-exported here): `new_figure` and `save_png` (Agg canvas,
constrained layout, atomic write), `draw_series` (long series binned), `draw_bounds`, `log_scale`, `legend_outside`.
"""

from __future__ import annotations

import json
import os

from jaxslam import files
from jaxslam.plotting import draw_bounds, draw_series, legend_outside, log_scale, new_figure, save_png

__all__ = ["draw_bounds", "draw_series", "legend_outside", "log_scale", "new_figure", "save_png", "write_json", "write_study", "filtering_time"]


def write_json(path, data) -> str:
    """Write `data` to `path` as indented strict JSON, atomically (`jaxslam.files.write_json`), and return the path."""
    files.write_json(path, data)
    return path


def write_study(out_dir, filename: str, study: dict, figures: list) -> dict:
    """Write `study` with the paths of its `figures` (key "figures", last) to out_dir/filename as indented JSON (atomically),
    say so on stdout and return the study."""
    study["figures"] = figures
    path = write_json(os.path.join(out_dir, filename), study)
    print(f"wrote {path} and {len(figures)} figures")
    return study


def filtering_time(store: str, fingerprint: dict, seconds: float) -> float:
    """Seconds spent filtering a chunk store, summed over the completed calls that
    filled it (kept in store/wall.json with the study's fingerprint; a call that
    only reads finished chunks adds its few seconds)."""
    path = os.path.join(store, "wall.json")
    total = seconds
    if os.path.exists(path):
        with open(path) as f:
            kept = json.load(f)
        if kept["fingerprint"] == json.loads(files.json_text(fingerprint)):
            total += kept["seconds"]
    write_json(path, {"fingerprint": fingerprint, "seconds": total})
    return total
