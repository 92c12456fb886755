"""The one description of every message bathy_fix publishes or writes (ROS-free).

Each function here sets every field of one outgoing message from arrays and returns an
:class:`Outgoing` (the ROS type and the field values); the two sides that send messages fill
their own classes from it, field by field and without knowing any message:

* the nodes (rclpy): :func:`bathy_fix.ros.convert.to_message`;
* the bag writer (rosbags): :func:`bathy_fix.bag.types.to_rosbags`.

So a field is set in one place, and ``fix_node`` and the replay write the same fix, ``ekf_node``
and the replay the same filtered odometry.  Conventions (design §2): positions in metres in
``frame_id``, quaternions (x, y, z, w), covariances 6x6 row-major over (x, y, z, rot x,
rot y, rot z) (3x3 for Imu), stamps integer nanoseconds since the epoch.

=============================  =======================================  ====================
function                       message                                  sent by
=============================  =======================================  ====================
:func:`fix`                    PoseWithCovarianceStamped: the fix       fix_node, replay
:func:`fix_info`               DiagnosticArray: what the fix is made    fix_node, replay
                               of (ping / window, how many pings)
:func:`predicted_scan`         LaserScan: ranges predicted at the fix   fix_node
:func:`filtered_odometry`      Odometry: the EKF's state                ekf_node, replay
:func:`map_to_odom`            PoseWithCovarianceStamped: map -> odom   ekf_node
:func:`odometry`,              the simulated sensors                    sim_node, simulate
:func:`imu`, :func:`dvl_range`,  (:mod:`~bathy_fix.interfaces.messages.
:func:`laser_scan`,            simulation`)
:func:`point_cloud`,
:func:`pose_with_covariance`
=============================  =======================================  ====================
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .fields import ns_of_sec, split_ns, stamp_ns

__all__ = [
    "IMU",
    "LASER_SCAN",
    "ODOMETRY",
    "DIAGNOSTIC_ARRAY",
    "FIX_INFO_KEYS",
    "POINT_CLOUD2",
    "POSE_COV_STAMPED",
    "RANGE",
    "SONAR_DETECTIONS",
    "Outgoing",
    "dvl_range",
    "filtered_odometry",
    "fix",
    "fix_info",
    "fix_pose",
    "header",
    "imu",
    "laser_scan",
    "map_to_odom",
    "odometry",
    "point_cloud",
    "pose_with_covariance",
    "predicted_scan",
]

LASER_SCAN = "sensor_msgs/msg/LaserScan"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
SONAR_DETECTIONS = "marine_acoustic_msgs/msg/SonarDetections"
RANGE = "sensor_msgs/msg/Range"
ODOMETRY = "nav_msgs/msg/Odometry"
IMU = "sensor_msgs/msg/Imu"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"

#: The keys of a fix_info message's values, in order (:func:`fix_info`).
FIX_INFO_KEYS = ("kind", "pings", "first_stamp", "span_sec", "sigma_h", "status",
                 "fusion_scale", "range_scale", "range_scale_sigma")

#: sensor_msgs/Range radiation_type of a DVL beam
_ULTRASOUND = 0
#: sensor_msgs/PointField datatype FLOAT32
_FLOAT32 = 7


class Outgoing(NamedTuple):
    """One message to publish or write.

    Attributes
    ----------
    msgtype : str
        ``pkg/msg/Name``.
    fields : dict
        Every field of the type: a nested dict for a message-typed field, a Python scalar
        (float, int, str) for a primitive, a NumPy array of the field's dtype for a numeric
        array or sequence.
    """

    msgtype: str
    fields: dict[str, Any]


# ----------------------------------------------------------------------------- parts
def header(ns: int, frame_id: str) -> dict[str, Any]:
    """std_msgs/Header at time ``ns`` (int, ns since the epoch) in ``frame_id``."""
    sec, nsec = split_ns(ns)
    return {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": str(frame_id)}


def _xyz(v: Any) -> dict[str, float]:
    x, y, z = (float(a) for a in np.asarray(v, dtype=float).reshape(3))
    return {"x": x, "y": y, "z": z}


def _quaternion(q: Any) -> dict[str, float]:
    x, y, z, w = (float(a) for a in np.asarray(q, dtype=float).reshape(4))
    return {"x": x, "y": y, "z": z, "w": w}


def _pose(position: Any, orientation: Any) -> dict[str, Any]:
    return {"position": _xyz(position), "orientation": _quaternion(orientation)}


def _cov(c: Any, n: int) -> np.ndarray:
    """An n x n covariance as n * n float64 values, row-major (zeros for None)."""
    if c is None:
        return np.zeros(n * n)
    a = np.asarray(c, dtype=np.float64).reshape(-1)
    if a.size != n * n:
        raise ValueError(f"covariance must have {n * n} entries, got {a.size}")
    return np.ascontiguousarray(a)


# ----------------------------------------------------------------------------- messages
def odometry(ns: int, frame_id: str, child_frame_id: str, position, orientation,
             pose_covariance=None, velocity=(0.0, 0.0, 0.0), angular_velocity=(0.0, 0.0, 0.0),
             twist_covariance=None) -> Outgoing:
    """nav_msgs/Odometry: pose (3,) m and quaternion (4,) in ``frame_id``; twist (3,) m/s and
    (3,) rad/s in ``child_frame_id``; 6x6 covariances (None: zeros)."""
    return Outgoing(ODOMETRY, {
        "header": header(ns, frame_id), "child_frame_id": str(child_frame_id),
        "pose": {"pose": _pose(position, orientation), "covariance": _cov(pose_covariance, 6)},
        "twist": {"twist": {"linear": _xyz(velocity), "angular": _xyz(angular_velocity)},
                  "covariance": _cov(twist_covariance, 6)}})


def pose_with_covariance(ns: int, frame_id: str, position, orientation,
                         covariance) -> Outgoing:
    """geometry_msgs/PoseWithCovarianceStamped with a 6x6 covariance."""
    return Outgoing(POSE_COV_STAMPED, {
        "header": header(ns, frame_id),
        "pose": {"pose": _pose(position, orientation), "covariance": _cov(covariance, 6)}})


def imu(ns: int, frame_id: str, orientation, angular_velocity, linear_acceleration,
        orientation_covariance=None, angular_velocity_covariance=None,
        linear_acceleration_covariance=None) -> Outgoing:
    """sensor_msgs/Imu; 3x3 covariances (None: zeros)."""
    return Outgoing(IMU, {
        "header": header(ns, frame_id),
        "orientation": _quaternion(orientation),
        "orientation_covariance": _cov(orientation_covariance, 3),
        "angular_velocity": _xyz(angular_velocity),
        "angular_velocity_covariance": _cov(angular_velocity_covariance, 3),
        "linear_acceleration": _xyz(linear_acceleration),
        "linear_acceleration_covariance": _cov(linear_acceleration_covariance, 3)})


def dvl_range(ns: int, frame_id: str, value: float, min_range: float, max_range: float,
              field_of_view: float, variance: float = 0.0) -> Outgoing:
    """sensor_msgs/Range of a DVL altitude (ultrasound); NaN = no return."""
    return Outgoing(RANGE, {
        "header": header(ns, frame_id), "radiation_type": _ULTRASOUND,
        "field_of_view": float(field_of_view), "min_range": float(min_range),
        "max_range": float(max_range), "range": float(value), "variance": float(variance)})


def laser_scan(ns: int, frame_id: str, ranges, angle_min: float, angle_increment: float,
               range_min: float, range_max: float, scan_time: float = 0.0,
               intensities=None) -> Outgoing:
    """sensor_msgs/LaserScan; ranges (B,) m (NaN = no return), angles rad (CCW); ``angle_max``
    is the last beam's angle."""
    r = np.ascontiguousarray(np.asarray(ranges, dtype=np.float32).reshape(-1))
    inten = (np.zeros(0, np.float32) if intensities is None
             else np.ascontiguousarray(np.asarray(intensities, dtype=np.float32).reshape(-1)))
    return Outgoing(LASER_SCAN, {
        "header": header(ns, frame_id), "angle_min": float(angle_min),
        "angle_max": float(angle_min + angle_increment * max(r.size - 1, 0)),
        "angle_increment": float(angle_increment), "time_increment": 0.0,
        "scan_time": float(scan_time), "range_min": float(range_min),
        "range_max": float(range_max), "ranges": r, "intensities": inten})


def point_cloud(ns: int, frame_id: str, points) -> Outgoing:
    """sensor_msgs/PointCloud2 of detections (N, 3) m in ``frame_id``: one row, fields x, y,
    z FLOAT32 at offsets 0, 4, 8 (little-endian, point_step 12), dense."""
    p = np.ascontiguousarray(np.asarray(points, dtype="<f4").reshape(-1, 3))
    n = p.shape[0]
    fields = [{"name": a, "offset": 4 * i, "datatype": _FLOAT32, "count": 1}
              for i, a in enumerate("xyz")]
    return Outgoing(POINT_CLOUD2, {
        "header": header(ns, frame_id), "height": 1, "width": n, "fields": fields,
        "is_bigendian": False, "point_step": 12, "row_step": 12 * n,
        "data": np.frombuffer(p.tobytes(), dtype=np.uint8).copy(), "is_dense": True})


# ----------------------------------------------------------------------------- fixes
def fix_pose(out: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Position, unit quaternion and covariance to publish for a fix, None when not finite.

    Parameters
    ----------
    out : PingOutcome with a fix

    Returns
    -------
    (position (3,) m in map_frame, quaternion (4,) x, y, z, w normalised, covariance (6, 6)
    of x, y, z, roll, pitch, yaw), or None when any of them is non-finite or the quaternion
    is not (4,) or zero.
    """
    pos = np.asarray(out.fix.position, dtype=float)
    cov = out.covariance6()
    q = np.asarray(out.attitude, dtype=float)
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(cov)) and q.shape == (4,)
            and np.all(np.isfinite(q)) and np.linalg.norm(q) > 0):
        return None
    return pos, q / np.linalg.norm(q), cov


def fix(out: Any, ns: int, frame_id: str) -> Outgoing | None:
    """The fix of a ping (fix_node's ``fix_topic``): PoseWithCovarianceStamped stamped ``ns``
    (the ping's stamp) in ``frame_id``: the ML position, the INS attitude at the ping and the
    covariance (the bound in x, y, z, the attitude's in rotation).  None when not finite
    (:func:`fix_pose`)."""
    pose = fix_pose(out)
    if pose is None:
        return None
    pos, q, cov = pose
    return pose_with_covariance(ns, frame_id, pos, q, cov)


def fix_info(out: Any, ns: int, frame_id: str) -> Outgoing:
    """What a fix is made of (fix_node's ``fix_info_topic``, sent with each fix): a
    DiagnosticArray with the fix's header (stamp ``ns``, the ping's, and ``frame_id``) and
    one status, name ``bathy_fix/fix``, level OK, message the outcome's sentence, values
    :data:`FIX_INFO_KEYS`:

    * ``kind``: ``ping`` (from this ping alone) or ``window`` (from the window of pings
      ending at it, placed by the INS motion; a measurement at this stamp, not an average
      over the window);
    * ``pings``: pings whose rays the fix used (1 for a ping fix);
    * ``first_stamp``: the window's first ping, ns since the epoch (this stamp for a ping);
    * ``span_sec``: from the first ping to this one (s);
    * ``sigma_h``: the fix's horizontal 1-sigma (m), ``sqrt(Cxx + Cyy)``;
    * ``status``: the outcome's status (``ok`` for every published fix);
    * ``fusion_scale``: the factor on the fix's covariance in the published pose (1 for a
      ping fix; ``n / n_new`` for a window fix sharing pings with the one before it), so
      that ``sigma_h`` is the fix's own and the pose's is what a filter may fuse;
    * ``range_scale``, ``range_scale_sigma``: the sonar ranges' estimated scale (assumed /
      true sound speed) and its 1-sigma with ``estimate_range_scale`` (1 and ``nan``
      without).

    A consumer matches it with the fix by the stamp.
    """
    stamps = tuple(getattr(out, "window_stamps", ()) or ())
    kind = getattr(out, "fix_kind", "") or "ping"
    first = ns - int(round((stamps[-1] - stamps[0]) * 1e9)) if len(stamps) > 1 else ns
    span = (stamps[-1] - stamps[0]) if len(stamps) > 1 else 0.0
    c = np.asarray(out.fix.covariance, dtype=float)
    values = (kind, str(max(int(getattr(out, "window_pings", 1) or 1), 1)), str(first),
              f"{span:.3f}", f"{math.sqrt(max(c[0, 0] + c[1, 1], 0.0)):.4f}", str(out.status),
              f"{float(getattr(out, 'fusion_scale', 1.0)):.4g}",
              f"{float(getattr(out.fix, 'range_scale', 1.0)):.6f}",
              f"{float(getattr(out.fix, 'range_scale_sigma', math.nan)):.6f}")
    status = {"level": 0, "name": "bathy_fix/fix", "message": str(out.message),
              "hardware_id": "", "values": [{"key": k, "value": v}
                                            for k, v in zip(FIX_INFO_KEYS, values)]}
    return Outgoing(DIAGNOSTIC_ARRAY, {"header": header(ns, frame_id), "status": [status]})


def predicted_scan(out: Any, scan: Any, max_range: float) -> Outgoing:
    """The ranges predicted at the fix (fix_node's ``predicted_topic``): a LaserScan with the
    input ``scan``'s header, angles and range limits (an infinite ``range_max`` becomes
    ``max_range``); a beam without a prediction reads ``range_max + 1``, so that the message
    stays finite."""
    rmax = float(scan.range_max)
    if not math.isfinite(rmax):
        rmax = float(max_range)
    pred = np.asarray(out.predicted_ranges, dtype=float)
    return Outgoing(LASER_SCAN, {
        "header": header(stamp_ns(scan.header.stamp), scan.header.frame_id),
        "angle_min": float(scan.angle_min), "angle_max": float(scan.angle_max),
        "angle_increment": float(scan.angle_increment),
        "time_increment": float(scan.time_increment), "scan_time": float(scan.scan_time),
        "range_min": float(scan.range_min), "range_max": rmax,
        "ranges": np.where(np.isfinite(pred), pred, rmax + 1.0).astype(np.float32),
        "intensities": np.zeros(0, np.float32)})


# ----------------------------------------------------------------------------- the filter
def filtered_odometry(state: Any, frame_id: str, child_frame_id: str) -> Outgoing:
    """The EKF's state (ekf_node's ``odom_topic``): the pose of ``child_frame_id`` in
    ``frame_id`` with its 6x6 covariance and the twist in ``child_frame_id``, stamped with
    the state's time (a :class:`bathy_fix.core.ekf_runner.FilteredState`)."""
    return odometry(ns_of_sec(state.t), frame_id, child_frame_id, state.position,
                    state.orientation, state.pose_covariance, state.velocity_body,
                    state.angular_velocity_body, state.twist_covariance)


def map_to_odom(state: Any, frame_id: str) -> Outgoing | None:
    """The pose of the INS frame ``odom`` in ``frame_id`` (ekf_node's ``map_to_odom_topic``,
    REP-105), stamped with the state's time; None when the state has none or it is not
    finite."""
    c = state.map_to_odom
    if c is None or not (np.all(np.isfinite(c.translation)) and np.all(np.isfinite(c.covariance))):
        return None
    return pose_with_covariance(ns_of_sec(state.t), frame_id, c.translation, c.rotation,
                                c.covariance)
