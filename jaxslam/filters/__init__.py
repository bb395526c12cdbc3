"""SLAM filters, one module per family, each following the init/step/run contract."""
