"""rosbags message objects (ROS 2 Jazzy typestore) built from arrays, and their type names.

Builders for the messages that simulated and replayed bags carry: they take plain arrays (the
conventions of DESIGN.md section 2: covariances 6x6 row-major, quaternions (x, y, z, w)) and
return rosbags dataclass instances ready for :meth:`Typestore.serialize_cdr`.  The reverse
direction (message -> arrays) is :mod:`bathy_fix.msgconv`, shared with the ROS nodes.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

__all__ = [
    "IMU",
    "LASER_SCAN",
    "ODOMETRY",
    "POSE_COV_STAMPED",
    "RANGE",
    "header",
    "imu_msg",
    "laser_scan_msg",
    "odometry_msg",
    "pose_cov_stamped_msg",
    "range_msg",
    "split_ns",
    "stamp_ns",
    "typestore",
]

LASER_SCAN = "sensor_msgs/msg/LaserScan"
RANGE = "sensor_msgs/msg/Range"
ODOMETRY = "nav_msgs/msg/Odometry"
IMU = "sensor_msgs/msg/Imu"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"

#: sensor_msgs/Range radiation_type
_ULTRASOUND = 0


@lru_cache(maxsize=1)
def typestore():
    """The ROS 2 Jazzy typestore (explicitly: rosbags' LATEST is a later distribution)."""
    return get_typestore(Stores.ROS2_JAZZY)


def _t(name: str):
    return typestore().types[name]


def split_ns(ns: int) -> tuple[int, int]:
    """(sec, nanosec) of an integer time in ns (nanosec in [0, 1e9))."""
    ns = int(ns)
    return ns // 1_000_000_000, ns % 1_000_000_000


def stamp_ns(stamp: Any) -> int:
    """Integer ns of a builtin_interfaces/Time (any object with ``sec`` and ``nanosec``)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def header(ns: int, frame_id: str):
    """std_msgs/Header at time ``ns`` (int, ns since the epoch) in ``frame_id``."""
    sec, nsec = split_ns(ns)
    return _t("std_msgs/msg/Header")(stamp=_t("builtin_interfaces/msg/Time")(sec=sec,
                                                                            nanosec=nsec),
                                     frame_id=frame_id)


def _vec3(v) -> Any:
    x, y, z = (float(a) for a in np.asarray(v, dtype=float).reshape(3))
    return _t("geometry_msgs/msg/Vector3")(x=x, y=y, z=z)


def _pose(position, orientation) -> Any:
    p = np.asarray(position, dtype=float).reshape(3)
    q = np.asarray(orientation, dtype=float).reshape(4)
    return _t("geometry_msgs/msg/Pose")(
        position=_t("geometry_msgs/msg/Point")(x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=_t("geometry_msgs/msg/Quaternion")(x=float(q[0]), y=float(q[1]),
                                                       z=float(q[2]), w=float(q[3])))


def _cov(c, n: int) -> np.ndarray:
    if c is None:
        return np.zeros(n * n)
    a = np.asarray(c, dtype=np.float64).reshape(-1)
    if a.size != n * n:
        raise ValueError(f"covariance must have {n * n} entries, got {a.size}")
    return np.ascontiguousarray(a)


def odometry_msg(ns: int, frame_id: str, child_frame_id: str, position, orientation,
                 pose_covariance=None, velocity=(0.0, 0.0, 0.0),
                 angular_velocity=(0.0, 0.0, 0.0), twist_covariance=None):
    """nav_msgs/Odometry: pose (3,) m and quaternion (4,) in ``frame_id``; twist (3,) m/s and
    (3,) rad/s in ``child_frame_id``; 6x6 covariances (row-major)."""
    return _t(ODOMETRY)(
        header=header(ns, frame_id), child_frame_id=child_frame_id,
        pose=_t("geometry_msgs/msg/PoseWithCovariance")(
            pose=_pose(position, orientation), covariance=_cov(pose_covariance, 6)),
        twist=_t("geometry_msgs/msg/TwistWithCovariance")(
            twist=_t("geometry_msgs/msg/Twist")(linear=_vec3(velocity),
                                                 angular=_vec3(angular_velocity)),
            covariance=_cov(twist_covariance, 6)))


def pose_cov_stamped_msg(ns: int, frame_id: str, position, orientation, covariance):
    """geometry_msgs/PoseWithCovarianceStamped with a 6x6 covariance (row-major)."""
    return _t(POSE_COV_STAMPED)(
        header=header(ns, frame_id),
        pose=_t("geometry_msgs/msg/PoseWithCovariance")(pose=_pose(position, orientation),
                                                         covariance=_cov(covariance, 6)))


def imu_msg(ns: int, frame_id: str, orientation, angular_velocity, linear_acceleration,
            orientation_covariance=None, angular_velocity_covariance=None,
            linear_acceleration_covariance=None):
    """sensor_msgs/Imu; 3x3 covariances (row-major)."""
    q = np.asarray(orientation, dtype=float).reshape(4)
    return _t(IMU)(
        header=header(ns, frame_id),
        orientation=_t("geometry_msgs/msg/Quaternion")(x=float(q[0]), y=float(q[1]),
                                                       z=float(q[2]), w=float(q[3])),
        orientation_covariance=_cov(orientation_covariance, 3),
        angular_velocity=_vec3(angular_velocity),
        angular_velocity_covariance=_cov(angular_velocity_covariance, 3),
        linear_acceleration=_vec3(linear_acceleration),
        linear_acceleration_covariance=_cov(linear_acceleration_covariance, 3))


def range_msg(ns: int, frame_id: str, value: float, min_range: float, max_range: float,
              field_of_view: float, variance: float = 0.0):
    """sensor_msgs/Range (ultrasound); NaN = no return."""
    return _t(RANGE)(header=header(ns, frame_id), radiation_type=_ULTRASOUND,
                     field_of_view=float(field_of_view), min_range=float(min_range),
                     max_range=float(max_range), range=float(value), variance=float(variance))


def laser_scan_msg(ns: int, frame_id: str, ranges, angle_min: float, angle_increment: float,
                   range_min: float, range_max: float, scan_time: float = 0.0,
                   intensities=None):
    """sensor_msgs/LaserScan; ranges (B,) m (NaN = no return), angles rad (CCW)."""
    r = np.ascontiguousarray(np.asarray(ranges, dtype=np.float32).reshape(-1))
    inten = (np.zeros(0, np.float32) if intensities is None
             else np.ascontiguousarray(np.asarray(intensities, dtype=np.float32).reshape(-1)))
    return _t(LASER_SCAN)(
        header=header(ns, frame_id), angle_min=float(angle_min),
        angle_max=float(angle_min + angle_increment * max(r.size - 1, 0)),
        angle_increment=float(angle_increment), time_increment=0.0,
        scan_time=float(scan_time), range_min=float(range_min), range_max=float(range_max),
        ranges=r, intensities=inten)
