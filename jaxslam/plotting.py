"""Figures for SLAM studies: trajectory and map, consistency curves, RMSE.

Each `plot_*` function takes plain arrays (NumPy or JAX) and a file path,
writes a PNG there (atomically, see `jaxslam.files`) and returns the path.
Figures are drawn on matplotlib's Agg canvas directly, so no window is
opened, no global backend is changed and no figure is left open.

The drawing helpers are shared by the command line and the experiments, so
every figure follows the same rules: `new_figure` / `save_png` (constrained
layout), `draw_series` (a series longer than `MAX_POINTS` is drawn as the
median of equal bins of steps with a 5-95 % band, not as a solid block of
lines), `draw_bounds` (chi-square bounds as a shaded band), `log_scale` (a
logarithmic axis named in its label) and `legend_outside` (the legend to
the right of the axes, never over the data).
"""

from __future__ import annotations

import os
import warnings
from typing import Any

import numpy as np
from jaxtyping import Bool, Float
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jaxslam.files import atomic_write

__all__ = [
    "MAX_POINTS",
    "new_figure",
    "save_png",
    "draw_series",
    "draw_bounds",
    "log_scale",
    "legend_outside",
    "covariance_ellipse",
    "plot_trajectory_map",
    "plot_consistency",
    "plot_anees_comparison",
    "plot_rmse",
    "plot_tuning",
    "plot_bounds_against_landmarks",
]

_LOG_RANGE = 100.0
MAX_POINTS = 500
"""The most points a drawn series has (about one per pixel of a figure's axes at 120 dpi): longer ones are binned (`draw_series`)."""
BAND_PERCENTILES = (5.0, 95.0)
Bounds = tuple[float | Float[np.ndarray, " T"], float | Float[np.ndarray, " T"]]
"""(lower, upper): scalars, or one value per step (T,)."""


def covariance_ellipse(mean: Float[np.ndarray, " 2"], cov: Float[np.ndarray, "2 2"], n_sigma: float = 3.0, num_points: int = 64) -> Float[np.ndarray, "num_points 2"]:
    """Points of the n_sigma ellipse {x : (x-m)^T P^{-1} (x-m) = n_sigma^2}.

    mean (2,), cov (2, 2) symmetric positive semi-definite. Returns
    (num_points, 2), closed (the last point equals the first).
    """
    mean = np.asarray(mean, dtype=float)
    cov = np.asarray(cov, dtype=float)
    if mean.shape != (2,) or cov.shape != (2, 2):
        raise ValueError(f"mean must be (2,) and cov (2, 2), got {mean.shape} and {cov.shape}")
    eigval, eigvec = np.linalg.eigh(0.5 * (cov + cov.T))
    angles = np.linspace(0.0, 2.0 * np.pi, num_points)
    circle = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    return mean + n_sigma * (circle * np.sqrt(np.clip(eigval, 0.0, None))) @ eigvec.T


def _ellipse_path(means, covs, n_sigma):
    """All ellipses in one (N, 2) polyline separated by NaN rows (one legend entry)."""
    pieces = []
    for m, P in zip(means, covs):
        pieces.append(covariance_ellipse(m, P, n_sigma))
        pieces.append(np.full((1, 2), np.nan))
    return np.concatenate(pieces) if pieces else np.zeros((0, 2))


def new_figure(width: float, height: float, rows: int = 1, cols: int = 1) -> tuple[Figure, list[Axes]]:
    """(figure, its rows x cols axes row by row) of width x height inches on an Agg canvas, constrained layout
    (room is made for titles and for legends outside the axes)."""
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, [fig.add_subplot(rows, cols, i + 1) for i in range(rows * cols)]


def save_png(fig: Figure, path: str | os.PathLike, dpi: int = 120) -> str | os.PathLike:
    """Write the figure to `path` as PNG (atomically) and return the path."""
    with atomic_write(path) as f:
        fig.savefig(f, dpi=dpi, format="png")
    return path


def _binned(x: np.ndarray, y: np.ndarray, max_points: int, q: tuple[float, ...]) -> tuple[np.ndarray, int, np.ndarray]:
    """(centres (B,) of B <= max_points bins of `width` consecutive steps (the last one may be shorter),
    width, percentiles q of y per bin (len(q), B)), NaN ignored (a bin of NaN only stays NaN)."""
    width = -(-x.shape[0] // max_points)
    pad = -x.shape[0] % width
    x_bins, y_bins = (np.concatenate([v, np.full(pad, np.nan)]).reshape(-1, width) for v in (x, y))
    with warnings.catch_warnings():  # a bin of NaN only (no observation there)
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(x_bins, axis=1), width, np.nanpercentile(y_bins, q, axis=1)


def draw_series(ax: Axes, x: Float[np.ndarray, " T"], y: Float[np.ndarray, " T"], label: str | None = None, color: str = "C0", ls: str = "-", lw: float = 1.0, max_points: int = MAX_POINTS) -> None:
    """Draw y (T,) over x (T,) as a line; where T > max_points, as the median of bins of consecutive steps
    (at most max_points bins) with the bins' 5-95 % band, so a long run stays readable."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.shape[0] <= max_points:
        ax.plot(x, y, color=color, ls=ls, lw=lw, label=label)
        return
    centres, width, (low, median, high) = _binned(x, y, max_points, (BAND_PERCENTILES[0], 50.0, BAND_PERCENTILES[1]))
    ax.plot(centres, median, color=color, ls=ls, lw=lw, label=None if label is None else f"{label} (median of {width} steps)")
    lo_q, hi_q = BAND_PERCENTILES
    ax.fill_between(centres, low, high, color=color, alpha=0.25, lw=0, label=None if label is None else f"{label}, {lo_q:g}-{hi_q:g} % of {width} steps")


def draw_bounds(ax: Axes, x: Float[np.ndarray, " T"], bounds: Bounds, label: str = "95 % chi-square bounds", max_points: int = MAX_POINTS) -> None:
    """Shade the band between bounds (lo, hi): scalars (a horizontal band) or (T,) arrays over x (T,), the
    arrays' per-bin medians where T > max_points. NaN (no test at a step) leaves a gap."""
    if len(bounds) != 2:
        raise ValueError(f"bounds must be a pair (lo, hi), got {len(bounds)} entries")
    x = np.asarray(x, dtype=float)
    lo, hi = (np.asarray(b, dtype=float) for b in bounds)
    style = dict(color="0.5", alpha=0.3, lw=0, label=label, zorder=0)
    if lo.ndim == 0 and hi.ndim == 0:
        ax.axhspan(float(lo), float(hi), **style)
        return
    lo, hi = (np.broadcast_to(b, x.shape) if b.ndim == 0 else b for b in (lo, hi))
    _check_shape("bounds", lo, x.shape)
    _check_shape("bounds", hi, x.shape)
    if x.shape[0] > max_points:
        centres, _, (lo,) = _binned(x, lo, max_points, (50.0,))
        _, _, (hi,) = _binned(x, hi, max_points, (50.0,))
        x = centres
    ax.fill_between(x, lo, hi, **style)


def log_scale(ax: Axes, label: str, axis: str = "y") -> None:
    """A logarithmic `axis` ("x" or "y"), said in its label: `label` (log scale)."""
    if axis not in ("x", "y"):
        raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
    getattr(ax, f"set_{axis}scale")("log")
    getattr(ax, f"set_{axis}label")(f"{label} (log scale)")


def legend_outside(ax: Axes, **kwargs: Any) -> None:
    """The axes' legend to the right of the axes, top-aligned, outside the data (small font unless given)."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, **{"fontsize": "small", **kwargs})


def _check_shape(name, x, shape):
    if x.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {x.shape}")


def plot_trajectory_map(
    path: str | os.PathLike,
    truth_pose: Float[np.ndarray, "T 3"],
    est_pose: Float[np.ndarray, "T 3"],
    landmarks_true: Float[np.ndarray, "L_true 2"],
    landmark_means: Float[np.ndarray, "L 2"],
    landmark_covs: Float[np.ndarray, "L 2 2"],
    active: Bool[np.ndarray, " L"],
    pose_covs: Float[np.ndarray, "T 3 3"] | None = None,
    every: int | None = None,
    n_sigma: float = 3.0,
    title: str | None = None,
    figsize: tuple[float, float] = (7.0, 7.0),
    dpi: int = 120,
) -> str | os.PathLike:
    """True and estimated trajectory and map with n_sigma (3) ellipses.

    truth_pose, est_pose (T, 3) [m, m, rad]; landmarks_true (L_true, 2) [m];
    landmark_means (L, 2) [m], landmark_covs (L, 2, 2), active (L,) bool
    (only active landmarks are drawn); pose_covs (T, 3, 3) or None: position
    ellipses drawn every `every` steps (default: about 10 along the track).
    Equal axes. Returns path.
    """
    truth_pose = np.asarray(truth_pose, dtype=float)
    est_pose = np.asarray(est_pose, dtype=float)
    landmarks_true = np.asarray(landmarks_true, dtype=float)
    landmark_means = np.asarray(landmark_means, dtype=float)
    landmark_covs = np.asarray(landmark_covs, dtype=float)
    active = np.asarray(active, dtype=bool)
    if truth_pose.ndim != 2 or truth_pose.shape[1] != 3:
        raise ValueError(f"truth_pose must have shape (T, 3), got {truth_pose.shape}")
    T = truth_pose.shape[0]
    _check_shape("est_pose", est_pose, (T, 3))
    if landmarks_true.ndim != 2 or landmarks_true.shape[1] != 2:
        raise ValueError(f"landmarks_true must have shape (L, 2), got {landmarks_true.shape}")
    if landmark_means.ndim != 2 or landmark_means.shape[1] != 2:
        raise ValueError(f"landmark_means must have shape (L, 2), got {landmark_means.shape}")
    L = landmark_means.shape[0]
    _check_shape("landmark_covs", landmark_covs, (L, 2, 2))
    _check_shape("active", active, (L,))
    if every is None:
        every = max(1, T // 10)
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")

    fig, (ax,) = new_figure(*figsize)
    ax.plot(truth_pose[:, 0], truth_pose[:, 1], "k-", lw=1.2, label="true trajectory")
    ax.plot(est_pose[:, 0], est_pose[:, 1], "C0--", lw=1.2, label="estimated trajectory")
    ax.plot(landmarks_true[:, 0], landmarks_true[:, 1], "k+", ms=8, label="true landmarks")
    means = landmark_means[active]
    ax.plot(means[:, 0], means[:, 1], "C3.", ms=6, label="estimated landmarks")
    if means.shape[0] > 0:
        ring = _ellipse_path(means, landmark_covs[active], n_sigma)
        ax.plot(ring[:, 0], ring[:, 1], "C3-", lw=0.8, label=f"landmark {n_sigma:g}-sigma")
    if pose_covs is not None:
        pose_covs = np.asarray(pose_covs, dtype=float)
        _check_shape("pose_covs", pose_covs, (T, 3, 3))
        idx = np.arange(0, T, every)
        ring = _ellipse_path(est_pose[idx, :2], pose_covs[idx, :2, :2], n_sigma)
        ax.plot(ring[:, 0], ring[:, 1], "C0-", lw=0.8, label=f"pose {n_sigma:g}-sigma")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)
    legend_outside(ax)
    return save_png(fig, path, dpi)


def _as_curve(name, x, T):
    x = np.asarray(x, dtype=float)
    _check_shape(name, x, (T,))
    return x


def _log_if_wide(ax, ylabel, *arrays):
    """`log_scale` where the positive finite values span more than a factor of 100, else a linear `ylabel`."""
    values = np.concatenate([np.ravel(np.asarray(a, dtype=float)) for a in arrays])
    values = values[np.isfinite(values) & (values > 0)]
    if values.size and values.max() / values.min() > _LOG_RANGE:
        log_scale(ax, ylabel)
    else:
        ax.set_ylabel(ylabel)


def plot_consistency(
    path: str | os.PathLike,
    t: Float[np.ndarray, " T"],
    anees: Float[np.ndarray, " T"],
    bounds: Bounds,
    anis: Float[np.ndarray, " T"] | None = None,
    anis_bounds: Bounds | None = None,
    label: str | None = None,
    title: str | None = None,
    bounds_label: str = "95 % chi-square bounds",
    xlabel: str = "time [s]",
    figsize: tuple[float, float] = (8.0, 5.0),
    dpi: int = 120,
) -> str | os.PathLike:
    """ANEES (and optionally ANIS) over time with their chi-square bounds as a band.

    t (T,) [s or steps]; anees (T,); bounds (lo, hi) as scalars or (T,)
    arrays; anis (T,) or None with anis_bounds (lo, hi) likewise (for the
    dof-normalised ANIS pass normalised bounds); label names the curves (the
    filter), title the figure (e.g. filter, scenario and run count),
    bounds_label the band. The y
    axis is logarithmic, and says so, where the plotted values span more than
    a factor of 100; series longer than `MAX_POINTS` are binned
    (`draw_series`). Returns path.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t must have shape (T,), got {t.shape}")
    anees = _as_curve("anees", anees, t.shape[0])
    if anis is not None and anis_bounds is None:
        raise ValueError("anis_bounds must be given with anis")
    panels = [("ANEES (pose)", anees, bounds, "C0")]
    if anis is not None:
        panels.append(("ANIS (per dof)", _as_curve("anis", anis, t.shape[0]), anis_bounds, "C1"))
    fig, axes = new_figure(*figsize, rows=len(panels))
    for ax, (ylabel, curve, curve_bounds, color) in zip(axes, panels):
        draw_bounds(ax, t, curve_bounds, label=bounds_label)
        draw_series(ax, t, curve, label=label, color=color)
        _log_if_wide(ax, ylabel, curve, *curve_bounds)
        legend_outside(ax)
    if title:
        axes[0].set_title(title)
    axes[-1].set_xlabel(xlabel)
    return save_png(fig, path, dpi)


def plot_anees_comparison(
    path: str | os.PathLike,
    t: Float[np.ndarray, " T"],
    curves: dict[str, Float[np.ndarray, " T"]],
    bounds: Bounds,
    ylabel: str = "ANEES",
    title: str | None = None,
    bounds_label: str = "95 % chi-square bounds",
    xlabel: str = "time [s]",
    figsize: tuple[float, float] = (8.0, 4.0),
    dpi: int = 120,
) -> str | os.PathLike:
    """Several filters' ANEES curves on one axis with their shared bounds as a band.

    t (T,); curves: dict label -> (T,); bounds (lo, hi) scalars or (T,)
    arrays, labelled bounds_label. Logarithmic y axis, named, where the values span more than a
    factor of 100; long series binned (`draw_series`). Returns path.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t must have shape (T,), got {t.shape}")
    if not curves:
        raise ValueError("curves must hold at least one labelled curve")
    fig, (ax,) = new_figure(*figsize)
    draw_bounds(ax, t, bounds, label=bounds_label)
    values = []
    for i, (name, curve) in enumerate(curves.items()):
        curve = _as_curve(f"curves[{name!r}]", curve, t.shape[0])
        draw_series(ax, t, curve, label=str(name), color=f"C{i % 10}")
        values.append(curve)
    _log_if_wide(ax, ylabel, *values, *bounds)
    ax.set_xlabel(xlabel)
    if title:
        ax.set_title(title)
    legend_outside(ax)
    return save_png(fig, path, dpi)


def plot_rmse(
    path: str | os.PathLike,
    t: Float[np.ndarray, " T"],
    pos_rmse: Float[np.ndarray, " T"],
    heading_rmse_deg: Float[np.ndarray, " T"],
    label: str,
    title: str | None = None,
    xlabel: str = "time [s]",
    figsize: tuple[float, float] = (8.0, 5.0),
    dpi: int = 120,
) -> str | os.PathLike:
    """Position RMSE [m] and heading RMSE [deg] over time, two panels.

    t (T,), pos_rmse (T,) [m], heading_rmse_deg (T,) [deg]; label names the
    curves (the filter), title the figure; long series binned
    (`draw_series`). Returns path.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t must have shape (T,), got {t.shape}")
    pos_rmse = _as_curve("pos_rmse", pos_rmse, t.shape[0])
    heading_rmse_deg = _as_curve("heading_rmse_deg", heading_rmse_deg, t.shape[0])
    fig, axes = new_figure(*figsize, rows=2)
    for ax, curve, ylabel in zip(axes, (pos_rmse, heading_rmse_deg), ("position RMSE [m]", "heading RMSE [deg]")):
        draw_series(ax, t, curve, label=label)
        ax.set_ylabel(ylabel)
        legend_outside(ax)
    if title:
        axes[0].set_title(title)
    axes[-1].set_xlabel(xlabel)
    return save_png(fig, path, dpi)


def plot_tuning(
    path: str | os.PathLike,
    history: Float[np.ndarray, " S"] | list[float],
    trajectory: list,
    truth: dict | None = None,
    title: str | None = None,
    figsize: tuple[float, float] = (8.0, 6.0),
    dpi: int = 120,
) -> str | os.PathLike:
    """Loss per optimisation step and the trainable parameters' trajectories (log scale).

    history (S,) losses; trajectory: S dicts name -> value (natural units);
    truth: optional reference values drawn as dotted lines. Returns path.
    """
    history = np.asarray(history, dtype=float)
    if history.ndim != 1 or len(trajectory) != history.shape[0]:
        raise ValueError("history must be (S,) with one trajectory entry per step")
    fig, (ax_loss, ax_par) = new_figure(*figsize, rows=2)
    draw_series(ax_loss, np.arange(history.shape[0]), history)
    ax_loss.set_ylabel("loss")
    names = sorted(trajectory[0]) if trajectory else []
    for i, name in enumerate(names):
        values = np.array([float(step[name]) for step in trajectory])
        draw_series(ax_par, np.arange(values.shape[0]), values, label=name, color=f"C{i % 10}")
        if truth and name in truth:
            ax_par.axhline(truth[name], color=f"C{i % 10}", ls=":", lw=1.0, label=f"{name} (simulated)")
    log_scale(ax_par, "value (natural units)")
    ax_par.set_xlabel("optimisation step")
    if title:
        ax_loss.set_title(title)
    if names:
        legend_outside(ax_par)
    return save_png(fig, path, dpi)


def plot_bounds_against_landmarks(
    path: str,
    counts: Float[np.ndarray, " n"],
    map_std: Float[np.ndarray, " n"],
    orientation_std: Float[np.ndarray, " n"],
    position_std: Float[np.ndarray, " n"],
    chosen: int | None = None,
    title: str | None = None,
    dpi: int = 120,
) -> str:
    """The guaranteed accuracy of SLAM against the number of landmarks (`jaxslam.analysis.dualmap_bounds`):
    map and position std bounds [m] (top), orientation std bound [deg] (bottom), over counts (n,); `chosen`
    marks one count."""
    fig, (ax_m, ax_o) = new_figure(7.5, 5.5, rows=2)
    ax_m.plot(counts, map_std, "C0.-", lw=1.0, label="map (sqrt trace, a landmark)")
    ax_m.plot(counts, position_std, "C1.-", lw=1.0, label="robot position (sqrt trace)")
    ax_o.plot(counts, np.degrees(orientation_std), "C2.-", lw=1.0, label="robot orientation")
    for ax in (ax_m, ax_o):
        if chosen is not None:
            ax.axvline(chosen, color="k", ls=":", lw=1.0, label=f"N = {chosen}")
        legend_outside(ax)
        ax.grid(True, alpha=0.3)
    ax_m.set_ylabel("std bound [m]")
    ax_o.set_ylabel("std bound [deg]")
    ax_o.set_xlabel("landmarks N")
    if title:
        ax_m.set_title(title)
    return save_png(fig, path, dpi)
