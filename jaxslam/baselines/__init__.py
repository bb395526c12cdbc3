"""Reference implementations in plain NumPy, written the way such filters are usually written by hand; `jaxslam bench` times the JAX filters against them."""

from __future__ import annotations
