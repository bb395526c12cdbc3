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
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import json
import resource
import time

import jax
import numpy as np

from jaxslam.baselines import numpy_ekf, numpy_fastslam
from jaxslam.batching import map_runs
from jaxslam.filters import ekf, fastslam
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
    """The benchmark keys (BENCH_KEYS) from the measured times [s]."""
    us = wall_s / (runs * steps) * 1e6
    numpy_us = numpy_s / (numpy_runs * steps) * 1e6
    return {
        "compile_s": compile_s,
        "wall_s": wall_s,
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


def _fastslam_pose_track(config, params, prior, controls, observations, key_data):
    """Pose means (T, D) and covariances (T, D, D) of one FastSLAM run; key_data: raw key (uint32) of the run."""
    _, out = fastslam.run(params, prior, controls, observations, jax.random.wrap_key_data(key_data), config=config)
    return out.pose_mean, out.pose_cov


@functools.lru_cache(maxsize=16)
def _fastslam_track_fn(config: fastslam.FastSLAMConfig):
    """One function object per config, so that `map_runs` reuses its compiled program."""
    return functools.partial(_fastslam_pose_track, config)


def bench_fastslam(name: str, particles: int, runs: int, steps: int, landmarks: int = 20, dtype: str = "f64", numpy_runs: int | None = None, chunk: int | None = None, seed: int = 0) -> dict:
    """Time FastSLAM ("fastslam1" or "fastslam2", N = `particles`, known association) on R runs of T steps of `bench` with L landmarks.

    As `bench_ekf` (see the module docstring); numpy_runs defaults to
    min(runs, 2). Returns a dict with the keys of `FASTSLAM_BENCH_KEYS`
    (those of `BENCH_KEYS`, then "filter" and "particles").
    """
    if name not in FASTSLAM_VERSIONS:
        raise ValueError(f"unknown FastSLAM variant {name!r}; known: {', '.join(FASTSLAM_VERSIONS)}")
    particles = _check_positive("particles", particles)
    runs, steps, landmarks = _check_positive("runs", runs), _check_positive("steps", steps), _check_positive("landmarks", landmarks)
    if landmarks < 2:
        raise ValueError(f"the bench scenario needs at least 2 landmarks, got {landmarks}")
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {dtype!r}")
    numpy_runs = min(runs, 2) if numpy_runs is None else _check_positive("numpy_runs", numpy_runs)
    if numpy_runs > runs:
        raise ValueError(f"numpy_runs ({numpy_runs}) cannot exceed runs ({runs})")
    chunk = DEFAULT_CHUNK if chunk is None else _check_positive("chunk", chunk)
    if not jax.config.jax_enable_x64:
        raise ValueError("bench_fastslam needs float64 enabled (jax.config.update('jax_enable_x64', True)); dtype selects the filter's precision")

    version = FASTSLAM_VERSIONS[name]
    scenario = get_scenario("bench", steps=steps, num_landmarks=landmarks)
    data = _simulate_in_chunks(scenario, runs, jax.random.key(seed))
    real = DTYPES[dtype]
    config = fastslam.FastSLAMConfig(scenario.motion, scenario.sensor, landmarks, float(scenario.dt), num_particles=particles, version=version)
    params = fastslam.FastSLAMParams(scenario.control_cov.astype(real), scenario.meas_cov.astype(real))
    priors = Gaussian(data.initial_pose.astype(real, copy=False), np.broadcast_to(scenario.initial_cov.astype(real), (runs, 3, 3)))
    controls = data.controls.astype(real, copy=False)
    observations = Observations(data.z.astype(real, copy=False), data.valid, data.label.astype(np.int32, copy=False))
    keys = np.asarray(jax.random.key_data(jax.random.split(jax.random.key(seed + 1), runs)))
    batched_params = jax.tree.map(lambda a: np.broadcast_to(a, (runs,) + a.shape), params)

    def filter_first(count):
        first = lambda a: a[:count]  # noqa: E731
        args = jax.tree.map(first, (batched_params, priors, controls, observations, keys))
        return jax.block_until_ready(map_runs(_fastslam_track_fn(config), *args, chunk=chunk))

    t0 = time.perf_counter()
    filter_first(min(runs, chunk * len(jax.local_devices())))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    filter_first(runs)
    wall_s = time.perf_counter() - t0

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


def add_bench_arguments(parser) -> None:
    """Options of `jaxslam bench FILTER`: --runs, --steps, --landmarks, --particles, --dtype, --chunk, --numpy-runs, --json."""
    parser.add_argument("filter", choices=["ekf", *FASTSLAM_VERSIONS], help="the filter to time")
    parser.add_argument("--runs", type=int, required=True, help="Monte-Carlo runs R")
    parser.add_argument("--steps", type=int, required=True, help="steps T per run")
    parser.add_argument("--landmarks", type=int, default=20, help="landmarks L of the bench scenario (default 20)")
    parser.add_argument("--particles", type=int, default=100, help="particles N of FastSLAM (default 100)")
    parser.add_argument("--dtype", choices=sorted(DTYPES), default="f64", help="precision of the filter (default f64)")
    parser.add_argument("--chunk", type=int, default=None, help=f"runs vmapped together (default {DEFAULT_CHUNK})")
    parser.add_argument("--numpy-runs", type=int, default=None, help="runs given to the NumPy reference (default min(R, 10); FastSLAM: min(R, 2))")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def run_bench_command(args) -> dict:
    """Run `jaxslam bench` from parsed arguments; prints a table (or JSON with --json) and returns the result."""
    jax.config.update("jax_enable_x64", True)  # the reference and the f64 filter need it; --dtype sets the filter's precision
    options = dict(landmarks=args.landmarks, dtype=args.dtype, numpy_runs=args.numpy_runs, chunk=args.chunk)
    if args.filter in FASTSLAM_VERSIONS:
        result = bench_fastslam(args.filter, getattr(args, "particles", 100), args.runs, args.steps, **options)
    else:
        result = bench_ekf(args.runs, args.steps, **options)
    print(json.dumps(result) if args.json else format_table(result))
    return result


def format_table(result: dict) -> str:
    """The bench result as a small human-readable table."""
    name = f"{result['filter']}, {result['particles']} particles" if "particles" in result else "EKF-SLAM"
    rows = [
        ("filter", f"{name}, {result['runs']} runs x {result['steps']} steps, {result['landmarks']} landmarks, {result['dtype']}, {result['devices']} device(s)"),
        ("compile (first call)", f"{result['compile_s']:.2f} s"),
        ("filtering", f"{result['wall_s']:.3f} s"),
        ("JAX", f"{result['us_per_step_run']:.2f} us per step and run"),
        ("NumPy reference", f"{result['numpy_us_per_step_run']:.2f} us per step and run"),
        ("speedup vs NumPy", f"{result['speedup_vs_numpy']:.1f}x"),
        ("peak memory", f"{result['peak_rss_mb']:.0f} MB"),
    ]
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)
