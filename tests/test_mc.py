import dataclasses
import functools
import inspect
import math
import struct
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam import mc
from jaxslam.filters.base import run
from jaxslam.filters.registry import make_filter
from jaxslam.sim import get_scenario, simulate
from jaxslam.types import Gaussian, Observations
from compiled import run_jit


def _built(s):
    return make_filter("ekf", s.motion, s.sensor, len(s.landmarks), s.dt, s.control_cov, s.meas_cov)


def test_ekf_is_consistent_on_bench_with_small_heading_noise():
    """100 runs, 200 steps; with 0.5 deg/s turn-rate noise the linearisation errors
    are negligible and the pose ANEES stays inside its 95 % bounds (seen: 95.5 % of
    the steps; ANEES 2.76, 2.79, 2.85 with keys 7, 8, 9, bounds [2.54, 3.50])."""
    s = dataclasses.replace(get_scenario("bench", steps=200), sigma_w=math.radians(0.5))
    res = mc.run_monte_carlo(*_built(s), mc.scenario_source(s, jax.random.PRNGKey(7)), 100, initial_cov=s.initial_cov, chunk=50, progress=False)
    summary = mc.summarize(res, filter_name="ekf", scenario="bench", wall_s=0.0)
    lo, hi = summary["anees_pose_bounds"]
    assert lo < summary["anees_pose"] < hi
    assert summary["frac_inside_pose"] > 0.85
    assert 0.9 < summary["anis"] < 1.1 and summary["frac_inside_nis"] > 0.85
    assert 0.8 < summary["anees_map_final"] < 1.25


def test_runner_is_chunk_independent_and_equals_single_runs():
    s = get_scenario("bench", steps=50)
    filt, params = _built(s)
    source = mc.scenario_source(s, jax.random.PRNGKey(1))
    a = mc.run_monte_carlo(filt, params, source, 5, initial_cov=s.initial_cov, chunk=2, progress=False)
    b = mc.run_monte_carlo(filt, params, source, 5, initial_cov=s.initial_cov, chunk=5, progress=False)
    np.testing.assert_allclose(a.pose_mean, b.pose_mean, atol=1e-12)
    np.testing.assert_allclose(a.nees_pose, b.nees_pose, atol=1e-9)
    data = simulate(s, 5, jax.random.PRNGKey(1))
    _, out = run_jit(filt, params, Gaussian(jnp.asarray(data.initial_pose[3]), jnp.asarray(s.initial_cov)), jnp.asarray(data.controls[3]), Observations(*(jnp.asarray(x[3]) for x in (data.z, data.valid, data.label))))
    np.testing.assert_allclose(a.pose_mean[3], out.core.pose_mean, atol=1e-12)


def test_bad_filter_inputs_are_clear_errors():
    s = get_scenario("bench", steps=10)
    filt, params = _built(s)
    data = simulate(s, 1, jax.random.PRNGKey(0))
    u = jnp.asarray(data.controls[0])
    obs = Observations(jnp.asarray(data.z[0]), jnp.asarray(data.valid[0]), jnp.asarray(data.label[0]))
    prior = Gaussian(jnp.zeros(3), jnp.zeros((3, 3)))
    filter_run = lambda params=params, prior=prior, u=u, obs=obs: run(filt, params, prior, u, obs)  # noqa: E731
    with pytest.raises(ValueError, match=r"controls must have shape \(T, 2\)"):
        filter_run(u=u[:, :1])
    with pytest.raises(ValueError, match="observations.z must have shape"):
        filter_run(obs=obs._replace(z=obs.z[:5]))
    with pytest.raises(ValueError, match="NaN"):
        filter_run(u=u.at[3, 0].set(jnp.nan))
    bad_r = params._replace(meas_cov=jnp.array([[1.0, 2.0], [2.0, 1.0]]))
    with pytest.raises(ValueError, match="meas_cov is not positive definite"):
        filter_run(params=bad_r)
    with pytest.raises(ValueError, match="meas_cov must be 2x2"):
        filter_run(params=params._replace(meas_cov=jnp.eye(3)))
    with pytest.raises(ValueError, match="prior must have"):
        filter_run(prior=Gaussian(jnp.zeros(2), jnp.zeros((2, 2))))


def _count_filtered(monkeypatch) -> list:
    """The first runs of the chunks filtered from now on (stored runs are not filtered)."""
    filtered = []
    inner = mc._filter_chunk
    signature = inspect.signature(inner)

    def counting(*args, **kwargs):
        filtered.append(signature.bind(*args, **kwargs).arguments["start"])
        return inner(*args, **kwargs)

    monkeypatch.setattr(mc, "_filter_chunk", counting)
    return filtered


def _small_study():
    """(scenario, (filter, params), run source) of the stored-runs tests: `bench` with 4 landmarks, 10 steps."""
    s = get_scenario("bench", steps=10, num_landmarks=4)
    return s, _built(s), mc.scenario_source(s, jax.random.PRNGKey(2))


def test_stored_runs_are_reused_across_chunk_sizes_and_run_counts(tmp_path, monkeypatch):
    s, built, source = _small_study()
    fresh = mc.run_monte_carlo(*built, source, 7, initial_cov=s.initial_cov, chunk=4, progress=False)
    filtered = _count_filtered(monkeypatch)
    study = functools.partial(mc.run_monte_carlo, *built, source, initial_cov=s.initial_cov, out_dir=str(tmp_path), fingerprint={"study": 1}, progress=False)
    study(3, chunk=2)
    assert filtered == [0, 2]
    filtered.clear()
    grown = study(7, chunk=4)  # runs 0-2 from disk, 3 fills the first chunk, 4-6 the second
    assert filtered == [3, 4]
    for name in ("pose_mean", "nees_pose", "log_likelihood", "map_means"):
        np.testing.assert_allclose(getattr(grown, name), getattr(fresh, name), rtol=0, atol=1e-12)
    filtered.clear()
    again = study(5, chunk=5)  # every run on disk, some from the middle of a stored file
    assert filtered == []
    np.testing.assert_allclose(again.pose_mean, fresh.pose_mean[:5], rtol=0, atol=0)
    filtered.clear()
    with pytest.warns(UserWarning, match="replacing the 4 stored chunk file"):
        study(2, chunk=2, fingerprint={"study": 2})  # another study clears the store
    assert filtered == [0]


def test_shares_of_processes_together_are_the_study(tmp_path, monkeypatch):
    s, built, source = _small_study()
    fresh = mc.run_monte_carlo(*built, source, 5, initial_cov=s.initial_cov, chunk=2, progress=False)
    filtered = _count_filtered(monkeypatch)
    options = dict(initial_cov=s.initial_cov, chunk=2, out_dir=str(tmp_path), fingerprint={"study": 1}, progress=False)
    mc.prepare_chunk_store(str(tmp_path), {"study": 1})
    assert mc.store_share(*built, source, 5, (0, 2), **options) == 3  # chunks 0 and 2 of 3: runs 0, 1, 4
    assert filtered == [0, 4]
    assert mc.missing_runs(str(tmp_path), {"study": 1}, 5) == [(2, 4)]
    with pytest.raises(ValueError, match="holds the chunks of another study"):
        mc.store_share(*built, source, 5, (1, 2), **{**options, "fingerprint": {"study": 2}})
    assert mc.store_share(*built, source, 5, (1, 2), **options) == 2
    assert filtered == [0, 4, 2] and mc.missing_runs(str(tmp_path), {"study": 1}, 5) == []
    whole = mc.run_monte_carlo(*built, source, 5, **options)
    assert filtered == [0, 4, 2]  # read from the store, nothing filtered again
    for name, value in whole._asdict().items():
        if value is not None:
            np.testing.assert_array_equal(value, getattr(fresh, name))


def _flip_last_byte(path, member: str) -> None:
    """Corrupt the stored bytes of one member of an uncompressed .npz (its zip directory stays intact)."""
    with zipfile.ZipFile(path) as z:
        info = z.getinfo(member)
    raw = bytearray(path.read_bytes())
    name_len, extra_len = struct.unpack("<HH", raw[info.header_offset + 26 : info.header_offset + 30])
    raw[info.header_offset + 30 + name_len + extra_len + info.compress_size - 1] ^= 0xFF
    path.write_bytes(bytes(raw))


def test_unreadable_chunks_are_recomputed(tmp_path, monkeypatch):
    s = get_scenario("bench", steps=10, num_landmarks=4)
    study = functools.partial(mc.run_monte_carlo, *_built(s), mc.scenario_source(s, jax.random.PRNGKey(2)), 4, initial_cov=s.initial_cov, chunk=2, out_dir=str(tmp_path), progress=False)
    fresh = study()
    chunks = tmp_path / "chunks"
    truncated = chunks / "chunk_0000000.npz"
    truncated.write_bytes(truncated.read_bytes()[: truncated.stat().st_size // 2])
    _flip_last_byte(chunks / "chunk_0000002.npz", "pose_mean.npy")  # found only when its runs are read
    filtered = _count_filtered(monkeypatch)
    with pytest.warns(UserWarning, match="unreadable") as caught:
        again = study()
    assert filtered == [0, 2] and sum("unreadable" in str(w.message) for w in caught) == 2
    for name in ("pose_mean", "nees_pose", "log_likelihood", "map_means"):
        np.testing.assert_array_equal(getattr(again, name), getattr(fresh, name))
    filtered.clear()
    study()
    assert filtered == []


def test_precision_is_part_of_the_store(tmp_path):
    """Chunks filtered in float64 are not reused by a float32 study (and the reverse)."""
    mc._ChunkStore(str(tmp_path), {"study": 1}).save(0, {"overflow": np.zeros(2, np.int32)})
    assert mc._ChunkStore(str(tmp_path), {"study": 1}).rows(0, 2) is not None
    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.warns(UserWarning, match=r"replacing the 1 stored chunk file\(s\) of another study"):
            single = mc._ChunkStore(str(tmp_path), {"study": 1})
    finally:
        jax.config.update("jax_enable_x64", True)
    assert single.rows(0, 2) is None and not list((tmp_path / "chunks").glob("chunk_*"))
