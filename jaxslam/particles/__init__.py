"""Particle machinery shared by the particle filters: resampling and weights."""

from jaxslam.particles.resampling import (
    RESAMPLERS,
    AdaptiveResampler,
    Resampler,
    WeightedResampler,
    adaptive,
    effective_sample_size,
    get_resampler,
    log_mean_weight,
    multinomial,
    normalize_log_weights,
    resample,
    residual,
    stop_gradient_resample,
    stratified,
    systematic,
)

__all__ = [
    "RESAMPLERS",
    "AdaptiveResampler",
    "Resampler",
    "WeightedResampler",
    "adaptive",
    "effective_sample_size",
    "get_resampler",
    "log_mean_weight",
    "multinomial",
    "normalize_log_weights",
    "resample",
    "residual",
    "stop_gradient_resample",
    "stratified",
    "systematic",
]
