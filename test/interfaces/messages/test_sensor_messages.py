"""bathy_fix.interfaces.messages (sensor messages -> arrays) on rclpy messages, rosbags
messages and plain namespaces."""

from __future__ import annotations

import math
from types import SimpleNamespace as NS

import numpy as np
import pytest

from bathy_fix.interfaces import messages as msgconv
from bathy_fix.interfaces.messages import MessageError


def _header(t: float, frame: str = "sonar_link"):
    sec, nsec = msgconv.sec_to_stamp(t)
    return NS(stamp=NS(sec=sec, nanosec=nsec), frame_id=frame)


def _scan_ns(ranges, amin=-0.5, inc=0.25, amax=None, rmin=0.5, rmax=100.0, t=12.5):
    n = len(ranges)
    return NS(header=_header(t), angle_min=amin, angle_increment=inc,
              angle_max=amin + (n - 1) * inc if amax is None else amax, range_min=rmin,
              range_max=rmax, ranges=list(ranges), intensities=[], time_increment=0.0,
              scan_time=0.0)


# ----------------------------------------------------------------------------- stamps
def test_stamps_round_trip():
    for t in (0.0, 1.5, 1_700_000_000.123456789, 12.999999999):
        sec, nsec = msgconv.sec_to_stamp(t)
        assert 0 <= nsec < 1_000_000_000
        assert msgconv.stamp_to_sec(NS(sec=sec, nanosec=nsec)) == pytest.approx(t, abs=2e-7)
    assert msgconv.stamp_to_sec(_header(3.25)) == 3.25
    assert msgconv.stamp_to_sec(NS(header=_header(3.25))) == 3.25
    assert msgconv.stamp_to_sec(4.0) == 4.0
    with pytest.raises(MessageError, match="nanosec"):
        msgconv.stamp_to_sec(NS(sec=1, nanosec=2_000_000_000))
    with pytest.raises(MessageError, match="sec and nanosec"):
        msgconv.stamp_to_sec(NS(foo=1))
    with pytest.raises(ValueError, match="finite"):
        msgconv.sec_to_stamp(math.nan)


def test_stamp_is_the_nanosecond_nearest_to_the_float():
    """At epoch times t * 1e9 is past 2^53; the stamp must still be t's own nearest ns."""
    from fractions import Fraction

    rng = np.random.default_rng(4)
    for t in np.concatenate([rng.uniform(1.6e9, 1.8e9, 500), rng.uniform(0.0, 100.0, 100),
                             [1_700_000_000.9999999, -2.5]]):
        sec, nsec = msgconv.sec_to_stamp(float(t))
        assert 0 <= nsec < 1_000_000_000
        exact = Fraction(float(t)) * 10**9
        assert abs(Fraction(sec * 10**9 + nsec) - exact) <= Fraction(1, 2), (t, sec, nsec)


# ----------------------------------------------------------------------------- LaserScan
def test_scan_rep117_and_limits():
    r = [10.0, math.nan, math.inf, -math.inf, -3.0, 0.2, 150.0, 20.0]
    s = msgconv.scan_to_arrays(_scan_ns(r))
    t, ranges, angles = s[:3]
    assert t == 12.5 and s.frame_id == "sonar_link"
    assert np.allclose(angles, -0.5 + 0.25 * np.arange(8))
    assert ranges[0] == 10.0 and ranges[7] == 20.0
    assert np.all(np.isnan(ranges[1:7]))
    assert (s.n_error, s.n_no_return, s.n_too_close, s.n_out_of_range) == (1, 1, 1, 3)
    assert s.n_valid == 2


def test_scan_infinite_range_max_and_off_by_one_angle_max():
    s = msgconv.scan_to_arrays(_scan_ns([5.0, 6.0, 1e6], rmax=math.inf))
    assert s.n_valid == 3
    # angle_max one increment past the last beam (a common driver convention): accepted
    s = msgconv.scan_to_arrays(_scan_ns([5.0] * 4, amin=0.0, inc=0.1, amax=0.4))
    assert s.angles.size == 4


def test_scan_empty_is_data_not_error():
    s = msgconv.scan_to_arrays(_scan_ns([]))
    assert s.ranges.size == 0 and s.angles.size == 0


@pytest.mark.parametrize("kwargs,field", [
    (dict(amax=3.0), "angle_increment"),
    (dict(inc=0.0, amax=-0.5), "angle_increment"),
    (dict(amin=math.nan), "angle_min"),
    (dict(inc=math.inf, amax=1.0), "angle_increment"),
    (dict(rmin=math.nan), "range_min"),
    (dict(rmin=10.0, rmax=5.0), "range_max"),
])
def test_scan_inconsistent_fields_name_the_field(kwargs, field):
    with pytest.raises(MessageError, match=field):
        msgconv.scan_to_arrays(_scan_ns([5.0] * 6, **kwargs))


def test_scan_missing_field():
    m = _scan_ns([1.0])
    del m.angle_increment
    with pytest.raises(MessageError, match="angle_increment"):
        msgconv.scan_to_arrays(m)


def test_scan_rclpy_message():
    from sensor_msgs.msg import LaserScan

    m = LaserScan()
    m.header.stamp.sec, m.header.stamp.nanosec = 100, 500_000_000
    m.header.frame_id = "sonar_link"
    m.angle_min, m.angle_increment = -1.0, 0.5
    m.angle_max = 0.5
    m.range_min, m.range_max = 0.5, 200.0
    m.ranges = [1.0, float("nan"), float("inf"), 300.0]
    s = msgconv.scan_to_arrays(m)
    assert s.t == 100.5
    assert s.ranges[0] == 1.0 and np.isnan(s.ranges[1:]).all()
    assert s.ranges.dtype == np.float64
    assert s.intensities is None  # an rclpy message's empty array.array
    m.intensities = [1.0, 0.5, 0.25, 1.0]
    assert msgconv.scan_to_arrays(m).intensities.tolist() == [1.0, 0.5, 0.25, 1.0]


def test_scan_rosbags_message():
    from bathy_fix.bag.types import to_rosbags
    from bathy_fix.interfaces.messages import outgoing

    msg = to_rosbags(outgoing.laser_scan(2_500_000_000, "sonar_link",
                                         np.array([3.0, np.nan, 4.0]), -0.1, 0.1, 0.5, 100.0,
                                         0.5, np.ones(3)))
    s = msgconv.scan_to_arrays(msg)
    assert s.t == 2.5 and s.frame_id == "sonar_link" and s.n_valid == 2
    assert s.intensities.tolist() == [1.0, 1.0, 1.0]


def test_scan_intensities_one_per_beam_or_none():
    m = _scan_ns([10.0, 20.0, 30.0])
    assert msgconv.scan_to_arrays(m).intensities is None  # empty: the device gives none
    m.intensities = [1.0, 0.5, float("nan")]
    i = msgconv.scan_to_arrays(m).intensities
    assert i.dtype == np.float64 and i[:2].tolist() == [1.0, 0.5] and np.isnan(i[2])
    m.intensities = [1.0, 0.5]  # not one per range: unusable, the scan itself is fine
    s = msgconv.scan_to_arrays(m)
    assert s.intensities is None and s.n_valid == 3


# ----------------------------------------------------------------------------- PointCloud2
def _cloud_ns(points, *, dtype="<f4", pad=4, big=False, row_pad=0, height=1, fields="xyz"):
    pts = np.asarray(points, dtype=float)
    size = np.dtype(dtype).itemsize
    step = 3 * size + pad
    n = pts.shape[0]
    width = n // height
    row = width * step + row_pad
    buf = bytearray(row * height)
    code = 7 if size == 4 else 8
    dt = np.dtype((">" if big else "<") + dtype[1:])
    for i in range(n):
        r, c = divmod(i, width)
        for j in range(3):
            off = r * row + c * step + pad + j * size
            buf[off:off + size] = np.array(pts[i, j], dtype=dt).tobytes()
    flds = [NS(name=nm, offset=pad + j * size, datatype=code, count=1)
            for j, nm in enumerate(fields)]
    return NS(header=_header(7.0), height=height, width=width, fields=flds, is_bigendian=big,
              point_step=step, row_step=row, data=bytes(buf), is_dense=False)


@pytest.mark.parametrize("dtype,big,row_pad,height", [
    ("<f4", False, 0, 1), ("<f8", False, 0, 1), ("<f4", True, 0, 1), ("<f8", True, 8, 2),
    ("<f4", False, 12, 3),
])
def test_pointcloud_layouts(dtype, big, row_pad, height):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(6, 3)) * 10
    c = msgconv.pointcloud_to_points(_cloud_ns(pts, dtype=dtype, big=big, row_pad=row_pad,
                                               height=height))
    tol = 1e-5 if dtype.endswith("4") else 0
    assert c.n_points == 6 and c.n_invalid == 0 and c.t == 7.0
    assert np.allclose(c.points, pts, atol=tol * 100)


def test_pointcloud_nan_points_dropped():
    pts = np.array([[1.0, 2.0, 3.0], [np.nan, 0.0, 0.0], [4.0, np.inf, 1.0], [5.0, 6.0, 7.0]])
    c = msgconv.pointcloud_to_points(_cloud_ns(pts))
    assert c.n_invalid == 2 and np.allclose(c.points, pts[[0, 3]])


def test_pointcloud_errors_name_the_field():
    good = _cloud_ns(np.ones((2, 3)))
    bad = _cloud_ns(np.ones((2, 3)), fields="xyq")
    with pytest.raises(MessageError, match="'z'"):
        msgconv.pointcloud_to_points(bad)
    short = _cloud_ns(np.ones((2, 3)))
    short.data = short.data[:-3]
    with pytest.raises(MessageError, match="data"):
        msgconv.pointcloud_to_points(short)
    m = _cloud_ns(np.ones((2, 3)))
    m.fields[0].datatype = 5  # INT32
    with pytest.raises(MessageError, match="datatype"):
        msgconv.pointcloud_to_points(m)
    m = _cloud_ns(np.ones((2, 3)))
    m.fields[2].offset = m.point_step
    with pytest.raises(MessageError, match="offset"):
        msgconv.pointcloud_to_points(m)
    m = _cloud_ns(np.ones((2, 3)))
    m.row_step = 4
    with pytest.raises(MessageError, match="row_step"):
        msgconv.pointcloud_to_points(m)
    assert msgconv.pointcloud_to_points(good).points.shape == (2, 3)


def test_pointcloud_rclpy_and_empty():
    from sensor_msgs.msg import PointCloud2, PointField

    pts = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], dtype="<f4")
    m = PointCloud2()
    m.height, m.width = 1, 2
    m.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                for i, n in enumerate("xyz")]
    m.point_step, m.row_step = 12, 24
    m.data = pts.tobytes()
    assert np.allclose(msgconv.pointcloud_to_points(m).points, pts)
    m.width, m.data = 0, b""
    assert msgconv.pointcloud_to_points(m).points.shape == (0, 3)


# ----------------------------------------------------------------------------- Odometry
def test_odometry_rclpy_and_rosbags():
    from nav_msgs.msg import Odometry

    from bathy_fix.bag.types import to_rosbags
    from bathy_fix.interfaces.messages import outgoing

    cov = np.arange(36, dtype=float).reshape(6, 6)
    m = Odometry()
    m.header.stamp.sec = 5
    m.header.frame_id = "map"
    m.child_frame_id = "base_link"
    m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z = 1.0, 2.0, -3.0
    m.pose.pose.orientation.z, m.pose.pose.orientation.w = 0.6, 0.8
    m.pose.covariance = cov.reshape(-1)
    m.twist.twist.linear.x = 1.5
    m.twist.twist.angular.z = 0.1
    o = msgconv.odom_to_arrays(m)
    assert o.t == 5.0 and o.frame_id == "map" and o.child_frame_id == "base_link"
    assert np.allclose(o.position, [1, 2, -3]) and np.allclose(o.orientation, [0, 0, 0.6, 0.8])
    assert np.array_equal(o.pose_covariance, cov)  # row-major
    assert o.linear[0] == 1.5 and o.angular[2] == 0.1
    rb = to_rosbags(outgoing.odometry(5_000_000_000, "map", "base_link", [1, 2, -3],
                                      [0, 0, 0.6, 0.8], cov, [1.5, 0, 0], [0, 0, 0.1], None))
    o2 = msgconv.odom_to_arrays(rb)
    assert np.allclose(o2.position, o.position) and np.allclose(o2.pose_covariance, cov)


def test_odometry_bad_covariance():
    pose = NS(pose=NS(position=NS(x=0, y=0, z=0), orientation=NS(x=0, y=0, z=0, w=1)),
              covariance=[0.0] * 35)
    tw = NS(twist=NS(linear=NS(x=0, y=0, z=0), angular=NS(x=0, y=0, z=0)),
            covariance=[0.0] * 36)
    m = NS(header=_header(1.0, "map"), child_frame_id="base_link", pose=pose, twist=tw)
    with pytest.raises(MessageError, match="pose.covariance"):
        msgconv.odom_to_arrays(m)


# ----------------------------------------------------------------------------- Range, Imu
@pytest.mark.parametrize("value,status", [
    (12.0, "ok"), (math.inf, "no_return"), (-math.inf, "too_close"), (math.nan, "error"),
    (0.1, "out_of_range"), (500.0, "out_of_range"), (-2.0, "out_of_range"),
])
def test_range_rep117(value, status):
    m = NS(header=_header(2.0, "dvl_link"), range=value, min_range=0.3, max_range=120.0)
    r = msgconv.range_to_altitude(m)
    assert r.status == status
    assert (r.altitude == value) if status == "ok" else math.isnan(r.altitude)


def test_range_rclpy_and_bad_limits():
    from sensor_msgs.msg import Range

    m = Range()
    m.header.frame_id = "dvl_link"
    m.min_range, m.max_range, m.range = 0.3, 120.0, 20.5
    assert msgconv.range_to_altitude(m).altitude == pytest.approx(20.5)
    m.min_range = float("nan")
    with pytest.raises(MessageError, match="min_range"):
        msgconv.range_to_altitude(m)


def test_imu():
    from sensor_msgs.msg import Imu

    m = Imu()
    m.orientation.x, m.orientation.w = 0.0, 1.0
    m.orientation_covariance = np.diag([1e-4, 2e-4, 3e-4]).reshape(-1)
    i = msgconv.imu_to_quat(m)
    assert i.has_orientation and np.allclose(i.orientation, [0, 0, 0, 1])
    assert np.allclose(np.diag(i.orientation_covariance), [1e-4, 2e-4, 3e-4])
    m.orientation_covariance[0] = -1.0
    assert not msgconv.imu_to_quat(m).has_orientation
