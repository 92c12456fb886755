"""ROS message <-> numpy conversions, duck-typed on field names (no ROS imports).

Works on rclpy messages and on rosbags-deserialized messages alike (same field names; arrays
are ``array.array`` in rclpy, ``numpy.ndarray`` in rosbags, lists in hand-made namespaces).
Used by the fix node and by offline replay, so that both read a message the same way.

Functions
---------
``stamp_to_sec(stamp_or_header) -> float`` and ``sec_to_stamp(t) -> (sec, nanosec)``;
``scan_to_arrays(LaserScan) -> ScanArrays``; ``pointcloud_to_points(PointCloud2) ->
CloudArrays``; ``odom_to_arrays(Odometry) -> OdomArrays``; ``range_to_altitude(Range) ->
RangeArrays``; ``imu_to_quat(Imu) -> ImuArrays``.  The first three fields of ScanArrays are
``(t, ranges, angles)``: ``t, ranges, angles = scan_to_arrays(msg)[:3]``.

A malformed message (fields inconsistent with each other, wrong array sizes, unsupported
point fields) raises :class:`MessageError` naming the message type and field.  Missing
detections are data, not errors: REP-117 values (+inf no return, -inf too close, NaN
error) and ranges outside ``[range_min, range_max]`` become NaN and are counted.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .errors import BathyFixError

__all__ = [
    "CloudArrays",
    "ImuArrays",
    "MessageError",
    "OdomArrays",
    "RangeArrays",
    "ScanArrays",
    "imu_to_quat",
    "odom_to_arrays",
    "pointcloud_to_points",
    "range_to_altitude",
    "scan_to_arrays",
    "sec_to_stamp",
    "stamp_to_sec",
]


class MessageError(BathyFixError, ValueError):
    """A ROS message is malformed (names the message type and the field)."""


# ----------------------------------------------------------------------------- helpers
def _get(msg: Any, name: str, what: str) -> Any:
    try:
        return getattr(msg, name)
    except AttributeError:
        raise MessageError(f"{what}: message has no field {name!r} "
                           f"(got {type(msg).__name__})") from None


def _float(msg: Any, name: str, what: str) -> float:
    v = _get(msg, name, what)
    try:
        return float(v)
    except (TypeError, ValueError):
        raise MessageError(f"{what}.{name} must be a number, got {v!r}") from None


def _array(value: Any, what: str, dtype=float) -> np.ndarray:
    try:
        return np.asarray(value, dtype=dtype).reshape(-1)
    except (TypeError, ValueError):
        raise MessageError(f"{what} must be an array of numbers") from None


def _frame(msg: Any) -> str:
    header = getattr(msg, "header", None)
    return str(getattr(header, "frame_id", "")) if header is not None else ""


def stamp_to_sec(stamp: Any) -> float:
    """Float seconds of a ``builtin_interfaces/Time`` (``sec``, ``nanosec``), of a message
    header (``.stamp``) or of a message with a header; floats pass through.

    Raises MessageError when the fields are missing or ``nanosec`` is outside [0, 1e9).
    """
    if isinstance(stamp, (int, float)) and not isinstance(stamp, bool):
        return float(stamp)
    if not hasattr(stamp, "sec") and hasattr(stamp, "stamp"):
        stamp = stamp.stamp
    if not hasattr(stamp, "sec") and hasattr(stamp, "header"):
        stamp = stamp.header.stamp
    try:
        sec = int(stamp.sec)
        nsec = int(stamp.nanosec)
    except (AttributeError, TypeError, ValueError):
        raise MessageError(f"stamp must have integer fields sec and nanosec, got "
                           f"{stamp!r}") from None
    if not 0 <= nsec < 1_000_000_000:
        raise MessageError(f"stamp.nanosec must be in [0, 1e9), got {nsec}")
    return sec + nsec * 1e-9


def sec_to_stamp(t: float) -> tuple[int, int]:
    """``(sec, nanosec)`` of float seconds (nanosec in [0, 1e9), rounded to the nanosecond)."""
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f"t must be finite, got {t!r}")
    # Split first: t * 1e9 at epoch times (~1.7e18) is past 2^53 and would round by up to
    # 128 ns; t - floor(t) is exact, so this is the nanosecond nearest to t itself.
    sec = math.floor(t)
    nsec = round((t - sec) * 1e9)
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return int(sec), int(nsec)


# ----------------------------------------------------------------------------- LaserScan
class ScanArrays(NamedTuple):
    """A LaserScan as arrays.

    Attributes
    ----------
    t : float, header stamp (s)
    ranges : (B,) float64 ndarray, m; NaN = no usable detection
    angles : (B,) float64 ndarray, rad, ``angle_min + i * angle_increment`` (CCW)
    frame_id : str
    n_no_return : int, +inf values (REP-117: nothing detected)
    n_too_close : int, -inf values
    n_error : int, NaN values
    n_out_of_range : int, finite values outside [range_min, range_max] (negative included)
    intensities : (B,) float64 ndarray, or None when the message has none (LaserScan: an
        empty array) or not one per range (device-specific units; see the fix node's
        ``scan_intensities``)
    """

    t: float
    ranges: np.ndarray
    angles: np.ndarray
    frame_id: str
    n_no_return: int = 0
    n_too_close: int = 0
    n_error: int = 0
    n_out_of_range: int = 0
    intensities: np.ndarray | None = None

    @property
    def n_valid(self) -> int:
        """Beams with a usable range."""
        return int(np.count_nonzero(np.isfinite(self.ranges)))


def scan_to_arrays(msg: Any) -> ScanArrays:
    """Ranges and angles of a ``sensor_msgs/LaserScan`` with REP-117 handling.

    The angle fields must describe the range count: ``angle_min + (n - 1) * angle_increment``
    must equal ``angle_max`` to within one increment (drivers differ by one on whether
    ``angle_max`` is the last beam's angle or one past it).

    Raises
    ------
    MessageError naming the field: non-finite angle fields, a zero increment with more than
    one beam, a range count the angle fields do not describe, bad range limits.
    """
    what = "LaserScan"
    t = stamp_to_sec(_get(msg, "header", what))
    r = _array(_get(msg, "ranges", what), f"{what}.ranges")
    amin = _float(msg, "angle_min", what)
    amax = _float(msg, "angle_max", what)
    inc = _float(msg, "angle_increment", what)
    rmin = _float(msg, "range_min", what)
    rmax = _float(msg, "range_max", what)
    for name, v in (("angle_min", amin), ("angle_max", amax), ("angle_increment", inc)):
        if not math.isfinite(v):
            raise MessageError(f"{what}.{name} must be finite, got {v}")
    if not (math.isfinite(rmin) and rmin >= 0):
        raise MessageError(f"{what}.range_min must be finite and >= 0, got {rmin}")
    if math.isnan(rmax) or rmax <= rmin:
        raise MessageError(f"{what}.range_max must be > range_min ({rmin}), got {rmax}")
    n = r.size
    if n >= 2:
        if inc == 0.0:
            raise MessageError(f"{what}.angle_increment is 0 for {n} ranges "
                               f"(angle_min {amin}, angle_max {amax})")
        span = (n - 1) * inc
        if abs(amin + span - amax) > abs(inc) * 1.01 + 1e-9:
            expected = (amax - amin) / inc + 1.0
            raise MessageError(
                f"{what}.angle_increment {inc:.6g} with angle_min {amin:.6g} and angle_max "
                f"{amax:.6g} describes {expected:.1f} beams, but ranges has {n}")
    angles = amin + inc * np.arange(n, dtype=float)
    with np.errstate(invalid="ignore"):
        n_nan = int(np.count_nonzero(np.isnan(r)))
        n_pinf = int(np.count_nonzero(np.isposinf(r)))
        n_ninf = int(np.count_nonzero(np.isneginf(r)))
        fin = np.isfinite(r)
        inside = fin & (r >= rmin) & (r <= rmax)
    n_out = int(np.count_nonzero(fin & ~inside))
    ranges = np.where(inside, r, np.nan)
    inten = getattr(msg, "intensities", None)
    try:
        inten = None if inten is None else np.asarray(inten, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        inten = None
    if inten is not None and inten.size != n:
        inten = None  # none (empty), or not one per beam: unusable either way
    return ScanArrays(t, ranges, angles, _frame(msg), n_pinf, n_ninf, n_nan, n_out, inten)


# ----------------------------------------------------------------------------- PointCloud2
class CloudArrays(NamedTuple):
    """Finite detections of a PointCloud2.

    Attributes
    ----------
    t : float, header stamp (s)
    points : (N, 3) float64 ndarray, x, y, z in the message frame (m), finite rows only
    frame_id : str
    n_points : int, points in the message (height * width)
    n_invalid : int, of them dropped for a NaN / inf coordinate
    """

    t: float
    points: np.ndarray
    frame_id: str
    n_points: int
    n_invalid: int


_POINT_TYPES = {7: "f4", 8: "f8"}  # sensor_msgs/PointField FLOAT32, FLOAT64


def _bytes(data: Any, what: str) -> memoryview | np.ndarray:
    if isinstance(data, np.ndarray):
        return np.ascontiguousarray(data).view(np.uint8).reshape(-1)
    if isinstance(data, (bytes, bytearray, memoryview)):
        return np.frombuffer(data, dtype=np.uint8)
    try:
        return np.frombuffer(memoryview(data).cast("B"), dtype=np.uint8)
    except TypeError:
        pass
    try:
        return np.asarray(list(data), dtype=np.uint8)
    except (TypeError, ValueError):
        raise MessageError(f"{what}.data must be bytes") from None


def pointcloud_to_points(msg: Any) -> CloudArrays:
    """x, y, z of a ``sensor_msgs/PointCloud2`` (FLOAT32 or FLOAT64 fields, any offsets,
    ``point_step``, ``row_step``, ``is_bigendian``); points with a non-finite coordinate are
    dropped and counted.

    Raises
    ------
    MessageError naming the field: x / y / z missing or not float, offsets beyond
    ``point_step``, ``row_step`` shorter than a row, ``data`` shorter than the cloud.
    """
    what = "PointCloud2"
    t = stamp_to_sec(_get(msg, "header", what))
    height = int(_get(msg, "height", what))
    width = int(_get(msg, "width", what))
    step = int(_get(msg, "point_step", what))
    row_step = int(_get(msg, "row_step", what))
    big = bool(_get(msg, "is_bigendian", what))
    fields = {str(f.name): f for f in _get(msg, "fields", what)}
    n = height * width
    if height < 0 or width < 0:
        raise MessageError(f"{what}.height / width must be >= 0, got {height} x {width}")
    layout = []
    for axis in ("x", "y", "z"):
        f = fields.get(axis)
        if f is None:
            raise MessageError(f"{what}.fields has no {axis!r} field "
                               f"(fields: {sorted(fields)})")
        code = _POINT_TYPES.get(int(f.datatype))
        if code is None:
            raise MessageError(f"{what}.fields[{axis!r}].datatype must be FLOAT32 (7) or "
                               f"FLOAT64 (8), got {int(f.datatype)}")
        if int(getattr(f, "count", 1)) < 1:
            raise MessageError(f"{what}.fields[{axis!r}].count must be >= 1")
        off = int(f.offset)
        size = int(code[1])
        if off < 0 or off + size > step:
            raise MessageError(f"{what}.fields[{axis!r}].offset {off} (+{size} bytes) lies "
                               f"outside point_step {step}")
        layout.append((off, np.dtype((">" if big else "<") + code)))
    if n == 0:
        return CloudArrays(t, np.zeros((0, 3)), _frame(msg), 0, 0)
    if row_step < width * step:
        raise MessageError(f"{what}.row_step {row_step} is shorter than width * point_step "
                           f"= {width} * {step}")
    buf = _bytes(_get(msg, "data", what), what)
    need = (height - 1) * row_step + width * step
    if buf.size < need:
        raise MessageError(f"{what}.data has {buf.size} bytes, the cloud needs {need} "
                           f"({height} x {width} points, point_step {step}, row_step "
                           f"{row_step})")
    raw = buf.tobytes() if not buf.flags.c_contiguous else buf
    cols = []
    for off, dt in layout:
        a = np.ndarray(shape=(height, width), dtype=dt, buffer=raw, offset=off,
                       strides=(row_step, step))
        cols.append(a.reshape(-1).astype(float))
    pts = np.stack(cols, axis=1)
    keep = np.all(np.isfinite(pts), axis=1)
    return CloudArrays(t, pts[keep], _frame(msg), n, int(n - np.count_nonzero(keep)))


# ----------------------------------------------------------------------------- Odometry
class OdomArrays(NamedTuple):
    """A nav_msgs/Odometry as arrays.

    Attributes
    ----------
    t : float (s);  frame_id : str (pose frame);  child_frame_id : str (twist frame)
    position : (3,) m;  orientation : (4,) (x, y, z, w), as given (not normalised)
    pose_covariance : (6, 6) row-major (x, y, z, rot x, rot y, rot z)
    linear, angular : (3,) twist in child_frame_id (m/s, rad/s)
    twist_covariance : (6, 6)
    """

    t: float
    frame_id: str
    child_frame_id: str
    position: np.ndarray
    orientation: np.ndarray
    pose_covariance: np.ndarray
    linear: np.ndarray
    angular: np.ndarray
    twist_covariance: np.ndarray


def _vec(obj: Any, names: str, what: str) -> np.ndarray:
    return np.array([_float(obj, n, what) for n in names], dtype=float)


def _cov(value: Any, n: int, what: str) -> np.ndarray:
    a = _array(value, what)
    if a.size != n * n:
        raise MessageError(f"{what} must have {n * n} values, got {a.size}")
    return a.reshape(n, n)


def odom_to_arrays(msg: Any) -> OdomArrays:
    """Pose, attitude, covariances and twist of a ``nav_msgs/Odometry``."""
    what = "Odometry"
    t = stamp_to_sec(_get(msg, "header", what))
    pose_wc = _get(msg, "pose", what)
    pose = _get(pose_wc, "pose", f"{what}.pose")
    pos = _vec(_get(pose, "position", f"{what}.pose.pose"), "xyz", f"{what}.pose.pose.position")
    q = _vec(_get(pose, "orientation", f"{what}.pose.pose"), "xyzw",
             f"{what}.pose.pose.orientation")
    pcov = _cov(_get(pose_wc, "covariance", f"{what}.pose"), 6, f"{what}.pose.covariance")
    tw_wc = _get(msg, "twist", what)
    tw = _get(tw_wc, "twist", f"{what}.twist")
    lin = _vec(_get(tw, "linear", f"{what}.twist.twist"), "xyz", f"{what}.twist.twist.linear")
    ang = _vec(_get(tw, "angular", f"{what}.twist.twist"), "xyz",
               f"{what}.twist.twist.angular")
    tcov = _cov(_get(tw_wc, "covariance", f"{what}.twist"), 6, f"{what}.twist.covariance")
    return OdomArrays(t, _frame(msg), str(getattr(msg, "child_frame_id", "")), pos, q, pcov,
                      lin, ang, tcov)


# ----------------------------------------------------------------------------- Range
class RangeArrays(NamedTuple):
    """A sensor_msgs/Range as a number.

    Attributes
    ----------
    t : float (s);  frame_id : str
    altitude : float, m; NaN when there is no usable detection
    status : "ok", "no_return" (+inf), "too_close" (-inf), "error" (NaN) or "out_of_range"
        (finite, outside [min_range, max_range])
    """

    t: float
    frame_id: str
    altitude: float
    status: str


def range_to_altitude(msg: Any) -> RangeArrays:
    """Altitude of a ``sensor_msgs/Range`` (DVL) with REP-117 handling.

    Raises MessageError when ``min_range`` / ``max_range`` are unusable.
    """
    what = "Range"
    t = stamp_to_sec(_get(msg, "header", what))
    r = _float(msg, "range", what)
    rmin = _float(msg, "min_range", what)
    rmax = _float(msg, "max_range", what)
    if not (math.isfinite(rmin) and rmin >= 0):
        raise MessageError(f"{what}.min_range must be finite and >= 0, got {rmin}")
    if math.isnan(rmax) or rmax < rmin:
        raise MessageError(f"{what}.max_range must be >= min_range ({rmin}), got {rmax}")
    if math.isnan(r):
        return RangeArrays(t, _frame(msg), math.nan, "error")
    if r == math.inf:
        return RangeArrays(t, _frame(msg), math.nan, "no_return")
    if r == -math.inf:
        return RangeArrays(t, _frame(msg), math.nan, "too_close")
    if not rmin <= r <= rmax or r <= 0:
        return RangeArrays(t, _frame(msg), math.nan, "out_of_range")
    return RangeArrays(t, _frame(msg), r, "ok")


# ----------------------------------------------------------------------------- Imu
class ImuArrays(NamedTuple):
    """The attitude part of a sensor_msgs/Imu.

    Attributes
    ----------
    t : float (s);  frame_id : str
    orientation : (4,) (x, y, z, w) as given
    orientation_covariance : (3, 3) rad^2
    has_orientation : bool, False when ``orientation_covariance[0] == -1`` (REP-145: no
        orientation estimate)
    """

    t: float
    frame_id: str
    orientation: np.ndarray
    orientation_covariance: np.ndarray
    has_orientation: bool


def imu_to_quat(msg: Any) -> ImuArrays:
    """Orientation and its covariance of a ``sensor_msgs/Imu``."""
    what = "Imu"
    t = stamp_to_sec(_get(msg, "header", what))
    q = _vec(_get(msg, "orientation", what), "xyzw", f"{what}.orientation")
    cov = _cov(_get(msg, "orientation_covariance", what), 3, f"{what}.orientation_covariance")
    return ImuArrays(t, _frame(msg), q, cov, bool(cov[0, 0] != -1.0))
