"""fix_node as a separate process (``python -m bathy_fix.ros.fix_node --ros-args ...``):
pings published over DDS from this process come back as fixes; start-up errors exit 2.

The subprocess inherits ROS_DOMAIN_ID / ROS_AUTOMATIC_DISCOVERY_RANGE from conftest, so
the traffic stays on this host and in this test run's domain.
"""

from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from ros_helpers import spin_until, wait_for_match

import pingstream as ps
from fixnode_harness import now_minus

REPO = Path(__file__).resolve().parents[2]


def _start(*ros_args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "bathy_fix.ros.fix_node", "--ros-args", *ros_args]
    return subprocess.Popen(cmd, cwd=REPO, env=dict(os.environ), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _stop(proc: subprocess.Popen) -> tuple[int, str, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return proc.returncode, out, err


@pytest.mark.slow
def test_two_process_fixes(ros_context, ros_executor):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from sensor_msgs.msg import LaserScan, Range

    bmap = ps.load_map()
    proc = _start("-p", f"map_path:={ps.MAP_PATH}", "-p", "max_ping_age_sec:=0.0",
                  "-p", "diagnostics_period_sec:=0.3", "-p", "sonar_depression_deg:=15")
    try:
        node = Node("fix_node_process_test", context=ros_context)
        ros_executor.add_node(node)
        ins = node.create_publisher(Odometry, "/ins/odom", 50)
        dvl = node.create_publisher(Range, "/dvl/altitude", 50)
        scan = node.create_publisher(LaserScan, "/sonar/scan", 50)
        fixes, diags = [], []
        fix_sub = node.create_subscription(PoseWithCovarianceStamped, "/bathy_fix/fix",
                                           fixes.append, 50)
        node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 50)
        for ep in (ins, dvl, scan, fix_sub):
            assert wait_for_match(ros_executor, ep, 1, timeout_sec=60.0), \
                f"fix_node process did not come up: {proc.poll()}"
        samples = ps.stream(bmap, 8, t0=now_minus(20.0), dt=0.1, seed=11)

        def counts() -> dict[str, int]:
            if not diags:
                return {}
            return {v.key: int(v.value) for v in diags[-1].status[0].values
                    if v.key.startswith(("input.", "status."))}

        def processed() -> int:
            return sum(v for k, v in counts().items() if k.startswith("status."))

        # Our side seeing fix_node's endpoints does not mean fix_node has matched ours yet
        # (endpoint discovery is asynchronous per side; a lost announcement is resent only
        # seconds later): until it has, what we publish is dropped.  Probe every stream with
        # messages stamped before the samples until fix_node's diagnostics count them.
        t_probe = samples[0].t - 1.0
        probes = [("input.ins_ok", lambda t: ins.publish(ps.odom_msg(t, samples[0].ins,
                                                                     samples[0].q))),
                  ("input.dvl_ok", lambda t: dvl.publish(ps.range_msg(t, ps.ALTITUDE))),
                  # no valid beam: an outcome (too_few_beams), never a fix
                  ("status.", lambda t: scan.publish(ps.scan_msg(t, np.full(ps.N_BEAMS,
                                                                           np.nan))))]
        for key, send in probes:
            def seen(key=key) -> bool:
                return sum(v for k, v in counts().items() if k.startswith(key)) > 0
            deadline = time.monotonic() + 30.0
            while not seen() and time.monotonic() < deadline:
                t_probe += 0.01
                send(t_probe)
                spin_until(ros_executor, seen, 0.5)
            assert seen(), f"fix_node never reported a probe message ({key}): {counts()}"
        n_probes = processed()
        for k, s in enumerate(samples):
            for dt in (-0.05, 0.0, 0.05):
                ins.publish(ps.odom_msg(s.t + dt, s.ins, s.q))
            dvl.publish(ps.range_msg(s.t, s.altitude))
            spin_until(ros_executor, lambda: False, 0.15)  # let the context arrive first
            n = len(fixes)
            scan.publish(ps.scan_msg(s.t, s.ranges))
            # until its fix is back, or fix_node reports an outcome for it that is not ok
            spin_until(ros_executor, lambda: len(fixes) > n or (
                processed() >= n_probes + k + 1 and counts().get("status.ok", 0) == n), 5.0)

        assert spin_until(ros_executor, lambda: processed() >= n_probes + len(samples), 10.0)
        assert len(fixes) >= 0.6 * len(samples)
        ts = np.array([s.t for s in samples])
        for f in fixes:
            assert f.header.frame_id == "map"
            t = f.header.stamp.sec + f.header.stamp.nanosec * 1e-9
            # the sample of this stamp (matched within 1 us: a stamp is whole nanoseconds, so
            # rounding both to 6 decimals could land on either side of a half microsecond)
            k = int(np.argmin(np.abs(ts - t)))
            assert abs(ts[k] - t) < 1e-6, (t, ts)
            p = f.pose.pose.position
            truth = samples[k].truth
            assert np.hypot(p.x - truth[0], p.y - truth[1]) < 5.0
            assert np.all(np.isfinite(f.pose.covariance))
    finally:
        rc, out, err = _stop(proc)
    assert rc == 0, f"fix_node did not exit cleanly on SIGINT (rc {rc}):\n{err[-2000:]}"


@pytest.mark.slow
@pytest.mark.parametrize("args,match", [
    (("-p", "map_path:=/nonexistent/bay.tif"), "/nonexistent/bay.tif"),
    (("-p", "range_cv:=-1.0"), "range_cv"),
])
def test_startup_errors_exit_nonzero(args, match):
    proc = _start(*args)
    try:
        out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("fix_node kept running with a bad start-up configuration")
    assert proc.returncode == 2, (proc.returncode, err)
    assert match in err
    assert "Traceback" not in err
