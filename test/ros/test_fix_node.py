"""FixNode in-process tests: a simulated ping stream, each bad input of issue 5, parameters.

Launch-free: private Context (ros_context fixture), SingleThreadedExecutor, bounded spins.
"""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from rclpy.parameter import Parameter

from bathy_fix.errors import ConfigError, MapError
from bathy_fix.interfaces.messages import stamp_to_sec

import pingstream as ps
from fixnode_harness import Harness, now_minus
from ros_helpers import spin_until


@pytest.fixture(scope="module")
def demo_map():
    return ps.load_map()


def test_fix_stream_consistent_with_covariance(ros_context, ros_executor, demo_map):
    h = Harness(ros_context, ros_executor)  # loads map_path itself
    samples = ps.stream(demo_map, 24, t0=now_minus(30.0), dt=0.1, seed=3)
    outcomes, nees, errs = [], [], []
    for s in samples:
        h.send_context(s)
        n_before = len(h.fixes)
        out = h.send_scan(ps.scan_msg(s.t, s.ranges))
        outcomes.append(out)
        if out.ok:
            assert len(h.fixes) == n_before + 1
            f = h.fixes[-1]
            assert f.header.frame_id == "map"
            # the ping's stamp, to the whole nanosecond sec_to_stamp gives (isclose's default
            # rel_tol would allow 1.8 s here)
            assert abs(stamp_to_sec(f.header) - s.t) < 1e-6
            p = f.pose.pose.position
            e = np.array([p.x, p.y, p.z]) - s.truth
            cov = np.asarray(f.pose.covariance, float).reshape(6, 6)
            assert np.allclose(cov, cov.T)
            assert np.all(np.linalg.eigvalsh(cov[:3, :3]) > 0)
            # rotation block: the INS attitude covariance; cross terms zero
            assert np.allclose(cov[3:, 3:], ps.INS_COV6[3:, 3:])
            assert np.allclose(cov[:3, 3:], 0.0)
            o = f.pose.pose.orientation
            assert np.allclose([o.x, o.y, o.z, o.w], s.q, atol=1e-9)
            nees.append(float(e[:2] @ np.linalg.solve(cov[:2, :2], e[:2])))
            errs.append(float(np.hypot(*e[:2])))
        else:
            assert len(h.fixes) == n_before
    n_ok = sum(o.ok for o in outcomes)
    assert n_ok >= 0.6 * len(samples), [o.reason for o in outcomes]
    # Errors consistent with the published covariance (2-D NEES mean 2; heavy tails on rough
    # relief, DESIGN 3.5): median well inside, mean not wildly above.
    assert np.median(nees) < 4.0, nees
    assert np.mean(nees) < 8.0, nees
    assert np.median(errs) < 2.0, errs
    # the INS prior was 3.2 m off: fixes are better than the prior
    assert np.median(errs) < np.hypot(*ps.INS_OFFSET[:2])
    h.assert_all_finite()
    # predicted scans: input frame and angles, finite
    assert h.predicted
    pm = h.predicted[-1]
    assert pm.header.frame_id == "sonar_link" and len(pm.ranges) == ps.N_BEAMS
    d = h.latest_diag()
    assert int(d["fixes_published"]) == n_ok
    assert d["count.ok"] == str(n_ok)
    for key in ("beams_used", "residual_rms", "iterations", "processing_ms", "crlb_sigma_x",
                "crlb_major", "latency_ms", "status.ok"):
        assert key in d, key


def test_bad_inputs_logged_counted_and_survived(ros_context, ros_executor, demo_map):
    h = Harness(ros_context, ros_executor, bmap=demo_map)
    s0, s1, s2, s3 = ps.stream(demo_map, 4, t0=now_minus(20.0), dt=0.2, seed=5)
    pipe = h.node.pipeline

    # a fix request with no INS pose yet
    assert h.send_scan(ps.scan_msg(s0.t, s0.ranges)).reason == "no_ins"

    # zero quaternion, INS in an unknown frame, INS from the future: refused
    h.send_ins(ps.odom_msg(s1.t, s1.ins, [0.0, 0.0, 0.0, 0.0]))
    h.send_ins(ps.odom_msg(s1.t, s1.ins, s1.q, frame="odom"))
    h.send_ins(ps.odom_msg(now_minus(-100.0), s1.ins, s1.q))
    inputs = pipe.counters()["inputs"]
    assert inputs.get("ins_bad_quaternion") == 1
    assert inputs.get("ins_stamp_future") == 1
    assert h.node._events["ins_wrong_frame"] == 1
    assert "ins_ok" not in inputs

    # good context; NaN / +inf / -inf / negative / out-of-range beams inside a good scan
    h.send_context(s1)
    r = s1.ranges.copy()
    r[[0, 1]] = np.nan
    r[2] = np.inf
    r[3] = -np.inf
    r[4] = -5.0
    r[5] = 1e4
    out = h.send_scan(ps.scan_msg(s1.t, r))
    assert out.n_valid == ps.N_BEAMS - 6
    assert out.fix is not None  # the estimator ran on the rest
    assert h.node._events["beams_invalid"] >= 1

    # all beams NaN: too few beams, nothing published
    h.send_context(s2)
    n_fix = len(h.fixes)
    out = h.send_scan(ps.scan_msg(s2.t, np.full(ps.N_BEAMS, np.nan)))
    assert out.reason == "too_few_beams" and len(h.fixes) == n_fix

    # empty scan
    out = h.send_scan(ps.scan_msg(s2.t + 0.01, []))
    assert out.reason == "empty_scan"
    # angle fields inconsistent with the range count
    out = h.send_scan(ps.scan_msg(s2.t + 0.02, s2.ranges, angle_max=3.0))
    assert out.reason == "bad_message" and "angle_increment" in out.message
    out = h.send_scan(ps.scan_msg(s2.t + 0.03, s2.ranges, angle_inc=0.0, angle_max=0.0))
    assert out.reason == "bad_message"
    # stamps going backwards and from the future
    assert h.send_scan(ps.scan_msg(s0.t, s0.ranges)).reason == "stamp_backwards"
    assert h.send_scan(ps.scan_msg(now_minus(-60.0), s0.ranges)).reason == "stamp_future"
    # unknown sonar frame id: warned and counted, still processed (warn-level check)
    h.send_context(s3)
    out = h.send_scan(ps.scan_msg(s3.t, s3.ranges, frame="mystery_link"))
    assert h.node._events["sonar_frame_mismatch"] == 1
    assert out.fix is not None

    # the node still fixes after all that
    s4 = ps.stream(demo_map, 1, t0=s3.t + 0.5, seed=9)[0]
    s4.t = s3.t + 0.5
    h.send_context(s4)
    h.send_scan(ps.scan_msg(s4.t, s4.ranges))
    assert pipe.counters()["outcomes"].get("ok", 0) >= 1

    h.assert_all_finite()
    keys = {k for k, _ in h.warnings}
    for k in ("ping_no_ins", "ins_bad_quaternion", "ins_frame", "ins_stamp_future",
              "beams_invalid", "ping_too_few_beams", "ping_empty_scan", "ping_bad_message",
              "ping_stamp_backwards", "ping_stamp_future", "frame_sonar"):
        assert k in keys, (k, keys)
    d = h.latest_diag()
    for k in ("count.no_ins", "count.empty_scan", "count.bad_message", "count.stamp_backwards",
              "count.stamp_future", "count.too_few_beams", "input.ins_bad_quaternion",
              "input.ins_stamp_future", "event.ins_wrong_frame", "event.sonar_frame_mismatch"):
        assert k in d, (k, sorted(d))
    assert d["count.bad_message"] == "2"


def test_throttled_warnings(ros_context, ros_executor, demo_map):
    h = Harness(ros_context, ros_executor, {"log_throttle_sec": 60.0}, bmap=demo_map)
    t = now_minus(10.0)
    for k in range(5):
        h.send_scan(ps.scan_msg(t + 0.1 * k, np.full(ps.N_BEAMS, 20.0)))
    logged = [k for k, _ in h.node._log_last.items() if k == "ping_no_ins"]
    assert logged == ["ping_no_ins"]
    assert h.node.pipeline.counters()["outcomes"]["no_ins"] == 5


def test_strict_frames_drops(ros_context, ros_executor, demo_map):
    h = Harness(ros_context, ros_executor, {"strict_frames": True}, bmap=demo_map)
    s = ps.stream(demo_map, 1, t0=now_minus(5.0))[0]
    h.send_context(s)
    out = h.send_scan(ps.scan_msg(s.t, s.ranges, frame="other"))
    assert out.reason == "wrong_frame" and not h.fixes


def test_points_input(ros_context, ros_executor, demo_map):
    from sensor_msgs.msg import PointCloud2, PointField

    from bathy_fix.core import frames
    from ros_helpers import spin_until, wait_for_match

    h = Harness(ros_context, ros_executor, {"sonar_input": "points"}, bmap=demo_map)
    pub = h.peer.create_publisher(PointCloud2, "/sonar/points", 10)
    assert wait_for_match(ros_executor, pub, 1, 10.0)
    s = ps.stream(demo_map, 1, t0=now_minus(5.0), seed=2)[0]
    h.send_context(s)
    pts = frames.cone_beams(-ps.DEPRESSION, -ps.ANGLES) * s.ranges[:, None]
    m = PointCloud2()
    ps.stamp(m.header, s.t)
    m.header.frame_id = "sonar_link"
    m.height, m.width = 1, pts.shape[0]
    m.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                for i, n in enumerate("xyz")]
    m.point_step, m.row_step = 12, 12 * pts.shape[0]
    m.data = pts.astype("<f4").tobytes()
    n = h._n_outcomes() + 1
    pub.publish(m)
    assert spin_until(ros_executor, lambda: h._n_outcomes() >= n, 20.0)
    out = h.node.pipeline.last_outcome
    assert out.fix is not None and out.n_beams == ps.N_BEAMS
    assert np.hypot(*(out.fix.position - s.truth)[:2]) < 3.0


# ----------------------------------------------------------------------------- start-up
@pytest.mark.parametrize("key,value,match", [
    ("range_cv", -0.1, "range_cv"),
    ("sonar_geometry", "fan", "sonar_geometry"),
    ("noise_model", "cauchy", "noise_model"),
    ("heading_reference", "magnetic", "heading_reference"),
    ("sonar_mount_xyz", [1.0, 2.0], "sonar_mount_xyz"),
    ("sonar_depression_deg", "steep", "sonar_depression_deg"),
    ("min_beams", 0, "min_beams"),
    ("require_dvl", 1, "require_dvl"),
    ("no_such_parameter", 1.0, "no_such_parameter"),
    ("rnage_cv", 0.05, "did you mean 'range_cv'"),
])
def test_bad_parameter_stops_startup(ros_context, demo_map, key, value, match):
    from bathy_fix.ros.fix_node import FixNode

    with pytest.raises(ConfigError, match=match):
        FixNode(context=ros_context, bmap=demo_map,
                parameter_overrides=[Parameter(key, value=value)])


def test_parameters_declared_with_descriptions(ros_context, demo_map):
    from bathy_fix.interfaces.params.fix_node import PARAM_NAMES, RUNTIME
    from bathy_fix.ros.fix_node import FixNode

    node = FixNode(context=ros_context, bmap=demo_map, parameter_overrides=[
        Parameter("sonar_depression_deg", value=20),  # an integer where a float is expected
        Parameter("sonar_mount_xyz", value=[1, 0, 0]),
        Parameter("use_sim_time", value=False)])
    try:
        assert node.params.sonar_depression_deg == 20.0
        assert node.params.sonar_mount_xyz == (1.0, 0.0, 0.0)
        for name in PARAM_NAMES:
            assert node.has_parameter(name)
            d = node.describe_parameter(name)
            # read-only unless a run-time parameter (test_ros_interface.py sets them)
            assert d.description and d.read_only == (name not in RUNTIME)
    finally:
        node.destroy_node()


def test_map_that_does_not_load(ros_context, tmp_path):
    from bathy_fix.ros.fix_node import FixNode

    missing = tmp_path / "nowhere.tif"
    with pytest.raises(MapError, match="nowhere.tif"):
        FixNode(context=ros_context, parameter_overrides=[Parameter("map_path",
                                                                    value=str(missing))])
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"this is not a GeoTIFF")
    with pytest.raises(MapError, match="junk.tif"):
        FixNode(context=ros_context, parameter_overrides=[Parameter("map_path",
                                                                    value=str(junk))])


# ----------------------------------------------------------------------------- worker thread
@pytest.mark.parametrize("depth,timeout", [(1, 0.0), (3, 0.0), (1, 5.0)])
def test_pings_queue_for_the_worker_and_callbacks_never_block(ros_context, ros_executor,
                                                              demo_map, depth, timeout):
    """The sonar callback only queues; with the worker stuck on a ping, later pings are still
    received, the queue keeps the newest ``sonar_qos_depth``, and every ping gets one outcome
    (the replaced ones ``stale_ping``).  Every waiting ping is due at once: no hold
    (sync_timeout 0), or, within a 5 s sync_timeout, because the pipeline has every sample
    it needs (a ping it is ready for is a backlog, not a ping in its hold)."""
    h = Harness(ros_context, ros_executor, {"sonar_qos_depth": depth,
                                            "sync_timeout": timeout}, bmap=demo_map)
    node = h.node
    samples = ps.stream(demo_map, 6, t0=now_minus(20.0), dt=0.2, seed=7)
    for s in samples:
        h.send_context(s)
    n = len(samples)
    # Hold the worker inside its first ping with an event that nothing else touches.  (This
    # test used to hold the pipeline's lock instead; the diagnostics timer, which runs on this
    # thread's executor, needs that lock too, so a slow machine deadlocked here in CI.)
    release, taken = threading.Event(), threading.Event()
    feed_sonar = node._feed.sonar

    def held_sonar(msg, kind):
        if not taken.is_set():
            taken.set()
            release.wait(60.0)
        return feed_sonar(msg, kind)

    node._feed.sonar = held_sonar
    try:
        for k, s in enumerate(samples):
            h.scan_pub.publish(ps.scan_msg(s.t, s.ranges))
            h._wait("sonar", k + 1)
            if k == 0:  # the worker has taken the first ping (and is held on it)
                assert spin_until(ros_executor,
                                  lambda: taken.is_set() and node._busy and not node._pending,
                                  5.0)
        # the diagnostics timer keeps running while the worker is held
        assert h.latest_diag()["pings_pending"] == str(n)
        assert node.pending() == n
        assert node._events["ping_queue_full"] == max(n - 1 - depth, 0)
    finally:
        release.set()
    assert node.wait_idle(60.0)
    assert spin_until(ros_executor, lambda: h._n_outcomes() >= n, 10.0)
    c = node.pipeline.counters()
    replaced = max(n - 1 - depth, 0)
    assert sum(c["outcomes"].values()) == n
    assert c["outcomes"].get("stale_ping", 0) == replaced
    # the first ping and the newest ``depth`` ones were matched, oldest first
    assert node.pipeline.last_outcome.stamp == pytest.approx(samples[-1].t, abs=1e-6)
    assert c["outcomes"].get("ok", 0) >= 1, c
    assert spin_until(ros_executor, lambda: len(h.fixes) >= c["outcomes"].get("ok", 0), 5.0)
    stamps = [stamp_to_sec(f.header) for f in h.fixes]
    assert stamps == sorted(stamps)
    kept = np.array([samples[0].t] + [s.t for s in samples[n - depth:]])
    for t in stamps:  # within 1 us (stamps are whole nanoseconds)
        assert np.min(np.abs(kept - t)) < 1e-6, (t, kept)
    d = h.latest_diag()
    assert d["pings_received"] == str(n) and d["pings_pending"] == "0"
    assert d.get("count.stale_ping", "0") == str(replaced)
    for key in ("receive_delay_p99_ms", "queue_wait_p99_ms", "hold_p99_ms",
                "processing_p99_ms", "latency_p99_ms"):
        assert key in d and math.isfinite(float(d[key])), key


def test_destroy_node_stops_the_worker(ros_context, demo_map):
    from bathy_fix.ros.fix_node import FixNode

    node = FixNode(context=ros_context, bmap=demo_map)
    worker = node._worker
    assert worker.is_alive()
    node.destroy_node()
    assert not worker.is_alive()
