"""Bag writing and reading: topics, types, stamps, frames, values; truncated bag recovery."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from bathy_fix.bag.reader import BagReader
from bathy_fix.core import sim
from bathy_fix.errors import BagError

TYPES = {"/sonar/scan": "sensor_msgs/msg/LaserScan", "/dvl/altitude": "sensor_msgs/msg/Range",
         "/ins/odom": "nav_msgs/msg/Odometry", "/ins/imu": "sensor_msgs/msg/Imu",
         "/ground_truth/odom": "nav_msgs/msg/Odometry"}
FRAMES = {"/sonar/scan": "sonar_link", "/dvl/altitude": "dvl_link", "/ins/odom": "map",
          "/ins/imu": "base_link", "/ground_truth/odom": "map"}


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_simulated_bag_topics_types_stamps(sim_bags, short_sim, storage):
    ts = get_typestore(Stores.ROS2_JAZZY)
    events = {t: [] for t in TYPES}
    kind = {sim.SonarScan: "/sonar/scan", sim.DvlAltitude: "/dvl/altitude",
            sim.InsOdom: "/ins/odom", sim.ImuSample: "/ins/imu",
            sim.GroundTruth: "/ground_truth/odom"}
    for e in short_sim.events():
        if type(e) in kind:
            events[kind[type(e)]].append(e)
    with Reader(sim_bags[storage]) as r:   # plain rosbags reads it
        assert {c.topic: c.msgtype for c in r.connections} == TYPES
        seen = {t: 0 for t in TYPES}
        last = 0
        for conn, log_ns, raw in r.messages():
            assert log_ns >= last
            last = log_ns
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            e = events[conn.topic][seen[conn.topic]]
            seen[conn.topic] += 1
            ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert ns == log_ns == short_sim.config.epoch_ns + round(e.t * 1e9)
            assert msg.header.frame_id == FRAMES[conn.topic]
            if conn.topic == "/sonar/scan":
                np.testing.assert_array_equal(msg.ranges, e.ranges.astype(np.float32))
                assert msg.angle_increment == pytest.approx(np.radians(2.5))
            elif conn.topic == "/ins/odom":
                assert msg.child_frame_id == "base_link"
                np.testing.assert_array_equal(msg.pose.covariance, e.pose_covariance.ravel())
                assert msg.pose.pose.position.x == e.position[0]
            elif conn.topic == "/dvl/altitude":
                assert msg.range == pytest.approx(e.altitude, abs=1e-5)
                assert msg.variance == pytest.approx(0.01)
        assert seen == {t: len(v) for t, v in events.items()}
    meta = (sim_bags[storage] / "metadata.yaml").read_text()
    assert "bathy_fix.seed: '4'" in meta and "version: 9" in meta


def _truncate(src, dst, fraction):
    shutil.copytree(src, dst)
    f = next(p for p in dst.iterdir() if p.suffix in (".mcap", ".db3"))
    f.write_bytes(f.read_bytes()[: int(f.stat().st_size * fraction)])
    return dst


@pytest.fixture(scope="module")
def long_bags(demo_map, tmp_path_factory):
    """150 s (several 1 MiB MCAP chunks), pings at 0.5 Hz: for truncation."""
    from bathy_fix.bag.writer import write_simulation

    path = sim.straight_run((300480.0, 4597600.0), (300800.0, 4597600.0))
    s = sim.simulate(demo_map, sim.SimConfig(path=path, duration=150.0,
                                             sonar=sim.SonarModel(ping_rate=0.5)), seed=2)
    root = tmp_path_factory.mktemp("long")
    out = {}
    for storage in ("mcap", "sqlite3"):
        out[storage] = root / storage
        write_simulation(s, out[storage], storage=storage)
    return out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_truncated_bag_is_recovered(long_bags, tmp_path, storage):
    full = [(m.topic, m.log_ns, m.data) for m in BagReader(long_bags[storage]).messages()]
    bad = _truncate(long_bags[storage], tmp_path / "cut", 0.5)
    with pytest.raises(Exception):
        Reader(bad).open()                      # rosbags alone cannot open it
    with BagReader(bad) as r:
        assert r.recovered and "truncated" in r.truncated
        assert set(r.topics) == set(TYPES)
        got = [(m.topic, m.log_ns, m.data) for m in r.messages()]
    assert 0.25 * len(full) < len(got) < 0.6 * len(full)
    index = {(t, ns): d for t, ns, d in full}
    for t, ns, d in got:                        # everything recovered is genuine
        assert index[(t, ns)] == d
    assert [ns for _, ns, _ in got] == sorted(ns for _, ns, _ in got)


def test_not_a_bag(tmp_path):
    with pytest.raises(BagError, match="does not exist"):
        BagReader(tmp_path / "nope")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(BagError, match="is not a rosbag2"):
        BagReader(tmp_path)
    with pytest.raises(BagError, match="not a rosbag2 storage file"):
        BagReader(tmp_path / "notes.txt")
    junk = tmp_path / "j"
    junk.mkdir()
    (junk / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}\n")
    with pytest.raises(BagError, match="not a rosbag2"):
        BagReader(junk)
