"""ROS 2 encodings of a recording's robot channels (``nav_msgs/Odometry``, ``geometry_msgs/Twist``,
``sensor_msgs/Range``), CDR-encoded through ``mcap-ros2-support``, so that ``ros2 bag`` and PlotJuggler read
the same file. The message definitions below are the ROS 2 interfaces' fields (the ``ros2msg`` schema format:
the message, then each type it uses after a line of ``=``), written out here so no ROS installation is needed.
Builders take SI units and team time (s).
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

from .schemas import stamp

_SEP = "=" * 80
_TYPES = {
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "geometry_msgs/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular",
    "geometry_msgs/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance",
    "geometry_msgs/TwistWithCovariance": "geometry_msgs/Twist twist\nfloat64[36] covariance",
    "nav_msgs/Odometry": "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
                         "geometry_msgs/TwistWithCovariance twist",
    "sensor_msgs/Range": "std_msgs/Header header\nuint8 ULTRASOUND=0\nuint8 INFRARED=1\nuint8 radiation_type\n"
                         "float32 field_of_view\nfloat32 min_range\nfloat32 max_range\nfloat32 range",
}
#: The message types a recording may carry, each with the types it uses.
DEFINITIONS = {
    "nav_msgs/Odometry": ("std_msgs/Header", "geometry_msgs/PoseWithCovariance", "geometry_msgs/Pose",
                          "geometry_msgs/Point", "geometry_msgs/Quaternion", "geometry_msgs/TwistWithCovariance",
                          "geometry_msgs/Twist", "geometry_msgs/Vector3"),
    "geometry_msgs/Twist": ("geometry_msgs/Vector3",),
    "sensor_msgs/Range": ("std_msgs/Header",),
}
#: A Pioneer sonar's cone (rad) and range (m).
SONAR_FOV_RAD = math.radians(30.0)
SONAR_RANGE_M = (0.1, 5.0)


def schema_text(type_name: str) -> str:
    """The ``ros2msg`` schema of ``type_name`` (with every type it uses)."""
    parts = [_TYPES[type_name]]
    for dep in DEFINITIONS[type_name]:
        parts.append(f"{_SEP}\nMSG: {dep}\n{_TYPES[dep]}")
    return "\n".join(parts) + "\n"


def encoder(type_name: str) -> Callable[[dict], bytes]:
    """A function CDR-encoding a message of ``type_name`` given as nested dicts."""
    from mcap_ros2._dynamic import serialize_dynamic
    return serialize_dynamic(type_name, schema_text(type_name))[type_name]


def _header(t: float, frame: str) -> dict:
    s = stamp(t)
    return {"stamp": {"sec": s["sec"], "nanosec": s["nsec"]}, "frame_id": frame}


def _vec(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> dict:
    return {"x": x, "y": y, "z": z}


def twist(v: float, w: float) -> dict:
    """geometry_msgs/Twist of a unicycle's (v m/s, w rad/s)."""
    return {"linear": _vec(v), "angular": _vec(0.0, 0.0, w)}


def odometry(t: float, robot: str, x: float, y: float, theta: float, v: float, w: float,
             cov3: Sequence[float] | None) -> dict:
    """nav_msgs/Odometry of a planar estimate (m, rad, m/s, rad/s); ``cov3`` the 3 x 3 (x, y, θ) covariance
    row-major, placed in the 6 x 6 pose covariance (x, y, z, roll, pitch, yaw)."""
    pc = [0.0] * 36
    if cov3 is not None:
        idx = (0, 1, 5)
        for i in range(3):
            for j in range(3):
                pc[6 * idx[i] + idx[j]] = float(cov3[3 * i + j])
    q = {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)}
    return {"header": _header(t, "floor"), "child_frame_id": robot,
            "pose": {"pose": {"position": _vec(x, y), "orientation": q}, "covariance": pc},
            "twist": {"twist": twist(v, w), "covariance": [0.0] * 36}}


def sonar_range(t: float, robot: str, number: int, range_m: float) -> dict:
    """sensor_msgs/Range of one sonar reading (m), frame ``ROBOT/sonarN``."""
    lo, hi = SONAR_RANGE_M
    return {"header": _header(t, f"{robot}/sonar{number}"), "radiation_type": 0, "field_of_view": SONAR_FOV_RAD,
            "min_range": lo, "max_range": hi, "range": float(range_m)}
