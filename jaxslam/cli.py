"""The `jaxslam` command: demo, simulate, run, consistency, tune, bench, bounds.

Every command prints a short summary and the files it wrote; studies write
`summary.json` (strict JSON), `estimates.npz` and PNG figures into --out,
chunk by chunk (an interrupted study resumes from its finished chunks when
run again with the same options). Every file is written atomically
(`jaxslam.files`). A bad option or --out is a one-line error, exit status 2,
before any work. `consistency` and `run` split a study over several
processes with --coordinator, --num-processes and --process-id (or
--distributed under a launcher such as SLURM's srun; `jaxslam.processes`).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import time
import warnings

import jax
import numpy as np

from jaxslam.files import write_json, write_npz
from jaxslam.processes import SINGLE, join

NOISE_OPTIONS = {
    "sigma_v": "first control std (speed) [m/s]",
    "sigma_w": "second control std (turn rate [rad/s], or steering angle [rad] for the bicycle)",
    "sigma_r": "range std [m]",
    "sigma_b": "bearing std [rad]",
}


def _add_filter_options(p: argparse.ArgumentParser) -> None:
    """--filter, every option the filter families declare, --capacity, the study and noise options."""
    from jaxslam.filters.registry import FILTERS, OPTIONS

    names = ", ".join(f"{name} ({family.names[name]})" for name, family in FILTERS.items())
    p.add_argument("--filter", default="ekf", choices=list(FILTERS), metavar="FILTER", help=f"filter to run, one of: {names} (default: ekf)")
    for declarations in OPTIONS.values():
        first = declarations[0]
        helps = "; ".join(dict.fromkeys(d.help for d in declarations if d.help))
        if first.type is bool:
            p.add_argument(first.cli_flag, dest=first.name, action="store_const", const=True, default=None, help=helps)
        else:
            choices = None if any(d.choices is None for d in declarations) else list(dict.fromkeys(c for d in declarations for c in d.choices))
            p.add_argument(first.cli_flag, dest=first.name, type=first.type, default=None, choices=choices, help=helps)
    p.add_argument("--capacity", type=int, default=None, help="map slots (default: the true landmark count; twice it with nn/jcbb)")
    _add_study_options(p, out_help="output directory, created if missing; finished chunks in DIR/chunks are reused (required)")
    for name, doc in NOISE_OPTIONS.items():
        p.add_argument("--" + name.replace("_", "-"), type=float, default=None, help=f"override the {doc} (default: the data's or scenario's)")


def _add_process_options(p: argparse.ArgumentParser) -> None:
    """--coordinator, --num-processes, --process-id, --distributed, --coordinator-timeout: one study split over processes."""
    g = p.add_argument_group("several processes", "split the study's chunks over P processes (on one host or many, sharing --out); process 0 writes the summary")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT", help="process 0's host and a free port on it, the same for every process (default: none, one process)")
    g.add_argument("--num-processes", type=int, default=None, metavar="P", help="number of processes (default 1)")
    g.add_argument("--process-id", type=int, default=None, metavar="I", help="this process's index, 0..P-1 (default 0)")
    g.add_argument("--distributed", action="store_true", help="take what is not given of the three from the launcher's environment (SLURM srun, Open MPI mpirun; default: off)")
    g.add_argument("--coordinator-timeout", type=int, default=300, metavar="SECONDS", help="how long the processes wait for each other to connect, and to finish (default 300)")


def filter_options(args: argparse.Namespace, sensing: dict | None = None) -> dict:
    """The options of --filter from the command line: those given, then (for a scenario)
    the defaults its sensing {"detection_prob", "clutter_rate", "gates"} gives.
    An option the filter does not declare is a ValueError naming the filters it applies to."""
    from jaxslam.filters.registry import OPTIONS, FILTERS, scenario_options

    given = {name: getattr(args, name) for name in OPTIONS if getattr(args, name, None) is not None}
    for name in given:
        declared = FILTERS[args.filter].option(name)
        if declared is None or not declared.applies_to(args.filter):
            users = [f for f, family in FILTERS.items() if (o := family.option(name)) is not None and o.applies_to(f)]
            raise ValueError(f"{OPTIONS[name][0].cli_flag} applies to --filter {', '.join(users)} only, not {args.filter}")
    return {**scenario_options(args.filter, sensing or {}), **given}


def _add_study_options(p: argparse.ArgumentParser, out_help: str, out_default: str | None = None) -> None:
    """--chunk, --out (a directory), --no-progress, --no-figures of the study commands."""
    p.add_argument("--chunk", type=int, default=50, help="runs filtered together (cache-sized batch, default 50)")
    p.add_argument("--out", required=out_default is None, default=out_default, help=out_help)
    p.add_argument("--no-progress", action="store_true", help="no progress bar (default: shown)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures (default: written)")
    p.set_defaults(out_kind="directory")


def _noise(base: dict, args) -> tuple[dict, dict]:
    noise, source = dict(base), {k: "data" for k in base}
    for name in NOISE_OPTIONS:
        value = getattr(args, name)
        if value is not None:
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"--{name.replace('_', '-')} must be a positive number, got {value}")
            noise[name], source[name] = value, "option"
    missing = [k for k in NOISE_OPTIONS if k not in noise]
    if missing:
        raise ValueError(f"noise parameters {missing} are not in the data; give them as options")
    return noise, source


def _covs(noise: dict):
    return np.diag([noise["sigma_v"] ** 2, noise["sigma_w"] ** 2]), np.diag([noise["sigma_r"] ** 2, noise["sigma_b"] ** 2])


def map_capacity(args: argparse.Namespace, true_count: int | None, options: dict) -> int:
    """--capacity, or the filter family's capacity for `true_count` true landmarks."""
    from jaxslam.filters.registry import family

    if getattr(args, "capacity", None) is not None:
        if args.capacity < 1:
            raise ValueError(f"--capacity must be positive, got {args.capacity}")
        return args.capacity
    if true_count is None:
        raise ValueError("the data has no landmark labels or truth: give the map size with --capacity")
    return family(args.filter).default_capacity(true_count, options)


def _study(args, *, source, runs, motion, sensor, noise, noise_source, initial_cov, true_count, slots, dt, scenario, fingerprint, sensing=None):
    """Run a Monte-Carlo study and write its results; returns the summary.

    true_count: the true landmark count (None when unknown); slots: K, the
    observation slots of the scans; sensing: the scenario's
    {"detection_prob", "clutter_rate", "gates"}, or None.
    """
    from jaxslam import mc
    from jaxslam.filters.registry import make_filter

    control_cov, meas_cov = _covs(noise)
    options = filter_options(args, sensing)
    num_landmarks = map_capacity(args, true_count, options)
    filt, params = make_filter(args.filter, motion, sensor, num_landmarks, dt, control_cov, meas_cov, slots=slots, **options)
    if filt.labelled_map and true_count is None:
        raise ValueError(f"the data has no labelled observations; {args.filter} with known association needs landmark labels (or use --association nn|jcbb --capacity N)")
    os.makedirs(args.out, exist_ok=True)
    study = dict(
        initial_cov=initial_cov,
        key=jax.random.PRNGKey(getattr(args, "seed", 0) + 1),
        chunk=args.chunk,
        fingerprint={**fingerprint, "filter": args.filter, **{k: str(v) for k, v in options.items()}, "noise": noise, "capacity": num_landmarks},
        progress=not args.no_progress,
        num_landmarks=num_landmarks,
    )
    group = getattr(args, "group", SINGLE)
    t0 = time.perf_counter()
    if group.count > 1 and not _filter_share(group, filt, params, source, runs, args.out, study):
        return None
    result = mc.run_monte_carlo(filt, params, source, runs, out_dir=args.out, **study)
    wall = time.perf_counter() - t0
    summary = mc.summarize(result, filter_name=args.filter, scenario=scenario, wall_s=wall)
    summary["processes"] = group.count
    summary.update(noise=noise, noise_source=noise_source, motion_model=motion.to_dict(), sensor_model=sensor.to_dict())
    estimates = {k: v for k in ("pose_mean", "pose_cov", "nis", "nis_dof", "map_means", "map_active") if (v := getattr(result, k)) is not None}
    written = [os.path.join(args.out, "estimates.npz")]
    write_npz(written[0], estimates)
    if result.truth_pose is not None or getattr(args, "always_summary", False):
        written.append(os.path.join(args.out, "summary.json"))
        write_json(written[-1], summary)
    if not args.no_figures:
        summary["figures"] = mc.write_figures(result, args.out, dt=dt, label=args.filter, scenario=scenario)
    if summary.get("overflow_observations"):
        print(f"warning: {summary['overflow_observations']} observations did not fit the map capacity", file=sys.stderr)
    _print_summary(summary)
    figures = f" and {len(summary['figures'])} figures" if summary.get("figures") else ""
    print(f"wrote {', '.join(written)}{figures}")
    return summary


def _filter_share(group, filt, params, source, runs: int, out: str, study: dict) -> bool:
    """This process's share of the study's chunks, filtered into out/chunks, and every process waited for;
    True on process 0, which then assembles the study, once every run is on disk."""
    from jaxslam import mc, processes

    if group.index == 0:
        mc.prepare_chunk_store(out, study["fingerprint"])
    processes.barrier(group, "chunk store prepared")
    share = mc.store_share(filt, params, source, runs, group, out_dir=out, **study)
    processes.barrier(group, "chunks stored")
    processes.leave(group)
    if group.index:
        print(f"process {group.index} of {group.count}: {share} runs filtered into {os.path.join(out, 'chunks')}; process 0 writes the summary")
        return False
    missing = mc.missing_runs(out, study["fingerprint"], runs)
    if missing:
        first, end = missing[0]
        raise ValueError(f"runs {first}..{end - 1} are not in {os.path.join(out, 'chunks')} after every process finished: --out must be one folder that all processes share")
    return True


def _print_summary(s: dict) -> None:
    from jaxslam.analysis.run_metrics import summary_rows

    rows = [("filter", s["filter"]), ("scenario", s["scenario"]), ("runs x steps", f"{s['runs']} x {s['steps']}")]
    if "pos_rmse_m" in s:
        lo, hi = s["anees_pose_bounds"]
        rows += [
            ("position RMSE [m]", f"{s['pos_rmse_m']:.4f}"),
            ("heading RMSE [deg]", f"{s['heading_rmse_deg']:.4f}"),
            ("pose ANEES (dof 3)", f"{s['anees_pose']:.3f}  95% bounds [{lo:.3f}, {hi:.3f}]"),
            ("steps inside bounds", f"{100 * s['frac_inside_pose']:.1f} %"),
        ]
    rows += summary_rows(s)
    rows.append(("wall time [s]", f"{s['wall_s']:.2f}" + (f" ({s['processes']} processes)" if s.get("processes", 1) > 1 else "")))
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")


def _scenario_study(args):
    from jaxslam import mc
    from jaxslam.sim import get_scenario, observation_slots

    scenario = get_scenario(args.scenario, steps=args.steps)
    noise, source = _noise(scenario.noise(), args)
    fingerprint = {"scenario": scenario.name, "steps": scenario.steps, "seed": args.seed}
    return _study(
        args,
        source=mc.scenario_source(scenario, jax.random.PRNGKey(args.seed)),
        runs=args.runs,
        motion=scenario.motion,
        sensor=scenario.sensor,
        noise=noise,
        noise_source={k: ("scenario" if v == "data" else v) for k, v in source.items()},
        initial_cov=scenario.initial_cov,
        true_count=len(scenario.landmarks),
        slots=observation_slots(scenario),
        dt=scenario.dt,
        scenario=scenario.name,
        fingerprint=fingerprint,
        sensing={"detection_prob": scenario.detection_prob, "clutter_rate": scenario.clutter_rate, "gates": scenario.gates},
    )


def cmd_demo(args: argparse.Namespace) -> None:
    print(f"jaxslam demo: {args.runs}-run EKF-SLAM consistency study on 'bench' -> {args.out}")
    args.filter, args.scenario = "ekf", "bench"
    for name in NOISE_OPTIONS:
        setattr(args, name, None)
    _scenario_study(args)


def cmd_consistency(args: argparse.Namespace) -> None:
    _scenario_study(args)


def cmd_simulate(args: argparse.Namespace) -> None:
    from jaxslam.datafile import DataMeta, save_data
    from jaxslam.sim import get_scenario, simulate

    scenario = get_scenario(args.scenario, steps=args.steps)
    data = simulate(scenario, args.runs, jax.random.PRNGKey(args.seed), max_obs=args.max_obs)
    meta = DataMeta(scenario.motion, scenario.sensor, scenario.noise(), scenario.initial_cov, scenario.name, {"seed": args.seed})
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    save_data(args.out, data, meta)
    print(f"wrote {args.out}: {data.runs} runs x {data.steps} steps of '{scenario.name}', {data.z.shape[2]} slots, {int(data.valid.sum())} observations")


def cmd_run(args: argparse.Namespace) -> None:
    from jaxslam import mc
    from jaxslam.datafile import load_data

    data, meta = load_data(args.data)
    noise, source = _noise(meta.noise, args)
    if data.landmarks is not None:
        true_count = data.landmarks.shape[1]
    else:
        true_count = int(data.label[data.valid].max(initial=-1)) + 1 or None
    _study(
        args,
        source=mc.data_source(data),
        runs=data.runs,
        motion=meta.motion,
        sensor=meta.sensor,
        noise=noise,
        noise_source=source,
        initial_cov=meta.initial_cov,
        true_count=true_count,
        slots=data.z.shape[2],
        dt=data.dt,
        scenario=meta.scenario,
        fingerprint={"data": os.path.abspath(args.data), "mtime": os.path.getmtime(args.data)},
    )


def cmd_tune(args: argparse.Namespace) -> None:
    import functools

    from jaxslam import plotting
    from jaxslam.datafile import load_data
    from jaxslam.filters.registry import make_filter
    from jaxslam.sim import get_scenario, simulate
    from jaxslam.tuning import NOISE_NAMES, fit, get_objective, noise_parameterisation

    if (args.scenario is None) == (args.data is None):
        raise ValueError("give exactly one of --scenario and --data")
    if args.scenario is not None:
        scenario = get_scenario(args.scenario, steps=args.data_steps)
        data = simulate(scenario, args.runs, jax.random.PRNGKey(args.seed))
        motion, sensor, base, initial_cov, name = scenario.motion, scenario.sensor, scenario.noise(), scenario.initial_cov, scenario.name
        num_landmarks = len(scenario.landmarks)
    else:
        data, meta = load_data(args.data)
        motion, sensor, base, initial_cov, name = meta.motion, meta.sensor, meta.noise, meta.initial_cov, meta.scenario
        num_landmarks = data.landmarks.shape[1] if data.landmarks is not None else int(data.label[data.valid].max(initial=-1)) + 1
    trainable = tuple(p.strip() for p in args.params.split(",") if p.strip())
    initial = dict(base)
    for item in filter(None, (args.init or "").split(",")):
        key, _, value = item.partition("=")
        if key.strip() not in NOISE_NAMES or not value:
            raise ValueError(f"--init takes name=value pairs with names from {NOISE_NAMES}, got {item!r}")
        initial[key.strip()] = float(value)
    for k in trainable:
        initial[k] = initial[k] * args.init_scale
    missing = [k for k in NOISE_NAMES if k not in initial]
    if missing:
        raise ValueError(f"no starting values for {missing}: give --init")
    control_cov, meas_cov = _covs(initial)
    filt, params = make_filter(args.filter, motion, sensor, num_landmarks, data.dt, control_cov, meas_cov, slots=data.z.shape[2], **filter_options(args))
    objective = functools.partial(get_objective(args.objective), filt, params, initial_cov=initial_cov)
    t0 = time.perf_counter()
    result = fit(
        lambda p, b: objective(p, b),
        noise_parameterisation(trainable),
        initial,
        data,
        key=jax.random.PRNGKey(args.seed + 2),
        steps=args.steps,
        batch_runs=args.batch_runs,
        holdout=args.holdout,
        learning_rate=args.learning_rate,
        progress=not args.no_progress,
    )
    wall = time.perf_counter() - t0
    os.makedirs(args.out, exist_ok=True)
    out = {"filter": args.filter, "data": name, "objective": args.objective, "dtype": args.dtype, "trainable": list(trainable), "initial": initial, "tuned": result.params, "loss_history": result.history, "validation_history": result.val_history, "wall_s": wall}
    tuned, figure = os.path.join(args.out, "tuned.json"), os.path.join(args.out, "tuning.png")
    write_json(tuned, out)
    plotting.plot_tuning(figure, result.history, result.trajectory, truth=base if args.scenario else None)
    for k in trainable:
        print(f"  {k}: {initial[k]:.5g} -> {result.params[k]:.5g}")
    print(f"  loss {result.history[0]:.6g} -> {result.history[-1]:.6g} in {len(result.history)} steps, {wall:.1f} s")
    print(f"wrote {tuned} and {figure}")


def cmd_bench(args: argparse.Namespace) -> None:
    from jaxslam.bench import run_bench_command

    run_bench_command(args)


BOUND_INPUTS = {
    "sigma_v": ("--sigma-v", "m/s", "translational velocity std of the odometry"),
    "sigma_w": ("--sigma-w", "rad/s", "rotational velocity std of the odometry"),
    "dt": ("--dt", "s", "odometry and scan period"),
    "max_range": ("--max-range", "m", "largest robot-landmark distance"),
    "meas_var": ("--meas-var", "m^2", "bound r on the relative-position noise, R <= r I"),
    "min_separation": ("--min-separation", "m", "smallest distance between two landmarks"),
}
"""The real-valued inputs of `jaxslam bounds`: flag, unit, meaning (and --landmarks N)."""


def _bound_inputs(args: argparse.Namespace) -> dict:
    """The inputs of `design_bounds`: --scenario's numbers, overridden by the options given; one-line ValueErrors."""
    from jaxslam.analysis.dualmap_bounds import scenario_inputs
    from jaxslam.sim import get_scenario

    values = scenario_inputs(get_scenario(args.scenario)) if args.scenario else {}
    if args.landmarks is not None:
        if args.landmarks < 2:
            raise ValueError(f"--landmarks must be an integer of at least 2, got {args.landmarks}")
        if values.get("landmarks", args.landmarks) != args.landmarks:
            values.pop("landmark_positions")  # another count than the scenario's: its smallest separation stands for the geometry
        values["landmarks"] = args.landmarks
    for name, (flag, unit, _) in BOUND_INPUTS.items():
        value = getattr(args, name)
        if value is not None:
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{flag} must be a positive number [{unit}], got {value}")
            values[name] = value
    missing = [flag for name, (flag, _, _) in (("landmarks", ("--landmarks", "", "")), *BOUND_INPUTS.items()) if name not in values and name != "min_separation"]
    if missing:
        raise ValueError(f"give {', '.join(missing)} (or --scenario NAME)")
    if "min_separation" not in values and "landmark_positions" not in values:
        raise ValueError("give --min-separation (the smallest distance between two landmarks [m]) or --scenario NAME: the orientation bound needs the landmark geometry")
    return values


def cmd_bounds(args: argparse.Namespace) -> None:
    import json

    from jaxslam import plotting
    from jaxslam.analysis.dualmap_bounds import design_bounds

    if args.plot is not None:
        _check_output(args.plot, "file", args.force, flag="--plot")
    values = _bound_inputs(args)
    result = {**design_bounds(**values), "scenario": args.scenario}
    if args.json:
        print(json.dumps(result))
    else:
        form = "Eq. 37, the landmarks' distances" if result["orientation_form"] == "landmark_distances" else "Eq. 38, the smallest separation"
        rows = [("landmarks N", f"{result['landmarks']}" + (f" (scenario {args.scenario})" if args.scenario else ""))]
        rows += [(f"{meaning} [{unit}]", f"{result[name]:.6g}") for name, (_, unit, meaning) in BOUND_INPUTS.items() if result[name] is not None]
        rows += [
            ("process noise bound q [m^2]", f"{result['q_m2']:.6g}  (Eq. 20)"),
            ("map std bound [m]", f"{result['map_std_bound_m']:.6g}  (sqrt of the trace of a landmark's covariance, Eqs. 25-26)"),
            ("orientation std bound [rad]", f"{result['orientation_std_bound_rad']:.6g}  ({math.degrees(result['orientation_std_bound_rad']):.4g} deg; {form})"),
            ("position std bound [m]", f"{result['position_std_bound_m']:.6g}  (sqrt of the trace of the position covariance, Eq. 39)"),
        ]
        width = max(len(k) for k, _ in rows)
        for k, v in rows:
            print(f"  {k:<{width}}  {v}")
    if args.plot is not None:
        counts = np.arange(2, max(40, result["landmarks"]) + 1)
        separation = values.get("min_separation")
        if separation is None:  # a scenario's count changed: its positions are gone, its separation is kept
            raise ValueError("--plot needs --min-separation or --scenario")
        curves = [design_bounds(**{**values, "landmark_positions": None, "landmarks": int(n), "min_separation": separation}) for n in counts]
        pick = lambda key: np.array([c[key] for c in curves])  # noqa: E731
        plotting.plot_bounds_against_landmarks(args.plot, counts, pick("map_std_bound_m"), pick("orientation_std_bound_rad"), pick("position_std_bound_m"), chosen=result["landmarks"])
        print(f"wrote {args.plot}")


PRECISIONS = ("f64", "f32")
"""Values of --dtype: float64 or float32 throughout."""


def _add_dtype_option(p: argparse.ArgumentParser) -> None:
    """--dtype (None when not given, so that the deprecated --f32 can be told apart)."""
    p.add_argument("--dtype", choices=PRECISIONS, default=None, help="precision of the computation (default f64)")


def build_parser() -> argparse.ArgumentParser:
    """The `jaxslam` parser: one subcommand per command, the filter options from the families' declarations."""
    from jaxslam.filters.registry import FILTERS
    from jaxslam.sim import SCENARIOS

    scenarios = f"one of: {', '.join(sorted(SCENARIOS))}"
    parser = argparse.ArgumentParser(prog="jaxslam", description="Batched, differentiable SLAM filters in JAX.")
    parser.add_argument("--f32", action="store_true", help="deprecated: the same as --dtype f32 after the command")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="100-run EKF-SLAM consistency study on 'bench'")
    p.add_argument("--runs", type=int, default=100, help="Monte-Carlo runs (default 100)")
    p.add_argument("--steps", type=int, default=1000, help="steps per run, 0.1 s each (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the simulated runs (default 0)")
    _add_study_options(p, out_help="output directory (default jaxslam_demo; created if missing)", out_default="jaxslam_demo")
    _add_dtype_option(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("simulate", help="simulate a scenario into an .npz data file")
    p.add_argument("--scenario", required=True, help=f"{scenarios} (required)")
    p.add_argument("--runs", type=int, required=True, help="runs to simulate (required)")
    p.add_argument("--steps", type=int, default=None, help="steps per run (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0, help="random seed: run r is simulated from fold_in(PRNGKey(seed), r) (default 0)")
    p.add_argument("--max-obs", type=int, default=None, help="observation slots K per scan (default: the scenario's)")
    p.add_argument("--out", required=True, help="output .npz file, refused if it exists unless --force (required)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file (default: refuse)")
    _add_dtype_option(p)
    p.set_defaults(func=cmd_simulate, out_kind="file")

    p = sub.add_parser("run", help="filter a data file; writes estimates.npz (and summary.json with truth)")
    p.add_argument("--data", required=True, help="input .npz file, see the README for the format (required)")
    _add_filter_options(p)
    _add_process_options(p)
    _add_dtype_option(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("consistency", help="Monte-Carlo consistency study on a scenario")
    p.add_argument("--scenario", required=True, help=f"{scenarios} (required)")
    p.add_argument("--runs", type=int, default=100, help="Monte-Carlo runs (default 100)")
    p.add_argument("--steps", type=int, default=None, help="steps per run (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the simulated runs (default 0)")
    _add_filter_options(p)
    _add_process_options(p)
    _add_dtype_option(p)
    p.set_defaults(func=cmd_consistency)

    p = sub.add_parser("tune", help="fit noise parameters by gradient descent (optax)")
    p.add_argument("--filter", default="ekf", choices=list(FILTERS), metavar="FILTER", help=f"filter whose noise is tuned, one of: {', '.join(FILTERS)} (default ekf)")
    p.add_argument("--scenario", default=None, help=f"simulate runs of this scenario, {scenarios} (default: none; this or --data is required)")
    p.add_argument("--data", default=None, help="or tune on this .npz data file (default: none; this or --scenario is required)")
    p.add_argument("--runs", type=int, default=20, help="runs to simulate with --scenario (default 20)")
    p.add_argument("--data-steps", type=int, default=None, help="steps per simulated run (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the simulated runs, the batches and the filter (default 0)")
    p.add_argument("--objective", default="nll", help="nll | nis | nees | rmse (default nll)")
    p.add_argument("--params", default="sigma_v,sigma_w,sigma_r,sigma_b", help="comma-separated trainable parameters (default: all four sigmas)")
    p.add_argument("--init", default=None, help="starting values name=value,... in the sigmas' units (default: the data's)")
    p.add_argument("--init-scale", type=float, default=1.0, help="multiply the trainable starting values by this (default 1)")
    p.add_argument("--steps", type=int, default=100, help="optimisation steps (default 100)")
    p.add_argument("--batch-runs", type=int, default=None, help="runs per optimisation step (default: all training runs)")
    p.add_argument("--holdout", type=float, default=0.0, help="fraction of the runs held out for early stopping, in [0, 1) (default 0: none)")
    p.add_argument("--learning-rate", type=float, default=0.05, help="Adam's step size on the log of the sigmas (default 0.05)")
    p.add_argument("--innovation-gate", type=float, default=None, help="EKF family with known association: leave out observations of mapped landmarks whose squared Mahalanobis innovation exceeds this (2 dof; e.g. 13.82, the 99.9 %% quantile; default: use every observation)")
    p.add_argument("--out", required=True, help="output directory for tuned.json and tuning.png, created if missing (required)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (default: shown)")
    _add_dtype_option(p)
    p.set_defaults(func=cmd_tune, out_kind="directory")

    p = sub.add_parser("bounds", help="guaranteed SLAM accuracy without a compass: closed-form bounds on the map and pose covariance")
    p.add_argument("--landmarks", type=int, default=None, help="number of landmarks N, at least 2 (required unless --scenario gives it)")
    for name, (flag, unit, meaning) in BOUND_INPUTS.items():
        extra = "; or --scenario" if name == "min_separation" else ""
        p.add_argument(flag, dest=name, type=float, default=None, help=f"{meaning} [{unit}] (required unless --scenario gives it{extra}; default: the scenario's)")
    p.add_argument("--scenario", default=None, help=f"take every number from this scenario, {scenarios}; options given override them (default: none)")
    p.add_argument("--json", action="store_true", help="print one JSON object with the inputs and the bounds (default: a table)")
    p.add_argument("--plot", default=None, help="also write a PNG of the bounds against N (2-40) to this file, refused if it exists unless --force (default: none)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --plot file (default: refuse)")
    p.set_defaults(func=cmd_bounds, dtype=None)

    try:
        from jaxslam.bench import add_bench_arguments
    except ImportError:
        add_bench_arguments = None
    if add_bench_arguments is not None:
        p = sub.add_parser("bench", help="time a filter against its NumPy reference")
        add_bench_arguments(p)
        p.set_defaults(func=cmd_bench, dtype=None)  # its --dtype, told apart from the deprecated --f32
    return parser


def _check_creatable(path: str) -> None:
    """ValueError unless `path` can be created: its nearest existing ancestor is a writable directory."""
    parent = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise ValueError(f"cannot create {path}: {parent} is a file, not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"cannot create {path}: {parent} is not writable")


def _check_output(path: str, kind: str, force: bool = False, flag: str = "--out") -> None:
    """Refuse (ValueError) an --out (or the option `flag`) that cannot take the command's output, before
    any work: kind "directory" (results inside it; created if missing) or "file" (an existing
    one is kept unless `force`)."""
    if not path:
        raise ValueError(f"{flag} is empty")
    if kind == "directory":
        if os.path.isdir(path):
            if not os.access(path, os.W_OK | os.X_OK):
                raise ValueError(f"{flag} {path}: the directory is not writable")
            return
        if os.path.exists(path):
            raise ValueError(f"{flag} {path} is a file; give a directory (new or existing) for the results")
    else:
        if os.path.isdir(path):
            raise ValueError(f"{flag} {path} is a directory; give a file name, e.g. {os.path.join(path, 'data.npz')}")
        if os.path.exists(path) and not force:
            raise ValueError(f"{flag} {path} exists; give --force to overwrite it")
    _check_creatable(path)


def _precision(args) -> str:
    """The command's precision: --dtype, or f32 with the deprecated --f32, else f64."""
    if args.f32:
        if args.dtype == "f64":
            raise ValueError("--f32 and --dtype f64 contradict each other")
        print("jaxslam: --f32 is deprecated; give --dtype f32 after the command", file=sys.stderr)
        return "f32"
    return args.dtype or "f64"


@contextlib.contextmanager
def _precision_and_warnings(command: str, dtype: str):
    """JAX in the precision `dtype` (the previous setting restored afterwards),
    and warnings printed as one line each: "jaxslam COMMAND: warning: ..."."""
    x64 = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", dtype == "f64")
    try:
        with warnings.catch_warnings():
            warnings.showwarning = lambda message, *_, **__: print(f"jaxslam {command}: warning: {message}", file=sys.stderr)
            yield
    finally:
        jax.config.update("jax_enable_x64", x64)


def _message(err: Exception) -> str:
    """One line for an error: an OSError as "STRERROR: FILENAME"."""
    if isinstance(err, OSError) and err.strerror and err.filename:
        return f"{err.strerror}: {err.filename}"
    return str(err)


def main(argv: list[str] | None = None) -> int:
    """Run the command in `argv` (default sys.argv[1:]); a bad input is a one-line error with exit status 2."""
    args = build_parser().parse_args(argv)
    try:
        args.dtype = _precision(args)
        if hasattr(args, "out_kind"):
            _check_output(args.out, args.out_kind, getattr(args, "force", False))
        if hasattr(args, "coordinator"):
            announce = lambda line: print(f"jaxslam {args.command}: {line}", file=sys.stderr)  # noqa: E731
            args.group = join(args.coordinator, args.num_processes, args.process_id, detect=args.distributed, timeout_s=args.coordinator_timeout, announce=announce)
        with _precision_and_warnings(args.command, args.dtype):
            args.func(args)
    except (ValueError, OSError) as err:
        print(f"jaxslam {args.command}: error: {_message(err)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
