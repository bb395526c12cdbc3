"""A filter's own `init` and `step`, for the experiments that scan a filter themselves."""

from __future__ import annotations

import functools

from jaxslam.filters import ekf, fastslam, mh_fastslam, rbphd
from jaxslam.filters.registry import FilterSpec


def init_and_step(spec: FilterSpec):
    """init(params, prior, key, slots) and step(params, state, control, obs, key) of the spec's filter.

    slots: K, the observation slots of the scans to come. Scanned over a run
    with the keys split as in `jaxslam.particles.sequence.filter_sequence`,
    they give the outputs of `spec.run`.
    """
    cfg = spec.config
    if isinstance(cfg, ekf.EKFConfig):
        return (lambda params, prior, key, slots: ekf.init(params, prior, cfg)), (lambda params, state, u, obs, key: ekf.step(params, state, u, obs, config=cfg))
    if isinstance(cfg, rbphd.RBPHDConfig):
        return (lambda params, prior, key, slots: rbphd.init(params, prior, cfg, key, slots)), functools.partial(rbphd.step, config=cfg)
    if isinstance(cfg, mh_fastslam.MHFastSLAMConfig):
        return (lambda params, prior, key, slots: mh_fastslam.init(params, prior, cfg, key)), functools.partial(mh_fastslam.step, config=cfg)
    if isinstance(cfg, fastslam.FastSLAMConfig):
        return (lambda params, prior, key, slots: fastslam.init(params, prior, cfg, key)), functools.partial(fastslam.step, config=cfg)
    raise ValueError(f"no init and step for filter {spec.name!r}")
