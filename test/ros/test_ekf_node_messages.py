"""ekf_node's refusal sentences say only what is wrong (issue 23 item 11: a zero stamp used
to read "frame_id 'map' (expected 'map')")."""

from __future__ import annotations

from nav_msgs.msg import Odometry

from bathy_fix.ros.ekf_node import _why


def test_each_refusal_names_only_its_cause():
    m = Odometry()
    m.header.frame_id = "map"
    assert _why("stamp", m, "map") == "header.stamp is zero (not set by the sender)"
    m.header.frame_id = "odom"
    assert _why("frame", m, "map") == "frame_id 'odom' is not map_frame 'map'"
    m.header.stamp.sec = 12
    assert "corrupted" in _why("implausible", m, "map") and "12.000000000" in _why(
        "implausible", m, "map")
