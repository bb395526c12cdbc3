"""Every benchmarked filter family timed on the CPU and on the GPU, side by side, in one process.

One row per family of the registry (`jaxslam.filters.registry.FAMILIES`, its
first filter name; --filters picks others): the family's bench problem
(`jaxslam.bench.bench_problem`: its bench scenario, simulated once, outside
the timers) is filtered by `jaxslam.bench.time_filter` on each backend, the
runs sharded over that backend's devices and their data placed there; the
outputs must come back from that backend's devices (a row says so otherwise).
The first dispatch (compilation) is timed apart; the times are of the
filtering of all runs: ms per step (all runs together) and us per run and
step. GPU/CPU is the GPU time over the CPU time (below 1: the GPU is faster).
Both columns use --dtype (default f64; GPUs run float64 far slower than
float32, so run --dtype f32 too). Without a GPU the GPU column reads n/a with
the reason, and the script says that no GPU was found.

Default sizes (chosen to finish in under 5 minutes on a 1-GPU machine with
16 CPU cores; compiling, some 3-10 s per filter and backend, is most of it):
800 runs x 100 steps with 20 landmarks for a filter without particles,
16 runs x 100 steps with 100 particles for a particle filter (800 and 16 are
multiples of 16 CPU devices; MH-FastSLAM, roughly 0.1 s of a core per run and
step at these sizes, takes the longest). The first dispatch (`compile_s`)
filters one dispatch of runs too: for a particle filter at these sizes, all
of them. --runs, --particle-runs, --steps, --landmarks
and --particles change them, --quick is a smoke run (4 and 2 runs x 10 steps,
6 landmarks, 4 particles). The CPU backend gets one device per core
(--cpu-devices, when the backend has not started yet) and dispatches of 50
runs per device (--cpu-chunk, cache-sized); the GPU gets all its runs in one
dispatch (--gpu-chunk). Writes gpu_check.json into --out after every row
(atomically).

    python experiments/gpu_check.py [--quick] [--dtype f64|f32] [--filters all|NAME,...] [--out DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import platform
import sys
import time

import jax


def cpu_devices_parser(add_help: bool = False) -> argparse.ArgumentParser:
    """The parser of --cpu-devices alone (read before jaxslam is imported)."""
    parser = argparse.ArgumentParser(add_help=add_help)
    parser.add_argument("--cpu-devices", type=_positive, default=os.cpu_count(), help=f"CPU devices the runs are sharded over (default: one per core, {os.cpu_count()} here)")
    return parser


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def use_cpu_devices(argv) -> None:
    """Ask for --cpu-devices CPU devices; it takes effect only before the CPU backend starts (importing jaxslam starts it)."""
    requested, _ = cpu_devices_parser().parse_known_args(argv)
    with contextlib.suppress(RuntimeError):  # started already: main reports the count it got
        jax.config.update("jax_num_cpu_devices", requested.cpu_devices)


if __name__ == "__main__":
    use_cpu_devices(sys.argv[1:])

from jaxslam import files  # noqa: E402
from jaxslam.bench import BENCHED, DEFAULT_CHUNK, DEFAULT_PARTICLES, DTYPES, bench_problem, check_x64, time_filter  # noqa: E402
from jaxslam.filters.registry import FAMILIES, family  # noqa: E402

FAMILY_FILTERS = tuple(next(iter(fam.names)) for fam in FAMILIES if fam.bench is not None)
"""The filter timed for each benchmarked family: its first name."""
FULL = dict(runs=800, particle_runs=16, steps=100, landmarks=20, particles=DEFAULT_PARTICLES)
QUICK = dict(runs=4, particle_runs=2, steps=10, landmarks=6, particles=4)
COLUMNS = ("filter", "options", "runs x steps", "CPU ms/step", "CPU us/run-step", "GPU ms/step", "GPU us/run-step", "GPU/CPU")


def gpu_devices() -> tuple[list, str | None]:
    """(the GPU devices, None), or ([], why there are none)."""
    reasons = []
    for name in ("gpu", "cuda"):
        try:
            return jax.devices(name), None
        except RuntimeError as err:
            reasons.append(str(err).splitlines()[0])
    return [], f"no GPU found: {reasons[0]}"


def is_particle_filter(name: str) -> bool:
    """Whether filter `name` takes a particle count (its runs are costlier: it gets --particle-runs)."""
    option = family(name).option("particles")
    return option is not None and option.applies_to(name)


def time_on(problem, devices, dtype: str, chunk: int, steps: int) -> dict:
    """One cell of the table: the timing of `problem` on `devices`, or {"error": one line} when it fails or ran elsewhere."""
    try:
        timing = time_filter(problem, dtype, chunk, devices=devices)
    except Exception as err:  # one failing backend (out of memory, a missing kernel) leaves the rest of the table
        return {"error": f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"}
    wanted = (devices[0].platform,)
    if timing.platforms != wanted:
        return {"error": f"the outputs came back from {', '.join(timing.platforms)}, not {wanted[0]}"}
    runs = problem.data.runs
    return {
        "compile_s": timing.compile_s,
        "wall_s": timing.wall_s,
        "ms_per_step": timing.wall_s / steps * 1e3,
        "us_per_step_run": timing.wall_s / (runs * steps) * 1e6,
        "devices": len(devices),
        "chunk": chunk,
        "platform": wanted[0],
    }


def check_filter(name: str, sizes: dict, dtype: str, backends: dict) -> dict:
    """The row of filter `name`: its sizes and one cell per backend ({"cpu": ..., "gpu": ...}; a backend given as a reason reads n/a)."""
    particle = is_particle_filter(name)
    runs = sizes["particle_runs"] if particle else sizes["runs"]
    problem = bench_problem(name, runs, sizes["steps"], sizes["landmarks"], sizes["particles"])
    options = f"L={sizes['landmarks']}" + (f", N={sizes['particles']}" if particle else "")
    row = {"filter": name, "options": options, "runs": runs, "steps": sizes["steps"], "landmarks": sizes["landmarks"], "dtype": dtype}
    if particle:
        row["particles"] = sizes["particles"]
    for backend, (devices, chunk) in backends.items():
        row[backend] = time_on(problem, devices, dtype, chunk, sizes["steps"]) if devices else {"error": chunk}
    cpu, gpu = row["cpu"].get("wall_s"), row["gpu"].get("wall_s")
    row["gpu_over_cpu"] = gpu / cpu if cpu and gpu else None
    return row


def _cell(cell: dict, key: str, digits: int) -> str:
    return f"{cell[key]:.{digits}f}" if key in cell else "n/a"


def format_rows(rows: list[dict]) -> str:
    """The rows as one aligned table (`COLUMNS`); a failed cell reads n/a (its reason is listed under the table)."""
    body = [
        (r["filter"], r["options"], f"{r['runs']} x {r['steps']}", _cell(r["cpu"], "ms_per_step", 3), _cell(r["cpu"], "us_per_step_run", 2), _cell(r["gpu"], "ms_per_step", 3), _cell(r["gpu"], "us_per_step_run", 2), "n/a" if r["gpu_over_cpu"] is None else f"{r['gpu_over_cpu']:.2f}")
        for r in rows
    ]  # fmt: skip
    widths = [max(len(line[i]) for line in [COLUMNS, *body]) for i in range(len(COLUMNS))]
    lines = ["  ".join(text.ljust(w) if i < 3 else text.rjust(w) for i, (text, w) in enumerate(zip(line, widths))) for line in [COLUMNS, *body]]
    failed: dict[tuple[str, str], list[str]] = {}
    for r in rows:
        for backend in ("cpu", "gpu"):
            if "error" in r[backend]:
                failed.setdefault((backend, r[backend]["error"]), []).append(r["filter"])
    reasons = [f"{backend.upper()} n/a for {'every filter' if len(names) == len(rows) > 1 else ', '.join(names)}: {error}" for (backend, error), names in failed.items()]
    return "\n".join(lines[:1] + ["-" * len(lines[0])] + lines[1:] + reasons)


def _filter_names(text: str) -> tuple[str, ...]:
    names = BENCHED if text == "all" else tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in BENCHED]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown filter(s) {', '.join(unknown) or '(none given)'}; benchmarked: {', '.join(BENCHED)}")
    return names


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], parents=[cpu_devices_parser(add_help=False)])
    parser.add_argument("--quick", action="store_true", help="smoke-run sizes (seconds per filter)")
    parser.add_argument("--filters", type=_filter_names, default=FAMILY_FILTERS, help=f"'all' or a comma-separated list (default: one per family, {','.join(FAMILY_FILTERS)})")
    parser.add_argument("--dtype", choices=sorted(DTYPES), default="f64", help="precision of the filters on both backends (default f64)")
    for key, value in FULL.items():
        parser.add_argument(f"--{key.replace('_', '-')}", type=_positive, default=None, help=f"default {value} ({QUICK[key]} with --quick)")
    parser.add_argument("--cpu-chunk", type=_positive, default=DEFAULT_CHUNK, help=f"runs per CPU device per dispatch (default {DEFAULT_CHUNK})")
    parser.add_argument("--gpu-chunk", type=_positive, default=None, help="runs per GPU per dispatch (default: all its runs at once)")
    parser.add_argument("--out", default="gpu_check_out", help="output directory (default gpu_check_out)")
    args = parser.parse_args(argv)
    defaults = QUICK if args.quick else FULL
    args.sizes = {key: defaults[key] if getattr(args, key) is None else getattr(args, key) for key in FULL}
    return args


def main(argv=None) -> dict:
    """Run the check (module docstring); prints the table and returns what gpu_check.json holds."""
    args = parse_args(argv)
    start = time.perf_counter()
    jax.config.update("jax_enable_x64", True)  # the simulation needs it; --dtype sets the filters' precision
    check_x64()
    cpu = jax.devices("cpu")
    cpu_note = None if len(cpu) == args.cpu_devices else f"not the {args.cpu_devices} asked for: the CPU backend had started (run the script itself)"
    gpus, no_gpu = gpu_devices()
    most_runs = max(args.sizes["runs"], args.sizes["particle_runs"])
    backends = {"cpu": (cpu, args.cpu_chunk), "gpu": (gpus, args.gpu_chunk or math.ceil(most_runs / max(len(gpus), 1))) if gpus else ([], no_gpu)}
    print(f"CPU: {len(cpu)} device(s) on {os.cpu_count()} cores ({platform.processor() or platform.machine()})" + (f"; {cpu_note}" if cpu_note else ""))
    print(f"GPU: {', '.join(d.device_kind for d in gpus)}" if gpus else f"GPU: NONE, the GPU column reads n/a ({no_gpu})")
    print(f"precision: {args.dtype} on both backends; sizes: {args.sizes}", flush=True)
    os.makedirs(args.out, exist_ok=True)
    summary = {
        "dtype": args.dtype,
        "quick": args.quick,
        "sizes": args.sizes,
        "cpu": {"devices": len(cpu), "cores": os.cpu_count(), "chunk": args.cpu_chunk, "note": cpu_note},
        "gpu": {"devices": [d.device_kind for d in gpus], "chunk": backends["gpu"][1] if gpus else None, "reason": no_gpu},
        "jax": jax.__version__,
        "rows": [],
    }
    path = os.path.join(args.out, "gpu_check.json")
    for name in args.filters:
        row = check_filter(name, args.sizes, args.dtype, backends)
        summary["rows"].append(row)
        summary["wall_s"] = time.perf_counter() - start
        files.write_json(path, summary)
        print(format_rows([row]).splitlines()[2], flush=True)  # the row under the header
    print(f"\n{format_rows(summary['rows'])}\n\nwall time {summary['wall_s']:.1f} s; wrote {path}")
    return summary


if __name__ == "__main__":
    main()
