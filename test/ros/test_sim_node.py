"""sim_node (bag play, live mission) and the rosbags <-> rclpy converter."""

from __future__ import annotations

import time

import numpy as np
import pytest
from rclpy.parameter import Parameter

from bathy_fix.errors import BagError, ConfigError
from bathy_fix.ros.convert import ConversionError, from_rclpy, rclpy_class, to_rclpy

from ros_helpers import spin_until

import pingstream as ps


@pytest.fixture(scope="module")
def demo_map():
    return ps.load_map()


def _short_sim(bmap, duration=3.0, ping_rate=2.0, seed=1):
    from bathy_fix.core import sim
    from bathy_fix.core.terrain import DEMO_REGIONS

    r = DEMO_REGIONS["rough"]
    yc = r.center[1]
    cfg = sim.SimConfig(path=sim.straight_run((r.xmin + 20, yc), (r.xmax - 20, yc)),
                        duration=duration, sonar=sim.SonarModel(ping_rate=ping_rate))
    return sim.simulate(bmap, cfg, seed=seed)


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory, demo_map):
    from bathy_fix.bag.writer import write_simulation

    out = tmp_path_factory.mktemp("bags") / "short"
    counts = write_simulation(_short_sim(demo_map), out, storage="mcap")
    return out, counts


# ----------------------------------------------------------------------------- convert
def test_convert_round_trip_common_types():
    from bathy_fix.bag.types import to_rosbags, typestore
    from bathy_fix.interfaces.messages import outgoing

    ts = typestore()
    scan = to_rosbags(outgoing.laser_scan(1_500_000_000, "sonar_link",
                                          np.array([1.0, np.nan, 3.0]), -0.1, 0.1, 0.5, 100.0,
                                          0.5, np.ones(3)))
    r = to_rclpy(scan)
    assert type(r).__name__ == "LaserScan" and r.header.frame_id == "sonar_link"
    assert (r.header.stamp.sec, r.header.stamp.nanosec) == (1, 500_000_000)
    assert r.ranges[0] == 1.0 and np.isnan(r.ranges[1])
    back = from_rclpy(r, ts)
    assert np.allclose(back.ranges, scan.ranges, equal_nan=True)
    assert ts.serialize_cdr(back, "sensor_msgs/msg/LaserScan")  # writable again
    cov = np.arange(36.0)
    odo = to_rosbags(outgoing.odometry(2_000_000_000, "map", "base_link", [1, 2, 3],
                                       [0, 0, 0, 1], cov.reshape(6, 6)))
    ro = to_rclpy(odo, "nav_msgs/msg/Odometry")
    assert np.allclose(ro.pose.covariance, cov) and ro.child_frame_id == "base_link"
    # nested sequences of messages and byte data
    from sensor_msgs.msg import PointCloud2, PointField

    pc = PointCloud2()
    pc.fields = [PointField(name=n, offset=4 * i, datatype=7, count=1)
                 for i, n in enumerate("xyz")]
    pc.height, pc.width, pc.point_step, pc.row_step = 1, 1, 12, 12
    pc.data = np.array([1, 2, 3], "<f4").tobytes()
    rb = from_rclpy(pc, ts)
    assert [f.name for f in rb.fields] == ["x", "y", "z"] and rb.data.dtype == np.uint8
    again = to_rclpy(rb)
    assert bytes(again.data) == bytes(pc.data) and again.fields[2].offset == 8


def test_convert_errors():
    with pytest.raises(ConversionError, match="not available"):
        rclpy_class("no_such_msgs/msg/Thing")
    with pytest.raises(ConversionError, match="pkg/msg/Name"):
        rclpy_class("LaserScan")


# ----------------------------------------------------------------------------- bag play
def _collector(ctx, topics):
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    node = Node("sim_node_test_peer", context=ctx)
    got: dict[str, list] = {t: [] for t in topics}
    qos = QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE)
    for topic, cls in topics.items():
        node.create_subscription(cls, topic, got[topic].append, qos)
    return node, got


def test_bag_play_with_clock(ros_context, ros_executor, small_bag):
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import LaserScan

    from bathy_fix.ros.sim_node import SimNode

    path, counts = small_bag
    peer, got = _collector(ros_context, {"/sonar/scan": LaserScan, "/ins/odom": Odometry,
                                         "/clock": Clock})
    node = SimNode(context=ros_context, parameter_overrides=[
        Parameter("bag_path", value=str(path)), Parameter("rate", value=10.0),
        Parameter("publish_clock", value=True), Parameter("start_delay_sec", value=0.0),
        Parameter("wait_for_topic", value="/sonar/scan"),
        Parameter("topics", value="/sonar/scan,/ins/odom")])
    ros_executor.add_node(node)
    ros_executor.add_node(peer)
    assert spin_until(ros_executor, lambda: node._pubs["/sonar/scan"].get_subscription_count()
                      > 0 and node._pubs["/ins/odom"].get_subscription_count() > 0, 10.0)
    t0 = time.monotonic()
    node.start()
    assert spin_until(ros_executor, lambda: node.done, 15.0)
    wall = time.monotonic() - t0
    spin_until(ros_executor, lambda: len(got["/ins/odom"]) >= counts["/ins/odom"], 3.0)

    def clock_caught_up() -> bool:  # the last /clock may arrive after the last INS message
        if not (got["/clock"] and got["/ins/odom"]):
            return False
        c, s = got["/clock"][-1].clock, got["/ins/odom"][-1].header.stamp
        return abs((c.sec - s.sec) + 1e-9 * (c.nanosec - s.nanosec)) < 0.5

    spin_until(ros_executor, clock_caught_up, 3.0)
    assert node.error is None
    assert node.published["/sonar/scan"] == counts["/sonar/scan"]
    assert "/ground_truth/odom" not in node.published
    assert len(got["/sonar/scan"]) == counts["/sonar/scan"]
    assert len(got["/ins/odom"]) == counts["/ins/odom"]
    assert wall < 3.0 / 10.0 + 2.0  # ~10x real time
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in got["/ins/odom"]]
    assert np.all(np.diff(stamps) > 0) and stamps[0] >= 1.7e9 - 1  # recorded stamps kept
    clk = [m.clock.sec + 1e-9 * m.clock.nanosec for m in got["/clock"]]
    assert len(clk) > 5 and np.all(np.diff(clk) >= 0)
    assert abs(clk[-1] - stamps[-1]) < 0.5


def test_bag_play_restamp(ros_context, ros_executor, small_bag):
    from sensor_msgs.msg import Range

    from bathy_fix.ros.sim_node import SimNode

    path, counts = small_bag
    peer, got = _collector(ros_context, {"/dvl/altitude": Range})
    node = SimNode(context=ros_context, parameter_overrides=[
        Parameter("bag_path", value=str(path)), Parameter("rate", value=1.0),
        Parameter("restamp", value=True), Parameter("start_delay_sec", value=0.0),
        Parameter("wait_for_topic", value="/dvl/altitude"),
        Parameter("topics", value="/dvl/altitude")])
    ros_executor.add_node(node)
    ros_executor.add_node(peer)
    node.start()
    assert spin_until(ros_executor, lambda: len(got["/dvl/altitude"]) >= 3, 10.0)
    m = got["/dvl/altitude"][0]
    assert abs(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec - time.time()) < 3.0
    node.stop()


def test_bag_errors(ros_context, tmp_path, small_bag):
    from bathy_fix.ros.sim_node import SimNode

    with pytest.raises(BagError, match="nowhere"):
        SimNode(context=ros_context,
                parameter_overrides=[Parameter("bag_path", value=str(tmp_path / "nowhere"))])
    with pytest.raises(BagError, match="/not/there"):
        SimNode(context=ros_context, parameter_overrides=[
            Parameter("bag_path", value=str(small_bag[0])),
            Parameter("topics", value="/sonar/scan,/not/there")])
    with pytest.raises(ConfigError, match="rate"):
        SimNode(context=ros_context, parameter_overrides=[Parameter("rate", value=0.0)])
    with pytest.raises(ConfigError, match="mission"):
        SimNode(context=ros_context, parameter_overrides=[Parameter("mission", value="moon")])
    with pytest.raises(ConfigError, match="bogus"):
        SimNode(context=ros_context, parameter_overrides=[Parameter("bogus", value=1)])


# ----------------------------------------------------------------------------- live -> fix_node
def test_live_mission_feeds_fix_node(ros_context, ros_executor, demo_map):
    """sim_node live (wall-clock stamps) -> fix_node over DDS, in one process."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry

    from bathy_fix.ros.fix_node import FixNode
    from bathy_fix.ros.sim_node import SimNode

    simulation = _short_sim(demo_map, duration=4.0, ping_rate=2.0, seed=2)
    fix = FixNode(context=ros_context, bmap=demo_map)
    peer, got = _collector(ros_context, {"/bathy_fix/fix": PoseWithCovarianceStamped,
                                         "/ground_truth/odom": Odometry})
    sim = SimNode(context=ros_context, simulation=simulation, parameter_overrides=[
        Parameter("start_delay_sec", value=0.0), Parameter("wait_for_topic",
                                                           value="/sonar/scan")])
    for n in (fix, peer, sim):
        ros_executor.add_node(n)
    assert spin_until(ros_executor, lambda: all(
        sim._pubs[t].get_subscription_count() > 0
        for t in ("/sonar/scan", "/ins/odom", "/dvl/altitude")), 10.0)
    sim.start()
    assert spin_until(ros_executor, lambda: sim.done, 20.0)
    spin_until(ros_executor, lambda: sum(fix.pipeline.counters()["statuses"].values())
               >= sim.published["/sonar/scan"], 5.0)
    assert sim.error is None and sim.published["/sonar/scan"] == 8
    c = fix.pipeline.counters()
    assert sum(c["statuses"].values()) >= 6, c
    assert c["statuses"].get("ok", 0) >= 3, c
    assert got["/bathy_fix/fix"], c
    f = got["/bathy_fix/fix"][-1]
    t = f.header.stamp.sec + 1e-9 * f.header.stamp.nanosec
    assert abs(t - time.time()) < 10.0  # live stamps are wall-clock
    truth = got["/ground_truth/odom"]
    tt = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in truth])
    k = int(np.argmin(np.abs(tt - t)))
    p = truth[k].pose.pose.position
    assert np.hypot(f.pose.pose.position.x - p.x, f.pose.pose.position.y - p.y) < 5.0


def test_bag_play_sim_time_drives_fix_node(ros_context, ros_executor, small_bag, demo_map):
    """/clock from the bag + use_sim_time on fix_node: recorded stamps are 'now', not stale."""
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from bathy_fix.ros.fix_node import FixNode
    from bathy_fix.ros.sim_node import SimNode

    path, counts = small_bag
    fix = FixNode(context=ros_context, bmap=demo_map,
                  parameter_overrides=[Parameter("use_sim_time", value=True)])
    peer, got = _collector(ros_context, {"/bathy_fix/fix": PoseWithCovarianceStamped})
    sim = SimNode(context=ros_context, parameter_overrides=[
        Parameter("bag_path", value=str(path)), Parameter("rate", value=2.0),
        Parameter("publish_clock", value=True), Parameter("start_delay_sec", value=0.0),
        Parameter("wait_for_topic", value="/sonar/scan")])
    for n in (fix, peer, sim):
        ros_executor.add_node(n)
    assert spin_until(ros_executor, lambda: sim._pubs["/ins/odom"].get_subscription_count()
                      > 0 and sim._pubs["/sonar/scan"].get_subscription_count() > 0, 10.0)
    sim.start()
    assert spin_until(ros_executor, lambda: sim.done, 15.0)
    spin_until(ros_executor, lambda: sum(fix.pipeline.counters()["statuses"].values())
               >= counts["/sonar/scan"], 5.0)
    c = fix.pipeline.counters()
    assert "stamp_future" not in c["outcomes"] and "ins_stamp_future" not in c["inputs"], c
    assert c["statuses"].get("ok", 0) >= 1 and got["/bathy_fix/fix"], c
    assert abs(fix.get_clock().now().nanoseconds * 1e-9 - 1.7e9) < 60  # the bag's clock


def test_sim_node_main_exit_codes(small_bag, tmp_path):
    import os
    from pathlib import Path
    import subprocess
    import sys

    repo = Path(__file__).resolve().parents[2]
    run = dict(cwd=repo, env=dict(os.environ), capture_output=True, text=True, timeout=60)
    ok = subprocess.run([sys.executable, "-m", "bathy_fix.ros.sim_node", "--ros-args", "-p",
                         f"bag_path:={small_bag[0]}", "-p", "rate:=20.0", "-p",
                         "start_delay_sec:=0.0"], **run)
    assert ok.returncode == 0, ok.stderr
    bad = subprocess.run([sys.executable, "-m", "bathy_fix.ros.sim_node", "--ros-args", "-p",
                          f"bag_path:={tmp_path / 'missing_bag'}"], **run)
    assert bad.returncode == 2 and "missing_bag" in bad.stderr and "Traceback" not in bad.stderr


class _StoppedPlayer:
    """What _play sees of a SimNode whose player has stopped on an error, kept up
    (``exit_when_done: false``)."""

    def __init__(self, error):
        self.error, self.done, self.cfg = error, True, {"exit_when_done": False}
        self.stopped = False

    def start(self):
        pass

    def stop(self):
        self.stopped = True


class _CtrlC:
    def spin_once(self, timeout_sec=None):
        raise KeyboardInterrupt


@pytest.mark.parametrize("error", [None, "BagError: /sonar/scan: truncated record"])
def test_ctrl_c_after_a_playback_error_still_exits_1(capsys, error):
    """Ctrl-C ends a failed player's spinning: exit 1 with its error, not 0 (a clean player
    still lets the KeyboardInterrupt through, which run_node makes an exit 0).  On rclpy's
    default context, which _play's loop checks, as sim_node's main() runs it."""
    import rclpy

    from bathy_fix.ros.sim_node import _play

    node = _StoppedPlayer(error)
    rclpy.init(args=[])
    try:
        if error is None:
            with pytest.raises(KeyboardInterrupt):
                _play(node, _CtrlC())
        else:
            assert _play(node, _CtrlC()) == 1
            assert capsys.readouterr().err == f"sim_node: {error}\n"
    finally:
        rclpy.try_shutdown()
    assert node.stopped


def test_live_items_are_due_at_arrival_stamped_at_measurement(ros_context, demo_map):
    """A perturbed simulation: each message is published at its arrival (log) time and
    carries its measurement stamp (a DVL written after the scan of its instant)."""
    from bathy_fix.core import sim as S
    from bathy_fix.ros.sim_node import SimNode

    r = S.straight_run((300480.0, 4597600.0), (300560.0, 4597600.0))
    cfg = S.SimConfig(path=r, duration=3.0, dvl=S.DvlModel(clock="ping"),
                      perturbations=(S.Delay("scan", 0.1), S.Delay("dvl", 0.15)))
    simulation = S.simulate(demo_map, cfg, seed=1)
    node = SimNode(context=ros_context, simulation=simulation,
                   parameter_overrides=[Parameter("start_delay_sec", value=0.0)])
    try:
        items = list(node._live_items())
        arrivals = [a for a in simulation.arrivals() if not isinstance(a.event, S.DepthSample)]
        assert len(items) == len(arrivals)
        for it, a in zip(items, arrivals):
            assert it.ns == round(a.log_t * 1e9)
            st = it.build(0).header.stamp
            assert st.sec * 10**9 + st.nanosec == round(a.event.t * 1e9)
        dvl = [it for it in items if it.topic == "/dvl/altitude"]
        assert dvl and all(it.ns - (it.build(0).header.stamp.sec * 10**9
                                    + it.build(0).header.stamp.nanosec) == 150_000_000
                           for it in dvl)
    finally:
        node.destroy_node()


def test_bag_topics_play_in_the_node_namespace(ros_context, small_bag):
    """A bag's absolute names are published relative: under `-r __ns:=/auv1` they land in
    /auv1 with the rest of the vehicle's stack (/clock stays global)."""
    from bathy_fix.ros.sim_node import SimNode

    path, _ = small_bag
    node = SimNode(context=ros_context, cli_args=["--ros-args", "-r", "__ns:=/auv1"],
                   parameter_overrides=[Parameter("bag_path", value=str(path)),
                                        Parameter("publish_clock", value=True)])
    try:
        names = {p.topic_name for p in node.publishers}
        assert node._pubs["/sonar/scan"].topic_name == "/auv1/sonar/scan"
        assert "/clock" in names
        assert {n for n in names if not n.startswith("/auv1/")} <= {
            "/clock", "/rosout", "/parameter_events"}
    finally:
        node.destroy_node()
