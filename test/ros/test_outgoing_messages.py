"""The one description of each outgoing message, filled by both sides: the rclpy message the
nodes publish and the rosbags message the bag writer writes carry the same bytes.

The rclpy message is copied back into rosbags by :func:`bathy_fix.ros.convert.from_rclpy`,
which walks rclpy's own field types: an independent route from
:func:`bathy_fix.bag.types.to_rosbags`, which walks the rosbags typestore's.
"""

from __future__ import annotations

from dataclasses import replace

from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pytest

from bathy_fix.bag.types import to_rosbags, typestore
from bathy_fix.interfaces.messages import outgoing
from bathy_fix.ros.convert import ConversionError, from_rclpy, to_message

REPO = Path(__file__).resolve().parents[2]
NS0 = 1_700_000_000_123_456_789


def _same_bytes(message: outgoing.Outgoing) -> bytes:
    ts = typestore()
    ros = to_message(message)
    a = bytes(ts.serialize_cdr(from_rclpy(ros, ts, message.msgtype), message.msgtype))
    b = bytes(ts.serialize_cdr(to_rosbags(message), message.msgtype))
    assert a == b, message.msgtype
    return a


def _outcome(q=(0.0, 0.0, 0.6, 0.8)):
    rng = np.random.default_rng(5)
    a = rng.normal(size=(6, 6))
    return NS(fix=NS(position=np.array([300500.0, 4597600.0, -61.5])),
              covariance6=lambda: a @ a.T, attitude=np.array(q),
              predicted_ranges=np.array([30.0, np.nan, 31.5]))


def _state(with_m2o=True):
    rng = np.random.default_rng(6)
    p, t = rng.normal(size=(6, 6)), rng.normal(size=(6, 6))
    m2o = NS(translation=np.array([1.0, -2.0, 0.1]), rotation=np.array([0, 0, 0.1, 0.995]),
             covariance=np.eye(6) * 0.3) if with_m2o else None
    return NS(t=1_700_000_000.1, position=np.array([1.0, 2.0, -40.0]),
              orientation=np.array([0.0, 0.0, 0.0, 1.0]), pose_covariance=p @ p.T,
              velocity_body=np.array([1.5, 0.0, 0.01]),
              angular_velocity_body=np.array([0.0, 0.0, 0.02]), twist_covariance=t @ t.T,
              map_to_odom=m2o)


def test_fix_odometry_and_map_to_odom_fill_alike():
    fix = outgoing.fix(_outcome(), NS0, "map")
    _same_bytes(fix)
    assert fix.fields["header"] == {"stamp": {"sec": 1_700_000_000, "nanosec": 123_456_789},
                                    "frame_id": "map"}
    q = fix.fields["pose"]["pose"]["orientation"]
    assert (q["z"], q["w"]) == (0.6, 0.8)
    assert outgoing.fix(_outcome(q=(0.0, 0.0, 0.0, 0.0)), NS0, "map") is None  # not finite
    odo = outgoing.filtered_odometry(_state(), "map", "base_link")
    _same_bytes(odo)
    assert odo.fields["child_frame_id"] == "base_link"
    # the stamp is the nanosecond nearest to the state's float time, as ekf_node's always was
    assert odo.fields["header"]["stamp"]["sec"] == 1_700_000_000
    assert abs(odo.fields["header"]["stamp"]["nanosec"] - 100_000_000) < 250
    _same_bytes(outgoing.map_to_odom(_state(), "map"))
    assert outgoing.map_to_odom(_state(with_m2o=False), "map") is None


def test_predicted_scan_keeps_the_input_scans_header_and_angles():
    scan = NS(header=NS(stamp=NS(sec=5, nanosec=7), frame_id="sonar_link"), angle_min=-1.0,
              angle_max=1.0, angle_increment=1.0, time_increment=0.0, scan_time=0.5,
              range_min=0.5, range_max=float("inf"))
    m = outgoing.predicted_scan(_outcome(), scan, max_range=200.0)
    _same_bytes(m)
    f = m.fields
    assert f["header"]["stamp"] == {"sec": 5, "nanosec": 7} and f["range_max"] == 200.0
    assert f["ranges"].tolist() == [30.0, 201.0, 31.5]  # no prediction: range_max + 1


def test_simulated_sensor_messages_fill_alike(tmp_path):
    from bathy_fix.core import sim
    from bathy_fix.core.bathymetry import BathymetryMap
    from bathy_fix.interfaces.messages.simulation import (SIM_FRAMES, SIM_TOPICS, SIM_TYPES,
                                                          event_messages)

    bmap = BathymetryMap.from_file(REPO / "maps" / "demo_bay.tif")
    cfg = sim.SimConfig(path=sim.straight_run((300480.0, 4597600.0), (300600.0, 4597600.0)),
                        duration=2.0)
    dvl_beams = sim.SonarModel(geometry="vectors", points=True,
                               beam_vectors=(0.5, 0.0, -0.866, -0.5, 0.0, -0.866))
    topics = dict(SIM_TOPICS, depth="/depth")
    seen = set()
    for c in (cfg, replace(cfg, sonar=dvl_beams)):   # a multibeam's scans, a DVL's points
        for a in sim.simulate(bmap, c, seed=1).arrivals():
            for topic, message in event_messages(a.event, NS0, topics, SIM_FRAMES):
                key = next(k for k, v in topics.items() if v == topic)
                assert message.msgtype == SIM_TYPES[key]
                if key not in seen:
                    _same_bytes(message)
                    seen.add(key)
    assert seen == set(SIM_TYPES)


def test_descriptions_that_do_not_fit_their_type_are_refused():
    good = outgoing.dvl_range(NS0, "dvl_link", 10.0, 0.3, 100.0, 0.05)
    extra = outgoing.Outgoing(good.msgtype, dict(good.fields, bogus=1))
    missing = outgoing.Outgoing(good.msgtype, {k: v for k, v in good.fields.items()
                                               if k != "range"})
    with pytest.raises(ValueError, match="bogus"):
        to_rosbags(extra)
    with pytest.raises(ConversionError, match="bogus"):
        to_message(extra)
    with pytest.raises(ValueError, match="range is not given"):
        to_rosbags(missing)
    with pytest.raises(ValueError, match="36 entries"):
        outgoing.pose_with_covariance(NS0, "map", (0, 0, 0), (0, 0, 0, 1), np.eye(3))
