"""Cost of fix_node's RViz markers per ping: one ping's two markers (what fix_node sends,
:meth:`bathy_fix.ros.markers.FixMarkers.add`) against the whole array of ``--history``
pings (:meth:`FixMarkers.message`, what a node that resent everything would send), built
and published (serialised) on a local publisher without subscribers.  Prints the medians
and their ratio, measured in the same run.

    python bench/markers_cost.py [--history 50] [--repeat 200]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import rclpy
from visualization_msgs.msg import MarkerArray

from bathy_fix.ros.markers import FixMarkers


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--history", type=int, default=50)
    ap.add_argument("--repeat", type=int, default=200)
    a = ap.parse_args()
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("markers_cost", context=ctx)
    pub = node.create_publisher(MarkerArray, "markers_cost", 10)
    fm = FixMarkers("map", a.history)
    rng = np.random.default_rng(0)
    cov = np.diag([0.5, 0.3, 0.1])
    one, whole = [], []
    for k in range(a.history + a.repeat):
        p = rng.normal(size=3) * 100.0
        t0 = time.perf_counter()
        pub.publish(fm.add(k, p, cov, "ok"))
        t1 = time.perf_counter()
        if k >= a.history:  # the history is full
            pub.publish(fm.message())
            t2 = time.perf_counter()
            one.append(t1 - t0)
            whole.append(t2 - t1)
    m1, m2 = 1e3 * statistics.median(one), 1e3 * statistics.median(whole)
    print(f"markers per ping, median of {a.repeat}: one ping's 2 markers {m1:.2f} ms; "
          f"the whole array of {a.history} pings {m2:.2f} ms ({m2 / m1:.0f}x)")
    node.destroy_node()
    ctx.try_shutdown()


if __name__ == "__main__":
    main()
