"""What the experiment scripts write into their output folder: PNG figures, the study's JSON and the filtering time of their chunk stores.

Figures are drawn on matplotlib's Agg canvas directly (no window, no global backend, no figure left open).
"""

from __future__ import annotations

import json
import os

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jaxslam import files


def new_figure(width: float, height: float, rows: int = 1, cols: int = 1):
    """(figure, list of its rows x cols axes, row by row) of width x height inches on an Agg canvas."""
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    return fig, [fig.add_subplot(rows, cols, i + 1) for i in range(rows * cols)]


def save_png(fig, path, dpi: int = 120):
    """Lay the figure out tightly, write it to `path` as PNG and return the path."""
    fig.tight_layout()
    with files.atomic_write(path) as f:
        fig.savefig(f, dpi=dpi, format="png")
    return path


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
