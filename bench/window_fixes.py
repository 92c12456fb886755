"""Window fixes over the INS track (issue 19): how many pings get an ok fix, how good.

(a) Gentle relief, the paper's multibeam: the demo mission (``bags/demo``, regenerated in
    memory: the same seed and code) and two more runs over the demo map's gentle regions,
    each replayed through :class:`bathy_fix.core.pipeline.FixPipeline` with ``fix_mode``
    ``ping`` (the reference, same run) and ``auto``: share of pings with an ok fix, the fix
    error against its bound (median, p90, RMSE, NEES, share outside the 99.9 % gate), and
    time per ping.
(b) DVL-only on rough relief: a 4-beam Janus DVL (30 deg) at 1-5 Hz, no multibeam,
    ``fix_mode: window`` with windows of 10-60 s: share of windows ok, median horizontal
    error, NEES, time per window fix.

Targets (issue 19): demo >= 60 % of pings with an ok fix, NEES 2-4.5; DVL-only on rough relief
>= 80 % of windows ok, median horizontal error <= 2 m, NEES 1.5-4.5, <= 50 ms per window fix.

    python bench/window_fixes.py [--part a|b|all] [--quick]

NEES is the 3-D ``e^T C^-1 e`` of the ok fixes against the ground truth at their stamp (3 for
a consistent fix).  Prints its figures; the log goes to bench/results/window_fixes.log.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy import stats

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bathy_fix.core import sim  # noqa: E402
from bathy_fix.core.bathymetry import BathymetryMap  # noqa: E402
from bathy_fix.core.pipeline import FixPipeline, PipelineConfig  # noqa: E402
from bathy_fix.core.sensors import janus_beams  # noqa: E402
from bathy_fix.core.terrain import DEMO_REGIONS  # noqa: E402

GATE = float(stats.chi2.ppf(0.999, 3))


def run(bmap: BathymetryMap, s: sim.Simulation, cfg: PipelineConfig,
        points: bool = False, altitude: bool = True) -> list[tuple]:
    """Feed the simulation's INS, DVL altitude (``altitude``) and sonar (``points``: as
    detections) to a pipeline in arrival order; each ping is processed once the streams have
    passed its stamp by ``dvl_max_age``.  Returns ``(outcome, truth (3,))`` per ping."""
    pipe = FixPipeline(bmap, cfg)
    held: list = []
    out: list[tuple] = []
    lag = cfg.dvl_max_age + 0.05

    def flush(now: float) -> None:
        while held and held[0].t + lag <= now:
            ev = held.pop(0)
            if points:
                o = pipe.process_points(ev.t, ev.points)
            else:
                n = ev.ranges.size
                ang = ev.angle_min + ev.angle_increment * np.arange(n)
                o = pipe.process_scan(ev.t, ev.ranges, ang, intensities=ev.intensities)
            out.append((o, s.truth(np.array([ev.t])).position[0]))

    for a in s.arrivals():
        ev = a.event
        flush(a.log_t)
        if isinstance(ev, sim.InsOdom):
            pipe.add_ins(ev.t, ev.position, ev.orientation, ev.pose_covariance)
        elif isinstance(ev, sim.DvlAltitude) and altitude:
            pipe.add_dvl(ev.t, ev.altitude)
        elif isinstance(ev, sim.SonarScan):
            held.append(ev)
    flush(math.inf)
    return out


def figures(results: list[tuple], kind: str | None = None) -> dict:
    """Counts, errors and NEES of the ok fixes (of one ``fix_kind`` when given)."""
    n = len(results)
    ok = [(o, tr) for o, tr in results if o.ok and (kind is None or o.fix_kind == kind)]
    f = dict(n=n, ok=len(ok), share=len(ok) / max(n, 1))
    if not ok:
        return f
    e = np.array([o.fix.position - tr for o, tr in ok])
    nees = np.array([float(ei @ np.linalg.solve(o.fix.covariance, ei))
                     for ei, (o, _) in zip(e, ok)])
    eh = np.hypot(e[:, 0], e[:, 1])
    f.update(median=float(np.median(eh)), p90=float(np.percentile(eh, 90)),
             rmse=float(np.sqrt(np.mean(eh**2))), max=float(eh.max()),
             nees=float(nees.mean()), nees_median=float(np.median(nees)),
             outside=float(np.mean(nees > GATE)),
             sigma_h=float(np.median([math.sqrt(o.fix.covariance[0, 0] + o.fix.covariance[1, 1])
                                      for o, _ in ok])))
    return f


def _ms(results: list[tuple], kind: str | None = None) -> float:
    lat = [o.latency for o, _ in results if kind is None or o.fix_kind == kind]
    return 1e3 * float(np.median(lat)) if lat else math.nan


def _row(name: str, f: dict, ms: float) -> str:
    if "median" not in f:
        return f"  {name:<30} {f['ok']:>4}/{f['n']:<4} {100 * f['share']:5.1f} %   (no ok fix)"
    return (f"  {name:<30} {f['ok']:>4}/{f['n']:<4} {100 * f['share']:5.1f} %  "
            f"{f['median']:6.2f} {f['p90']:6.2f} {f['rmse']:6.2f} {f['max']:7.2f}  "
            f"{f['nees']:6.2f} {100 * f['outside']:5.1f} %  {f['sigma_h']:5.2f}  {ms:7.1f}")


_HEAD = ("  {:<30} {:>9} {:>7}  {:>6} {:>6} {:>6} {:>7}  {:>6} {:>7}  {:>5}  {:>7}".format(
    "run", "ok/pings", "share", "med", "p90", "rmse", "max", "NEES", ">99.9%", "sig_h",
    "ms/ping"))


# ----------------------------------------------------------------------------- (a)
def gentle_missions(quick: bool) -> list[tuple[str, sim.SimConfig, int]]:
    """The demo mission and two runs over the gentle regions (the channel walls and floor,
    the sand waves), as (name, config, seed)."""
    d = 120.0 if quick else None
    west = DEMO_REGIONS["sloping"]
    waves = DEMO_REGIONS["sand_waves"]
    y0 = 0.5 * (west.ymin + west.ymax)
    wall = sim.straight_run((west.xmin - 60.0, y0 - 300.0), (DEMO_REGIONS["channel"].xmax,
                                                             y0 + 100.0))
    xw = 0.5 * (waves.xmin + waves.xmax)
    sand = sim.straight_run((xw - 250.0, waves.ymin + 150.0), (xw + 250.0, waves.ymax - 150.0))
    return [("demo (bags/demo, seed 9)", sim.demo_config(d or 390.0), 9),
            ("west wall + channel (seed 21)", sim.SimConfig(path=wall, duration=d), 21),
            ("sand waves (seed 22)", sim.SimConfig(path=sand, duration=d), 22)]


def part_a(bmap: BathymetryMap, quick: bool, window_sec: float) -> list[str]:
    lines = ["(a) gentle relief, the paper's multibeam; fix_mode ping (reference) vs auto "
             f"(window_sec {window_sec:g} s)", _HEAD]
    base = PipelineConfig(range_sigma_from_intensity=True)
    for name, cfg, seed in gentle_missions(quick):
        s = sim.simulate(bmap, cfg, seed=seed)
        for mode in ("ping", "auto"):
            pc = replace(base, fix_mode=mode, window_sec=window_sec)
            t0 = time.perf_counter()
            res = run(bmap, s, pc)
            wall = time.perf_counter() - t0
            lines.append(_row(f"{name[:22]} {mode}", figures(res), _ms(res)))
            if mode == "auto":
                for kind in ("ping", "window"):
                    lines.append(_row(f"    of which {kind} fixes", figures(res, kind),
                                      _ms(res, kind)))
            lines.append(f"      ({wall:.0f} s wall for {len(res)} pings)")
            print(lines[-2 if mode == "ping" else -4], flush=True)
    return lines


# ----------------------------------------------------------------------------- (b)
def part_b(quick: bool) -> list[str]:
    from bathy_fix.core import terrain

    t = terrain.rough(seed=5, relief_m=3.0, extent=(1500.0, 1500.0))
    bmap = BathymetryMap.from_grid(t.x, t.y, t.z)
    lines = ["(b) DVL-only on rough relief (terrain.rough seed 5, 3 m RMS, 5 m grid): a Janus "
             "DVL's 4 beams at 30 deg as PointCloud2 detections, 1 % range noise, no separate "
             "altitude, config/dvl_only.yaml's settings with window_sec as shown; windows from "
             "window_sec on (full ones)", _HEAD]
    path = sim.straight_run((200.0, 300.0), (1300.0, 1200.0))
    duration = 100.0 if quick else 200.0
    for rate in (1.0, 5.0):
        for wsec in (10.0, 30.0, 60.0):
            cfg = sim.SimConfig(path=path, duration=duration,
                                sonar=sim.SonarModel(geometry="vectors",
                                                     beam_vectors=tuple(janus_beams().ravel()),
                                                     points=True, ping_rate=rate,
                                                     range_cv=0.01, outlier_fraction=0.0,
                                                     max_range=120.0))
            s = sim.simulate(bmap, cfg, seed=31)
            pc = PipelineConfig(range_cv=0.01, require_dvl=False, fix_mode="window",
                                window_sec=wsec, window_max_drift=2.0,
                                fix=replace(PipelineConfig().fix, min_beams=4))
            res = run(bmap, s, pc, points=True, altitude=False)
            res = [r for r in res if r[0].stamp >= wsec]       # full windows only
            lines.append(_row(f"{rate:g} Hz, window {wsec:g} s", figures(res), _ms(res)))
            print(lines[-1], flush=True)
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--part", choices=("a", "b", "all"), default="all")
    ap.add_argument("--quick", action="store_true", help="short missions (a smoke run)")
    ap.add_argument("--window-sec", type=float, default=60.0, help="(a)'s window_sec")
    args = ap.parse_args(argv)
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO,
                         capture_output=True, text=True).stdout.strip()
    lines = [f"bench/window_fixes.py --part {args.part}{' --quick' if args.quick else ''} at "
             f"{rev}"]
    print(lines[0])
    if args.part in ("a", "all"):
        bmap = BathymetryMap.from_file(REPO / "maps" / "demo_bay.tif")
        lines += part_a(bmap, args.quick, args.window_sec)
    if args.part in ("b", "all"):
        lines += part_b(args.quick)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
