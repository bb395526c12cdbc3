import math
import os

import numpy as np
import pytest
from strict_json import strict_loads

from jaxslam.files import atomic_write, json_text, write_json, write_npz


def test_json_is_strict_with_nan_and_infinity_as_null(tmp_path):
    path = tmp_path / "s.json"
    write_json(path, {"anis": math.nan, "bounds": (np.float64(0.5), np.inf), "runs": np.int64(3), "curve": np.array([1.0, -np.inf])})
    assert strict_loads(path.read_text()) == {"anis": None, "bounds": [0.5, None], "runs": 3, "curve": [1.0, None]}
    assert json_text({"x": np.float32(0.25)}, indent=None) == '{"x": 0.25}'


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "a.json"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_write(path) as f:
            f.write(b"half of the new")
            raise RuntimeError("killed")
    assert path.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["a.json"]


def test_os_errors_name_the_target_not_the_temporary(tmp_path):
    (tmp_path / "summary.json").mkdir()
    with pytest.raises(IsADirectoryError) as err:
        write_json(tmp_path / "summary.json", {})
    assert err.value.filename == str(tmp_path / "summary.json")
    assert os.listdir(tmp_path) == ["summary.json"]


def test_npz_is_written_at_the_exact_path_with_the_usual_permissions(tmp_path):
    path = tmp_path / "estimates"
    write_npz(path, {"a": np.arange(3)}, compressed=True)
    with np.load(path) as f:
        np.testing.assert_array_equal(f["a"], np.arange(3))
    assert os.listdir(tmp_path) == ["estimates"]
    (tmp_path / "plain").write_bytes(b"")
    assert path.stat().st_mode == (tmp_path / "plain").stat().st_mode
