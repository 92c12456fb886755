"""Benchmark: fix-ability map throughput (issue 7 target: 1000 x 1000 lattice <= 2 minutes).

Evaluates :func:`bathy_fix.core.infomap.infomap` (the vectorised CRLB: one batched ray cast
of positions x 49 rays per chunk, J by einsum, ellipse, CEP) with the default sensor (48-beam
15 deg cone + DVL, grid convergence at every position) on a 1000 x 1000-node rough 5 m map
(terrain.rough, UTM 19N), vehicle 20 m above the seafloor, one heading.  Prints

* a warm-up (numba compilation, CEP table), then positions per second on a timed
  sub-lattice of ``--sub`` x ``--sub`` positions (best of 2), and the 1000 x 1000 time it
  extrapolates to;
* unless ``--no-full``, the full 1000 x 1000 run once (wall time, positions/s, peak RSS), and
  the same lattice tile by tile (:func:`~bathy_fix.core.infomap.infomap_tiled` over a scratch
  GeoTIFF of the map): its time and whether it is bit-identical;
* the same for ``--heading all`` (8 headings) by extrapolation from the sub-lattice;
* the shipped demo map (400 x 500) at step 1, one heading, for reference.

Run: ``.venv/bin/python bench/infomap_speed.py [--sub 200] [--no-full] [--json OUT]``.
Not part of the test run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numba  # noqa: E402
import numpy as np  # noqa: E402

from bathy_fix.core import infomap as I  # noqa: E402
from bathy_fix.core import terrain as T  # noqa: E402
from bathy_fix.core.bathymetry import BathymetryMap  # noqa: E402

ALTITUDE = 20.0


def big_map(n: int = 1000) -> BathymetryMap:
    t = T.rough(seed=1, spacing=5.0, extent=(5.0 * (n - 1), 5.0 * (n - 1)), relief_m=2.0,
                origin=(300_000.0, 4_590_000.0))
    return BathymetryMap.from_grid(t.x, t.y, t.z, crs=T.DEMO_CRS)


def sub_map(m: BathymetryMap, k: int) -> BathymetryMap:
    """The k x k-node central window of m (same terrain statistics, same CRS)."""
    ny, nx = m.shape
    j0, i0 = (ny - k) // 2, (nx - k) // 2
    return BathymetryMap.from_grid(m.x[i0:i0 + k], m.y[j0:j0 + k], m.z[j0:j0 + k, i0:i0 + k],
                                   crs=m.crs)


def timed(fn, repeat: int = 1):
    best = float("inf")
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sub", type=int, default=200, help="sub-lattice side (positions)")
    ap.add_argument("--no-full", action="store_true", help="skip the full 1000 x 1000 run")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = ap.parse_args(argv)

    res: dict = {"threads": numba.get_num_threads(), "cpus": os.cpu_count(),
                 "altitude_m": ALTITUDE, "sensor": I.default_sensor().describe()}
    print(f"numba threads {res['threads']} (cpus {res['cpus']}); sensor: {res['sensor']}; "
          f"altitude {ALTITUDE:g} m")
    t0 = time.perf_counter()
    m = big_map()
    print(f"1000 x 1000 rough map built in {time.perf_counter() - t0:.1f} s")

    warm = sub_map(m, 50)
    dt, _ = timed(lambda: I.infomap(warm, ALTITUDE, 0.0))
    print(f"warm-up (numba JIT / cache load, CEP table): {dt:.2f} s")

    sm = sub_map(m, args.sub)
    n_sub = args.sub * args.sub
    dt, im = timed(lambda: I.infomap(sm, ALTITUDE, 0.0), repeat=2)
    pps = n_sub / dt
    res.update(sub_positions=n_sub, sub_seconds=round(dt, 3), positions_per_s=round(pps),
               extrapolated_1000x1000_s=round(1e6 / pps, 1))
    obs = np.isfinite(im.band("sigma_h"))
    print(f"sub-lattice {args.sub} x {args.sub}: {dt:.2f} s -> {pps:,.0f} positions/s "
          f"({pps * 49:,.0f} rays/s incl. overhead); 1000 x 1000 extrapolated: "
          f"{1e6 / pps:.1f} s  [target <= 120 s]; observable {100 * obs.mean():.0f} %, "
          f"median sigma_h {np.nanmedian(im.band('sigma_h')):.2f} m")

    hs = np.arange(8) * (np.pi / 4)
    sm8 = sub_map(m, max(args.sub // 2, 20))
    n8 = sm8.shape[0] * sm8.shape[1]
    dt8, _ = timed(lambda: I.infomap(sm8, ALTITUDE, hs))
    p8 = n8 / dt8
    res.update(all_headings_positions_per_s=round(p8),
               all_headings_extrapolated_1000x1000_s=round(1e6 / p8, 1))
    print(f"--heading all (8): {p8:,.0f} positions/s -> 1000 x 1000 extrapolated "
          f"{1e6 / p8:.0f} s")

    if not args.no_full:
        done = [0]
        t0 = time.perf_counter()
        im = I.infomap(m, ALTITUDE, 0.0, progress=lambda k: done.__setitem__(0, done[0] + k))
        dt = time.perf_counter() - t0
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        obs = np.isfinite(im.band("sigma_h"))
        res.update(full_seconds=round(dt, 1), full_positions_per_s=round(1e6 / dt),
                   full_peak_rss_mb=round(rss))
        print(f"FULL 1000 x 1000 lattice (1,000,000 positions, 49,000,000 rays): {dt:.1f} s "
              f"({1e6 / dt:,.0f} positions/s), peak RSS {rss:.0f} MB  [target <= 120 s]; "
              f"observable {100 * obs.mean():.0f} %")
        assert done[0] == 1_000_000

    if not args.no_full:
        import tempfile

        from bathy_fix.core.mapio import GridWindows, write_geotiff

        with tempfile.TemporaryDirectory() as tmp:
            tif = Path(tmp) / "map.tif"
            write_geotiff(tif, m.x, m.y, m.z, m.crs, dtype="float64")
            t0 = time.perf_counter()
            tiled = I.infomap_tiled(GridWindows(tif), ALTITUDE, 0.0)
            dt = time.perf_counter() - t0
        same = bool(np.array_equal(tiled.bands, im.bands, equal_nan=True))
        res.update(tiled_seconds=round(dt, 1), tiled_positions_per_s=round(1e6 / dt),
                   tiled_bit_identical=same)
        print(f"TILED 1000 x 1000 (256 x 256-position tiles read by window, in process): "
              f"{dt:.1f} s ({1e6 / dt:,.0f} positions/s); bit-identical to the full run: "
              f"{same}")

    demo = BathymetryMap.from_file(REPO / "maps" / "demo_bay.tif")
    dt, im = timed(lambda: I.infomap(demo, ALTITUDE, 0.0))
    n = demo.shape[0] * demo.shape[1]
    res.update(demo_seconds=round(dt, 2), demo_positions_per_s=round(n / dt))
    print(f"demo_bay 400 x 500 (step 1, one heading): {dt:.2f} s ({n / dt:,.0f} positions/s)")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
