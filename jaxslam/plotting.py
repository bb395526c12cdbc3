"""Figures for SLAM studies: trajectory and map, consistency curves, RMSE.

Each function takes plain arrays (NumPy or JAX) and a file path, writes a
PNG there (atomically, see `jaxslam.files`) and returns the path. Figures
are drawn on matplotlib's Agg canvas directly, so no window is opened, no
global backend is changed and no figure is left open.
"""

from __future__ import annotations

import os

import numpy as np
from jaxtyping import Bool, Float
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jaxslam.files import atomic_write

__all__ = [
    "covariance_ellipse",
    "plot_trajectory_map",
    "plot_consistency",
    "plot_anees_comparison",
    "plot_rmse",
    "plot_bounds_against_landmarks",
]

_LOG_RANGE = 100.0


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


def _figure(figsize, nrows=1):
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(nrows, 1, i + 1) for i in range(nrows)]
    return fig, axes


def _save(fig, path, dpi):
    fig.tight_layout()
    with atomic_write(path) as f:
        fig.savefig(f, dpi=dpi, format="png")
    return path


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

    fig, (ax,) = _figure(figsize)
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
    ax.legend(loc="best", fontsize="small")
    return _save(fig, path, dpi)


def _as_curve(name, x, T):
    x = np.asarray(x, dtype=float)
    _check_shape(name, x, (T,))
    return x


def _bound_lines(ax, t, bounds, label):
    """Draw (lo, hi) as horizontal lines (scalars) or as step curves (arrays (T,))."""
    if len(bounds) != 2:
        raise ValueError(f"bounds must be a pair (lo, hi), got {len(bounds)} entries")
    for value, name in zip(bounds, ("lower", "upper")):
        value = np.asarray(value, dtype=float)
        text = f"{label} bounds" if name == "lower" else None
        if value.ndim == 0:
            ax.axhline(float(value), color="k", ls=":", lw=1.0, label=text)
        else:
            _check_shape("bounds", value, t.shape)
            ax.plot(t, value, "k:", lw=1.0, label=text)


def _maybe_log(ax, *arrays):
    values = np.concatenate([np.ravel(np.asarray(a, dtype=float)) for a in arrays])
    values = values[np.isfinite(values) & (values > 0)]
    if values.size and values.max() / values.min() > _LOG_RANGE:
        ax.set_yscale("log")


def plot_consistency(
    path: str | os.PathLike,
    t: Float[np.ndarray, " T"],
    anees: Float[np.ndarray, " T"],
    bounds: tuple[float | Float[np.ndarray, " T"], float | Float[np.ndarray, " T"]],
    anis: Float[np.ndarray, " T"] | None = None,
    anis_bounds: tuple[float | Float[np.ndarray, " T"], float | Float[np.ndarray, " T"]] | None = None,
    label: str = "filter",
    xlabel: str = "time [s]",
    figsize: tuple[float, float] = (7.0, 5.0),
    dpi: int = 120,
) -> str | os.PathLike:
    """ANEES (and optionally ANIS) over time with their chi-square bounds.

    t (T,) [s or steps]; anees (T,); bounds (lo, hi) as scalars or (T,)
    arrays; anis (T,) or None with anis_bounds (lo, hi) likewise (for the
    dof-normalised ANIS pass normalised bounds). The y axis is logarithmic
    where the plotted values span more than a factor of 100. Returns path.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t must have shape (T,), got {t.shape}")
    anees = _as_curve("anees", anees, t.shape[0])
    if anis is not None and anis_bounds is None:
        raise ValueError("anis_bounds must be given with anis")
    fig, axes = _figure(figsize, nrows=1 if anis is None else 2)
    ax = axes[0]
    ax.plot(t, anees, "C0-", lw=1.0, label=label)
    _bound_lines(ax, t, bounds, "chi-square")
    _maybe_log(ax, anees, *bounds)
    ax.set_ylabel("ANEES")
    ax.legend(loc="best", fontsize="small")
    if anis is not None:
        anis = _as_curve("anis", anis, t.shape[0])
        ax = axes[1]
        ax.plot(t, anis, "C1-", lw=1.0, label=label)
        _bound_lines(ax, t, anis_bounds, "chi-square")
        _maybe_log(ax, anis, *anis_bounds)
        ax.set_ylabel("ANIS")
        ax.legend(loc="best", fontsize="small")
    axes[-1].set_xlabel(xlabel)
    return _save(fig, path, dpi)


def plot_anees_comparison(
    path: str | os.PathLike,
    t: Float[np.ndarray, " T"],
    curves: dict[str, Float[np.ndarray, " T"]],
    bounds: tuple[float | Float[np.ndarray, " T"], float | Float[np.ndarray, " T"]],
    ylabel: str = "ANEES",
    xlabel: str = "time [s]",
    figsize: tuple[float, float] = (7.0, 4.0),
    dpi: int = 120,
) -> str | os.PathLike:
    """Several filters' ANEES curves on one axis with shared bounds.

    t (T,); curves: dict label -> (T,); bounds (lo, hi) scalars or (T,)
    arrays. Logarithmic y axis where the values span more than a factor of
    100. Returns path.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t must have shape (T,), got {t.shape}")
    if not curves:
        raise ValueError("curves must hold at least one labelled curve")
    fig, (ax,) = _figure(figsize)
    values = []
    for i, (name, curve) in enumerate(curves.items()):
        curve = _as_curve(f"curves[{name!r}]", curve, t.shape[0])
        ax.plot(t, curve, f"C{i % 10}-", lw=1.0, label=str(name))
        values.append(curve)
    _bound_lines(ax, t, bounds, "chi-square")
    _maybe_log(ax, *values, *bounds)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(loc="best", fontsize="small")
    return _save(fig, path, dpi)


def plot_rmse(
    path: str | os.PathLike,
    t: Float[np.ndarray, " T"],
    pos_rmse: Float[np.ndarray, " T"],
    heading_rmse_deg: Float[np.ndarray, " T"],
    label: str = "filter",
    xlabel: str = "time [s]",
    figsize: tuple[float, float] = (7.0, 5.0),
    dpi: int = 120,
) -> str | os.PathLike:
    """Position RMSE [m] and heading RMSE [deg] over time, two panels.

    t (T,), pos_rmse (T,) [m], heading_rmse_deg (T,) [deg]. Returns path.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t must have shape (T,), got {t.shape}")
    pos_rmse = _as_curve("pos_rmse", pos_rmse, t.shape[0])
    heading_rmse_deg = _as_curve("heading_rmse_deg", heading_rmse_deg, t.shape[0])
    fig, (ax_pos, ax_head) = _figure(figsize, nrows=2)
    ax_pos.plot(t, pos_rmse, "C0-", lw=1.0, label=label)
    ax_pos.set_ylabel("position RMSE [m]")
    ax_pos.legend(loc="best", fontsize="small")
    ax_head.plot(t, heading_rmse_deg, "C0-", lw=1.0, label=label)
    ax_head.set_ylabel("heading RMSE [deg]")
    ax_head.set_xlabel(xlabel)
    return _save(fig, path, dpi)


def plot_tuning(
    path: str | os.PathLike, history: Float[np.ndarray, " S"] | list[float], trajectory: list, truth: dict | None = None, figsize: tuple[float, float] = (7.0, 6.0), dpi: int = 120
) -> str | os.PathLike:
    """Loss per optimisation step and the trainable parameters' trajectories.

    history (S,) losses; trajectory: S dicts name -> value (natural units);
    truth: optional reference values drawn as dotted lines. Returns path.
    """
    history = np.asarray(history, dtype=float)
    if history.ndim != 1 or len(trajectory) != history.shape[0]:
        raise ValueError("history must be (S,) with one trajectory entry per step")
    fig, (ax_loss, ax_par) = _figure(figsize, nrows=2)
    ax_loss.plot(np.arange(history.shape[0]), history, "C0-", lw=1.0)
    ax_loss.set_ylabel("loss")
    names = sorted(trajectory[0]) if trajectory else []
    for i, name in enumerate(names):
        values = np.array([float(step[name]) for step in trajectory])
        ax_par.plot(values, f"C{i}-", lw=1.0, label=name)
        if truth and name in truth:
            ax_par.axhline(truth[name], color=f"C{i}", ls=":", lw=1.0)
    ax_par.set_yscale("log")
    ax_par.set_xlabel("optimisation step")
    ax_par.set_ylabel("value (natural units)")
    if names:
        ax_par.legend(loc="best", fontsize="small")
    return _save(fig, path, dpi)


def plot_bounds_against_landmarks(
    path: str,
    counts: Float[np.ndarray, " n"],
    map_std: Float[np.ndarray, " n"],
    orientation_std: Float[np.ndarray, " n"],
    position_std: Float[np.ndarray, " n"],
    chosen: int | None = None,
    dpi: int = 120,
) -> str:
    """The guaranteed accuracy of SLAM against the number of landmarks (`jaxslam.analysis.dualmap_bounds`):
    map and position std bounds [m] (top), orientation std bound [deg] (bottom), over counts (n,); `chosen`
    marks one count."""
    fig, (ax_m, ax_o) = _figure((6.5, 5.5), nrows=2)
    ax_m.plot(counts, map_std, "C0.-", lw=1.0, label="map (sqrt trace, a landmark)")
    ax_m.plot(counts, position_std, "C1.-", lw=1.0, label="robot position (sqrt trace)")
    ax_o.plot(counts, np.degrees(orientation_std), "C2.-", lw=1.0, label="robot orientation")
    for ax in (ax_m, ax_o):
        if chosen is not None:
            ax.axvline(chosen, color="k", ls=":", lw=1.0, label=f"N = {chosen}")
        ax.legend(loc="best", fontsize="small")
        ax.grid(True, alpha=0.3)
    ax_m.set_ylabel("std bound [m]")
    ax_o.set_ylabel("std bound [deg]")
    ax_o.set_xlabel("landmarks N")
    return _save(fig, path, dpi)
