"""jaxslam: differentiable, batched SLAM filters in JAX."""
