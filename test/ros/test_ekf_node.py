"""Launch-free tests of ekf_node: private Context, SingleThreadedExecutor, bounded spins.

Data time (message stamps) drives the filter and its output grid, so the tests publish INS
odometry with synthetic stamps as fast as discovery allows; nothing waits on the wall clock
except bounded spins.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from bathy_fix.errors import ConfigError  # noqa: E402
from bathy_fix.interfaces.messages import sec_to_stamp  # noqa: E402
from bathy_fix.ros.ekf_node import EkfNode, main  # noqa: E402
from ros_helpers import spin_until, wait_for_match  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
T0 = 1_700_000_000.05
P0 = np.array([330_000.0, 4_600_000.0, -40.0])
SPEED = 1.5
YAW = 0.4            # true ENU yaw
BIAS = 0.01          # INS heading bias (rad)


def _stamp(msg, t: float) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec_to_stamp(t)


def truth(t: float) -> np.ndarray:
    return P0 + SPEED * (t - T0) * np.array([math.cos(YAW), math.sin(YAW), 0.0])


def ins_msg(t: float, frame: str = "map", position=None, cov_xy: float = 4.0,
            velocity: float = SPEED) -> Odometry:
    """INS odometry: biased heading; position = truth + 3 m (dead-reckoning offset)."""
    m = Odometry()
    _stamp(m, t)
    m.header.frame_id = frame
    m.child_frame_id = "base_link"
    p = truth(t) + [3.0, -2.0, 0.0] if position is None else position
    m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z = map(float, p)
    h = 0.5 * (YAW + BIAS)
    m.pose.pose.orientation.z, m.pose.pose.orientation.w = math.sin(h), math.cos(h)
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.diag([cov_xy, cov_xy, 0.04])
    cov[3:, 3:] = np.diag([1e-6, 1e-6, 1e-4])
    m.pose.covariance = [float(v) for v in cov.reshape(-1)]
    m.twist.twist.linear.x = float(velocity)
    m.twist.twist.angular.z = 0.0
    m.twist.covariance = [float(v) for v in np.diag([1e-4] * 3 + [1e-6] * 3).reshape(-1)]
    return m


def pose_msg(t: float, p, cov3, frame: str = "map", q=(0.0, 0.0, 0.0, 1.0),
             yaw_var: float = 0.0) -> PoseWithCovarianceStamped:
    m = PoseWithCovarianceStamped()
    _stamp(m, t)
    m.header.frame_id = frame
    m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z = map(float, p)
    (m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z,
     m.pose.pose.orientation.w) = map(float, q)
    cov = np.zeros((6, 6))
    cov[:3, :3] = cov3
    cov[5, 5] = yaw_var
    m.pose.covariance = [float(v) for v in cov.reshape(-1)]
    return m


class Rig:
    """The node under test plus a peer node with publishers and recorders."""

    def __init__(self, ctx, executor, **params):
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        self.node = EkfNode(context=ctx, parameter_overrides=overrides)
        self.peer = rclpy.create_node("ekf_node_test_peer", context=ctx)
        self.executor = executor
        executor.add_node(self.node)
        executor.add_node(self.peer)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.ins_pub = self.peer.create_publisher(Odometry, "/ins/odom", qos)
        self.fix_pub = self.peer.create_publisher(PoseWithCovarianceStamped, "/bathy_fix/fix",
                                                  qos)
        self.set_pose_pub = self.peer.create_publisher(PoseWithCovarianceStamped, "set_pose",
                                                       qos)
        self.odom: list[Odometry] = []
        self.m2o: list[PoseWithCovarianceStamped] = []
        self.diag: list[DiagnosticArray] = []
        self.peer.create_subscription(Odometry, "/odometry/filtered", self.odom.append, qos)
        self.peer.create_subscription(PoseWithCovarianceStamped, "/bathy_fix/map_to_odom",
                                      self.m2o.append, qos)
        self.peer.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, 10)
        for pub in (self.ins_pub, self.fix_pub, self.set_pose_pub):
            assert wait_for_match(executor, pub, 1, timeout_sec=10.0)
        out_pub = self.node.odom_pub
        assert wait_for_match(executor, out_pub, 1, timeout_sec=10.0)

    def send(self, pub, msg, settle: float = 0.0) -> None:
        """Publish and spin until the node has taken it (bounded)."""
        n_before = self._taken()
        pub.publish(msg)
        spin_until(self.executor, lambda: self._taken() > n_before, timeout_sec=2.0)

    def _taken(self) -> int:
        c = self.node.runner.counts
        return (c.get("ins_samples", 0) + c.get("ins_before_init", 0) + c.get("set_pose", 0)
                + c.get("ins_invalid", 0) + c.get("ins_invalid_stamp", 0)
                + c.get("set_pose_invalid", 0) + sum(v for k, v in c.items()
                                                     if k.startswith("fix_"))
                + sum(self.node.node_counts.values()))

    def ins_run(self, t0: float, n: int, dt: float = 0.1, **kw) -> float:
        t = t0
        for k in range(n):
            t = t0 + k * dt
            self.send(self.ins_pub, ins_msg(t, **kw))
        return t

    def ours(self) -> list:
        """Our DiagnosticStatus messages (other nodes may publish /diagnostics too)."""
        return [st for a in self.diag for st in a.status
                if st.name.startswith("ekf_node:")]

    def diag_values(self) -> dict[str, str]:
        return {kv.key: kv.value for kv in self.ours()[-1].values}


@pytest.fixture
def rig(ros_context, ros_executor):
    return Rig(ros_context, ros_executor)


def _check_odom(m: Odometry) -> None:
    assert m.header.frame_id == "map" and m.child_frame_id == "base_link"
    for cov in (m.pose.covariance, m.twist.covariance):
        C = np.asarray(cov, dtype=float).reshape(6, 6)
        assert np.all(np.isfinite(C)) and np.allclose(C, C.T)
        assert np.linalg.eigvalsh(C).min() >= -1e-9 * np.abs(C).max()
    vals = [m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z,
            m.pose.pose.orientation.z, m.pose.pose.orientation.w, m.twist.twist.linear.x]
    assert all(math.isfinite(v) for v in vals)


def test_filtered_odometry_frames_stamps_covariance(rig):
    t_end = rig.ins_run(T0, 40, dt=0.1)
    assert spin_until(rig.executor, lambda: len(rig.odom) >= 39, timeout_sec=5.0)
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in rig.odom])
    assert np.all(np.diff(stamps) > 0)
    np.testing.assert_allclose(np.diff(stamps), 0.1, atol=1e-6)          # 10 Hz grid
    np.testing.assert_allclose(stamps * 10, np.round(stamps * 10), atol=1e-5)
    assert stamps[0] >= T0 and stamps[-1] <= t_end + 1e-6
    for m in rig.odom:
        _check_odom(m)
    last = rig.odom[-1]
    C = np.asarray(last.pose.covariance).reshape(6, 6)
    # initialised from the INS covariance floored at 5 m; yaw = INS 1e-4 + bias variance
    assert C[0, 0] >= 25.0 and C[5, 5] == pytest.approx(1e-4 + 0.02 ** 2, rel=0.05)
    assert last.twist.twist.linear.x == pytest.approx(SPEED, rel=1e-6)
    # map -> odom: identity rotation before any fix (bias 0); same stamps, frame map; the
    # translation is the filter's dead reckoning minus the INS's (they differ: the test INS
    # position follows the true heading, its velocity the biased one)
    assert spin_until(rig.executor, lambda: len(rig.m2o) >= 39, timeout_sec=5.0)
    m2o = rig.m2o[-1]
    assert m2o.header.frame_id == "map" and m2o.header.stamp == last.header.stamp
    assert m2o.pose.pose.orientation.w == pytest.approx(1.0)
    tl = last.header.stamp.sec + last.header.stamp.nanosec * 1e-9
    ins = ins_msg(tl)
    assert m2o.pose.pose.position.x == pytest.approx(
        last.pose.pose.position.x - ins.pose.pose.position.x, abs=1e-3)
    # diagnostics
    assert spin_until(rig.executor, lambda: rig.ours(), timeout_sec=3.0)
    v = rig.diag_values()
    assert v["initialized"] == "true" and v["fixes_accepted"] == "0"


def test_fixes_accepted_false_fixes_and_non_psd_rejected(rig):
    t = T0
    false_sent = 0
    for k in range(60):
        t = T0 + 0.1 * k
        rig.send(rig.ins_pub, ins_msg(t))
        if k % 5 == 4:
            tf = t - 0.3                                   # fixes arrive late
            if k % 25 == 24:
                z = truth(tf) + [60.0, 45.0, 0.0]          # false fix, small claimed cov
                false_sent += 1
            else:
                z = truth(tf) + np.random.default_rng(k).normal(0, 0.5, 3) * [1, 1, 0.2]
            rig.send(rig.fix_pub, pose_msg(tf, z, np.diag([0.5, 0.5, 0.04])))
    bad = np.array([[1.0, 3.0, 0.0], [3.0, 1.0, 0.0], [0.0, 0.0, 0.1]])     # not PSD
    rig.send(rig.fix_pub, pose_msg(t - 0.1, truth(t), bad))
    nan_cov = np.full((3, 3), np.nan)
    rig.send(rig.fix_pub, pose_msg(t - 0.1, truth(t), nan_cov))
    rig.send(rig.fix_pub, pose_msg(t - 0.1, truth(t), np.eye(3), frame="odom"))
    for k in range(60, 70):
        rig.send(rig.ins_pub, ins_msg(T0 + 0.1 * k))
    d = rig.node.runner.diagnostics()
    n_good = 12 - false_sent
    assert false_sent == 2
    assert d["fixes_accepted"] == n_good
    assert d["fix_rejected_by_reason"] == {"gate": 2, "non_psd": 1, "nonfinite": 1}
    assert rig.node.node_counts["fix_rejected_frame"] == 1
    assert d["time_since_last_accepted_fix"] < 2.0
    assert math.isfinite(d["last_fix_nis"])
    # the filter moved from the INS position (3 m off) to the fixes
    assert spin_until(rig.executor, lambda: len(rig.odom) >= 68, timeout_sec=5.0)
    last = rig.odom[-1]
    tl = last.header.stamp.sec + last.header.stamp.nanosec * 1e-9
    p = np.array([last.pose.pose.position.x, last.pose.pose.position.y])
    assert np.linalg.norm(p - truth(tl)[:2]) < 1.5
    for m in rig.odom:
        _check_odom(m)
    # map -> odom maps the INS pose onto the filtered pose
    assert spin_until(rig.executor, lambda: any(m.header.stamp == last.header.stamp
                                                for m in rig.m2o), timeout_sec=3.0)
    m2o = next(m for m in reversed(rig.m2o) if m.header.stamp == last.header.stamp)
    q = m2o.pose.pose.orientation
    yaw = 2 * math.atan2(q.z, q.w)
    R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    ins = ins_msg(tl)
    p_ins = np.array([ins.pose.pose.position.x, ins.pose.pose.position.y])
    t_m2o = np.array([m2o.pose.pose.position.x, m2o.pose.pose.position.y])
    np.testing.assert_allclose(R @ p_ins + t_m2o, p, atol=0.05)
    # diagnostics on the topic report the same
    n_diag = len(rig.ours())
    assert spin_until(rig.executor, lambda: len(rig.ours()) > n_diag, timeout_sec=3.0)
    v = rig.diag_values()
    assert v["fixes_rejected_gate"] == "2" and v["fixes_rejected_non_psd"] == "1"
    assert v["node_fix_rejected_frame"] == "1"
    assert float(v["last_fix_nis"]) >= 0 and "heading_bias_deg" in v
    assert rig.ours()[-1].level == DiagnosticStatus.OK
    assert v["consecutive_fix_rejections"] == "2"


def test_set_pose_reinitialises(rig):
    rig.ins_run(T0, 20)
    t = T0 + 1.9
    target = P0 + [200.0, -100.0, 0.0]
    h = 0.5 * YAW                                          # true yaw: bias = BIAS
    rig.send(rig.set_pose_pub, pose_msg(0.0, target, np.diag([0.01, 0.01, 0.01]),
                                        q=(0.0, 0.0, math.sin(h), math.cos(h)), yaw_var=1e-6))
    assert rig.node.runner.counts["set_pose"] == 1
    assert rig.node.runner.ekf.heading_bias == pytest.approx(BIAS, abs=1e-9)
    rig.send(rig.ins_pub, ins_msg(t + 0.1))

    def sec(m):
        return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9

    assert spin_until(rig.executor, lambda: rig.odom and sec(rig.odom[-1]) > t,
                      timeout_sec=3.0)
    last = rig.odom[-1]
    p = np.array([last.pose.pose.position.x, last.pose.pose.position.y])
    tl = last.header.stamp.sec + last.header.stamp.nanosec * 1e-9
    step = (tl - t) * SPEED * np.array([math.cos(YAW), math.sin(YAW)])   # set_pose at t
    np.testing.assert_allclose(p, target[:2] + step, atol=1e-3)
    assert last.pose.covariance[0] < 0.05
    # bad requests are rejected, the node keeps the state
    rig.send(rig.set_pose_pub, pose_msg(0.0, target, -np.eye(3)))
    rig.send(rig.set_pose_pub, pose_msg(0.0, target, np.eye(3), frame="odom"))
    assert rig.node.runner.counts["set_pose_invalid"] == 1
    assert rig.node.node_counts["set_pose_rejected_frame"] == 1
    assert rig.node.runner.counts["set_pose"] == 1


def test_bad_ins_input_counted_nothing_nonfinite(rig):
    rig.ins_run(T0, 10)
    n = len(rig.odom)
    rig.send(rig.ins_pub, ins_msg(T0 + 1.0, frame="odom"))               # wrong frame
    rig.send(rig.ins_pub, ins_msg(T0 + 0.5))                             # out of order
    rig.send(rig.ins_pub, ins_msg(T0 + 1.1, velocity=float("nan")))      # non-finite
    z = ins_msg(T0 + 1.2)
    z.header.stamp.sec, z.header.stamp.nanosec = 0, 0                    # zero stamp
    rig.send(rig.ins_pub, z)
    rig.send(rig.ins_pub, ins_msg(T0 - 500.0))                           # clock jump back
    rig.ins_run(T0 - 499.9, 10)
    assert spin_until(rig.executor, lambda: sum(m.header.stamp.sec < T0 - 1
                                                for m in rig.odom) >= 10, timeout_sec=5.0)
    c, nc = rig.node.runner.counts, rig.node.node_counts
    assert nc["ins_rejected_frame"] == 1 and nc["ins_rejected_stamp"] == 1
    assert c["ins_out_of_order"] == 1 and c["ins_invalid"] == 1 and c["time_jumps"] == 1
    for m in rig.odom:
        _check_odom(m)
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
                       for m in rig.odom[n:]])
    before, after = stamps[stamps > T0], stamps[stamps < T0]
    assert np.all(np.diff(before) > 0) and before[-1] <= T0 + 1.1 + 1e-6   # held input
    assert len(after) >= 10 and np.all(np.diff(after) > 0)                 # grid restarted
    assert stamps[-1] < T0


def test_long_gap_without_fixes_keeps_publishing_growing_covariance(rig):
    rig.ins_run(T0, 5)
    for k in range(5):
        tf = T0 + 0.1 * k
        rig.send(rig.fix_pub, pose_msg(tf, truth(tf), np.diag([0.3, 0.3, 0.04])))
    rig.ins_run(T0 + 0.5, 5)
    c1 = rig.odom[-1].pose.covariance[0]
    rig.ins_run(T0 + 600.0, 10)                                          # 10 min INS gap
    assert spin_until(rig.executor, lambda: rig.node.runner.counts.get("ins_gaps", 0) == 1,
                      timeout_sec=3.0)
    last = rig.odom[-1]
    _check_odom(last)
    assert last.pose.covariance[0] > c1
    assert rig.node.runner.counts["outputs_skipped"] > 5000
    # a fix after the gap is still accepted (the covariance grew with the gap)
    tf = T0 + 600.5
    rig.send(rig.fix_pub, pose_msg(tf, truth(tf), np.diag([0.3, 0.3, 0.04])))
    assert rig.node.runner.diagnostics()["fixes_accepted"] == 6


def test_invalid_parameters_raise_config_error_naming_the_key(ros_context):
    for name, value in (("frequency", -1.0), ("gate_mode", "median"),
                        ("initial_position_sigma", [1.0, 2.0]), ("odom_topic", "/ins/odom")):
        with pytest.raises(ConfigError, match=name):
            EkfNode(context=ros_context, parameter_overrides=[Parameter(name, value=value)])
    node = EkfNode(context=ros_context, parameter_overrides=[
        Parameter("frequency", value=20), Parameter("fix_gate_sigmas", value=float("inf"))])
    try:
        assert node.params.frequency == 20.0 and node.runner.config.rate == 20.0
        assert math.isinf(node.runner.config.ekf.fix_gate_sigmas)
        desc = node.describe_parameter("frequency")
        assert "Hz" in desc.description
    finally:
        node.destroy_node()


def test_unknown_parameters_stop_startup_as_for_fix_node(ros_context):
    """A misspelt parameter stops ekf_node naming the closest name, as fix_node does; a key of
    another bathy_fix node (from a shared /** section) is not this node's business."""
    with pytest.raises(ConfigError, match="unknown ekf_node parameter 'frequncy'.*did you "
                                          "mean 'frequency'"):
        EkfNode(context=ros_context, parameter_overrides=[Parameter("frequncy", value=5.0)])
    with pytest.raises(ConfigError, match="no_such_parameter"):
        EkfNode(context=ros_context, parameter_overrides=[Parameter("no_such_parameter",
                                                                    value=1)])
    node = EkfNode(context=ros_context, parameter_overrides=[
        Parameter("range_cv", value=0.03), Parameter("use_sim_time", value=False)])
    try:
        from bathy_fix.interfaces.params.ekf_node import EkfNodeParams

        assert node.params == EkfNodeParams()
        assert node.describe_parameter("frequency").read_only
    finally:
        node.destroy_node()


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


@pytest.mark.slow
def test_main_spins_and_exits_cleanly_on_sigint():
    proc = subprocess.Popen([sys.executable, "-c", "import sys; from bathy_fix.ros.ekf_node "
                             "import main; sys.exit(main())"], cwd=REPO, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = ""
        for line in proc.stdout:
            if "ekf_node:" in line:
                break
        assert "ekf_node:" in line
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out


@pytest.mark.slow
def test_main_invalid_parameter_exits_2():
    proc = subprocess.run([sys.executable, "-c", "import sys; from bathy_fix.ros.ekf_node "
                           "import main; sys.exit(main())", "--ros-args", "-p",
                           "frequency:=-3.0"], cwd=REPO, env=_env(), capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2
    assert "frequency" in proc.stderr


def test_main_is_the_console_entry_point():
    assert callable(main)


def test_health_on_diagnostics_lost_widens_the_prior_then_reinitialises(ros_context,
                                                                       ros_executor):
    """INS 50 m off claiming 1 m (floored at 5 m): the fixes are rejected, the filter is
    'lost' (ERROR on /diagnostics with its reason; the published horizontal sigma widened to
    20 m), then 8 agreeing fixes re-initialise it ('ok', counted)."""
    rig = Rig(ros_context, ros_executor, lost_after_rejections=3, reinit_min_fixes=8)
    off = np.array([50.0, 0.0, 0.0])

    def ins_at(t):
        return ins_msg(t, position=truth(t) + off, cov_xy=1.0)

    def status():
        n = len(rig.ours())
        rig.node.publish_diagnostics()
        assert spin_until(rig.executor, lambda: len(rig.ours()) > n, timeout_sec=3.0)
        return rig.ours()[-1], rig.diag_values()

    t = T0
    for k in range(10):
        t = T0 + 0.1 * k
        rig.send(rig.ins_pub, ins_at(t))
    st, v = status()
    assert st.level == DiagnosticStatus.OK and v["health"] == "ok"
    rng = np.random.default_rng(3)
    k = 10
    levels = []
    for n_fix in range(12):
        for _ in range(5):
            t = T0 + 0.1 * k
            rig.send(rig.ins_pub, ins_at(t))
            k += 1
        tf = t - 0.2
        z = truth(tf) + rng.normal(0, 0.3, 3) * [1, 1, 0.2]
        rig.send(rig.fix_pub, pose_msg(tf, z, np.diag([0.1, 0.1, 0.01])))
        assert spin_until(rig.executor, lambda: sum(
            n for key, n in rig.node.runner.counts.items() if key.startswith("fix_"))
            == n_fix + 1, timeout_sec=3.0)
        st, v = status()
        levels.append((v["health"], st.level))
        if n_fix == 3:
            assert v["health"] == "lost" and st.level == DiagnosticStatus.ERROR
            assert "filter lost" in st.message and "in a row outside the gate" in st.message
            assert v["health_reason"].startswith("4 fixes in a row")
            # the next published pose carries the widened covariance: the prior fix_node gets
            rig.send(rig.ins_pub, ins_at(T0 + 0.1 * k))
            k += 1
            assert spin_until(rig.executor, lambda: rig.odom and
                              rig.odom[-1].pose.covariance[0] >= 400.0 - 1e-6,
                              timeout_sec=3.0)
            assert rig.node.runner.ekf.P[0, 0] < 30.0
    assert levels[0] == ("ok", DiagnosticStatus.OK)          # one rejection: too few to judge
    assert levels[2] == ("lost", DiagnosticStatus.ERROR)     # three in a row
    assert levels[7] == ("ok", DiagnosticStatus.OK)          # the 8th re-initialised
    st, v = status()
    assert v["reinitializations"] == "1" and "re-initialised" in v["last_reinitialization"]
    assert int(v["outputs_lost"]) > 0 and v["clock_steps"] == "0"
    rig.send(rig.ins_pub, ins_at(T0 + 0.1 * k))
    last = rig.odom[-1]
    tl = last.header.stamp.sec + last.header.stamp.nanosec * 1e-9
    p = np.array([last.pose.pose.position.x, last.pose.pose.position.y])
    assert np.linalg.norm(p - truth(tl)[:2]) < 1.5 and last.pose.covariance[0] < 1.0
    for m in rig.odom:
        _check_odom(m)
