"""The messages of the simulated sensors: topics, frames, types, and one event's messages.

:func:`event_messages` turns one event of :mod:`bathy_fix.core.sim` into the messages of
the package's simulated topics (:data:`SIM_TOPICS`, design §7), described by
:mod:`~bathy_fix.interfaces.messages.outgoing`; the bag writer (``bathy_fix simulate``) and
``sim_node``'s live mode both send them, so a simulated bag and a live simulation carry the
same messages.
"""

from __future__ import annotations

from typing import Iterator, Mapping

import numpy as np

from ...core import sim
from . import outgoing as out
from .outgoing import Outgoing

__all__ = ["SIM_FRAMES", "SIM_RELIABLE", "SIM_TOPICS", "SIM_TYPES", "event_messages"]

#: Topic of each simulated stream; None = not sent.
SIM_TOPICS: dict[str, str | None] = {
    "scan": "/sonar/scan",
    "points": "/sonar/points",
    "dvl": "/dvl/altitude",
    "ins": "/ins/odom",
    "imu": "/ins/imu",
    "truth": "/ground_truth/odom",
    "depth": None,
}

#: Frame ids of the simulated messages (REP-103 / REP-105, design §7).
SIM_FRAMES = {"map": "map", "base": "base_link", "sonar": "sonar_link", "dvl": "dvl_link"}

#: Message type of each simulated stream.
SIM_TYPES = {"scan": out.LASER_SCAN, "points": out.POINT_CLOUD2, "dvl": out.RANGE,
             "ins": out.ODOMETRY, "imu": out.IMU, "truth": out.ODOMETRY,
             "depth": out.POSE_COV_STAMPED}

#: Streams recorded and published reliably (the rest as sensor data: best effort).
SIM_RELIABLE = frozenset({"ins", "truth", "depth"})


def _depth_covariance(sigma: float) -> np.ndarray:
    """z variance ``sigma**2``; -1 on the other axes: not measured (robot_localization's
    convention: ignored)."""
    cov = np.zeros((6, 6))
    cov[2, 2] = sigma ** 2
    for i in (0, 1, 3, 4, 5):
        cov[i, i] = -1.0
    return cov


def event_messages(e: sim.Event, ns: int, topics: Mapping[str, str | None],
                   frames: Mapping[str, str]) -> Iterator[tuple[str, Outgoing]]:
    """(topic, message) pairs of one simulation event, stamped ``ns``.

    Parameters
    ----------
    e : a :data:`bathy_fix.core.sim.Event`
    ns : header stamp (int, ns since the epoch): ``epoch_ns + e.t`` in a bag
    topics : stream -> topic (:data:`SIM_TOPICS`' keys); a stream whose topic is None or
        missing yields nothing
    frames : frame ids (:data:`SIM_FRAMES`' keys)
    """
    if isinstance(e, sim.InsOdom):
        if topics.get("ins"):
            yield topics["ins"], out.odometry(ns, frames["map"], frames["base"], e.position,
                                              e.orientation, e.pose_covariance, e.velocity,
                                              e.angular_velocity, e.twist_covariance)
    elif isinstance(e, sim.ImuSample):
        if topics.get("imu"):
            yield topics["imu"], out.imu(ns, frames["base"], e.orientation, e.angular_velocity,
                                         e.linear_acceleration, e.orientation_covariance,
                                         e.angular_velocity_covariance,
                                         e.linear_acceleration_covariance)
    elif isinstance(e, sim.DvlAltitude):
        if topics.get("dvl"):
            yield topics["dvl"], out.dvl_range(ns, frames["dvl"], e.altitude, e.min_range,
                                               e.max_range, e.field_of_view, e.sigma ** 2)
    elif isinstance(e, sim.SonarScan) and e.beams is not None:
        if topics.get("points"):
            yield topics["points"], out.point_cloud(ns, frames["sonar"], e.points)
    elif isinstance(e, sim.SonarScan):
        if topics.get("scan"):
            yield topics["scan"], out.laser_scan(ns, frames["sonar"], e.ranges, e.angle_min,
                                                 e.angle_increment, e.range_min, e.range_max,
                                                 e.scan_time, e.intensities)
    elif isinstance(e, sim.GroundTruth):
        if topics.get("truth"):
            yield topics["truth"], out.odometry(ns, frames["map"], frames["base"], e.position,
                                                e.orientation, None, e.velocity,
                                                e.angular_velocity, None)
    elif isinstance(e, sim.DepthSample):
        if topics.get("depth"):
            yield topics["depth"], out.pose_with_covariance(
                ns, frames["map"], (0.0, 0.0, e.z), (0.0, 0.0, 0.0, 1.0),
                _depth_covariance(e.sigma))
