"""experiments/dslam_study.py in its quick form (minutes: marked slow): it writes its JSON and figures,
and its numbers say what the D-SLAM paper says of D-SLAM against EKF-SLAM."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"


@pytest.fixture(scope="module")
def dslam_study():
    sys.path.insert(0, str(EXPERIMENTS))
    try:
        spec = importlib.util.spec_from_file_location("dslam_study", EXPERIMENTS / "dslam_study.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.path.remove(str(EXPERIMENTS))


@pytest.mark.slow
def test_quick_study_writes_its_results_and_d_slam_discards_information(dslam_study, tmp_path):
    study = dslam_study.main(["--quick", "--runs", "2", "--filters", "dslam,ekf", "--sizes", "50", "--timing-steps", "5", "--no-progress", "--out", str(tmp_path)])
    on_disk = json.loads((tmp_path / "dslam_study.json").read_text())
    assert on_disk["montecarlo"]["table"].keys() == {"dslam", "ekf"} and (tmp_path / "dslam_study.npz").exists()
    assert all((tmp_path / Path(f).name).exists() for f in study["figures"]) and len(study["figures"]) == 4
    fig3 = study["fig3"]
    assert 0 < fig3["info_nonzeros"] < fig3["info_entries"] / 5  # exactly sparse: a small fraction
    assert fig3["fraction_steps_dslam_std_at_least_ekf"] > 0.9 and fig3["fraction_steps_dslam_once_std_at_least_ekf"] > 0.9
    assert max(fig3["max_relative_increase_dslam_once"]) <= 1e-6  # information only added: the stds never grow
    assert max(fig3["max_relative_increase_dslam"]) < 1e-2 and max(fig3["max_relative_increase_ekf"]) < 1e-2  # relinearised, or in the common frame: nearly
    assert fig3["loop_closure_step"] is not None and max(fig3["closure_ratio_dslam"]) < 1.0 and max(fig3["closure_ratio_ekf"]) < 1.0
    assert all(row["variance_ratio"] > 1.0 for row in study["noise_ratio"]["rows"])  # D-SLAM never knows more than EKF-SLAM
    assert {row["filter"] for row in study["timing"]["rows"]} == {"ekf", "eif", "dslam"}
