import argparse
import os

import numpy as np
import pytest
from strict_json import strict_loads

from jaxslam import cli
from jaxslam.cli import main
from jaxslam.files import write_json

SUMMARY_KEYS = {"filter", "scenario", "runs", "steps", "pos_rmse_m", "heading_rmse_deg", "anees_pose", "anees_pose_bounds", "frac_inside_pose", "wall_s"}


def test_demo_writes_summary_and_figures(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--runs", "4", "--steps", "40", "--chunk", "2", "--out", str(out), "--no-progress"]) == 0
    summary = strict_loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary) and summary["runs"] == 4 and summary["steps"] == 40 and summary["dtype"] == "f64"
    for name in ("trajectory.png", "consistency.png", "rmse.png"):
        assert (out / name).stat().st_size > 1000
    printed = capsys.readouterr().out
    assert "pose ANEES" in printed and f"wrote {out / 'estimates.npz'}, {out / 'summary.json'} and 3 figures" in printed
    assert not [n for n in os.listdir(out) if n.endswith(".tmp")]


def test_simulate_then_run_with_overrides(tmp_path, capsys):
    data = tmp_path / "w.npz"
    simulate = ["simulate", "--scenario", "bench", "--runs", "3", "--steps", "30", "--out", str(data)]
    assert main([*simulate, "--seed", "1"]) == 0
    first = data.read_bytes()
    assert main([*simulate, "--seed", "2"]) == 2
    assert f"jaxslam simulate: error: --out {data} exists; give --force to overwrite it\n" == capsys.readouterr().err
    assert data.read_bytes() == first
    assert main([*simulate, "--seed", "2", "--force"]) == 0
    assert data.read_bytes() != first and os.listdir(tmp_path) == ["w.npz"]
    out = tmp_path / "run"
    capsys.readouterr()
    assert main(["run", "--filter", "ekf", "--data", str(data), "--out", str(out), "--sigma-r", "0.2", "--dtype", "f32", "--no-progress", "--no-figures"]) == 0
    assert f"wrote {out / 'estimates.npz'}, {out / 'summary.json'}\n" in capsys.readouterr().out
    est = np.load(out / "estimates.npz")
    assert est["pose_mean"].shape == (3, 30, 3) and est["pose_cov"].shape == (3, 30, 3, 3)
    assert est["pose_mean"].dtype == np.float32
    summary = strict_loads((out / "summary.json").read_text())
    assert summary["dtype"] == "f32"
    assert summary["noise"]["sigma_r"] == 0.2 and summary["noise_source"]["sigma_r"] == "option"
    assert summary["noise_source"]["sigma_v"] == "data" and summary["noise"]["sigma_v"] == pytest.approx(0.1)


def test_consistency_grows_and_resumes_from_finished_chunks(tmp_path, capsys):
    out = tmp_path / "c"
    args = ["consistency", "--scenario", "bench", "--steps", "20", "--chunk", "2", "--out", str(out), "--no-progress", "--no-figures"]
    chunks = out / "chunks"
    assert main([*args, "--runs", "2"]) == 0
    kept = (chunks / "chunk_0000000.npz").stat().st_mtime_ns
    # a damaged file where the next runs go (e.g. a disk error): recomputed, with a warning
    (chunks / "chunk_0000002.npz").write_bytes((chunks / "chunk_0000000.npz").read_bytes()[:100])
    capsys.readouterr()
    assert main([*args, "--runs", "4"]) == 0  # more runs: the first two are read back, not filtered again
    assert f"jaxslam consistency: warning: chunk {chunks / 'chunk_0000002.npz'} is unreadable" in capsys.readouterr().err
    assert (chunks / "chunk_0000000.npz").stat().st_mtime_ns == kept
    with np.load(chunks / "chunk_0000002.npz") as f:
        assert len(f["overflow"]) == 2
    assert strict_loads((out / "summary.json").read_text())["runs"] == 4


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


def test_bad_output_paths_are_one_line_errors_before_any_work(tmp_path, capsys, monkeypatch):
    existing = tmp_path / "existing.npz"
    existing.write_bytes(b"keep me")
    folder = tmp_path / "folder"
    folder.mkdir()
    simulate = ["simulate", "--scenario", "bench", "--runs", "2", "--out"]
    study = ["consistency", "--scenario", "bench", "--runs", "2", "--no-progress", "--out"]
    cases = {
        (*study, str(existing)): f"--out {existing} is a file; give a directory (new or existing) for the results",
        (*simulate, str(folder)): f"--out {folder} is a directory; give a file name, e.g. {folder / 'data.npz'}",
        (*simulate, str(existing / "x.npz")): f"cannot create {existing / 'x.npz'}: {existing} is a file, not a directory",
        ("demo", "--out", str(existing / "sub" / "dir")): f"cannot create {existing / 'sub' / 'dir'}: {existing} is a file, not a directory",
        ("tune", "--scenario", "bench", "--out", str(existing)): f"--out {existing} is a file; give a directory (new or existing) for the results",
        (*study, ""): "--out is empty",
    }
    for name in ("cmd_demo", "cmd_simulate", "cmd_consistency", "cmd_tune"):
        monkeypatch.setattr(cli, name, lambda args: pytest.fail("the command started before its --out was checked"))
    for argv, message in cases.items():
        assert main(list(argv)) == 2
        assert capsys.readouterr().err == f"jaxslam {argv[0]}: error: {message}\n"
    monkeypatch.setattr(cli, "cmd_consistency", lambda args: write_json(os.path.join(args.out, "gone", "summary.json"), {}))
    assert main([*study, str(folder)]) == 2  # an OS error while writing
    assert capsys.readouterr().err == f"jaxslam consistency: error: No such file or directory: {folder / 'gone' / 'summary.json'}\n"
    unwritable = str(folder)
    monkeypatch.setattr(os, "access", lambda path, mode: os.path.abspath(path) != unwritable)
    assert main([*study, str(folder / "new")]) == 2
    assert capsys.readouterr().err == f"jaxslam consistency: error: cannot create {folder / 'new'}: {folder} is not writable\n"
    assert main([*study, str(folder)]) == 2
    assert capsys.readouterr().err == f"jaxslam consistency: error: --out {folder}: the directory is not writable\n"
    assert existing.read_bytes() == b"keep me"
    assert sorted(os.listdir(tmp_path)) == ["existing.npz", "folder"] and os.listdir(folder) == []


def test_precision_is_one_option_of_every_command(capsys):
    for cmd in ("demo", "simulate", "run", "consistency", "tune", "bench"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        assert "--dtype {f" in capsys.readouterr().out
    assert main(["--f32", "consistency", "--scenario", "bench", "--dtype", "f64", "--out", "x"]) == 2
    assert "--f32 and --dtype f64 contradict each other" in capsys.readouterr().err


def test_options_say_their_default():
    (commands,) = [a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    for name, parser in commands.choices.items():
        for option in parser._actions:
            if option.option_strings and option.dest != "help":
                assert "default" in option.help or "required" in option.help, f"{name} {option.option_strings[0]}: {option.help}"


BOUNDS = ["bounds", "--landmarks", "4", "--sigma-v", "0.01", "--sigma-w", "0.005", "--dt", "0.1", "--max-range", "10", "--meas-var", "0.0225", "--min-separation", "4"]


def test_bounds_prints_the_guaranteed_accuracy(tmp_path, capsys):
    """The table and --json give `design_bounds` of the options, or of a scenario's numbers; --plot writes
    the bounds against N and keeps an existing file unless --force."""
    from jaxslam.analysis.dualmap_bounds import design_bounds, scenario_inputs
    from jaxslam.sim import get_scenario

    assert main([*BOUNDS, "--json"]) == 0
    printed = strict_loads(capsys.readouterr().out)
    assert printed == {**design_bounds(4, 0.01, 0.005, 0.1, 10.0, 0.0225, min_separation=4.0), "scenario": None}
    assert {"map_std_bound_m", "orientation_std_bound_rad", "position_std_bound_m", "landmarks", "meas_var"} <= set(printed)
    assert main(["bounds", "--scenario", "dualmap_pioneer", "--json"]) == 0
    expected = design_bounds(**scenario_inputs(get_scenario("dualmap_pioneer")))
    assert strict_loads(capsys.readouterr().out) == pytest.approx({**expected, "scenario": "dualmap_pioneer"})
    plot = tmp_path / "bounds.png"
    assert main([*BOUNDS, "--plot", str(plot)]) == 0
    table = capsys.readouterr().out
    assert f"{printed['map_std_bound_m']:.6g}" in table and f"{printed['position_std_bound_m']:.6g}" in table and f"wrote {plot}" in table
    assert plot.stat().st_size > 1000
    assert main([*BOUNDS, "--plot", str(plot)]) == 2
    assert capsys.readouterr().err == f"jaxslam bounds: error: --plot {plot} exists; give --force to overwrite it\n"


def test_bounds_input_errors_are_one_line(capsys):
    cases = {
        ("bounds", "--landmarks", "4"): "give --sigma-v, --sigma-w, --dt, --max-range, --meas-var (or --scenario NAME)",
        (*BOUNDS[:-2],): "give --min-separation (the smallest distance between two landmarks [m]) or --scenario NAME: the orientation bound needs the landmark geometry",
        (*BOUNDS, "--sigma-w", "-0.1"): "--sigma-w must be a positive number [rad/s], got -0.1",
        (*BOUNDS, "--landmarks", "1"): "--landmarks must be an integer of at least 2, got 1",
        (*BOUNDS, "--min-separation", "25"): "min_separation (25.0 m) exceeds twice max_range (10.0 m): two landmarks within max_range of the robot are at most 2 max_range apart",
        ("bounds", "--scenario", "nope"): "unknown scenario 'nope'",
    }
    for argv, message in cases.items():
        assert main(list(argv)) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"jaxslam bounds: error: {message}") and err.count("\n") == 1, err
