"""Filter consistency: NEES, NIS and their chi-square tests over Monte-Carlo runs.

Follows Bar-Shalom, Li and Kirubarajan, "Estimation with Applications to
Tracking and Navigation" (2001), sec. 5.4. For a consistent filter the
normalised estimation error squared (NEES) of a d-dimensional estimate is
chi-square with d degrees of freedom; the sum over N independent runs is
chi-square with N d degrees of freedom, which gives two-sided bounds for the
Monte-Carlo average (ANEES). The normalised innovation squared (NIS) is tested
the same way, with degrees of freedom that vary with the number of
observations at each step.

The error functions (`nees`, `pose_nees`, `landmark_nees`, `map_nees`, ...)
are pure `jnp` code, broadcast over leading axes and usable under jit, vmap
and grad. The tests (`chi2_bounds`, `chi2_average_test`,
`consistency_summary`, `departure_time`) run on the host with NumPy and
SciPy, after the runs.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int
from scipy.stats import chi2

from jaxslam.linalg import cholesky, mahalanobis_sq, wrap_angle

__all__ = [
    "wrap_angle",
    "pose_error",
    "nees",
    "pose_nees",
    "position_nees",
    "landmark_nees",
    "map_nees",
    "chi2_bounds",
    "average_over_runs",
    "Chi2Test",
    "chi2_average_test",
    "consistency_summary",
    "departure_time",
]


def _check_last_dim(name, x, size):
    if x.ndim < 1 or x.shape[-1] != size:
        raise ValueError(f"{name} must have shape (..., {size}), got {x.shape}")


def pose_error(est: Float[ArrayLike, "*batch 3"], truth: Float[ArrayLike, "*batch 3"]) -> Float[Array, "*batch 3"]:
    """SE(2) pose error est - truth, (..., 3) as (x [m], y [m], heading [rad]).

    The heading difference is wrapped to (-pi, pi]; shapes broadcast.
    """
    est = jnp.asarray(est)
    truth = jnp.asarray(truth)
    _check_last_dim("est", est, 3)
    _check_last_dim("truth", truth, 3)
    diff = est - truth
    return diff.at[..., 2].set(wrap_angle(diff[..., 2]))


def nees(error: Float[ArrayLike, "*batch d"], cov: Float[ArrayLike, "*batch d d"]) -> Float[Array, "*batch"]:
    """Normalised error squared e^T P^{-1} e.

    error (..., d), cov (..., d, d) symmetric positive definite; leading axes
    broadcast. Computed with a Cholesky factor of the symmetrised cov and a
    triangular solve, never an inverse. A covariance that is not positive
    definite gives NaN.
    Returns (...).
    """
    error = jnp.asarray(error)
    cov = jnp.asarray(cov)
    if error.ndim < 1:
        raise ValueError(f"error must have shape (..., d), got {error.shape}")
    d = error.shape[-1]
    if cov.ndim < 2 or cov.shape[-2:] != (d, d):
        raise ValueError(
            f"cov must have shape (..., {d}, {d}) to match error {error.shape}, got {cov.shape}"
        )
    batch = jnp.broadcast_shapes(error.shape[:-1], cov.shape[:-2])
    error = jnp.broadcast_to(error, batch + (d,))
    cov = jnp.broadcast_to(cov, batch + (d, d))
    return mahalanobis_sq(cholesky(cov), error)


def pose_nees(mean: Float[ArrayLike, "*batch 3"], cov: Float[ArrayLike, "*batch 3 3"], truth: Float[ArrayLike, "*batch 3"]) -> Float[Array, "*batch"]:
    """NEES of SE(2) poses (d = 3).

    mean (..., 3), cov (..., 3, 3), truth (..., 3) as (x [m], y [m],
    heading [rad]); the heading error is wrapped. Returns (...).
    """
    return nees(pose_error(mean, truth), cov)


def position_nees(mean: Float[ArrayLike, "*batch k"], cov: Float[ArrayLike, "*batch k k"], truth: Float[ArrayLike, "*batch k"]) -> Float[Array, "*batch"]:
    """NEES of the x, y part of poses or points (d = 2).

    mean (..., k), cov (..., k, k), truth (..., k) with k >= 2; only the first
    two components and the top-left 2x2 block of cov are used. Returns (...).
    """
    mean = jnp.asarray(mean)
    cov = jnp.asarray(cov)
    truth = jnp.asarray(truth)
    for name, x in (("mean", mean), ("truth", truth)):
        if x.ndim < 1 or x.shape[-1] < 2:
            raise ValueError(f"{name} must have shape (..., k) with k >= 2, got {x.shape}")
    if cov.ndim < 2 or cov.shape[-1] < 2 or cov.shape[-1] != cov.shape[-2]:
        raise ValueError(f"cov must have shape (..., k, k) with k >= 2, got {cov.shape}")
    return nees(mean[..., :2] - truth[..., :2], cov[..., :2, :2])


def _check_landmarks(means, truth, active):
    _check_last_dim("means", means, 2)
    if means.ndim < 2:
        raise ValueError(f"means must have shape (..., L, 2), got {means.shape}")
    if truth.shape[-2:] != means.shape[-2:]:
        raise ValueError(f"truth must have shape (..., {means.shape[-2]}, 2), got {truth.shape}")
    if active.ndim < 1 or active.shape[-1] != means.shape[-2]:
        raise ValueError(f"active must have shape (..., {means.shape[-2]}), got {active.shape}")


def landmark_nees(
    means: Float[ArrayLike, "*batch L 2"], covs: Float[ArrayLike, "*batch L 2 2"], truth: Float[ArrayLike, "*batch L 2"], active: Bool[ArrayLike, "*batch L"]
) -> Float[Array, "*batch L"]:
    """Per-landmark position NEES (d = 2), NaN where a landmark is inactive.

    means (..., L, 2) [m], covs (..., L, 2, 2), truth (..., L, 2) [m],
    active (..., L) bool. Inactive landmarks are evaluated with an identity
    covariance and a zero error before masking, so their (possibly
    uninitialised) entries never reach a Cholesky factorisation and the
    gradient stays finite. Returns (..., L).
    """
    means = jnp.asarray(means)
    covs = jnp.asarray(covs)
    truth = jnp.asarray(truth)
    active = jnp.asarray(active).astype(bool)
    _check_landmarks(means, truth, active)
    if covs.ndim < 3 or covs.shape[-3:] != (means.shape[-2], 2, 2):
        raise ValueError(f"covs must have shape (..., {means.shape[-2]}, 2, 2), got {covs.shape}")
    error = jnp.where(active[..., None], means - truth, 0.0)
    safe_covs = jnp.where(active[..., None, None], covs, jnp.eye(2, dtype=covs.dtype))
    value = nees(error, safe_covs)
    return jnp.where(active, value, jnp.nan)


def map_nees(
    means: Float[ArrayLike, "*batch L 2"], map_cov: Float[ArrayLike, "*batch 2*L 2*L"], truth: Float[ArrayLike, "*batch L 2"], active: Bool[ArrayLike, "*batch L"]
) -> tuple[Float[Array, "*batch"], Int[Array, "*batch"]]:
    """Joint NEES of all active landmarks under the full map covariance.

    means (..., L, 2) [m], map_cov (..., 2L, 2L) ordered (x_1, y_1, x_2, ...),
    truth (..., L, 2) [m], active (..., L) bool. The rows and columns of
    inactive landmarks are replaced by identity and their errors by zero, so
    they add nothing. Returns (nees (...), dof (...)) with dof = 2 x the
    number of active landmarks; with no active landmark both are 0 (a
    chi-square variable with 0 degrees of freedom).
    """
    means = jnp.asarray(means)
    map_cov = jnp.asarray(map_cov)
    truth = jnp.asarray(truth)
    active = jnp.asarray(active).astype(bool)
    _check_landmarks(means, truth, active)
    n = 2 * means.shape[-2]
    if map_cov.ndim < 2 or map_cov.shape[-2:] != (n, n):
        raise ValueError(f"map_cov must have shape (..., {n}, {n}), got {map_cov.shape}")
    error = jnp.where(active[..., None], means - truth, 0.0)
    error = error.reshape(error.shape[:-2] + (n,))
    keep = jnp.repeat(active, 2, axis=-1)
    keep_block = keep[..., :, None] & keep[..., None, :]
    safe_cov = jnp.where(keep_block, map_cov, jnp.eye(n, dtype=map_cov.dtype))
    dof = 2 * jnp.sum(active, axis=-1)
    return nees(error, safe_cov), dof


def _check_confidence(confidence):
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")


def chi2_bounds(
    num_runs: int, dof: Float[ArrayLike, "*batch"], confidence: float = 0.95, normalise: bool = False
) -> tuple[float, float] | tuple[Float[np.ndarray, "*batch"], Float[np.ndarray, "*batch"]]:
    """Two-sided bounds for the average of num_runs chi-square(dof) values.

    N * ANEES ~ chi2(N dof), so lo = chi2.ppf((1-c)/2, N dof) / N and
    hi = chi2.ppf((1+c)/2, N dof) / N. dof may be a scalar or an array (for
    example the mean NIS dof over the runs at each step); entries with
    dof == 0 give NaN bounds (nothing to test). With normalise=True the
    bounds are divided by dof, for ANEES / dof (about 1 when consistent).
    NumPy, host side. Returns (lo, hi) as floats or arrays shaped like dof.
    """
    _check_confidence(confidence)
    if not np.isscalar(num_runs) or num_runs < 1:
        raise ValueError(f"num_runs must be a positive number, got {num_runs}")
    dof = np.asarray(dof, dtype=float)
    if np.any(dof < 0) or not np.all(np.isfinite(dof)):
        raise ValueError("dof must be finite and non-negative")
    total = np.where(dof > 0, num_runs * dof, np.nan)
    lo = chi2.ppf(0.5 * (1.0 - confidence), total) / num_runs
    hi = chi2.ppf(0.5 * (1.0 + confidence), total) / num_runs
    if normalise:
        lo = lo / np.where(dof > 0, dof, np.nan)
        hi = hi / np.where(dof > 0, dof, np.nan)
    if dof.ndim == 0:
        return float(lo), float(hi)
    return lo, hi


def average_over_runs(x: Float[ArrayLike, " R *batch"], mask: Bool[ArrayLike, " R *batch"] | None = None) -> Float[Array, "*batch"]:
    """Average over the leading (runs) axis, ignoring NaN and masked entries.

    x (R, ...), mask (R, ...) bool or None (True = use). Entries with no
    usable run are NaN. Returns (...).
    """
    x = jnp.asarray(x)
    if x.ndim < 1:
        raise ValueError(f"x must have a leading runs axis, got shape {x.shape}")
    use = jnp.isfinite(x)
    if mask is not None:
        mask = jnp.asarray(mask).astype(bool)
        if mask.shape != x.shape:
            raise ValueError(f"mask must have the shape of x {x.shape}, got {mask.shape}")
        use = use & mask
    count = jnp.sum(use, axis=0)
    total = jnp.sum(jnp.where(use, x, 0.0), axis=0)
    return jnp.where(count > 0, total / jnp.maximum(count, 1), jnp.nan)


class Chi2Test(NamedTuple):
    """Per-step chi-square test of a Monte-Carlo average, all fields (T,).

    average: mean over the usable runs (ANEES or ANIS); dof: mean degrees of
    freedom over those runs; lower, upper: bounds on `average`; inside: the
    average lies within [lower, upper]; valid: the step has something to
    test (total dof > 0); runs: the number of usable runs.
    """

    average: np.ndarray
    dof: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    inside: np.ndarray
    valid: np.ndarray
    runs: np.ndarray

    @property
    def normalised(self) -> Float[np.ndarray, " T"]:
        """average / dof (about 1 for a consistent filter), NaN where not valid."""
        return self.average / np.where(self.valid, self.dof, np.nan)

    @property
    def normalised_lower(self) -> Float[np.ndarray, " T"]:
        """lower / dof, the lower bound on `normalised`."""
        return self.lower / np.where(self.valid, self.dof, np.nan)

    @property
    def normalised_upper(self) -> Float[np.ndarray, " T"]:
        """upper / dof, the upper bound on `normalised`."""
        return self.upper / np.where(self.valid, self.dof, np.nan)

    @property
    def fraction_inside(self) -> float:
        """Fraction of the valid steps where the average lies inside the bounds."""
        n = int(np.sum(self.valid))
        return float(np.sum(self.inside & self.valid) / n) if n > 0 else float("nan")


def chi2_average_test(
    values: Float[ArrayLike, "R T"], dof: Float[ArrayLike, "R T"] | float, confidence: float = 0.95, mask: Bool[ArrayLike, "R T"] | None = None
) -> Chi2Test:
    """Test the per-step average over runs of chi-square distributed values.

    values (R, T) (NEES or NIS), dof (R, T) or a scalar: degrees of freedom of
    each value; mask (R, T) bool or None. A value is used where it is finite,
    its dof is positive and the mask allows it. At each step with S the sum
    of the n used values and D the sum of their dofs, S ~ chi2(D), so the
    average S / n has bounds chi2.ppf((1 -+ c)/2, D) / n. NumPy, host side.
    Returns a `Chi2Test`.
    """
    _check_confidence(confidence)
    values = np.asarray(values, dtype=float)
    if values.ndim != 2:
        raise ValueError(f"values must have shape (R, T), got {values.shape}")
    dof = np.broadcast_to(np.asarray(dof, dtype=float), values.shape)
    if np.any(dof < 0) or not np.all(np.isfinite(dof)):
        raise ValueError("dof must be finite and non-negative")
    use = np.isfinite(values) & (dof > 0)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != values.shape:
            raise ValueError(f"mask must have shape {values.shape}, got {mask.shape}")
        use &= mask
    runs = use.sum(axis=0)
    total = np.where(use, values, 0.0).sum(axis=0)
    total_dof = np.where(use, dof, 0.0).sum(axis=0)
    valid = total_dof > 0
    n = np.where(valid, runs, np.nan)
    df = np.where(valid, total_dof, np.nan)
    average = total / n
    lower = chi2.ppf(0.5 * (1.0 - confidence), df) / n
    upper = chi2.ppf(0.5 * (1.0 + confidence), df) / n
    inside = valid & (average >= lower) & (average <= upper)
    return Chi2Test(average, total_dof / n, lower, upper, inside, valid, runs)


def _mean_over_valid(x, valid):
    return float(np.mean(x[valid])) if np.any(valid) else float("nan")


def consistency_summary(
    nees_pose: Float[ArrayLike, "R T"],
    nis: Float[ArrayLike, "R T"],
    nis_dof: Float[ArrayLike, "R T"],
    confidence: float = 0.95,
    pose_dof: int = 3,
    mask: Bool[ArrayLike, "R T"] | None = None,
) -> dict:
    """Pose-NEES and NIS consistency of a Monte-Carlo study.

    nees_pose (R, T) pose NEES; nis (R, T) NIS; nis_dof (R, T) its degrees
    of freedom (2 x the number of observations used; 0 = no observation, the
    step is left out of that run); pose_dof: dof of the pose NEES; mask
    (R, T) bool or None selects the usable runs/steps of both. NaN entries
    are left out. NumPy, host side.

    Returns a dict with
      anees_pose: time average of the ANEES curve (about pose_dof);
      anees_pose_bounds: array [lo, hi], the per-step bounds for R runs;
      frac_inside_pose: fraction of steps with the ANEES curve inside its bounds;
      anis: time average of the dof-normalised ANIS (sum of NIS over runs /
        sum of dof), over steps with observations (about 1);
      frac_inside_nis: fraction of those steps inside the bounds
        chi2.ppf(q, total dof) / R compared with the mean NIS;
      pose_test, nis_test: the per-step `Chi2Test` curves for plotting.
    """
    nees_pose = np.asarray(nees_pose, dtype=float)
    nis = np.asarray(nis, dtype=float)
    if nees_pose.ndim != 2 or nis.shape != nees_pose.shape:
        raise ValueError(
            f"nees_pose and nis must both have shape (R, T), got {nees_pose.shape} and {nis.shape}"
        )
    if np.shape(nis_dof) != nis.shape:
        raise ValueError(f"nis_dof must have shape {nis.shape}, got {np.shape(nis_dof)}")
    pose_test = chi2_average_test(nees_pose, pose_dof, confidence, mask)
    nis_test = chi2_average_test(nis, nis_dof, confidence, mask)
    lo, hi = chi2_bounds(nees_pose.shape[0], pose_dof, confidence)
    return {
        "anees_pose": _mean_over_valid(pose_test.average, pose_test.valid),
        "anees_pose_bounds": np.array([lo, hi]),
        "frac_inside_pose": pose_test.fraction_inside,
        "anis": _mean_over_valid(nis_test.normalised, nis_test.valid),
        "frac_inside_nis": nis_test.fraction_inside,
        "pose_test": pose_test,
        "nis_test": nis_test,
    }


def departure_time(average: Float[ArrayLike, " T"], upper: Float[ArrayLike, " T"] | float, dt: float, persist_steps: int) -> float | None:
    """Time [s] at which a Monte-Carlo average (the ANEES, say) leaves its upper bound
    for good: the end (t + 1) dt of the first step t from which average (T,) stays
    above upper (scalar or (T,)) for persist_steps steps in a row, or to the last
    step when fewer remain. None if it never does.

    A consistent filter's average lies above a 95 % two-sided bound at 2.5 % of the
    steps by chance; persist_steps >= 1 leaves out such short excursions. NaN in
    average or upper counts as inside the bound. dt: the step [s]. NumPy, host side.
    """
    average = np.asarray(average, dtype=float)
    if average.ndim != 1:
        raise ValueError(f"average must have shape (T,), got {average.shape}")
    upper = np.asarray(upper, dtype=float)
    if upper.shape not in ((), average.shape):
        raise ValueError(f"upper must be a scalar or of shape {average.shape}, got {upper.shape}")
    if not (np.isscalar(dt) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    if not (isinstance(persist_steps, (int, np.integer)) and persist_steps >= 1):
        raise ValueError(f"persist_steps must be a positive integer, got {persist_steps!r}")
    steps = np.arange(average.shape[0])
    above = np.concatenate([[0], np.cumsum(average > upper)])  # steps above the bound before each step
    end = np.minimum(steps + persist_steps, average.shape[0])
    first = np.flatnonzero(above[end] - above[steps] == end - steps)
    return None if first.size == 0 else float((first[0] + 1) * dt)
