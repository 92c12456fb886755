"""sim_node -> fix_node over DDS: latency from ping stamp to fix publication, and drops.

Three processes on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a private
ROS_DOMAIN_ID): ``fix_node`` (the product, default parameters, maps/demo_bay.tif),
``sim_node`` in live mode (a mission across the demo map's rough region, the paper's sonar
at ``--rate`` Hz, INS / DVL / IMU / truth at their simulator rates, stamps = wall clock) and
this script, which listens to /sonar/scan, /bathy_fix/fix, /ground_truth/odom and
/diagnostics.

* latency = (wall time a fix arrives here) - (its header stamp = the ping stamp); the DDS
  hop to this process is included (well under 1 ms on loopback).
* drops = pings sim_node published that fix_node never processed: lost in the sensor-data
  QoS queue (best effort, keep last ``sensor_qos_depth``) plus pings fix_node dropped as stale
  (older than ``max_ping_age_sec`` when their turn came).  Pings processed but not ok (e.g.
  ambiguous) are not drops; they are counted by status.

Usage::

    .venv/bin/python bench/node_latency.py [--duration 60] [--rate 20] [--ins-sigma 10]
        [--fix-param key:=value ...]

Prints the figures (and a JSON line with them).  Not part of the test run.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import time

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(102, 200)))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    return env


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="mission length (s)")
    ap.add_argument("--rate", type=float, default=20.0, help="ping rate (Hz)")
    ap.add_argument("--ins-sigma", type=float, default=10.0,
                    help="initial INS horizontal 1-sigma and offset (m); sets the search size")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--fix-param", action="append", default=[], metavar="KEY:=VALUE",
                    help="extra fix_node parameter (repeatable)")
    args = ap.parse_args(argv)
    os.environ.update(_env())
    env = dict(os.environ)

    import numpy as np
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import LaserScan

    fix_args = ["-p", f"map_path:={REPO / 'maps' / 'demo_bay.tif'}"]
    for kv in args.fix_param:
        fix_args += ["-p", kv]
    fix = subprocess.Popen([sys.executable, "-m", "bathy_fix.ros.fix_node", "--ros-args",
                            *fix_args], cwd=REPO, env=env)
    sim_cmd = [sys.executable, "-m", "bathy_fix.ros.sim_node", "--ros-args",
               "-p", "mission:=rough", "-p", f"duration_sec:={args.duration:.1f}",
               "-p", f"ping_rate_hz:={args.rate:.3f}", "-p", f"seed:={args.seed}",
               "-p", f"ins_initial_sigma:={args.ins_sigma:.3f}",
               "-p", f"ins_initial_offset:={args.ins_sigma:.3f}",
               "-p", "wait_for_topic:=/sonar/scan", "-p", "wait_timeout_sec:=60.0",
               "-p", "start_delay_sec:=1.0", "-p", "topics:=/sonar/scan,/dvl/altitude,"
               "/ins/odom,/ground_truth/odom"]

    rclpy.init()
    node = Node("node_latency_bench")
    pings: dict[int, float] = {}
    fixes: list[tuple[int, float, np.ndarray, np.ndarray]] = []
    truth: list[tuple[float, np.ndarray]] = []
    diag: list = []

    def ns(stamp) -> int:
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)

    def on_fix(m):
        p = m.pose.pose.position
        fixes.append((ns(m.header.stamp), time.time(), np.array([p.x, p.y, p.z]),
                      np.asarray(m.pose.covariance).reshape(6, 6)[:2, :2]))

    rel = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(PoseWithCovarianceStamped, "/bathy_fix/fix", on_fix, rel)
    node.create_subscription(LaserScan, "/sonar/scan",
                             lambda m: pings.__setitem__(ns(m.header.stamp), time.time()), rel)
    node.create_subscription(
        Odometry, "/ground_truth/odom",
        lambda m: truth.append((ns(m.header.stamp) * 1e-9, np.array(
            [m.pose.pose.position.x, m.pose.pose.position.y]))), rel)
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: diag.append(m) if any(
                                 s.name.startswith("fix_node") for s in m.status) else None,
                             10)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    sim = None
    rc = 0
    try:
        # fix_node is up when its diagnostics arrive
        t0 = time.monotonic()
        while not diag and time.monotonic() - t0 < 60 and fix.poll() is None:
            ex.spin_once(timeout_sec=0.1)
        if not diag:
            print("fix_node did not start", file=sys.stderr)
            return 1
        sim = subprocess.Popen(sim_cmd, cwd=REPO, env=env)
        t_end = time.monotonic() + args.duration + 90.0
        while sim.poll() is None and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        n_diag = len(diag)
        t1 = time.monotonic()
        while (time.monotonic() - t1 < 5.0) and len(diag) < n_diag + 3:
            ex.spin_once(timeout_sec=0.05)
    finally:
        for p in (sim, fix):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in (sim, fix):
            if p is not None:
                try:
                    p.wait(15)
                except subprocess.TimeoutExpired:
                    p.kill()
        if sim is not None and sim.returncode not in (0, None):
            rc = 1
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()

    kv = {v.key: v.value for s in diag[-1].status for v in s.values} if diag else {}
    received = int(kv.get("pings_received", 0))
    stale = int(kv.get("count.stale_ping", 0))
    statuses = {k[len("status."):]: int(v) for k, v in kv.items() if k.startswith("status.")}
    lat = np.array([(w - s * 1e-9) for s, w, _, _ in fixes]) * 1e3
    published = len(pings)
    drops = (published - received) + stale
    errs, nees = [], []
    if truth:
        tt = np.array([t for t, _ in truth])
        xy = np.array([p for _, p in truth])
        for s, _, p, c in fixes:
            t = s * 1e-9
            if tt[0] <= t <= tt[-1]:
                ref = np.array([np.interp(t, tt, xy[:, 0]), np.interp(t, tt, xy[:, 1])])
                e = p[:2] - ref
                errs.append(float(np.hypot(*e)))
                nees.append(float(e @ np.linalg.solve(c, e)))
    res = {
        "duration_s": args.duration, "ping_rate_hz": args.rate, "ins_sigma_m": args.ins_sigma,
        "pings_published": published, "pings_received_by_fix_node": received,
        "stale_dropped": stale, "drops": drops, "fixes_published": len(fixes),
        "statuses": statuses,
        "latency_ms_p50": float(np.percentile(lat, 50)) if lat.size else None,
        "latency_ms_p90": float(np.percentile(lat, 90)) if lat.size else None,
        "latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else None,
        "latency_ms_max": float(lat.max()) if lat.size else None,
        "fix_node_processing_ms_p50": float(kv.get("processing_p50_ms", "nan")),
        "fix_node_processing_ms_p99": float(kv.get("processing_p99_ms", "nan")),
        "fix_error_m_median": float(np.median(errs)) if errs else None,
        "nees_2d_mean": float(np.mean(nees)) if nees else None,
        "cpus": os.cpu_count(), "load_avg_1min": os.getloadavg()[0],
    }
    print()
    print(f"node_latency: {args.duration:.0f} s at {args.rate:g} Hz, INS sigma "
          f"{args.ins_sigma:g} m, {os.cpu_count()} CPUs (load {os.getloadavg()[0]:.1f})")
    print(f"  pings published {published}, received by fix_node {received}, dropped "
          f"{drops} ({published - received} in the QoS queue, {stale} stale)")
    print(f"  fixes published {len(fixes)}; statuses {statuses}")
    if lat.size:
        print(f"  latency stamp -> fix: p50 {res['latency_ms_p50']:.1f} ms, p90 "
              f"{res['latency_ms_p90']:.1f} ms, p99 {res['latency_ms_p99']:.1f} ms, max "
              f"{res['latency_ms_max']:.1f} ms")
    print(f"  fix_node time in the pipeline (last 200 estimates): p50 "
          f"{kv.get('processing_p50_ms')} ms, p99 {kv.get('processing_p99_ms')} ms")
    if errs:
        print(f"  fix error vs truth: median {res['fix_error_m_median']:.2f} m, mean 2-D NEES "
              f"{res['nees_2d_mean']:.2f}")
    print(json.dumps(res))
    return rc


if __name__ == "__main__":
    sys.exit(main())
