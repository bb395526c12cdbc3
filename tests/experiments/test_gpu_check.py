"""experiments/gpu_check.py in its quick form on two families, in-process (the sizes of tests/test_bench.py's
EKF bench, so the compile cache serves its program): one row per filter asked, CPU timed, GPU n/a without a GPU."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"


@pytest.fixture(scope="module")
def gpu_check():
    spec = importlib.util.spec_from_file_location("gpu_check", EXPERIMENTS / "gpu_check.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_quick_check_has_a_row_per_filter_and_says_when_there_is_no_gpu(gpu_check, tmp_path, capsys):
    argv = ["--quick", "--filters", "ekf,relmap", "--runs", "3", "--steps", "20", "--landmarks", "6", "--cpu-chunk", "2", "--out", str(tmp_path)]
    summary = gpu_check.main(argv)
    printed = capsys.readouterr().out
    assert json.loads((tmp_path / "gpu_check.json").read_text()) == json.loads(json.dumps(summary))
    assert [row["filter"] for row in summary["rows"]] == ["ekf", "relmap"]
    gpus, reason = gpu_check.gpu_devices()
    for row in summary["rows"]:
        assert (row["runs"], row["steps"], row["landmarks"], row["dtype"]) == (3, 20, 6, "f64")
        cpu = row["cpu"]
        assert cpu["platform"] == "cpu" and cpu["compile_s"] > 0 and cpu["wall_s"] > 0  # the first dispatch may come from the compile cache
        np.testing.assert_allclose(cpu["us_per_step_run"], cpu["wall_s"] / 60 * 1e6)
        np.testing.assert_allclose(cpu["ms_per_step"], cpu["wall_s"] / 20 * 1e3)
        if gpus:
            assert row["gpu"]["platform"] == "gpu" and row["gpu_over_cpu"] > 0
        else:
            assert row["gpu"] == {"error": reason} and row["gpu_over_cpu"] is None
    table = printed.split("\n\n")[1].splitlines()
    assert table[0].split()[:3] == ["filter", "options", "runs"] and [line.split()[0] for line in table[2:4]] == ["ekf", "relmap"]
    if not gpus:
        assert reason.startswith("no GPU found") and summary["gpu"]["reason"] == reason
        assert "GPU: NONE" in printed and f"GPU n/a for every filter: {reason}" in printed
        assert table[2].split()[-3:] == ["n/a"] * 3


def test_unknown_filter_is_a_one_line_usage_error(gpu_check, capsys):
    with pytest.raises(SystemExit) as exit_info:
        gpu_check.parse_args(["--filters", "ekf,nosuch"])
    assert exit_info.value.code == 2
    assert "unknown filter(s) nosuch; benchmarked: ekf" in capsys.readouterr().err
