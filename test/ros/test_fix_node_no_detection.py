"""fix_node and REP-117 ranges, and a node whose every ping is stale (issue 22, items 1, 11).

NaN / +inf (no detection) and -inf (too close) are data: counted, never warned about; only a
finite range outside [range_min, range_max] is.  A node fed pings stamped on another clock
(a recorded bag on wall time) says so once, as an error naming the likely cause.
"""

from __future__ import annotations

import numpy as np
import pytest

import pingstream as ps
from fixnode_harness import Harness, now_minus


@pytest.fixture(scope="module")
def demo_map():
    return ps.load_map()


class _Log:
    """Stands in for the node's logger: records every line by level."""

    def __init__(self):
        self.lines: list[tuple[str, str]] = []

    def __getattr__(self, level):
        return lambda text, **kw: self.lines.append((level, str(text)))


def test_no_detections_are_not_warned_about(ros_context, ros_executor, demo_map):
    h = Harness(ros_context, ros_executor, {"log_throttle_sec": 0.0}, bmap=demo_map)
    samples = ps.stream(demo_map, 3, t0=now_minus(20.0), dt=0.2, seed=5)
    for k, s in enumerate(samples[:2]):
        h.send_context(s)
        r = s.ranges.copy()
        r[:6] = np.nan      # no detection
        r[6:8] = np.inf     # no return
        r[8] = -np.inf      # too close
        out = h.send_scan(ps.scan_msg(s.t, r))
        assert out.n_valid == ps.N_BEAMS - 9
        assert out.fix is not None  # the estimator ran on the rest
    assert h.warnings == []
    assert h.node._events["beams_no_detection"] == 2
    assert h.node._events["beams_too_close"] == 2
    assert h.node._events["beams_invalid"] == 0
    # a finite range outside the message's limits is the driver's error: warned
    s = samples[2]
    h.send_context(s)
    r = s.ranges.copy()
    r[0] = -5.0
    h.send_scan(ps.scan_msg(s.t, r))
    assert [k for k, _ in h.warnings] == ["beams_invalid"]
    assert "outside [range_min, range_max]" in h.warnings[0][1]
    d = h.latest_diag()
    assert d["event.beams_no_detection"] == "2" and d["event.beams_invalid"] == "1"


def test_every_ping_stale_says_why_once(ros_context, ros_executor, demo_map):
    """The README's first live run: a 2023 bag's stamps against the wall clock."""
    h = Harness(ros_context, ros_executor, {"max_ping_age_sec": 0.5}, bmap=demo_map)
    log = _Log()
    h.node.get_logger = lambda: log
    t0 = now_minus(97_744_308.0)
    n = h.node._feed.STALE_ALARM_PINGS + 3
    for k in range(n):
        out = h.send_scan(ps.scan_msg(t0 + 0.5 * k, np.full(ps.N_BEAMS, 30.0)))
        assert out.reason == "stale_ping"
    errors = [t for lvl, t in log.lines if lvl == "error"]
    assert len(errors) == 1, log.lines
    assert "every ping so far (5) is stale" in errors[0]
    assert "wall clock" in errors[0] and "use_sim_time:=true" in errors[0]
    assert "restamp:=true" in errors[0]


def test_stale_after_fresh_pings_is_not_the_alarm(ros_context, ros_executor, demo_map):
    h = Harness(ros_context, ros_executor, {"max_ping_age_sec": 30.0}, bmap=demo_map)
    log = _Log()
    h.node.get_logger = lambda: log
    h.send_scan(ps.scan_msg(now_minus(1.0), np.full(ps.N_BEAMS, 30.0)))  # fresh (no INS)
    for k in range(h.node._feed.STALE_ALARM_PINGS + 1):
        assert h.send_scan(ps.scan_msg(now_minus(60.0 - k), np.full(ps.N_BEAMS, 30.0))
                           ).reason == "stale_ping"
    assert not [t for lvl, t in log.lines if lvl == "error"]
