"""Benchmark: the tiled fix-ability map against worker count and map size (issue 21).

Synthetic rough 5 m maps (a periodic von Karman patch of 1024 x 1024 nodes, 2 m RMS,
repeated, so that any size is written a strip at a time) are written to scratch GeoTIFFs in
a temporary folder; each measurement runs in a fresh process, as ``bathy_fix infomap``
would: the tiles (256 x 256 positions, the default) computed through
:class:`bathy_fix.batch.Scheduler` into a tile store, then the full-size COG written block by
block (tiles not computed are written as NaN), the statistics and the figure (from the
decimated preview).  Vehicle 20 m above the seafloor, one heading, the default sensor.

1. *Workers*: the same tiles of the 1,000 x 1,000 map in process (the ray caster on every
   CPU), and on LocalClusters of 1 and 2 worker processes of one thread each (and 1 of two
   threads): positions per second, worker start-up excluded (timed apart), and the CPU
   seconds the computing processes spent per 100,000 positions (which the machine's load
   does not inflate, unlike the wall time).
2. *Map size*: the same number of tiles of the 1,000^2, 4,000^2 and 10,000^2 maps in
   process: positions per second and the process's peak RSS, then the time of the whole map
   extrapolated from the rate (time is linear in positions: every tile costs the same).

Run: ``.venv/bin/python bench/infomap_scale.py [--tiles 4] [--sizes 1000 4000 10000]
[--json OUT]``.  Not part of the test run.  On a shared machine the figures move with its
load (printed before and after).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import psutil  # noqa: E402

ALTITUDE = 20.0
TILE = 256
PATCH = 1024


# ----------------------------------------------------------------------------- the maps
def _patch(seed: int = 1) -> np.ndarray:
    """A periodic (PATCH x PATCH) von Karman field, 2 m RMS about -20 m (terrain.rough's
    spectrum, synthesised without padding so that it tiles seamlessly)."""
    rng = np.random.default_rng(seed)
    fy = np.fft.fftfreq(PATCH, d=5.0)[:, None]
    fx = np.fft.rfftfreq(PATCH, d=5.0)[None, :]
    psd = (1.0 + (np.hypot(fx, fy) * 60.0) ** 2) ** (-1.8)
    psd[0, 0] = 0.0
    f = np.fft.irfft2(np.fft.rfft2(rng.standard_normal((PATCH, PATCH))) * np.sqrt(psd),
                      s=(PATCH, PATCH))
    return -20.0 + 2.0 * (f - f.mean()) / f.std()


def write_map(path: Path, n: int) -> None:
    """An n x n-node map at 5 m (UTM 19N), the patch repeated, written a strip at a time."""
    import rasterio
    from affine import Affine

    p = _patch().astype(np.float32)
    x0, y0 = 300_000.0, 4_590_000.0
    with rasterio.open(path, "w", driver="GTiff", width=n, height=n, count=1,
                       dtype="float32", crs="EPSG:32619", nodata=np.nan, tiled=True,
                       blockxsize=256, blockysize=256, compress="deflate", BIGTIFF="IF_SAFER",
                       transform=Affine(5.0, 0, x0 - 2.5, 0, -5.0, y0 + 5.0 * n - 2.5)) as ds:
        reps = math.ceil(n / PATCH)
        row = np.tile(p, (1, reps))[:, :n]
        for r0 in range(0, n, PATCH):
            h = min(PATCH, n - r0)
            ds.write(row[None, :h], window=rasterio.windows.Window(0, r0, n, h))


# ----------------------------------------------------------------------------- one run
def run_one(map_path: str, n_tiles: int, workers: int, threads: int, out: str) -> dict:
    """One measured run (in its own process): n_tiles spread over the lattice."""
    from bathy_fix.batch import Scheduler
    from bathy_fix.cli import infomap_tiles as IT
    from bathy_fix.core import infomap as I
    from bathy_fix.core.mapio import GridWindows
    from bathy_fix.plots.infomap import plot_infomap

    grid = GridWindows(map_path)
    sensor = I.default_sensor()
    x, y = I.lattice_axes(grid, 1)
    tiles = I.lattice_tiles((y.size, x.size), TILE)
    full = [t for t in tiles if t.shape == (TILE, TILE)]
    pick = [full[int(i)] for i in np.linspace(0, len(full) - 1, n_tiles).round()]
    outdir = Path(out)
    store = IT.open_store(outdir, {"bench": map_path}, force=True, finished=())
    if workers:
        env = {"NUMBA_NUM_THREADS": str(threads), "OMP_NUM_THREADS": "1",
               "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        sched = Scheduler(workers=workers, worker_env=env, connect_timeout=120)
    else:
        sched = Scheduler()
    t0 = time.perf_counter()
    with sched:
        procs = [psutil.Process()]
        if workers:  # import the package and load the compiled kernels in every worker
            sched.client.run(_warm)
            procs = [psutil.Process(p) for p in sched.client.run(os.getpid).values()]
        startup = time.perf_counter() - t0
        cpu0 = sum(sum(p.cpu_times()[:2]) for p in procs)
        report = IT.compute_tiles(store, grid, pick, sched, altitude=ALTITUDE,
                                  headings=[0.0], sensor=sensor, step=1,
                                  chunk_rays=1_000_000)
        cpu = sum(sum(p.cpu_times()[:2]) for p in procs) - cpu0
    assert report.ok, report.failed
    positions = sum(t.shape[0] * t.shape[1] for t in pick)
    t1 = time.perf_counter()
    desc = I.band_descriptions(I.SINGLE_HEADING_BANDS, 1)
    IT.write_tiles_geotiff(outdir / "infomap.tif", store, tiles, x, y, grid.crs, desc, {},
                           tile=TILE, allow_missing=True)
    t2 = time.perf_counter()
    sig = [store.load(t.key)["bands"][0] for t in pick[:1]]
    IT.exact_percentiles(lambda: (s[np.isfinite(s)] for s in sig), (50,))
    bmap, im = IT.preview(grid, store, pick, x, y, I.SINGLE_HEADING_BANDS, [0.0], ALTITUDE)
    plot_infomap(bmap, im, outdir / "infomap.png", vmax=sensor.max_horizontal_sigma)
    t3 = time.perf_counter()
    return {"map_nodes": grid.shape[0] * grid.shape[1], "lattice_tiles": len(tiles),
            "tiles": n_tiles, "positions": positions, "workers": workers,
            "threads_per_worker": threads if workers else None,
            "startup_s": round(startup, 2), "compute_s": round(report.elapsed, 2),
            "positions_per_s": round(positions / report.elapsed),
            "cpu_s_per_1e5_positions": round(cpu / positions * 1e5, 2),
            "halo_nodes": int(store.load(pick[0].key)["halo"]),
            "cog_full_size_s": round(t2 - t1, 2), "stats_preview_s": round(t3 - t2, 2),
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
            "peak_worker_rss_mb": (round(resource.getrusage(resource.RUSAGE_CHILDREN)
                                         .ru_maxrss / 1024) if workers else None)}


def _warm() -> None:
    """A tiny fix-ability map: imports the package and loads the compiled kernels."""
    from bathy_fix.core import infomap as I
    from bathy_fix.core.bathymetry import BathymetryMap

    g = np.arange(8.0) * 5.0
    I.infomap(BathymetryMap.from_grid(g, g, -10.0 - 0.1 * np.add.outer(g, g)), 5.0)


def _child(map_path: Path, n_tiles: int, workers: int, threads: int, scratch: Path) -> dict:
    out = scratch / f"out_{map_path.stem}_{workers}_{threads}"
    cmd = [sys.executable, __file__, "--child", str(map_path), str(n_tiles), str(workers),
           str(threads), str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    if res.returncode:
        raise RuntimeError(f"child failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _load() -> str:
    return "load average " + " ".join(f"{v:.2f}" for v in os.getloadavg())


# ----------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiles", type=int, default=4, help="tiles per run (256 x 256 each)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 4000, 10000])
    ap.add_argument("--part", choices=("workers", "sizes", "both"), default="both")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    ap.add_argument("--child", nargs=5, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        m, k, w, t, out = args.child
        print(json.dumps(run_one(m, int(k), int(w), int(t), out)))
        return 0

    cpus = len(os.sched_getaffinity(0))
    print(f"cpus {cpus}; {_load()}; tiles of {TILE} x {TILE} positions, altitude "
          f"{ALTITUDE:g} m, one heading, default sensor")
    res: dict = {"cpus": cpus, "tile": TILE, "tiles_per_run": args.tiles,
                 "load_before": os.getloadavg()[0], "workers": [], "sizes": []}
    with tempfile.TemporaryDirectory(prefix="infomap_scale_") as tmp:
        scratch = Path(tmp)
        maps = {}
        need = set(args.sizes) if args.part != "workers" else set()
        for n in sorted(need | ({1000} if args.part != "sizes" else set())):
            t0 = time.perf_counter()
            maps[n] = scratch / f"map{n}.tif"
            write_map(maps[n], n)
            print(f"{n} x {n} map written in {time.perf_counter() - t0:.1f} s "
                  f"({maps[n].stat().st_size / 1e6:.0f} MB)")
        print("\n1. workers (1,000 x 1,000 map, the same tiles each run):")
        for w, th in [(0, cpus), (1, 1), (2, 1), (1, 2)] if args.part != "sizes" else []:
            r = _child(maps[1000], args.tiles, w, th, scratch)
            res["workers"].append(r)
            where = "in process" if not w else f"{w} worker(s) x {th} thread(s)"
            print(f"  {where:26s} {r['positions']:,} positions in {r['compute_s']:6.1f} s: "
                  f"{r['positions_per_s']:7,} positions/s, CPU "
                  f"{r['cpu_s_per_1e5_positions']:.2f} s per 1e5 (start-up "
                  f"{r['startup_s']:.1f} s; "
                  f"peak RSS client {r['peak_rss_mb']} MB, worker "
                  f"{r['peak_worker_rss_mb']} MB)")
        print("\n2. map size (in process, the same number of tiles):")
        for n in args.sizes if args.part != "workers" else []:
            r = _child(maps[n], args.tiles, 0, cpus, scratch)
            full_s = n * n / r["positions_per_s"]
            r["whole_map_extrapolated_s"] = round(full_s)
            res["sizes"].append(r)
            print(f"  {n:6,} x {n:<6,}: {r['positions']:,} of {n * n:,} positions in "
                  f"{r['compute_s']:.1f} s ({r['positions_per_s']:,}/s, halo "
                  f"{r['halo_nodes']} nodes); full-size COG {r['cog_full_size_s']:.1f} s, "
                  f"stats + figure {r['stats_preview_s']:.1f} s; peak RSS "
                  f"{r['peak_rss_mb']} MB; whole map extrapolated {full_s / 3600:.2f} h "
                  f"({full_s * 8 / 3600:.1f} h for 8 headings)")
    res["load_after"] = os.getloadavg()[0]
    print(f"\n{_load()}")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
