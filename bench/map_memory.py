"""Peak memory of loading a map, per node: the figures behind
``bathy_fix.core.mapio.MAP_BYTES_PER_NODE`` and ``MAP_BYTES_FIXED``.

For each size N a GeoTIFF of N x N nodes (5 m, rough relief, one node in 35 missing: the
hole filling is part of the cost) is written, then loaded with ``BathymetryMap.from_file``
in a fresh process whose peak RSS (``ru_maxrss``) before and after the load is printed; the
slope between the two largest sizes is the cost per node.

    python bench/map_memory.py [--sizes 1000 3000 6000]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

CHILD = """
import resource, sys, time
from bathy_fix.core.bathymetry import BathymetryMap
r0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
m = BathymetryMap.from_file(sys.argv[1])
print(r0 * 1024, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
      time.perf_counter() - t0)
"""


def write_map(path: Path, n: int) -> None:
    from bathy_fix.core.mapio import write_geotiff

    x = 300000.0 + 5.0 * np.arange(n)
    y = 4590000.0 + 5.0 * np.arange(n)
    z = -50.0 + 5.0 * np.sin(x / 50.0)[None, :] * np.cos(y / 70.0)[:, None]
    z[::7, ::5] = np.nan
    write_geotiff(path, x, y, z, "EPSG:32619")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 3000, 6000])
    args = ap.parse_args(argv)
    from bathy_fix.core import mapio

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            path = Path(tmp) / f"map{n}.tif"
            write_map(path, n)
            out = subprocess.run([sys.executable, "-c", CHILD, str(path)], capture_output=True,
                                 text=True, check=True).stdout.split()
            before, after, secs = int(out[0]), int(out[1]), float(out[2])
            rows.append((n, after - before))
            print(f"{n:>6}^2 nodes: load peak +{(after - before) / 1e6:7.0f} MB "
                  f"({(after - before) / n**2:5.1f} bytes a node), {secs:5.1f} s; estimate "
                  f"{mapio.map_memory_estimate(n, n) / 1e6:7.0f} MB")
    if len(rows) >= 2:
        (n1, b1), (n2, b2) = rows[-2], rows[-1]
        slope = (b2 - b1) / (n2**2 - n1**2)
        print(f"slope {slope:.1f} bytes a node, intercept {(b2 - slope * n2**2) / 1e6:.0f} MB "
              f"(estimate: {mapio.MAP_BYTES_PER_NODE} bytes a node + "
              f"{mapio.MAP_BYTES_FIXED / 1e6:.0f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
