"""Stress test of the Monte-Carlo chunk program: does it ever hang?

Runs the program that `jaxslam demo` runs for each chunk (EKF-SLAM on
`bench`, 50 runs x 1000 steps, the pose and map NEES; `jaxslam.mc`) many
times in a child process and watches it from outside: an execution that
does not finish within --timeout seconds is counted as a hang, the child is
killed and a fresh one carries on with the executions left. Each setting is
run on an otherwise idle machine and again while --busy processes (default:
one per core) keep every core busy, because a deadlock between kernels that
wait on the same thread pool shows most readily when the pool's threads are
free.

    python experiments/chunk_stress.py --repeats 50 --out results/chunk_stress

writes chunk_stress.json: per load (idle, busy) the executions, the hangs,
the seconds per execution and the child restarts. --quick: 5 executions of a
shorter chunk per load.
"""

from __future__ import annotations

import argparse
import os
import queue
import subprocess
import sys
import threading
import time

from study_output import write_study

BUSY_LOOP = "while True:\n    pass\n"


def child(repeats: int, runs: int, steps: int, seed: int) -> None:
    """Compile the demo's chunk program, then execute it `repeats` times, printing one line per execution."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxslam import mc
    from jaxslam.filters.registry import make_filter
    from jaxslam.sim import get_scenario, simulate

    s = get_scenario("bench", steps=steps)
    filt, params = make_filter("ekf", s.motion, s.sensor, len(s.landmarks), s.dt, s.control_cov, s.meas_cov)
    data = simulate(s, runs, jax.random.PRNGKey(seed))
    key = jax.random.PRNGKey(seed + 1)
    print("ready", flush=True)
    for i in range(repeats):
        t0 = time.perf_counter()
        out = mc._filter_chunk(filt, params, s.initial_cov, data, key, 0, None, False)  # blocks on the outputs, as the runner does
        print(f"done {i} {time.perf_counter() - t0:.4f} {float(out['nees_pose'][:, 1:].mean()):.6f}", flush=True)


def _reader(stream, lines: queue.Queue) -> None:
    for line in stream:
        lines.put(line.strip())
    lines.put(None)


def _start_child(repeats: int, runs: int, steps: int, seed: int):
    cmd = [sys.executable, os.path.abspath(__file__), "--child", "--repeats", str(repeats), "--runs", str(runs), "--steps", str(steps), "--seed", str(seed)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=_reader, args=(proc.stdout, lines), daemon=True).start()
    return proc, lines


def _stop(proc) -> None:
    proc.kill()
    proc.wait()


def stress(repeats: int, *, runs: int = 50, steps: int = 1000, seed: int = 0, timeout: float = 60.0, compile_timeout: float = 600.0, busy: int = 0) -> dict:
    """Execute the chunk program `repeats` times under watch; with `busy` > 0 that many
    busy-loop processes run meanwhile. Returns {"executions", "hangs", "restarts",
    "seconds" (per finished execution), "anees" (of each), "busy"}.

    An execution counts as hung when it has not finished `timeout` seconds [s]
    after the previous one (or after compilation); a child that fails to compile
    within `compile_timeout` [s] or dies is an error (RuntimeError), not a hang.
    """
    loads = [subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(busy)]
    seconds, anees, hangs, restarts = [], [], 0, 0
    try:
        left = repeats
        while left > 0:
            proc, lines = _start_child(left, runs, steps, seed)
            restarts += 1
            try:
                if lines.get(timeout=compile_timeout) != "ready":
                    raise RuntimeError("the stress child did not start (see its stderr by running it with --child)")
            except queue.Empty:
                _stop(proc)
                raise RuntimeError(f"the stress child did not compile within {compile_timeout} s") from None
            while left > 0:
                try:
                    line = lines.get(timeout=timeout)
                except queue.Empty:
                    hangs += 1
                    left -= 1
                    break
                if line is None:
                    raise RuntimeError(f"the stress child exited with code {proc.wait()} before finishing")
                _, _, dt, value = line.split()
                seconds.append(float(dt))
                anees.append(float(value))
                left -= 1
            _stop(proc)
    finally:
        for p in loads:
            _stop(p)
    return {"executions": repeats, "hangs": hangs, "restarts": restarts - 1, "seconds": seconds, "anees": anees, "busy": busy}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=50, help="executions of the chunk program per load (default 50)")
    p.add_argument("--runs", type=int, default=50, help="runs in the chunk (default 50, the demo's)")
    p.add_argument("--steps", type=int, default=1000, help="steps per run (default 1000, the demo's)")
    p.add_argument("--seed", type=int, default=0, help="simulation seed (default 0)")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds [s] without a finished execution that count as a hang (default 60)")
    p.add_argument("--busy", type=int, default=os.cpu_count() or 2, help="busy-loop processes of the busy load (default: one per core)")
    p.add_argument("--loads", default="idle,busy", help="comma-separated loads to run: idle, busy (default both)")
    p.add_argument("--quick", action="store_true", help="5 executions of a 200-step chunk per load")
    p.add_argument("--out", default=None, help="directory for chunk_stress.json (default: print only)")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        child(args.repeats, args.runs, args.steps, args.seed)
        return 0
    if args.quick:
        args.repeats, args.steps = 5, 200
    results = {"runs": args.runs, "steps": args.steps, "repeats": args.repeats, "timeout_s": args.timeout}
    for load in [x.strip() for x in args.loads.split(",") if x.strip()]:
        if load not in ("idle", "busy"):
            p.error(f"unknown load {load!r}; known: idle, busy")
        t0 = time.perf_counter()
        r = stress(args.repeats, runs=args.runs, steps=args.steps, seed=args.seed, timeout=args.timeout, busy=args.busy if load == "busy" else 0)
        r["wall_s"] = time.perf_counter() - t0
        results[load] = r
        mean = sum(r["seconds"]) / max(len(r["seconds"]), 1)
        print(f"{load}: {r['hangs']} hangs in {r['executions']} executions, {mean:.2f} s per execution, {r['restarts']} restarts, {r['wall_s']:.0f} s")
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        write_study(args.out, "chunk_stress.json", results, [])
    return 0


if __name__ == "__main__":
    sys.exit(main())
