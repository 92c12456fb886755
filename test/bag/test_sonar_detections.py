"""marine_acoustic_msgs/SonarDetections: conversion to points, the shipped definitions in the
rosbags typestore, a round trip through a bag, and a replay of a mission recorded as
detections (the same fixes as its LaserScan original)."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from bathy_fix.bag.reader import BagReader
from bathy_fix.bag.types import shipped_types, typestore
from bathy_fix.bag.writer import BagWriter
from bathy_fix.core import frames
from bathy_fix.interfaces.messages import MessageError, detections_to_points
from bathy_fix.interfaces.messages.outgoing import SONAR_DETECTIONS
from bathy_fix.interfaces.params.fix_node import FixNodeParams
from bathy_fix.replay import ReplayOptions, replay

C = 1500.0  # m/s


def _msg(twtt, tx, rx, c=C, flags=None, sec=12, frame="sonar_link"):
    """A rosbags SonarDetections of the shipped definition."""
    ts = typestore()
    T = ts.types
    hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=5),
                                   frame_id=frame)
    info = T["marine_acoustic_msgs/msg/PingInfo"](
        frequency=400e3, sound_speed=c, tx_beamwidths=np.zeros(0, np.float32),
        rx_beamwidths=np.zeros(0, np.float32))
    flag = T["marine_acoustic_msgs/msg/DetectionFlag"]
    f32 = lambda v: np.asarray(v, np.float32)  # noqa: E731
    n = len(twtt)
    return T[SONAR_DETECTIONS](
        header=hdr, ping_info=info,
        flags=[flag(flag=int(v)) for v in (flags if flags is not None else [])],
        two_way_travel_times=f32(twtt), tx_delays=f32(np.zeros(n)),
        intensities=f32(np.ones(n)), tx_angles=f32(tx), rx_angles=f32(rx))


def test_shipped_definitions_are_registered():
    types = shipped_types()
    assert set(types) == {"marine_acoustic_msgs/msg/SonarDetections",
                          "marine_acoustic_msgs/msg/PingInfo",
                          "marine_acoustic_msgs/msg/DetectionFlag"}
    names = [n for n, _ in typestore().fielddefs[SONAR_DETECTIONS][1]]
    assert names == ["header", "ping_info", "flags", "two_way_travel_times", "tx_delays",
                     "intensities", "tx_angles", "rx_angles"]


def test_ranges_and_beams_from_travel_times_and_angles():
    tx = np.radians([0.0, 0.0, 10.0, 0.0, 5.0])
    rx = np.radians([0.0, 30.0, 0.0, -45.0, 60.0])
    r = np.array([20.0, 23.0, 21.0, 28.0, 40.0])
    out = detections_to_points(_msg(2.0 * r / C, tx, rx, flags=[0, 0, 0, 0, 0]))
    assert out.t == pytest.approx(12.000000005) and out.frame_id == "sonar_link"
    assert out.n_points == 5 and out.n_invalid == 0
    np.testing.assert_allclose(np.linalg.norm(out.points, axis=1), r, rtol=1e-6)
    d = out.points / r[:, None]
    np.testing.assert_allclose(d[0], [0, 0, -1], atol=1e-7)              # nadir
    np.testing.assert_allclose(d[1], [0, -0.5, -math.sqrt(0.75)], atol=1e-6)  # starboard
    np.testing.assert_allclose(d[2, 0], math.sin(math.radians(10)), rtol=1e-6)  # forward
    assert d[3, 1] > 0  # negative rx: to port (+y in FLU)
    np.testing.assert_allclose(d[4, :2], [math.sin(math.radians(5)),
                                          -math.sin(math.radians(60))], rtol=1e-6)


def test_flagged_and_impossible_beams_are_dropped_and_counted():
    tx = np.radians([0.0, 0.0, 80.0, 0.0])
    rx = np.radians([0.0, 10.0, 80.0, 0.0])  # beam 2: the cones do not meet
    out = detections_to_points(_msg([0.03, 0.03, 0.03, np.nan], tx, rx, flags=[0, 1, 0, 0]))
    assert out.n_points == 4 and out.n_invalid == 3 and out.points.shape == (1, 3)


@pytest.mark.parametrize("kw, match", [
    (dict(twtt=[0.03, 0.03], tx=[0.0], rx=[0.0, 0.0]), "one value per beam"),
    (dict(twtt=[0.03], tx=[0.0], rx=[0.0], c=0.0), r"sound_speed must be > 0 .*unknown"),
    (dict(twtt=[0.03], tx=[0.0], rx=[0.0], c=-1.0), "sound_speed must be > 0"),
    (dict(twtt=[0.03, 0.03], tx=[0.0, 0.0], rx=[0.0, 0.0], flags=[0]), "flags has 1 values"),
])
def test_bad_detections_are_refused_with_a_reason(kw, match):
    with pytest.raises(MessageError, match=match):
        detections_to_points(_msg(**kw))


def test_round_trip_through_a_bag(tmp_path):
    """Written with the shipped definitions, read back, the same points; the bag carries the
    definition, so another reader can decode it."""
    msgs = [_msg(2.0 * np.array([20.0, 25.0]) / C, [0.0, 0.1], [0.2, -0.3], sec=s)
            for s in (1, 2, 3)]
    for storage in ("mcap", "sqlite3"):
        path = tmp_path / storage
        with BagWriter(path, storage) as w:
            w.add_topic("/sonar/detections", SONAR_DETECTIONS)
            for k, m in enumerate(msgs):
                w.write("/sonar/detections", (k + 1) * 10**9, m)
        with BagReader(path) as r:
            t = r.topics["/sonar/detections"]
            assert t.msgtype == SONAR_DETECTIONS and t.count == 3
            assert "float32[] two_way_travel_times" in t.msgdef
            got = [detections_to_points(BagReader.deserialize(m.data, m.msgtype))
                   for m in r.messages()]
        for a, m in zip(got, msgs):
            b = detections_to_points(m)
            assert a.t == b.t
            np.testing.assert_array_equal(a.points, b.points)


def _as_detections(scan, depression: float):
    """A LaserScan of the paper's cone recorded as SonarDetections of the same beams."""
    ang = scan.angle_min + scan.angle_increment * np.arange(len(scan.ranges))
    v = frames.cone_beams(-depression, -ang)
    m = _msg(2.0 * np.asarray(scan.ranges, float) / C, np.arcsin(v[:, 0]), np.arcsin(-v[:, 1]),
             frame=scan.header.frame_id)
    m.header.stamp = scan.header.stamp
    return m


def test_replay_of_detections_matches_its_laserscan(sim_bags, demo_map, tmp_path):
    """The short mission with its scans re-recorded as detections replays to the same fixes,
    but for one ping whose message has a sound speed of 0 (refused: bad_message), as the
    scans with their intensities ignored (a SonarDetections' intensities are not relative
    amplitudes: every beam nominal).  Ranges and beams go through float32 travel times and
    angles: the fixes move by micrometres typically, up to 0.22 m (a quarter of its sigma)
    where a search's candidates reorder or a beam sits on an occlusion edge of the jagged
    likelihood."""
    src = sim_bags["mcap"]
    bag = tmp_path / "detections"
    dep = math.radians(FixNodeParams().sonar_depression_deg)
    with BagReader(src) as r, BagWriter(bag, "mcap") as w:
        for t in r.topics.values():
            if t.name == "/sonar/scan":
                w.add_topic("/sonar/detections", SONAR_DETECTIONS)
            else:
                w.add_topic(t.name, t.msgtype)
        k = 0
        for m in r.messages():
            if m.topic == "/sonar/scan":
                scan = BagReader.deserialize(m.data, m.msgtype)
                det = _as_detections(scan, dep)
                k += 1
                if k == 10:  # a driver that lost its sound speed: this ping is refused
                    det.ping_info.sound_speed = 0.0
                    bad_stamp = round(float(scan.header.stamp.sec)
                                      + 1e-9 * scan.header.stamp.nanosec, 6)
                w.write("/sonar/detections", m.log_ns, det)
            else:
                w.write_raw(m.topic, m.log_ns, m.data)
    opts = dict(bmap=demo_map, progress=False, write_report=False)
    a = replay(src, tmp_path / "scan", ReplayOptions(
        params=FixNodeParams(scan_intensities="ignore"), **opts))
    b = replay(bag, tmp_path / "det", ReplayOptions(
        params=FixNodeParams(sonar_input="detections"), **opts))
    sa = json.loads((tmp_path / "scan" / "summary.json").read_text())
    sb = json.loads((tmp_path / "det" / "summary.json").read_text())
    assert sb["pings"]["total"] == sa["pings"]["total"] == 50
    assert sb["pings"]["by_reason"]["bad_message"] == 1
    pa = {round(o.stamp, 6): o for o in a.outcomes if o.status == "ok"}
    pb = {round(o.stamp, 6): o for o in b.outcomes if o.status == "ok"}
    pa.pop(bad_stamp, None)
    assert set(pb) == set(pa)
    common = sorted(pa)
    d = np.array([np.linalg.norm(pa[t].fix.position - pb[t].fix.position) for t in common])
    # in CRLB sigmas of the scan's fix: a search's start can move by a lattice step when
    # the float32 ranges reorder two near-equal candidates, and the jagged maximum found
    # from there lies within the fix's own uncertainty
    s = np.array([math.sqrt(np.trace(pa[t].fix.covariance[:2, :2]) / 2.0) for t in common])
    assert np.median(d) < 1e-4 and np.all(d < 0.5 * s), (d, s)


def test_fix_node_without_the_message_package_says_so(ros_context, demo_map):
    """sonar_input 'detections' needs marine_acoustic_msgs in the node: without it, start-up
    stops with a ConfigError that names the parameter and the package."""
    from rclpy.parameter import Parameter

    from bathy_fix.errors import ConfigError
    from bathy_fix.ros.fix_node import FixNode, sonar_detections_type

    try:
        import marine_acoustic_msgs  # noqa: F401
    except ImportError:
        with pytest.raises(ConfigError, match="'sonar_input' is 'detections' but the "
                                              "marine_acoustic_msgs package"):
            FixNode(context=ros_context, bmap=demo_map,
                    parameter_overrides=[Parameter("sonar_input", value="detections")])
    else:
        assert sonar_detections_type().__name__ == "SonarDetections"


def test_points_namespace_message_is_duck_typed():
    """Any object with the fields converts (an rclpy message, a rosbags one, a namespace)."""
    ns = SimpleNamespace(
        header=SimpleNamespace(stamp=SimpleNamespace(sec=3, nanosec=0), frame_id="s"),
        ping_info=SimpleNamespace(sound_speed=1480.0), flags=[],
        two_way_travel_times=[0.04], tx_angles=[0.0], rx_angles=[0.0])
    out = detections_to_points(ns)
    np.testing.assert_allclose(out.points, [[0.0, 0.0, -29.6]], rtol=1e-12)
