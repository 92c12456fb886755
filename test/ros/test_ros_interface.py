"""The drop-in ROS interface of fix_node and ekf_node (issue 18), launch-free: namespaced
stacks side by side, the lifecycle, the services, run-time parameters, QoS overrides and
latching, /tf and the RViz markers.  Private contexts, bounded spins."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.qos import (DurabilityPolicy, QoSProfile, ReliabilityPolicy)  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

import pingstream as ps  # noqa: E402
from bathy_fix.errors import ConfigError  # noqa: E402
from bathy_fix.interfaces.params import fix_node as fp  # noqa: E402
from bathy_fix.ros.ekf_node import EkfNode  # noqa: E402
from bathy_fix.ros.fix_node import FixNode  # noqa: E402
from bathy_fix.ros.markers import STATUS_COLOURS, ellipse_points  # noqa: E402
from bathy_fix.ros.transforms import TF2_MSGS, TFMessage  # noqa: E402
from fixnode_harness import Harness, now_minus  # noqa: E402
from ros_helpers import spin_until, wait_for_match  # noqa: E402
from test_ekf_node import T0, ins_msg  # noqa: E402

#: the RIHS01 type hash of tf2_msgs/msg/TFMessage in every ROS 2 Jazzy build
TF_MESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


@pytest.fixture(scope="module")
def demo_map():
    return ps.load_map()


def _ns(ns: str) -> list[str]:
    return ["--ros-args", "-r", f"__ns:={ns}"]


def _call(executor, node, srv_type, name: str, request, timeout: float = 30.0):
    """Call a service from ``node`` (one client per service and node, kept: discovery
    happens once) and return the response."""
    clients = node.__dict__.setdefault("_test_clients", {})
    client = clients.get(name)
    if client is None:
        client = clients[name] = node.create_client(srv_type, name)
    assert spin_until(executor, client.service_is_ready, timeout), f"no service {name}"
    future = client.call_async(request)
    assert spin_until(executor, future.done, timeout), f"{name} did not answer"
    return future.result()


def _topics(node, kind: str) -> set[str]:
    """The resolved topic names of the node's publishers or subscriptions (its own
    entities: no wait for graph discovery)."""
    ents = node.publishers if kind == "pub" else node.subscriptions
    return {e.topic_name for e in ents}


# ----------------------------------------------------------------------------- namespaces, /tf
def test_two_namespaced_stacks_side_by_side(ros_context, ros_executor, demo_map):
    """`-r __ns:=/auv1` and `/auv2` with no topic parameter: every topic of each stack lies in
    its namespace (but the global /tf, /diagnostics); INS on /auv1 reaches only auv1's
    filter, whose output, markers and map -> odom on /tf (prefixed frames, post-dated by
    transform_tolerance) appear in /auv1 only."""
    ex = ros_executor
    stacks = {}
    for ns in ("/auv1", "/auv2"):
        prefix = ns.strip("/") + "/"
        ekf = EkfNode(context=ros_context, cli_args=_ns(ns), parameter_overrides=[
            Parameter("frame_prefix", value=prefix), Parameter("diagnostics_period_sec",
                                                               value=0.2)])
        fix = FixNode(context=ros_context, bmap=demo_map, cli_args=_ns(ns),
                      parameter_overrides=[Parameter("frame_prefix", value=prefix)])
        for n in (ekf, fix):
            ex.add_node(n)
        stacks[ns] = (fix, ekf)
    global_ok = {"/diagnostics", "/tf", "/rosout", "/parameter_events"}
    for ns, (fix, ekf) in stacks.items():
        for node in (fix, ekf):
            for kind in ("pub", "sub"):
                names = _topics(node, kind)
                assert names, (node.get_name(), kind)
                stray = {t for t in names if not t.startswith(ns + "/") and t not in global_ok}
                assert not stray, (ns, node.get_name(), kind, stray)
        assert f"{ns}/sonar/scan" in _topics(fix, "sub")
        assert f"{ns}/bathy_fix/fix" in _topics(fix, "pub") & _topics(ekf, "sub")
        assert f"{ns}/odometry/filtered" in _topics(ekf, "pub")
    peer = rclpy.create_node("ns_peer", context=ros_context)
    ex.add_node(peer)
    got = {ns: [] for ns in stacks}
    for ns in stacks:
        peer.create_subscription(Odometry, f"{ns}/odometry/filtered", got[ns].append, 50)
    tfs, markers = [], []
    peer.create_subscription(TFMessage, "/tf", tfs.append, 100)
    peer.create_subscription(MarkerArray, "/auv1/ekf_node/markers", markers.append, 5)
    ins = peer.create_publisher(Odometry, "/auv1/ins/odom", 50)
    assert wait_for_match(ex, ins, 2)  # auv1's fix_node and ekf_node
    for k in range(30):
        m = ins_msg(T0 + 0.1 * k)
        m.header.frame_id, m.child_frame_id = "auv1/map", "auv1/base_link"
        ins.publish(m)
        ex.spin_once(timeout_sec=0.01)
    assert spin_until(ex, lambda: len(got["/auv1"]) >= 20 and tfs and markers, 10.0)
    assert not got["/auv2"]
    assert {(o.header.frame_id, o.child_frame_id) for o in got["/auv1"]} == {
        ("auv1/map", "auv1/base_link")}
    tf = tfs[-1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("auv1/map", "auv1/odom")
    t_tf = tf.header.stamp.sec + 1e-9 * tf.header.stamp.nanosec
    state_times = [o.header.stamp.sec + 1e-9 * o.header.stamp.nanosec for o in got["/auv1"]]
    assert min(abs(t_tf - 0.1 - t) for t in state_times) < 1e-6  # transform_tolerance 0.1
    # INS 3 m east, 2 m south of the truth and no fix yet: map -> odom is the identity
    assert math.isfinite(tf.transform.translation.x) and abs(tf.transform.rotation.w) > 0.99
    track = [m for m in markers[-1].markers if m.ns == "ekf_track"]
    assert track and track[0].type == Marker.LINE_STRIP and len(track[0].points) >= 2
    assert track[0].header.frame_id == "auv1/map"
    assert str(peer.get_publishers_info_by_topic("/tf")[0].topic_type_hash) == TF_MESSAGE_HASH


def test_fix_node_in_a_namespace_matches_and_publishes_there(ros_context, ros_executor,
                                                            demo_map):
    """fix_node under /auv1 with frame_prefix 'auv1/': the sensors on /auv1/... give a fix
    on /auv1/bathy_fix/fix in auv1/map, nothing on the root namespace's /bathy_fix/fix."""
    from sensor_msgs.msg import LaserScan, Range

    ex = ros_executor
    node = FixNode(context=ros_context, bmap=demo_map, cli_args=_ns("/auv1"),
                   parameter_overrides=[Parameter("frame_prefix", value="auv1/"),
                                        Parameter("max_ping_age_sec", value=0.0)])
    peer = rclpy.create_node("ns_fix_peer", context=ros_context)
    for n in (node, peer):
        ex.add_node(n)
    got = {"/auv1/bathy_fix/fix": [], "/bathy_fix/fix": []}
    for topic, box in got.items():
        peer.create_subscription(PoseWithCovarianceStamped, topic, box.append, 10)
    ins = peer.create_publisher(Odometry, "/auv1/ins/odom", 50)
    dvl = peer.create_publisher(Range, "/auv1/dvl/altitude", 50)
    scan = peer.create_publisher(LaserScan, "/auv1/sonar/scan", 50)
    for pub in (ins, dvl, scan):
        assert wait_for_match(ex, pub, 1)
    assert wait_for_match(ex, node.fix_pub, 1)
    s = ps.stream(demo_map, 1, t0=now_minus(30.0), dt=0.1, seed=3)[0]
    for dt in (-0.05, 0.0, 0.05):
        m = ps.odom_msg(s.t + dt, s.ins, s.q, frame="auv1/map")
        m.child_frame_id = "auv1/base_link"
        ins.publish(m)
    dvl.publish(ps.range_msg(s.t, s.altitude, frame="auv1/dvl_link"))
    assert spin_until(ex, lambda: node.received["ins"] == 3 and node.received["dvl"] == 1, 5.0)
    scan.publish(ps.scan_msg(s.t, s.ranges, frame="auv1/sonar_link"))
    assert spin_until(ex, lambda: got["/auv1/bathy_fix/fix"], 20.0), \
        node.pipeline.last_outcome
    assert got["/auv1/bathy_fix/fix"][0].header.frame_id == "auv1/map"
    spin_until(ex, lambda: False, 0.2)
    assert not got["/bathy_fix/fix"]
    assert not any(k.endswith("frame_mismatch") for k in node._events)


def test_tf_to_base_link_without_odom_frame_and_publish_tf_at_run_time(ros_context,
                                                                        ros_executor):
    """odom_frame_id '': /tf carries map -> base_link (the filtered pose); publish_tf false
    (set at run time) stops /tf while /odometry/filtered goes on."""
    ex = ros_executor
    node = EkfNode(context=ros_context, parameter_overrides=[
        Parameter("odom_frame_id", value="")])
    peer = rclpy.create_node("tf_peer", context=ros_context)
    for n in (node, peer):
        ex.add_node(n)
    tfs, odom = [], []
    peer.create_subscription(TFMessage, "/tf", tfs.append, 100)
    peer.create_subscription(Odometry, "/odometry/filtered", odom.append, 100)
    ins = peer.create_publisher(Odometry, "/ins/odom", 50)
    assert wait_for_match(ex, ins, 1) and wait_for_match(ex, node.tf_pub, 1)
    for k in range(10):
        ins.publish(ins_msg(T0 + 0.1 * k))
        ex.spin_once(timeout_sec=0.01)
    assert spin_until(ex, lambda: len(tfs) >= 5 and len(odom) >= 5, 10.0)
    tf, o = tfs[0].transforms[0], odom[-1]
    assert (tf.header.frame_id, tf.child_frame_id) == ("map", "base_link")

    def sec(h):
        return h.stamp.sec + 1e-9 * h.stamp.nanosec

    same = [od for od in odom if abs(sec(od.header) + 0.1 - sec(tf.header)) < 1e-6]
    assert same and abs(tf.transform.translation.x - same[0].pose.pose.position.x) < 1e-9
    assert node.set_parameters([Parameter("publish_tf", value=False)])[0].successful
    t_off = node._last_state.t  # the last state published with a transform
    for k in range(10, 20):
        ins.publish(ins_msg(T0 + 0.1 * k))
        ex.spin_once(timeout_sec=0.01)
    assert spin_until(ex, lambda: sec(odom[-1].header) > t_off + 0.45, 10.0)
    spin_until(ex, lambda: False, 0.3)
    assert max(sec(m.transforms[0].header) for m in tfs) < t_off + 0.1 + 1e-6
    assert o.header.frame_id == "map"


# ----------------------------------------------------------------------------- lifecycle
def _transition(ex, peer, node_name: str, tid: int) -> bool:
    req = ChangeState.Request()
    req.transition.id = tid
    return _call(ex, peer, ChangeState, f"/{node_name}/change_state", req).success


def test_lifecycle_transitions_and_services_in_the_wrong_state(ros_context, ros_executor,
                                                              demo_map):
    ex = ros_executor
    node = FixNode(context=ros_context, bmap=demo_map,
                   parameter_overrides=[Parameter("managed", value=True)])
    peer = rclpy.create_node("lifecycle_peer", context=ros_context)
    for n in (node, peer):
        ex.add_node(n)
    assert node.lifecycle_state == "unconfigured" and node.fix_pub is None
    assert "/sonar/scan" not in _topics(node, "sub")
    r = _call(ex, peer, SetBool, "/fix_node/enable", SetBool.Request(data=False))
    assert not r.success and "unconfigured" in r.message and "~/enable" in r.message
    r = _call(ex, peer, Trigger, "/fix_node/reload_map", Trigger.Request())
    assert not r.success and "unconfigured" in r.message

    assert _transition(ex, peer, "fix_node", Transition.TRANSITION_CONFIGURE)
    assert node.lifecycle_state == "inactive" and node.fix_pub is not None
    assert "/bathy_fix/fix" in _topics(node, "pub")
    assert "/sonar/scan" not in _topics(node, "sub")
    r = _call(ex, peer, Trigger, "/fix_node/reset", Trigger.Request())
    assert not r.success and "inactive" in r.message

    assert _transition(ex, peer, "fix_node", Transition.TRANSITION_ACTIVATE)
    assert node.lifecycle_state == "active"
    assert {"/sonar/scan", "/ins/odom", "/dvl/altitude"} <= _topics(node, "sub")
    assert _call(ex, peer, Trigger, "/fix_node/reset", Trigger.Request()).success

    assert _transition(ex, peer, "fix_node", Transition.TRANSITION_DEACTIVATE)
    assert "/sonar/scan" not in _topics(node, "sub") and node.lifecycle_state == "inactive"
    assert _transition(ex, peer, "fix_node", Transition.TRANSITION_CLEANUP)
    assert node.lifecycle_state == "unconfigured" and node.fix_pub is None
    assert "/bathy_fix/fix" not in _topics(node, "pub")
    # configure again, then shut down from inactive
    assert _transition(ex, peer, "fix_node", Transition.TRANSITION_CONFIGURE)
    assert _transition(ex, peer, "fix_node", Transition.TRANSITION_INACTIVE_SHUTDOWN)
    assert node.lifecycle_state == "finalized" and node._worker is None


def test_managed_configure_fails_on_a_bad_parameter_and_stays_unconfigured(ros_context,
                                                                           tmp_path):
    node = EkfNode(context=ros_context, parameter_overrides=[
        Parameter("managed", value=True), Parameter("frequency", value=-1.0)])
    try:
        node.trigger_configure()
        assert node.lifecycle_state == "unconfigured" and node.runner is None
        assert isinstance(node._configure_error, ConfigError)
        assert "frequency" in str(node._configure_error)
        # read-only: a restart is needed (it says so)
        res = node.set_parameters([Parameter("frequency", value=10.0)])[0]
        assert not res.successful and "read-only" in res.reason
    finally:
        node.destroy_node()
    missing = tmp_path / "gone.tif"
    fix = FixNode(context=ros_context, parameter_overrides=[
        Parameter("managed", value=True), Parameter("map_path", value=str(missing))])
    try:
        fix.trigger_configure()
        assert fix.lifecycle_state == "unconfigured" and "gone.tif" in str(fix._configure_error)
    finally:
        fix.destroy_node()


# ----------------------------------------------------------------------------- services
def test_fix_node_services(ros_context, ros_executor, demo_map, tmp_path):
    """~/enable stops and restarts matching (diagnostics say so), ~/reset empties the
    buffers, ~/reload_map re-reads map_path and keeps the old map when it does not load."""
    map_file = tmp_path / "map.tif"
    shutil.copy(ps.MAP_PATH, map_file)
    h = Harness(ros_context, ros_executor, overrides={"map_path": str(map_file)})
    ex, node = ros_executor, h.node
    samples = ps.stream(demo_map, 4, t0=now_minus(30.0), dt=0.1, seed=5)
    h.send_context(samples[0])
    assert h.send_scan(ps.scan_msg(samples[0].t, samples[0].ranges)).fix is not None

    r = _call(ex, h.peer, SetBool, "/fix_node/enable", SetBool.Request(data=False))
    assert r.success and r.message == "disabled" and node.params.enabled is False
    assert node.get_parameter("enabled").value is False
    n_out = sum(node.pipeline.counters()["outcomes"].values())
    h.send_context(samples[1])
    n = node.received["sonar"] + 1
    h.scan_pub.publish(ps.scan_msg(samples[1].t, samples[1].ranges))
    assert spin_until(ex, lambda: node.received["sonar"] >= n, 5.0)
    assert node.wait_idle(5.0)
    assert sum(node.pipeline.counters()["outcomes"].values()) == n_out
    d = h.latest_diag()
    assert d["enabled"] == "false" and d["event.ping_disabled"] == "1"
    assert "disabled" in d["_message"]
    assert _call(ex, h.peer, SetBool, "/fix_node/enable", SetBool.Request(data=True)).success

    old_pipeline = node.pipeline
    r = _call(ex, h.peer, Trigger, "/fix_node/reset", Trigger.Request())
    assert r.success and node.pipeline is not old_pipeline
    out = h.send_scan(ps.scan_msg(samples[2].t, samples[2].ranges))  # no INS since the reset
    assert not out.ok and out.fix is None

    old_map = node.bmap
    map_file.rename(tmp_path / "moved.tif")
    r = _call(ex, h.peer, Trigger, "/fix_node/reload_map", Trigger.Request())
    assert not r.success and "old one is kept" in r.message and "map.tif" in r.message
    assert node.bmap is old_map
    (tmp_path / "moved.tif").rename(map_file)
    r = _call(ex, h.peer, Trigger, "/fix_node/reload_map", Trigger.Request())
    assert r.success and node.bmap is not old_map and node.bmap.shape == old_map.shape
    h.send_context(samples[3])
    assert h.send_scan(ps.scan_msg(samples[3].t, samples[3].ranges)).fix is not None


def test_ekf_node_services(ros_context, ros_executor):
    ex = ros_executor
    node = EkfNode(context=ros_context)
    peer = rclpy.create_node("ekf_srv_peer", context=ros_context)
    for n in (node, peer):
        ex.add_node(n)
    ins = peer.create_publisher(Odometry, "/ins/odom", 50)
    fix = peer.create_publisher(PoseWithCovarianceStamped, "/bathy_fix/fix", 50)
    assert wait_for_match(ex, ins, 1) and wait_for_match(ex, fix, 1)
    for k in range(5):
        ins.publish(ins_msg(T0 + 0.1 * k))
    assert spin_until(ex, lambda: node.runner.diagnostics()["initialized"], 5.0)
    r = _call(ex, peer, SetBool, "/ekf_node/enable", SetBool.Request(data=False))
    assert r.success and not node.params.enabled
    f = PoseWithCovarianceStamped()
    f.header.frame_id = "map"
    f.header.stamp.sec, f.header.stamp.nanosec = int(T0 + 0.3), 0
    fix.publish(f)
    assert spin_until(ex, lambda: node.node_counts["fix_disabled"] == 1, 5.0)
    st = node.diagnostic_status()
    assert "fusion disabled" in st.message and {kv.key: kv.value for kv in st.values}[
        "enabled"] == "false"
    r = _call(ex, peer, Trigger, "/ekf_node/reset", Trigger.Request())
    assert r.success and not node.runner.diagnostics()["initialized"]
    # a run-time gate: applied to the filter at once; a bad one refused, the old one kept
    assert node.set_parameters([Parameter("fix_gate_sigmas", value=7.0)])[0].successful
    assert node.runner.ekf.config.fix_gate_sigmas == 7.0 == node.params.fix_gate_sigmas
    res = node.set_parameters([Parameter("fix_gate_sigmas", value=-1.0)])[0]
    assert not res.successful and "fix_gate_sigmas" in res.reason
    assert node.runner.ekf.config.fix_gate_sigmas == 7.0


def test_ekf_node_lifecycle(ros_context):
    node = EkfNode(context=ros_context, parameter_overrides=[Parameter("managed", value=True)])
    try:
        assert node.lifecycle_state == "unconfigured" and node.runner is None
        node.trigger_configure()
        assert node.lifecycle_state == "inactive" and node.odom_pub is not None
        assert "/ins/odom" not in _topics(node, "sub")
        node.trigger_activate()
        assert {"/ins/odom", "/bathy_fix/fix", "/set_pose"} <= _topics(node, "sub")
        assert node.diagnostic_status().message.startswith("waiting for INS")
        node.trigger_deactivate()
        assert "/ins/odom" not in _topics(node, "sub")
        assert "inactive (lifecycle)" in node.diagnostic_status().message
        node.trigger_cleanup()
        assert node.lifecycle_state == "unconfigured" and node.odom_pub is None
        assert "/odometry/filtered" not in _topics(node, "pub")
    finally:
        node.destroy_node()


# ----------------------------------------------------------------------------- parameters, QoS
def test_run_time_parameters_take_effect_and_bad_ones_are_refused(ros_context, ros_executor,
                                                                  demo_map):
    h = Harness(ros_context, ros_executor, bmap=demo_map)
    ex, node = ros_executor, h.node
    s = ps.stream(demo_map, 2, t0=now_minus(30.0), dt=0.1, seed=7)
    h.send_context(s[0])
    assert h.send_scan(ps.scan_msg(s[0].t, s[0].ranges)).ok
    # through the parameter service, as `ros2 param set` does
    client = AsyncParameterClient(h.peer, "fix_node")
    assert spin_until(ex, lambda: client.services_are_ready(), 10.0)
    fut = client.set_parameters([Parameter("max_horizontal_sigma", value=0.001)])
    assert spin_until(ex, fut.done, 10.0) and fut.result().results[0].successful
    assert node.pipeline.config.fix.max_horizontal_sigma == 0.001
    h.send_context(s[1])
    out = h.send_scan(ps.scan_msg(s[1].t, s[1].ranges))
    assert out.status == "unobservable", out  # the same ping shape, now over the threshold
    # refused with the start-up message, the old value kept
    with pytest.raises(ConfigError) as startup:
        fp.validate({"ambiguity_loglik": -1.0})
    fut = client.set_parameters([Parameter("ambiguity_loglik", value=-1.0)])
    assert spin_until(ex, fut.done, 10.0)
    res = fut.result().results[0]
    assert not res.successful and res.reason.startswith(str(startup.value))
    assert node.get_parameter("ambiguity_loglik").value == fp.FixNodeParams().ambiguity_loglik
    # a combination the cross check refuses
    res = node.set_parameters([Parameter("min_prior_sigma", value=80.0)])[0]
    assert not res.successful and "must be <= max_prior_sigma" in res.reason
    # the rest stay read-only and say so
    res = node.set_parameters([Parameter("map_path", value="other.tif")])[0]
    assert not res.successful and "read-only" in res.reason
    assert node.describe_parameter("map_path").read_only
    assert not node.describe_parameter("ambiguity_loglik").read_only


def test_qos_overrides_are_honoured_and_fix_and_health_latched(ros_context, ros_executor,
                                                               demo_map):
    ex = ros_executor
    node = FixNode(context=ros_context, bmap=demo_map, parameter_overrides=[
        Parameter("qos_overrides./sonar/scan.subscription.depth", value=33),
        Parameter("qos_overrides./bathy_fix/fix.publisher.depth", value=3)])
    ekf = EkfNode(context=ros_context, parameter_overrides=[
        Parameter("qos_overrides./ins/odom.subscription.reliability", value="reliable"),
        Parameter("diagnostics_period_sec", value=0.2)])
    for n in (node, ekf):
        ex.add_node(n)
    assert node._sonar_sub.qos_profile.depth == 33
    assert node.fix_pub.qos_profile.depth == 3
    assert node.fix_pub.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert ekf._subs[0].qos_profile.reliability == ReliabilityPolicy.RELIABLE
    assert ekf.health_pub.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    # the health is latched: a subscriber that joins late still gets the last one
    assert spin_until(ex, lambda: False, 0.5) is False
    late = rclpy.create_node("late_peer", context=ros_context)
    ex.add_node(late)
    got: list[DiagnosticStatus] = []
    late.create_subscription(DiagnosticStatus, "/ekf_node/health", got.append, LATCHED)
    assert spin_until(ex, lambda: got, 5.0)
    assert got[0].name.startswith("ekf_node")


def test_last_fix_latched_for_a_late_subscriber(ros_context, ros_executor, demo_map):
    h = Harness(ros_context, ros_executor, bmap=demo_map)
    s = ps.stream(demo_map, 1, t0=now_minus(30.0), dt=0.1, seed=3)[0]
    h.send_context(s)
    assert h.send_scan(ps.scan_msg(s.t, s.ranges)).ok
    late = rclpy.create_node("late_fix_peer", context=ros_context)
    ros_executor.add_node(late)
    got: list = []
    late.create_subscription(PoseWithCovarianceStamped, "/bathy_fix/fix", got.append, LATCHED)
    assert spin_until(ros_executor, lambda: got, 5.0)
    assert got[0].header.stamp == h.fixes[-1].header.stamp


# ----------------------------------------------------------------------------- markers
def test_fix_markers_show_the_estimate_and_its_two_sigma_crlb_ellipse(ros_context,
                                                                      ros_executor, demo_map):
    h = Harness(ros_context, ros_executor, bmap=demo_map)
    arrays: list[MarkerArray] = []
    h.peer.create_subscription(MarkerArray, "/fix_node/markers", arrays.append, 5)
    assert wait_for_match(ros_executor, h.node.markers_pub, 1)
    samples = ps.stream(demo_map, 3, t0=now_minus(30.0), dt=0.1, seed=3)
    outs = []
    for s in samples:
        h.send_context(s)
        outs.append(h.send_scan(ps.scan_msg(s.t, s.ranges)))
    with_fix = [o for o in outs if o.fix is not None]
    assert spin_until(ros_executor, lambda: len(arrays) == len(with_fix), 5.0)
    # each ping sends its own two markers, in the next of markers_history slots
    assert [[(m.ns, m.id) for m in a.markers] for a in arrays] == [
        [("fixes", k), ("crlb_2sigma", k)] for k in range(len(with_fix))]
    markers = arrays[-1].markers
    spheres = [m for m in markers if m.ns == "fixes"]
    rings = [m for m in markers if m.ns == "crlb_2sigma"]
    last, ring = with_fix[-1], rings[-1]
    assert np.allclose([spheres[-1].pose.position.x, spheres[-1].pose.position.y],
                       last.fix.position[:2])
    want = STATUS_COLOURS[last.status]
    assert np.allclose([ring.color.r, ring.color.g, ring.color.b], want)
    pts = np.array([[p.x, p.y] for p in ring.points])
    radius = np.hypot(*(pts - last.fix.position[:2]).T)
    w = np.linalg.eigvalsh(last.fix.covariance[:2, :2])
    assert np.isclose(radius.max(), 2 * math.sqrt(w[1]), rtol=1e-3)
    assert np.isclose(radius.min(), 2 * math.sqrt(w[0]), rtol=2e-2)


def test_fix_markers_cycle_through_their_slots():
    from bathy_fix.ros.markers import FixMarkers

    fm = FixMarkers("auv1/map", history=2)
    ids = [[(m.ns, m.id, m.action) for m in fm.add(k, [k, 0.0, -20.0], np.eye(3), "ok").markers]
           for k in range(3)]
    assert ids == [[("fixes", k % 2, Marker.ADD), ("crlb_2sigma", k % 2, Marker.ADD)]
                   for k in range(3)]
    assert fm.add(9, [0.0, np.nan, 0.0], np.eye(3), "ok") is None
    flat = fm.add(4, [0.0, 0.0, 0.0], -np.eye(3), "unobservable").markers  # no ellipse
    assert flat[1].action == Marker.DELETE and len(fm) == 2
    whole = fm.message().markers
    assert whole[0].action == Marker.DELETEALL and len(whole) == 5
    assert {m.header.frame_id for m in whole} == {"auv1/map"}
    assert [m.action for m in fm.clear().markers] == [Marker.DELETEALL] and len(fm) == 0


def test_ellipse_points():
    pts = ellipse_points([10.0, 20.0, -5.0], np.diag([4.0, 1.0]))
    assert pts.shape == (49, 3) and np.allclose(pts[0], pts[-1]) and np.all(pts[:, 2] == -5.0)
    assert np.isclose(np.abs(pts[:, 0] - 10.0).max(), 4.0)   # 2 sigma, sigma 2
    assert np.isclose(np.abs(pts[:, 1] - 20.0).max(), 2.0)
    assert ellipse_points([0, 0, 0], [[np.nan, 0], [0, 1]]) is None
    assert ellipse_points([0, 0, 0], [[-1.0, 0], [0, 1]]) is None


def test_tf2_msgs_generated_package_is_the_jazzy_one():
    """make venv generates tf2_msgs (tools/gen_tf2_msgs.py): importable, its type support
    loads, and its type hash is the one every Jazzy build has (so RViz and tf2 accept it)."""
    import json
    import sys
    from pathlib import Path

    assert TF2_MSGS
    desc = Path(sys.prefix) / "share" / "tf2_msgs" / "msg" / "TFMessage.json"
    hashes = json.loads(desc.read_text())["type_hashes"]
    assert hashes[0] == {"type_name": "tf2_msgs/msg/TFMessage", "hash_string": TF_MESSAGE_HASH}
    from rclpy.type_support import check_for_type_support

    check_for_type_support(TFMessage)
    m = TFMessage(transforms=[])
    assert m.transforms == []
