"""Messages -> the EKF runner's inputs (:mod:`bathy_fix.core.ekf_runner`), ROS-free.

Shared by ``ekf_node`` (rclpy messages) and the offline replay (rosbags messages), so that
both read a message the same way.  Each converter returns the runner's value object, or a
string naming why the message is unusable (the caller counts and logs it); malformed messages
raise :class:`~bathy_fix.interfaces.messages.fields.MessageError`.

::

    s = ins_from_odom(odometry_msg, map_frame="map")        # InsSample or reason
    f = fix_from_pose(pose_cov_stamped, map_frame="map")    # FixSample or reason
    d = depth_from_pose(pose_cov_stamped, "map", 0.1)       # DepthSample or reason
    r = set_pose_from_pose(pose_cov_stamped, "map")         # SetPose or reason

Reasons: ``"frame"`` (header.frame_id is not ``map_frame``), ``"stamp"`` (zero stamp; not for
set_pose, where zero means "now"), ``"implausible"`` (an INS position beyond
:data:`~bathy_fix.core.pipeline.POSITION_LIMITS_M` or a speed above
:data:`MAX_INS_SPEED`: what a corrupted message decodes to).  The filter's outputs are written by
:mod:`bathy_fix.interfaces.messages.outgoing`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...core.ekf_runner import DepthSample, FixSample, InsSample, SetPose
from ...core.pipeline import plausible_position
from .fields import MessageError, stamp_to_sec
from .sensors import odom_to_arrays

__all__ = [
    "MAX_INS_SPEED",
    "depth_from_pose",
    "fix_from_pose",
    "ins_from_arrays",
    "ins_from_odom",
    "pose_cov_to_arrays",
    "set_pose_from_pose",
]


def pose_cov_to_arrays(msg: Any) -> tuple[float, str, np.ndarray, np.ndarray, np.ndarray]:
    """``(t, frame_id, position (3,), orientation (4,), covariance (6, 6))`` of a
    ``geometry_msgs/PoseWithCovarianceStamped``."""
    what = "PoseWithCovarianceStamped"
    try:
        header = msg.header
        pwc = msg.pose
        pose = pwc.pose
        p = np.array([pose.position.x, pose.position.y, pose.position.z], dtype=float)
        q = np.array([pose.orientation.x, pose.orientation.y, pose.orientation.z,
                      pose.orientation.w], dtype=float)
        cov = np.asarray(pwc.covariance, dtype=float).reshape(-1)
    except (AttributeError, TypeError, ValueError) as exc:
        raise MessageError(f"{what}: {exc}") from None
    if cov.size != 36:
        raise MessageError(f"{what}.pose.covariance must have 36 values, got {cov.size}")
    return stamp_to_sec(header), str(header.frame_id), p, q, cov.reshape(6, 6)


#: Largest plausible INS speed (m/s): an AUV makes a few; a corrupted twist decodes to any
#: float and would carry the filter away.
MAX_INS_SPEED = 100.0


def _zero_stamp(header: Any) -> bool:
    s = header.stamp
    return int(s.sec) == 0 and int(s.nanosec) == 0


def ins_from_odom(msg: Any, map_frame: str = "map") -> InsSample | str:
    """INS sample of a ``nav_msgs/Odometry`` (pose in ``map_frame``, twist in base_link)."""
    return ins_from_arrays(odom_to_arrays(msg), msg.header, map_frame)


def ins_from_arrays(o: Any, header: Any, map_frame: str = "map") -> InsSample | str:
    """:func:`ins_from_odom` of an Odometry already converted by
    :func:`~bathy_fix.interfaces.messages.sensors.odom_to_arrays` (``o``; ``header`` the
    message's header).

    The pose covariance's position block becomes ``position_covariance`` as it is: its z
    variance (``covariance[14]``) finite and > 0 says the INS z is measured (depth aided) and
    the runner fuses it as a depth; all zeros says it is not."""
    if o.frame_id != map_frame:
        return "frame"
    if _zero_stamp(header):
        return "stamp"
    p, v = np.asarray(o.position, float), np.asarray(o.linear, float)
    if ((np.all(np.isfinite(p)) and not plausible_position(p))
            or np.linalg.norm(v[np.isfinite(v)]) > MAX_INS_SPEED):
        return "implausible"
    return InsSample(o.t, o.linear, o.orientation, position=o.position,
                     position_covariance=o.pose_covariance[:3, :3],
                     attitude_covariance=o.pose_covariance[3:, 3:],
                     angular_velocity=o.angular, twist_covariance=o.twist_covariance)


def fix_from_pose(msg: Any, map_frame: str = "map") -> FixSample | str:
    """Fix of a ``geometry_msgs/PoseWithCovarianceStamped`` (position, 3x3 covariance)."""
    t, frame, p, _q, cov = pose_cov_to_arrays(msg)
    if frame != map_frame:
        return "frame"
    if _zero_stamp(msg.header):
        return "stamp"
    return FixSample(t, p, cov[:3, :3].copy())


def depth_from_pose(msg: Any, map_frame: str = "map",
                    default_sigma: float = 0.1) -> DepthSample | str:
    """Depth of a ``PoseWithCovarianceStamped``: ``position.z`` (z of base_link in the depth
    sensor's datum, m, up: the filter estimates that datum's offset from the map's) with
    variance ``covariance[14]`` (``default_sigma`` when that is not finite and > 0)."""
    t, frame, p, _q, cov = pose_cov_to_arrays(msg)
    if frame != map_frame:
        return "frame"
    if _zero_stamp(msg.header):
        return "stamp"
    var = float(cov[2, 2])
    sigma = math.sqrt(var) if math.isfinite(var) and var > 0 else float(default_sigma)
    return DepthSample(t, float(p[2]), sigma)


def set_pose_from_pose(msg: Any, map_frame: str = "map") -> SetPose | str:
    """Re-initialisation request of a ``PoseWithCovarianceStamped`` (robot_localization's
    ``set_pose``): zero stamp = now, all-zero quaternion = no attitude, covariance[35] = yaw
    variance."""
    t, frame, p, q, cov = pose_cov_to_arrays(msg)
    if frame != map_frame:
        return "frame"
    stamp = None if _zero_stamp(msg.header) else t
    att = None if not np.any(q) else q
    yv = float(cov[5, 5])
    return SetPose(stamp, p, cov[:3, :3].copy(), att,
                   yv if math.isfinite(yv) and yv > 0 else None)
