"""The Monte-Carlo chunk program never hangs (experiments/chunk_stress.py watches it from outside).

The default run executes a short chunk a few times on the machine as it is;
the slow study executes the demo's chunk 50 times idle and 50 times with
every core kept busy by other processes.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"


@pytest.fixture(scope="module")
def chunk_stress():
    sys.path.insert(0, str(EXPERIMENTS))
    try:
        spec = importlib.util.spec_from_file_location("chunk_stress", EXPERIMENTS / "chunk_stress.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.path.remove(str(EXPERIMENTS))


def test_short_chunk_program_finishes_every_time(chunk_stress):
    result = chunk_stress.stress(3, runs=8, steps=100, timeout=60.0)
    assert result["hangs"] == 0 and len(result["seconds"]) == 3 and result["restarts"] == 0
    assert len(set(result["anees"])) == 1  # the same numbers every execution


@pytest.mark.slow
@pytest.mark.parametrize("busy", [0, os.cpu_count() or 2], ids=["idle", "busy"])
def test_demo_chunk_program_never_hangs(chunk_stress, busy):
    """50 executions of the demo's chunk (50 runs x 1000 steps of `bench`)."""
    result = chunk_stress.stress(50, timeout=120.0, busy=busy)
    assert result["hangs"] == 0 and len(result["seconds"]) == 50
