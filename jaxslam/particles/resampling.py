"""Particle resampling: schemes, effective sample size, adaptive and stop-gradient variants.

A resampler is a pure function

    ancestors = resampler(key, log_weights, n)

with `log_weights (N,)` floating (unnormalised; -inf marks a zero weight),
`n` a static Python int (the number of offspring) and `ancestors (n,)` int32
indices into the N parents. Every scheme is unbiased: the expected number of
copies of parent i is n w_i, with w the normalised weights. At least one
weight must be finite; an all -inf vector has no normalisation and gives NaN
weights (this cannot be checked inside jit and is left to the caller).

Schemes (Douc, Cappe and Moulines 2005 compare them):
- `multinomial`: n independent draws from w;
- `stratified`: one uniform in each of the n strata [k/n, (k+1)/n);
- `systematic`: one uniform shifted across the n strata;
- `residual`: floor(n w_i) deterministic copies, the remaining
  n - sum floor(n w_i) by multinomial on the residual weights n w_i - floor(n w_i).
The offspring counts of the last three vary less than multinomial ones.

`adaptive` resamples only when the effective sample size falls below a fraction
of N; `stop_gradient_resample` (Scibior and Wood 2021) returns new log-weights
that equal log(1/n) in value but carry the derivative of the parent log-weights.
All functions are jit- and vmap-safe (fixed shapes, `lax.cond`) and keep the
floating dtype of `log_weights`.
"""

from __future__ import annotations

import math
from typing import Callable, Protocol

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.scipy.special import logsumexp
from jax.typing import DTypeLike
from jaxtyping import Array, ArrayLike, Bool, Float, Int, PRNGKeyArray, PyTree


class Resampler(Protocol):
    """`(key, log_weights (N,), n static) -> ancestors (n,) int32`."""

    def __call__(self, key: PRNGKeyArray, log_weights: Float[Array, " N"], n: int) -> Int[Array, " n"]: ...


WeightedResampler = Callable[[PRNGKeyArray, Float[Array, " N"], int], tuple[Int[Array, " n"], Float[Array, " n"]]]
"""`(key, log_weights (N,), n static) -> (ancestors (n,) int32, new_log_weights (n,))`."""

AdaptiveResampler = Callable[
    [PRNGKeyArray, Float[Array, " N"], int], tuple[Int[Array, " n"], Float[Array, " n"], Bool[Array, ""]]
]
"""`(key, log_weights (N,), n) -> (ancestors (n,), new_log_weights (n,), did_resample ())`."""


def _check_log_weights(log_weights: Float[ArrayLike, " N"]) -> Float[Array, " N"]:
    """`log_weights` as a 1-D floating array, or a ValueError (static checks, jit-safe)."""
    log_weights = jnp.asarray(log_weights)
    if log_weights.ndim != 1 or log_weights.shape[0] == 0:
        raise ValueError(
            f"log_weights must be a non-empty 1-D array (N,), got shape {log_weights.shape}"
        )
    if not jnp.issubdtype(log_weights.dtype, jnp.floating):
        raise ValueError(f"log_weights must be a floating array, got dtype {log_weights.dtype}")
    return log_weights


def _check_count(n: int) -> int:
    """The offspring count `n` as a positive Python int, or a ValueError."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise ValueError(
            f"n (number of offspring) must be a static Python int, got {type(n).__name__}; "
            "under jit mark it static (static_argnums=2)"
        )
    if n < 1:
        raise ValueError(f"n (number of offspring) must be >= 1, got {n}")
    return int(n)


def uniform_log_weights(n: int, dtype: DTypeLike) -> Float[Array, " n"]:
    """log(1/n) repeated n times, in `dtype`."""
    return jnp.full((n,), -math.log(n), dtype=dtype)


def normalize_log_weights(log_weights: Float[ArrayLike, " N"]) -> Float[Array, " N"]:
    """log_w - logsumexp(log_w), (N,) -> (N,): the log of weights summing to one."""
    log_weights = _check_log_weights(log_weights)
    return log_weights - logsumexp(log_weights)


def effective_sample_size(log_weights: Float[ArrayLike, " N"]) -> Float[Array, ""]:
    """1 / sum_i w_i^2 with w the normalised weights, (N,) -> scalar in [1, N]."""
    log_w = normalize_log_weights(log_weights)
    return jnp.exp(-logsumexp(2.0 * log_w))


def log_mean_weight(log_weights: Float[ArrayLike, " N"]) -> Float[Array, ""]:
    """log((1/N) sum_i exp(l_i)), (N,) -> scalar.

    With equally weighted particles (just resampled) and l their incremental
    log-weights, this is the particle estimate of the log-likelihood increment
    log p(y_t | y_{1:t-1}).
    """
    log_weights = _check_log_weights(log_weights)
    return logsumexp(log_weights) - math.log(log_weights.shape[0])


def _inverse_cdf(uniforms: Float[Array, " n"], log_weights: Float[Array, " N"]) -> Int[Array, " n"]:
    """Parent index i with cdf_{i-1} <= u < cdf_i for each u in [0, 1), (n,) -> (n,) int32.

    The cdf is divided by its last entry, so it reaches exactly 1 at the last
    parent with positive weight: zero-weight parents (leading, trailing or in
    between) are never chosen.
    """
    w = jnp.exp(log_weights - jnp.max(log_weights))
    cdf = jnp.cumsum(w)
    cdf = cdf / cdf[-1]
    below_one = jnp.nextafter(jnp.ones((), cdf.dtype), jnp.zeros((), cdf.dtype))
    u = jnp.minimum(uniforms.astype(cdf.dtype), below_one)
    idx = jnp.searchsorted(cdf, u, side="right")
    return jnp.minimum(idx, log_weights.shape[0] - 1).astype(jnp.int32)


def multinomial(key: PRNGKeyArray, log_weights: Float[ArrayLike, " N"], n: int) -> Int[Array, " n"]:
    """n independent draws from the normalised weights, -> ancestors (n,) int32."""
    log_weights, n = _check_log_weights(log_weights), _check_count(n)
    u = jax.random.uniform(key, (n,), dtype=log_weights.dtype)
    return _inverse_cdf(u, log_weights)


def stratified(key: PRNGKeyArray, log_weights: Float[ArrayLike, " N"], n: int) -> Int[Array, " n"]:
    """Stratified resampling, u_k = (k + U_k) / n with U_k iid uniform, -> (n,) int32."""
    log_weights, n = _check_log_weights(log_weights), _check_count(n)
    offsets = jax.random.uniform(key, (n,), dtype=log_weights.dtype)
    u = (jnp.arange(n, dtype=log_weights.dtype) + offsets) / n
    return _inverse_cdf(u, log_weights)


def systematic(key: PRNGKeyArray, log_weights: Float[ArrayLike, " N"], n: int) -> Int[Array, " n"]:
    """Systematic resampling, u_k = (k + U) / n with one uniform U, -> (n,) int32.

    Parent i gets floor(n w_i) or ceil(n w_i) copies.
    """
    log_weights, n = _check_log_weights(log_weights), _check_count(n)
    offset = jax.random.uniform(key, (), dtype=log_weights.dtype)
    u = (jnp.arange(n, dtype=log_weights.dtype) + offset) / n
    return _inverse_cdf(u, log_weights)


def residual(key: PRNGKeyArray, log_weights: Float[ArrayLike, " N"], n: int) -> Int[Array, " n"]:
    """Residual resampling, -> ancestors (n,) int32.

    Parent i first gets floor(n w_i) copies (listed in parent order); the
    remaining R = n - sum_i floor(n w_i) slots are filled by multinomial draws
    on the residual weights n w_i - floor(n w_i). Fixed shapes: n multinomial
    draws are made and the first n - R slots are overwritten.
    """
    log_weights, n = _check_log_weights(log_weights), _check_count(n)
    expected = n * jnp.exp(normalize_log_weights(log_weights))
    floors = jnp.floor(expected)
    copies = floors.astype(jnp.int32)
    num_copies = jnp.sum(copies)
    slots = jnp.arange(n, dtype=jnp.int32)
    deterministic = jnp.searchsorted(jnp.cumsum(copies), slots, side="right")
    deterministic = jnp.minimum(deterministic, log_weights.shape[0] - 1).astype(jnp.int32)
    # When every slot is deterministic the residual weights are all zero; fall
    # back to the weights themselves so the (unused) draws stay well defined.
    log_residual = jnp.where(num_copies < n, jnp.log(expected - floors), log_weights)
    drawn = multinomial(key, log_residual, n)
    return jnp.where(slots < num_copies, deterministic, drawn)


def _uniform_resample(resampler: Resampler) -> WeightedResampler:
    """Wrap a resampler to also return the uniform log-weights log(1/n)."""

    def resample_uniform(key, log_weights, n):
        ancestors = resampler(key, log_weights, n)
        return ancestors, uniform_log_weights(n, log_weights.dtype)

    return resample_uniform


def stop_gradient_resample(resampler: Resampler) -> WeightedResampler:
    """Stop-gradient resampling (Scibior and Wood 2021).

    Returns `(key, log_weights (N,), n) -> (ancestors (n,) int32, new_log_weights (n,))`
    with new_log_weights_j = log(1/n) + (l_{a_j} - stop_gradient(l_{a_j})),
    l = log_weights, a = ancestors. In value the new log-weights are exactly
    log(1/n) and the ancestors are those of `resampler`: the forward pass is
    unchanged. In derivative d new_j = d l_{a_j}, so

        d/dθ logsumexp(new) = (1/n) sum_j d l_{a_j}/dθ,

    whose expectation over the ancestors is sum_i w_i d l_i/dθ =
    d/dθ log_mean_weight(l): an unbiased estimate of the score of the log mean
    weight. In a filter that carries each particle's log-weight forward, the
    gradient of logsumexp of the final log-weights is the Fisher-identity
    estimate sum_i W_i d/dθ log p(x^i_{0:T}, y_{1:T}) along each particle's
    ancestral line.
    """

    def resample_stop_gradient(key, log_weights, n):
        log_weights = _check_log_weights(log_weights)
        ancestors = resampler(key, lax.stop_gradient(log_weights), n)
        picked = log_weights[ancestors]
        score_carrier = picked - lax.stop_gradient(picked)
        return ancestors, uniform_log_weights(n, log_weights.dtype) + score_carrier

    return resample_stop_gradient


def adaptive(
    resampler: Resampler, threshold: float, stop_gradient: bool = False
) -> AdaptiveResampler:
    """Resample only when ESS < threshold * N.

    Returns `(key, log_weights (N,), n) -> (ancestors (n,) int32,
    new_log_weights (n,), did_resample () bool)`, with n == N. Without
    resampling the ancestors are arange(N) and the log-weights are returned
    unchanged; with it the log-weights become log(1/n) (or, with
    `stop_gradient=True`, the stop-gradient weights of `stop_gradient_resample`).
    `threshold` is a fraction in [0, 1]: 0 never resamples, 1 resamples unless
    the weights are exactly uniform. Branches through `lax.cond` (a select
    under vmap), so it is jit/vmap/grad-safe.
    """
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float, np.number)):
        raise ValueError(
            f"threshold must be a Python float in [0, 1], got {type(threshold).__name__}"
        )
    if not 0.0 <= float(threshold) <= 1.0:
        raise ValueError(
            "threshold is a fraction of the particle count and must lie in [0, 1], "
            f"got {threshold}"
        )
    threshold = float(threshold)
    weighted = stop_gradient_resample(resampler) if stop_gradient else _uniform_resample(resampler)

    def resample_adaptive(key, log_weights, n):
        log_weights, n = _check_log_weights(log_weights), _check_count(n)
        num_particles = log_weights.shape[0]
        if n != num_particles:
            raise ValueError(
                "adaptive resampling keeps the particle count: "
                f"n must equal N = {num_particles}, got {n}"
            )
        ess = effective_sample_size(lax.stop_gradient(log_weights))
        did_resample = ess < threshold * num_particles

        def keep(operands):
            _, log_w = operands
            return jnp.arange(n, dtype=jnp.int32), log_w

        def draw(operands):
            k, log_w = operands
            return weighted(k, log_w, n)

        ancestors, new_log_weights = lax.cond(did_resample, draw, keep, (key, log_weights))
        return ancestors, new_log_weights, did_resample

    return resample_adaptive


def resample(tree: PyTree, ancestors: Int[ArrayLike, " n"]) -> PyTree:
    """Gather every leaf of a particle pytree along its leading axis: leaf (N, ...) -> (n, ...).

    `ancestors (n,)` integer indices in [0, N), as returned by a resampler.
    """
    ancestors = jnp.asarray(ancestors)
    if ancestors.ndim != 1 or not jnp.issubdtype(ancestors.dtype, jnp.integer):
        raise ValueError(
            "ancestors must be a 1-D integer array, "
            f"got shape {ancestors.shape} and dtype {ancestors.dtype}"
        )
    leaves = jax.tree.leaves(tree)
    sizes = {jnp.shape(leaf)[0] if jnp.ndim(leaf) >= 1 else None for leaf in leaves}
    if None in sizes:
        raise ValueError(
            "every leaf of the particle pytree needs a leading particle axis; found a scalar leaf"
        )
    if len(sizes) > 1:
        raise ValueError(
            "particle pytree leaves disagree on the particle count: "
            f"leading sizes {sorted(sizes)}"
        )
    return jax.tree.map(lambda leaf: jnp.take(jnp.asarray(leaf), ancestors, axis=0), tree)


RESAMPLERS: dict[str, Resampler] = {
    "multinomial": multinomial,
    "stratified": stratified,
    "systematic": systematic,
    "residual": residual,
}


def get_resampler(name: str) -> Resampler:
    """The resampling scheme registered under `name` (see `RESAMPLERS`)."""
    if isinstance(name, str) and name in RESAMPLERS:
        return RESAMPLERS[name]
    known = ", ".join(sorted(RESAMPLERS))
    raise ValueError(f"unknown resampling scheme {name!r}; known schemes: {known}")
