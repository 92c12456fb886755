"""fix_node with config/dvl_only.yaml: a Janus DVL's four beams as 4-point PointCloud2s, no
multibeam, no separate altitude; window fixes published with their fix_info.

Launch-free: private Context (ros_context fixture), SingleThreadedExecutor, bounded spins.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bathy_fix.core import frames
from bathy_fix.core.sensors import janus_beams
from bathy_fix.core.terrain import DEMO_REGIONS
from bathy_fix.interfaces.params import fix_node as fp

import pingstream as ps
from fixnode_harness import Harness, now_minus
from ros_helpers import spin_until, wait_for_match

DVL_ONLY = Path(__file__).resolve().parents[2] / "config" / "dvl_only.yaml"
HEADING = math.radians(60.0)
Q = frames.quat_from_hpr(HEADING, 0.0, 0.0)


@pytest.fixture(scope="module")
def demo_map():
    return ps.load_map()


def _cloud(t: float, pts: np.ndarray):
    from sensor_msgs.msg import PointCloud2, PointField

    m = PointCloud2()
    ps.stamp(m.header, t)
    m.header.frame_id = "sonar_link"
    m.height, m.width = 1, pts.shape[0]
    m.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                for i, n in enumerate("xyz")]
    m.point_step, m.row_step = 12, 12 * pts.shape[0]
    m.data = pts.astype("<f4").tobytes()
    return m


def test_dvl_only_window_fixes(ros_context, ros_executor, demo_map):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import PointCloud2

    overrides = fp.load_params_yaml(DVL_ONLY, "fix_node")
    h = Harness(ros_context, ros_executor, overrides, bmap=demo_map)
    assert h.node.params.fix_mode == "window" and not h.node.params.require_dvl
    pub = h.peer.create_publisher(PointCloud2, "/sonar/points", 10)
    infos: list = []
    h.peer.create_subscription(DiagnosticArray, "/bathy_fix/fix_info", infos.append, 50)
    assert wait_for_match(ros_executor, pub, 1, 10.0)
    rng = np.random.default_rng(4)
    x0, y0 = DEMO_REGIONS["rough"].center
    t0 = now_minus(20.0)
    outs = []
    for k in range(16):
        t = t0 + 0.5 * k
        step = 0.75 * k * np.array([math.sin(HEADING), math.cos(HEADING)])
        xy = np.array([x0 - 40.0, y0 - 40.0]) + step
        truth = np.array([*xy, float(demo_map.elevation(*xy)) + ps.ALTITUDE])
        v = 1.5 * np.array([math.sin(HEADING), math.cos(HEADING), 0.0])
        for dt in (-0.25, -0.05, 0.05):
            h.send_ins(ps.odom_msg(t + dt, truth + ps.INS_OFFSET + v * dt, Q))
        eta = float(frames.grid_convergence(demo_map.crs, *xy))
        off, dirs = frames.beams_to_map(janus_beams(), np.zeros(3), np.eye(3), Q, eta)
        r = demo_map.raycast(truth + off, dirs).t * (1.0 + 0.01 * rng.standard_normal(4))
        n = h._n_outcomes() + 1
        pub.publish(_cloud(t, janus_beams() * r[:, None]))
        assert spin_until(ros_executor, lambda: h._n_outcomes() >= n, 20.0)
        assert h.node.wait_idle(20.0)
        outs.append((h.node.pipeline.last_outcome, truth))
    ok = [(o, tr) for o, tr in outs if o.ok]
    assert len(ok) >= 8 and all(o.fix_kind == "window" for o, _ in ok)
    assert all(np.hypot(*(o.position - tr)[:2]) < 2.0 for o, tr in ok)
    assert spin_until(ros_executor, lambda: len(h.fixes) >= len(ok) and len(infos) >= len(ok),
                      10.0)
    h.assert_all_finite()
    last = {kv.key: kv.value for kv in infos[-1].status[0].values}
    assert last["kind"] == "window" and int(last["pings"]) > 1 and last["status"] == "ok"
    assert infos[-1].header.stamp == h.fixes[-1].header.stamp
    assert float(last["span_sec"]) == pytest.approx(0.5 * (int(last["pings"]) - 1), abs=1e-3)
