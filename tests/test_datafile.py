import jax
import numpy as np
import pytest

from jaxslam.datafile import DataMeta, load_data, save_data
from jaxslam.sim import get_scenario, simulate


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    s = get_scenario("bench", steps=30)
    data = simulate(s, 2, jax.random.PRNGKey(0))
    path = tmp_path_factory.mktemp("data") / "bench.npz"
    save_data(path, data, DataMeta(s.motion, s.sensor, s.noise(), s.initial_cov, s.name))
    return path, data, s


def test_round_trip(saved):
    path, data, s = saved
    got, meta = load_data(path)
    for a, b in zip(got[:-1], data[:-1]):
        np.testing.assert_array_equal(a, b)
    assert got.dt == data.dt and meta.motion == s.motion and meta.sensor == s.sensor
    assert meta.noise == s.noise() and meta.scenario == "bench"


def _rewrite(path, tmp_path, **changes):
    with np.load(path) as f:
        content = {k: f[k] for k in f.files}
    for k, v in changes.items():
        if v is None:
            content.pop(k)
        else:
            content[k] = v
    out = tmp_path / "bad.npz"
    np.savez(out, **content)
    return out


def test_bad_files_are_clear_errors(saved, tmp_path):
    path, data, _ = saved
    with pytest.raises(ValueError, match="does not exist"):
        load_data(tmp_path / "missing.npz")
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"not a zip file at all")
    with pytest.raises(ValueError, match="not a readable"):
        load_data(corrupt)
    with pytest.raises(ValueError, match="missing controls"):
        load_data(_rewrite(path, tmp_path, controls=None))
    z = data.z.copy()
    z[0, 5, 0, 0] = np.nan
    valid = data.valid.copy()
    valid[0, 5, 0] = True
    with pytest.raises(ValueError, match=r"z is NaN or infinite in 1 valid slots \(first at run 0, step 5, slot 0\)"):
        load_data(_rewrite(path, tmp_path, z=z, valid=valid))
    with pytest.raises(ValueError, match="z must have shape"):
        load_data(_rewrite(path, tmp_path, z=data.z[:, :, :, :1]))
    with pytest.raises(ValueError, match="unknown motion model"):
        load_data(_rewrite(path, tmp_path, motion_model=np.str_("teleport")))
    label = data.label.copy()
    label[0, 0, :2] = 3
    valid = data.valid.copy()
    valid[0, 0, :2] = True
    label[1, 7, 2:4] = 5
    valid[1, 7, 2:4] = True
    with pytest.raises(ValueError, match="landmark label 3 appears twice in the scan of run 0, step 0"):
        load_data(_rewrite(path, tmp_path, label=label, valid=valid))
    with pytest.raises(ValueError, match="initial_cov is not positive semi-definite"):
        load_data(_rewrite(path, tmp_path, initial_cov=-np.eye(3)))


def test_file_values_get_the_command_line_checks(saved, tmp_path):
    path, data, _ = saved
    for sigma in (0.0, -0.1):
        with pytest.raises(ValueError, match=f"sigma_r must be a positive number, got {sigma}"):
            load_data(_rewrite(path, tmp_path, sigma_r=np.float64(sigma)))
    with pytest.raises(ValueError, match=r"controls has shape \(2, 29, 2\), but z, valid, label, truth_pose have 2 runs x 30 steps"):
        load_data(_rewrite(path, tmp_path, controls=data.controls[:, 1:]))
    controls = data.controls.copy()
    controls[1, 12, 0] = np.inf
    with pytest.raises(ValueError, match=r"controls contains 1 NaN or infinite values \(first at run 1, step 12\)"):
        load_data(_rewrite(path, tmp_path, controls=controls))
    s = get_scenario("bench", steps=30)
    with pytest.raises(ValueError, match="sigma_w must be a positive number"):
        save_data(tmp_path / "w.npz", data, DataMeta(s.motion, s.sensor, dict(s.noise(), sigma_w=0.0), s.initial_cov))
    assert not list(tmp_path.glob("*w.npz*"))
