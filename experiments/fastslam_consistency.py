"""Consistency of FastSLAM 1.0 and 2.0 against EKF-SLAM on `webmap` (Bailey,
Nieto and Nebot, "Consistency of the FastSLAM algorithm", ICRA 2006: the
particle filter's pose estimate becomes overconfident over time as
resampling depletes the path history).

Monte-Carlo runs of fastslam1 and fastslam2 (100 particles, known and
maximum-likelihood association) and EKF-SLAM (known association), and of
fastslam1 / fastslam2 with 10, 100 and 1000 particles (known association,
over the first `--sweep-steps` steps). For every study: the pose ANEES over
time with its 95 % chi-square bounds (3 dof), the time at which the ANEES
leaves its bounds (the first step from which it stays above the upper bound
for `--persist` seconds; a single step outside the bounds happens by chance
at 5 % of the steps), and the filter's own position variance (trace of the
2x2 position covariance, averaged over runs) against the EKF's: a particle
filter with enough particles follows the EKF's covariance, and its
degeneracy shows as a covariance that stops growing while the error does.

Writes into --out:
  fastslam_anees.png          pose ANEES over time, one panel per association
                              and one for the particle counts, and the
                              position variance of the particle counts;
  fastslam_consistency.json   per study: time-averaged ANEES, fraction of
                              steps inside the bounds, departure time [s],
                              the ANEES and position-variance curves;
  runs/                       finished chunks of runs (an interrupted study
                              run again resumes from them).

    python experiments/fastslam_consistency.py --quick --out results/fastslam_consistency
    python experiments/fastslam_consistency.py --out results/fastslam_consistency
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import numpy as np

from jaxslam import files, mc
from jaxslam.analysis import chi2_bounds, departure_time
from jaxslam.plotting import draw_bounds, draw_series, legend_outside, log_scale, new_figure, save_png
from jaxslam.filters.registry import make_filter
from jaxslam.sim import get_scenario

POSE_DOF = 3


def study(name, scenario, runs, *, particles, association, seed, chunk, progress, out):
    """Monte-Carlo study of one filter: (pose NEES (R, T), position variance
    (T,) averaged over runs [m^2], wall seconds); chunks kept under out/runs."""
    options = {} if name == "ekf" else {"particles": particles, "association": association}
    filt, params = make_filter(name, scenario.motion, scenario.sensor, len(scenario.landmarks), scenario.dt, scenario.control_cov, scenario.meas_cov, **options)
    source = mc.scenario_source(scenario, jax.random.PRNGKey(seed))
    tag = f"{name}_{association}_{particles or 0}_{len(scenario.controls)}"
    fingerprint = {"filter": name, "particles": particles, "association": association, "steps": len(scenario.controls), "runs": runs, "seed": seed}
    t0 = time.perf_counter()
    result = mc.run_monte_carlo(
        filt, params, source, runs, initial_cov=scenario.initial_cov, key=jax.random.PRNGKey(seed + 1), chunk=chunk, progress=progress,
        out_dir=os.path.join(out, "runs", tag), fingerprint=fingerprint,
    )
    variance = np.trace(result.pose_cov[..., :2, :2], axis1=-2, axis2=-1).mean(axis=0)
    return result.nees_pose, variance, time.perf_counter() - t0


def summarise(nees, variance, dt, persist_steps, confidence=0.95):
    """ANEES curve (T,) (NaN where some run has no NEES), bounds, time average,
    fraction inside, departure time, and the position-variance curve (T,)."""
    runs = nees.shape[0]
    complete = np.all(np.isfinite(nees), axis=0)
    anees = np.where(complete, np.mean(np.where(complete, nees, 0.0), axis=0), np.nan)
    lo, hi = chi2_bounds(runs, POSE_DOF, confidence)
    tested = np.isfinite(anees)
    return {
        "anees_mean": float(np.mean(anees[tested])),
        "frac_inside": float(np.mean((anees[tested] >= lo) & (anees[tested] <= hi))),
        "departure_s": departure_time(anees, hi, dt, persist_steps),
        "bounds": [lo, hi],
        "anees": [None if not np.isfinite(a) else float(a) for a in anees],
        "position_variance": [float(v) for v in variance],
    }


def plot(results, dt, bounds, path, scenario_name, runs):
    """Four panels: known association, ML association, particle counts
    (known; ANEES, then position variance against the EKF's)."""
    panels = [("known association, 100 particles", "main", "known"), ("ML association, 100 particles", "main", "ml"), ("particle count (known association)", "particles", "known")]
    fig, axes = new_figure(9.0, 13.0, rows=len(panels) + 1)
    for ax, (title, group, association) in zip(axes, panels):
        for i, (label, row) in enumerate(results[group].items()):
            if row["association"] != association:
                continue
            anees = np.array([np.nan if a is None else a for a in row["anees"]])
            t = dt * np.arange(1, len(anees) + 1)
            draw_series(ax, t, anees, label=label, color=f"C{i % 10}")
        draw_bounds(ax, t, bounds)
        log_scale(ax, "pose ANEES")
        ax.set(title=f"{title}: {scenario_name}, {runs} runs", xlabel="time [s]")
        legend_outside(ax, fontsize=8)
    ax = axes[-1]
    rows = results["particles"] | {"ekf known": results["main"]["ekf known"]}
    horizon = max(len(row["anees"]) for row in results["particles"].values())
    for i, (label, row) in enumerate(rows.items()):
        variance = np.asarray(row["position_variance"])[:horizon]
        draw_series(ax, dt * np.arange(1, len(variance) + 1), variance, label=label, color="k" if label.startswith("ekf") else f"C{i % 10}")
    log_scale(ax, "trace of position covariance [m$^2$]")
    ax.set(title="the filters' own position variance (mean over runs)", xlabel="time [s]")
    legend_outside(ax, fontsize=8)
    return save_png(fig, path)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=None, help="Monte-Carlo runs (default 50, quick 5)")
    p.add_argument("--steps", type=int, default=None, help="control steps per run (default: all of webmap; quick 1200)")
    p.add_argument("--particle-counts", type=int, nargs="+", default=None, help="particle counts of the sweep (default 10 100 1000; quick 10 100)")
    p.add_argument("--sweep-steps", type=int, default=None, help="control steps of the particle-count sweep (default 2000; quick as --steps)")
    p.add_argument("--persist", type=float, default=1.0, help="seconds above the upper bound that count as leaving it (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=10, help="runs vmapped together (default 10)")
    p.add_argument("--quick", action="store_true", help="small study (a few minutes on a laptop)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    runs = args.runs or (5 if args.quick else 50)
    steps = args.steps or (1200 if args.quick else None)
    counts = args.particle_counts or ([10, 100] if args.quick else [10, 100, 1000])
    sweep_steps = args.sweep_steps or (steps if args.quick else 2000)
    if runs < 2 or (steps is not None and steps < 1) or sweep_steps < 1 or min(counts) < 1 or args.persist <= 0:
        p.error("runs must be >= 2, steps, sweep steps, particle counts and --persist positive")
    jax.config.update("jax_enable_x64", True)
    scenario = get_scenario("webmap", steps=steps)
    sweep_scenario = get_scenario("webmap", steps=sweep_steps)
    persist_steps = max(1, round(args.persist / scenario.dt))
    os.makedirs(args.out, exist_ok=True)
    common = dict(seed=args.seed, chunk=args.chunk, progress=not args.no_progress, out=args.out)

    plan = [("main", f"{name} {association}", name, 100, association) for association in ("known", "ml") for name in ("fastslam1", "fastslam2")]
    plan.append(("main", "ekf known", "ekf", None, "known"))
    plan += [("particles", f"{name} N={n}", name, n, "known") for name in ("fastslam1", "fastslam2") for n in counts]
    results = {"main": {}, "particles": {}}
    for group, label, name, particles, association in plan:
        world = scenario if group == "main" else sweep_scenario
        nees, variance, wall = study(name, world, runs, particles=particles, association=association, **common)
        row = results[group][label] = summarise(nees, variance, world.dt, persist_steps) | {"filter": name, "particles": particles, "association": association, "wall_s": wall}
        depart = "never" if row["departure_s"] is None else f"{row['departure_s']:.2f} s"
        print(f"{label:<22} ANEES {row['anees_mean']:9.2f}  inside {row['frac_inside']:.2f}  leaves bounds at {depart:>9}  ({row['wall_s']:.0f} s)")

    bounds = chi2_bounds(runs, POSE_DOF)
    plot(results, scenario.dt, bounds, os.path.join(args.out, "fastslam_anees.png"), "webmap", runs)
    meta = {"scenario": "webmap", "runs": runs, "steps": len(scenario.controls), "sweep_steps": len(sweep_scenario.controls), "dt": scenario.dt, "persist_s": args.persist, "confidence": 0.95, "seed": args.seed}
    files.write_json(os.path.join(args.out, "fastslam_consistency.json"), meta | results, indent=None)
    return results


if __name__ == "__main__":
    main()
