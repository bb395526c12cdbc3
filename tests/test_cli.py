import json

import numpy as np
import pytest

from jaxslam.cli import main

SUMMARY_KEYS = {"filter", "scenario", "runs", "steps", "pos_rmse_m", "heading_rmse_deg", "anees_pose", "anees_pose_bounds", "frac_inside_pose", "wall_s"}


def test_demo_writes_summary_and_figures(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--runs", "4", "--steps", "40", "--chunk", "2", "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary) and summary["runs"] == 4 and summary["steps"] == 40
    for name in ("trajectory.png", "consistency.png", "rmse.png"):
        assert (out / name).stat().st_size > 1000
    assert "pose ANEES" in capsys.readouterr().out


def test_simulate_then_run_with_overrides(tmp_path):
    data = tmp_path / "w.npz"
    assert main(["simulate", "--scenario", "bench", "--runs", "3", "--steps", "30", "--seed", "2", "--out", str(data)]) == 0
    out = tmp_path / "run"
    assert main(["run", "--filter", "ekf", "--data", str(data), "--out", str(out), "--sigma-r", "0.2", "--no-progress", "--no-figures"]) == 0
    est = np.load(out / "estimates.npz")
    assert est["pose_mean"].shape == (3, 30, 3) and est["pose_cov"].shape == (3, 30, 3, 3)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["noise"]["sigma_r"] == 0.2 and summary["noise_source"]["sigma_r"] == "option"
    assert summary["noise_source"]["sigma_v"] == "data" and summary["noise"]["sigma_v"] == pytest.approx(0.1)


def test_consistency_resumes_from_finished_chunks(tmp_path):
    out = tmp_path / "c"
    args = ["consistency", "--scenario", "bench", "--runs", "4", "--steps", "20", "--chunk", "2", "--out", str(out), "--no-progress", "--no-figures"]
    assert main(args) == 0
    first = json.loads((out / "summary.json").read_text())
    chunks = sorted(p.name for p in (out / "chunks").glob("chunk_*.npz"))
    assert chunks == ["chunk_0000000.npz", "chunk_0000002.npz"]
    # an interrupted study: drop one chunk and rerun; the other is reused as is
    (out / "chunks" / "chunk_0000002.npz").unlink()
    kept = (out / "chunks" / "chunk_0000000.npz").stat().st_mtime_ns
    assert main(args) == 0
    assert (out / "chunks" / "chunk_0000000.npz").stat().st_mtime_ns == kept
    again = json.loads((out / "summary.json").read_text())
    assert again["pos_rmse_m"] == pytest.approx(first["pos_rmse_m"], rel=1e-12)


def test_cli_errors_are_messages_not_tracebacks(tmp_path, capsys):
    assert main(["consistency", "--scenario", "nope", "--out", str(tmp_path)]) == 2
    assert "unknown scenario 'nope'" in capsys.readouterr().err
    assert main(["run", "--data", str(tmp_path / "none.npz"), "--out", str(tmp_path)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["consistency", "--scenario", "bench", "--steps", "5", "--runs", "1", "--sigma-v", "-1", "--out", str(tmp_path)]) == 2
    assert "--sigma-v must be a positive number" in capsys.readouterr().err
    for cmd in ("demo", "simulate", "run", "consistency"):
        with pytest.raises(SystemExit) as e:
            main([cmd, "--help"])
        assert e.value.code == 0
