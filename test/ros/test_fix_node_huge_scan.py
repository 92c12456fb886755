"""A 96,000-beam LaserScan live (issue 23 item 5): refused at once as ``too_many_beams``,
the pings after it are fixed, and the diagnostics say what happened (they used to say "no
sonar ping for 40 s" while pings arrived and the worker ground through the huge one)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from bathy_fix.core.pipeline import MAX_BEAMS_PER_PING

import pingstream as ps
from fixnode_harness import Harness, now_minus


@pytest.fixture(scope="module")
def demo_map():
    return ps.load_map()


def test_a_96000_beam_scan_is_refused_at_once_and_reported(ros_context, ros_executor,
                                                           demo_map):
    h = Harness(ros_context, ros_executor, bmap=demo_map)
    samples = ps.stream(demo_map, 3, t0=now_minus(30.0), dt=0.5, seed=3)
    s = samples[0]
    h.send_context(s)
    n = 96_000
    inc = (ps.N_BEAMS - 1) * ps.ANGLE_INC / (n - 1)          # the same fan, 2,000x denser
    t0 = time.monotonic()
    out = h.send_scan(ps.scan_msg(s.t, np.full(n, 30.0), angle_inc=inc), timeout=10.0)
    took = time.monotonic() - t0
    assert out.reason == "too_many_beams" and out.n_beams == n, out
    assert str(MAX_BEAMS_PER_PING) in out.message
    assert out.latency < 0.05 and took < 5.0, (out.latency, took)
    d = h.latest_diag()
    assert d["last_reason"] == "too_many_beams" and "no sonar ping" not in d["_message"]
    assert d["pings_received"] == "1"
    oks = []
    for s in samples[1:]:                                     # the node goes on fixing
        h.send_context(s)
        oks.append(h.send_scan(ps.scan_msg(s.t, s.ranges)).ok)
    assert any(oks)
    h.assert_all_finite()
