"""Every script in examples/ runs as a user would run it and prints what it promises.

Each example is run in this process (`runpy`, as `python examples/NAME.py OUT`:
a separate interpreter would spend most of its time importing JAX) with a
temporary output folder; the checks read the numbers it prints and the files
it writes.
"""

import re
import runpy
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TESTED = ("consistency_study", "tune_noise", "custom_motion_model", "rbphd_cluttered", "load_mrclam")
"""The examples, each with its test below."""


def run_example(name: str, out: Path, monkeypatch, capsys) -> str:
    """Run examples/<name>.py with `out` as its command-line argument; its standard output."""
    monkeypatch.setattr(sys, "argv", [str(EXAMPLES / f"{name}.py"), str(out)])
    runpy.run_path(str(EXAMPLES / f"{name}.py"), run_name="__main__")
    return capsys.readouterr().out


def numbers(pattern: str, text: str) -> list[float]:
    """The numbers captured by `pattern` in `text` (a failure when it does not occur)."""
    match = re.search(pattern, text)
    assert match, f"{pattern!r} not in the output:\n{text}"
    return [float(g) for g in match.groups()]


def assert_png(path: Path) -> None:
    assert path.is_file() and path.read_bytes()[:8] == PNG_SIGNATURE, path


def test_example_files_are_the_tested_ones():
    assert sorted(p.stem for p in EXAMPLES.glob("*.py")) == sorted(TESTED)


def test_consistency_study(tmp_path, monkeypatch, capsys):
    text = run_example("consistency_study", tmp_path, monkeypatch, capsys)
    anees, lo, hi = numbers(r"pose ANEES ([\d.]+) \(95 % bounds \[([\d.]+), ([\d.]+)\]\)", text)
    # EKF-SLAM with known association over a short run is consistent: inside the bounds of 100 runs
    assert (lo, hi) == pytest.approx((2.54, 3.50), abs=0.01) and lo < anees < hi
    (nis,) = numbers(r"NIS per dof ([\d.]+)", text)
    assert nis == pytest.approx(1.0, abs=0.05)
    (rmse,) = numbers(r"position RMSE ([\d.]+) m", text)
    assert 0.01 < rmse < 0.5
    for name in ("trajectory", "consistency", "rmse"):
        assert_png(tmp_path / f"{name}.png")


def test_tune_noise(tmp_path, monkeypatch, capsys):
    text = run_example("tune_noise", tmp_path, monkeypatch, capsys)
    before, after = numbers(r"per run: (-?[\d.]+) at the guess, (-?[\d.]+) at Adam step 20", text)
    assert after < before
    for name in ("sigma_v", "sigma_w", "sigma_r", "sigma_b"):
        true, guess, tuned = numbers(rf"{name}: true ([\d.]+), guess ([\d.]+), tuned ([\d.]+)", text)
        # from a guess 2x off, the fit lands within 20 % of the noise that made the data
        assert abs(guess / true - 1) >= 0.5 and tuned == pytest.approx(true, rel=0.2), name
    assert (tmp_path / "my_data.npz").is_file()
    assert_png(tmp_path / "tuning.png")


def test_custom_motion_model(tmp_path, monkeypatch, capsys):
    text = run_example("custom_motion_model", tmp_path, monkeypatch, capsys)
    assert "DifferentialDrive(track=0.5)" in text
    anees, lo, hi, nis = numbers(r"pose ANEES ([\d.]+) \(95 % bounds \[([\d.]+), ([\d.]+)\]\), NIS per dof ([\d.]+)", text)
    assert lo < anees < hi and nis == pytest.approx(1.0, abs=0.05)
    (rmse,) = numbers(r"position RMSE ([\d.]+) m", text)
    assert 0.01 < rmse < 0.5
    assert_png(tmp_path / "custom_motion.png")


def test_rbphd_cluttered(tmp_path, monkeypatch, capsys):
    text = run_example("rbphd_cluttered", tmp_path, monkeypatch, capsys)
    clutter, measurements = numbers(r"clutter points (\d+) of (\d+) measurements", text)
    assert 0.1 < clutter / measurements < 0.5
    # the map holds most posts seen (the last seen have had few scans to be confirmed) and little clutter
    seen, estimated = numbers(r"posts seen (\d+), estimated (\d+)", text)
    assert seen >= 20 and 0.7 * seen <= estimated <= 1.1 * seen
    distance, missed, false = numbers(r"GOSPA ([\d.]+) m \(cut-off 5 m\): (\d+) missed, (\d+) false", text)
    assert missed <= 0.3 * seen and false <= 0.1 * seen and distance < 10.0
    (rmse,) = numbers(r"position RMSE ([\d.]+) m", text)
    assert rmse < 0.5
    assert_png(tmp_path / "rbphd_map.png")


def test_load_mrclam(tmp_path, monkeypatch, capsys):
    text = run_example("load_mrclam", tmp_path, monkeypatch, capsys)
    assert numbers(r"(\d+) robots, (\d+) steps of 0.2 s, (\d+) landmarks", text) == [2, 198, 15]
    for robot in (1, 2):
        rmse, mapped, map_error = numbers(rf"robot {robot}: position RMSE ([\d.]+) m, heading RMSE [\d.]+ deg, (\d+) landmarks mapped, mean map error ([\d.]+) m", text)
        assert rmse < 0.2 and mapped >= 5 and map_error < 0.5
    assert_png(tmp_path / "mrclam.png")

