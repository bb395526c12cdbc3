"""D-SLAM against EKF-SLAM and EIF-SLAM on `dslam_grid` (Z. Wang, S. Huang, G. Dissanayake,
"D-SLAM: decoupled localization and mapping", Sec. VI and its conclusions).

Maps are compared as absolute maps in the common frame (origin at f1, x-axis toward f2, the first
two features D-SLAM maps): D-SLAM's by `dslam.absolute_map`, EKF-SLAM's and EIF-SLAM's by
`dslam_geometry.common_frame_map`; their NEES is over the 2n - 3 coordinates the frame leaves
free (`dslam_geometry.common_frame_nees`). Poses are compared in the world (D-SLAM's map frame
placed at its true pose, its `frame="truth"`).

Four studies (`--parts`):
  fig3        one run, the paper's Fig. 3: (a, b) D-SLAM's and EKF-SLAM's maps with 3-sigma
              ellipses against the truth; (c) the sparsity pattern of D-SLAM's information matrix
              with its non-zeros out of all entries; (d, e) the standard deviations
              sqrt(trace P / 2) [m] of several features over time for D-SLAM (relinearising, and
              each scan linearised once as in the paper) and EKF-SLAM. Checked and printed:
              whether they decrease monotonically (the largest step-to-step increase), whether
              D-SLAM's is the larger (D-SLAM is conservative), and the drop at the loop closure
              (the first step of the second half of the run that sees a feature first seen in
              its first tenth) against the drop over as many steps before it.
  montecarlo  R runs (default 50): final map RMSE and map ANEES per dof in the common frame, pose
              RMSE and the time-averaged pose ANEES, with the two-sided 95 % chi-square bounds,
              for each filter of --filters: dslam (the library's D-SLAM: scans kept and
              relinearised), dslam_once (each scan linearised once: the paper's EIF), dslam_polar
              and dslam_polar_once (the same in the paper's polar relative map), eif, ekf.
  noise_ratio the information D-SLAM discards against the ratio of process to observation noise:
              process noise stds k (sigma_v, sigma_w) with the observation noise fixed, so that
              sigma_v / sigma_r = k * 1 s^-1 and sigma_w / sigma_b = k * 1 s^-1 (the scenario has
              k = 1); the ratio of D-SLAM's to EKF-SLAM's final map variance (summed traces of the
              marginal covariances of the features both mapped, common frame) against k.
  timing      time per step against map size (L features) on the `bench` scenario (one run,
              the fastest of three calls after a compile call) for ekf, eif (dense fill-in) and
              dslam, with the non-zeros of the information matrices at the last step.

Writes into --out: dslam_study.json (every number printed), dslam_fig3.png,
dslam_montecarlo.png (pose ANEES over time), dslam_noise_ratio.png, dslam_timing.png and
dslam_study.npz (the per-run and per-step arrays).

    python experiments/dslam_study.py --quick --out results/dslam
    python experiments/dslam_study.py --out results/dslam
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from study_output import draw_bounds, draw_series, legend_outside, log_scale, new_figure, save_png, write_study
from tqdm.auto import tqdm

from jaxslam import files, plotting
from jaxslam.analysis import chi2_average_test, chi2_bounds, consistency_summary, pose_nees, rmse_overall
from jaxslam.filters import dslam
from jaxslam.filters import dslam_geometry as geo
from jaxslam.filters.base import run
from jaxslam.filters.registry import make_filter
from jaxslam.linalg import is_full_rank
from jaxslam.sim import bench_scenario, get_scenario, observation_slots, simulate
from jaxslam.types import Gaussian, InformationSparsity, Observations, Truth

VARIANTS = {
    "dslam": ("dslam", {}),
    "dslam_once": ("dslam", {"scan_buffer": 0}),
    "dslam_polar": ("dslam", {"coordinates": "polar"}),
    "dslam_polar_once": ("dslam", {"coordinates": "polar", "scan_buffer": 0}),
    "eif": ("eif", {}),
    "ekf": ("ekf", {}),
}
"""The filters of the study: (registry name, options)."""
PARTS = ("fig3", "montecarlo", "noise_ratio", "timing")
FEATURES_SHOWN = 5
TIMING_REPEATS = 3


def make(variant: str, scenario, num_landmarks: int | None = None, frame: str = "truth", options: dict | None = None):
    """(filter, params) of a study variant for `scenario` (D-SLAM with its outputs in `frame` and
    the given `options`, under the variant's own)."""
    name, own = VARIANTS[variant]
    options = {"frame": frame, **(options or {}), **own} if name == "dslam" else own
    count = len(scenario.landmarks) if num_landmarks is None else num_landmarks
    return make_filter(name, scenario.motion, scenario.sensor, count, scenario.dt, scenario.control_cov, scenario.meas_cov, slots=observation_slots(scenario), **options)


def common_frame_estimate(filt, state, anchors):
    """A filter's final map in the common frame of features anchors (2,) (MapEstimate with its joint covariance)."""
    if isinstance(filt, dslam.DSLAM):
        return dslam.absolute_map(state, filt.config, placed=False, joint=True)
    return geo.common_frame_map(filt.final_map(state), anchors[0], anchors[1])


def evaluate_run(filt, params, prior_cov, x0, controls, obs, truth_pose, landmarks, anchors):
    """One run filtered and its final common-frame map scored: anchors (2,) (D-SLAM's own, else
    the given ones), map NEES and dof, the summed squared map error [m^2] and the active count,
    each feature's covariance trace (L,) [m^2] and active flags (L,), pose mean and cov (T, ...)."""
    final, out = run(filt, params, Gaussian(x0, prior_cov), controls, obs, truth=Truth(truth_pose, landmarks))
    if isinstance(filt, dslam.DSLAM):
        anchors = final.anchors
    estimate = common_frame_estimate(filt, final, anchors)
    truth = geo.points_to_frame(geo.frame_of(landmarks[anchors[0]], landmarks[anchors[1]]), landmarks)
    nees, dof = geo.common_frame_nees(estimate, truth, anchors[0], anchors[1])
    error = jnp.where(estimate.active[:, None], estimate.means - truth, 0.0)
    return dict(
        anchors=anchors, map_nees=nees, map_dof=dof, map_sq_error=jnp.sum(error**2), map_count=jnp.sum(estimate.active),
        feature_trace=jnp.where(estimate.active, jnp.trace(estimate.covs, axis1=-2, axis2=-1), 0.0), active=estimate.active,
        pose_mean=out.core.pose_mean[:, :3], pose_cov=out.core.pose_cov[:, :3, :3],
    )  # fmt: skip


def evaluate_runs(filt, params, scenario, data, anchors, chunk: int, progress: bool, label: str) -> dict:
    """`evaluate_run` on every run of `data` (chunks of `chunk` runs, one compiled program), as NumPy arrays."""
    program = jax.jit(jax.vmap(lambda *a: evaluate_run(filt, params, jnp.asarray(scenario.initial_cov), *a)))
    parts = []
    for start in tqdm(range(0, data.runs, chunk), desc=label, unit="chunk", disable=not progress, leave=False):
        take = slice(start, start + chunk)
        obs = Observations(jnp.asarray(data.z[take]), jnp.asarray(data.valid[take]), jnp.asarray(data.label[take], dtype=jnp.int32))
        args = (data.initial_pose[take], data.controls[take], obs, data.truth_pose[take], data.landmarks[take], anchors[take])
        parts.append({k: np.asarray(v) for k, v in program(*jax.tree.map(jnp.asarray, args)).items()})
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def summarise(result: dict, truth_pose) -> dict:
    """Map RMSE [m] and map ANEES per dof with its 95 % bounds (over the runs' total dof), pose RMSE
    and the time-averaged pose ANEES with its bounds (steps with a singular pose covariance left out)."""
    test = chi2_average_test(result["map_nees"][:, None], result["map_dof"][:, None])
    full = np.asarray(is_full_rank(jnp.asarray(result["pose_cov"])))
    nees = np.where(full, np.asarray(pose_nees(result["pose_mean"], result["pose_cov"], truth_pose)), np.nan)
    cons = consistency_summary(nees, np.zeros(nees.shape), np.zeros(nees.shape))
    acc = rmse_overall(result["pose_mean"], truth_pose)
    return {
        "map_rmse_m": float(np.sqrt(result["map_sq_error"].sum() / result["map_count"].sum())),
        "map_anees_per_dof": float(test.normalised[0]),
        "map_anees_bounds_per_dof": [float(test.normalised_lower[0]), float(test.normalised_upper[0])],
        "map_consistent": bool(test.inside[0]),
        "map_dof_mean": float(result["map_dof"].mean()),
        "pos_rmse_m": float(acc["pos_rmse_m"]),
        "heading_rmse_deg": float(acc["heading_rmse_deg"]),
        "anees_pose": cons["anees_pose"],
        "anees_pose_bounds": [float(b) for b in cons["anees_pose_bounds"]],
        "frac_inside_pose": cons["frac_inside_pose"],
        "anees_pose_curve": cons["pose_test"].average,
    }


def monte_carlo(scenario, data, variants, chunk, progress, options) -> tuple[dict, dict]:
    """(table {variant: summary}, per-run arrays {variant: evaluate_runs}); D-SLAM variants first (they fix the anchors)."""
    anchors = np.full((data.runs, 2), -1, np.int32)
    results, table = {}, {}
    for variant in sorted(variants, key=lambda v: VARIANTS[v][0] != "dslam"):
        filt, params = make(variant, scenario, options=options)
        if VARIANTS[variant][0] != "dslam" and (anchors < 0).any():
            anchors = evaluate_runs(*make("dslam", scenario, options=options), scenario, data, anchors, chunk, progress, "dslam anchors")["anchors"]
        t0 = time.perf_counter()
        results[variant] = evaluate_runs(filt, params, scenario, data, anchors, chunk, progress, variant)
        if VARIANTS[variant][0] == "dslam":
            anchors = results[variant]["anchors"]
        table[variant] = {**summarise(results[variant], data.truth_pose), "wall_s": time.perf_counter() - t0}
        row = table[variant]
        print(
            f"  {variant:<17} map RMSE {row['map_rmse_m']:.4f} m  map ANEES/dof {row['map_anees_per_dof']:.3f} "
            f"[{row['map_anees_bounds_per_dof'][0]:.3f}, {row['map_anees_bounds_per_dof'][1]:.3f}] {'inside' if row['map_consistent'] else 'OUTSIDE'}"
            f"  pose RMSE {row['pos_rmse_m']:.4f} m {row['heading_rmse_deg']:.3f} deg  pose ANEES {row['anees_pose']:.3f} "
            f"[{row['anees_pose_bounds'][0]:.3f}, {row['anees_pose_bounds'][1]:.3f}]  ({row['wall_s']:.0f} s)",
            flush=True,
        )  # fmt: skip
    return table, results


# -- Fig. 3 ------------------------------------------------------------------------------------


def run_observed(filt, params, prior, controls, obs, truth, observe):
    """(final state, observe(state) after every step stacked over T): `run` with a look at each state."""

    def body(state, inputs):
        control, o, pose = inputs
        state, _ = filt.step(params, state, control, o, None, Truth(pose, truth.landmarks))
        return state, observe(state)

    return jax.lax.scan(body, filt.init(params, prior, None), (controls, obs, truth.pose))


def feature_history(filt, params, scenario, data, anchors):
    """Run 0 filtered: (final state, every feature's covariance (T, L, 2, 2) in the common frame of
    features anchors (2,) after every step, NaN where the feature or the frame is not yet mapped)."""

    def observe(state, anchors):
        if isinstance(filt, dslam.DSLAM):
            estimate = dslam.absolute_map(state, filt.config, placed=False)
            mapped = estimate.active & (state.anchors[0] >= 0)
        else:
            estimate = geo.common_frame_map(filt.final_map(state), anchors[0], anchors[1])
            mapped = estimate.active & estimate.active[anchors[0]] & estimate.active[anchors[1]]
        return jnp.where(mapped[:, None, None], estimate.covs, jnp.nan)

    obs = Observations(jnp.asarray(data.z[0]), jnp.asarray(data.valid[0]), jnp.asarray(data.label[0], dtype=jnp.int32))
    truth = Truth(jnp.asarray(data.truth_pose[0]), jnp.asarray(data.landmarks[0]))
    program = jax.jit(lambda x0, c, o, t, a: run_observed(filt, params, Gaussian(x0, jnp.asarray(scenario.initial_cov)), c, o, t, lambda state: observe(state, a)))
    final, covs = program(jnp.asarray(data.initial_pose[0]), jnp.asarray(data.controls[0]), obs, truth, jnp.asarray(anchors))
    return final, np.asarray(covs)


def first_seen(valid, label, num_landmarks: int):
    """The first step (L,) at which each label is observed (T where never)."""
    steps = valid.shape[0]
    seen = np.full(num_landmarks, steps)
    for t in range(steps - 1, -1, -1):
        seen[label[t][valid[t] & (label[t] >= 0)]] = t
    return seen


def loop_closure_step(valid, label, first) -> int | None:
    """The first step of the second half of a run that observes a feature first seen in its first tenth."""
    steps = valid.shape[0]
    early = set(np.flatnonzero(first < steps // 10).tolist())
    for t in range(steps // 2, steps):
        if early & set(label[t][valid[t]].tolist()):
            return t
    return None


def monotonicity(std):
    """The largest relative step-to-step increase of each feature's std (T, S) over the steps it is mapped."""
    rise = (std[1:] - std[:-1]) / std[:-1]
    return np.nanmax(np.where(np.isfinite(rise), rise, np.nan), axis=0)


def fig3(scenario, data, out_dir, options) -> tuple[dict, dict, str]:
    """The Fig. 3 study on run 0 for D-SLAM ("dslam"), the paper's D-SLAM ("dslam_once") and
    EKF-SLAM: figures and the checks (module docstring); options: those of the D-SLAM variants."""
    L = len(scenario.landmarks)
    filters = {name: make(name, scenario, frame="map", options=options) for name in ("dslam", "dslam_once")}
    finals, covs = {}, {}
    for name, (filt, params) in filters.items():
        finals[name], covs[name] = feature_history(filt, params, scenario, data, np.zeros(2, np.int32))
    anchors = np.asarray(finals["dslam"].anchors)
    efilt, eparams = make("ekf", scenario)
    finals["ekf"], covs["ekf"] = feature_history(efilt, eparams, scenario, data, anchors)
    first = first_seen(data.valid[0], data.label[0], L)
    mapped = np.flatnonzero(np.asarray(finals["dslam"].active))
    candidates = mapped[~np.isin(mapped, anchors)]
    order = candidates[np.argsort(first[candidates], kind="stable")]
    features = order[np.linspace(0, 0.8 * (len(order) - 1), FEATURES_SHOWN).round().astype(int)]  # seen before the closure
    std = {name: np.sqrt(0.5 * np.trace(c[:, features], axis1=-2, axis2=-1)) for name, c in covs.items()}
    closure = loop_closure_step(data.valid[0], data.label[0], first)
    checks = {"features": features.tolist(), "features_first_seen_step": first[features].tolist(), "loop_closure_step": closure}
    window = None if closure is None else min(10, data.valid.shape[1] - 1 - closure, closure)
    checks["closure_window_steps"] = window
    for name, sd in std.items():
        checks[f"max_relative_increase_{name}"] = monotonicity(sd).tolist()
        checks[f"final_std_{name}_m"] = sd[-1].tolist()
        if name != "ekf":
            both = np.isfinite(sd) & np.isfinite(std["ekf"])
            checks[f"fraction_steps_{name}_std_at_least_ekf"] = float(np.mean(sd[both] >= std["ekf"][both]))
        if closure is not None:
            checks[f"closure_ratio_{name}"] = (sd[closure + window] / sd[closure - 1]).tolist()  # after / before the closure
            checks[f"before_closure_ratio_{name}"] = (sd[closure - 1] / sd[closure - 1 - window]).tolist()  # the same span just before
    dfilt, dfinal = filters["dslam"][0], finals["dslam"]
    destimate = dslam.absolute_map(dfinal, dfilt.config, placed=False)
    eestimate = geo.common_frame_map(efilt.final_map(finals["ekf"]), anchors[0], anchors[1])
    truth = np.asarray(geo.points_to_frame(geo.frame_of(data.landmarks[0, anchors[0]], data.landmarks[0, anchors[1]]), data.landmarks[0]))
    sparsity = dslam.information_sparsity(dfinal, dfilt.config.coordinates)
    keep = np.asarray(dslam.entry_mask(dfinal.active, dfinal.anchors, dfilt.config.coordinates)).reshape(-1)
    y = np.asarray(dfinal.info_matrix)[np.ix_(keep, keep)]
    checks["info_nonzeros"], checks["info_entries"] = int(sparsity.nonzeros), int(sparsity.entries)
    t = scenario.dt * np.arange(1, data.valid.shape[1] + 1)
    path = plot_fig3(os.path.join(out_dir, "dslam_fig3.png"), truth, destimate, eestimate, y, checks, t, std, closure)
    arrays = {f"fig3_std_{name}": sd for name, sd in std.items()} | {"fig3_features": features, "fig3_info_matrix": y}
    return checks, arrays, path


def _map_panel(ax, truth, estimate, title):
    ax.plot(truth[:, 0], truth[:, 1], "k+", ms=4, label="truth")
    active = np.asarray(estimate.active)
    means, covs = np.asarray(estimate.means), np.asarray(estimate.covs)
    ax.plot(means[active, 0], means[active, 1], "r.", ms=3, label="estimate")
    for m, c in zip(means[active], covs[active]):
        e = plotting.covariance_ellipse(m, c, 3.0)
        ax.plot(e[:, 0], e[:, 1], "b-", lw=0.5)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize="small")
    ax.set_xlabel("x [m] (common frame)")
    ax.set_ylabel("y [m]")
    legend_outside(ax, fontsize="x-small")


def plot_fig3(path, truth, destimate, eestimate, y, checks, t, std, closure):
    fig, axes = new_figure(15.0, 9.0, rows=2, cols=3)
    _map_panel(axes[0], truth, destimate, "(a) D-SLAM map, 3-sigma ellipses")
    _map_panel(axes[1], truth, eestimate, "(b) EKF-SLAM map in the same frame")
    axes[2].spy(np.abs(y) > dslam.SPARSITY_THRESHOLD * np.abs(np.diag(y)).max(), markersize=0.5)
    axes[2].set_title(f"(c) D-SLAM information matrix: {checks['info_nonzeros']} non-zeros of {checks['info_entries']}", fontsize="small")
    for ax, names, title in ((axes[3], ("dslam", "dslam_once"), "(d) D-SLAM (dashed: each scan linearised once)"), (axes[4], ("ekf",), "(e) EKF-SLAM")):
        for name, style in zip(names, ("-", "--")):
            for i, f in enumerate(checks["features"]):
                ax.plot(t, std[name][:, i], f"C{i}{style}", lw=1.0, label=f"feature {f}" if style == "-" else None)
        if closure is not None:
            ax.axvline(t[closure], color="k", ls=":", lw=1.0, label="loop closure")
        log_scale(ax, "std sqrt(trace P / 2) [m]")
        ax.set_xlabel("time [s]")
        ax.set_title(f"{title}: feature standard deviations", fontsize="x-small")
        legend_outside(ax, fontsize="x-small")
    for i, f in enumerate(checks["features"]):
        axes[5].plot(t, std["dslam"][:, i] / std["ekf"][:, i], f"C{i}-", lw=1.0, label=f"feature {f}")
    axes[5].axhline(1.0, color="k", lw=0.8)
    axes[5].set_xlabel("time [s]")
    axes[5].set_ylabel("D-SLAM std / EKF std")
    axes[5].set_title("D-SLAM is conservative where the ratio is above 1", fontsize="small")
    return save_png(fig, path)


# -- information loss against the noise ratio ---------------------------------------------------


def noise_ratio_sweep(scenario, factors, runs, seed, chunk, progress, options) -> dict:
    """The ratio of D-SLAM's to EKF-SLAM's final map variance (common frame, the features both map)
    for process noise stds scaled by each factor (observation noise fixed); `runs` runs each."""
    rows = []
    for k in factors:
        s = dataclasses.replace(scenario, sigma_v=k * scenario.sigma_v, sigma_w=k * scenario.sigma_w)
        data = simulate(s, runs, jax.random.PRNGKey(seed))
        d = evaluate_runs(*make("dslam", s, options=options), s, data, np.zeros((runs, 2), np.int32), chunk, progress, f"dslam k={k:g}")
        e = evaluate_runs(*make("ekf", s), s, data, d["anchors"], chunk, progress, f"ekf k={k:g}")
        common = d["active"] & e["active"]
        ratio = float(np.sum(np.where(common, d["feature_trace"], 0.0)) / np.sum(np.where(common, e["feature_trace"], 0.0)))
        rows.append({
            "factor": float(k), "sigma_v_over_sigma_r": float(s.sigma_v / s.sigma_r), "sigma_w_over_sigma_b": float(s.sigma_w / s.sigma_b),
            "variance_ratio": ratio, "dslam_map_variance_m2": float(np.sum(np.where(common, d["feature_trace"], 0.0)) / common.sum()),
            "ekf_map_variance_m2": float(np.sum(np.where(common, e["feature_trace"], 0.0)) / common.sum()), "features": float(common.sum() / runs),
        })  # fmt: skip
        r = rows[-1]
        print(f"  k = {k:6.3g}: D-SLAM / EKF final map variance {ratio:.3f} (D-SLAM {r['dslam_map_variance_m2']:.4f} m^2, EKF {r['ekf_map_variance_m2']:.4f} m^2 per feature)", flush=True)
    return {"runs": runs, "rows": rows}


def plot_noise_ratio(path, sweep, scenario_name):
    fig, (ax,) = new_figure(6.0, 4.0)
    k = [r["factor"] for r in sweep["rows"]]
    ax.plot(k, [r["variance_ratio"] for r in sweep["rows"]], "C0o-")
    log_scale(ax, "process / observation noise: sigma_v / sigma_r = sigma_w / sigma_b [1/s]", axis="x")
    ax.set_ylabel("D-SLAM / EKF-SLAM final map variance")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_title(f"dslam and ekf on {scenario_name}, {sweep['runs']} runs a point")
    return save_png(fig, path)


# -- time per step against map size ---------------------------------------------------------------


def timing(sizes, steps, variants, options) -> list[dict]:
    """Time per step [ms] (one run, the fastest of TIMING_REPEATS calls after a compile call) and the
    information non-zeros at the last step on the `bench` scenario with each map size."""
    rows = []
    for landmarks in sizes:
        scenario = bench_scenario(steps, landmarks)
        data = simulate(scenario, 1, jax.random.PRNGKey(0))
        obs = Observations(jnp.asarray(data.z[0]), jnp.asarray(data.valid[0]), jnp.asarray(data.label[0], dtype=jnp.int32))
        truth = Truth(jnp.asarray(data.truth_pose[0]), jnp.asarray(data.landmarks[0]))
        for variant in variants:
            filt, params = make(variant, scenario, frame="map", options=options)
            program = jax.jit(lambda x0, c, o, t: run(filt, params, Gaussian(x0, jnp.asarray(scenario.initial_cov)), c, o, truth=t)[1])
            args = (jnp.asarray(data.initial_pose[0]), jnp.asarray(data.controls[0]), obs, truth)
            t0 = time.perf_counter()
            jax.block_until_ready(program(*args))
            compile_s = time.perf_counter() - t0
            seconds = []
            for _ in range(TIMING_REPEATS):
                t0 = time.perf_counter()
                out = jax.block_until_ready(program(*args))
                seconds.append(time.perf_counter() - t0)
            ms = min(seconds) / steps * 1e3
            sparsity = next((x for x in out[1:] if isinstance(x, InformationSparsity)), None)
            row = {"filter": variant, "landmarks": landmarks, "ms_per_step": ms, "compile_s": compile_s}
            if sparsity is not None:
                row["info_nonzeros"], row["info_entries"] = int(sparsity.nonzeros[-1]), int(sparsity.entries[-1])
            rows.append(row)
            extra = f", information non-zeros {row['info_nonzeros']} of {row['info_entries']}" if sparsity is not None else ""
            print(f"  L = {landmarks:4d} {variant:<6} {ms:9.2f} ms per step (compile {compile_s:.1f} s){extra}", flush=True)
    return rows


def plot_timing(path, rows):
    fig, (ax,) = new_figure(7.5, 4.0)
    for i, name in enumerate(dict.fromkeys(r["filter"] for r in rows)):
        mine = [r for r in rows if r["filter"] == name]
        ax.plot([r["landmarks"] for r in mine], [r["ms_per_step"] for r in mine], f"C{i}o-", label=name)
    log_scale(ax, "map size L [features]", axis="x")
    log_scale(ax, "time per step [ms]")
    ax.set_title("bench with L landmarks, one run")
    legend_outside(ax)
    return save_png(fig, path)


def plot_pose_anees(path, t, table, runs, scenario_name):
    fig, (ax,) = new_figure(8.0, 4.0)
    draw_bounds(ax, t, chi2_bounds(runs, 3))
    for i, (name, row) in enumerate(table.items()):
        draw_series(ax, t, row["anees_pose_curve"], label=name, color=f"C{i % 10}")
    log_scale(ax, "pose ANEES (3 dof)")
    ax.set_xlabel("time [s]")
    ax.set_title(f"{', '.join(table)} on {scenario_name}, {runs} runs")
    legend_outside(ax)
    return save_png(fig, path)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated studies to run, of {', '.join(PARTS)} (default: all)")
    p.add_argument("--runs", type=int, default=None, help="Monte-Carlo runs (default 50, quick 6)")
    p.add_argument("--filters", default="dslam,dslam_once,eif,ekf", help=f"Monte-Carlo filters, of {', '.join(VARIANTS)} (default dslam,dslam_once,eif,ekf)")
    p.add_argument("--seed", type=int, default=0, help="simulation seed (default 0)")
    p.add_argument("--sweep-runs", type=int, default=None, help="runs per noise ratio (default 3, quick 1)")
    p.add_argument("--factors", default=None, help="process-noise factors k of the sweep (default 0.1,0.3,1,3,10; quick 0.1,1,10)")
    p.add_argument("--sizes", default=None, help="map sizes L of the timing (default 50,100,200,400; quick 50,100)")
    p.add_argument("--timing-steps", type=int, default=None, help="steps timed per size (default 40, quick 10)")
    p.add_argument("--chunk", type=int, default=10, help="runs filtered together (default 10)")
    p.add_argument("--relinearise-iterations", type=int, default=None, help="relinearisation passes a step of the relinearising D-SLAM variants (default: the filter's, 1)")
    p.add_argument("--quick", action="store_true", help="a small study (a few minutes on 2 cores)")
    p.add_argument("--out", default="results/dslam", help="output directory (created if missing)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = p.parse_args(argv)
    parts = args.parts.split(",")
    variants = args.filters.split(",")
    for name, given, known in (("--parts", parts, PARTS), ("--filters", variants, VARIANTS)):
        unknown = [x for x in given if x not in known]
        if unknown:
            p.error(f"{name}: unknown {', '.join(unknown)}; known: {', '.join(known)}")
    for name in ("runs", "sweep_runs", "timing_steps", "chunk", "relinearise_iterations"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be positive, got {getattr(args, name)}")
    try:
        factors = [float(x) for x in (args.factors or ("0.1,1,10" if args.quick else "0.1,0.3,1,3,10")).split(",")]
        sizes = [int(x) for x in (args.sizes or ("50,100" if args.quick else "50,100,200,400")).split(",")]
    except ValueError as err:
        p.error(f"--factors and --sizes are comma-separated numbers: {err}")
    if any(k <= 0 for k in factors) or any(n < 2 for n in sizes):
        p.error("--factors must be positive and --sizes at least 2")
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        p.error(f"--out {args.out} is a file, not a directory")
    jax.config.update("jax_enable_x64", True)
    os.makedirs(args.out, exist_ok=True)
    progress = not args.no_progress
    dslam_options = {} if args.relinearise_iterations is None else {"relinearise_iterations": args.relinearise_iterations}
    runs = args.runs or (6 if args.quick else 50)
    scenario = get_scenario("dslam_grid")
    study = {"scenario": scenario.name, "steps": scenario.steps, "noise": scenario.noise(), "seed": args.seed, "dslam_config": _config_summary(scenario, dslam_options)}
    figures, arrays = [], {}
    data = simulate(scenario, runs, jax.random.PRNGKey(args.seed)) if {"fig3", "montecarlo"} & set(parts) else None

    if "fig3" in parts:
        print("Fig. 3 (run 0):", flush=True)
        checks, more, path = fig3(scenario, data, args.out, dslam_options)
        study["fig3"], figures = checks, figures + [path]
        arrays.update(more)
        _print_fig3(checks)
    if "montecarlo" in parts:
        print(f"Monte Carlo: {runs} runs of {scenario.steps} steps; map in the common frame, 95 % two-sided chi-square bounds", flush=True)
        table, results = monte_carlo(scenario, data, variants, args.chunk, progress, dslam_options)
        t = scenario.dt * np.arange(1, scenario.steps + 1)
        figures.append(plot_pose_anees(os.path.join(args.out, "dslam_montecarlo.png"), t, table, runs, scenario.name))
        study["montecarlo"] = {"runs": runs, "table": {k: {n: v for n, v in row.items() if n != "anees_pose_curve"} for k, row in table.items()}}
        arrays.update({f"mc_{variant}_{k}": v for variant, r in results.items() for k, v in r.items() if k not in ("pose_cov",)})
        arrays.update({f"mc_{variant}_anees_pose_curve": row["anees_pose_curve"] for variant, row in table.items()})
    if "noise_ratio" in parts:
        sweep_runs = args.sweep_runs or (1 if args.quick else 3)
        print(f"Information loss against process / observation noise ({sweep_runs} runs each):", flush=True)
        study["noise_ratio"] = noise_ratio_sweep(scenario, factors, sweep_runs, args.seed, args.chunk, progress, dslam_options)
        figures.append(plot_noise_ratio(os.path.join(args.out, "dslam_noise_ratio.png"), study["noise_ratio"], scenario.name))
    if "timing" in parts:
        steps = args.timing_steps or (10 if args.quick else 40)
        print(f"Time per step against map size (bench scenario, {steps} steps, one run):", flush=True)
        study["timing"] = {"steps": steps, "rows": timing(sizes, steps, ("ekf", "eif", "dslam"), dslam_options)}
        figures.append(plot_timing(os.path.join(args.out, "dslam_timing.png"), study["timing"]["rows"]))
    if arrays:
        files.write_npz(os.path.join(args.out, "dslam_study.npz"), arrays)
    return write_study(args.out, "dslam_study.json", study, figures)


def _config_summary(scenario, options) -> dict:
    config = make("dslam", scenario, options=options)[0].config
    return {k: getattr(config, k) for k in ("coordinates", "scan_buffer", "relinearise_threshold", "relinearise_iterations", "ci_criterion")}


def _print_fig3(c: dict) -> None:
    print(f"  information matrix: {c['info_nonzeros']} non-zeros of {c['info_entries']} entries ({100 * c['info_nonzeros'] / c['info_entries']:.2f} %)")
    print(f"  features {c['features']} (first seen at steps {c['features_first_seen_step']}); std sqrt(trace P / 2)")
    for name in ("dslam", "dslam_once", "ekf"):
        rise = c[f"max_relative_increase_{name}"]
        print(f"  {name}: largest step-to-step std increase {max(rise):.2e} (relative; <= 0: decreasing monotonically), final std {np.round(c[f'final_std_{name}_m'], 4).tolist()} m")
    for name in ("dslam", "dslam_once"):
        print(f"  {name} std >= EKF std at {100 * c[f'fraction_steps_{name}_std_at_least_ekf']:.1f} % of the (feature, step) pairs")
    if c["loop_closure_step"] is not None:
        w = c["closure_window_steps"]
        print(f"  loop closure at step {c['loop_closure_step']}: std after / before over {w} steps (and over the {w} steps before it)")
        for name in ("dslam", "dslam_once", "ekf"):
            print(f"    {name}: {np.round(c[f'closure_ratio_{name}'], 3).tolist()} ({np.round(c[f'before_closure_ratio_{name}'], 3).tolist()})")
    print(flush=True)


if __name__ == "__main__":
    main()
