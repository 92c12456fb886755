"""A small simulated ping stream over maps/demo_bay.tif for the fix-node tests.

Straight run across the 'rough' region of the demo map at constant altitude, the paper's
sonar (48-beam cone, 15 deg depression, 120 deg fan), 5 % range noise, DVL altitude with
0.1 m noise, an INS prior offset from the truth with a stated covariance.  Pure numpy /
bathy_fix.core: the ROS tests turn the samples into messages with ``*_msg`` below.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bathy_fix.core import frames
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.core.terrain import DEMO_REGIONS

MAP_PATH = Path(__file__).resolve().parents[1] / "maps" / "demo_bay.tif"
N_BEAMS = 48
ANGLE_INC = np.radians(2.5)
ANGLE_MIN = -0.5 * (N_BEAMS - 1) * ANGLE_INC
ANGLES = ANGLE_MIN + ANGLE_INC * np.arange(N_BEAMS)
DEPRESSION = np.radians(15.0)
ALTITUDE = 20.0
INS_OFFSET = np.array([2.5, -2.0, 0.0])
INS_COV6 = np.diag([9.0, 9.0, 0.25, 1e-4, 1e-4, 4e-4])


@dataclass
class Sample:
    t: float
    truth: np.ndarray  # (3,)
    q: np.ndarray  # (4,) true ENU attitude
    ranges: np.ndarray  # (48,)
    altitude: float
    ins: np.ndarray  # (3,) INS position (truth + offset)


def stream(bmap: BathymetryMap, n: int, t0: float, dt: float = 0.1, seed: int = 0,
           heading_deg: float = 60.0, speed: float = 1.5) -> list[Sample]:
    """n pings over the rough region starting at time t0 (s)."""
    rng = np.random.default_rng(seed)
    x0, y0 = DEMO_REGIONS["rough"].center
    hdg = np.radians(heading_deg)
    v = speed * np.array([np.sin(hdg), np.cos(hdg)])  # true heading, clockwise from north
    q = frames.quat_from_hpr(hdg, 0.0, 0.0)
    beams = frames.cone_beams(-DEPRESSION, -ANGLES)
    out = []
    for k in range(n):
        t = t0 + k * dt
        x, y = np.array([x0 - 40.0, y0 - 40.0]) + v * (k * dt)
        z = float(bmap.elevation(x, y)) + ALTITUDE
        p = np.array([x, y, z])
        eta = float(frames.grid_convergence(bmap.crs, x, y))
        off, dirs = frames.beams_to_map(beams, np.zeros(3), np.eye(3), q, eta)
        t_true = bmap.raycast(p + off, dirs).t
        ranges = t_true * (1.0 + 0.05 * rng.standard_normal(N_BEAMS))
        alt = bmap.raycast(p[None], np.array([[0.0, 0.0, -1.0]])).t[0]
        alt = float(alt + 0.1 * rng.standard_normal())
        out.append(Sample(t, p, q, ranges, alt, p + INS_OFFSET))
    return out


def load_map() -> BathymetryMap:
    return BathymetryMap.from_file(MAP_PATH)


# ----------------------------------------------------------------------------- messages
def stamp(msg_header, t: float) -> None:
    from bathy_fix.interfaces.messages import sec_to_stamp

    msg_header.stamp.sec, msg_header.stamp.nanosec = sec_to_stamp(t)


def odom_msg(t: float, pos, q, cov6=INS_COV6, frame: str = "map"):
    from nav_msgs.msg import Odometry

    m = Odometry()
    stamp(m.header, t)
    m.header.frame_id = frame
    m.child_frame_id = "base_link"
    m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z = map(float, pos)
    o = m.pose.pose.orientation
    o.x, o.y, o.z, o.w = map(float, q)
    m.pose.covariance = [float(c) for c in np.asarray(cov6, float).reshape(-1)]
    return m


def range_msg(t: float, altitude: float, frame: str = "dvl_link"):
    from sensor_msgs.msg import Range

    m = Range()
    stamp(m.header, t)
    m.header.frame_id = frame
    m.radiation_type = Range.ULTRASOUND
    m.field_of_view = 0.05
    m.min_range, m.max_range = 0.3, 200.0
    m.range = float(altitude)
    return m


def scan_msg(t: float, ranges, angle_min: float = ANGLE_MIN, angle_inc: float = ANGLE_INC,
             frame: str = "sonar_link", angle_max: float | None = None):
    from sensor_msgs.msg import LaserScan

    r = np.asarray(ranges, dtype=np.float32)
    m = LaserScan()
    stamp(m.header, t)
    m.header.frame_id = frame
    m.angle_min = float(angle_min)
    m.angle_increment = float(angle_inc)
    m.angle_max = float(angle_min + (r.size - 1) * angle_inc) if angle_max is None \
        else float(angle_max)
    m.range_min, m.range_max = 0.5, 300.0
    m.ranges = [float(v) for v in r]
    return m
