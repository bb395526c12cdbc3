"""RB-PHD-SLAM against vector-based SLAM in clutter: the comparison of the
RFS-SLAM tutorial (Adams, Vo, Mahler and Mullane, "SLAM gets a PHD", Secs.
VIII-IX) on the simulated car park `clutter_carpark`.

Four filters see the same simulated runs (one key): RB-PHD-SLAM, FastSLAM
1.0 with per-particle maximum-likelihood association, MH-FastSLAM and
JCBB-EKF-SLAM. Settings (M the scenario's 53 landmarks):
- rbphd: 50 particles, mixture capacity 2 M = 106 components (the PHD keeps
  every mapped landmark, also those out of view where P_D = 0, so the
  capacity must exceed the whole map, not only the 27 landmarks visible at
  once; the spare slots hold the light birth and clutter components, which
  are pruned within a few scans; a heavy component dropped by the cap is
  counted as overflow and printed), birth weight 0.01 per measurement of the
  previous scan, P_D and the clutter rate of the scenario (the filter needs
  a clutter intensity > 0: at a clutter-free scenario it assumes 0.5 points
  per scan), prune 1e-5, merge at squared Mahalanobis distance 4, the
  cluster particle weight (the library's default: the scan's likelihood
  with the predicted map taken as Poisson, every measurement's likelihood
  under every component in it; --rbphd-weighting empty_map takes the
  tutorial's Eq. 29, which here hardly changes while the predicted
  measurements stay within ~3 sigma, since each detected landmark's term
  P_D g / (c + P_D g) is then close to 1, so the particles are told apart
  by little more than a gate; over 3 runs of the whole loop the position
  RMSE is 0.51 m with cluster, 3.62 m empty map, 4.33 m single feature and
  3.05 m for odometry alone), systematic resampling below ESS 0.75 N; the MAP
  particle's PHD is the map, round(mass) landmarks at its heaviest components;
- fastslam1: 50 particles, association "ml" (new landmark beyond squared
  Mahalanobis distance 25; a landmark with 3 misses and fewer than 3
  sightings is deleted), 3 M = 159 landmark slots per particle;
- mhfastslam: 50 particles, at most 2000 hypotheses per scan (the
  tutorial's limit), 99 % gate, P_D and clutter rate of the scenario, 3 M slots;
- ekf: JCBB (99 % joint compatibility, pairing gate 9.21, new landmark beyond
  25) with tentative landmarks confirmed after 2 matches, 3 M slots.

Per filter: position and heading RMSE over all runs and steps, the final-map
GOSPA (c = 20 m, p = 2, alpha = 2, against the true landmarks observed in the
run) and its parts, the estimated against the true landmark count; the
landmark count at every step (the count of the map the filter would report:
the MAP particle's active landmarks, the EKF's active slots, RB-PHD's
round(mass)). The map over time comes from the same pass that gives the
final map: every filter's own `init` and `step` are scanned over the run and
the map is kept every `--every` steps (10 scans by default) and at the last
step (the per-step outputs equal those of the filter's `run`); GOSPA at a
checkpoint is taken against the landmarks observed until then. Odometry
alone (the noisy controls integrated) is given as a reference. Computation
time per step against the clutter rate (0, 5, 10, 20 per scan): a short
scenario, each filter jitted on one run, compiled ahead of the timed calls
(a scan every 4 steps: RB-PHD-SLAM skips the map at the other steps, the
vector-based filters run their fixed-shape update at every step).
`--runs-for` gives a filter fewer runs (the first ones of the study):
MH-FastSLAM with 2000 hypotheses costs seconds per step on a CPU.

Writes into --out: rbphd_comparison.json (every number), final_maps.png
(truth, trajectory and map of run 0, one panel per filter), gospa.png (GOSPA
over time), landmark_count.png (estimated and true count over time),
timing.png (milliseconds per step against the clutter rate). Finished chunks
of runs are kept under --out/runs: an interrupted study run again with the
same options resumes.

    python experiments/rbphd_comparison.py --quick --out results/rbphd_comparison
    python experiments/rbphd_comparison.py --out results/rbphd_comparison
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from step_timing import ms_per_step
from study_output import filtering_time, legend_outside, log_scale, new_figure, save_png, write_study

from jaxslam import mc
from jaxslam.analysis import gospa_batch, rmse_overall
from jaxslam.filters import rbphd
from jaxslam.filters.ekf_association import AssociationConfig
from jaxslam.filters.base import Built, Filter
from jaxslam.filters.registry import make_filter
from jaxslam.sim.builders import integrate
from jaxslam.sim.cluttered import clutter_carpark
from jaxslam.sim.simulate import observation_slots, simulate
from jaxslam.types import AssociationDecisions, NormalisedInnovation, LandmarkCount, MapEstimate, StepOutput

FILTERS = ("rbphd", "fastslam1", "mhfastslam", "ekf")
LABELS = {"rbphd": "RB-PHD-SLAM", "fastslam1": "FastSLAM 1.0 (ML)", "mhfastslam": "MH-FastSLAM", "ekf": "JCBB-EKF-SLAM"}
GOSPA = mc.GOSPA_DEFAULTS
MIN_FILTER_CLUTTER = 0.5
"""Clutter rate [points per scan] RB-PHD-SLAM assumes at a clutter-free scenario."""


def filter_settings(name: str, scenario, particles: int, hypotheses: int, weighting: str = "empty_map") -> tuple[int, dict]:
    """(map capacity, make_filter options) of filter `name` on `scenario` (`weighting`: RB-PHD-SLAM's particle weight)."""
    m = len(scenario.landmarks)
    if name == "rbphd":
        options = dict(
            particles=particles,
            mixture_capacity=2 * m,
            detection_prob=scenario.detection_prob,
            clutter_rate=max(scenario.clutter_rate, MIN_FILTER_CLUTTER),
            birth_weight=0.01,
            prune_threshold=1e-5,
            merge_threshold=4.0,
            weighting=weighting,
        )
        return m, options
    if name == "fastslam1":
        return 3 * m, dict(particles=particles, association="ml")
    if name == "mhfastslam":
        return 3 * m, dict(particles=particles, max_hypotheses=hypotheses, detection_prob=scenario.detection_prob, clutter_rate=scenario.clutter_rate)
    if name == "ekf":
        return 3 * m, dict(association=AssociationConfig(method="jcbb", confirm_after=2))
    raise ValueError(f"unknown filter {name!r}; known: {', '.join(FILTERS)}")


def build(name: str, scenario, particles: int, hypotheses: int, weighting: str = "empty_map") -> tuple[Built, dict]:
    """The filter and its params, and a JSON-able description of its settings."""
    capacity, options = filter_settings(name, scenario, particles, hypotheses, weighting)
    built = make_filter(name, scenario.motion, scenario.sensor, capacity, scenario.dt, scenario.control_cov, scenario.meas_cov, slots=observation_slots(scenario), **options)
    slots = built.filter.config.capacity if name == "rbphd" else capacity
    return built, {"map_slots": slots, **{k: (str(v) if isinstance(v, AssociationConfig) else v) for k, v in options.items()}}


class CheckpointedOutput(NamedTuple):
    """The inner filter's core and extras (None where it has none) and the size of its map at the step."""

    core: StepOutput
    innovation: NormalisedInnovation | None
    association: AssociationDecisions | None
    count: LandmarkCount


class CheckpointedState(NamedTuple):
    """The filter's state, its maps at the S checkpoints (means (S, C, 2), active (S, C)) and the step count."""

    state: object
    means: jax.Array
    active: jax.Array
    steps: jax.Array

    @property
    def overflow(self):
        return self.state.overflow


def checkpoint_steps(steps: int, every: int) -> np.ndarray:
    """(S,) step indices every-1, 2 every-1, ... and steps-1 after which the map is kept."""
    if every < 1:
        raise ValueError(f"every must be a positive number of steps, got {every}")
    return np.unique(np.append(np.arange(every - 1, steps, every), steps - 1))


@dataclasses.dataclass(frozen=True)
class Checkpointed:
    """A filter that keeps its map after the steps `at` (the last is steps - 1): a `Filter` itself.

    slot_of_step: (T,) the checkpoint each step writes (S for none). Its
    final map stacks the S maps, (S C, 2) means, (S C, 2, 2) covs (zero but
    for the final map, the last C rows), (S C,) active: `split_checkpoints`
    takes them apart. Its outputs are those of the inner filter (key
    splitting of the generic run), with the map's size at every step.
    """

    inner: Filter
    slot_of_step: tuple[int, ...]

    name = property(lambda self: self.inner.name)
    config = property(lambda self: self.inner.config)
    uses_key = property(lambda self: self.inner.uses_key)
    needs_truth = property(lambda self: self.inner.needs_truth)
    labelled_map = property(lambda self: self.inner.labelled_map)
    remat = property(lambda self: self.inner.remat)

    def check(self, params, prior, controls, observations):
        self.inner.check(params, prior, controls, observations)

    def init(self, params, prior, key):
        state = self.inner.init(params, prior, key)
        est = self.inner.final_map(state)
        s = self.slot_of_step[-1] + 1  # the last step writes the last checkpoint, S - 1
        return CheckpointedState(state, jnp.zeros((s,) + est.means.shape, est.means.dtype), jnp.zeros((s,) + est.active.shape, bool), jnp.zeros((), jnp.int32))

    def step(self, params, state: CheckpointedState, control, observations, key, truth=None):
        inner, out = self.inner.step(params, state.state, control, observations, key, truth)
        est = self.inner.final_map(inner)
        slot = jnp.asarray(self.slot_of_step)[state.steps]
        kept = CheckpointedState(inner, state.means.at[slot].set(est.means, mode="drop"), state.active.at[slot].set(est.active, mode="drop"), state.steps + 1)
        extras = {type(x): x for x in out[1:] if x is not None}
        count = LandmarkCount(jnp.sum(est.active).astype(jnp.int32))
        return kept, CheckpointedOutput(out.core, extras.get(NormalisedInnovation), extras.get(AssociationDecisions), count)

    def final_map(self, state: CheckpointedState) -> MapEstimate:
        covs = self.inner.final_map(state.state).covs
        s, c = state.active.shape
        stacked_covs = jnp.concatenate([jnp.zeros(((s - 1) * c, 2, 2), covs.dtype), covs])
        return MapEstimate(state.means.reshape(s * c, 2), stacked_covs, state.active.reshape(s * c))


def checkpointed(filt: Filter, at: np.ndarray, steps: int) -> Checkpointed:
    """`filt` keeping its map after the steps `at` (S,)."""
    slot_of_step = np.full(steps, at.size, np.int32)
    slot_of_step[at] = np.arange(at.size)
    return Checkpointed(filt, tuple(int(s) for s in slot_of_step))


def split_checkpoints(result: mc.StudyResult, checkpoints: int) -> tuple[mc.StudyResult, np.ndarray, np.ndarray]:
    """(result with the final map only, means (R, S, C, 2), active (R, S, C)) of a checkpointed study."""
    r = result.map_means.shape[0]
    means = result.map_means.reshape(r, checkpoints, -1, 2)
    active = result.map_active.reshape(r, checkpoints, -1)
    c = means.shape[2]
    final = result._replace(map_means=means[:, -1], map_covs=result.map_covs[:, -c:], map_active=active[:, -1])
    return final, means, active


def reference_runs(scenario, runs: int, key, at: np.ndarray, chunk: int) -> tuple[np.ndarray, np.ndarray]:
    """From the simulated runs: seen (R, S, M) whether each true landmark was observed by
    checkpoint step at[s], and the odometry-only poses (R, T, 3) (noisy controls integrated)."""
    seen, odometry = [], []
    m = len(scenario.landmarks)
    for start in range(0, runs, chunk):
        data = simulate(scenario, min(chunk, runs - start), key, first_run=start)
        hit = np.zeros(data.label.shape[:2] + (m + 1,), bool)
        label = np.where(data.valid & (data.label >= 0), data.label, m)
        np.put_along_axis(hit, label, True, axis=2)
        seen.append(np.maximum.accumulate(hit[:, :, :m], axis=1)[:, at])
        odometry.extend(integrate(scenario.motion, data.initial_pose[i], data.controls[i], scenario.dt) for i in range(data.runs))
    return np.concatenate(seen), np.stack(odometry)


def gospa_over_time(landmarks, seen, means, active) -> np.ndarray:
    """(S,) mean over runs of the GOSPA of the maps at the checkpoints [m]."""
    truth = np.broadcast_to(landmarks[:, None], seen.shape + (2,))
    return gospa_batch(truth, seen, means, active, **GOSPA).distance.mean(axis=0)


def time_per_step(name, rate, *, steps, runs, seed, pd, particles, hypotheses, weighting) -> float:
    """Milliseconds per step of one run of `name` on the car park with `rate` clutter points per
    scan (mean over `runs` runs, compiled ahead of the timed calls)."""
    scenario = clutter_carpark(steps=steps, clutter_rate=rate, detection_prob=pd)
    (filt, params), _ = build(name, scenario, particles, hypotheses, weighting)
    return ms_per_step(filt, params, simulate(scenario, runs, jax.random.PRNGKey(seed + 1)), scenario.initial_cov, runs)


def parse_runs_for(text: str, names) -> dict[str, int]:
    """"mhfastslam=5,ekf=20" -> {"mhfastslam": 5, "ekf": 20}."""
    out = {}
    for item in filter(None, text.split(",")):
        name, _, r = item.partition("=")
        if name not in names or not (r.isdigit() and int(r) > 0):
            raise SystemExit(f"--runs-for takes NAME=RUNS with NAME among {', '.join(names)} and RUNS a positive integer, got {item!r}")
        out[name] = int(r)
    return out


def plot_final_maps(path, scenario, truths, results):
    """Truth and each filter's trajectory and map of run 0, one panel per filter."""
    fig, axes = new_figure(4.2 * len(results), 4.4, cols=len(results))
    truth = truths[0]
    for ax, (name, res) in zip(axes, results.items()):
        est = res.pose_mean[0]
        lm = res.map_means[0][res.map_active[0]]
        ax.plot(scenario.landmarks[:, 0], scenario.landmarks[:, 1], "ko", mfc="none", ms=6, label="true landmarks")
        ax.plot(truth[:, 0], truth[:, 1], "g-", lw=1.2, label="true trajectory")
        ax.plot(est[:, 0], est[:, 1], "C0--", lw=1.0, label="estimated trajectory")
        ax.plot(lm[:, 0], lm[:, 1], "C3x", ms=5, label=f"estimated map ({len(lm)})")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(LABELS[name])
        ax.set_xlabel("x [m]")
    axes[0].set_ylabel("y [m]")
    legend_outside(axes[-1], fontsize="x-small")
    fig.suptitle(f"{scenario.name}: run 0 of each filter")
    return save_png(fig, path)


def plot_curves(path, x, curves: dict, xlabel, ylabel, title, reference=None, log=False, marker=None):
    """One curve per filter over x; reference (x, y, label) drawn dashed black."""
    fig, (ax,) = new_figure(8.5, 4.0)
    for i, (name, y) in enumerate(curves.items()):
        ax.plot(x, y, f"C{i}-", marker=marker, ms=4, lw=1.0, label=LABELS[name])
    if reference is not None:
        ax.plot(*reference[:2], "k--", lw=1.0, label=reference[2])
    if log:
        log_scale(ax, ylabel)
    else:
        ax.set_ylabel(ylabel)
    ax.set_xlabel(xlabel)
    ax.set_title(title)
    legend_outside(ax)
    return save_png(fig, path)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=None, help="Monte-Carlo runs (default 50, quick 3)")
    p.add_argument("--runs-for", default=None, help="runs of particular filters, the first runs of the study, e.g. mhfastslam=5 (quick default mhfastslam=1)")
    p.add_argument("--steps", type=int, default=None, help="steps per run (default: the whole loop, 1320; quick 200)")
    p.add_argument("--loops", type=int, default=1, help="loops of the car park")
    p.add_argument("--clutter", type=float, default=5.0, help="clutter points per scan of the study")
    p.add_argument("--pd", type=float, default=0.8, help="detection probability")
    p.add_argument("--particles", type=int, default=50, help="particles of rbphd, fastslam1 and mhfastslam")
    p.add_argument("--hypotheses", type=int, default=2000, help="MH-FastSLAM hypotheses kept per scan")
    p.add_argument("--rbphd-weighting", default="cluster", choices=list(rbphd.WEIGHTINGS), help="RB-PHD-SLAM particle weight (default cluster; on this scene the empty-map weight hardly tells poses apart, see the module docstring)")
    p.add_argument("--every", type=int, default=40, help="steps between the map checkpoints (GOSPA over time)")
    p.add_argument("--filters", default=",".join(FILTERS), help="comma-separated filters")
    p.add_argument("--timing-rates", default="0,5,10,20", help="clutter rates of the timing (empty: no timing)")
    p.add_argument("--timing-steps", type=int, default=None, help="steps of a timed run (default 100, quick 40)")
    p.add_argument("--timing-runs", type=int, default=None, help="timed runs per filter and rate (default 2, quick 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=10, help="runs filtered together (finished chunks are kept under OUT/runs and reused)")
    p.add_argument("--quick", action="store_true", help="small study (minutes)")
    p.add_argument("--out", default="results/rbphd_comparison")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)

    names = [n for n in args.filters.split(",") if n]
    unknown = set(names) - set(FILTERS)
    if unknown:
        raise SystemExit(f"unknown filters {sorted(unknown)}; known: {', '.join(FILTERS)}")
    runs = args.runs or (3 if args.quick else 50)
    runs_for = parse_runs_for(args.runs_for if args.runs_for is not None else ("mhfastslam=1" if args.quick and "mhfastslam" in names else ""), names)
    steps = args.steps or (200 if args.quick else None)
    scenario = clutter_carpark(steps=steps, clutter_rate=args.clutter, detection_prob=args.pd, loops=args.loops)
    os.makedirs(args.out, exist_ok=True)
    key = jax.random.PRNGKey(args.seed)
    t_axis = scenario.dt * np.arange(1, scenario.steps + 1)

    at = checkpoint_steps(scenario.steps, args.every)
    most = max(runs_for.get(name, runs) for name in names)
    seen, odometry = reference_runs(scenario, most, key, at, args.chunk)
    table, results, counts, gospa_t, settings = {}, {}, {}, {}, {}
    for name in names:
        (base, params), settings[name] = build(name, scenario, args.particles, args.hypotheses, args.rbphd_weighting)
        filt = checkpointed(base, at, scenario.steps)
        fingerprint = {"scenario": scenario.name, "steps": scenario.steps, "loops": args.loops, "clutter": scenario.clutter_rate, "pd": scenario.detection_prob, "seed": args.seed, "filter": name, "settings": settings[name], "checkpoints": at.tolist()}
        n_runs = runs_for.get(name, runs)
        store = os.path.join(args.out, "runs", name if name != "rbphd" or args.rbphd_weighting == "empty_map" else f"rbphd_{args.rbphd_weighting}")
        t0 = time.perf_counter()
        result = mc.run_monte_carlo(
            filt,
            params,
            mc.scenario_source(scenario, key),
            n_runs,
            initial_cov=scenario.initial_cov,
            chunk=args.chunk,
            out_dir=store,
            fingerprint=fingerprint,
            progress=not args.no_progress,
            num_landmarks=settings[name]["map_slots"],
            sequential=True,
        )
        wall = filtering_time(store, {**fingerprint, "chunk": min(args.chunk, n_runs)}, time.perf_counter() - t0)
        result, means, active = split_checkpoints(result, at.size)
        s = mc.summarize(result, filter_name=name, scenario=scenario.name, wall_s=wall)
        row = {k: s[k] for k in ("pos_rmse_m", "heading_rmse_deg", "gospa_final", "gospa_parts_final", "landmark_count_final", "overflow_observations")}
        row["runs"], row["wall_s"] = n_runs, wall
        if "association_accuracy" in s:
            row["association_accuracy"] = s["association_accuracy"]
        table[name], results[name] = row, result
        counts[name] = result.landmark_count.mean(axis=0)
        gospa_t[name] = gospa_over_time(result.landmarks, seen[:n_runs], means, active)
        print(f"  {LABELS[name]}: {n_runs} runs, {wall:.1f} s filtering ({wall / (n_runs * scenario.steps) * 1e3:.2f} ms per run-step)", flush=True)

    first = max(results.values(), key=lambda res: res.pose_mean.shape[0])
    odo = rmse_overall(odometry, np.broadcast_to(scenario.truth_pose, odometry.shape))
    reference = {"pos_rmse_m": float(odo["pos_rmse_m"]), "heading_rmse_deg": float(odo["heading_rmse_deg"]), "runs": most}
    print(f"{scenario.name}: {scenario.steps} steps ({scenario.steps // scenario.obs_every} scans), P_D {scenario.detection_prob}, clutter {scenario.clutter_rate}/scan, {len(scenario.landmarks)} landmarks")
    print(f"  GOSPA c = {GOSPA['c']:g} m, p = {GOSPA['p']}, alpha = {GOSPA['alpha']} against the landmarks observed; parts in m^2")
    print(f"  {'filter':<19}{'runs':>5}{'pos RMSE [m]':>13}{'head [deg]':>11}{'GOSPA [m]':>10}{'loc':>8}{'missed':>8}{'false':>8}{'count':>7}{'true':>7}{'overflow':>9}{'filter [s]':>11}")
    for name, r in table.items():
        g, c = r["gospa_parts_final"], r["landmark_count_final"]
        print(
            f"  {LABELS[name]:<19}{r['runs']:>5d}{r['pos_rmse_m']:>13.3f}{r['heading_rmse_deg']:>11.3f}{r['gospa_final']:>10.2f}{g['localisation']:>8.1f}{g['missed']:>8.1f}{g['false']:>8.1f}"
            f"{c['estimated']:>7.1f}{c['true']:>7.1f}{r['overflow_observations']:>9d}{r['wall_s']:>11.1f}"
        )
    print(f"  {'odometry only':<19}{most:>5d}{reference['pos_rmse_m']:>13.3f}{reference['heading_rmse_deg']:>11.3f}")

    title = f"{scenario.name}, runs: " + ", ".join(f"{LABELS[name]} {runs_for.get(name, runs)}" for name in names)
    figures = [
        plot_final_maps(os.path.join(args.out, "final_maps.png"), scenario, first.truth_pose, results),
        plot_curves(os.path.join(args.out, "gospa.png"), scenario.dt * (at + 1), gospa_t, "time [s]", f"map GOSPA [m] (c = {GOSPA['c']:g} m, p = {GOSPA['p']})", title, marker="o"),
        plot_curves(
            os.path.join(args.out, "landmark_count.png"),
            t_axis,
            counts,
            "time [s]",
            "landmarks in the map (mean over runs)",
            title,
            reference=(t_axis, first.true_count_seen.mean(0), "true (observed so far)"),
        ),
    ]
    out = {
        "scenario": scenario.name,
        "runs": {name: runs_for.get(name, runs) for name in names},
        "steps": scenario.steps,
        "loops": args.loops,
        "detection_prob": scenario.detection_prob,
        "clutter_rate": scenario.clutter_rate,
        "noise": scenario.noise(),
        "gospa_settings": GOSPA,
        "settings": settings,
        "table": table,
        "odometry_only": reference,
        "map_over_time": "the filters' own init/step scanned over each run, the map kept at the checkpoints (one pass)",
        "checkpoint_time_s": (scenario.dt * (at + 1)).tolist(),
        "gospa_over_time": {k: v.tolist() for k, v in gospa_t.items()},
        "landmark_count_over_time": {k: v.tolist() for k, v in counts.items()},
        "true_count_over_time": first.true_count_seen.mean(0).tolist(),
    }

    rates = [float(r) for r in args.timing_rates.split(",") if r]
    if rates:
        t_steps = args.timing_steps or (40 if args.quick else 100)
        t_runs = args.timing_runs or (1 if args.quick else 2)
        timing = {name: [] for name in names}
        for rate in rates:
            for name in names:
                timing[name].append(time_per_step(name, rate, steps=t_steps, runs=t_runs, seed=args.seed, pd=args.pd, particles=args.particles, hypotheses=args.hypotheses, weighting=args.rbphd_weighting))
            print(f"  timing, clutter {rate:g}/scan: " + ", ".join(f"{LABELS[n]} {timing[n][-1]:.2f} ms" for n in names), flush=True)
        print(f"computation time per step [ms] ({t_steps} steps, {t_runs} runs, one run at a time, compilation excluded)")
        print(f"  {'filter':<19}" + "".join(f"{f'clutter {r:g}':>12}" for r in rates))
        for name in names:
            print(f"  {LABELS[name]:<19}" + "".join(f"{v:>12.2f}" for v in timing[name]))
        out["timing_ms_per_step"] = {"clutter_rates": rates, "steps": t_steps, "runs": t_runs, "ms": timing}
        figures.append(plot_curves(os.path.join(args.out, "timing.png"), rates, timing, "clutter rate [points per scan]", "computation time per step [ms]", f"{scenario.name}, {t_steps} steps, {t_runs} runs a point", log=True, marker="o"))

    return write_study(args.out, "rbphd_comparison.json", out, figures)


if __name__ == "__main__":
    main()
