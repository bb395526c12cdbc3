"""Numerical stability over long runs: 10^5 steps of `bench` in float64 and float32.

EKF-SLAM (`ekf`, and `ekf_joseph` with the Joseph-form update), FastSLAM 2.0
(`fastslam2`, known association) and RB-PHD-SLAM (`rbphd`) each filter one
long `bench` run (10^5 steps of 0.1 s: about 159 laps of the 20 m circle),
in float64 and in float32. At every step of every configuration (filter x
precision) the study records:
- whether a floating entry of the filter's state or output is NaN or Inf
  (the first such step and the leaves; the run stops after that segment);
- for each watched covariance: the smallest eigenvalue lambda_min, its ratio
  to the largest eigenvalue of the same matrix (lambda_min / lambda_max, the
  signed inverse condition number: rounding puts it at about -eps where the
  exact matrix is singular), and the asymmetry max|P - P^T| / max|P|:
  - ekf, ekf_joseph: `cov`, the joint covariance over the vehicle and the
    active landmarks ((3 + 2L, 3 + 2L) once every landmark is mapped;
    inactive slots are zero and left out);
  - fastslam2: `landmark_covs`, every particle's active landmark 2x2
    covariances, and `pose_cov`, the pose covariance output (3, 3);
  - rbphd: `component_covs`, the 2x2 covariances of every particle's
    non-empty mixture components, and `pose_cov`.
The filter runs in segments of --segment steps: a jitted `lax.scan` of the
filter's own step (keys split as in its `run`, so the outputs are those of
the generic `run`) carries the state from one segment to the next and puts out per
step the 2x2 statistics (closed form, inside the scan) and the dense
covariances, whose eigenvalues are taken on the host (np.linalg.eigvalsh in
float64 of the stored matrix). Step t is the state after controls[t] and scan t.

Data: one run simulated in float64 (seed --seed), cast to float32 for the
float32 configurations; each precision runs in its own process (jax_enable_x64
on or off). Settings: fastslam2 with --fastslam2-particles (default 100,
the library's default: about 1.1 ms per step on 2 cores, 110 s per 10^5
steps), rbphd with --rbphd-particles (default 20: about 2 ms per step, 200 s;
the library's 50 took about 9 ms per step, 15 min per precision), mixture
capacity 2L = 40, the scenario's P_D = 1, clutter rate
`jaxslam.filters.rbphd.MIN_CLUTTER_RATE` per scan (bench has none; the weights need a
clutter intensity), birth weight 0.01, the cluster weight. The whole study
(8 configurations) takes about 17 minutes on 2 cores.

Writes into --out: long_run_stability.json (per configuration: steps, the
NaN/Inf verdict, the smallest eigenvalue and ratio over all time with their
step and over the second half, the largest asymmetry, the same per watched
covariance with the stretches of steps with a negative smallest eigenvalue
and series over time (minimum over windows of steps), final pose error,
wall and compile seconds),
min_eigenvalue.png (smallest eigenvalue and ratio over time, one line per
configuration, symlog: negative values show below the axis) and the
simulated run (bench_T<steps>_seed<seed>.npz). Each finished configuration
is written as it completes; a rerun with the same settings skips it.

Measured (seed 0, 10^5 steps): no NaN or Inf anywhere, every covariance
exactly symmetric, no negative eigenvalue after step 0. The smallest
eigenvalue of all time is that of step 0 for ekf and fastslam2: bench starts
from an exactly known pose, so the first covariances are singular (rank-2
control noise), 1e-18 (ratio 8e-17) in float64 and -1.6e-15 (ratio -9e-14)
in float32, PSD to rounding. EKF-SLAM's smallest eigenvalue, along a
direction of the map's shape (hardly any vehicle or global-frame part),
shrinks as the map is observed again and again: 1.3e-5 after the first lap,
7.0e-7 at 10^5 steps in float64 (ratio 3.7e-6, about 30 float32 eps); in
float32 the plain update ends at 5.3e-7 (second-half minimum 5.2e-7) and the
Joseph form at 5.3e-7 (5.1e-7). The Joseph form is formed as P plus its
change (`jaxslam.linalg.joseph_update`); formed as (I - K H) P (I - K H)^T +
K R K^T it put 2.5 times the rounding error of the plain update along that
direction every step (1.3e-9 against 5.2e-10, biased negative), which the
update hardly damps, and went negative from step 88574 on (-1.43e-7, ratio
-6.9e-7, at step 93297). FastSLAM 2.0's landmark covariances shrink to
6.2e-7 (ratio above 0.3); RB-PHD-SLAM's components stay above 1e-4, and its
pose covariance output falls to about 1e-11 (ratio 1e-7) where resampling
has left every particle with one parent (one step of 2-D control noise in
the 3-D pose).

    python experiments/long_run_stability.py --quick --out results/long_run
    python experiments/long_run_stability.py --out results/long_run
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from study_output import legend_outside, log_scale, new_figure, save_png, write_json, write_study

from jaxslam.files import write_npz
from jaxslam.filters.rbphd import MIN_CLUTTER_RATE
from jaxslam.filters.base import Filter
from jaxslam.filters.registry import make_filter
from jaxslam.linalg import wrap_angle
from jaxslam.sim import get_scenario, observation_slots, simulate
from jaxslam.types import Gaussian, Observations

FILTERS = ("ekf", "ekf_joseph", "fastslam2", "rbphd")
DTYPES = ("f64", "f32")
RESULTS = "long_run_stability.json"
STRETCHES = 20
"""Stretches of steps with a negative smallest eigenvalue whose first steps are kept (per watched covariance)."""


class Configuration(NamedTuple):
    """One configuration of the study: its name (FILTERS), the filter and its params."""

    name: str
    filter: Filter
    params: object


def build(name: str, scenario, particles: dict) -> tuple[Configuration, dict]:
    """(the configuration, its options) of a configuration's filter on `scenario`; particles: {"fastslam2": N, "rbphd": N}."""
    options = {
        "ekf": {},
        "ekf_joseph": {"joseph": True},
        "fastslam2": {"particles": particles["fastslam2"]},
        "rbphd": {"particles": particles["rbphd"], "detection_prob": scenario.detection_prob, "clutter_rate": MIN_CLUTTER_RATE},
    }[name]
    base = "ekf" if name.startswith("ekf") else name
    filt, params = make_filter(base, scenario.motion, scenario.sensor, len(scenario.landmarks), scenario.dt, scenario.control_cov, scenario.meas_cov, slots=observation_slots(scenario), **options)
    return Configuration(name, filt, params), options


def _ekf_covariances(state, out):
    keep = jnp.concatenate([jnp.ones(state.mean.shape[0] - 2 * state.active.shape[0], bool), jnp.repeat(state.active, 2)])
    return {"cov": (state.cov, keep)}, {}


def _pose_cov(out):
    return {"pose_cov": (out.core.pose_cov, jnp.ones(out.core.pose_cov.shape[0], bool))}


def _fastslam_covariances(state, out):
    p = state.particles
    return _pose_cov(out), {"landmark_covs": (p.covs.reshape(-1, 2, 2), p.active.reshape(-1))}


def _rbphd_covariances(state, out):
    phd = state.particles.phd
    return _pose_cov(out), {"component_covs": (phd.covs.reshape(-1, 2, 2), phd.weights.reshape(-1) > 0)}


WATCHED = {"ekf": _ekf_covariances, "ekf_joseph": _ekf_covariances, "fastslam2": _fastslam_covariances, "rbphd": _rbphd_covariances}
"""The covariances of one step of each configuration, watched(state, out) -> (dense, small):
dense {name: (matrix (n, n), kept rows (n,) bool)}, eigenvalues on the host over the kept rows;
small {name: (covs (M, 2, 2), in use (M,) bool)}."""


def two_by_two_stats(covs, use):
    """(smallest eigenvalue, smallest lambda_min / lambda_max, largest |P - P^T| / max|P|) () of the
    2x2 matrices covs (M, 2, 2) in use (M,); inf, inf, 0 when none is."""
    a, b, c, d = covs[:, 0, 0], covs[:, 0, 1], covs[:, 1, 0], covs[:, 1, 1]
    root = jnp.hypot(0.5 * (a - d), 0.5 * (b + c))
    low, high = 0.5 * (a + d) - root, 0.5 * (a + d) + root
    tiny = jnp.finfo(covs.dtype).tiny
    scale = jnp.max(jnp.abs(covs), axis=(1, 2))
    inf = jnp.asarray(jnp.inf, covs.dtype)
    return (
        jnp.min(jnp.where(use, low, inf)),
        jnp.min(jnp.where(use, low / jnp.maximum(high, tiny), inf)),
        jnp.max(jnp.where(use, jnp.abs(b - c) / jnp.maximum(scale, tiny), 0.0)),
    )


def dense_stats(mats, keep):
    """(lambda_min, lambda_min / lambda_max, max|P - P^T| / max|P|) (S,) of the matrices mats (S, n, n) over
    their kept rows keep (S, n) bool, in float64 (NaN for a matrix with a NaN or Inf)."""
    mats = np.asarray(mats, np.float64)
    keep = np.asarray(keep)
    low, ratio, asym = (np.full(len(mats), np.nan) for _ in range(3))
    finite = np.isfinite(mats).all(axis=(1, 2))
    for rows in np.unique(keep, axis=0):
        at = np.flatnonzero(np.all(keep == rows, axis=1) & finite)
        idx = np.flatnonzero(rows)
        if at.size == 0 or idx.size == 0:
            continue
        block = mats[at][:, idx[:, None], idx]
        transposed = np.swapaxes(block, 1, 2)
        scale = np.maximum(np.abs(block).max(axis=(1, 2)), np.finfo(np.float64).tiny)
        eig = np.linalg.eigvalsh(0.5 * (block + transposed))
        low[at], ratio[at] = eig[:, 0], eig[:, 0] / np.maximum(eig[:, -1], np.finfo(np.float64).tiny)
        asym[at] = np.abs(block - transposed).max(axis=(1, 2)) / scale
    return low, ratio, asym


def floating_leaves(tree) -> list:
    """[(name, leaf)] of the floating-point leaves of a pytree."""
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return [(jax.tree_util.keystr(path, simple=True, separator="."), leaf) for path, leaf in flat if jnp.issubdtype(leaf.dtype, jnp.floating)]


def segment_runner(config: Configuration):
    """jit(run_segment)(state, controls (S, m), observations (leading axis S), keys (S, 2)) -> (state, per-step
    records: pose_mean (S, D); finite (S, leaves) bool, per floating leaf of {"state", "output"} (`floating_leaves`);
    dense and small as in `WATCHED`, small as their `two_by_two_stats`)."""
    watched = WATCHED[config.name]

    def body(state, inputs):
        u, obs, key = inputs
        state, out = config.filter.step(config.params, state, u, obs, key)
        dense, small = watched(state, out)
        finite = jnp.stack([jnp.all(jnp.isfinite(leaf)) for _, leaf in floating_leaves({"state": state, "output": out})])
        return state, {"pose_mean": out.core.pose_mean, "finite": finite, "dense": dense, "small": {k: two_by_two_stats(*v) for k, v in small.items()}}

    return jax.jit(lambda state, controls, observations, keys: jax.lax.scan(body, state, (controls, observations, keys)))


def _nanmin(values):
    """The smallest finite entry of values as a float, None if none is finite."""
    return float(np.nanmin(values)) if np.isfinite(values).any() else None


def window_min(values, windows: int):
    """(window end steps (W,), minimum of values (T,) over each of W windows of equal length, NaN ignored, None where all are NaN)."""
    edges = np.unique(np.linspace(0, len(values), windows + 1).round().astype(int))
    return (edges[1:] - 1).tolist(), [_nanmin(values[a:b]) for a, b in zip(edges[:-1], edges[1:])]


def _extreme(values, worst):
    """(value, step) of the worst entry of values (T,) by np.nanargmin / np.nanargmax, (None, None) if all are NaN."""
    if not np.isfinite(values).any():
        return None, None
    t = int(worst(values))
    return float(values[t]), t


def summarise_covariance(low, ratio, asym, windows: int) -> dict:
    """The numbers of one watched covariance from its per-step lambda_min, ratio and asymmetry (T,)."""
    (lmin, lmin_t), (rmin, rmin_t), (amax, amax_t) = _extreme(low, np.nanargmin), _extreme(ratio, np.nanargmin), _extreme(asym, np.nanargmax)
    negative = np.nan_to_num(low, nan=0.0) < 0
    starts = np.flatnonzero(negative & ~np.concatenate([[False], negative[:-1]]))
    steps, low_series = window_min(low, windows)
    _, ratio_series = window_min(ratio, windows)
    return {
        "min_eigenvalue": lmin,
        "min_eigenvalue_step": lmin_t,
        "min_eigenvalue_ratio": rmin,
        "min_eigenvalue_ratio_step": rmin_t,
        "max_relative_asymmetry": amax,
        "max_relative_asymmetry_step": amax_t,
        "negative_steps": int(negative.sum()),
        "first_negative_step": int(starts[0]) if starts.size else None,
        "negative_stretches": int(starts.size),
        "negative_stretch_starts": starts[:STRETCHES].tolist(),
        "min_eigenvalue_second_half": _nanmin(low[len(low) // 2 :]),
        "min_eigenvalue_ratio_second_half": _nanmin(ratio[len(ratio) // 2 :]),
        "final_min_eigenvalue": None if np.isnan(low[-1]) else float(low[-1]),
        "final_min_eigenvalue_ratio": None if np.isnan(ratio[-1]) else float(ratio[-1]),
        "series_steps": steps,
        "min_eigenvalue_series": low_series,
        "min_eigenvalue_ratio_series": ratio_series,
    }


def long_run(
    config: Configuration, controls, observations: Observations, initial_pose, initial_cov, truth_pose, key, *, segment: int = 500, windows: int = 1000, progress: bool = False
) -> dict:
    """Filter one run in segments of `segment` steps and summarise its stability.

    controls (T, m), observations with leading axis T (cast to JAX's default
    float, float32 without x64), initial_pose (3,) with prior covariance
    initial_cov (3, 3), truth_pose (T, 3) for the pose error. The keys are
    split as in the filters' `run`. Returns the configuration's numbers (see
    the module docstring; series as minima over `windows` windows; wall_s
    without compile_s). progress: print the steps done every tenth of the run.
    """
    t_steps = int(np.shape(controls)[0])

    def to_jax(a):  # floating arrays in JAX's default float
        return jnp.asarray(a, jnp.result_type(float)) if np.issubdtype(np.asarray(a).dtype, np.floating) else jnp.asarray(a)

    controls, observations = to_jax(controls), jax.tree.map(to_jax, observations)
    filt, params = config.filter, config.params
    k_init, k_steps = jax.random.split(key)
    state = filt.init(params, Gaussian(to_jax(initial_pose), to_jax(initial_cov)), k_init)
    keys = jax.random.split(k_steps, t_steps)
    first = jax.eval_shape(filt.step, params, state, controls[0], jax.tree.map(lambda a: a[0], observations), keys[0])
    names = [name for name, _ in floating_leaves({"state": first[0], "output": first[1]})]
    run_segment, compiled, compile_s = segment_runner(config), {}, 0.0
    t0 = time.perf_counter()
    pose, dense, small, first_bad, bad_leaves, done = [], {}, {}, None, [], 0
    while done < t_steps and first_bad is None:
        at = slice(done, min(done + segment, t_steps))
        args = (state, controls[at], jax.tree.map(lambda a: a[at], observations), keys[at])
        if at.stop - at.start not in compiled:
            tc = time.perf_counter()
            compiled[at.stop - at.start] = run_segment.lower(*args).compile()
            compile_s += time.perf_counter() - tc
        state, rec = compiled[at.stop - at.start](*args)
        rec = jax.device_get(rec)
        pose.append(rec["pose_mean"])
        for name, (mats, keep) in rec["dense"].items():
            dense.setdefault(name, []).append(dense_stats(mats, keep))
        for name, stats in rec["small"].items():
            small.setdefault(name, []).append(tuple(np.asarray(s, np.float64) for s in stats))
        finite = rec["finite"]
        if not finite.all():
            row = int(np.flatnonzero(~finite.all(axis=1))[0])
            first_bad = done + row
            bad_leaves = [leaf for leaf, ok in zip(names, finite[row]) if not ok]
        if progress and (10 * at.stop) // t_steps > (10 * done) // t_steps:
            print(f"    {at.stop}/{t_steps} steps, {time.perf_counter() - t0 - compile_s:.0f} s", flush=True)
        done = at.stop
    wall = time.perf_counter() - t0 - compile_s
    pose_mean = np.concatenate(pose).astype(np.float64)
    truth = np.asarray(truth_pose, np.float64)[:done]
    position_error = np.linalg.norm(pose_mean[:, :2] - truth[:, :2], axis=1)
    covariances = {}
    for name, parts in list(dense.items()) + list(small.items()):
        low, ratio, asym = (np.concatenate(col) for col in zip(*parts))
        low, ratio = (np.where(np.isinf(v), np.nan, v) for v in (low, ratio))  # inf: no matrix in use at that step
        covariances[name] = summarise_covariance(low, ratio, asym, windows)

    def over(key, pick=min):  # the extreme of one number over the watched covariances (None where a covariance has none)
        values = [c[key] for c in covariances.values() if c[key] is not None]
        return pick(values) if values else None

    lmin = over("min_eigenvalue")
    return {
        "steps": done,
        "any_nonfinite": first_bad is not None,
        "first_nonfinite_step": first_bad,
        "nonfinite_leaves": bad_leaves,
        "min_eigenvalue": lmin,
        "min_eigenvalue_of": next((name for name, c in covariances.items() if c["min_eigenvalue"] == lmin), None),
        "min_eigenvalue_second_half": over("min_eigenvalue_second_half"),
        "min_eigenvalue_ratio": over("min_eigenvalue_ratio"),
        "min_eigenvalue_ratio_second_half": over("min_eigenvalue_ratio_second_half"),
        "max_relative_asymmetry": over("max_relative_asymmetry", max),
        "final_position_error_m": float(position_error[-1]),
        "final_heading_error_deg": float(np.degrees(np.abs(wrap_angle(pose_mean[-1, 2] - truth[-1, 2])))),
        "rms_position_error_m": float(np.sqrt(np.mean(position_error**2))),
        "wall_s": wall,
        "compile_s": compile_s,
        "covariances": covariances,
    }


def data_path(out: str, steps: int, seed: int) -> str:
    return os.path.join(out, f"bench_T{steps}_seed{seed}.npz")


def write_data(path: str, steps: int, seed: int) -> None:
    """Simulate run 0 of `bench` with `steps` steps (key PRNGKey(seed), float64) into `path` (npz, written atomically) unless it exists."""
    if os.path.exists(path):
        return
    data = simulate(get_scenario("bench", steps=steps), 1, jax.random.PRNGKey(seed))
    write_npz(path, {"controls": data.controls[0], "z": data.z[0], "valid": data.valid[0], "label": data.label[0], "initial_pose": data.initial_pose[0], "truth_pose": data.truth_pose[0]})


def read_study(path: str) -> dict:
    if not os.path.exists(path):
        return {"configurations": {}}
    with open(path) as f:
        return json.load(f)


def run_configurations(args, dtype: str, filters, steps: int, particles: dict) -> None:
    """Filter the simulated run with each of `filters` in `dtype` (this process's precision), writing each
    finished configuration into the study's JSON; those already there with the same settings are skipped."""
    jax.config.update("jax_enable_x64", dtype == "f64")
    scenario = get_scenario("bench", steps=steps)
    data = np.load(data_path(args.out, steps, args.seed))
    observations = Observations(data["z"], data["valid"], data["label"])
    path = os.path.join(args.out, RESULTS)
    for name in filters:
        config, options = build(name, scenario, particles)
        settings = {"filter": name, "dtype": dtype, "steps": steps, "seed": args.seed, "options": options, "segment": args.segment, "windows": args.windows}
        tag = f"{name}/{dtype}"
        if read_study(path)["configurations"].get(tag, {}).get("settings") == json.loads(json.dumps(settings)):
            print(f"{tag}: kept from {path}", flush=True)
            continue
        print(f"{tag}: {steps} steps", flush=True)
        result = long_run(
            config, data["controls"], observations, data["initial_pose"], scenario.initial_cov, data["truth_pose"], jax.random.PRNGKey(args.seed + 1),
            segment=args.segment, windows=args.windows, progress=True,
        )
        study = read_study(path)
        study["configurations"][tag] = {"settings": settings, **result}
        write_json(path, study)
        print(f"{tag}: {_row(study['configurations'][tag])}", flush=True)


def _row(c: dict) -> str:
    fmt = lambda v: "-" if v is None else f"{v:.3g}"  # noqa: E731
    bad = f"NaN/Inf at step {c['first_nonfinite_step']} ({', '.join(c['nonfinite_leaves'])})" if c["any_nonfinite"] else "finite"
    return (
        f"{c['steps']} steps, {bad}, min eigenvalue {fmt(c['min_eigenvalue'])} ({c['min_eigenvalue_of']}; second half {fmt(c['min_eigenvalue_second_half'])}), min ratio {fmt(c['min_eigenvalue_ratio'])}, "
        f"max asymmetry {fmt(c['max_relative_asymmetry'])}, final position error {c['final_position_error_m']:.2f} m, {c['wall_s']:.0f} s"
    )


def figure(configurations: dict, dt: float, path: str) -> str:
    """Smallest eigenvalue and smallest lambda_min / lambda_max over time (window minima over the watched
    covariances), one line per configuration, on symlog axes; the ratio panel marks -eps of both precisions."""
    fig, axes = new_figure(10.5, 7.5, rows=2)
    colours = dict(zip(FILTERS, ("C0", "C1", "C2", "C3")))
    for ax, key, label in zip(axes, ("min_eigenvalue_series", "min_eigenvalue_ratio_series"), ("smallest eigenvalue", "smallest lambda_min / lambda_max")):
        values = []
        for tag, c in configurations.items():
            name, dtype = tag.split("/")
            series = [np.array([np.nan if v is None else v for v in cov[key]]) for cov in c["covariances"].values()]
            line = np.fmin.reduce(series)
            t = dt * (np.asarray(next(iter(c["covariances"].values()))["series_steps"]) + 1)
            ax.plot(t, line, color=colours[name], ls="-" if dtype == "f64" else "--", lw=1, alpha=0.85, zorder=len(FILTERS) - FILTERS.index(name), label=tag)
            values.append(line[np.isfinite(line) & (line != 0)])
        if key == "min_eigenvalue_ratio_series":
            for dtype, ls in (("f64", ":"), ("f32", "-.")):
                ax.axhline(-np.finfo(np.dtype({"f64": "float64", "f32": "float32"}[dtype])).eps, color="grey", ls=ls, lw=0.8, label=f"-eps {dtype}")
        smallest = np.min(np.abs(np.concatenate(values))) if values and np.concatenate(values).size else 1e-20
        linthresh = 10.0 ** np.floor(np.log10(smallest))
        ax.set_yscale("symlog", linthresh=linthresh)
        ax.axhline(0.0, color="black", lw=0.5)
        log_scale(ax, "time [s] (step t ends at (t + 1) dt)", axis="x")
        ax.set_ylabel(f"{label} (window minimum; symmetric log scale, linear within +-{linthresh:.0e})")
        legend_outside(ax, fontsize=7)
    axes[0].set_title("bench, one run: smallest eigenvalue of the watched covariances")
    return save_png(fig, path)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=None, help="steps of the bench run (default 100000, quick 2000)")
    p.add_argument("--filters", default=",".join(FILTERS), help=f"comma-separated, of {', '.join(FILTERS)}")
    p.add_argument("--dtype", default=",".join(DTYPES), help="comma-separated precisions, f64 and/or f32")
    p.add_argument("--fastslam2-particles", type=int, default=None, help="FastSLAM 2.0 particles (default 100, quick 20)")
    p.add_argument("--rbphd-particles", type=int, default=None, help="RB-PHD-SLAM particles (default 20, quick 10)")
    p.add_argument("--segment", type=int, default=500, help="steps per jitted segment")
    p.add_argument("--windows", type=int, default=1000, help="points of the series over time (minimum over each window of steps)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="2000 steps, fewer particles (a minute or two)")
    p.add_argument("--out", default="results/long_run")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)  # one precision, in this process
    args = p.parse_args(argv)
    steps = args.steps or (2000 if args.quick else 100_000)
    particles = {"fastslam2": args.fastslam2_particles or (20 if args.quick else 100), "rbphd": args.rbphd_particles or (10 if args.quick else 20)}
    filters, dtypes = args.filters.split(","), args.dtype.split(",")
    for value, known in ((filters, FILTERS), (dtypes, DTYPES)):
        if not set(value) <= set(known):
            p.error(f"unknown {', '.join(sorted(set(value) - set(known)))}; known: {', '.join(known)}")
    os.makedirs(args.out, exist_ok=True)
    if args.worker:
        (dtype,) = dtypes
        return run_configurations(args, dtype, filters, steps, particles)
    jax.config.update("jax_enable_x64", True)
    write_data(data_path(args.out, steps, args.seed), steps, args.seed)
    for dtype in dtypes:  # jax_enable_x64 is per process: each precision in its own
        subprocess.run([sys.executable, os.path.abspath(__file__), *argv, "--dtype", dtype, "--worker"], check=True)
    study = read_study(os.path.join(args.out, RESULTS))
    shown = {f"{n}/{d}": study["configurations"][f"{n}/{d}"] for d in dtypes for n in filters}
    for tag, c in shown.items():
        print(f"{tag}: {_row(c)}")
    scenario = get_scenario("bench", steps=steps)
    study.update(
        scenario="bench",
        steps=steps,
        seed=args.seed,
        step="step t: the state after controls[t] and scan t (0-based)",
        eigenvalues="np.linalg.eigvalsh in float64 of the stored matrix (dense), closed form inside the scan (2x2)",
    )
    return write_study(args.out, RESULTS, study, [figure(shown, scenario.dt, os.path.join(args.out, "min_eigenvalue.png"))])


if __name__ == "__main__":
    main()
