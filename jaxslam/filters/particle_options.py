"""Options shared by the particle filters (one declaration, one command-line flag each)."""

from jaxslam.filters.base import Option

PARTICLES = Option("particles", int, None, "particle filters: number of particles N (default: fastslam1/2 and mhfastslam 100, rbphd 50)")
RESAMPLER = Option("resampler", str, "systematic", "particle filters: resampling scheme (jaxslam.particles.RESAMPLERS; default systematic)")
ESS_THRESHOLD = Option("ess_threshold", float, 0.75, "fastslam1/2, rbphd: resample when the effective sample size < this fraction of N (default 0.75)")
STOP_GRADIENT = Option("stop_gradient", bool, False, "fastslam1/2, rbphd: stop-gradient resampling for gradient-based tuning (Scibior and Wood 2021; default: off)")
MAX_MISSES = Option("max_misses", int, 3, "fastslam1/2 with ml, mhfastslam: in-view scans unmatched that delete a tentative landmark (default 3)")
MIN_SEEN = Option("min_seen", int, 3, "fastslam1/2 with ml, mhfastslam: sightings that make a landmark permanent (default 3; 0: no deletion)")
DETECTION_PROB = Option(
    "detection_prob",
    float,
    None,
    "rbphd, mhfastslam: the filter's detection probability P_D, in (0, 1] (default: the scenario's, else rbphd 0.95, mhfastslam 1)",
    from_scenario=lambda sensing: sensing.get("detection_prob"),
)
