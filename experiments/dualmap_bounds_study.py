"""The analytic upper bounds on SLAM covariance without a compass (A. Mourikis and S. Roumeliotis;
`jaxslam.analysis.dualmap_bounds`) against the dual-map filter, EKF-SLAM and Monte Carlo.

  1. Fig. 1 (`dualmap_square`, one run of 100 s): the landmark and pose variances of EKF-SLAM with
     relative-position observations and of the dual map (Eq. 32 for its pose) on one plot, and
     their largest relative difference (also at one tenth of every noise std: they differ by
     linearisation, so ten times less); fig1.png.
  2. Fig. 3 in simulation (`dualmap_pioneer`, --runs runs of 300 s): the dual map's standard
     deviations (a landmark: the root of the trace of its 2 x 2 covariance, the worst landmark;
     the orientation; the position: the root of the trace) and the Monte-Carlo error standard
     deviations against the steady-state bounds (Eqs. 26, 38 as in the paper and 37, 39) and the
     bound at every step (Lemmas 3.1-3.2); the largest ratio MC std / bound after the transient
     (the steps before the bound is within 1 % of its steady state) and the ratio bound / MC std
     over time (the paper reports 2-3 for random motion); fig3.png, fig3_ratio.png.
  3. The guaranteed accuracy `jaxslam bounds` prints for both scenarios.
  4. The bounds beyond the paper's set-up: N = 4-40 landmarks placed at random (at least 0.5 m
     apart) in the 10 m x 4 m area, the paper's noise and its odometry or its measurement noise
     std times 0.3 or 3, every landmark in every scan, --sweep-runs runs each: the worst ratio of
     Monte-Carlo std to the steady-state bound after the transient over every set-up and quantity
     (it must not exceed 1); sweep.png.

Writes dualmap_bounds.json and the figures into --out; finished chunks of runs are kept under
--out/runs (with the set-up they belong to) and reused when the study is run again.

    python experiments/dualmap_bounds_study.py --quick --out results/dualmap_bounds
    python experiments/dualmap_bounds_study.py --out results/dualmap_bounds
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import hashlib
import json
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from study_output import legend_outside, log_scale, new_figure, save_png, write_study

from jaxslam import files
from jaxslam.analysis import dualmap_bounds as bounds
from jaxslam.analysis.consistency import pose_error
from jaxslam.filters import dualmap, ekf
from jaxslam.filters.base import run
from jaxslam.sim import get_scenario, simulate
from jaxslam.types import Gaussian, Observations

SWEEP_LANDMARKS = (4, 10, 20, 40)
SWEEP_NOISE = {"paper": (1.0, 1.0), "odometry x0.3": (0.3, 1.0), "odometry x3": (3.0, 1.0), "measurement x0.3": (1.0, 0.3), "measurement x3": (1.0, 3.0)}
"""The sweep's noise levels: factors on the odometry stds (sigma_v, sigma_w) and on the measurement std
(scaling both alike scales every covariance and every bound alike and leaves their ratios unchanged)."""
SETTLED = 0.01
"""The transient ends where the step's bound is within this fraction of its steady state."""


def _params(scenario):
    return ekf.EKFParams(jnp.asarray(scenario.control_cov), jnp.asarray(scenario.meas_cov))


def _observations(data, r=slice(None)):
    return Observations(jnp.asarray(data.z[r]), jnp.asarray(data.valid[r]), jnp.asarray(data.label[r], jnp.int32))


# -- 1. Fig. 1 -------------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnums=0)
def _one_run(filt, params, pose, prior_cov, controls, obs):
    _, out = run(filt, params, Gaussian(pose, prior_cov), controls, obs)
    return out.core.pose_cov, out.landmarks.covs


def figure_1(out_dir, seed):
    """EKF-SLAM against the dual map on one run of `dualmap_square` (result 1)."""
    base = get_scenario("dualmap_square")
    t = base.dt * np.arange(1, base.steps + 1)
    study, curves = {}, {}
    for scale in (1.0, 0.1):
        s = dataclasses.replace(base, sigma_v=base.sigma_v * scale, sigma_w=base.sigma_w * scale, sigma_r=base.sigma_r * scale, sigma_b=base.sigma_b * scale)
        data = simulate(s, 1, jax.random.PRNGKey(seed))
        filters = {
            "ekf": ekf.build(ekf.EKFConfig(s.motion, s.sensor, 4, s.dt, landmark_outputs=True)),
            "dualmap": dualmap.build(dualmap.DualMapConfig(s.motion, s.sensor, 4, s.dt, landmark_outputs=True)),
        }
        out = {name: _one_run(f, _params(s), jnp.asarray(data.initial_pose[0]), jnp.asarray(s.initial_cov), jnp.asarray(data.controls[0]), _observations(data, 0)) for name, f in filters.items()}
        pose = {name: np.diagonal(np.asarray(o[0]), axis1=1, axis2=2) for name, o in out.items()}  # (T, 3)
        lms = {name: np.diagonal(np.asarray(o[1]), axis1=2, axis2=3) for name, o in out.items()}  # (T, L, 2)
        moving = pose["ekf"] > 0  # the first step's y variance is 0 in both
        study[f"noise_x{scale:g}"] = {
            "largest_relative_difference_landmark_variance": float(np.max(np.abs(lms["dualmap"] / lms["ekf"] - 1))),
            "largest_relative_difference_pose_variance": float(np.max(np.abs(pose["dualmap"][moving] / pose["ekf"][moving] - 1))),
            "largest_relative_difference_pose_variance_by_entry": {k: float(np.max(np.abs(pose["dualmap"][:, i][moving[:, i]] / pose["ekf"][:, i][moving[:, i]] - 1))) for i, k in enumerate(("x", "y", "heading"))},
            "largest_relative_difference_pose_variance_after_1s": float(np.max(np.abs(pose["dualmap"][10:] / pose["ekf"][10:] - 1))),
        }
        if scale == 1.0:
            curves = (pose, lms)
    pose, lms = curves
    fig, (ax_m, ax_p) = new_figure(7.5, 6.5, rows=2)
    for l in range(4):
        for axis, style in ((0, "-"), (1, "--")):
            ax_m.plot(t, lms["ekf"][:, l, axis], f"C{l}{style}", lw=2.5, alpha=0.35, label="EKF-SLAM" if l == axis == 0 else None)
            ax_m.plot(t, lms["dualmap"][:, l, axis], f"C{l}{style}", lw=0.8, label="dual map" if l == axis == 0 else None)
    for i, name in enumerate(("x [m^2]", "y [m^2]", "heading [rad^2]")):
        ax_p.plot(t, pose["ekf"][:, i], f"C{i}-", lw=2.5, alpha=0.35, label=f"EKF-SLAM {name}")
        ax_p.plot(t, pose["dualmap"][:, i], f"C{i}-", lw=0.8, label=f"dual map (Eq. 32) {name}")
    for ax, label in ((ax_m, "landmark variances [m^2]"), (ax_p, "pose variances")):
        log_scale(ax, label)
        legend_outside(ax, fontsize="x-small")
    ax_m.set_title(f"EKF-SLAM and dual map on {base.name}, one run")
    ax_p.set_xlabel("time [s]")
    return study, save_png(fig, os.path.join(out_dir, "fig1.png"))


# -- Monte Carlo -------------------------------------------------------------------------------


SEQUENTIAL_FROM = 20
"""With this many landmarks or more the runs of a chunk are filtered one after the other: the dual map
then skips its landmark initialisation at the steps without a new landmark (vmapped, it computes both
branches of that `lax.cond`), which outweighs the vectorisation over runs."""


@functools.partial(jax.jit, static_argnums=0)
def _run_errors(filt, params, prior_cov, poses, controls, obs, truth, landmarks):
    """Per run and step: squared errors and filter variances of the map (T, L; the trace of each
    landmark's 2 x 2), the position (T,; the trace) and the heading (T,), and which landmarks are mapped."""

    def one(pose, controls, obs, truth):
        _, out = run(filt, params, Gaussian(pose, prior_cov), controls, obs)
        e = pose_error(out.core.pose_mean, truth)
        cov = out.core.pose_cov
        lm = out.landmarks
        return {
            "map_sq": jnp.sum((lm.means - landmarks) ** 2, axis=-1) * lm.active,
            "map_var": jnp.trace(lm.covs, axis1=-2, axis2=-1) * lm.active,
            "mapped": lm.active,
            "position_sq": e[:, 0] ** 2 + e[:, 1] ** 2,
            "position_var": cov[:, 0, 0] + cov[:, 1, 1],
            "heading_sq": e[:, 2] ** 2,
            "heading_var": cov[:, 2, 2],
        }

    if filt.config.num_landmarks >= SEQUENTIAL_FROM:
        one = jax.custom_batching.sequential_vmap(one)
    return jax.vmap(one)(poses, controls, obs, truth)


def _fingerprint(scenario, filt, seed) -> str:
    text = json.dumps({"scenario": scenario.name, "steps": scenario.steps, "landmarks": np.asarray(scenario.landmarks).tolist(), "noise": scenario.noise(), "pd": scenario.detection_prob, "filter": filt.name, "seed": seed}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def monte_carlo(scenario, runs, *, seed, chunk, store):
    """The dual map on `runs` runs of `scenario` (run r from fold_in(PRNGKey(seed), r)): per step, the
    Monte-Carlo error variances and the mean filter variances of the map (T, L), the position and the
    heading (T,), and run 0's filter variances; chunks of runs are kept under `store` and reused."""
    filt = dualmap.build(dualmap.DualMapConfig(scenario.motion, scenario.sensor, len(scenario.landmarks), scenario.dt, landmark_outputs=True))
    tag = _fingerprint(scenario, filt, seed)
    os.makedirs(store, exist_ok=True)
    sums, first = None, None
    for start in range(0, runs, chunk):
        count = min(chunk, runs - start)
        path = os.path.join(store, f"{tag}_{start:06d}_{count}.npz")
        if os.path.exists(path):
            with np.load(path) as f:
                part = {k: f[k] for k in f.files}
        else:
            data = simulate(scenario, count, jax.random.PRNGKey(seed), first_run=start)
            out = _run_errors(filt, _params(scenario), jnp.asarray(scenario.initial_cov), jnp.asarray(data.initial_pose), jnp.asarray(data.controls), _observations(data), jnp.asarray(data.truth_pose), jnp.asarray(scenario.landmarks))
            out = {k: np.asarray(v) for k, v in out.items()}
            part = {k: v.sum(0) for k, v in out.items()}
            part.update({f"first_{k}": v[0] for k, v in out.items()})
            files.write_npz(path, part)
        first = first or {k[6:]: part[k] for k in part if k.startswith("first_")}
        sums = {k: part[k] + (0 if sums is None else sums[k]) for k in part if not k.startswith("first_")}
    mapped = np.maximum(sums["mapped"], 1)
    return {
        "map_mc": sums["map_sq"] / mapped,
        "map_filter": sums["map_var"] / mapped,
        "position_mc": sums["position_sq"] / runs,
        "position_filter": sums["position_var"] / runs,
        "heading_mc": sums["heading_sq"] / runs,
        "heading_filter": sums["heading_var"] / runs,
        "first": first,
    }


def bound_curves(scenario):
    """The steady-state bounds (std, per quantity) and the bound at every step (T,) of `scenario`:
    map (sqrt(2 r_map), Eq. 26), orientation by Eq. 38 (the paper's Fig. 3) and Eq. 37, position by
    Eq. 39 with either; the step bounds from the per-step Riccati bound (step t: t propagations after
    the maps start at step 0; at step 0 the bound is the first scan's, r I and a pose known exactly)."""
    inputs = bounds.scenario_inputs(scenario)
    n, rho = inputs["landmarks"], inputs["max_range"]
    q = bounds.process_noise_bound(n, scenario.sigma_v, scenario.sigma_w, scenario.dt, rho)
    r_map = bounds.map_variance_bound(q, inputs["meas_var"])
    steady = {
        "map": math.sqrt(2 * r_map),
        "orientation_eq38": math.sqrt(bounds.orientation_variance_bound_min_separation(n, inputs["min_separation"], r_map)),
        "orientation_eq37": math.sqrt(bounds.orientation_variance_bound(inputs["landmark_positions"], r_map)),
    }
    steady["position_eq38"] = math.sqrt(2 * bounds.position_variance_bound(n, r_map, steady["orientation_eq38"] ** 2, rho))
    steady["position_eq37"] = math.sqrt(2 * bounds.position_variance_bound(n, r_map, steady["orientation_eq37"] ** 2, rho))
    per_step = bounds.riccati_bounds(q, inputs["meas_var"], scenario.steps - 1)
    b = np.concatenate([[inputs["meas_var"]], per_step.updated[:, 1, 1]])
    half_weight = np.concatenate([[0.0], per_step.fit_weight]) / 2  # r_map's place in Eqs. 37-39 at each step
    orientation = 4 * n * half_weight / np.sum((inputs["landmark_positions"][:, None] - inputs["landmark_positions"][None]) ** 2)
    step = {"map": np.sqrt(2 * b), "orientation_eq37": np.sqrt(orientation), "position_eq37": np.sqrt(2 * (2 * half_weight / n + rho**2 * orientation))}
    settled = (np.abs(b / r_map - 1) <= SETTLED) & (np.abs(half_weight / r_map - 1) <= SETTLED)
    if not settled.any():
        raise ValueError(f"the bound of {scenario.name} does not settle within its {scenario.steps} steps: run longer")
    transient = int(np.argmax(settled))
    return steady, step, transient, {"q_m2": q, "r_map_m2": r_map, **{k: v for k, v in inputs.items() if k != "landmark_positions"}}


def ratios(mc, steady, step, transient):
    """The largest MC std / steady-state bound after the transient, bound / MC std over it (min,
    median, max), and the largest filter std / the step's bound over every step (Lemma 3.1)."""
    stds = {"map": np.sqrt(mc["map_mc"].max(axis=1)), "orientation": np.sqrt(mc["heading_mc"]), "position": np.sqrt(mc["position_mc"])}
    filters = {"map": np.sqrt(mc["map_filter"].max(axis=1)), "orientation": np.sqrt(mc["heading_filter"]), "position": np.sqrt(mc["position_filter"])}
    out = {}
    for name, std in stds.items():
        for key, bound in steady.items():
            if key.split("_")[0] != name:
                continue
            after = std[transient:]
            out[key] = {
                "steady_bound": bound,
                "worst_mc_std_over_bound": float(after.max() / bound),
                "bound_over_mc_std": {"min": float(bound / after.max()), "median": float(np.median(bound / after)), "max": float(bound / after.min())},
                "bound_over_filter_std_median": float(np.median(bound / filters[name][transient:])),
            }
        key = {"map": "map", "orientation": "orientation_eq37", "position": "position_eq37"}[name]
        moving = step[key] > 0
        out[key]["worst_filter_std_over_step_bound"] = float(np.max(filters[name][moving] / step[key][moving]))
    return out


# -- 2. Fig. 3 -------------------------------------------------------------------------------


def figure_3(out_dir, runs, steps, seed, chunk):
    s = get_scenario("dualmap_pioneer", steps=steps)
    t0 = time.perf_counter()
    mc = monte_carlo(s, runs, seed=seed, chunk=chunk, store=os.path.join(out_dir, "runs", "fig3"))
    wall = time.perf_counter() - t0
    steady, step, transient, inputs = bound_curves(s)
    table = ratios(mc, steady, step, transient)
    t = s.dt * np.arange(1, s.steps + 1)
    curves = {
        "map": (np.sqrt(mc["first"]["map_var"].max(axis=1)), np.sqrt(mc["map_mc"].max(axis=1)), ("map",), "landmark std [m]"),
        "orientation": (np.sqrt(mc["first"]["heading_var"]), np.sqrt(mc["heading_mc"]), ("orientation_eq38", "orientation_eq37"), "orientation std [rad]"),
        "position": (np.sqrt(mc["first"]["position_var"]), np.sqrt(mc["position_mc"]), ("position_eq38", "position_eq37"), "position std [m]"),
    }
    fig, axes = new_figure(7.5, 8.0, rows=3)
    ratio_fig, ratio_axes = new_figure(7.5, 6.0, rows=3)
    for (name, (filt, mcs, keys, label)), ax, rax in zip(curves.items(), axes, ratio_axes):
        ax.plot(t, filt, "C0-", lw=1.0, label="dual map, run 0")
        ax.plot(t, mcs, "C1-", lw=1.0, label=f"Monte Carlo ({runs} runs)")
        for i, key in enumerate(keys):
            ax.axhline(steady[key], color="k", ls=["--", "-."][i], lw=1.0, label=f"bound ({key.replace('_', ', ')})")
            rax.plot(t[transient:], steady[key] / mcs[transient:], f"C{i + 2}-", lw=1.0, label=f"bound ({key.replace('_', ', ')}) / MC std")
        step_key = keys[-1]
        ax.plot(t, step[step_key], "k:", lw=1.0, label="bound at each step")
        log_scale(ax, label)
        legend_outside(ax, fontsize="x-small")
        rax.axhline(1.0, color="k", lw=0.8)
        rax.set_ylabel(f"{name}: bound / MC")
        legend_outside(rax, fontsize="x-small")
    axes[0].set_title(f"dual map on {s.name}, {runs} runs, against the bounds")
    ratio_axes[0].set_title(f"dual map on {s.name}, {runs} runs: bound / Monte-Carlo std")
    axes[-1].set_xlabel("time [s]")
    ratio_axes[-1].set_xlabel("time [s]")
    figures = [save_png(fig, os.path.join(out_dir, "fig3.png")), save_png(ratio_fig, os.path.join(out_dir, "fig3_ratio.png"))]
    study = {"scenario": s.name, "runs": runs, "steps": s.steps, "transient_steps": transient, "inputs": inputs, "steady_bounds": steady, "ratios": table, "wall_s": wall}
    return study, figures


# -- 4. the sweep ----------------------------------------------------------------------------


def sweep_scenario(count: int, odometry: float, measurement: float, steps: int, seed: int):
    """`dualmap_pioneer`'s area and motion with `count` landmarks uniform at random in it, each drawn
    again until it is at least 0.5 m from those before it (NumPy generator seed + count), the odometry
    stds times `odometry`, the measurement std times `measurement`, every landmark in every scan."""
    rng = np.random.default_rng(seed + count)
    landmarks = np.empty((0, 2))
    while len(landmarks) < count:
        point = rng.uniform([0.0, 0.0], [10.0, 4.0])
        if len(landmarks) == 0 or np.linalg.norm(landmarks - point, axis=1).min() >= 0.5:
            landmarks = np.vstack([landmarks, point])
    base = get_scenario("dualmap_pioneer", steps=steps)
    return dataclasses.replace(
        base, name=f"dualmap_sweep_{count}_{odometry:g}_{measurement:g}", landmarks=landmarks, max_obs=count, detection_prob=1.0,
        sigma_v=base.sigma_v * odometry, sigma_w=base.sigma_w * odometry, sigma_r=base.sigma_r * measurement, sigma_b=base.sigma_b * measurement,
    )  # fmt: skip


def sweep(out_dir, runs, steps, seed, chunk):
    rows, worst = [], {"ratio": 0.0}
    for count in SWEEP_LANDMARKS:
        for noise, (odometry, measurement) in SWEEP_NOISE.items():
            s = sweep_scenario(count, odometry, measurement, steps, seed)
            t0 = time.perf_counter()
            mc = monte_carlo(s, runs, seed=seed, chunk=chunk, store=os.path.join(out_dir, "runs", "sweep"))
            steady, step, transient, inputs = bound_curves(s)
            table = ratios(mc, steady, step, transient)
            row = {"landmarks": count, "noise": noise, "transient_steps": transient, "wall_s": time.perf_counter() - t0, "inputs": inputs, "ratios": table}
            rows.append(row)
            for key, r in table.items():
                if r["worst_mc_std_over_bound"] > worst["ratio"]:
                    worst = {"ratio": r["worst_mc_std_over_bound"], "quantity": key, "landmarks": count, "noise": noise}
            print(f"  N = {count:2d}, noise {noise}: worst MC std / bound " + ", ".join(f"{k} {r['worst_mc_std_over_bound']:.3f}" for k, r in table.items()), flush=True)
    fig, axes = new_figure(9.0, 4.5)
    (ax,) = axes
    for i, key in enumerate(("map", "orientation_eq37", "position_eq37", "orientation_eq38", "position_eq38")):
        for j, noise in enumerate(SWEEP_NOISE):
            values = [row["ratios"][key]["worst_mc_std_over_bound"] for row in rows if row["noise"] == noise]
            ax.plot(SWEEP_LANDMARKS, values, f"C{i}{'osv^D'[j]}-", lw=0.8, label=f"{key}, {noise}")
    ax.axhline(1.0, color="k", lw=1.0)
    ax.set_xlabel("landmarks N")
    ax.set_ylabel("worst MC std / steady-state bound")
    ax.set_title(f"dualmap_pioneer's area with N landmarks, {runs} runs a point")
    legend_outside(ax, fontsize="xx-small", ncol=2)
    return {"runs": runs, "steps": steps, "landmarks": list(SWEEP_LANDMARKS), "noise": SWEEP_NOISE, "rows": rows, "worst": worst}, save_png(fig, os.path.join(out_dir, "sweep.png"))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=None, help="Monte-Carlo runs of Fig. 3 (default 200, quick 20)")
    p.add_argument("--steps", type=int, default=None, help="steps of Fig. 3's runs, 0.1 s each (default 3000, quick 600)")
    p.add_argument("--sweep-runs", type=int, default=None, help="runs per set-up of the sweep (default 100, quick 10)")
    p.add_argument("--sweep-steps", type=int, default=None, help="steps per run of the sweep (default 1000, quick 300)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=50, help="runs filtered together (finished chunks are kept under OUT/runs and reused)")
    p.add_argument("--quick", action="store_true", help="a small study (a few minutes)")
    p.add_argument("--out", default="results/dualmap_bounds")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    runs = args.runs or (20 if args.quick else 200)
    steps = args.steps or (600 if args.quick else 3000)
    sweep_runs = args.sweep_runs or (10 if args.quick else 100)
    sweep_steps = args.sweep_steps or (300 if args.quick else 1000)
    os.makedirs(args.out, exist_ok=True)

    fig1, fig1_path = figure_1(args.out, args.seed)
    print("1. Fig. 1 (dualmap_square, 100 s): largest relative difference, dual map against EKF-SLAM")
    for key, row in fig1.items():
        print(f"  {key}: landmark variances {row['largest_relative_difference_landmark_variance']:.3%}, pose variances {row['largest_relative_difference_pose_variance']:.3%}")
    fig3, fig3_paths = figure_3(args.out, runs, steps, args.seed, args.chunk)
    print(f"2. Fig. 3 (dualmap_pioneer, {runs} runs x {fig3['steps']} steps, transient {fig3['transient_steps']} steps, {fig3['wall_s']:.0f} s)")
    for key, r in fig3["ratios"].items():
        b = r["bound_over_mc_std"]
        print(f"  {key:17s} bound {r['steady_bound']:.4g}: worst MC std / bound {r['worst_mc_std_over_bound']:.3f}; bound / MC std min {b['min']:.2f} median {b['median']:.2f} max {b['max']:.2f}")
    design = {name: bounds.design_bounds(**bounds.scenario_inputs(get_scenario(name))) for name in ("dualmap_square", "dualmap_pioneer")}
    print("3. jaxslam bounds --scenario NAME")
    for name, d in design.items():
        print(f"  {name}: map {d['map_std_bound_m']:.4g} m, orientation {d['orientation_std_bound_rad']:.4g} rad, position {d['position_std_bound_m']:.4g} m")
    print(f"4. sweep ({sweep_runs} runs x {sweep_steps} steps per set-up)")
    swept, sweep_path = sweep(args.out, sweep_runs, sweep_steps, args.seed, args.chunk)
    w = swept["worst"]
    print(f"  worst MC std / bound: {w['ratio']:.3f} ({w['quantity']}, N = {w['landmarks']}, noise {w['noise']})")
    study = {"fig1": fig1, "fig3": fig3, "design_bounds": design, "sweep": swept}
    return write_study(args.out, "dualmap_bounds.json", study, [fig1_path, *fig3_paths, sweep_path])


if __name__ == "__main__":
    main()
