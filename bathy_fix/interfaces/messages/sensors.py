"""Sensor messages -> arrays: LaserScan, PointCloud2, SonarDetections, Odometry, Range, Imu
(ROS-free).

Used by the fix node and by offline replay, so that both read a message the same way
(duck-typed on field names, :mod:`bathy_fix.interfaces.messages.fields`).

Functions
---------
``scan_to_arrays(LaserScan) -> ScanArrays``; ``pointcloud_to_points(PointCloud2) ->
CloudArrays``; ``detections_to_points(marine_acoustic_msgs/SonarDetections) ->
CloudArrays``; ``odom_to_arrays(Odometry) -> OdomArrays``; ``range_to_altitude(Range) ->
RangeArrays``; ``imu_to_quat(Imu) -> ImuArrays``.  The first three fields of ScanArrays are
``(t, ranges, angles)``: ``t, ranges, angles = scan_to_arrays(msg)[:3]``.

A malformed message (fields inconsistent with each other, wrong array sizes, unsupported
point fields) raises :class:`~bathy_fix.interfaces.messages.fields.MessageError` naming the
message type and field.  Missing detections are data, not errors: REP-117 values (+inf no
return, -inf too close, NaN error) and ranges outside ``[range_min, range_max]`` become NaN
and are counted.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .fields import MessageError, array, frame_of, get, matrix, number, stamp_to_sec, vector

__all__ = [
    "CloudArrays",
    "ImuArrays",
    "OdomArrays",
    "RangeArrays",
    "ScanArrays",
    "detection_directions",
    "detections_to_points",
    "imu_to_quat",
    "odom_to_arrays",
    "pointcloud_to_points",
    "range_to_altitude",
    "scan_to_arrays",
]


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
    t = stamp_to_sec(get(msg, "header", what))
    r = array(get(msg, "ranges", what), f"{what}.ranges")
    amin = number(msg, "angle_min", what)
    amax = number(msg, "angle_max", what)
    inc = number(msg, "angle_increment", what)
    rmin = number(msg, "range_min", what)
    rmax = number(msg, "range_max", what)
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
    return ScanArrays(t, ranges, angles, frame_of(msg), n_pinf, n_ninf, n_nan, n_out, inten)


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
    t = stamp_to_sec(get(msg, "header", what))
    height = int(get(msg, "height", what))
    width = int(get(msg, "width", what))
    step = int(get(msg, "point_step", what))
    row_step = int(get(msg, "row_step", what))
    big = bool(get(msg, "is_bigendian", what))
    fields = {str(f.name): f for f in get(msg, "fields", what)}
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
        return CloudArrays(t, np.zeros((0, 3)), frame_of(msg), 0, 0)
    if row_step < width * step:
        raise MessageError(f"{what}.row_step {row_step} is shorter than width * point_step "
                           f"= {width} * {step}")
    buf = _bytes(get(msg, "data", what), what)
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
    return CloudArrays(t, pts[keep], frame_of(msg), n, int(n - np.count_nonzero(keep)))


# ----------------------------------------------------------------------------- SonarDetections
def detection_directions(tx_angles, rx_angles) -> np.ndarray:
    """(B, 3) unit beam directions in the sonar frame (FLU: x forward, y left, z up) of a
    down-looking multibeam's steering angles (rad): the intersection of the transmit cone
    (``sin tx`` along x, + forward) and the receive cone (``sin rx`` to starboard, -y),
    pointing down; NaN rows where the two cones do not meet (``sin^2 tx + sin^2 rx > 1``)."""
    st = np.sin(np.asarray(tx_angles, dtype=float))
    sr = np.sin(np.asarray(rx_angles, dtype=float))
    down2 = 1.0 - st**2 - sr**2
    with np.errstate(invalid="ignore"):
        d = np.column_stack([st, -sr, -np.sqrt(down2)])
    d[~(down2 >= 0.0)] = np.nan
    return d


def detections_to_points(msg: Any) -> CloudArrays:
    """The detections of a ``marine_acoustic_msgs/SonarDetections`` as points in its frame.

    Range ``= two_way_travel_time * ping_info.sound_speed / 2`` (m) along the beam that the
    steering angles give (:func:`detection_directions`); beams with a non-zero flag, a
    non-finite or non-positive travel time, or angles whose cones do not meet are dropped
    and counted (``n_invalid``), as a PointCloud2's non-finite points are.  The points then
    take the PointCloud2 route (``sonar_input: points``'s pipeline).  ``tx_delays`` are not
    applied: every beam is taken at the header stamp.

    Raises
    ------
    MessageError naming the field: travel times, tx_angles and rx_angles of different
    lengths (or flags that are neither empty nor one per beam); a sound speed that is 0
    (unknown), negative or not finite.
    """
    what = "SonarDetections"
    t = stamp_to_sec(get(msg, "header", what))
    info = get(msg, "ping_info", what)
    c = number(info, "sound_speed", f"{what}.ping_info")
    if not (math.isfinite(c) and c > 0.0):
        raise MessageError(f"{what}.ping_info.sound_speed must be > 0 m/s (0 = unknown), "
                           f"got {c!r}: no range from travel times")
    twtt = array(get(msg, "two_way_travel_times", what), f"{what}.two_way_travel_times")
    tx = array(get(msg, "tx_angles", what), f"{what}.tx_angles")
    rx = array(get(msg, "rx_angles", what), f"{what}.rx_angles")
    if not (twtt.size == tx.size == rx.size):
        raise MessageError(f"{what}: two_way_travel_times ({twtt.size}), tx_angles "
                           f"({tx.size}) and rx_angles ({rx.size}) must have one value per "
                           "beam")
    flags = get(msg, "flags", what)
    flag = np.array([int(getattr(f, "flag", f)) for f in flags], dtype=np.int64)
    if flag.size not in (0, twtt.size):
        raise MessageError(f"{what}.flags has {flag.size} values for {twtt.size} beams "
                           "(empty or one per beam)")
    r = twtt * (0.5 * c)
    pts = detection_directions(tx, rx) * r[:, None]
    keep = np.all(np.isfinite(pts), axis=1) & (r > 0)
    if flag.size:
        keep &= flag == 0
    n = int(twtt.size)
    return CloudArrays(t, pts[keep], frame_of(msg), n, int(n - np.count_nonzero(keep)))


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


def _with_covariance(msg: Any, part: str, names: tuple[tuple[str, str], ...],
                     what: str) -> tuple[list[np.ndarray], np.ndarray]:
    """The vectors ``names`` (field, axes) of ``msg.<part>.<part>`` and the 6x6 covariance of
    ``msg.<part>``: Odometry's pose (position, orientation) or twist (linear, angular)."""
    wc = get(msg, part, what)
    inner = get(wc, part, f"{what}.{part}")
    vectors = [vector(get(inner, name, f"{what}.{part}.{part}"), axes,
                      f"{what}.{part}.{part}.{name}") for name, axes in names]
    return vectors, matrix(get(wc, "covariance", f"{what}.{part}"), 6, f"{what}.{part}.covariance")


def odom_to_arrays(msg: Any) -> OdomArrays:
    """Pose, attitude, covariances and twist of a ``nav_msgs/Odometry``."""
    what = "Odometry"
    t = stamp_to_sec(get(msg, "header", what))
    (pos, q), pcov = _with_covariance(msg, "pose", (("position", "xyz"),
                                                    ("orientation", "xyzw")), what)
    (lin, ang), tcov = _with_covariance(msg, "twist", (("linear", "xyz"), ("angular", "xyz")),
                                        what)
    return OdomArrays(t, frame_of(msg), str(getattr(msg, "child_frame_id", "")), pos, q, pcov,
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
    t = stamp_to_sec(get(msg, "header", what))
    r = number(msg, "range", what)
    rmin = number(msg, "min_range", what)
    rmax = number(msg, "max_range", what)
    if not (math.isfinite(rmin) and rmin >= 0):
        raise MessageError(f"{what}.min_range must be finite and >= 0, got {rmin}")
    if math.isnan(rmax) or rmax < rmin:
        raise MessageError(f"{what}.max_range must be >= min_range ({rmin}), got {rmax}")
    if math.isnan(r):
        return RangeArrays(t, frame_of(msg), math.nan, "error")
    if r == math.inf:
        return RangeArrays(t, frame_of(msg), math.nan, "no_return")
    if r == -math.inf:
        return RangeArrays(t, frame_of(msg), math.nan, "too_close")
    if not rmin <= r <= rmax or r <= 0:
        return RangeArrays(t, frame_of(msg), math.nan, "out_of_range")
    return RangeArrays(t, frame_of(msg), r, "ok")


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
    t = stamp_to_sec(get(msg, "header", what))
    q = vector(get(msg, "orientation", what), "xyzw", f"{what}.orientation")
    cov = matrix(get(msg, "orientation_covariance", what), 3, f"{what}.orientation_covariance")
    return ImuArrays(t, frame_of(msg), q, cov, bool(cov[0, 0] != -1.0))
