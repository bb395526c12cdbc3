"""SLAM filters, one module per family, each building objects of the protocol in `jaxslam.filters.base`
(init, step, final_map; the one generic `run`) and declaring its `FAMILY` for `jaxslam.filters.registry`."""
