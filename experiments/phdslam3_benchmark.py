"""RB-PHD-SLAM on the published PHD-SLAM 3.0 benchmark `phdslam3`
(Kaltiokallio et al., IEEE T-RO 40, 2024: 160 landmarks, 3999 steps of 1 s,
P_D 0.95, Poisson clutter of 5 per scan, 150 m and +-90 deg field of view).

R Monte-Carlo runs (new control noise, detections and clutter per run; one
key for every N) of "rbphd" with N = 1, 10, 100 trajectory particles, the
published P_D 0.95 and clutter rate 5, the cluster particle weight (the
library's default, as in `rbphd_comparison.py`; --weighting empty_map or
single_feature takes the others), the MAP particle's PHD as the map, and
one of the `PRESETS` (--settings), any option of which --set changes:
- "reference" (default): PHD-SLAM 3.0's settings (its `simulation_setup.m`,
  lines 191-205; `jaxslam.filters.rbphd` says where each is used): births
  only from the previous scan's measurements that no in-view component
  gated, weight 1e-6, the update's pairs gated at 41.4, prune 1e-6, merge
  within squared distance 50 in the cluster head's metric, stratified
  resampling when ESS < 0.2 N, the scan at t = 0 filtered from the exact
  initial pose (the scenario then has 4000 steps, its first the scan at
  t = 0 with no motion: other realisations of the noise than without it);
- "previous": this benchmark's earlier settings: a birth (weight 0.01) for
  every measurement of the previous scan, no gating, prune 1e-5, merge at
  squared distance 4 in the candidate's metric, systematic resampling
  below ESS 0.75 N, no scan at t = 0.
Both keep the correct clutter intensity, 5 / (150 m x pi rad) in range and
bearing; PHD-SLAM 3.0's own is 75 times lower (`--set
clutter_rate=0.0667` gives it). Both cap the mixture at 200 components (it
holds the whole map of 160 plus the light birth and clutter components; at
most 14 landmarks and 38 measurements are in view at once): the table's
"capped" column is the fraction of run-steps at which the cap dropped a
component (of any weight), and a heavy component dropped by it is counted
as overflow. With the reference settings on runs 0-2 the particles held at
most 185 components at N = 10 (194 with PHD-SLAM 3.0's clutter intensity)
and the cap never bound; at N = 1, whose maps diverge with the trajectory,
it bound at 0.17 % of the run-steps. The runs
of a chunk are filtered one after the other (`jax.custom_batching.
sequential_vmap`): a vmapped batch would run every mixture reduction's while
loop as long as its longest member. RB-PHD-SLAM samples the
trajectory from the motion model (as FastSLAM 1.0) by default; PHD-SLAM 3.0
draws it from an importance density built from the measurements, which
`--set proposal=measurement` selects (`jaxslam.filters.rbphd_proposal`).

Metrics as published: position RMSE [m] and heading RMSE [deg] over all runs
and steps, GOSPA of the final map (c = 20 m, p = 2, alpha = 2, against the
true landmarks observed in the run); milliseconds per step of one run (jitted,
timed on a call after the first so compilation is excluded, on the first
--timing-steps steps) and the Monte-Carlo throughput (the seconds spent
filtering the stored runs, summed over the calls that filled the store, per
run and step). Odometry alone (the noisy controls
integrated) is given as a reference.

Writes into --out: phdslam3_benchmark.json (every number, with the
position RMSE of each run), trajectory_N<N>.png (trajectory and map of run
0 for the largest N), rmse.png (position RMSE over time for every N and
odometry). Finished chunks of runs are kept under --out/runs/<settings
label>_N<N>: an interrupted benchmark run again with the same options
resumes.

    python experiments/phdslam3_benchmark.py --quick --out results/phdslam3
    python experiments/phdslam3_benchmark.py --out results/phdslam3
    python experiments/phdslam3_benchmark.py --runs-for 100=20 --out results/phdslam3
    python experiments/phdslam3_benchmark.py --particles 10 --runs 3 --settings previous --out results/phdslam3_previous
    python experiments/phdslam3_benchmark.py --particles 10 --runs 3 --set initial_scan=false --out results/phdslam3
"""

from __future__ import annotations

import argparse
import math
import os
import time

import jax
import numpy as np
from step_timing import ms_per_step
from study_output import draw_series, filtering_time, legend_outside, log_scale, new_figure, save_png, write_study

from jaxslam import mc, plotting
from jaxslam.analysis import rmse_over_time, rmse_overall
from jaxslam.filters import rbphd
from jaxslam.filters.registry import make_filter
from jaxslam.sim.builders import integrate
from jaxslam.sim.cluttered import phdslam3
from jaxslam.sim.simulate import observation_slots, simulate

PUBLISHED = {
    1: {"pos_rmse_m": 3.45, "heading_rmse_deg": 0.42, "gospa_final": 46.84},
    10: {"pos_rmse_m": 2.66, "heading_rmse_deg": 0.34, "gospa_final": 38.27},
    100: {"pos_rmse_m": 2.18, "heading_rmse_deg": 0.29, "gospa_final": 32.12},
}
"""PHD-SLAM 3.0 on this set, 100 runs (Kaltiokallio et al. 2024; jaxslam/data/phdslam3_README.md)."""

PRESETS = {
    "reference": {
        "mixture_capacity": 200, "births": "unassociated", "gate": rbphd.GATE, "birth_weight": 1e-6, "prune_threshold": 1e-6,
        "merge_threshold": 50.0, "merge_metric": "head", "resampler": "stratified", "ess_threshold": 0.2, "initial_scan": True,
    },
    "previous": {
        "mixture_capacity": 200, "births": "all", "gate": math.inf, "birth_weight": 0.01, "prune_threshold": 1e-5,
        "merge_threshold": 4.0, "merge_metric": "candidate", "resampler": "systematic", "ess_threshold": 0.75, "initial_scan": False,
    },
}  # fmt: skip
"""The RB-PHD-SLAM options of each --settings (module docstring)."""


def parse_set(text: str) -> dict:
    """"gate=inf,births=all" -> {"gate": inf, "births": "all"}: rbphd options typed as `rbphd.OPTIONS` declares them."""
    options = {o.name: o for o in rbphd.OPTIONS}
    out = {}
    for item in filter(None, text.split(",")):
        name, _, value = item.partition("=")
        option = options.get(name.strip())
        if option is None or not value:
            raise SystemExit(f"--set takes name=value pairs of rbphd options ({', '.join(options)}), got {item!r}")
        if option.type is bool:
            if value.lower() not in ("true", "false", "1", "0"):
                raise SystemExit(f"--set {name}: true or false, got {value!r}")
            out[option.name] = value.lower() in ("true", "1")
        else:
            try:
                out[option.name] = option.type(value)
            except ValueError:
                raise SystemExit(f"--set {name}: not a {option.type.__name__}: {value!r}") from None
    return out


def settings_label(preset: str, changes: dict) -> str:
    """The name of a settings choice, e.g. "reference" or "reference_gate=inf"."""
    return "_".join([preset, *(f"{k}={v}" for k, v in sorted(changes.items()))])


def build(scenario, particles: int, weighting: str, settings: dict):
    """The rbphd filter and its params with N = `particles`, the particle weight `weighting` and the rbphd options `settings`."""
    options = {"clutter_rate": scenario.clutter_rate, **settings}
    return make_filter(
        "rbphd",
        scenario.motion,
        scenario.sensor,
        len(scenario.landmarks),
        scenario.dt,
        scenario.control_cov,
        scenario.meas_cov,
        particles=particles,
        detection_prob=scenario.detection_prob,
        slots=observation_slots(scenario),
        weighting=weighting,
        **options,
    )


def parse_runs_for(text: str) -> dict[int, int]:
    """"100=20,10=50" -> {100: 20, 10: 50} (runs for particular particle counts)."""
    out = {}
    for item in filter(None, text.split(",")):
        n, _, r = item.partition("=")
        if not (n.strip().isdigit() and r.strip().isdigit() and int(r) > 0):
            raise SystemExit(f"--runs-for takes N=R pairs with positive integers, got {item!r}")
        out[int(n)] = int(r)
    return out


def time_per_step(scenario, particles: int, weighting: str, settings: dict, steps: int, seed: int) -> float:
    """Milliseconds per step of one run on the first `steps` steps (compiled ahead of the timed call)."""
    short = scenario.truncated(steps)
    return ms_per_step(*build(short, particles, weighting, settings), simulate(short, 1, jax.random.PRNGKey(seed + 1)), short.initial_cov)


def odometry_runs(scenario, runs: int, key) -> np.ndarray:
    """(R, T, 3) poses of the noisy controls integrated (no measurements)."""
    data = simulate(scenario, runs, key)
    return np.stack([integrate(scenario.motion, data.initial_pose[i], data.controls[i], scenario.dt) for i in range(runs)])


def plot_rmse(path, t, curves: dict, title: str):
    """Position RMSE over time [m], one curve per label (binned: 3999 steps)."""
    fig, (ax,) = new_figure(8.5, 4.0)
    for i, (label, y) in enumerate(curves.items()):
        draw_series(ax, t, y, label=label, color=f"C{i % 10}")
    log_scale(ax, "position RMSE [m]")
    ax.set_xlabel("time [s]")
    ax.set_title(title)
    legend_outside(ax)
    return save_png(fig, path)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--particles", default="1,10,100", help="comma-separated particle counts N")
    p.add_argument("--runs", type=int, default=None, help="Monte-Carlo runs per N (default 100, quick 3)")
    p.add_argument("--runs-for", default="", help="runs for particular N, e.g. 100=20 (quick: 100=2)")
    p.add_argument("--weighting", default="cluster", choices=list(rbphd.WEIGHTINGS), help="RB-PHD-SLAM particle weight (default cluster)")
    p.add_argument("--settings", default="reference", choices=list(PRESETS), help="RB-PHD-SLAM options: PHD-SLAM 3.0's (default) or this benchmark's previous ones")
    p.add_argument("--set", default="", help="rbphd options changed from --settings, e.g. births=all,gate=inf")
    p.add_argument("--steps", type=int, default=None, help="steps per run (default: all 3999; quick 300)")
    p.add_argument("--timing-steps", type=int, default=None, help="steps of the timed run (default 200, quick 50)")
    p.add_argument("--chunk-particles", type=int, default=200, help="runs per stored chunk: this many particle-runs (at least one run)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="small benchmark (minutes)")
    p.add_argument("--out", default="results/phdslam3")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)

    counts = [int(n) for n in args.particles.split(",") if n]
    if not counts or min(counts) < 1:
        raise SystemExit(f"--particles needs positive integers, got {args.particles!r}")
    runs_default = args.runs or (3 if args.quick else 100)
    runs_for = {**({100: 2} if args.quick else {}), **parse_runs_for(args.runs_for)}
    steps = args.steps or (300 if args.quick else None)
    timing_steps = args.timing_steps or (50 if args.quick else 200)
    changes = parse_set(args.set)
    settings = {**PRESETS[args.settings], **changes}
    label = settings_label(args.settings, changes)
    scenario = phdslam3(steps=steps, initial_scan=settings["initial_scan"])
    os.makedirs(args.out, exist_ok=True)
    key = jax.random.PRNGKey(args.seed)

    table, results = {}, {}
    for n in counts:
        runs = runs_for.get(n, runs_default)
        filt, params = build(scenario, n, args.weighting, settings)
        fingerprint = {"scenario": scenario.name, "steps": scenario.steps, "seed": args.seed, "particles": n, "weighting": args.weighting, "settings": settings}
        store = os.path.join(args.out, "runs", f"{args.weighting}_{label}_N{n}")
        t0 = time.perf_counter()
        result = mc.run_monte_carlo(
            filt,
            params,
            mc.scenario_source(scenario, key),
            runs,
            initial_cov=scenario.initial_cov,
            chunk=max(1, args.chunk_particles // n),
            out_dir=store,
            fingerprint=fingerprint,
            progress=not args.no_progress,
            num_landmarks=settings["mixture_capacity"],
            sequential=True,
        )
        wall = filtering_time(store, fingerprint, time.perf_counter() - t0)
        s = mc.summarize(result, filter_name="rbphd", scenario=scenario.name, wall_s=wall)
        ms = time_per_step(scenario, n, args.weighting, settings, min(timing_steps, scenario.steps), args.seed)
        per_run = [float(rmse_overall(result.pose_mean[i : i + 1], result.truth_pose[i : i + 1])["pos_rmse_m"]) for i in range(runs)]
        table[n] = {
            "particles": n,
            "runs": runs,
            **{k: s[k] for k in ("pos_rmse_m", "heading_rmse_deg", "gospa_final", "gospa_parts_final", "landmark_count_final", "overflow_observations")},
            "pos_rmse_per_run_m": per_run,
            "mixture_capped_fraction": s["mixture_capped_fraction"],
            "mixture_components_max": s["mixture_components_max"],
            "ms_per_step": ms,
            "mc_ms_per_run_step": 1e3 * wall / (runs * scenario.steps),
            "wall_s": wall,
            "published": PUBLISHED.get(n),
        }
        results[n] = result
        print(f"  N = {n}: {runs} runs in {wall:.1f} s", flush=True)

    odometry = odometry_runs(scenario, max(r["runs"] for r in table.values()), key)
    truth = results[counts[0]].truth_pose
    odo = rmse_overall(odometry, np.broadcast_to(truth[:1], odometry.shape))
    reference = {"pos_rmse_m": float(odo["pos_rmse_m"]), "heading_rmse_deg": float(odo["heading_rmse_deg"]), "runs": int(odometry.shape[0])}

    print(f"{scenario.name}: {scenario.steps} steps, P_D {scenario.detection_prob}, clutter {scenario.clutter_rate}/scan; GOSPA c = 20 m, p = 2, alpha = 2 (final map)")
    print(f"  settings {label}: {settings}")
    print(f"  {'N':>4}{'runs':>6}{'pos RMSE [m]':>14}{'head [deg]':>12}{'GOSPA [m]':>11}{'count':>7}{'true':>6}{'overflow':>9}{'capped':>8}{'ms/step':>9}{'MC ms':>8}   PHD-SLAM 3.0: pos, head, GOSPA")
    for n, r in table.items():
        pub = r["published"]
        published = f"{pub['pos_rmse_m']:.2f} m, {pub['heading_rmse_deg']:.2f} deg, {pub['gospa_final']:.2f} m" if pub else "-"
        c = r["landmark_count_final"]
        print(
            f"  {n:>4}{r['runs']:>6}{r['pos_rmse_m']:>14.2f}{r['heading_rmse_deg']:>12.3f}{r['gospa_final']:>11.2f}{c['estimated']:>7.1f}{c['true']:>6.1f}"
            f"{r['overflow_observations']:>9d}{100 * r['mixture_capped_fraction']:>7.2f}%{r['ms_per_step']:>9.1f}{r['mc_ms_per_run_step']:>8.1f}   {published}"
        )
        print(f"        per run: {', '.join(f'{e:.2f}' for e in r['pos_rmse_per_run_m'])} m; at most {r['mixture_components_max']} components")
    print(f"  odometry only ({reference['runs']} runs): {reference['pos_rmse_m']:.2f} m, {reference['heading_rmse_deg']:.3f} deg")

    largest = max(counts)
    res = results[largest]
    t = scenario.dt * (np.arange(scenario.steps) + (0 if settings["initial_scan"] else 1))
    curves = {f"RB-PHD-SLAM N = {n} ({table[n]['runs']} runs)": np.asarray(rmse_over_time(results[n].pose_mean, results[n].truth_pose)["pos_rmse"]) for n in counts}
    curves[f"odometry only ({reference['runs']} runs)"] = np.asarray(rmse_over_time(odometry, np.broadcast_to(truth[:1], odometry.shape))["pos_rmse"])
    figures = [
        plotting.plot_trajectory_map(
            os.path.join(args.out, f"trajectory_N{largest}.png"),
            res.truth_pose[0],
            res.pose_mean[0],
            res.landmarks[0],
            res.map_means[0],
            res.map_covs[0],
            res.map_active[0],
            title=f"RB-PHD-SLAM N = {largest} on {scenario.name}: run 0 of {table[largest]['runs']}",
            figsize=(8.0, 8.0),
        ),
        plot_rmse(os.path.join(args.out, "rmse.png"), t, curves, f"RB-PHD-SLAM ({args.weighting} weight) on {scenario.name}"),
    ]
    out = {
        "scenario": scenario.name,
        "steps": scenario.steps,
        "detection_prob": scenario.detection_prob,
        "clutter_rate": scenario.clutter_rate,
        "noise": scenario.noise(),
        "settings": {**settings, "weighting": args.weighting, "label": label},
        "gospa_settings": mc.GOSPA_DEFAULTS,
        "timing_steps": min(timing_steps, scenario.steps),
        "table": {str(n): r for n, r in table.items()},
        "odometry_only": reference,
    }
    return write_study(args.out, "phdslam3_benchmark.json", out, figures)


if __name__ == "__main__":
    main()
