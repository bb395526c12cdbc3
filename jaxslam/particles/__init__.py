"""Particle machinery shared by the particle filters: resampling, Gaussian sampling,
weighted estimates, per-particle landmark EKFs and the scan over a sequence."""

from __future__ import annotations

from jaxslam.particles.estimate import HEADING, WeightedEstimate, weighted_estimate, weighted_pose
from jaxslam.particles.gaussian import sample_motion, sample_motions, sample_normal, sampling_factor
from jaxslam.particles.landmarks import (
    Innovation,
    innovation,
    landmark_init,
    landmark_posterior,
    log_normal_2d,
    new_landmark_log_likelihood,
)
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
    uniform_log_weights,
)

__all__ = [
    "HEADING",
    "RESAMPLERS",
    "AdaptiveResampler",
    "Innovation",
    "Resampler",
    "WeightedEstimate",
    "WeightedResampler",
    "adaptive",
    "effective_sample_size",
    "get_resampler",
    "innovation",
    "landmark_init",
    "landmark_posterior",
    "log_mean_weight",
    "log_normal_2d",
    "multinomial",
    "new_landmark_log_likelihood",
    "normalize_log_weights",
    "resample",
    "residual",
    "sample_motion",
    "sample_motions",
    "sample_normal",
    "sampling_factor",
    "stop_gradient_resample",
    "stratified",
    "systematic",
    "uniform_log_weights",
    "weighted_estimate",
    "weighted_pose",
]
