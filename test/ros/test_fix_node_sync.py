"""FixNode time alignment: a ping is held until the samples after its stamp arrive (or
sync_timeout passes), the prior from prior_topic, and the bad sensor timing of issue 15.

Launch-free: private Context (ros_context fixture), SingleThreadedExecutor, bounded spins.
Tests that hold a ping stamp it a little ahead of the node clock (wall time here), since a
ping whose samples could no longer be used is not held.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

import pingstream as ps
from fixnode_harness import Harness, now_minus
from ros_helpers import spin_until, wait_for_match

#: the simulated vehicle's velocity in the INS messages of these tests (m/s, map frame)
VEL = np.array([1.2, -0.5, 0.1])


@pytest.fixture(scope="module")
def demo_map():
    return ps.load_map()


def _ahead(demo_map, lead: float = 0.3, n: int = 1, dt: float = 0.1, seed: int = 2):
    """n pings whose first stamp is ``lead`` s ahead of the wall clock (within max_future)."""
    return ps.stream(demo_map, n, t0=time.time() + lead, dt=dt, seed=seed)


def _send_ins(h: Harness, s: ps.Sample, offsets) -> None:
    """INS samples at s.t + dt, moving at VEL through s.ins at the ping."""
    for dt in offsets:
        h.send_ins(ps.odom_msg(s.t + dt, s.ins + VEL * dt, s.q))


def _count_calls(node) -> list[int]:
    """Count the worker's readiness checks (to show that it waits, not polls)."""
    calls = [0]
    original = node.pipeline.ping_waits_for

    def counted(t, now=None, since=None):
        calls[0] += 1
        return original(t, now, since)

    node.pipeline.ping_waits_for = counted
    return calls


def test_ping_held_until_the_dvl_written_after_its_scan(ros_context, ros_executor, demo_map):
    """The two-driver case: the DVL altitude stamped at the ping's time arrives after the
    scan.  The worker holds the ping without polling, the DVL sample wakes it, and the ping
    is matched with exactly that altitude."""
    h = Harness(ros_context, ros_executor, {"sync_timeout": 5.0, "dvl_max_age": 2.0},
                bmap=demo_map)
    node = h.node
    calls = _count_calls(node)
    s = _ahead(demo_map)[0]
    _send_ins(h, s, (-0.1, 0.0, 0.05))
    h.send_dvl(ps.range_msg(s.t - 3.0, s.altitude + 5.0))  # the previous one, out of reach
    n_out = h._n_outcomes()
    h.scan_pub.publish(ps.scan_msg(s.t, s.ranges))
    h._wait("sonar", 1)
    assert spin_until(ros_executor, lambda: node._holding, 5.0)
    spin_until(ros_executor, lambda: False, 0.4)  # nothing arrives: it keeps holding ...
    assert node._holding and h._n_outcomes() == n_out and node.pending() == 1
    assert calls[0] <= 3, calls  # ... asleep, not polling (the diagnostics timer ran twice)
    h.send_dvl(ps.range_msg(s.t, s.altitude))
    assert spin_until(ros_executor, lambda: h._n_outcomes() > n_out, 20.0)
    assert node.wait_idle(20.0)
    out = node.pipeline.last_outcome
    assert out.dvl_stamps == pytest.approx((s.t,), abs=1e-6)
    assert out.dvl_rule == "own_stamp" and out.altitude == pytest.approx(s.altitude, abs=1e-4)
    np.testing.assert_allclose(out.dvl_offset, 0.0, atol=1e-6)
    assert out.fix is not None
    held = list(node._holds)
    assert len(held) == 1 and 0.4 <= held[0] < 4.0, held  # woken well before the timeout
    d = h.latest_diag()
    assert 400.0 <= float(d["hold_p50_ms"]) < 4000.0, d["hold_p50_ms"]
    assert not any(k.startswith("event.sync_timeout") for k in d), d
    h.assert_all_finite()


def test_ping_hold_times_out_and_uses_what_it_has(ros_context, ros_executor, demo_map):
    """No DVL sample after the ping: after sync_timeout the ping is matched with the one
    before it, cast from where the DVL was at its stamp (the INS motion since), and the
    timeout is counted per stream."""
    timeout = 0.4  # the fixed rule ("stamp"): the "expected" one would not hold this ping
    h = Harness(ros_context, ros_executor, {"sync_timeout": timeout, "sync_rule": "stamp"},
                bmap=demo_map)
    node = h.node
    s = _ahead(demo_map, lead=0.2)[0]
    _send_ins(h, s, (-0.4, -0.3, -0.2, -0.1, 0.0, 0.05))
    h.send_dvl(ps.range_msg(s.t - 0.3, s.altitude))
    out = h.send_scan(ps.scan_msg(s.t, s.ranges))
    assert out.dvl_rule == "own_stamp"
    assert out.dvl_stamps == pytest.approx((s.t - 0.3,), abs=1e-6)
    np.testing.assert_allclose(out.dvl_offset, -0.3 * VEL, atol=1e-6)
    assert out.fix is not None
    held = list(node._holds)
    assert len(held) == 1 and timeout - 0.05 <= held[0] < timeout + 2.0, held
    assert node._events["sync_timeout_dvl"] == 1 and node._events["sync_timeout_ins"] == 0
    d = h.latest_diag()
    assert d["event.sync_timeout_dvl"] == "1"
    for stage in ("receive_delay", "queue_wait", "hold", "processing", "latency"):
        assert f"{stage}_p50_ms" in d, stage
    # the hold is its own stage: the latency (stamp -> fix) includes it, processing does not
    assert float(d["processing_p50_ms"]) < float(d["latency_p50_ms"])


def test_ping_not_held_for_a_dvl_sample_not_taken_yet(ros_context, ros_executor, demo_map):
    """sync_rule "expected": a 5 Hz DVL whose next sample is due 0.1 s after the ping's
    stamp (taken after the ping, not its own): the ping is not held for it (sync_timeout
    5 s would show), and the newest sample is cast from its own stamp."""
    h = Harness(ros_context, ros_executor, {"sync_timeout": 5.0}, bmap=demo_map)
    node = h.node
    s = _ahead(demo_map)[0]
    _send_ins(h, s, (-0.6, -0.4, -0.2, -0.1, 0.0, 0.05))
    for dt in (-0.5, -0.3, -0.1):
        h.send_dvl(ps.range_msg(s.t + dt, s.altitude))
    out = h.send_scan(ps.scan_msg(s.t, s.ranges))
    assert out.dvl_rule == "own_stamp"
    assert out.dvl_stamps == pytest.approx((s.t - 0.1,), abs=1e-6)
    held = list(node._holds)
    assert len(held) == 1 and held[0] < 0.1, held
    assert not any(k.startswith("sync_timeout") for k in node._events), node._events
    assert out.fix is not None


def test_pings_in_their_hold_are_not_a_backlog(ros_context, ros_executor, demo_map):
    """sonar_qos_depth 1: three pings waiting for their samples are all kept (none is due),
    then matched in order once the samples come; none is dropped as stale."""
    h = Harness(ros_context, ros_executor, {"sync_timeout": 5.0, "sonar_qos_depth": 1,
                                            "dvl_max_age": 3.0}, bmap=demo_map)
    node = h.node
    pings = _ahead(demo_map, lead=0.1, n=3, dt=0.1, seed=4)
    for s in pings:
        h.send_ins(ps.odom_msg(s.t - 0.05, s.ins, s.q))
    for k, s in enumerate(pings):
        h.scan_pub.publish(ps.scan_msg(s.t, s.ranges))
        h._wait("sonar", k + 1)
    assert spin_until(ros_executor, lambda: node._holding and len(node._pending) == 2, 5.0)
    assert node._events["ping_queue_full"] == 0 and h._n_outcomes() == 0
    last = pings[-1]
    h.send_ins(ps.odom_msg(last.t + 0.05, last.ins, last.q))
    for s in pings:
        h.send_dvl(ps.range_msg(s.t, s.altitude))
    assert spin_until(ros_executor, lambda: h._n_outcomes() >= 3, 30.0)
    assert node.wait_idle(30.0)
    c = node.pipeline.counters()["outcomes"]
    assert sum(c.values()) == 3 and "stale_ping" not in c, c
    assert node._events["ping_queue_full"] == 0


def test_prior_from_prior_topic_attitude_from_the_ins(ros_context, ros_executor, demo_map):
    """prior_topic: the prior's position and covariance come from it (a filter's posterior),
    the attitude stays the INS's even when the prior's orientation differs."""
    from nav_msgs.msg import Odometry

    h = Harness(ros_context, ros_executor, {"prior_topic": "/nav/prior"}, bmap=demo_map)
    pub = h.peer.create_publisher(Odometry, "/nav/prior", 50)
    assert wait_for_match(ros_executor, pub, 1, 10.0)
    s = ps.stream(demo_map, 1, t0=now_minus(10.0), seed=6)[0]
    h.send_context(s)
    prior = s.truth + np.array([0.3, -0.2, 0.0])
    cov = np.diag([0.36, 0.36, 0.04, 0.01, 0.01, 0.01])
    wrong_q = [0.0, 0.0, math.sin(0.3), math.cos(0.3)]  # a filtered attitude: not for beams
    for dt in (-0.05, 0.05):
        n = h.node.received["prior"] + 1
        pub.publish(ps.odom_msg(s.t + dt, prior, wrong_q, cov))
        assert spin_until(ros_executor, lambda: h.node.received["prior"] >= n, 10.0)
    out = h.send_scan(ps.scan_msg(s.t, s.ranges))
    np.testing.assert_allclose(out.prior_position, prior, atol=1e-6)
    np.testing.assert_allclose(out.prior_covariance, np.diag([0.36, 0.36]), atol=1e-9)
    np.testing.assert_allclose(out.attitude, s.q, atol=1e-9)
    assert out.ok, out.message
    assert np.hypot(*(out.position - s.truth)[:2]) < 1.5
    assert h.node.pipeline.counters()["inputs"]["prior_ok"] == 2


def test_bad_sensor_timing_named_and_recovered(ros_context, ros_executor, demo_map):
    """Issue 15's bad input: DVL samples out of order, a 5 s DVL drop-out, a DVL sample 0.9 s
    from every ping.  Each has a stated reason in diagnostics, nothing non-finite is
    published, and fixes resume when good data returns."""
    h = Harness(ros_context, ros_executor, bmap=demo_map)
    node = h.node
    pipe = node.pipeline
    t0 = now_minus(60.0)
    good = ps.stream(demo_map, 24, t0=t0, dt=0.5, seed=11)

    def ping(s, dvl_dts):
        _send_ins(h, s, (-0.05, 0.05))
        for dt in dvl_dts:
            h.send_dvl(ps.range_msg(s.t + dt, s.altitude))
        return h.send_scan(ps.scan_msg(s.t, s.ranges))

    first = [ping(s, (0.0,)) for s in good[:4]]
    assert sum(o.ok for o in first) >= 2, [o.reason for o in first]
    # one topic out of order: the older sample is refused and counted
    h.send_dvl(ps.range_msg(good[3].t - 0.1, 30.0))
    assert pipe.counters()["inputs"]["dvl_stamp_backwards"] == 1
    # a 5 s DVL drop-out
    dropped = [ping(s, ()) for s in good[4:14]]
    # the first is 0.5 s after the last sample (dvl_max_age): used from its own stamp
    assert dropped[0].dvl_rule == "own_stamp" and dropped[0].fix is not None
    dropped = dropped[1:]
    assert {o.reason for o in dropped} == {"dvl_stale"}
    assert all("s from the ping" in o.message for o in dropped)
    back = [ping(s, (0.0,)) for s in good[14:20]]
    assert sum(o.ok for o in back) >= 3, [o.reason for o in back]
    # a DVL sample 0.9 s from every ping: between pings 1.8 s apart
    far = ps.stream(demo_map, 3, t0=good[19].t + 2.0, dt=1.8, seed=12)
    stale = [ping(s, (-0.9,)) for s in far]
    assert {o.reason for o in stale} == {"dvl_stale"}
    assert all("0.900 s from the ping" in o.message for o in stale)
    again = ps.stream(demo_map, 4, t0=far[-1].t + 1.0, dt=0.5, seed=13)
    assert sum(ping(s, (0.0,)).ok for s in again) >= 2
    h.assert_all_finite()
    d = h.latest_diag()
    assert d["input.dvl_stamp_backwards"] == "1"
    assert int(d["count.dvl_stale"]) == len(dropped) + len(stale)
    assert d["_message"].startswith("ok") or "dvl" not in d["last_reason"]


def test_closed_loop_over_ros_without_an_imu(ros_context, ros_executor, demo_map):
    """config/closed_loop.yaml's form live: fix_node's prior from ekf_node's
    /odometry/filtered, its attitude and motion from /ins/odom; no Imu topic is read."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from bathy_fix.interfaces.params import fix_node as fp
    from bathy_fix.core import sim
    from bathy_fix.core.terrain import DEMO_REGIONS
    from bathy_fix.ros.ekf_node import EkfNode
    from bathy_fix.ros.fix_node import FixNode
    from bathy_fix.ros.sim_node import SimNode

    closed = fp.load_params_yaml(ps.MAP_PATH.parents[1] / "config" / "closed_loop.yaml")
    assert "imu_topic" not in closed
    fix = FixNode(context=ros_context, bmap=demo_map, parameter_overrides=[
        Parameter(k, value=v) for k, v in closed.items()])
    assert fix._imu_sub is None and fix._prior_sub is not None
    ekf = EkfNode(context=ros_context)
    peer = Node("closed_loop_sync_peer", context=ros_context)
    fixes: list = []
    peer.create_subscription(PoseWithCovarianceStamped, "/bathy_fix/fix", fixes.append,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    r = DEMO_REGIONS["rough"]
    cfg = sim.SimConfig(path=sim.straight_run((r.xmin + 20, r.center[1]),
                                              (r.xmax - 20, r.center[1])),
                        duration=8.0, sonar=sim.SonarModel(ping_rate=2.0))
    node = SimNode(context=ros_context, simulation=sim.simulate(demo_map, cfg, seed=3),
                   parameter_overrides=[Parameter("start_delay_sec", value=0.0),
                                        Parameter("wait_for_topic", value="/sonar/scan")])
    for n in (fix, ekf, peer, node):
        ros_executor.add_node(n)
    assert spin_until(ros_executor, lambda: (
        node._pubs["/sonar/scan"].get_subscription_count() > 0
        and node._pubs["/ins/odom"].get_subscription_count() > 1   # fix_node and ekf_node
        and ekf.odom_pub.get_subscription_count() > 0), 10.0)
    node.start()
    assert spin_until(ros_executor, lambda: node.done, 30.0)
    n_pings = node.published["/sonar/scan"]
    spin_until(ros_executor, lambda: sum(fix.pipeline.counters()["statuses"].values())
               >= n_pings, 10.0)
    assert node.error is None
    c = fix.pipeline.counters()
    assert c["inputs"].get("prior_ok", 0) > 0 and c["inputs"].get("ins_ok", 0) > 0, c
    assert fix.received["imu"] == 0
    assert c["statuses"].get("ok", 0) >= 0.5 * n_pings, c
    assert fixes
    assert ekf.runner.diagnostics()["fixes_accepted"] >= 0.5 * c["statuses"]["ok"]
    last = fix.pipeline.last_outcome
    assert np.sqrt(np.linalg.eigvalsh(last.prior_covariance).max()) < 2.0, last
