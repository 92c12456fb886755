"""sim_node -> fix_node over DDS: latency from ping stamp to fix publication, drops, stages.

Processes on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a private ROS_DOMAIN_ID):
``fix_node`` (the product, default parameters, maps/demo_bay.tif), ``sim_node`` in live mode
(a mission across the demo map's rough region, the paper's sonar at ``--rate`` Hz, INS / DVL
/ truth at their simulator rates, stamps = wall clock), in the ``loop`` case ``ekf_node``
too, and this script, which listens to /sonar/scan, /bathy_fix/fix, /ground_truth/odom and
/diagnostics.

Cases (``--case``, repeatable; default ``ins``):

* ``ins``: fix_node's prior is the INS (/ins/odom), whose reported 1-sigma starts at
  ``--ins-sigma`` and grows with the drift: every ping is a search over the prior's 3-sigma
  region (a search runs when that radius exceeds 4.5 m).
* ``loop``: closed loop.  ``ekf_node`` fuses /ins/odom and /bathy_fix/fix into
  /odometry/filtered, and fix_node's prior comes from it (``--params-file
  config/closed_loop.yaml``: ``ins_topic`` /odometry/filtered, attitude from ``imu_topic``
  /ins/imu, as ``bathy_fix.interfaces.params.fix_node.check_closed_loop`` requires,
  ``ins_max_extrapolation`` 0.25 s, since the filtered pose lags the ping by up to 0.2 s):
  once the EKF has converged its sigma is well under a metre, so fixes are local refinements.

Figures, per case:

* latency = (wall time a fix arrives here) - (its header stamp = the ping stamp); the DDS
  hop to this process is included (well under 1 ms on loopback).
* pings published = /sonar/scan messages this script received (reliable, depth 1000; sim_node
  publishes reliable).  lost = published - received by fix_node's callback (DDS / QoS
  queue).  Each ping fix_node received has exactly one outcome (fix_node's diagnostics:
  ``status.*``, ``count.<reason>``).  drops = pings that never had the estimator run on them:
  lost + dropped by fix_node as ``stale_ping`` (too old when their turn came, or replaced in
  a full queue) + still pending at the end.  Pings the estimator ran on but did not accept
  (ambiguous, bad_fit, ...) and pings skipped for missing context (no INS / DVL) are not
  drops: they are in the status mix.
* stages (fix_node's diagnostics, its last 1200 pings): receive delay (stamp -> sonar callback:
  sim_node's publish lag + DDS + executor), queue wait (callback -> worker), hold (waiting for
  the samples after the stamp, ``sync_rule``), processing (the pipeline), and here: stamp ->
  arrival of the scan at this script (sim_node lag + DDS).
* the latency fix_node reports in its diagnostics (stamp -> publication, p50 / p99 of its last
  1200 fixes: all of them in a run of up to a minute at 20 Hz) beside the measured one, and
  their difference (the DDS hop from fix_node to this script, and nothing else).
* ok share: ok fixes / pings published.
* CPU seconds used by each process during the run, and the load average.

Usage::

    .venv/bin/python bench/node_latency.py [--duration 60] [--rate 20] [--ins-sigma 10]
        [--case ins] [--case loop] [--fix-param key:=value ...] [--numba-threads N]
        [--compare key:=value[,key:=value] ...]

``--compare`` runs every case again with those parameters, in the same invocation (e.g.
``--compare sync_rule:=stamp`` for the earlier hold beside the defaults).

Prints the figures of each case, a table, and one JSON line per case.  Not part of the test
run.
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

CLK_TCK = os.sysconf("SC_CLK_TCK")

#: pings whose stage times fix_node's diagnostics cover (its _STAGE_WINDOW)
_DIAG_WINDOW = 1200

#: fix_node's closed-loop overrides of the loop case, as shipped
CLOSED_LOOP_YAML = REPO / "config" / "closed_loop.yaml"


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(102, 200)))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    return env


def _cpu_seconds(pid: int) -> float | None:
    """utime + stime of a live process (s), None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / CLK_TCK
    except (OSError, IndexError, ValueError):
        return None


def _threads(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("Threads:"):
                    return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return None


def _pct(a, q):
    import numpy as np

    return float(np.percentile(a, q)) if len(a) else None


def run_case(case: str, args, env: dict[str, str], label: str = "defaults",
             extra: tuple[str, ...] = ()) -> dict:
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
    if case == "loop":
        # the shipped closed-loop overrides: pose and covariance from the EKF, attitude from
        # the INS itself, ins_max_extrapolation 0.25 s (params.check_closed_loop; with the
        # default 0.1 s nearly every ping was 'ins_extrapolation', measured 598 of 600)
        fix_args += ["--params-file", str(CLOSED_LOOP_YAML)]
    for kv in (*args.fix_param, *extra):
        fix_args += ["-p", kv]
    fix_env = dict(env)
    if args.numba_threads:
        fix_env["NUMBA_NUM_THREADS"] = str(args.numba_threads)
    procs: dict[str, subprocess.Popen] = {}
    procs["fix_node"] = subprocess.Popen(
        [sys.executable, "-m", "bathy_fix.ros.fix_node", "--ros-args", *fix_args],
        cwd=REPO, env=fix_env)
    if case == "loop":
        procs["ekf_node"] = subprocess.Popen(
            [sys.executable, "-m", "bathy_fix.ros.ekf_node", "--ros-args", "--params-file",
             str(REPO / "config" / "ekf_node.yaml")], cwd=REPO, env=env)
    sim_cmd = [sys.executable, "-m", "bathy_fix.ros.sim_node", "--ros-args",
               "-p", "mission:=rough", "-p", f"duration_sec:={args.duration:.1f}",
               "-p", f"ping_rate_hz:={args.rate:.3f}", "-p", f"seed:={args.seed}",
               "-p", f"ins_initial_sigma:={args.ins_sigma:.3f}",
               "-p", f"ins_initial_offset:={args.ins_sigma:.3f}",
               "-p", "wait_for_topic:=/sonar/scan", "-p", "wait_timeout_sec:=60.0",
               "-p", "start_delay_sec:=1.0", "-p", "topics:=/sonar/scan,/dvl/altitude,"
               "/ins/odom,/ground_truth/odom" + (",/ins/imu" if case == "loop" else "")]

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = Node("node_latency_bench", context=ctx)
    pings: dict[int, float] = {}
    fixes: list[tuple[int, float, np.ndarray, np.ndarray]] = []
    truth: list[tuple[float, np.ndarray]] = []
    diag: list = []
    ekf_diag: list = []
    filtered: list[tuple[float, np.ndarray, np.ndarray]] = []

    def ns(stamp) -> int:
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)

    def on_fix(m):
        p = m.pose.pose.position
        fixes.append((ns(m.header.stamp), time.time(), np.array([p.x, p.y, p.z]),
                      np.asarray(m.pose.covariance).reshape(6, 6)[:2, :2]))

    def on_diag(m):
        for s in m.status:
            if s.name.startswith("fix_node"):
                diag.append(s)
            elif s.name.startswith("ekf_node"):
                ekf_diag.append(s)

    rel = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(PoseWithCovarianceStamped, "/bathy_fix/fix", on_fix, rel)
    node.create_subscription(LaserScan, "/sonar/scan",
                             lambda m: pings.__setitem__(ns(m.header.stamp), time.time()), rel)
    node.create_subscription(
        Odometry, "/ground_truth/odom",
        lambda m: truth.append((ns(m.header.stamp) * 1e-9, np.array(
            [m.pose.pose.position.x, m.pose.pose.position.y]))), rel)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    if case == "loop":
        node.create_subscription(
            Odometry, "/odometry/filtered",
            lambda m: filtered.append((ns(m.header.stamp) * 1e-9, np.array(
                [m.pose.pose.position.x, m.pose.pose.position.y]), np.asarray(
                m.pose.covariance).reshape(6, 6)[:2, :2])), rel)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    cpu0: dict[str, float] = {}
    cpu1: dict[str, float] = {}
    threads: dict[str, int | None] = {}
    bench_cpu0 = time.process_time()

    def sample_cpu() -> None:
        for name, p in procs.items():
            c = _cpu_seconds(p.pid)
            if c is not None:
                cpu1[name] = c
                cpu0.setdefault(name, c)
                threads[name] = _threads(p.pid)

    rc = 0
    load_start = os.getloadavg()
    try:
        # fix_node (and ekf_node) are up when their diagnostics arrive
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60 and all(p.poll() is None for p in procs.values()):
            if diag and (case != "loop" or ekf_diag):
                break
            ex.spin_once(timeout_sec=0.1)
        if not diag or (case == "loop" and not ekf_diag):
            print(f"{case}: fix_node / ekf_node did not start", file=sys.stderr)
            return {"case": case, "error": "nodes did not start"}
        cpu0.clear()
        sample_cpu()
        bench_cpu0 = time.process_time()
        procs["sim_node"] = sim = subprocess.Popen(sim_cmd, cwd=REPO, env=env)
        t_end = time.monotonic() + args.duration + 90.0
        next_sample = 0.0
        while sim.poll() is None and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
            if time.monotonic() >= next_sample:
                sample_cpu()
                next_sample = time.monotonic() + 0.5
        # the end: wait (bounded) until fix_node has an outcome for every ping it received
        # and has reported it
        t1 = time.monotonic()

        def settled() -> bool:
            if not diag:
                return False
            kv = {v.key: v.value for v in diag[-1].values}
            done = sum(int(v) for k, v in kv.items() if k.startswith("status."))
            return int(kv.get("pings_pending", 1)) == 0 and done >= int(
                kv.get("pings_received", 0)) and int(kv.get("pings_received", 0)) >= len(
                pings) - 50
        n_diag = len(diag)
        while time.monotonic() - t1 < 10.0 and not (settled() and len(diag) >= n_diag + 2):
            ex.spin_once(timeout_sec=0.05)
        sample_cpu()
    finally:
        bench_cpu = time.process_time() - bench_cpu0
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
        sim = procs.get("sim_node")
        if sim is not None and sim.returncode not in (0, None):
            rc = 1
        ex.shutdown()
        node.destroy_node()
        ctx.try_shutdown()

    kv = {v.key: v.value for v in diag[-1].values} if diag else {}
    received = int(kv.get("pings_received", 0))
    pending = int(kv.get("pings_pending", 0))
    statuses = {k[len("status."):]: int(v) for k, v in kv.items() if k.startswith("status.")}
    reasons = {k[len("count."):]: int(v) for k, v in kv.items() if k.startswith("count.")}
    stale = reasons.get("stale_ping", 0)
    queue_full = int(kv.get("event.ping_queue_full", 0))
    published = len(pings)
    lost = published - received
    drops = lost + stale + pending
    lat = np.array([(w - s * 1e-9) for s, w, _, _ in fixes]) * 1e3
    # steady state: fixes of pings stamped --settle s or more after the first ping
    t_first = min(pings) if pings else 0
    lat_ss = np.array([(w - s * 1e-9) for s, w, _, _ in fixes
                       if s - t_first >= args.settle * 1e9]) * 1e3
    arrive = np.array([(w - s * 1e-9) for s, w in pings.items()]) * 1e3
    errs, nees, ekf_errs, ekf_nees = [], [], [], []
    if truth:
        tt = np.array([t for t, _ in truth])
        xy = np.array([p for _, p in truth])

        def score(t, p, c, errs, nees):
            if tt[0] <= t <= tt[-1]:
                ref = np.array([np.interp(t, tt, xy[:, 0]), np.interp(t, tt, xy[:, 1])])
                e = p[:2] - ref
                errs.append(float(np.hypot(*e)))
                nees.append(float(e @ np.linalg.solve(c, e)))

        for s, _, p, c in fixes:
            score(s * 1e-9, p, c, errs, nees)
        for t, p, c in filtered:
            if t - t_first * 1e-9 >= args.settle:
                score(t, p, c, ekf_errs, ekf_nees)

    def diag_ms(key):
        v = kv.get(key)
        try:
            return float(v) if v is not None else None
        except ValueError:
            return None

    ekf_kv = {v.key: v.value for v in ekf_diag[-1].values} if ekf_diag else {}
    lat_p50, lat_p99 = _pct(lat, 50), _pct(lat, 99)
    diag_p50, diag_p99 = diag_ms("latency_p50_ms"), diag_ms("latency_p99_ms")
    res = {
        "case": case, "label": label, "duration_s": args.duration, "ping_rate_hz": args.rate,
        "ins_sigma_m": args.ins_sigma, "numba_threads": args.numba_threads or "default",
        "fix_params": [*args.fix_param, *extra],
        "ok_share": statuses.get("ok", 0) / published if published else None,
        "pings_published": published, "pings_received_by_fix_node": received,
        "lost_before_fix_node": lost, "stale_dropped": stale,
        "replaced_in_full_queue": queue_full, "pending_at_end": pending, "drops": drops,
        "fixes_published": len(fixes), "statuses": statuses, "reasons": reasons,
        "latency_ms_p50": lat_p50, "latency_ms_p90": _pct(lat, 90),
        "latency_ms_p99": lat_p99,
        "latency_ms_max": float(lat.max()) if lat.size else None,
        "worst_fixes": [(round((st - t_first) * 1e-9, 2), round((w - st * 1e-9) * 1e3, 1))
                        for st, w, _, _ in sorted(fixes, key=lambda f: f[0] * 1e-9 - f[1])[:8]],
        "settle_s": args.settle, "steady_fixes": int(lat_ss.size),
        "steady_latency_ms_p50": _pct(lat_ss, 50), "steady_latency_ms_p99": _pct(lat_ss, 99),
        "steady_latency_ms_max": float(lat_ss.max()) if lat_ss.size else None,
        "scan_arrival_here_ms_p50": _pct(arrive, 50), "scan_arrival_here_ms_p99": _pct(arrive, 99),
        "fix_node_receive_delay_ms_p50": diag_ms("receive_delay_p50_ms"),
        "fix_node_receive_delay_ms_p99": diag_ms("receive_delay_p99_ms"),
        "fix_node_queue_wait_ms_p50": diag_ms("queue_wait_p50_ms"),
        "fix_node_queue_wait_ms_p99": diag_ms("queue_wait_p99_ms"),
        "fix_node_processing_ms_p50": diag_ms("processing_p50_ms"),
        "fix_node_processing_ms_p99": diag_ms("processing_p99_ms"),
        "fix_node_hold_ms_p50": diag_ms("hold_p50_ms"),
        "fix_node_hold_ms_p99": diag_ms("hold_p99_ms"),
        "fix_node_latency_ms_p50": diag_p50, "fix_node_latency_ms_p99": diag_p99,
        "fix_node_latency_pings": min(len(fixes), _DIAG_WINDOW),
        "diag_minus_measured_ms_p50": (None if None in (diag_p50, lat_p50)
                                       else diag_p50 - lat_p50),
        "diag_minus_measured_ms_p99": (None if None in (diag_p99, lat_p99)
                                       else diag_p99 - lat_p99),
        "fix_error_m_median": float(np.median(errs)) if errs else None,
        "nees_2d_mean": float(np.mean(nees)) if nees else None,
        "ekf_fixes_accepted": ekf_kv.get("fixes_accepted"),
        "ekf_fixes_rejected": ekf_kv.get("fixes_rejected"),
        "ekf_sigma_horizontal_m_end": ekf_kv.get("position_sigma_horizontal_m"),
        "ekf_error_m_median": float(np.median(ekf_errs)) if ekf_errs else None,
        "ekf_error_m_p90": _pct(ekf_errs, 90),
        "ekf_nees_2d_mean": float(np.mean(ekf_nees)) if ekf_nees else None,
        "cpu_s": {**{k: round(cpu1[k] - cpu0.get(k, cpu1[k]), 1) for k in cpu1},
                  "bench": round(bench_cpu, 1)},
        "threads": threads,
        "cpus": os.cpu_count(), "load_avg_start": [round(v, 2) for v in load_start],
        "load_avg_end": [round(v, 2) for v in os.getloadavg()],
        "returncode": rc,
    }
    _print_case(res)
    return res


def _f(v, fmt="{:.1f}") -> str:
    return "n/a" if v is None else fmt.format(v)


def _print_case(r: dict) -> None:
    print()
    print(f"node_latency [{r['case']}, {r['label']}]: {r['duration_s']:.0f} s at "
          f"{r['ping_rate_hz']:g} Hz, "
          f"INS sigma {r['ins_sigma_m']:g} m, numba threads {r['numba_threads']}, "
          f"{r['cpus']} CPUs, load {r['load_avg_start']} -> {r['load_avg_end']}")
    print(f"  pings published {r['pings_published']}, received by fix_node "
          f"{r['pings_received_by_fix_node']} (lost {r['lost_before_fix_node']}); dropped "
          f"unestimated {r['drops']} (stale_ping {r['stale_dropped']}, of which replaced in a "
          f"full queue {r['replaced_in_full_queue']}; pending at the end {r['pending_at_end']})")
    print(f"  fixes published {r['fixes_published']}; statuses {r['statuses']}")
    print(f"  reasons {r['reasons']}")
    print(f"  latency stamp -> fix: p50 {_f(r['latency_ms_p50'])} ms, p90 "
          f"{_f(r['latency_ms_p90'])} ms, p99 {_f(r['latency_ms_p99'])} ms, max "
          f"{_f(r['latency_ms_max'])} ms")
    print(f"  worst fixes (s after the first ping, latency ms): {r['worst_fixes']}")
    print(f"  after the first {r['settle_s']:g} s ({r['steady_fixes']} fixes): p50 "
          f"{_f(r['steady_latency_ms_p50'])} ms, p99 {_f(r['steady_latency_ms_p99'])} ms, max "
          f"{_f(r['steady_latency_ms_max'])} ms")
    print(f"  stages p50 / p99 (ms): scan arrival here {_f(r['scan_arrival_here_ms_p50'])} / "
          f"{_f(r['scan_arrival_here_ms_p99'])}; fix_node receive "
          f"{_f(r['fix_node_receive_delay_ms_p50'])} / {_f(r['fix_node_receive_delay_ms_p99'])}"
          f", queue wait {_f(r['fix_node_queue_wait_ms_p50'])} / "
          f"{_f(r['fix_node_queue_wait_ms_p99'])}, processing "
          f"{_f(r['fix_node_processing_ms_p50'])} / {_f(r['fix_node_processing_ms_p99'])}"
          f", hold {_f(r['fix_node_hold_ms_p50'])} / {_f(r['fix_node_hold_ms_p99'])}")
    print(f"  latency in fix_node's diagnostics (stamp -> publication, last "
          f"{r['fix_node_latency_pings']} fixes) p50 / p99: {_f(r['fix_node_latency_ms_p50'])} /"
          f" {_f(r['fix_node_latency_ms_p99'])} ms; minus the measured (stamp -> receipt here)"
          f": {_f(r['diag_minus_measured_ms_p50'], '{:+.1f}')} / "
          f"{_f(r['diag_minus_measured_ms_p99'], '{:+.1f}')} ms")
    print(f"  CPU s: {r['cpu_s']}; threads {r['threads']}")
    if r["fix_error_m_median"] is not None:
        print(f"  fix error vs truth: median {r['fix_error_m_median']:.2f} m, mean 2-D NEES "
              f"{r['nees_2d_mean']:.2f}")
    if r["case"] == "loop":
        print(f"  ekf_node: fixes accepted {r['ekf_fixes_accepted']}, rejected "
              f"{r['ekf_fixes_rejected']}, horizontal sigma at the end "
              f"{r['ekf_sigma_horizontal_m_end']} m; /odometry/filtered error vs truth after "
              f"{r['settle_s']:g} s: median {_f(r['ekf_error_m_median'], '{:.2f}')} m, p90 "
              f"{_f(r['ekf_error_m_p90'], '{:.2f}')} m, mean 2-D NEES "
              f"{_f(r['ekf_nees_2d_mean'], '{:.1f}')}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="mission length (s)")
    ap.add_argument("--rate", type=float, default=20.0, help="ping rate (Hz)")
    ap.add_argument("--ins-sigma", type=float, default=10.0,
                    help="initial INS horizontal 1-sigma and offset (m); sets the search size")
    ap.add_argument("--case", action="append", choices=("ins", "loop"),
                    help="ins: INS prior; loop: EKF prior (ekf_node); repeatable, default ins")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--settle", type=float, default=5.0,
                    help="steady-state figures leave out pings of the first SETTLE s")
    ap.add_argument("--numba-threads", type=int, default=0,
                    help="NUMBA_NUM_THREADS of the fix_node process (0 = numba's default)")
    ap.add_argument("--fix-param", action="append", default=[], metavar="KEY:=VALUE",
                    help="extra fix_node parameter (repeatable)")
    ap.add_argument("--compare", action="append", default=[], metavar="KEY:=VALUE[,...]",
                    help="also run every case with these fix_node parameters (after "
                         "--fix-param), e.g. sync_rule:=stamp for the earlier hold; repeatable")
    ap.add_argument("--json-out", type=Path, help="append each case's JSON line to this file")
    args = ap.parse_args(argv)
    os.environ.update(_env())
    env = dict(os.environ)
    runs = [("defaults" if not args.fix_param else "fix-param", ())]
    for spec in args.compare:
        runs.append((spec, tuple(kv for kv in spec.split(",") if kv)))
    results = []
    for case in args.case or ["ins"]:
        for label, extra in runs:
            results.append(run_case(case, args, env, label, extra))
    print()
    print("| case | fix_node parameters | ok (of published) | drops | latency p50 / p99 ms | "
          "hold p50 / p99 ms | processing p50 / p99 ms | diagnostics' latency p50 / p99 ms "
          "| load 1-min start/end |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in results:
        if "error" in r:
            print(f"| {r['case']} | {r['label']} | error: {r['error']} |")
            continue
        params = ", ".join(r["fix_params"]) or "defaults"
        print(f"| {r['case']} | {params} | {r['statuses'].get('ok', 0)} "
              f"({r['pings_published']}, {_f(100 * (r['ok_share'] or 0), '{:.0f}')} %) | "
              f"{r['drops']} | {_f(r['latency_ms_p50'])} / {_f(r['latency_ms_p99'])} | "
              f"{_f(r['fix_node_hold_ms_p50'])} / {_f(r['fix_node_hold_ms_p99'])} | "
              f"{_f(r['fix_node_processing_ms_p50'])} / {_f(r['fix_node_processing_ms_p99'])} | "
              f"{_f(r['fix_node_latency_ms_p50'])} / {_f(r['fix_node_latency_ms_p99'])} | "
              f"{r['load_avg_start'][0]}/{r['load_avg_end'][0]} |")
    for r in results:
        line = json.dumps(r)
        print(line)
        if args.json_out is not None:
            with open(args.json_out, "a") as f:
                f.write(line + "\n")
    return 1 if any("error" in r or r.get("returncode") for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
