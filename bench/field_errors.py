"""The field is not the simulator: fixes over a seafloor finer than the map, with a sound-speed
error, and what per-cell map uncertainty and the range-scale unknown do about them.

Pings of the paper's sonar (48-beam cone at 15 deg, cv 0.05, DVL 0.1 m) 20 m above two
5 m maps: the rocky outcrops of the shipped demo map (``rough``, slopes 5-24 deg) and gentle
synthetic relief (``gentle``: :func:`bathy_fix.core.terrain.rough` with 0.8 m RMS and a
100 m corner wavelength; the demo map's own gentle parts, its sand waves and channel walls,
leave one horizontal axis unobservable).  Gentle relief gives bounds of 2-4 m, beyond the
default ``max_horizontal_sigma`` (2 m): the bench raises it to 5 m so that the consistency
of those bounds is measured too.  The ranges come from a *truth* seafloor on a 1 m grid: the map's
spline plus sub-grid relief (:func:`bathy_fix.core.sim.subgrid_relief`, PSD ``f^-(2H+2)``,
H = 0.8, above the map's Nyquist frequency) whose RMS varies over the map as the map's own
finest roughness does, extrapolated one octave down: ``s = 2^-H x`` the local RMS (5 x 5
nodes) of the map minus its 3 x 3 mean, at least 2 cm.  The estimator matches the 5 m map.
A sound-speed error scales every sonar range by ``--scale`` (1.01: 1 %).

Each configuration fixes the same pings (same truth positions, headings and noise) from a
local start 2-3 m off (no search: this is about the likelihood's model, not the search):

* ``exact``: truth = the map, no scale error, the default map_sigma (the reference);
* ``field``: finer truth and scale error, features off (uniform map_sigma, k = 1);
* ``+cell``: the per-cell uncertainty ``s`` given as the map's (map_uncertainty_path), its
  floor ``--floor``;  ``+scale``: estimate_range_scale;  ``+both``.
* a sweep of the uniform map_sigma over the finer truth without scale error: which value
  keeps the ok fixes consistent (mean NEES within 2-4.5, 3 expected) on both regions.

Figures per configuration: ok share, horizontal error (median), the bound's median
horizontal sigma ``sqrt(Cxx + Cyy)`` and z sigma (what a feature costs in precision), mean
NEES of the ok fixes
and their share outside the 99.9 % gate (NEES > 16.27), and the bias in the vehicle's frame
(forward, left, up) in bound sigmas (mean of e_i / sigma_i, with its standard error); the
range scale's estimate (mean, its spread, and the bound's sigma) where it is estimated.

Then ``--missions`` simulated missions (``--duration`` s, 2 Hz, the simulator's INS and
noise) over the rough region with the finer truth (its relief RMS the per-cell sigma) and the
scale error, replayed as fix_node would (search over the INS prior) with the features off
and on: ok pings, the ok fixes' mean NEES and share outside the gate, median error.

``--cost`` instead times the features alone (CPU per fix, p50, each ping fixed with every
configuration in turn so that they share the machine's load): 80 local fixes and 15
searches over a 10 m prior on the demo map's rough region, per-cell sigma 0.3 m.

``--identity REV`` checks that with the features off the fixes are those of revision REV
(e.g. main) bit for bit: 40 pings on the rough region, Gaussian and Laplace, local and
searched (prior sigma 5 m): position, covariance, status, log-likelihood, residuals and
ray count (REV's estimator beside this tree's, as bench/fix_speed.py's baseline).

Run: ``.venv/bin/python bench/field_errors.py [--pings 300] [--seed 1] [--missions 2]``,
``.venv/bin/python bench/field_errors.py --cost``, ``... --identity main``.
Not part of the test run.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy import ndimage

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bathy_fix.core import sim, terrain  # noqa: E402
from bathy_fix.core.bathymetry import BathymetryMap  # noqa: E402
from bathy_fix.core.estimator import SONAR, FixConfig, estimate_fix  # noqa: E402
from bathy_fix.core.montecarlo import model_ping  # noqa: E402

GATE = 16.27  # 99.9 % of chi-square(3)
HURST = 0.8
ALTITUDE = 20.0
MARGIN = 110.0  # m: the beams reach ~80 m ahead at 20 m altitude
RANGE_DIFF: list = []  # (truth - map) / map true sonar ranges of the pings drawn


def relief_sigma(bmap: BathymetryMap) -> np.ndarray:
    """(ny, nx) sub-grid relief RMS (m) on the map's nodes: the map's finest roughness
    (local 5 x 5 RMS of the map minus its 3 x 3 mean), one octave down (x 2^-H)."""
    z = np.nan_to_num(bmap.z, nan=float(np.nanmean(bmap.z)))
    hp = z - ndimage.uniform_filter(z, 3, mode="nearest")
    rms = np.sqrt(ndimage.uniform_filter(hp**2, 5, mode="nearest"))
    return np.maximum(2.0 ** -HURST * rms, 0.02)


def truth_surface(bmap: BathymetryMap, sigma: np.ndarray, box, seed: int) -> BathymetryMap:
    """The 1 m truth over ``box`` (xmin, ymin, xmax, ymax): the map plus unit sub-grid
    relief scaled by ``sigma`` (interpolated from the map's nodes)."""
    return sim.finer_truth(bmap, 1.0, sigma, HURST, box, np.random.default_rng([seed, 7]))


def draw(truth: BathymetryMap, bmap: BathymetryMap, box, n: int, seed: int, scale: float):
    """n pings in ``box`` (xmin, ymin, xmax, ymax): (truth position, heading, ping over the
    truth with its sonar ranges scaled, the same ping over the map unscaled, start)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        x = rng.uniform(box[0], box[2])
        y = rng.uniform(box[1], box[3])
        z = float(bmap.elevation(x, y)) + ALTITUDE
        h = rng.uniform(0.0, 2 * np.pi)
        p = np.array([x, y, z])
        ping, t_true = model_ping(truth, p, np.random.default_rng([seed, len(out)]), heading=h)
        exact, t_map = model_ping(bmap, p, np.random.default_rng([seed, len(out)]), heading=h)
        son = ping.kinds == SONAR
        RANGE_DIFF.append((t_true[son] - t_map[son]) / t_map[son])
        r = ping.ranges.copy()
        r[ping.kinds == SONAR] *= scale
        a = rng.uniform(0, 2 * np.pi)
        start = p + np.array([2.5 * math.cos(a), 2.5 * math.sin(a), 0.3])
        out.append((p, h, replace(ping, ranges=r), exact, start))
    return out


def run(bmap, pings, cfg: FixConfig, use_exact: bool = False) -> dict:
    """Fix every ping; the figures of the module docstring."""
    white, nees, herr, ks, ksig, sh, sz = [], [], [], [], [], [], []
    t0 = time.perf_counter()
    for p, h, ping, exact, start in pings:
        fix = estimate_fix(bmap, exact if use_exact else ping, start, config=cfg)
        if not fix.ok:
            continue
        e = fix.position - p
        nees.append(float(e @ np.linalg.solve(fix.covariance, e)))
        herr.append(math.hypot(e[0], e[1]))
        sh.append(math.sqrt(fix.covariance[0, 0] + fix.covariance[1, 1]))
        sz.append(math.sqrt(fix.covariance[2, 2]))
        fwd = np.array([math.sin(h), math.cos(h), 0.0])
        left = np.array([-math.cos(h), math.sin(h), 0.0])
        R = np.stack([fwd, left, [0.0, 0.0, 1.0]])
        eb, Cb = R @ e, R @ fix.covariance @ R.T
        white.append(eb / np.sqrt(np.diag(Cb)))
        ks.append(fix.range_scale)
        ksig.append(fix.range_scale_sigma)
    w = np.array(white).reshape(-1, 3)
    nees = np.array(nees)
    if not nees.size:
        return dict(n=len(pings), ok=0, err=np.nan, sig_h=np.nan, sig_z=np.nan, nees=np.nan,
                    outside=np.nan,
                    bias=np.full(3, np.nan), se=np.full(3, np.nan), k=np.nan, k_sd=np.nan,
                    k_sig=np.nan, ms=1e3 * (time.perf_counter() - t0) / len(pings))
    return dict(n=len(pings), ok=len(nees), err=float(np.median(herr)),
                sig_h=float(np.median(sh)), sig_z=float(np.median(sz)),
                nees=float(nees.mean()) if nees.size else np.nan,
                outside=float((nees > GATE).mean()) if nees.size else np.nan,
                bias=w.mean(axis=0), se=w.std(axis=0) / math.sqrt(max(len(w), 1)),
                k=float(np.mean(ks)) if ks else np.nan, k_sd=float(np.std(ks)) if ks else np.nan,
                k_sig=float(np.nanmean(ksig)) if np.isfinite(ksig).any() else np.nan,
                ms=1e3 * (time.perf_counter() - t0) / len(pings))


def line(name: str, r: dict) -> str:
    b, se = r["bias"], r["se"]
    k = (f"  k {r['k']:.4f} sd {r['k_sd']:.4f} bound {r['k_sig']:.4f}"
         if math.isfinite(r["k_sig"]) else "")
    return (f"  {name:<16} ok {r['ok']:>4}/{r['n']:<4} err {r['err']:5.2f} m  bound h "
            f"{r['sig_h']:4.2f} z {r['sig_z']:4.2f} m  NEES "
            f"{r['nees']:6.2f}  out {100 * r['outside']:4.1f} %  bias f/l/u "
            f"{b[0]:+.2f} {b[1]:+.2f} {b[2]:+.2f} (se {se.max():.2f})  "
            f"{r['ms']:5.1f} ms/fix{k}")


def missions(bmap: BathymetryMap, sigma: np.ndarray, args) -> None:
    """Simulated missions over the rough region, replayed with the features off and on."""
    import json
    import shutil
    import tempfile

    from bathy_fix.bag.writer import write_simulation
    from bathy_fix.interfaces.params.fix_node import FixNodeParams
    from bathy_fix.replay import ReplayOptions, replay

    reg = terrain.DEMO_REGIONS["rough"]
    y0 = 0.5 * (reg.ymin + reg.ymax)
    length = args.duration * 1.5 + 1.0
    path = sim.straight_run((reg.xmin + 20.0, y0), (reg.xmin + 20.0 + length, y0))
    son = replace(sim.SonarModel(), range_scale=args.scale)
    cfg = sim.SimConfig(path=path, duration=args.duration, sonar=son, truth_resolution=1.0,
                        truth_relief_rms=sigma, truth_relief_hurst=HURST)
    tmp = Path(tempfile.mkdtemp())
    runs = {"off": (bmap, FixNodeParams()),
            "cell": (bmap.with_uncertainty(sigma), FixNodeParams()),
            "scale": (bmap, FixNodeParams(estimate_range_scale=True)),
            "both": (bmap.with_uncertainty(sigma), FixNodeParams(estimate_range_scale=True))}
    print(f"\nmissions: {args.missions} x {args.duration:g} s over the rough region, finer "
          f"truth, range scale {args.scale:g}; replayed open loop")
    try:
        for seed in range(args.seed, args.seed + args.missions):
            bag = tmp / f"m{seed}"
            write_simulation(sim.simulate(bmap, cfg, seed=seed), bag)
            for name, (m, params) in runs.items():
                out = tmp / f"o{seed}{name}"
                replay(bag, out, ReplayOptions(params=params, bmap=m, progress=False,
                                               write_report=False, write_bag=False))
                sm = json.loads((out / "summary.json").read_text())
                nees = sm["fixes"].get("nees") or {}
                err = (sm["fixes"].get("horizontal_error_m") or {}).get("median", np.nan)
                print(f"  seed {seed} {name:<6} ok {sm['pings']['ok']:>4}/"
                      f"{sm['pings']['total']:<4} NEES {nees.get('mean', np.nan):6.2f}  out "
                      f"{100 * (nees.get('fraction_outside_99_9') or 0):4.1f} %  err "
                      f"{err:5.2f} m", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def cost(seed: int) -> None:
    """CPU per fix (p50) with each feature on, against off, interleaved."""
    demo = BathymetryMap.from_file(ROOT / "maps" / "demo_bay.tif")
    reg = terrain.DEMO_REGIONS["rough"]
    cell = demo.with_uncertainty(np.full(demo.shape, 0.3))
    cfgs = {"off": (demo, FixConfig()), "cell": (cell, FixConfig()),
            "scale": (demo, FixConfig(estimate_range_scale=True)),
            "both": (cell, FixConfig(estimate_range_scale=True))}
    rng = np.random.default_rng(seed)
    pings = []
    for _ in range(80):
        x = rng.uniform(reg.xmin + 60, reg.xmax - 60)
        y = rng.uniform(reg.ymin + 60, reg.ymax - 60)
        p = np.array([x, y, float(demo.elevation(x, y)) + ALTITUDE])
        pings.append((model_ping(demo, p, rng)[0], p + np.array([2.0, -1.5, 0.3])))
    for bm, c in cfgs.values():  # compile
        estimate_fix(bm, pings[0][0], pings[0][1], config=c)
    for case, n, prior in (("local", 80, None), ("search 10 m", 15, np.diag([100.0, 100.0, 1.0]))):
        t = {k: [] for k in cfgs}
        for ping, start in pings[:n]:
            for k, (bm, c) in cfgs.items():
                t0 = time.process_time()
                estimate_fix(bm, ping, start, prior, config=c)
                t[k].append(time.process_time() - t0)
        off = np.median(t["off"])
        cols = [f"{k} {1e3 * np.median(v):6.2f} ms ({np.median(v) / off:.2f})"
                for k, v in t.items()]
        print(f"{case:<12} " + "  ".join(cols), flush=True)


def identity(rev: str, seed: int) -> None:
    """Count the fixes equal bit for bit to revision ``rev``'s (features off)."""
    sys.path.insert(0, str(ROOT / "bench"))
    from _pings import reference_estimator

    ref = reference_estimator(rev)
    demo = BathymetryMap.from_file(ROOT / "maps" / "demo_bay.tif")
    reg = terrain.DEMO_REGIONS["rough"]
    rng = np.random.default_rng(seed)
    same = total = 0
    for _ in range(40):
        x = rng.uniform(reg.xmin + 60, reg.xmax - 60)
        y = rng.uniform(reg.ymin + 60, reg.ymax - 60)
        p = np.array([x, y, float(demo.elevation(x, y)) + ALTITUDE])
        for noise in ("gaussian", "laplace"):
            ping = model_ping(demo, p, rng, noise=noise)[0]
            start = p + np.r_[rng.normal(0.0, 2.0, 2), 0.2]
            for prior in (None, np.diag([25.0, 25.0, 1.0])):
                a = estimate_fix(demo, ping, start, prior, FixConfig(noise=noise))
                b = ref.estimate_fix(demo, ping, start, prior, ref.FixConfig(noise=noise))
                total += 1
                same += int(np.array_equal(a.position, b.position)
                            and np.array_equal(a.covariance, b.covariance)
                            and a.status == b.status and a.loglik == b.loglik
                            and np.array_equal(a.residuals, b.residuals, equal_nan=True)
                            and a.ray_casts == b.ray_casts)
    print(f"{same} of {total} fixes bit-identical to {rev} ({ref.REVISION[:10]})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pings", type=int, default=300, help="pings per region (300)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--scale", type=float, default=1.01, help="sonar range scale (1.01)")
    ap.add_argument("--floor", type=float, default=FixConfig.map_sigma,
                    help="map_sigma with the per-cell uncertainty: its floor (default: "
                         "FixConfig's map_sigma)")
    ap.add_argument("--sweep", type=float, nargs="+", default=[0.1, 0.2, 0.3, 0.5, 0.8],
                    help="uniform map_sigma values to sweep (m)")
    ap.add_argument("--missions", type=int, default=2, help="simulated missions (2; 0: none)")
    ap.add_argument("--duration", type=float, default=60.0, help="mission seconds (60)")
    ap.add_argument("--cost", action="store_true", help="only time the features (CPU)")
    ap.add_argument("--identity", metavar="REV", default="",
                    help="only check the fixes against revision REV's, features off")
    args = ap.parse_args(argv)
    if args.cost:
        cost(args.seed)
        return 0
    if args.identity:
        identity(args.identity, args.seed)
        return 0
    demo = BathymetryMap.from_file(ROOT / "maps" / "demo_bay.tif")
    reg = terrain.DEMO_REGIONS["rough"]
    g = terrain.rough(seed=2, relief_m=0.8, corner_wavelength_m=100.0, extent=(800.0, 800.0))
    maps = {"rough": (demo, (reg.xmin + 10, reg.ymin + 10, reg.xmax - 10, reg.ymax - 10)),
            "gentle": (BathymetryMap.from_grid(g.x, g.y, g.z), (150.0, 150.0, 650.0, 650.0))}
    base = FixConfig(max_horizontal_sigma=5.0)
    print(f"# {args.pings} pings per map, scale error {args.scale:g}, per-cell floor "
          f"{args.floor:g} m, default map_sigma {base.map_sigma:g} m, seed {args.seed}")
    for name, (bmap, pbox) in maps.items():
        sigma = relief_sigma(bmap)
        b = bmap.bounds
        box = (max(b[0], pbox[0] - MARGIN), max(b[1], pbox[1] - MARGIN),
               min(b[2], pbox[2] + MARGIN), min(b[3], pbox[3] + MARGIN))
        truth = truth_surface(bmap, sigma, box, args.seed)
        X, Y = np.meshgrid(truth.x[::3], truth.y[::3])
        d = truth.elevation(X, Y) - bmap.elevation(X, Y)
        cols = (bmap.x >= pbox[0]) & (bmap.x <= pbox[2])
        rows = (bmap.y >= pbox[1]) & (bmap.y <= pbox[3])
        s_reg = sigma[np.ix_(rows, cols)]
        print(f"\n{name}: sub-grid relief RMS {np.nanstd(d):.3f} m (per-cell sigma "
              f"{np.percentile(s_reg, 5):.2f}-{np.percentile(s_reg, 95):.2f} m, 5-95 %)")
        RANGE_DIFF.clear()
        pings = draw(truth, bmap, pbox, args.pings, args.seed, args.scale)
        rd = np.concatenate(RANGE_DIFF)
        rd = rd[np.isfinite(rd)]
        near = rd[np.abs(rd) < 0.05]
        print(f"  true sonar ranges over the truth vs the map: median "
              f"{100 * np.median(rd):+.2f} %, mean within 5 % {100 * near.mean():+.2f} %, "
              f"{100 * (1 - near.size / rd.size):.1f} % differ by more (occlusion changes)")
        noscale = draw(truth, bmap, pbox, args.pings, args.seed, 1.0)
        cell = bmap.with_uncertainty(sigma)
        fl = replace(base, map_sigma=args.floor)
        print(line("exact", run(bmap, pings, base, use_exact=True)))
        print(line("field", run(bmap, pings, base)))
        print(line("+cell", run(cell, pings, fl)))
        print(line("+scale", run(bmap, pings, replace(base, estimate_range_scale=True))))
        print(line("+both", run(cell, pings, replace(fl, estimate_range_scale=True))))
        print(line("field, no scale", run(bmap, noscale, base)))
        print(line("+cell, no scale", run(cell, noscale, fl)))
        for ms in args.sweep:
            print(line(f"map_sigma {ms:g}", run(bmap, noscale, replace(base, map_sigma=ms))),
                  flush=True)
    if args.missions > 0:
        missions(maps["rough"][0], relief_sigma(maps["rough"][0]), args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
