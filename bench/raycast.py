"""Benchmark: exact cell-walk ray caster vs the paper's marching + Brent reference, map loading.

Prints (issue 2 targets in brackets):

* batched throughput of ``BathymetryMap.raycast`` for 49 beams x N positions (the paper's
  48-beam 15 deg depression cone with a 120 deg fan at 2.5 deg spacing, random headings,
  plus one DVL ray straight down; vehicle 10-30 m above a rough 5 m map), best of 3, on all
  numba threads and on one [>= 1,000,000 rays/s];
* the Brent reference (``raycast_reference``, its default 0.25 m march) on a subsample, in
  the same run, its agreement with the exact ranges and the speed ratio [>= 200x];
* load time and peak RSS of ``BathymetryMap.from_file`` on a 4000 x 4000 float32 deflate
  GeoTIFF (EPSG:32619), measured in a fresh subprocess [well under 2 GB].

Run: ``.venv/bin/python bench/raycast.py [--positions 10000] [--ref-rays 500]``.
Not part of the test run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numba  # noqa: E402
import numpy as np  # noqa: E402
from scipy import ndimage  # noqa: E402

from bathy_fix.core import raycast as rc  # noqa: E402
from bathy_fix.core.bathymetry import BathymetryMap  # noqa: E402

X0, Y0 = 322_000.0, 4_596_000.0  # UTM 19N-like map origin (m)
SPACING = 5.0
N_BEAMS = 48
DEPRESSION_DEG = 15.0
FAN_DEG = 120.0
MAX_RANGE = 300.0


def rough_map(n: int = 401, seed: int = 1, relief: float = 10.0) -> BathymetryMap:
    """n x n nodes at 5 m: gaussian-filtered noise scaled to `relief` m peak to peak."""
    rng = np.random.default_rng(seed)
    z = ndimage.gaussian_filter(rng.standard_normal((n, n)), 1.5)
    z = -60.0 + relief * (z - z.min()) / (z.max() - z.min())
    x = X0 + SPACING * np.arange(n)
    y = Y0 + SPACING * np.arange(n)
    return BathymetryMap.from_grid(x, y, z, crs="EPSG:32619")


def ping_rays(m: BathymetryMap, n_pos: int, seed: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Origins and unit directions (n_pos * 49, 3), map frame: cone beams + DVL per position."""
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = m.bounds
    margin = 150.0
    px = rng.uniform(x0 + margin, x1 - margin, n_pos)
    py = rng.uniform(y0 + margin, y1 - margin, n_pos)
    pz = m.elevation(px, py) + rng.uniform(10.0, 30.0, n_pos)
    heading = rng.uniform(-np.pi, np.pi, n_pos)  # ENU yaw of the vehicle
    half = 0.5 * FAN_DEG - 0.5 * FAN_DEG / N_BEAMS
    az = np.radians(np.linspace(-half, half, N_BEAMS))  # 2.5 deg apart, centred
    dep = np.radians(DEPRESSION_DEG)
    yaw = heading[:, None] + az[None, :]  # level vehicle: beam yaw in the map frame
    cone = np.stack([np.cos(dep) * np.cos(yaw), np.cos(dep) * np.sin(yaw),
                     np.full(yaw.shape, -np.sin(dep))], axis=-1)  # (n_pos, 48, 3)
    dvl = np.broadcast_to([0.0, 0.0, -1.0], (n_pos, 1, 3))
    d = np.concatenate([cone, dvl], axis=1).reshape(-1, 3)
    o = np.repeat(np.stack([px, py, pz], axis=1), N_BEAMS + 1, axis=0)
    return np.ascontiguousarray(o), np.ascontiguousarray(d)


def best_of(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_raycast(n_pos: int, n_ref: int) -> None:
    m = rough_map()
    o, d = ping_rays(m, n_pos)
    n = o.shape[0]
    print(f"map: {m.shape[1]} x {m.shape[0]} nodes at {SPACING:g} m, relief "
          f"{np.nanmax(m.z) - np.nanmin(m.z):.1f} m; rays: {N_BEAMS} cone beams "
          f"(depression {DEPRESSION_DEG:g} deg, fan {FAN_DEG:g} deg) + 1 DVL = "
          f"{N_BEAMS + 1} x {n_pos} positions = {n} rays, max_range {MAX_RANGE:g} m")
    t0 = time.perf_counter()
    m.raycast(o[:10], d[:10], max_range=MAX_RANGE)
    m.raycast(o[:5000], d[:5000], max_range=MAX_RANGE)
    print(f"numba warm-up (cache load / compile): {time.perf_counter() - t0:.2f} s")

    threads = numba.get_num_threads()
    hits = m.raycast(o, d, max_range=MAX_RANGE)
    t_par = best_of(lambda: m.raycast(o, d, max_range=MAX_RANGE))
    kernel = (m.spline, m._cellmax, m._blockmax, m._zmax, o, d, MAX_RANGE)
    t_kpar = best_of(lambda: rc.cast_rays(*kernel))
    numba.set_num_threads(1)
    try:
        t_one = best_of(lambda: m.raycast(o, d, max_range=MAX_RANGE))
        t_kone = best_of(lambda: rc.cast_rays(*kernel))
    finally:
        numba.set_num_threads(threads)
    hit = np.isfinite(hits.t).reshape(-1, N_BEAMS + 1)
    print(f"exact hits: {hit.mean():.1%} (sonar {hit[:, :N_BEAMS].mean():.1%}, DVL "
          f"{hit[:, N_BEAMS].mean():.1%}), median range {np.nanmedian(hits.t):.1f} m")
    print(f"exact, {threads} threads : {t_par * 1e3:8.1f} ms  {n / t_par:12,.0f} rays/s  "
          f"(best of 3; BathymetryMap.raycast incl. Jacobian)")
    print(f"exact, 1 thread   : {t_one * 1e3:8.1f} ms  {n / t_one:12,.0f} rays/s  "
          f"(parallel speed-up {t_one / t_par:.2f}x)")
    print(f"  kernel only (raycast.cast_rays, no checks / Jacobian): {n / t_kpar:,.0f} rays/s "
          f"({threads} threads), {n / t_kone:,.0f} rays/s (1 thread)")

    rng = np.random.default_rng(3)
    sub = rng.choice(n, size=min(n_ref, n), replace=False)
    m.raycast_reference(o[sub[:2]], d[sub[:2]], max_range=MAX_RANGE)  # build scipy's spline
    t0 = time.perf_counter()
    ref = m.raycast_reference(o[sub], d[sub], max_range=MAX_RANGE)
    t_ref = time.perf_counter() - t0
    ref_rate = sub.size / t_ref
    ex = hits.t[sub]
    both = np.isfinite(ex) & np.isfinite(ref)
    diff = np.abs(ex[both] - ref[both])
    nan_mismatch = int(np.sum(np.isfinite(ex) != np.isfinite(ref)))
    print(f"reference (march 0.25 m + Brent), {sub.size} rays: {t_ref:.2f} s  "
          f"{ref_rate:12,.0f} rays/s")
    print(f"  agreement on the subsample: max |t_exact - t_ref| = {diff.max():.2e} m over "
          f"{both.sum()} hits; hit/no-hit mismatches: {nan_mismatch}; "
          f"exact < ref by > 1e-6 m: {int(np.sum(ex[both] < ref[both] - 1e-6))}")
    print(f"speed ratio exact/reference: {n / t_par / ref_rate:,.0f}x ({threads} threads), "
          f"{n / t_one / ref_rate:,.0f}x (1 thread)")
    ok_rate = n / t_par >= 1e6
    ok_ratio = n / t_par / ref_rate >= 200
    print(f"targets: >= 1,000,000 rays/s: {'PASS' if ok_rate else 'FAIL'};  "
          f">= 200x reference: {'PASS' if ok_ratio else 'FAIL'}")


_CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
from bathy_fix.core.bathymetry import BathymetryMap
t_import = time.perf_counter() - t0
def hwm():
    for line in open("/proc/self/status"):
        if line.startswith(("VmHWM", "VmRSS")):
            yield line.split()[0].rstrip(":"), int(line.split()[1]) * 1024
before = dict(hwm())
how = sys.argv[2]
t0 = time.perf_counter()
if how == "from_file":
    m = BathymetryMap.from_file(sys.argv[1])
else:
    import numpy as np, rasterio
    with rasterio.open(sys.argv[1]) as ds:
        z = ds.read(1).astype(float)[::-1]
        t = ds.transform
    x = t.c + (np.arange(z.shape[1]) + 0.5) * t.a
    y = (t.f + (np.arange(z.shape[0]) + 0.5) * t.e)[::-1]
    m = BathymetryMap.from_grid(x, y, z, crs="EPSG:32619")
t_load = time.perf_counter() - t0
after = dict(hwm())
e = float(m.elevation(m.x[2000] + 1.0, m.y[2000] + 1.0))
print(json.dumps(dict(t_import=t_import, t_load=t_load, shape=list(m.shape), before=before,
                      after=after, probe=e,
                      maxrss_self=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)))
"""


def bench_load(n: int = 4000) -> None:
    import rasterio
    from affine import Affine

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"rough_{n}.tif"
        t0 = time.perf_counter()
        rng = np.random.default_rng(4)
        z = ndimage.gaussian_filter(rng.standard_normal((n, n), dtype=np.float32), 1.5)
        z = (-60.0 + 10.0 * (z - z.min()) / (z.max() - z.min())).astype(np.float32)
        transform = Affine(SPACING, 0.0, X0, 0.0, -SPACING, Y0 + n * SPACING)
        with rasterio.open(path, "w", driver="GTiff", width=n, height=n, count=1,
                           dtype="float32", crs="EPSG:32619", transform=transform,
                           compress="deflate", tiled=True, nodata=np.nan) as ds:
            ds.write(z, 1)
        del z
        size = path.stat().st_size
        print(f"\nwrote {n} x {n} float32 deflate GeoTIFF ({size / 2**20:.0f} MiB) in "
              f"{time.perf_counter() - t0:.1f} s")
        try:
            import bathy_fix.core.mapio  # noqa: F401
            how = "from_file"
        except ImportError:
            how = "rasterio+from_grid"
            print("bathy_fix.core.mapio missing: falling back to rasterio read + from_grid")
        env = dict(os.environ,
                   PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", _CHILD, str(path), how], env=env,
                             capture_output=True, text=True, check=False)
        wall = time.perf_counter() - t0
        if out.returncode != 0:
            print(out.stderr)
            raise SystemExit("map load subprocess failed")
        import resource

        r = json.loads(out.stdout.strip().splitlines()[-1])
        children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
        gib = 2.0**30
        print(f"BathymetryMap.{how}: load {r['t_load']:.2f} s (imports {r['t_import']:.2f} s, "
              f"subprocess wall {wall:.1f} s), shape {tuple(r['shape'])}")
        print(f"  peak RSS (child VmHWM) {r['after']['VmHWM'] / gib:.2f} GiB; RSS after load "
              f"{r['after']['VmRSS'] / gib:.2f} GiB; before load (imports only) "
              f"{r['before']['VmRSS'] / gib:.2f} GiB; ru_maxrss(RUSAGE_CHILDREN) "
              f"{children / gib:.2f} GiB")
        print(f"target: well under 2 GB peak: "
              f"{'PASS' if r['after']['VmHWM'] < 2e9 else 'FAIL'}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--positions", type=int, default=10000,
                    help="vehicle positions (49 rays each)")
    ap.add_argument("--ref-rays", type=int, default=500, help="rays for the Brent reference")
    ap.add_argument("--map-size", type=int, default=4000, help="GeoTIFF side for the load test")
    ap.add_argument("--skip-load", action="store_true", help="skip the GeoTIFF load test")
    args = ap.parse_args(argv)
    print(f"bathy_fix bench/raycast.py  (numba {numba.__version__}, "
          f"{numba.get_num_threads()} threads, {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.2f})")
    bench_raycast(args.positions, args.ref_rays)
    if not args.skip_load:
        bench_load(args.map_size)


if __name__ == "__main__":
    main()
