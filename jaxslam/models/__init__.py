"""Motion and sensor models: pure functions of plain arrays, with Jacobians."""

from jaxslam.models.motion import (
    Ackermann,
    Bicycle,
    ConstantVelocity,
    MotionModel,
    RandomWalk,
    Unicycle,
    make_motion_model,
)
from jaxslam.models.sensors import (
    RangeBearing,
    RelativePosition,
    SensorModel,
    clutter_intensity,
    detection_probability,
    make_sensor_model,
    sample_clutter,
)

__all__ = [
    "Ackermann",
    "Bicycle",
    "ConstantVelocity",
    "MotionModel",
    "RandomWalk",
    "RangeBearing",
    "RelativePosition",
    "SensorModel",
    "Unicycle",
    "clutter_intensity",
    "detection_probability",
    "make_motion_model",
    "make_sensor_model",
    "sample_clutter",
]
