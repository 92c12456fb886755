"""In-process harness for FixNode tests: the node plus a peer node that publishes sensor
messages and records what the fix node publishes.  Bounded spins only."""

from __future__ import annotations

import math
import time

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter

from ros_helpers import spin_until, wait_for_match

import pingstream as ps


class Harness:
    def __init__(self, ctx, executor, overrides: dict | None = None, bmap=None):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import LaserScan, Range

        from bathy_fix.ros.fix_node import FixNode

        params = {"map_path": str(ps.MAP_PATH), "max_ping_age_sec": 0.0,
                  "diagnostics_period_sec": 0.2}
        params.update(overrides or {})
        self.node = FixNode(context=ctx, bmap=bmap,
                            parameter_overrides=[Parameter(k, value=v)
                                                 for k, v in params.items()])
        self.warnings: list[tuple[str, str]] = []
        original = self.node._warn

        def record(key, text):
            self.warnings.append((key, text))
            original(key, text)

        self.node._warn = record
        self.executor = executor
        self.peer = Node("fix_node_test_peer", context=ctx)
        self.ins_pub = self.peer.create_publisher(Odometry, "/ins/odom", 50)
        self.dvl_pub = self.peer.create_publisher(Range, "/dvl/altitude", 50)
        self.scan_pub = self.peer.create_publisher(LaserScan, "/sonar/scan", 50)
        self.fixes: list = []
        self.diags: list = []
        self.predicted: list = []
        self.peer.create_subscription(PoseWithCovarianceStamped, "/bathy_fix/fix",
                                      self.fixes.append, 50)
        self.peer.create_subscription(DiagnosticArray, "/diagnostics", self.diags.append, 50)
        self.peer.create_subscription(LaserScan, "/bathy_fix/predicted_scan",
                                      self.predicted.append, 50)
        executor.add_node(self.node)
        executor.add_node(self.peer)
        pubs = [self.ins_pub, self.dvl_pub]
        if self.node.params.sonar_input == "scan":
            pubs.append(self.scan_pub)
        for pub in pubs:
            assert wait_for_match(executor, pub, 1, timeout_sec=10.0)
        assert spin_until(executor, lambda: self.node.fix_pub.get_subscription_count() >= 1,
                          10.0)

    # ------------------------------------------------------------------ sending
    def _wait(self, kind: str, n: int, timeout: float = 10.0) -> None:
        assert spin_until(self.executor, lambda: self.node.received[kind] >= n, timeout), \
            f"fix node did not receive {kind} message #{n}"

    def send_ins(self, msg) -> None:
        n = self.node.received["ins"] + 1
        self.ins_pub.publish(msg)
        self._wait("ins", n)

    def send_dvl(self, msg) -> None:
        n = self.node.received["dvl"] + 1
        self.dvl_pub.publish(msg)
        self._wait("dvl", n)

    def send_context(self, s: ps.Sample, ins_dt: float = 0.05) -> None:
        """INS samples around the ping time and the DVL altitude at it."""
        for dt in (-ins_dt, 0.0, ins_dt):
            self.send_ins(ps.odom_msg(s.t + dt, s.ins, s.q))
        self.send_dvl(ps.range_msg(s.t, s.altitude))

    def send_scan(self, msg, timeout: float = 20.0):
        """Publish a scan and spin until the pipeline has an outcome for it."""
        n_out = self._n_outcomes() + 1
        n = self.node.received["sonar"] + 1
        n_fix = self.node._fixes_published
        n_got = len(self.fixes)
        self.scan_pub.publish(msg)
        self._wait("sonar", n)
        assert spin_until(self.executor, lambda: self._n_outcomes() >= n_out, timeout)
        # the worker counts the outcome before it publishes: wait until it is done
        assert self.node.wait_idle(timeout), "fix node worker did not finish the ping"
        out = self.node.pipeline.last_outcome
        if out.ok:  # wait for the fix to come back to the peer
            want = n_got + (self.node._fixes_published - n_fix)
            assert spin_until(self.executor, lambda: len(self.fixes) >= want, 5.0), \
                "the published fix did not reach the peer"
        return out

    def _n_outcomes(self) -> int:
        return sum(self.node.pipeline.counters()["outcomes"].values())

    def latest_diag(self, timeout: float = 3.0) -> dict[str, str]:
        n = len(self.diags) + 1
        assert spin_until(self.executor, lambda: len(self.diags) >= n, timeout)
        st = self.diags[-1].status[0]
        values = {kv.key: kv.value for kv in st.values}
        values["_level"] = int.from_bytes(st.level, "little") if isinstance(st.level, bytes) \
            else int(st.level)
        values["_message"] = st.message
        return values

    # ------------------------------------------------------------------ checks
    def assert_all_finite(self) -> None:
        for f in self.fixes:
            p = f.pose.pose
            vals = [p.position.x, p.position.y, p.position.z, p.orientation.x,
                    p.orientation.y, p.orientation.z, p.orientation.w, *f.pose.covariance]
            assert all(math.isfinite(v) for v in vals), f"non-finite fix published: {f}"
        for m in self.predicted:
            assert np.all(np.isfinite(np.asarray(m.ranges))), "non-finite predicted scan"


def now_minus(sec: float) -> float:
    return time.time() - sec
