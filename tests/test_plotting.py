import numpy as np
import pytest
from matplotlib.image import imread

from jaxslam import plotting
from jaxslam.plotting import (
    MAX_POINTS,
    covariance_ellipse,
    plot_anees_comparison,
    plot_consistency,
    plot_rmse,
    plot_trajectory_map,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TINY = dict(figsize=(5.0, 4.0), dpi=40)  # room for the legends beside the axes


def assert_png(path, returned):
    assert returned == path
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    image = imread(path)
    assert image.shape[:2] == (160, 200)  # (4 in, 5 in) x 40 dpi
    assert np.ptp(image[..., :3]) > 0  # something was drawn


def test_covariance_ellipse_lies_on_the_three_sigma_contour():
    cov = np.array([[2.0, 0.6], [0.6, 0.5]])
    mean = np.array([1.0, -2.0])
    pts = covariance_ellipse(mean, cov, n_sigma=3.0)
    d = pts - mean
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d), 9.0, rtol=1e-10)
    np.testing.assert_allclose(pts[0], pts[-1], atol=1e-12)


def test_plot_trajectory_map_writes_png(tmp_path):
    T, L = 30, 4
    s = np.linspace(0, 2 * np.pi, T)
    truth = np.stack([10 * np.cos(s), 10 * np.sin(s), s + np.pi / 2], axis=-1)
    est = truth + 0.2
    landmarks = np.array([[0.0, 0.0], [12.0, 0.0], [0.0, 12.0], [-12.0, 0.0]])
    covs = np.tile(np.diag([0.3, 0.1]), (L, 1, 1))
    covs[2] = 0.0  # an inactive slot: never drawn
    active = np.array([True, True, False, True])
    pose_covs = np.tile(np.diag([0.2, 0.4, 0.01]), (T, 1, 1))
    path = tmp_path / "map.png"
    out = plot_trajectory_map(path, truth, est, landmarks, landmarks + 0.3, covs, active,
                              pose_covs=pose_covs, every=5, title="test", **TINY)
    assert_png(path, out)
    with pytest.raises(ValueError, match="est_pose"):
        plot_trajectory_map(path, truth, est[:-1], landmarks, landmarks, covs, active)


def test_plot_consistency_writes_png(tmp_path):
    t = np.arange(50) * 0.2
    anees = np.linspace(2.0, 400.0, 50)  # a large range: log scale
    anis = 1.0 + 0.1 * np.sin(t)
    lo = np.full(50, 0.8)
    lo[:3] = np.nan  # no observation in the first steps
    path = tmp_path / "nees.png"
    out = plot_consistency(path, t, anees, (2.5, 3.5), anis=anis, anis_bounds=(lo, np.full(50, 1.2)),
                           label="EKF", **TINY)
    assert_png(path, out)
    only = tmp_path / "nees_only.png"
    assert_png(only, plot_consistency(only, t, anees, (2.5, 3.5), **TINY))
    with pytest.raises(ValueError, match="anis_bounds"):
        plot_consistency(path, t, anees, (2.5, 3.5), anis=anis)
    with pytest.raises(ValueError, match="anees"):
        plot_consistency(path, t, anees[:10], (2.5, 3.5))


def test_plot_anees_comparison_writes_png(tmp_path):
    t = np.arange(40)
    curves = {"EKF": np.full(40, 3.0), "FastSLAM": np.linspace(3.0, 30.0, 40)}
    path = tmp_path / "cmp.png"
    assert_png(path, plot_anees_comparison(path, t, curves, (2.6, 3.4), **TINY))
    with pytest.raises(ValueError, match="at least one"):
        plot_anees_comparison(path, t, {}, (2.6, 3.4))


def test_plot_rmse_writes_png(tmp_path):
    t = np.arange(40) * 0.1
    path = tmp_path / "rmse.png"
    assert_png(path, plot_rmse(path, t, np.sqrt(t), np.degrees(0.01 * t), label="EKF", **TINY))


def drawn_figure(monkeypatch, plot, *args, **kwargs):
    """The figure a plot_* function would have written (nothing is written)."""
    figures = []
    monkeypatch.setattr(plotting, "save_png", lambda fig, path, dpi=120: figures.append(fig) or path)
    plot("unused.png", *args, **kwargs)
    (fig,) = figures
    return fig


def test_a_long_run_is_drawn_as_binned_median_and_band(monkeypatch):
    T = 100_000
    t = 0.1 * np.arange(1, T + 1)
    anees = 3.0 + np.sin(np.arange(T))  # a per-step oscillation that would fill the axes as a solid block
    anees[0] = np.nan  # no NEES at the first step
    lo, hi = np.full(T, 2.5), np.full(T, 3.5)
    fig = drawn_figure(monkeypatch, plot_consistency, t, anees, (lo, hi), label="ekf", title="ekf on bench, 3 runs")
    (ax,) = fig.axes
    (line,) = ax.lines
    x, y = line.get_xdata(), line.get_ydata()
    width = -(-T // MAX_POINTS)
    assert x.size == y.size == T // width <= MAX_POINTS
    np.testing.assert_allclose(x, t.reshape(-1, width).mean(-1))
    np.testing.assert_allclose(y[1:], np.median(anees.reshape(-1, width), -1)[1:])
    assert np.isclose(y[0], np.nanmedian(anees[:width]))
    band, bounds = sorted(ax.collections, key=lambda c: c.get_zorder())[::-1]
    assert all(len(path.vertices) <= 2 * MAX_POINTS + 3 for c in (band, bounds) for path in c.get_paths())
    assert line.get_label() == f"ekf (median of {width} steps)"
    assert ax.get_title() == "ekf on bench, 3 runs"
    legend = ax.get_legend()
    assert legend.get_bbox_to_anchor().x0 > ax.get_window_extent().x1  # beside the axes, not over the data
    assert "filter" not in {text.get_text() for text in legend.get_texts()}


def test_a_short_series_is_drawn_as_is_and_a_wide_one_on_a_named_log_scale(monkeypatch):
    t = np.arange(50.0)
    anees = np.linspace(2.0, 400.0, 50)
    fig = drawn_figure(monkeypatch, plot_consistency, t, anees, (2.5, 3.5), label="ekf")
    (ax,) = fig.axes
    np.testing.assert_array_equal(ax.lines[0].get_ydata(), anees)
    assert ax.get_yscale() == "log" and ax.get_ylabel().endswith("(log scale)")
