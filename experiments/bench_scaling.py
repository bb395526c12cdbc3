"""How EKF-SLAM filtering time grows with runs, landmarks and steps: JAX (batched) against NumPy.

Each point is one `jaxslam.bench.bench("ekf", ...)` measurement on the `bench`
scenario (filtering only, after a compile call; the NumPy reference on a few
of the same runs: its per-run time is what scales, so its total time for R
runs is that per-run time times R). Three sweeps, the other two sizes fixed:
runs R (1 to 4096), landmarks L (5 to 200) and steps T. The growth exponents
are least-squares slopes in log-log coordinates (time ~ size^k), shown in
the legends. Writes bench_scaling.png and bench_scaling.json into --out.

    python experiments/bench_scaling.py [--quick] [--out DIR] [--dtype f64|f32]
"""

from __future__ import annotations

import argparse
import json
import os

import jax
import numpy as np

from jaxslam import files
from jaxslam.bench import bench
from jaxslam.plotting import legend_outside, log_scale, new_figure, save_png

FULL = {
    "runs": dict(values=[1, 4, 16, 64, 256, 1024, 4096], steps=200, landmarks=20),
    "landmarks": dict(values=[5, 10, 20, 50, 100, 200], runs=64, steps=200),
    "steps": dict(values=[50, 100, 200, 400, 800], runs=256, landmarks=20),
}
QUICK = {
    "runs": dict(values=[1, 4, 16], steps=20, landmarks=10),
    "landmarks": dict(values=[5, 10, 20], runs=4, steps=20),
    "steps": dict(values=[10, 20, 40], runs=4, landmarks=10),
}
NUMPY_RUNS = 4
SYMBOL = {"runs": "R", "landmarks": "L", "steps": "T"}


def growth_exponent(sizes, times) -> float:
    """Slope k of the least-squares line log(time) = k log(size) + c."""
    return float(np.polyfit(np.log(sizes), np.log(times), 1)[0])


def sweep(name: str, values, dtype: str, **fixed) -> list[dict]:
    """bench("ekf") at every value of `name`, the other sizes fixed; one row per point."""
    rows = []
    for value in values:
        sizes = dict(fixed, **{name: value})
        result = bench("ekf", sizes["runs"], sizes["steps"], landmarks=sizes["landmarks"], dtype=dtype, numpy_runs=min(sizes["runs"], NUMPY_RUNS))
        result["numpy_wall_s"] = result["numpy_us_per_step_run"] * sizes["runs"] * sizes["steps"] * 1e-6
        rows.append(result)
        print(f"{name}={value}: JAX {result['us_per_step_run']:.2f} us, NumPy {result['numpy_us_per_step_run']:.1f} us per step and run, speedup {result['speedup_vs_numpy']:.1f}x", flush=True)
    return rows


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes (a smoke run)")
    parser.add_argument("--out", default="bench_scaling_out", help="output directory")
    parser.add_argument("--dtype", choices=["f64", "f32"], default="f64")
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    plan = QUICK if args.quick else FULL
    os.makedirs(args.out, exist_ok=True)

    table = {name: sweep(name, spec["values"], args.dtype, **{k: v for k, v in spec.items() if k != "values"}) for name, spec in plan.items()}
    # what each panel plots: total filtering time for runs and steps, time per step and run for landmarks
    measures = {"runs": ("wall_s", "numpy_wall_s", "filtering time [s]"), "landmarks": ("us_per_step_run", "numpy_us_per_step_run", "time per step and run [us]"), "steps": ("wall_s", "numpy_wall_s", "filtering time [s]")}
    exponents = {}
    fig, axes = new_figure(20.0, 4.5, cols=3)
    for ax, (name, rows) in zip(axes, table.items()):
        jax_key, numpy_key, ylabel = measures[name]
        x = np.array([r[name] for r in rows], float)
        for key, label, style in ((jax_key, f"JAX ({args.dtype})", "o-"), (numpy_key, "NumPy (per-run time x R)" if name == "runs" else "NumPy", "s--")):
            y = np.array([r[key] for r in rows], float)
            k = growth_exponent(x, y)
            exponents[f"{name}:{key}"] = k
            ax.plot(x, y, style, label=f"{label}, exponent {k:.2f}")
        fixed = ", ".join(f"{SYMBOL[k]}={v}" for k, v in plan[name].items() if k != "values")
        log_scale(ax, f"{name} {SYMBOL[name]}", axis="x")
        log_scale(ax, ylabel)
        ax.set_title(f"EKF-SLAM on bench ({fixed})")
        ax.grid(True, which="both", alpha=0.3)
        legend_outside(ax)
    png = save_png(fig, os.path.join(args.out, "bench_scaling.png"))
    summary = {"dtype": args.dtype, "quick": args.quick, "plan": plan, "exponents": exponents, "points": table}
    files.write_json(os.path.join(args.out, "bench_scaling.json"), summary, indent=1)
    print("growth exponents:", json.dumps({k: round(v, 3) for k, v in exponents.items()}))
    print("wrote", png)
    return summary


if __name__ == "__main__":
    main()
