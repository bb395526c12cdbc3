"""Monte-Carlo runner: simulate (or load) and filter R runs in cache-sized
chunks, with a progress bar, writing each finished chunk to disk so that an
interrupted study keeps its finished work and resumes where it stopped.

Within a chunk the filter is vmapped over runs (one compilation for all
chunks: a short last chunk is padded). Run r is simulated from
`fold_in(key, r)` and filtered with `fold_in(filter_key, r)`, so results do
not depend on the chunk size, nor on how the chunks are split over processes
(`store_share`: each process filters its share into a shared store, and one
`run_monte_carlo` then reads the whole study from it).
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import re
import time
import warnings
import zipfile
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float, PRNGKeyArray, PyTree
from tqdm.auto import tqdm

from jaxslam.analysis import consistency_summary, gospa_batch, map_nees, pose_nees, rmse_overall, rmse_over_time
from jaxslam.analysis.run_metrics import RunTruth, run_metrics, study_summary
from jaxslam.files import json_text, write_json, write_npz
from jaxslam.filters.base import Filter, run
from jaxslam.linalg import is_full_rank
from jaxslam.sim.simulate import simulate
from jaxslam.types import Gaussian, Observations, Scenario, SimData, Truth

RunSource = Callable[[int, int], SimData]
"""(first_run, count) -> SimData of those runs."""


class StudyResult(NamedTuple):
    """Per-run results (NumPy), R runs, T steps, L landmarks.

    pose_mean (R, T, 3), pose_cov (R, T, 3, 3), log_likelihood (R, T), map_means (R, L, 2), map_covs (R, L, 2, 2), map_active (R, L),
    overflow (R,) dropped observations, nees_pose (R, T) and nees_map_final
    (R,) (NaN without truth), truth_pose (R, T, 3) or None, landmarks (R, L, 2) or None.
    Filters with an innovation (`jaxslam.types.NormalisedInnovation`) add nis, nis_dof (R, T).
    Filters with unknown association add (None otherwise) association_right and
    association_observations, association_mispaired (R,): observations
    labelled right (see `jaxslam.analysis.association`; needs labelled
    truth), in all, and paired with a wrong landmark;
    association_detections, association_detections_right,
    association_clutter, association_clutter_paired (R,): observations of
    true landmarks, of which labelled right, clutter, of which paired;
    landmarks_created (R,); association_truncated (R,) scans whose search
    stopped at its effort bound. With simulated labels: landmarks_seen (R, L
    true) whether each true landmark was observed in the run, true_count_seen
    (R, T) how many had been by each step; filters that estimate the number
    of landmarks (RB-PHD-SLAM) add landmark_count (R, T); EKF-SLAM with an
    innovation gate adds observations_gated (R,) observations it left out;
    information filters add info_nonzeros and info_entries (R, T), the fill-in
    of their information matrix (`jaxslam.types.InformationSparsity`);
    mixture filters add mixture_capped (R,), the steps at which the capacity
    cap dropped a component, and mixture_components (R,), the most
    components a particle held (`jaxslam.types.MixtureUse`).
    """

    pose_mean: np.ndarray
    pose_cov: np.ndarray
    log_likelihood: np.ndarray
    map_means: np.ndarray
    map_covs: np.ndarray
    map_active: np.ndarray
    overflow: np.ndarray
    nees_pose: np.ndarray
    nees_map_final: np.ndarray
    truth_pose: np.ndarray | None
    landmarks: np.ndarray | None
    nis: np.ndarray | None = None
    nis_dof: np.ndarray | None = None
    association_right: np.ndarray | None = None
    association_observations: np.ndarray | None = None
    association_mispaired: np.ndarray | None = None
    association_detections: np.ndarray | None = None
    association_detections_right: np.ndarray | None = None
    association_clutter: np.ndarray | None = None
    association_clutter_paired: np.ndarray | None = None
    landmarks_created: np.ndarray | None = None
    association_truncated: np.ndarray | None = None
    landmarks_seen: np.ndarray | None = None
    true_count_seen: np.ndarray | None = None
    landmark_count: np.ndarray | None = None
    observations_gated: np.ndarray | None = None
    info_nonzeros: np.ndarray | None = None
    info_entries: np.ndarray | None = None
    mixture_capped: np.ndarray | None = None
    mixture_components: np.ndarray | None = None


def scenario_source(scenario: Scenario, key: PRNGKeyArray, max_obs: int | None = None) -> RunSource:
    """Runs simulated on demand from `scenario` with the study's key."""
    return lambda first, count: simulate(scenario, count, key, first_run=first, max_obs=max_obs)


def data_source(data: SimData) -> RunSource:
    """Runs taken from loaded data."""
    return lambda first, count: data.select(slice(first, first + count))


def _pad(data: SimData, size: int) -> SimData:
    """Repeat the last run so the chunk has `size` runs (one compiled shape)."""
    extra = size - data.runs
    if extra == 0:
        return data
    grow = lambda a: None if a is None else np.concatenate([a, np.repeat(a[-1:], extra, axis=0)])  # noqa: E731
    return SimData(*(grow(a) for a in data[:-1]), data.dt)


def _fit_rows(a, rows: int):
    """a (r0, ...) cut or zero-padded to `rows` rows (the true landmarks in a map of another capacity)."""
    if a.shape[0] >= rows:
        return a[:rows]
    return jnp.concatenate([a, jnp.zeros((rows - a.shape[0],) + a.shape[1:], a.dtype)])


def _filter_run(filt: Filter, sequential: bool, params, prior_cov, x0, controls, obs: Observations, key, truth_pose, landmarks, has_truth) -> dict:
    """One run filtered, and its per-run results (the arrays of `StudyResult`)."""
    truth = Truth(truth_pose, landmarks) if filt.needs_truth else None
    filter_one = functools.partial(run, filt)
    if sequential:
        filter_one = jax.custom_batching.sequential_vmap(filter_one)
    final, out = filter_one(params, Gaussian(x0, prior_cov.astype(x0.dtype)), controls, obs, key if filt.uses_key else None, truth)
    estimate = filt.final_map(final)
    core = out.core
    # the NEES of a singular pose covariance (e.g. the first step from an exactly
    # known pose) is undefined: NaN, left out of the averages
    nees_p = jnp.where(has_truth & is_full_rank(core.pose_cov[:, :3, :3]), pose_nees(core.pose_mean, core.pose_cov, truth_pose), jnp.nan)
    nees_m = jnp.nan
    if estimate.joint_cov is not None and filt.labelled_map:  # map slot i is true landmark i
        true_slots = _fit_rows(landmarks, estimate.means.shape[0])
        nees_m = jnp.where(has_truth, map_nees(estimate.means, estimate.joint_cov, true_slots, estimate.active)[0], jnp.nan)
    steps, true_count = controls.shape[0], landmarks.shape[0]
    seen = jnp.zeros((steps, true_count + 1), bool)
    seen = seen.at[jnp.arange(steps)[:, None], jnp.where(obs.valid & (obs.label >= 0), obs.label, true_count)].set(True, mode="drop")
    seen = jax.lax.cummax(seen[:, :-1].astype(jnp.int32), axis=0).astype(bool)
    return dict(
        **run_metrics(out, RunTruth(obs, true_count, estimate.means.shape[0])),
        landmarks_seen=seen[-1],
        true_count_seen=jnp.sum(seen, axis=1).astype(jnp.int32),
        pose_mean=core.pose_mean[:, :3],
        pose_cov=core.pose_cov[:, :3, :3],
        log_likelihood=core.log_likelihood,
        map_means=estimate.means,
        map_covs=estimate.covs,
        map_active=estimate.active,
        overflow=jnp.sum(core.overflow),
        nees_pose=nees_p,
        nees_map_final=nees_m,
    )


@functools.partial(jax.jit, static_argnums=(0, 1))
def _filter_runs(filt: Filter, sequential: bool, params, prior_cov, x0, controls, obs, keys, truth_pose, landmarks, has_truth) -> dict:
    """`_filter_run` vmapped over a chunk of runs; one compiled program per filter (hashable) and shapes,
    params and the initial covariance are inputs (changing them does not recompile)."""
    return jax.vmap(functools.partial(_filter_run, filt, sequential), in_axes=(None, None, 0, 0, 0, 0, 0, 0, None))(
        params, prior_cov, x0, controls, obs, keys, truth_pose, landmarks, has_truth
    )


def run_monte_carlo(
    filt: Filter,
    params: PyTree,
    source: RunSource,
    runs: int,
    *,
    initial_cov: Float[ArrayLike, "D D"],
    key: PRNGKeyArray | None = None,
    chunk: int = 50,
    out_dir: str | None = None,
    fingerprint: dict | None = None,
    progress: bool = True,
    num_landmarks: int | None = None,
    sequential: bool = False,
) -> StudyResult:
    """Filter `runs` runs from `source` with the filter `filt` and its `params`, `chunk` runs at a time.

    With `out_dir`, every finished chunk is saved to out_dir/chunks/ together
    with a manifest holding `fingerprint` (a JSON-able description of the
    study) and the precision (`precision()`); a later call with the same
    fingerprint and precision reuses the saved runs, also with another
    `chunk` or more `runs` (only the runs not on disk are filtered).
    sequential: filter the runs of a chunk one after the other
    (`jax.custom_batching.sequential_vmap`) rather than vmapped: on the CPU
    a vmapped filter pays for both branches of every `lax.cond` and for the
    longest of every batched while loop, which costs more than it saves for
    filters already vectorised over particles (RB-PHD-SLAM's mixture
    reduction, JCBB).
    """
    store = _ChunkStore(out_dir, fingerprint) if out_dir else None
    parts, truths, lms = _filter_chunks(filt, params, source, runs, _chunk_starts(runs, chunk), initial_cov=initial_cov, key=key, chunk=chunk, store=store, progress=progress, num_landmarks=num_landmarks, sequential=sequential)
    merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    truth = None if truths[0] is None else np.concatenate(truths)
    landmarks = None if lms[0] is None else np.concatenate(lms)
    return StudyResult(**merged, truth_pose=truth, landmarks=landmarks)


def store_share(
    filt: Filter,
    params: PyTree,
    source: RunSource,
    runs: int,
    share: tuple[int, int],
    *,
    initial_cov: Float[ArrayLike, "D D"],
    out_dir: str,
    key: PRNGKeyArray | None = None,
    chunk: int = 50,
    fingerprint: dict | None = None,
    progress: bool = True,
    num_landmarks: int | None = None,
    sequential: bool = False,
) -> int:
    """Filter one process's share of the study `run_monte_carlo` would run with the same arguments, and store it.

    share (I, P): of the study's chunks (runs c*chunk .. (c+1)*chunk - 1),
    filter those with c % P == I (the runs already stored are kept) into
    out_dir/chunks; `run_monte_carlo` on one process then reads them all
    from there. Run r's keys are its own (`fold_in(key, r)`), so the shares
    together equal one study. Every process must be given the same study:
    a store that already belongs to another one (another fingerprint or
    precision) is a ValueError, not replaced; process 0 prepares the store
    (`prepare_chunk_store`) before the others open it. Returns the number
    of runs in the share.
    """
    index, count = share
    starts = _chunk_starts(runs, chunk)[index::count]
    _filter_chunks(filt, params, source, runs, starts, initial_cov=initial_cov, key=key, chunk=chunk, store=_ChunkStore(out_dir, fingerprint, replace=False), progress=progress, num_landmarks=num_landmarks, sequential=sequential)
    return sum(min(chunk, runs - start) for start in starts)


def prepare_chunk_store(out_dir: str, fingerprint: dict | None) -> None:
    """Make out_dir/chunks the store of the study `fingerprint` (another study's chunk files removed, with a warning)."""
    _ChunkStore(out_dir, fingerprint)


def missing_runs(out_dir: str, fingerprint: dict | None, runs: int) -> list[tuple[int, int]]:
    """The ranges [first, end) of runs 0..runs-1 that out_dir/chunks does not hold for the study `fingerprint`."""
    store, gaps, pos = _ChunkStore(out_dir, fingerprint, replace=False), [], 0
    while pos < runs:
        stored = [last for first, (last, _) in store.ranges.items() if first <= pos < last]
        if stored:
            pos = max(stored)
        else:
            end = store.next_start(pos, runs)
            gaps.append((pos, end))
            pos = end
    return gaps


def _chunk_starts(runs: int, chunk: int) -> range:
    """First runs of the study's chunks; one-line ValueErrors for a run count or chunk size below 1."""
    if runs < 1:
        raise ValueError(f"runs must be positive, got {runs}")
    if chunk < 1:
        raise ValueError(f"chunk must be positive, got {chunk}")
    return range(0, runs, min(chunk, runs))


def _filter_chunks(filt: Filter, params, source: RunSource, runs: int, starts, *, initial_cov, key, chunk: int, store, progress: bool, num_landmarks, sequential: bool):
    """The per-run arrays (a list of parts, in run order), true poses and landmarks (per chunk) of the chunks
    starting at `starts`: the stored runs read from `store`, the others filtered (and stored)."""
    chunk = min(chunk, runs)
    filter_key = jax.random.PRNGKey(0) if key is None else key
    parts, truths, lms = [], [], []
    for start in tqdm(starts, desc=f"chunks of {chunk} runs", unit="chunk", disable=not progress, leave=False):
        count = min(chunk, runs - start)
        data = source(start, count)
        truths.append(data.truth_pose)
        lms.append(data.landmarks)
        pos = start
        while pos < start + count:  # stored runs first, then the gap up to the next stored run
            part = store.rows(pos, start + count) if store else None
            if part is None:
                end = store.next_start(pos, start + count) if store else start + count
                sub = data.select(slice(pos - start, end - start))
                part = {k: v[: end - pos] for k, v in _filter_chunk(filt, params, initial_cov, _pad(sub, chunk), filter_key, pos, num_landmarks, sequential).items()}
                if store:
                    store.save(pos, part)
            parts.append(part)
            pos += len(part["overflow"])
    return parts, truths, lms


def _filter_chunk(filt: Filter, params, initial_cov, data: SimData, filter_key, start: int, num_landmarks, sequential: bool):
    r = data.runs
    keys = jax.vmap(lambda i: jax.random.fold_in(filter_key, i))(jnp.arange(start, start + r))
    has_truth = data.truth_pose is not None
    if filt.needs_truth and not (has_truth and data.landmarks is not None):
        raise ValueError(f"filter {filt.name!r} linearises at the true states and needs the true poses and landmarks; the data has no truth")
    truth = data.truth_pose if has_truth else np.zeros(data.controls.shape[:2] + (3,))
    n_lm = num_landmarks if num_landmarks is not None else (data.landmarks.shape[1] if data.landmarks is not None else 1)
    lms = data.landmarks if data.landmarks is not None and has_truth else np.zeros((r, n_lm, 2))
    obs = Observations(jnp.asarray(data.z), jnp.asarray(data.valid), jnp.asarray(data.label, dtype=jnp.int32))
    x0 = jnp.asarray(data.initial_pose)
    out = _filter_runs(filt, sequential, params, jnp.asarray(initial_cov), x0, jnp.asarray(data.controls), obs, keys, jnp.asarray(truth), jnp.asarray(lms), has_truth and data.landmarks is not None)
    return {k: np.asarray(v) for k, v in out.items()}


CHUNK_FORMAT = 2
"""Version of the saved chunks' contents: chunks saved under another are recomputed."""
UNREADABLE = (OSError, EOFError, ValueError, KeyError, NotImplementedError, zipfile.BadZipFile)
"""What reading a truncated or corrupt chunk file raises (zipfile raises NotImplementedError for a
damaged header that names an unknown compression method)."""
CHUNK_NAME = re.compile(r"chunk_(\d+)\.npz")
"""Name of a stored chunk file; the number is its first run."""


def precision() -> str:
    """"f64" or "f32": the floating-point precision JAX computes in (jax_enable_x64)."""
    return "f64" if jax.config.jax_enable_x64 else "f32"


class _ChunkStore:
    """Finished runs on disk: out_dir/chunks/chunk_<first run>.npz, each holding
    the per-run arrays of consecutive runs, and a manifest with the study's
    fingerprint and precision. Stored runs are reused whatever chunk size or
    run count wrote them (results depend on neither); a manifest with another
    fingerprint, precision or format clears the store, and a chunk that cannot
    be read is deleted (with a warning) so that its runs are recomputed.
    With replace=False a manifest of another study is a ValueError instead (the
    processes of one study open the store that its process 0 prepared)."""

    def __init__(self, out_dir: str, fingerprint: dict | None, replace: bool = True):
        self.dir = os.path.join(out_dir, "chunks")
        os.makedirs(self.dir, exist_ok=True)
        manifest = os.path.join(self.dir, "manifest.json")
        want = json.loads(json_text({"fingerprint": fingerprint, "format": CHUNK_FORMAT, "dtype": precision()}))
        names = sorted(n for n in os.listdir(self.dir) if CHUNK_NAME.fullmatch(n))
        if os.path.exists(manifest):
            try:
                with open(manifest) as f:
                    have = json.load(f)
            except (OSError, ValueError):
                have = None
            if not isinstance(have, dict) or {k: have.get(k) for k in want} != want:
                if not replace:
                    raise ValueError(f"{self.dir} holds the chunks of another study (other options or precision): every process of a study must be given the same options")
                if names:
                    warnings.warn(f"{self.dir}: replacing the {len(names)} stored chunk file(s) of another study (other options or precision)", stacklevel=3)
                for name in names:
                    os.remove(os.path.join(self.dir, name))
                names = []
        write_json(manifest, want, indent=1)
        self.ranges = {}  # first run -> (end, path) of every complete stored file
        for name in names:
            path = os.path.join(self.dir, name)
            first = int(CHUNK_NAME.fullmatch(name)[1])
            try:
                with open(path, "rb") as file, np.load(file) as f:
                    self.ranges[first] = (first + len(f["overflow"]), path)
            except UNREADABLE as err:
                self._discard(path, err)

    def _discard(self, path: str, err: Exception) -> None:
        """Delete an unreadable chunk file, saying so: its runs are recomputed."""
        warnings.warn(f"chunk {path} is unreadable ({type(err).__name__}: {err}); its runs are recomputed", stacklevel=4)
        with contextlib.suppress(FileNotFoundError):
            os.remove(path)

    def rows(self, pos: int, end: int):
        """The stored arrays of runs pos.. (at most up to `end`), or None if run `pos` is not stored (or its file is unreadable)."""
        for first, (last, path) in self.ranges.items():
            if first <= pos < last:
                try:
                    with open(path, "rb") as file, np.load(file) as f:
                        stored = {k: f[k] for k in f.files}
                    if any(np.shape(a)[:1] != (last - first,) for a in stored.values()):
                        raise ValueError(f"arrays of other lengths than its {last - first} runs")
                except UNREADABLE as err:
                    del self.ranges[first]
                    self._discard(path, err)
                    return None
                return {k: a[pos - first : min(last, end) - first] for k, a in stored.items()}
        return None

    def next_start(self, pos: int, end: int) -> int:
        """The first stored run after `pos`, or `end`."""
        return min([first for first in self.ranges if pos < first < end], default=end)

    def save(self, first: int, part: dict):
        path = os.path.join(self.dir, f"chunk_{first:07d}.npz")
        write_npz(path, part)
        self.ranges[first] = (first + len(part["overflow"]), path)


GOSPA_DEFAULTS = {"c": 20.0, "p": 2, "alpha": 2}
"""Final-map GOSPA settings of the summaries (cut-off c [m], order p, alpha)."""


def final_map_gospa(result: StudyResult, c: float = 20.0, p: int = 2, alpha: int = 2) -> dict:
    """GOSPA of each run's final map against the true landmarks it observed:
    {"distance", "localisation", "missed", "false"} arrays (R,) (distance [m], parts [m^p])."""
    g = gospa_batch(result.landmarks, result.landmarks_seen, result.map_means, result.map_active, c=c, p=p, alpha=alpha)
    return {"distance": g.distance, "localisation": g.localisation, "missed": g.missed, "false": g.false}


def summarize(result: StudyResult, *, filter_name: str, scenario: str, wall_s: float, confidence: float = 0.95, gospa: dict | None = None) -> dict:
    """The study's summary.json content (accuracy and consistency need truth;
    `dtype`: "f64" or "f32", the precision of the estimates).

    The entries of the metrics of the filter's extras come from
    `jaxslam.analysis.run_metrics.study_summary` (e.g. `anis`,
    `association_accuracy`, `landmark_count_final`). With true landmarks:
    `gospa_final` (mean over runs of the final-map GOSPA, settings `gospa`
    or GOSPA_DEFAULTS) and `gospa_parts_final`.
    """
    runs, steps = result.pose_mean.shape[:2]
    summary = {"filter": filter_name, "scenario": scenario, "runs": int(runs), "steps": int(steps), "dtype": f"f{8 * result.pose_mean.dtype.itemsize}", "wall_s": float(wall_s)}
    summary["overflow_observations"] = int(result.overflow.sum())
    summary["landmarks_active_final_mean"] = float(result.map_active.sum(-1).mean())
    if result.truth_pose is not None:
        acc = rmse_overall(result.pose_mean, result.truth_pose)
        cons = _consistency(result, confidence)
        summary.update(
            pos_rmse_m=float(acc["pos_rmse_m"]),
            heading_rmse_deg=float(acc["heading_rmse_deg"]),
            anees_pose=cons["anees_pose"],
            anees_pose_bounds=[float(b) for b in cons["anees_pose_bounds"]],
            frac_inside_pose=cons["frac_inside_pose"],
        )
        if np.any(np.isfinite(result.nees_map_final)):
            summary["anees_map_final"] = float(np.nanmean(result.nees_map_final / np.maximum(2 * result.map_active.sum(-1), 1)))
    summary.update(study_summary(result._asdict(), confidence))
    if result.landmarks is not None and result.landmarks_seen is not None:
        settings = {**GOSPA_DEFAULTS, **(gospa or {})}
        g = final_map_gospa(result, **settings)
        summary["gospa_final"] = float(g["distance"].mean())
        summary["gospa_parts_final"] = {k: float(g[k].mean()) for k in ("localisation", "missed", "false")}
        summary["gospa_settings"] = settings
    summary["log_likelihood_per_run"] = float(result.log_likelihood.sum(-1).mean())
    return summary


def _consistency(result: StudyResult, confidence: float) -> dict:
    """`consistency_summary` of a study: pose NEES (NaN without truth) and NIS (zero dof for a filter without one)."""
    nees = result.nees_pose if result.truth_pose is not None else np.full(result.log_likelihood.shape, np.nan)
    nis, dof = (result.nis, result.nis_dof) if result.nis is not None else (np.zeros(nees.shape), np.zeros(nees.shape))
    return consistency_summary(nees, nis, dof, confidence=confidence)


def write_figures(result: StudyResult, out_dir: str, *, dt: float, label: str, scenario: str | None = None, confidence: float = 0.95) -> list[str]:
    """Trajectory-and-map of run 0, ANEES/ANIS over time, RMSE over time (PNG paths), titled with the
    filter `label`, the `scenario` and the run count."""
    from jaxslam import plotting

    runs = result.pose_mean.shape[0]
    study = f"{label} on {scenario}" if scenario else label
    title = f"{study}, {runs} run{'s' if runs != 1 else ''}"
    t = dt * np.arange(1, result.pose_mean.shape[1] + 1)
    paths = []
    if result.truth_pose is not None and result.landmarks is not None:
        paths.append(
            plotting.plot_trajectory_map(
                os.path.join(out_dir, "trajectory.png"),
                result.truth_pose[0],
                result.pose_mean[0],
                result.landmarks[0],
                result.map_means[0],
                result.map_covs[0],
                result.map_active[0],
                pose_covs=result.pose_cov[0],
                title=f"{study}: run 0 of {runs}",
            )
        )
    cons = _consistency(result, confidence)
    pose_test, nis_test = cons["pose_test"], (cons["nis_test"] if result.nis is not None else None)
    if result.truth_pose is not None:
        paths.append(
            plotting.plot_consistency(
                os.path.join(out_dir, "consistency.png"),
                t,
                pose_test.average,
                (pose_test.lower, pose_test.upper),
                anis=None if nis_test is None else nis_test.normalised,
                anis_bounds=None if nis_test is None else (nis_test.normalised_lower, nis_test.normalised_upper),
                label=label,
                title=title,
                bounds_label=f"{100 * confidence:g} % chi-square bounds",
            )
        )
        rm = rmse_over_time(result.pose_mean, result.truth_pose)
        rmse_path = os.path.join(out_dir, "rmse.png")
        paths.append(plotting.plot_rmse(rmse_path, t, np.asarray(rm["pos_rmse"]), np.rad2deg(np.asarray(rm["heading_rmse"])), label=label, title=title))
    return paths


def timed(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> tuple[Any, float]:
    """(result, wall seconds) of fn(*args, **kwargs)."""
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0
