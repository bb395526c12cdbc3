"""jaxslam: differentiable, batched SLAM filters in JAX."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__: str = version("jaxslam")
except PackageNotFoundError:  # a source tree on the path, not installed (pip install -e . installs it)
    __version__ = "0+unknown"
