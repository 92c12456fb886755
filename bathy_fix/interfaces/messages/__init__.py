"""ROS messages <-> arrays, both ways, without ROS (duck-typed on field names).

Reading works on rclpy messages, rosbags-deserialized messages and plain namespaces alike;
writing describes each outgoing message once, and the rclpy and rosbags sides fill their own
classes from that description.  One module per concept:

==========================================================  ===============================
module                                                      what
==========================================================  ===============================
:mod:`~bathy_fix.interfaces.messages.fields`                times (stamps <-> seconds <->
                                                            ns), field access,
                                                            :class:`MessageError`
:mod:`~bathy_fix.interfaces.messages.sensors`               LaserScan, PointCloud2,
                                                            SonarDetections, Odometry,
                                                            Range, Imu -> arrays
:mod:`~bathy_fix.interfaces.messages.filter`                Odometry, PoseWithCovariance
                                                            -> the EKF runner's inputs
:mod:`~bathy_fix.interfaces.messages.outgoing`              arrays -> every message sent:
                                                            fix, predicted scan, filtered
                                                            odometry, map -> odom, sensors
:mod:`~bathy_fix.interfaces.messages.simulation`            the simulated topics, frames,
                                                            types and one event's messages
==========================================================  ===============================

The names of the first four are re-exported here (``from bathy_fix.interfaces import
messages as msgs; msgs.scan_to_arrays(m)``); :mod:`.simulation` (which imports the
simulator) is imported on its own.
"""

from __future__ import annotations

from . import outgoing
from .fields import (MessageError, ns_of_sec, sec_to_stamp, split_ns, stamp_ns, stamp_or_nan,
                     stamp_to_sec)
from .filter import (depth_from_pose, fix_from_pose, ins_from_arrays, ins_from_odom,
                     pose_cov_to_arrays, set_pose_from_pose)
from .outgoing import Outgoing
from .sensors import (CloudArrays, ImuArrays, OdomArrays, RangeArrays, ScanArrays,
                      detection_directions, detections_to_points, imu_to_quat, odom_to_arrays,
                      pointcloud_to_points, range_to_altitude, scan_to_arrays)

__all__ = [
    "CloudArrays",
    "ImuArrays",
    "MessageError",
    "OdomArrays",
    "Outgoing",
    "RangeArrays",
    "ScanArrays",
    "depth_from_pose",
    "detection_directions",
    "detections_to_points",
    "fix_from_pose",
    "imu_to_quat",
    "ins_from_arrays",
    "ins_from_odom",
    "ns_of_sec",
    "odom_to_arrays",
    "outgoing",
    "pointcloud_to_points",
    "pose_cov_to_arrays",
    "range_to_altitude",
    "scan_to_arrays",
    "sec_to_stamp",
    "set_pose_from_pose",
    "split_ns",
    "stamp_ns",
    "stamp_or_nan",
    "stamp_to_sec",
]
