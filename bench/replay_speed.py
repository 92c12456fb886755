"""Replay speed as a multiple of real time at a 10 Hz ping rate, and where the time goes.

Simulates a mission over maps/demo_bay.tif with the sonar at ``--ping-rate`` (10 Hz), writes
it as a bag, and replays it with ``bathy_fix.replay.replay`` (the fix node's pipeline plus
the EKF, output bag written, no report) in several settings:

* ``default``: the simulator's INS (15 m initial error, reported sigma 10 m growing by 1 % of
  distance): the search covers +-3 sigma, about +-30 m;
* ``good prior``: an INS that is 2 m off and says so (sigma 2 m): a small search region;
* ``jobs=N``: the default case with N worker processes;
* ``closed loop (prior from EKF)``: the default bag with fix_node's ``ins_topic`` set to the
  EKF's output (``/odometry/filtered``, attitude from ``/ins/imu``): once the filter has
  converged every fix is a local refinement instead of a +-30 m search;

then profiles the estimator on the same pings (cProfile) to split its time into the lattice
search, the refinement climbs (Levenberg-Marquardt), the polish step and the rest.

Target (issue 4): >= 50x real time.  Each case prints: pings, ok fixes, wall time, real-time
factor, pipeline ms per ping (p50 / p99), the time outside the pipeline (bag reading, message
conversion, EKF, bag writing), the EKF's share of it, ray casts and search candidates per ping
(counts: robust to a loaded machine), and the median horizontal fix and EKF errors.

Run from the repository root:  .venv/bin/python bench/replay_speed.py [--duration 30]
[--region rough]
"""

from __future__ import annotations

import argparse
import cProfile
import math
import os
import pstats
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bathy_fix.replay import ReplayOptions, replay  # noqa: E402
from bathy_fix.replay.summary import summarize  # noqa: E402
from bathy_fix.bag.writer import write_simulation  # noqa: E402
from bathy_fix.core import sim  # noqa: E402
from bathy_fix.core.bathymetry import BathymetryMap  # noqa: E402

REGIONS = {
    # start, end of a straight run (map m) at 1.5 m/s
    "rough": ((300480.0, 4597600.0), (300900.0, 4597600.0)),
    "demo": ((300570.0, 4597600.0), (299970.0, 4597600.0)),
    "flat": ((299000.0, 4597000.0), (299000.0, 4597800.0)),
}


def make_bag(bmap, out: Path, duration: float, rate: float, region: str, ins: sim.InsModel,
             seed: int) -> None:
    a, b = REGIONS[region]
    cfg = sim.SimConfig(path=sim.straight_run(a, b), duration=duration,
                        sonar=sim.SonarModel(ping_rate=rate), ins=ins)
    write_simulation(sim.simulate(bmap, cfg, seed=seed), out)


#: fix_node's closed-loop overrides, as shipped
#: (bathy_fix.interfaces.params.fix_node.check_closed_loop)
CLOSED_LOOP_YAML = ROOT / "config" / "closed_loop.yaml"


def run_case(name: str, bag: Path, out: Path, bmap, jobs: int = 1,
             params_file: Path | None = None) -> dict:
    from bathy_fix.interfaces.params import fix_node as fp

    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    data = replay(bag, out, ReplayOptions(params=fp.load_params(params_file), bmap=bmap,
                                          jobs=jobs, progress=False, write_report=False))
    wall = time.perf_counter() - t0
    s = summarize(data, bmap)
    lat = np.array([o.latency for o in data.outcomes if o.fix is not None])
    w = data.wall
    pipeline = w.get("pipeline", 0.0) if jobs == 1 else w.get("pings_parallel", 0.0)
    other = wall - pipeline
    dur = s["bag_duration_s"]
    fixes = [o.fix for o in data.outcomes if o.fix is not None]
    n = max(len(data.outcomes), 1)
    ekf_err = ((s.get("ekf") or {}).get("horizontal_error_m") or {}).get("median")
    row = dict(case=name, pings=len(data.outcomes), ok=s["pings"]["ok"], wall=wall,
               rtf=dur / wall, p50=np.median(lat) * 1e3 if lat.size else math.nan,
               p99=np.percentile(lat, 99) * 1e3 if lat.size else math.nan,
               pipeline=pipeline, other=other, ekf=w.get("ekf", 0.0),
               rays=sum(f.ray_casts for f in fixes) / n,
               cands=sum(f.candidates for f in fixes) / n,
               err=(s["fixes"].get("horizontal_error_m") or {}).get("median"), ekf_err=ekf_err)

    def r2(v):
        return "n/a" if v is None else f"{v:.2f}"

    print(f"{name:<30} {row['pings']:5d} {row['ok']:5d} {wall:7.1f} {row['rtf']:7.2f}x "
          f"{row['p50']:7.1f} {row['p99']:7.1f} {pipeline:8.1f} {other:7.1f} {row['ekf']:6.2f}"
          f" {row['rays']:8.0f} {row['cands']:6.0f}  {r2(row['err']):>5} {r2(ekf_err):>5}",
          flush=True)
    return row


def profile_estimator(bag: Path, bmap, n: int = 60) -> None:
    """cProfile of the pipeline on the first n pings: time by estimator stage."""
    from bathy_fix.interfaces import messages as msgconv
    from bathy_fix.interfaces.params import fix_node as fp
    from bathy_fix.bag.reader import BagReader
    from bathy_fix.core.pipeline import FixPipeline

    pipe = FixPipeline(bmap, fp.validate({}).pipeline_config())
    msgs = []
    with BagReader(bag) as r:
        for m in r.messages():
            if m.topic in ("/ins/odom", "/dvl/altitude", "/sonar/scan"):
                msgs.append((m.topic, BagReader.deserialize(m.data, m.msgtype)))
    prof = cProfile.Profile()
    k = 0
    t0 = time.perf_counter()
    for topic, msg in msgs:
        if topic == "/ins/odom":
            o = msgconv.odom_to_arrays(msg)
            pipe.add_ins(o.t, o.position, o.orientation, o.pose_covariance)
        elif topic == "/dvl/altitude":
            d = msgconv.range_to_altitude(msg)
            if d.status == "ok":
                pipe.add_dvl(d.t, d.altitude)
        else:
            s = msgconv.scan_to_arrays(msg)
            prof.enable()
            pipe.process_scan(s.t, s.ranges, s.angles)
            prof.disable()
            k += 1
            if k >= n:
                break
    total = time.perf_counter() - t0
    st = pstats.Stats(prof)
    by_name = {}
    for (fname, _line, func), (_cc, _nc, _tt, ct, _callers) in st.stats.items():
        if f"{os.sep}estimator{os.sep}" in fname or fname.endswith("pipeline.py"):
            by_name[func] = by_name.get(func, 0.0) + ct
    whole = by_name.get("process_scan", total)
    print(f"\nestimator profile over {k} pings ({whole / k * 1e3:.1f} ms per ping, cumulative "
          "time; stages nest, so shares do not sum to 100 %):")
    for func, label in (("estimate_fix", "estimate_fix (all)"), ("_search", "lattice search"),
                        ("_refine", "refinement climbs (LM)"),
                        ("_fit_outliers", "outlier refits (incl. climbs)"),
                        ("_polish", "polish (micro-lattice + re-climbs)"),
                        ("fisher_information", "Fisher information / CRLB"),
                        ("crlb", "CRLB skip test")):
        if func in by_name:
            print(f"  {label:<36} {by_name[func] / k * 1e3:7.1f} ms  "
                  f"{100 * by_name[func] / whole:5.1f} %")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="mission seconds (30)")
    ap.add_argument("--ping-rate", type=float, default=10.0, help="Hz (10)")
    ap.add_argument("--region", choices=sorted(REGIONS), default="rough")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="workers of the parallel case (CPU count)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-profile", action="store_true")
    args = ap.parse_args(argv)

    bmap = BathymetryMap.from_file(ROOT / "maps" / "demo_bay.tif")
    tmp = Path(tempfile.mkdtemp(prefix="replay_speed_"))
    try:
        bag = tmp / "default"
        make_bag(bmap, bag, args.duration, args.ping_rate, args.region, sim.InsModel(),
                 args.seed)
        good = tmp / "good"
        make_bag(bmap, good, args.duration, args.ping_rate, args.region,
                 sim.InsModel(initial_offset=2.0, initial_sigma=2.0, drift_fraction=0.002),
                 args.seed)
        # warm the JIT caches so that the first case is not charged for compilation
        warm = tmp / "warm"
        make_bag(bmap, warm, 3.0, args.ping_rate, args.region, sim.InsModel(), args.seed)
        replay(warm, tmp / "warm_out", ReplayOptions(bmap=bmap, progress=False,
                                                     write_report=False))
        print(f"replay speed: {args.duration:g} s over the {args.region} region, "
              f"{args.ping_rate:g} Hz pings, {os.cpu_count()} CPUs "
              f"(load average {os.getloadavg()[0]:.1f})")
        print(f"{'case':<30} {'pings':>5} {'ok':>5} {'wall s':>7} {'speed':>8} "
              f"{'p50 ms':>7} {'p99 ms':>7} {'pipe s':>8} {'other s':>7} {'ekf s':>6} "
              f"{'rays/pg':>8} {'cand/pg':>6}  {'fix m':>5} {'ekf m':>5}")
        rows = [run_case("default (INS 10 m)", bag, tmp / "o1", bmap),
                run_case("good prior (INS 2 m)", good, tmp / "o2", bmap)]
        if args.jobs > 1:
            rows.append(run_case(f"default, jobs={args.jobs}", bag, tmp / "o3", bmap,
                                 args.jobs))
        rows.append(run_case("closed loop (prior from EKF)", bag, tmp / "o4", bmap,
                             params_file=CLOSED_LOOP_YAML))
        best = max(r["rtf"] for r in rows)
        per_ping_budget = 1e3 / (50 * args.ping_rate)
        print(f"\nbest {best:.2f}x real time; target 50x needs <= {per_ping_budget:.1f} ms per "
              f"ping at {args.ping_rate:g} Hz (all stages)")
        for r in (rows[0], rows[-1]):
            other = r["other"] / max(r["pings"], 1) * 1e3
            print(f"outside the pipeline (read, convert, EKF, write), {r['case']}: "
                  f"{other:.2f} ms per ping (EKF {r['ekf'] / max(r['pings'], 1) * 1e3:.2f}) "
                  f"-> {1e3 / args.ping_rate / max(other, 1e-9):.0f}x real time on its own")
        print(f"closed loop / default: {rows[-1]['rays'] / max(rows[0]['rays'], 1):.2f} of the "
              f"ray casts, {rows[-1]['cands'] / max(rows[0]['cands'], 1):.3f} of the search "
              f"candidates, {rows[0]['wall'] / rows[-1]['wall']:.1f}x faster")
        if not args.no_profile:
            profile_estimator(bag, bmap)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
