"""Consistency of EKF-SLAM and its variants (Huang, Mourikis and Roumeliotis, ICRA
2008 / IJRR 2010): Monte-Carlo runs of the standard EKF, the first-estimates
Jacobian EKF (fej), the iterated EKF (iekf) and the EKF with Jacobians at the
true states (ideal) on one scenario.

Writes into --out:
  anees_<scenario>.png   pose ANEES over time of the four filters, 95 % bounds;
  rmse_<scenario>.png    position and heading RMSE over time;
  sweep_<scenario>.png   time-averaged ANEES of ekf (and fej) against the std of
                         the second control (turn rate for huang_circle, steering
                         angle for webmap), with the 95 % bounds;
  consistency_<scenario>.json  the table and the sweep.
The table (time-averaged ANEES, fraction of steps inside the bounds, RMSE) is
printed. Finished chunks of runs are kept under --out/runs: an interrupted study
run again with the same options resumes. The sweep reports the smallest swept std at which the standard EKF's
time-averaged ANEES leaves its 95 % bounds.

    python experiments/consistency_study.py --quick --out results/consistency
    python experiments/consistency_study.py --runs 100 --scenario huang_circle --out results/consistency
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import time

import jax
import numpy as np
from study_output import draw_bounds, draw_series, legend_outside, log_scale, new_figure, save_png, write_study

from jaxslam import mc, plotting
from jaxslam.analysis import chi2_bounds, consistency_summary, rmse_over_time, rmse_overall
from jaxslam.filters.registry import make_filter
from jaxslam.sim import get_scenario

FILTERS = ("ekf", "fej", "iekf", "ideal")


def run_filter(name, scenario, runs, *, seed, chunk, iterations, progress, store=None):
    """Monte-Carlo study of one filter on `scenario`: (StudyResult, wall seconds).

    store: a directory keeping the finished chunks, so that an interrupted study resumes.
    """
    options = {"iterations": iterations} if name == "iekf" else {}
    filt, params = make_filter(name, scenario.motion, scenario.sensor, len(scenario.landmarks), scenario.dt, scenario.control_cov, scenario.meas_cov, **options)
    source = mc.scenario_source(scenario, jax.random.PRNGKey(seed))
    fingerprint = {"scenario": scenario.name, "steps": scenario.steps, "runs": runs, "seed": seed, "noise": scenario.noise(), "filter": name, **options}
    t0 = time.perf_counter()
    result = mc.run_monte_carlo(filt, params, source, runs, initial_cov=scenario.initial_cov, chunk=chunk, progress=progress, out_dir=store, fingerprint=fingerprint)
    return result, time.perf_counter() - t0


def summarise(result, confidence=0.95):
    """Row of the table: time-averaged pose ANEES, fraction inside, RMSE, ANIS, the median
    over runs of each run's time-averaged NEES, and the runs whose innovations left the
    filter's prediction (time-averaged NIS / dof above 3: diverged); and the curves."""
    cons = consistency_summary(result.nees_pose, result.nis, result.nis_dof, confidence=confidence)
    acc = rmse_overall(result.pose_mean, result.truth_pose)
    curves = rmse_over_time(result.pose_mean, result.truth_pose)
    row = {
        "anees_pose": cons["anees_pose"],
        "frac_inside_pose": cons["frac_inside_pose"],
        "pos_rmse_m": float(acc["pos_rmse_m"]),
        "heading_rmse_deg": float(acc["heading_rmse_deg"]),
        "anis": cons["anis"],
        "frac_inside_nis": cons["frac_inside_nis"],
        "median_run_nees_pose": float(np.median(np.nanmean(result.nees_pose, axis=1))),
        "diverged_runs": int(np.sum(result.nis.sum(1) > 3.0 * np.maximum(result.nis_dof.sum(1), 1.0))),
    }
    return row, cons["pose_test"].average, np.asarray(curves["pos_rmse"]), np.rad2deg(np.asarray(curves["heading_rmse"]))


def plot_rmse_comparison(path, t, pos, head, title):
    """Position and heading RMSE of several filters, two panels."""
    fig, (ax_p, ax_h) = new_figure(8.0, 5.0, rows=2)
    for i, name in enumerate(pos):
        draw_series(ax_p, t, pos[name], label=name, color=f"C{i}")
        draw_series(ax_h, t, head[name], label=name, color=f"C{i}")
    ax_p.set_ylabel("position RMSE [m]")
    ax_h.set_ylabel("heading RMSE [deg]")
    ax_h.set_xlabel("time [s]")
    ax_p.set_title(title)
    legend_outside(ax_p)
    return save_png(fig, path)


def plot_sweep(path, sigmas_deg, anees, bounds, threshold, xlabel, title):
    fig, (ax,) = new_figure(7.5, 4.0)
    draw_bounds(ax, sigmas_deg, bounds)
    for i, (name, values) in enumerate(anees.items()):
        ax.plot(sigmas_deg, values, f"C{i}o-", lw=1.0, label=name)
    if threshold is not None:
        ax.axvline(threshold, color="C3", ls="--", lw=1.0, label=f"ekf leaves its bounds: {threshold:.3g}")
    log_scale(ax, xlabel, axis="x")
    log_scale(ax, "time-averaged pose ANEES")
    ax.set_title(title)
    legend_outside(ax)
    return save_png(fig, path)


def heading_noise_sweep(scenario, sigmas, runs, *, seed, chunk, filters, progress, store):
    """Time-averaged pose ANEES and heading RMSE [deg] against the second control's std sigmas [rad, rad/s]."""
    table = {name: [] for name in filters}
    heading = {name: [] for name in filters}
    for i, sigma in enumerate(sigmas):
        s = dataclasses.replace(scenario, sigma_w=float(sigma))
        for name in filters:
            result, _ = run_filter(name, s, runs, seed=seed, chunk=chunk, iterations=1, progress=progress, store=os.path.join(store, f"sweep_{i}_{name}"))
            row = summarise(result)[0]
            table[name].append(row["anees_pose"])
            heading[name].append(row["heading_rmse_deg"])
    return table, heading


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="huang_circle", choices=["huang_circle", "webmap"])
    p.add_argument("--runs", type=int, default=None, help="Monte-Carlo runs (default 100, quick 20)")
    p.add_argument("--steps", type=int, default=None, help="steps per run (default: the scenario's; quick: 500 / 2000)")
    p.add_argument("--iekf-iterations", type=int, default=3, help="Gauss-Newton iterations of the iterated update")
    p.add_argument("--sweep-points", type=int, default=None, help="values in the heading-noise sweep (default 9, quick 5)")
    p.add_argument("--sweep-runs", type=int, default=None, help="runs per sweep value (default: --runs)")
    p.add_argument("--no-sweep", action="store_true", help="skip the heading-noise sweep")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=25, help="runs filtered together (finished chunks are kept under OUT/runs and reused)")
    p.add_argument("--quick", action="store_true", help="small study (seconds to a minute)")
    p.add_argument("--out", default="results/consistency")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)

    runs = args.runs or (20 if args.quick else 100)
    steps = args.steps or ((500 if args.scenario == "huang_circle" else 2000) if args.quick else None)
    scenario = get_scenario(args.scenario, steps=steps)
    os.makedirs(args.out, exist_ok=True)
    progress = not args.no_progress
    t = scenario.dt * np.arange(1, scenario.steps + 1)

    table, anees, pos, head = {}, {}, {}, {}
    for name in FILTERS:
        store = os.path.join(args.out, "runs", scenario.name, name)
        result, wall = run_filter(name, scenario, runs, seed=args.seed, chunk=args.chunk, iterations=args.iekf_iterations, progress=progress, store=store)
        row, anees[name], pos[name], head[name] = summarise(result)
        table[name] = {**row, "wall_s": wall}
        print(f"  {name}: done in {wall:.1f} s", flush=True)
    bounds = chi2_bounds(runs, 3)
    figures = [
        plotting.plot_anees_comparison(os.path.join(args.out, f"anees_{scenario.name}.png"), t, anees, bounds, title=f"{', '.join(FILTERS)} on {scenario.name}, {runs} runs"),
        plot_rmse_comparison(os.path.join(args.out, f"rmse_{scenario.name}.png"), t, pos, head, title=f"{', '.join(FILTERS)} on {scenario.name}, {runs} runs"),
    ]

    print(f"{scenario.name}: {runs} runs x {scenario.steps} steps; pose ANEES 95 % bounds [{bounds[0]:.3f}, {bounds[1]:.3f}] (dof 3)")
    print(f"  {'filter':<7}{'ANEES':>9}{'inside':>9}{'pos RMSE [m]':>14}{'head RMSE [deg]':>17}{'ANIS':>8}{'median run NEES':>17}{'diverged':>10}{'time [s]':>10}")
    for name, row in table.items():
        print(
            f"  {name:<7}{row['anees_pose']:>9.3f}{100 * row['frac_inside_pose']:>8.1f}%{row['pos_rmse_m']:>14.4f}{row['heading_rmse_deg']:>17.4f}"
            f"{row['anis']:>8.3f}{row['median_run_nees_pose']:>17.3f}{row['diverged_runs']:>10d}{row['wall_s']:>10.1f}"
        )

    out = {
        "scenario": scenario.name,
        "runs": runs,
        "steps": scenario.steps,
        "noise": scenario.noise(),
        "iekf_iterations": args.iekf_iterations,
        "anees_pose_bounds": [float(b) for b in bounds],
        "table": table,
    }
    if not args.no_sweep:
        points = args.sweep_points or (5 if args.quick else 9)
        sweep_runs = args.sweep_runs or runs
        base = scenario.sigma_w
        sigmas = base * np.geomspace(1 / 30, 3, points)
        store = os.path.join(args.out, "runs", scenario.name)
        sweep, sweep_heading = heading_noise_sweep(scenario, sigmas, sweep_runs, seed=args.seed, chunk=args.chunk, filters=("ekf", "fej"), progress=progress, store=store)
        s_bounds = chi2_bounds(sweep_runs, 3)
        outside = [i for i, a in enumerate(sweep["ekf"]) if not s_bounds[0] <= a <= s_bounds[1]]
        threshold = float(np.degrees(sigmas[outside[0]])) if outside else None
        unit = "deg/s" if scenario.name == "huang_circle" else "deg"
        what = "turn-rate noise std" if scenario.name == "huang_circle" else "steering-angle noise std"
        figures.append(plot_sweep(os.path.join(args.out, f"sweep_{scenario.name}.png"), np.degrees(sigmas), sweep, s_bounds, threshold, f"{what} [{unit}]", f"ekf, fej on {scenario.name}, {sweep_runs} runs a point"))
        out["sweep"] = {
            "quantity": f"{what} [{unit}]",
            "runs": sweep_runs,
            "values": np.degrees(sigmas).tolist(),
            "scenario_value": math.degrees(base),
            "anees_pose": sweep,
            "heading_rmse_deg": sweep_heading,
            "anees_pose_bounds": [float(b) for b in s_bounds],
            "ekf_leaves_bounds_at": threshold,
        }
        print(f"sweep of the {what} ({sweep_runs} runs each): time-averaged pose ANEES")
        for i, sigma in enumerate(np.degrees(sigmas)):
            print(f"  {sigma:9.4f} {unit}: " + "  ".join(f"{name} {sweep[name][i]:8.3f} (heading RMSE {sweep_heading[name][i]:.2f} deg)" for name in sweep))
        if threshold is None:
            print("  the standard EKF stays inside its bounds over the whole sweep")
        else:
            at = outside[0]
            print(f"  the standard EKF's ANEES first leaves [{s_bounds[0]:.3f}, {s_bounds[1]:.3f}] at {threshold:.4g} {unit}, heading RMSE {sweep_heading['ekf'][at]:.2f} deg")
    return write_study(args.out, f"consistency_{scenario.name}.json", out, figures)


if __name__ == "__main__":
    main()
