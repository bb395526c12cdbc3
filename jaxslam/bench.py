"""`jaxslam bench`: time a batched filter against its NumPy reference, in one process.

`bench(name, runs, steps, ...)` times any filter of the registry whose
family declares a `BenchSetup` (`jaxslam.filters.base`): it simulates R runs
of the family's scenario (outside the timer; EKF-SLAM and FastSLAM: `bench`;
RB-PHD-SLAM and MH-FastSLAM: the cluttered `bench`, `jaxslam.sim.cluttered_bench`),
makes a first call on one dispatch of runs (`compile_s`: compilation plus
that first chunk; every later dispatch reuses the program), then times the
filtering of all R runs (`wall_s`): filtering only, per-step outputs are the
pose mean and covariance. Particle filters get one key per run. The NumPy
reference the family declares (`jaxslam.baselines`, one run at a time, BLAS
limited to one thread, which is its fastest setting for these small
matrices) filters the first `numpy_runs` runs of the same data;
`speedup_vs_numpy` is the ratio of the per step-and-run times. Filter
options on top of the bench's (`options`; `--proposal` for rbphd) go to the
filter and its reference alike.
`peak_rss_mb` is the process's peak resident memory.
"""

from __future__ import annotations

import argparse
import functools
import json
import resource
import time
from collections.abc import Sequence
from typing import NamedTuple

import jax
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PyTree, UInt32
from threadpoolctl import threadpool_limits

from jaxslam.batching import map_runs
from jaxslam.filters.base import Filter, run
from jaxslam.filters.registry import FILTERS, family, make_filter, option_for, scenario_options
from jaxslam.sim import observation_slots, simulate
from jaxslam.types import Gaussian, Observations, Scenario, SimData

DTYPES = {"f64": np.float64, "f32": np.float32}
BENCH_KEYS = (
    "filter",
    "compile_s",
    "wall_s",
    "us_per_step_run",
    "numpy_us_per_step_run",
    "speedup_vs_numpy",
    "runs",
    "steps",
    "landmarks",
    "dtype",
    "devices",
    "peak_rss_mb",
)
"""The keys of every bench result; particle filters add "particles"."""
DEFAULT_CHUNK = 50
DEFAULT_PARTICLES = 100
BENCHED = tuple(name for name, fam in FILTERS.items() if fam.bench is not None)
"""The filters `jaxslam bench` times."""


def _pose_track(filt: Filter, params, prior: Gaussian, controls, observations: Observations, key_data):
    """Pose means (T, D) and covariances (T, D, D) of one run; key_data: raw key (uint32) of the run (unused by a filter without keys)."""
    key = jax.random.wrap_key_data(key_data) if filt.uses_key else None
    core = run(filt, params, prior, controls, observations, key)[1].core
    return core.pose_mean, core.pose_cov


@functools.lru_cache(maxsize=16)
def _pose_track_fn(filt: Filter):
    """One function object per filter, so that `map_runs` reuses its compiled program."""
    return functools.partial(_pose_track, filt)


def filter_runs(
    filt: Filter,
    params: PyTree,
    priors: Gaussian,
    controls: Float[ArrayLike, "R T m"],
    observations: Observations,
    keys: UInt32[ArrayLike, "R 2"] | None = None,
    chunk: int = DEFAULT_CHUNK,
    devices: Sequence[jax.Device] | None = None,
) -> tuple[Float[Array, "R T D"], Float[Array, "R T D D"]]:
    """The filter on R runs with `map_runs`: priors with means (R, D) and covs
    (D, D) (shared) or (R, D, D), controls (R, T, m), observations with
    leading axes (R, T), keys (R, 2) uint32 raw keys (None: zeros, for a filter
    without keys). params are inputs of the compiled program (changing them
    does not recompile). devices: where the runs are sharded (default
    `jax.local_devices()`, see `map_runs`).

    Returns (pose_mean (R, T, D), pose_cov (R, T, D, D)).
    """
    runs = np.shape(priors.mean)[0]
    per_run = lambda a: np.broadcast_to(np.asarray(a), (runs,) + np.shape(a))  # noqa: E731
    prior_covs = priors.cov if np.ndim(priors.cov) == 3 else per_run(priors.cov)
    keys = np.zeros((runs, 2), np.uint32) if keys is None else keys
    batched_params = jax.tree.map(per_run, params)
    return map_runs(_pose_track_fn(filt), batched_params, Gaussian(priors.mean, prior_covs), controls, observations, keys, chunk=chunk, devices=devices)


def single_threaded_blas() -> threadpool_limits:
    """A context that limits every loaded BLAS library to one thread (threadpoolctl; their setting is restored on exit).

    NumPy filtering one small run at a time gains nothing from BLAS threads:
    they only add synchronisation, badly so on a busy machine.
    """
    return threadpool_limits(limits=1, user_api="blas")


def _simulate_in_chunks(scenario, runs: int, key, chunk: int = 100) -> SimData:
    """`simulate` in chunks of runs (the same data, chunking does not change a run; less peak memory)."""
    parts = [simulate(scenario, min(chunk, runs - first), key, first_run=first) for first in range(0, runs, chunk)]
    return SimData(*(None if parts[0][i] is None else np.concatenate([p[i] for p in parts]) for i in range(len(parts[0]) - 1)), parts[0].dt)


def _check_positive(name: str, value) -> int:
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


class BenchProblem(NamedTuple):
    """What `bench` filters: the filter, its params, the scenario and R simulated runs."""

    filt: Filter
    params: PyTree
    scenario: Scenario
    data: SimData


def _check_sizes(name: str, runs, steps, landmarks, particles):
    """(family's BenchSetup, runs, steps, landmarks, particles) checked (a ValueError names the bad one)."""
    setup = family(name).bench
    if setup is None:
        raise ValueError(f"filter {name!r} has no benchmark; benchmarked: {', '.join(BENCHED)}")
    return (setup,) + tuple(_check_positive(k, v) for k, v in (("runs", runs), ("steps", steps), ("landmarks", landmarks), ("particles", particles)))


def _make_problem(name: str, setup, runs: int, steps: int, landmarks: int, particles: int, seed: int, options: dict | None = None) -> BenchProblem:
    scenario = setup.scenario(steps, landmarks)
    sensing = {"detection_prob": scenario.detection_prob, "clutter_rate": scenario.clutter_rate, "gates": scenario.gates}
    options = {**scenario_options(name, sensing), **setup.options(particles, landmarks), **(options or {})}
    filt, params = make_filter(name, scenario.motion, scenario.sensor, setup.capacity(landmarks), scenario.dt, scenario.control_cov, scenario.meas_cov, slots=observation_slots(scenario), **options)
    return BenchProblem(filt, params, scenario, _simulate_in_chunks(scenario, runs, jax.random.key(seed)))


def bench_problem(name: str, runs: int, steps: int, landmarks: int = 20, particles: int = DEFAULT_PARTICLES, seed: int = 0) -> BenchProblem:
    """The filter `name` as `bench` builds it (particles: N of a particle filter, ignored otherwise) and R runs of T steps
    of its family's bench scenario with L landmarks, simulated from `seed`."""
    setup, runs, steps, landmarks, particles = _check_sizes(name, runs, steps, landmarks, particles)
    return _make_problem(name, setup, runs, steps, landmarks, particles, seed)


def bench(
    name: str,
    runs: int,
    steps: int,
    landmarks: int = 20,
    dtype: str = "f64",
    particles: int = DEFAULT_PARTICLES,
    numpy_runs: int | None = None,
    chunk: int | None = None,
    seed: int = 0,
    options: dict | None = None,
) -> dict:
    """Time filter `name` on R runs of T steps with L landmarks against its NumPy reference (module docstring).

    dtype: "f64" or "f32" (the whole filter in that precision; the NumPy
    reference is float64); particles: N of a particle filter (ignored
    otherwise); numpy_runs: runs given to the reference (default: the
    family's, at most R); chunk: runs vmapped together (default 50);
    options: filter options on top of the bench's (e.g. {"proposal":
    "measurement"} for rbphd), given to the filter and its reference.
    Returns a dict with the keys of `BENCH_KEYS` (and "particles" for a particle filter).
    """
    setup, runs, steps, landmarks, particles = _check_sizes(name, runs, steps, landmarks, particles)
    _check_dtype(dtype)
    numpy_runs = min(runs, setup.numpy_runs) if numpy_runs is None else _check_positive("numpy_runs", numpy_runs)
    if numpy_runs > runs:
        raise ValueError(f"numpy_runs ({numpy_runs}) cannot exceed runs ({runs})")
    chunk = DEFAULT_CHUNK if chunk is None else _check_positive("chunk", chunk)
    check_x64()

    problem = _make_problem(name, setup, runs, steps, landmarks, particles, seed, options)
    timing = time_filter(problem, dtype, chunk, seed)

    with single_threaded_blas():
        t0 = time.perf_counter()
        setup.reference(problem.filt, problem.params, problem.data, problem.scenario.initial_cov, numpy_runs, seed)
        numpy_s = time.perf_counter() - t0

    us = timing.wall_s / (runs * steps) * 1e6
    numpy_us = numpy_s / (numpy_runs * steps) * 1e6
    result = {
        "filter": name,
        "compile_s": timing.compile_s,
        "wall_s": timing.wall_s,
        "us_per_step_run": us,
        "numpy_us_per_step_run": numpy_us,
        "speedup_vs_numpy": numpy_us / us,
        "runs": runs,
        "steps": steps,
        "landmarks": landmarks,
        "dtype": dtype,
        "devices": len(jax.local_devices()),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }
    if problem.filt.uses_key:
        result["particles"] = particles
    return result


def _check_dtype(dtype: str) -> None:
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {dtype!r}")


def check_x64() -> None:
    """A ValueError unless float64 is enabled (the simulation, the reference and an f64 filter need it)."""
    if not jax.config.jax_enable_x64:
        raise ValueError("bench needs float64 enabled (jax.config.update('jax_enable_x64', True)); dtype selects the filter's precision")


class FilterTiming(NamedTuple):
    """compile_s: the first dispatch (compilation and one chunk) [s]; wall_s: the filtering of every run [s];
    platforms: the platforms ("cpu", "gpu") of the devices holding the outputs."""

    compile_s: float
    wall_s: float
    platforms: tuple[str, ...]


def time_filter(problem: BenchProblem, dtype: str = "f64", chunk: int = DEFAULT_CHUNK, seed: int = 0, devices: Sequence[jax.Device] | None = None) -> FilterTiming:
    """Time the filter of `problem` on all its runs in precision `dtype` (one key per run from `seed` + 1), the runs
    sharded over `devices` (default `jax.local_devices()`; their data is placed there): the first dispatch, then every run."""
    _check_dtype(dtype)
    filt, params, scenario, data = problem
    real = DTYPES[dtype]
    runs = data.runs
    devices = tuple(jax.local_devices() if devices is None else devices)
    params = jax.tree.map(lambda a: np.asarray(a, real), params)
    priors = Gaussian(data.initial_pose.astype(real, copy=False), scenario.initial_cov.astype(real))
    controls = data.controls.astype(real, copy=False)
    observations = Observations(data.z.astype(real, copy=False), data.valid, data.label.astype(np.int32, copy=False))
    keys = np.asarray(jax.random.key_data(jax.random.split(jax.random.key(seed + 1), runs))) if filt.uses_key else None

    def filter_first(count):
        first = lambda a: None if a is None else a[:count]  # noqa: E731
        return jax.block_until_ready(filter_runs(filt, params, Gaussian(first(priors.mean), priors.cov), first(controls), jax.tree.map(first, observations), first(keys), chunk, devices))

    t0 = time.perf_counter()
    filter_first(min(runs, chunk * len(devices)))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    mean, _ = filter_first(runs)
    wall_s = time.perf_counter() - t0
    return FilterTiming(compile_s, wall_s, tuple(sorted({d.platform for d in mean.devices()})))


def add_bench_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `jaxslam bench FILTER`: --runs, --steps, --landmarks, --particles, --dtype, --chunk, --numpy-runs, --json."""
    parser.add_argument("filter", choices=BENCHED, help="the filter to time (mhfastslam and rbphd on the cluttered bench)")
    parser.add_argument("--runs", type=int, required=True, help="Monte-Carlo runs R (required)")
    parser.add_argument("--steps", type=int, required=True, help="steps T per run, 0.1 s each (required)")
    parser.add_argument("--landmarks", type=int, default=20, help="landmarks L of the bench scenario (default 20)")
    parser.add_argument("--particles", type=int, default=DEFAULT_PARTICLES, help=f"particles N of the particle filters (default {DEFAULT_PARTICLES})")
    parser.add_argument("--dtype", choices=sorted(DTYPES), default="f64", help="precision of the filter (default f64)")
    parser.add_argument("--chunk", type=int, default=None, help=f"runs vmapped together (default {DEFAULT_CHUNK})")
    parser.add_argument("--numpy-runs", type=int, default=None, help="runs given to the NumPy reference (default min(R, 10); particle filters: min(R, 2))")
    parser.add_argument("--proposal", choices=option_for("rbphd", "proposal").choices, default=None, help="rbphd: the pose proposal, motion (default) or measurement (PHD-SLAM 3.0's importance density)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table (default: the table)")


def run_bench_command(args: argparse.Namespace) -> dict:
    """Run `jaxslam bench` from parsed arguments; prints a table (or JSON with --json) and returns the result."""
    jax.config.update("jax_enable_x64", True)  # the reference and the f64 filter need it; --dtype sets the filter's precision
    options = None if args.proposal is None else {"proposal": args.proposal}
    result = bench(args.filter, args.runs, args.steps, args.landmarks, args.dtype, args.particles, args.numpy_runs, args.chunk, options=options)
    print(json.dumps(result) if args.json else format_table(result))
    return result


def format_table(result: dict) -> str:
    """The bench result as a small human-readable table."""
    name = f"{result['filter']}, {result['particles']} particles" if "particles" in result else result["filter"]
    numpy_us, speedup = result["numpy_us_per_step_run"], result["speedup_vs_numpy"]
    rows = [
        ("filter", f"{name}, {result['runs']} runs x {result['steps']} steps, {result['landmarks']} landmarks, {result['dtype']}, {result['devices']} device(s)"),
        ("compile (first call)", f"{result['compile_s']:.2f} s"),
        ("filtering", f"{result['wall_s']:.3f} s"),
        ("JAX", f"{result['us_per_step_run']:.2f} us per step and run"),
        ("NumPy reference", "none" if numpy_us is None else f"{numpy_us:.2f} us per step and run"),
        ("speedup vs NumPy", "n/a" if speedup is None else f"{speedup:.1f}x"),
        ("peak memory", f"{result['peak_rss_mb']:.0f} MB"),
    ]
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)
