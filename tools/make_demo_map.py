#!/usr/bin/env python3
"""Write the shipped demo bathymetry ``maps/demo_bay.tif`` from ``terrain.demo_bay``.

Usage (from the repo root)::

    .venv/bin/python tools/make_demo_map.py [--seed 0] [--out maps/demo_bay.tif]

The map is float32, deflate-compressed, EPSG:32619, nodata NaN, pixel-is-area with the
pixel centres at the 5 m nodes. A 4 x 4-node patch of nodata (a 20 m x 20 m hole in pixel
terms) is cut at node columns 10-13, rows 380-383 (x 298550-298565 m, y 4597900-4597915 m),
near the north-west corner on the sandy plain and outside every ``DEMO_REGIONS`` box, so
that readers, the spline and the ray caster meet a hole without it affecting the
simulations' regions.
"""

from __future__ import annotations

import argparse
import os
import sys

# Import the source tree, not a possibly stale installed copy.
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from bathy_fix.core import terrain  # noqa: E402
from bathy_fix.core.mapio import read_grid, write_geotiff  # noqa: E402

HOLE_COLS = slice(10, 14)  # node columns (x index)
HOLE_ROWS = slice(380, 384)  # node rows (y index, ascending northing)


def make(out: str, seed: int = 0) -> None:
    """Generate the demo terrain, cut the nodata patch, write and verify the GeoTIFF."""
    x, y, z = terrain.demo_bay(seed)
    z = z.copy()
    z[HOLE_ROWS, HOLE_COLS] = np.nan
    # Quantise to 1 mm: far below any sonar's resolution, and it compresses much better.
    z = np.round(z, 3)
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    write_geotiff(
        out,
        x,
        y,
        z,
        terrain.DEMO_CRS,
        descriptions=["elevation (m, up)"],
        tags={
            "TIFFTAG_IMAGEDESCRIPTION": "bathy_fix demo_bay synthetic bathymetry "
            f"(terrain.demo_bay seed={seed}); elevation m, positive up",
        },
    )
    g = read_grid(out)
    if not (np.array_equal(g.x, x) and np.array_equal(g.y, y)):
        raise SystemExit(f"{out}: node coordinates do not round-trip")
    same = np.isnan(g.z) == np.isnan(z)
    if not same.all() or np.nanmax(np.abs(g.z - z)) > 1e-5:
        raise SystemExit(f"{out}: values do not round-trip")
    size = os.path.getsize(out)
    print(
        f"wrote {out}: {x.size} x {y.size} nodes at {x[1] - x[0]:g} m, "
        f"x {x[0]:.1f}..{x[-1]:.1f}, y {y[0]:.1f}..{y[-1]:.1f} ({g.crs.to_string()}), "
        f"z {np.nanmin(z):.2f}..{np.nanmax(z):.2f} m, {int(np.isnan(z).sum())} nodata nodes, "
        f"{size / 1e6:.2f} MB"
    )


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p.add_argument("--out", default=os.path.join(here, "maps", "demo_bay.tif"))
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    make(a.out, a.seed)


if __name__ == "__main__":
    main()
