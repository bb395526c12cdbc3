"""`jaxslam bench`: time a batched filter against its NumPy reference, in one process.

`bench_ekf` simulates R runs of the `bench` scenario (outside the timer),
makes a first call on one dispatch of runs (`compile_s`: compilation plus
that first chunk; every later dispatch reuses the program), then times the
filtering of all R runs (`wall_s`): filtering only, per-step outputs are the
pose mean and covariance. The NumPy reference
(`jaxslam.baselines.numpy_ekf`, one run at a time, BLAS limited to one thread,
which is its fastest setting for these small matrices) filters the first
`numpy_runs` runs of the same data; `speedup_vs_numpy` is the ratio of the
per step-and-run times. `peak_rss_mb` is the process's peak resident memory.

`bench_fastslam` does the same for FastSLAM 1.0 or 2.0 with N particles and
known association (one key per run; the reference
`jaxslam.baselines.numpy_fastslam` draws its noise from NumPy), and adds
the keys "filter" and "particles".

`bench_rbphd` (RB-PHD-SLAM) and `bench_mhfastslam` (MH-FastSLAM) filter a
cluttered `bench`: detection probability 0.95 and Poisson clutter of mean 2
points per scan, uniform over the field of view. The scenario keeps the K = 8
nearest detections per scan and gives clutter only the slots the detections
leave free, so a scan holds at most 8 measurements. Both ignore the labels
(no known association). Their references are
`jaxslam.baselines.numpy_rbphd` and `jaxslam.baselines.numpy_mhfastslam`.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import functools
import json
import resource
import time

import jax
import numpy as np

from jaxslam.baselines import numpy_ekf, numpy_fastslam, numpy_mhfastslam, numpy_rbphd
from jaxslam.batching import map_runs
from jaxslam.filters import ekf, fastslam, mh_fastslam, rbphd
from jaxslam.sim import SimData, get_scenario, simulate
from jaxslam.types import Gaussian, Observations

DTYPES = {"f64": np.float64, "f32": np.float32}
BENCH_KEYS = (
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
DEFAULT_CHUNK = 50
FASTSLAM_VERSIONS = {"fastslam1": 1, "fastslam2": 2}
FASTSLAM_BENCH_KEYS = BENCH_KEYS + ("filter", "particles")
CLUTTERED_FILTERS = ("mhfastslam", "rbphd")
CLUTTER_DETECTION_PROB = 0.95
CLUTTER_RATE = 2.0
"""Mean clutter points per scan of the cluttered `bench` (see the module docstring)."""
RBPHD_BIRTH_WEIGHT = 0.01
HYPOTHESES_PER_PARTICLE = 10
"""MH-FastSLAM keeps M = 10 N hypotheses per scan by default."""


def _ekf_pose_track(config, params, prior, controls, observations):
    """Pose means (T, D) and covariances (T, D, D) of one EKF-SLAM run."""
    _, out = ekf.run(params, prior, controls, observations, config=config)
    return out.pose_mean, out.pose_cov


@functools.lru_cache(maxsize=16)
def _pose_track_fn(config: ekf.EKFConfig):
    """One function object per config, so that `map_runs` reuses its compiled program."""
    return functools.partial(_ekf_pose_track, config)


def filter_runs(params: ekf.EKFParams, priors: Gaussian, controls, observations: Observations, config: ekf.EKFConfig, chunk: int = DEFAULT_CHUNK):
    """EKF-SLAM on R runs with `map_runs`: priors with means (R, D) and covs
    (D, D) (shared) or (R, D, D), controls (R, T, m), observations with
    leading axes (R, T). params are inputs of the compiled program (changing
    them does not recompile).

    Returns (pose_mean (R, T, D), pose_cov (R, T, D, D)).
    """
    runs = np.shape(priors.mean)[0]
    per_run = lambda a: np.broadcast_to(np.asarray(a), (runs,) + np.shape(a))  # noqa: E731
    prior_covs = priors.cov if np.ndim(priors.cov) == 3 else per_run(priors.cov)
    batched_params = jax.tree.map(per_run, params)
    return map_runs(_pose_track_fn(config), batched_params, Gaussian(priors.mean, prior_covs), controls, observations, chunk=chunk)


def openblas_thread_controls() -> list:
    """(get, set) thread-count functions of every OpenBLAS library loaded in this process.

    Found through /proc/self/maps (empty where that or the OpenBLAS thread
    controls are missing).
    """
    try:
        with open("/proc/self/maps") as maps:
            paths = sorted({line.split()[-1] for line in maps if "openblas" in line.lower() and ".so" in line})
    except OSError:
        return []
    controls = []
    for path in paths:
        lib = ctypes.CDLL(path)
        for suffix in ("64_", ""):
            get = getattr(lib, f"scipy_openblas_get_num_threads{suffix}", None) or getattr(lib, f"openblas_get_num_threads{suffix}", None)
            set_ = getattr(lib, f"scipy_openblas_set_num_threads{suffix}", None) or getattr(lib, f"openblas_set_num_threads{suffix}", None)
            if get is not None and set_ is not None:
                controls.append((get, set_))
                break
    return controls


@contextlib.contextmanager
def single_threaded_blas():
    """Limit the loaded OpenBLAS libraries to one thread for the duration (then restore their setting).

    NumPy filtering one small run at a time gains nothing from BLAS threads:
    they only add synchronisation, badly so on a busy machine.
    """
    saved = [(set_, get()) for get, set_ in openblas_thread_controls()]
    for set_, _ in saved:
        set_(1)
    try:
        yield
    finally:
        for set_, threads in saved:
            set_(threads)


def _simulate_in_chunks(scenario, runs: int, key, chunk: int = 100) -> SimData:
    """`simulate` in chunks of runs (the same data, chunking does not change a run; less peak memory)."""
    parts = [simulate(scenario, min(chunk, runs - first), key, first_run=first) for first in range(0, runs, chunk)]
    return SimData(*(None if parts[0][i] is None else np.concatenate([p[i] for p in parts]) for i in range(len(parts[0]) - 1)), parts[0].dt)


def _check_positive(name: str, value) -> int:
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _result(compile_s, wall_s, numpy_s, runs, numpy_runs, steps, landmarks, dtype) -> dict:
    """The benchmark keys (BENCH_KEYS) from the measured times [s]; numpy_s None: no reference (its keys are None)."""
    us = wall_s / (runs * steps) * 1e6
    numpy_us = None if numpy_s is None else numpy_s / (numpy_runs * steps) * 1e6
    return {
        "compile_s": compile_s,
        "wall_s": wall_s,
        "us_per_step_run": us,
        "numpy_us_per_step_run": numpy_us,
        "speedup_vs_numpy": None if numpy_us is None else numpy_us / us,
        "runs": runs,
        "steps": steps,
        "landmarks": landmarks,
        "dtype": dtype,
        "devices": len(jax.local_devices()),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def bench_ekf(runs: int, steps: int, landmarks: int = 20, dtype: str = "f64", numpy_runs: int | None = None, chunk: int | None = None, seed: int = 0) -> dict:
    """Time EKF-SLAM on R runs of T steps of `bench` with L landmarks (see the module docstring).

    dtype: "f64" or "f32" (the whole filter in that precision; the NumPy
    reference is float64). numpy_runs: runs given to the reference (default
    min(runs, 10)). chunk: runs vmapped together (default 50).
    Returns a dict with the keys of `BENCH_KEYS`.
    """
    runs, steps, landmarks = _check_positive("runs", runs), _check_positive("steps", steps), _check_positive("landmarks", landmarks)
    if landmarks < 2:
        raise ValueError(f"the bench scenario needs at least 2 landmarks, got {landmarks}")
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {dtype!r}")
    numpy_runs = min(runs, 10) if numpy_runs is None else _check_positive("numpy_runs", numpy_runs)
    if numpy_runs > runs:
        raise ValueError(f"numpy_runs ({numpy_runs}) cannot exceed runs ({runs})")
    chunk = DEFAULT_CHUNK if chunk is None else _check_positive("chunk", chunk)
    if not jax.config.jax_enable_x64:
        raise ValueError("bench_ekf needs float64 enabled (jax.config.update('jax_enable_x64', True)); dtype selects the filter's precision")

    scenario = get_scenario("bench", steps=steps, num_landmarks=landmarks)
    data = _simulate_in_chunks(scenario, runs, jax.random.key(seed))
    real = DTYPES[dtype]
    config = ekf.EKFConfig(scenario.motion, scenario.sensor, num_landmarks=landmarks, dt=scenario.dt, landmark_outputs=False)
    params = ekf.EKFParams(scenario.control_cov.astype(real), scenario.meas_cov.astype(real))
    priors = Gaussian(data.initial_pose.astype(real, copy=False), scenario.initial_cov.astype(real))
    controls = data.controls.astype(real, copy=False)
    observations = Observations(data.z.astype(real, copy=False), data.valid, data.label.astype(np.int32, copy=False))

    def filter_first(count):
        first = lambda a: a[:count]  # noqa: E731
        runs_in = jax.tree.map(first, (priors.mean, controls, observations))
        return jax.block_until_ready(filter_runs(params, Gaussian(runs_in[0], priors.cov), runs_in[1], runs_in[2], config, chunk))

    t0 = time.perf_counter()
    filter_first(min(runs, chunk * len(jax.local_devices())))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    filter_first(runs)
    wall_s = time.perf_counter() - t0

    with single_threaded_blas():
        t0 = time.perf_counter()
        numpy_ekf.filter_runs(
            data.controls[:numpy_runs], data.z[:numpy_runs], data.valid[:numpy_runs], data.label[:numpy_runs], data.initial_pose[:numpy_runs],
            scenario.initial_cov, scenario.control_cov, scenario.meas_cov,
            motion=scenario.motion, sensor=scenario.sensor, num_landmarks=landmarks, dt=scenario.dt,
        )  # fmt: skip
        numpy_s = time.perf_counter() - t0

    return _result(compile_s, wall_s, numpy_s, runs, numpy_runs, steps, landmarks, dtype)


def _particle_pose_track(run, config, params, prior, controls, observations, key_data):
    """Pose means (T, D) and covariances (T, D, D) of one particle-filter run; key_data: raw key (uint32) of the run."""
    _, out = run(params, prior, controls, observations, jax.random.wrap_key_data(key_data), config=config)
    return out.pose_mean, out.pose_cov


@functools.lru_cache(maxsize=16)
def _particle_track_fn(run, config):
    """One function object per (filter, config), so that `map_runs` reuses its compiled program."""
    return functools.partial(_particle_pose_track, run, config)


def _check_particle_bench(particles, runs, steps, landmarks, dtype, chunk, caller: str):
    """Checked (particles, runs, steps, landmarks, chunk) of a particle-filter bench."""
    particles = _check_positive("particles", particles)
    runs, steps, landmarks = _check_positive("runs", runs), _check_positive("steps", steps), _check_positive("landmarks", landmarks)
    if landmarks < 2:
        raise ValueError(f"the bench scenario needs at least 2 landmarks, got {landmarks}")
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {dtype!r}")
    chunk = DEFAULT_CHUNK if chunk is None else _check_positive("chunk", chunk)
    if not jax.config.jax_enable_x64:
        raise ValueError(f"{caller} needs float64 enabled (jax.config.update('jax_enable_x64', True)); dtype selects the filter's precision")
    return particles, runs, steps, landmarks, chunk


def _check_numpy_runs(numpy_runs, runs: int, default: int) -> int:
    """Runs given to the NumPy reference: min(runs, default) when None."""
    numpy_runs = min(runs, default) if numpy_runs is None else _check_positive("numpy_runs", numpy_runs)
    if numpy_runs > runs:
        raise ValueError(f"numpy_runs ({numpy_runs}) cannot exceed runs ({runs})")
    return numpy_runs


def _time_particle_filter(run, config, params, scenario, data: SimData, dtype: str, chunk: int, seed: int):
    """(compile_s, wall_s) of a particle filter `run` on all runs of `data` (one key per run from `seed` + 1), as in `bench_ekf`."""
    runs, real = data.runs, DTYPES[dtype]
    params = jax.tree.map(lambda a: np.asarray(a, real), params)
    priors = Gaussian(data.initial_pose.astype(real, copy=False), np.broadcast_to(scenario.initial_cov.astype(real), (runs, 3, 3)))
    controls = data.controls.astype(real, copy=False)
    observations = Observations(data.z.astype(real, copy=False), data.valid, data.label.astype(np.int32, copy=False))
    keys = np.asarray(jax.random.key_data(jax.random.split(jax.random.key(seed + 1), runs)))
    batched_params = jax.tree.map(lambda a: np.broadcast_to(a, (runs,) + a.shape), params)
    track = _particle_track_fn(run, config)

    def filter_first(count):
        first = lambda a: a[:count]  # noqa: E731
        args = jax.tree.map(first, (batched_params, priors, controls, observations, keys))
        return jax.block_until_ready(map_runs(track, *args, chunk=chunk))

    t0 = time.perf_counter()
    filter_first(min(runs, chunk * len(jax.local_devices())))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    filter_first(runs)
    return compile_s, time.perf_counter() - t0


def bench_fastslam(name: str, particles: int, runs: int, steps: int, landmarks: int = 20, dtype: str = "f64", numpy_runs: int | None = None, chunk: int | None = None, seed: int = 0) -> dict:
    """Time FastSLAM ("fastslam1" or "fastslam2", N = `particles`, known association) on R runs of T steps of `bench` with L landmarks.

    As `bench_ekf` (see the module docstring); numpy_runs defaults to
    min(runs, 2). Returns a dict with the keys of `FASTSLAM_BENCH_KEYS`
    (those of `BENCH_KEYS`, then "filter" and "particles").
    """
    if name not in FASTSLAM_VERSIONS:
        raise ValueError(f"unknown FastSLAM variant {name!r}; known: {', '.join(FASTSLAM_VERSIONS)}")
    particles, runs, steps, landmarks, chunk = _check_particle_bench(particles, runs, steps, landmarks, dtype, chunk, "bench_fastslam")
    numpy_runs = _check_numpy_runs(numpy_runs, runs, 2)

    version = FASTSLAM_VERSIONS[name]
    scenario = get_scenario("bench", steps=steps, num_landmarks=landmarks)
    data = _simulate_in_chunks(scenario, runs, jax.random.key(seed))
    config = fastslam.FastSLAMConfig(scenario.motion, scenario.sensor, landmarks, float(scenario.dt), num_particles=particles, version=version)
    params = fastslam.FastSLAMParams(scenario.control_cov, scenario.meas_cov)
    compile_s, wall_s = _time_particle_filter(fastslam.run, config, params, scenario, data, dtype, chunk, seed)

    with single_threaded_blas():
        t0 = time.perf_counter()
        numpy_fastslam.filter_runs(
            data.controls[:numpy_runs], data.z[:numpy_runs], data.valid[:numpy_runs], data.label[:numpy_runs], data.initial_pose[:numpy_runs],
            scenario.initial_cov, scenario.control_cov, scenario.meas_cov, version=version, num_particles=particles,
            motion=scenario.motion, sensor=scenario.sensor, num_landmarks=landmarks, dt=scenario.dt, seed=seed,
        )  # fmt: skip
        numpy_s = time.perf_counter() - t0

    return {
        **_result(compile_s, wall_s, numpy_s, runs, numpy_runs, steps, landmarks, dtype),
        "filter": name,
        "particles": particles,
    }


@functools.lru_cache(maxsize=8)
def cluttered_bench(steps: int, landmarks: int = 20):
    """The cluttered `bench` of `bench_rbphd` and `bench_mhfastslam`: P_D = 0.95, clutter rate 2 per scan (K = 8 nearest measurements kept).

    One object per (steps, landmarks), so that the simulator's compiled program is reused.
    """
    return dataclasses.replace(get_scenario("bench", steps=steps, num_landmarks=landmarks), detection_prob=CLUTTER_DETECTION_PROB, clutter_rate=CLUTTER_RATE)


def bench_rbphd(particles: int, runs: int, steps: int, landmarks: int = 20, dtype: str = "f64", numpy_runs: int | None = None, chunk: int | None = None, seed: int = 0) -> dict:
    """Time RB-PHD-SLAM (N = `particles`) on R runs of T steps of the cluttered `bench` with L landmarks (`cluttered_bench`).

    The filter knows the scenario's P_D and clutter rate; mixture capacity
    C = 2 L, birth weight 0.01, the other options
    `RBPHDConfig`'s defaults. The reference is `jaxslam.baselines.numpy_rbphd`
    (noise from NumPy); otherwise as `bench_fastslam` (numpy_runs defaults to
    min(runs, 2)). Returns a dict with the keys of `FASTSLAM_BENCH_KEYS`.
    """
    particles, runs, steps, landmarks, chunk = _check_particle_bench(particles, runs, steps, landmarks, dtype, chunk, "bench_rbphd")
    numpy_runs = _check_numpy_runs(numpy_runs, runs, 2)
    scenario = cluttered_bench(steps, landmarks)
    config = rbphd.RBPHDConfig(scenario.motion, scenario.sensor, float(scenario.dt), num_particles=particles, capacity=2 * landmarks)
    params = rbphd.make_params(scenario.control_cov, scenario.meas_cov, scenario.detection_prob, scenario.clutter_rate, RBPHD_BIRTH_WEIGHT, config)
    data = _simulate_in_chunks(scenario, runs, jax.random.key(seed))
    compile_s, wall_s = _time_particle_filter(rbphd.run, config, params, scenario, data, dtype, chunk, seed)

    with single_threaded_blas():
        t0 = time.perf_counter()
        numpy_rbphd.filter_runs(
            data.controls[:numpy_runs], data.z[:numpy_runs], data.valid[:numpy_runs], data.initial_pose[:numpy_runs],
            scenario.initial_cov, scenario.control_cov, scenario.meas_cov,
            detection_prob=scenario.detection_prob, clutter_rate=scenario.clutter_rate, birth_weight=RBPHD_BIRTH_WEIGHT, num_particles=particles,
            motion=scenario.motion, sensor=scenario.sensor, dt=scenario.dt, capacity=config.capacity, prune_threshold=config.prune_threshold,
            merge_threshold=config.merge_threshold, ess_threshold=config.ess_threshold, weighting=config.weighting, seed=seed,
        )  # fmt: skip
        numpy_s = time.perf_counter() - t0

    return {
        **_result(compile_s, wall_s, numpy_s, runs, numpy_runs, steps, landmarks, dtype),
        "filter": "rbphd",
        "particles": particles,
    }


def bench_mhfastslam(particles: int, runs: int, steps: int, landmarks: int = 20, dtype: str = "f64", chunk: int | None = None, seed: int = 0, max_hypotheses: int | None = None, numpy_runs: int | None = None) -> dict:
    """Time MH-FastSLAM (N = `particles`) on R runs of T steps of the cluttered `bench` with L landmarks (`cluttered_bench`).

    The filter knows the scenario's P_D and clutter rate; map capacity 2 L
    per particle, M = `max_hypotheses` (default 10 N) hypotheses per scan,
    the other options `MHFastSLAMConfig`'s defaults. The reference is
    `jaxslam.baselines.numpy_mhfastslam` (noise from NumPy); otherwise as
    `bench_fastslam` (numpy_runs defaults to min(runs, 2)). Returns a dict
    with the keys of `FASTSLAM_BENCH_KEYS`.
    """
    particles, runs, steps, landmarks, chunk = _check_particle_bench(particles, runs, steps, landmarks, dtype, chunk, "bench_mhfastslam")
    max_hypotheses = HYPOTHESES_PER_PARTICLE * particles if max_hypotheses is None else _check_positive("max_hypotheses", max_hypotheses)
    numpy_runs = _check_numpy_runs(numpy_runs, runs, 2)
    scenario = cluttered_bench(steps, landmarks)
    config = mh_fastslam.MHFastSLAMConfig(
        scenario.motion, scenario.sensor, 2 * landmarks, float(scenario.dt), num_particles=particles, max_hypotheses=max_hypotheses,
        detection_prob=scenario.detection_prob, clutter_rate=scenario.clutter_rate,
    )  # fmt: skip
    params = mh_fastslam.make_params(scenario.control_cov, scenario.meas_cov, config)
    data = _simulate_in_chunks(scenario, runs, jax.random.key(seed))
    compile_s, wall_s = _time_particle_filter(mh_fastslam.run, config, params, scenario, data, dtype, chunk, seed)

    with single_threaded_blas():
        t0 = time.perf_counter()
        numpy_mhfastslam.filter_runs(
            data.controls[:numpy_runs], data.z[:numpy_runs], data.valid[:numpy_runs], data.initial_pose[:numpy_runs],
            scenario.initial_cov, scenario.control_cov, scenario.meas_cov, num_particles=particles, seed=seed,
            motion=scenario.motion, sensor=scenario.sensor, num_landmarks=config.num_landmarks, dt=scenario.dt, max_hypotheses=max_hypotheses,
            gate_confidence=config.gate_confidence, detection_prob=scenario.detection_prob, clutter_rate=scenario.clutter_rate,
            max_misses=config.max_misses, min_seen=config.min_seen,
        )  # fmt: skip
        numpy_s = time.perf_counter() - t0

    return {
        **_result(compile_s, wall_s, numpy_s, runs, numpy_runs, steps, landmarks, dtype),
        "filter": "mhfastslam",
        "particles": particles,
    }


def add_bench_arguments(parser) -> None:
    """Options of `jaxslam bench FILTER`: --runs, --steps, --landmarks, --particles, --dtype, --chunk, --numpy-runs, --json."""
    parser.add_argument("filter", choices=["ekf", *FASTSLAM_VERSIONS, *CLUTTERED_FILTERS], help="the filter to time (mhfastslam and rbphd on the cluttered bench)")
    parser.add_argument("--runs", type=int, required=True, help="Monte-Carlo runs R (required)")
    parser.add_argument("--steps", type=int, required=True, help="steps T per run, 0.1 s each (required)")
    parser.add_argument("--landmarks", type=int, default=20, help="landmarks L of the bench scenario (default 20)")
    parser.add_argument("--particles", type=int, default=100, help="particles N of the particle filters (default 100)")
    parser.add_argument("--dtype", choices=sorted(DTYPES), default="f64", help="precision of the filter (default f64)")
    parser.add_argument("--chunk", type=int, default=None, help=f"runs vmapped together (default {DEFAULT_CHUNK})")
    parser.add_argument("--numpy-runs", type=int, default=None, help="runs given to the NumPy reference (default min(R, 10); particle filters: min(R, 2))")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table (default: the table)")


def run_bench_command(args) -> dict:
    """Run `jaxslam bench` from parsed arguments; prints a table (or JSON with --json) and returns the result."""
    jax.config.update("jax_enable_x64", True)  # the reference and the f64 filter need it; --dtype sets the filter's precision
    options = dict(landmarks=args.landmarks, dtype=args.dtype, chunk=args.chunk)
    particles = getattr(args, "particles", 100)
    if args.filter == "mhfastslam":
        result = bench_mhfastslam(particles, args.runs, args.steps, numpy_runs=args.numpy_runs, **options)
    elif args.filter == "rbphd":
        result = bench_rbphd(particles, args.runs, args.steps, numpy_runs=args.numpy_runs, **options)
    elif args.filter in FASTSLAM_VERSIONS:
        result = bench_fastslam(args.filter, particles, args.runs, args.steps, numpy_runs=args.numpy_runs, **options)
    else:
        result = bench_ekf(args.runs, args.steps, numpy_runs=args.numpy_runs, **options)
    print(json.dumps(result) if args.json else format_table(result))
    return result


def format_table(result: dict) -> str:
    """The bench result as a small human-readable table."""
    name = f"{result['filter']}, {result['particles']} particles" if "particles" in result else "EKF-SLAM"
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
