"""Closed loop over ROS: fix_node's ins_topic = ekf_node's /odometry/filtered.

sim_node plays a live mission (wall-clock stamps) in one process with fix_node (prior from the
EKF, attitude from /ins/imu) and ekf_node (INS + fixes); the test checks that the loop
closes: fix_node's prior comes from the filter (its covariance shrinks to the filter's once
fixes are fused), fixes are published and the filter accepts them.
"""

from __future__ import annotations

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402

from ros_helpers import spin_until  # noqa: E402

import pingstream as ps  # noqa: E402


@pytest.fixture(scope="module")
def demo_map():
    return ps.load_map()


def _mission(bmap, duration: float, seed: int):
    from bathy_fix.core import sim
    from bathy_fix.core.terrain import DEMO_REGIONS

    r = DEMO_REGIONS["rough"]
    yc = r.center[1]
    cfg = sim.SimConfig(path=sim.straight_run((r.xmin + 20, yc), (r.xmax - 20, yc)),
                        duration=duration, sonar=sim.SonarModel(ping_rate=2.0))
    return sim.simulate(bmap, cfg, seed=seed)


def test_fix_node_prior_from_ekf_node(ros_context, ros_executor, demo_map):
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from bathy_fix.ros.ekf_node import EkfNode
    from bathy_fix.ros.fix_node import FixNode
    from bathy_fix.ros.sim_node import SimNode

    fix = FixNode(context=ros_context, bmap=demo_map, parameter_overrides=[
        Parameter("ins_topic", value="/odometry/filtered"),
        Parameter("imu_topic", value="/ins/imu"),
        Parameter("ins_max_extrapolation", value=0.25)])
    ekf = EkfNode(context=ros_context)
    peer = Node("closed_loop_test_peer", context=ros_context)
    fixes: list = []
    peer.create_subscription(PoseWithCovarianceStamped, "/bathy_fix/fix", fixes.append,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    sim = SimNode(context=ros_context, simulation=_mission(demo_map, 8.0, 3),
                  parameter_overrides=[Parameter("start_delay_sec", value=0.0),
                                       Parameter("wait_for_topic", value="/sonar/scan")])
    for n in (fix, ekf, peer, sim):
        ros_executor.add_node(n)
    assert spin_until(ros_executor, lambda: (
        sim._pubs["/sonar/scan"].get_subscription_count() > 0
        and sim._pubs["/ins/imu"].get_subscription_count() > 0
        and sim._pubs["/ins/odom"].get_subscription_count() > 0
        and ekf.odom_pub.get_subscription_count() > 0), 10.0)
    sim.start()
    assert spin_until(ros_executor, lambda: sim.done, 30.0)
    spin_until(ros_executor, lambda: sum(fix.pipeline.counters()["statuses"].values())
               >= sim.published["/sonar/scan"], 5.0)
    assert sim.error is None
    c = fix.pipeline.counters()
    n_pings = sim.published["/sonar/scan"]
    assert n_pings == 16
    # the pipeline's INS buffer was fed by the EKF's output (the only Odometry it hears)
    assert c["inputs"].get("ins_ok", 0) > 0, c
    assert c["statuses"].get("ok", 0) >= 0.5 * n_pings, c
    assert fixes, c
    d = ekf.runner.diagnostics()
    assert d["fixes_accepted"] >= 0.5 * c["statuses"]["ok"], d
    # the loop is closed: once fixes are fused the prior's sigma is the filter's (clamped at
    # min_prior_sigma 0.5 m), far below the INS's 10 m
    last = fix.pipeline.last_outcome
    assert last is not None and last.prior_covariance is not None
    assert np.sqrt(np.linalg.eigvalsh(last.prior_covariance).max()) < 2.0, last
