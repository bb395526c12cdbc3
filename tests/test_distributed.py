"""A study split over two processes (`jax.distributed` on the loopback address) writes the summary of one process."""

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from jaxslam.cli import main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STUDY = ["consistency", "--scenario", "bench", "--runs", "4", "--steps", "20", "--chunk", "2", "--seed", "3", "--no-progress", "--no-figures"]
"""Two chunks of two runs: one for each process."""


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_write_the_summary_of_one(tmp_path, capsys):
    shared = tmp_path / "two"
    coordinator = f"127.0.0.1:{free_port()}"
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    processes = [
        subprocess.Popen(
            [sys.executable, "-m", "jaxslam.cli", *STUDY, "--out", str(shared), "--coordinator", coordinator, "--num-processes", "2", "--process-id", str(i), "--coordinator-timeout", "60"],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    try:
        alone = tmp_path / "one"
        assert main([*STUDY, "--out", str(alone)]) == 0  # meanwhile, in this process
        outputs = [p.communicate(timeout=120) for p in processes]
    finally:
        for p in processes:
            p.kill()
    for p, (_, err) in zip(processes, outputs):
        assert p.returncode == 0, err
    assert "process 1 of 2: 2 runs filtered into" in outputs[1][0] and "summary.json" not in outputs[1][0]
    assert sorted(os.listdir(shared / "chunks")) == ["chunk_0000000.npz", "chunk_0000002.npz", "manifest.json"]
    one, two = (json.loads((d / "summary.json").read_text()) for d in (alone, shared))
    assert (one.pop("processes"), two.pop("processes")) == (1, 2)
    assert one.pop("wall_s") > 0 and two.pop("wall_s") > 0
    assert one == two  # every other number exactly equal
    with np.load(alone / "estimates.npz") as a, np.load(shared / "estimates.npz") as b:
        assert a.files == b.files
        for name in a.files:
            np.testing.assert_array_equal(a[name], b[name])


@pytest.mark.parametrize(
    "options, message",
    [
        (["--num-processes", "2", "--process-id", "1"], "give --coordinator HOST:PORT, --num-processes P and --process-id I together (or --distributed under a launcher such as SLURM's srun)"),
        (["--coordinator", "127.0.0.1:1234", "--num-processes", "2", "--process-id", "2"], "--process-id must be in 0..1 for --num-processes 2, got 2"),
        (["--coordinator", "127.0.0.1", "--num-processes", "2", "--process-id", "1"], "--coordinator must be HOST:PORT with a port in 1..65535, got '127.0.0.1'"),
        (["--num-processes", "0"], "--num-processes must be positive, got 0"),
    ],
)
def test_inconsistent_process_options_are_one_line_errors(tmp_path, capsys, options, message):
    assert main([*STUDY, "--out", str(tmp_path), *options]) == 2
    err = capsys.readouterr().err
    assert err == f"jaxslam consistency: error: {message}\n"


def test_an_unreachable_coordinator_is_a_one_line_error_after_the_timeout(tmp_path, capsys):
    options = ["--coordinator", f"127.0.0.1:{free_port()}", "--num-processes", "2", "--process-id", "1", "--coordinator-timeout", "1"]
    assert main([*STUDY, "--out", str(tmp_path), *options]) == 2
    joining, error = capsys.readouterr().err.splitlines()
    assert joining == f"jaxslam consistency: process 1 of 2 joining the study's processes at {options[1]} (waiting up to 1 s for all of them)"
    assert error.startswith(f"jaxslam consistency: error: cannot reach the coordinator {options[1]} within 1 s (")


def test_an_unwritable_out_is_refused_before_joining(tmp_path, capsys):
    taken = tmp_path / "file"
    taken.write_text("")
    options = ["--coordinator", f"127.0.0.1:{free_port()}", "--num-processes", "2", "--process-id", "1", "--coordinator-timeout", "1"]
    assert main([*STUDY, "--out", str(taken), *options]) == 2
    assert "is a file; give a directory" in capsys.readouterr().err
