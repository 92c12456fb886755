"""Replay speed as a multiple of real time at a 10 Hz ping rate: open and closed loop, in
process, on two estimator threads and on worker processes, in one run.

Simulates a mission over maps/demo_bay.tif with the sonar at ``--ping-rate`` (10 Hz), writes
it as a bag, and replays it with ``bathy_fix.replay.replay`` (the fix node's pipeline plus
the EKF, output bag written, no report) in these cases:

* ``open loop``: the simulator's INS as the prior (15 m initial error, reported sigma 10 m
  growing by 1 % of distance): a search over +-3 sigma, about +-30 m, every ping;
* ``closed loop``: ``config/closed_loop.yaml`` (the prior from the EKF's output): once the
  filter has converged every fix is a local refinement;

each with ``jobs 1`` (in process, FixConfig ``threads`` 1), ``jobs 1, threads 2`` (the
estimator's batches and climbs on two threads) and ``jobs 2`` (two worker processes; a
closed loop always runs in process, so its ``jobs 2`` is the in-process replay again, run to
show it).  Then the estimator's profile on the open-loop pings (cProfile: the lattice search,
the refinement climbs, the polish step).

Each case prints: pings, the fixes' status counts (speed must not cost fixes) and whether
every ping's status and fix equal the ``jobs 1`` case's, wall time, real-time factor, the
speed-up over ``jobs 1`` of the same loop, pipeline ms per ping (p50 / p99), the time
outside the pipeline per ping (bag reading, message conversion, EKF, bag writing) and the
EKF's part of it, and the CPU seconds used (this process and its workers: CPU / wall below
the cores used means the cores were shared with other work).  With workers, each worker's
pings, busy and CPU seconds and when it was ready and done (after the launch).  The machine
is shared: compare the ratios of one run, not figures of different runs.

Run from the repository root:  .venv/bin/python bench/replay_speed.py [--duration 30]
[--region rough] [--no-profile]; prefix ``OMP_WAIT_POLICY=PASSIVE`` to have numba's OpenMP
threads sleep instead of spinning between parallel regions (it must be set before the
process starts them; the header says which).
"""

from __future__ import annotations

import argparse
import cProfile
import math
import os
import pstats
import resource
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

#: (case name, closed loop, jobs, estimator threads), in the order they run
CASES = (("open loop, jobs 1", False, 1, 1), ("open loop, jobs 1, threads 2", False, 1, 2),
         ("open loop, jobs 2", False, 2, 1), ("closed loop, jobs 1", True, 1, 1),
         ("closed loop, jobs 1, threads 2", True, 1, 2), ("closed loop, jobs 2", True, 2, 1))

HEADER = (f"{'case':<31} {'pings':>5} {'ok':>4} {'same':>4} {'wall s':>6} {'speed':>7} "
          f"{'vs j1':>5} {'p50 ms':>6} {'p99 ms':>6} {'out ms':>6} {'ekf ms':>6} {'cpu s':>6}"
          f"  statuses")


def _threading_layer() -> str:
    """numba's threading layer (after the warm-up has run its parallel kernels)."""
    import numba

    try:
        return numba.threading_layer()
    except ValueError:  # no parallel kernel has run
        return "not started"


def _cpu() -> float:
    """CPU seconds of this process and of its finished children (the workers)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _same(a: list, b: list) -> bool:
    """Every ping's status equal and every fix within 1e-6 m (the workers' outcomes equal
    the in-process pipeline's)."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if x.status != y.status or (x.fix is None) != (y.fix is None):
            return False
        if x.fix is not None and np.max(np.abs(x.fix.position - y.fix.position)) > 1e-6:
            return False
    return True


def run_case(name: str, closed: bool, jobs: int, threads: int, bag: Path, out: Path, bmap,
             reference: dict | None) -> dict:
    """Replay ``bag`` in one setting and print its row (module docstring)."""
    from bathy_fix.interfaces.params import fix_node as fp

    shutil.rmtree(out, ignore_errors=True)
    params = fp.load_params([str(CLOSED_LOOP_YAML)] if closed else [],
                            overrides={"threads": threads})
    load = os.getloadavg()[0]
    c0, t0 = _cpu(), time.perf_counter()
    data = replay(bag, out, ReplayOptions(params=params, bmap=bmap, jobs=jobs,
                                          progress=False, write_report=False))
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    s = summarize(data, bmap)
    lat = np.array([o.latency for o in data.outcomes if o.fix is not None])
    w = data.wall
    n = max(len(data.outcomes), 1)
    pipeline = w.get("pipeline", 0.0) if data.jobs == 1 else w.get("pings_parallel", 0.0)
    rtf = s["bag_duration_s"] / wall
    row = dict(case=name, closed=closed, jobs=data.jobs, threads=threads, wall=wall,
               rtf=rtf, pings=len(data.outcomes), ok=s["pings"]["ok"],
               statuses=dict(sorted(s["pings"]["by_status"].items())), load=load, cpu=cpu,
               outcomes=data.outcomes, workers=data.workers, loop=w.get("loop", 0.0),
               out_ms=(wall - pipeline) / n * 1e3, ekf_ms=w.get("ekf", 0.0) / n * 1e3,
               duration=s["bag_duration_s"])
    row["speedup"] = wall and (reference["wall"] / wall if reference else 1.0)
    same = "-" if reference is None else ("yes" if _same(reference["outcomes"],
                                                         data.outcomes) else "NO")
    others = ", ".join(f"{k} {v}" for k, v in row["statuses"].items() if k != "ok")
    p50 = np.median(lat) * 1e3 if lat.size else math.nan
    p99 = np.percentile(lat, 99) * 1e3 if lat.size else math.nan
    print(f"{name:<31} {row['pings']:5d} {row['ok']:4d} {same:>4} {wall:6.2f} {rtf:6.2f}x "
          f"{row['speedup']:5.2f} {p50:6.1f} {p99:6.1f} {row['out_ms']:6.2f} "
          f"{row['ekf_ms']:6.2f} {cpu:6.1f}  {others or '-'}  (load {load:.1f})", flush=True)
    for k, wk in enumerate(data.workers):
        print(f"    worker {k}: {wk['pings']} pings, busy {wk['busy_s']:.2f} s, CPU "
              f"{wk['cpu_s']:.2f} s, ready {wk['ready_s']:.2f} s, done {wk['done_s']:.2f} s "
              "after the launch", flush=True)
    return row


def report(rows: list[dict], rate: float) -> None:
    """The targets, the time outside the pipeline, and when processes beat threads."""
    by = {r["case"]: r for r in rows}
    for loop, target in (("open", 20.0), ("closed", 50.0)):
        best = max((r for r in rows if r["closed"] == (loop == "closed")),
                   key=lambda r: r["rtf"])
        print(f"{loop} loop: best {best['rtf']:.1f}x real time ({best['case']}); target "
              f"{target:g}x = {1e3 / (target * rate):.1f} ms per ping at {rate:g} Hz, "
              "all stages")
    for r in (by["open loop, jobs 1"], by["closed loop, jobs 1"]):
        print(f"outside the pipeline (read, convert, EKF, write), {r['case']}: "
              f"{r['out_ms']:.2f} ms per ping (EKF {r['ekf_ms']:.2f}) -> "
              f"{1e3 / rate / max(r['out_ms'], 1e-9):.0f}x real time on its own")
    j1, t2, j2 = (by[f"open loop, jobs {x}"] for x in ("1", "1, threads 2", "2"))
    start = max((wk["ready_s"] for wk in j2["workers"]), default=0.0)
    print(f"open loop: jobs 2 {j2['speedup']:.2f}x, threads 2 {t2['speedup']:.2f}x the "
          f"in-process speed; processes / threads {t2['wall'] / j2['wall']:.2f} "
          f"(load {j2['load']:.1f} / {t2['load']:.1f} before each)")
    per = {r["case"]: r["cpu"] / max(r["pings"], 1) * 1e3 for r in (j1, t2, j2)}
    print(f"open loop CPU per ping (this process and its workers): jobs 1 "
          f"{per[j1['case']]:.1f} ms, threads 2 {per[t2['case']]:.1f} ms "
          f"({per[t2['case']] / per[j1['case']]:.2f}x), jobs 2 {per[j2['case']]:.1f} ms "
          f"({per[j2['case']] / per[j1['case']]:.2f}x: start-up, each worker reads the whole "
          "bag, the main pass)")
    if j2["workers"]:  # what the workers' CPU seconds would take on idle cores
        idle = start + max(wk["cpu_s"] for wk in j2["workers"]) + j2["loop"]
        print(f"estimate on {len(j2['workers'])} idle cores (start-up + the busiest worker's "
              f"CPU s + the main pass): jobs 2 {idle:.1f} s = {j2['duration'] / idle:.1f}x "
              f"real time, against jobs 1's {j1['cpu']:.1f} CPU s = "
              f"{j1['duration'] / j1['cpu']:.1f}x")
    # wall = start-up + per mission second: processes win on missions longer than where the
    # two lines cross
    a = j1["wall"] / j1["duration"]
    b = (j2["wall"] - start) / j2["duration"]
    a2 = t2["wall"] / t2["duration"]
    if b < min(a, a2):
        print(f"workers ready after {start:.1f} s: jobs 2 beats jobs 1 on missions longer than "
              f"{start / (a - b):.0f} s and threads 2 beyond {start / max(a2 - b, 1e-9):.0f} s"
              " at this load")
    else:
        print(f"workers ready after {start:.1f} s: jobs 2 did not beat "
              f"{'threads 2' if a2 < a else 'jobs 1'} per mission second at this load "
              "(the other core was busy)")


#: the closed-loop replay's stages (overhead_breakdown): label -> (module, class, methods)
STAGES = {
    "estimate_fix (the fix itself)": ("bathy_fix.core.pipeline", None, ("estimate_fix",)),
    "sonar conversion, pipeline outside the fix": ("bathy_fix.replay.run", "ReplayRun",
                                                   ("_outcome",)),
    "EKF (EkfRunner)": ("bathy_fix.core.ekf_runner", "EkfRunner",
                        ("add_fix", "add_ins", "add_depth")),
    "writing (copy, fixes, odometry, close)": ("bathy_fix.bag.writer", "BagWriter",
                                               ("write_raw", "write_message", "write",
                                                "close")),
    "decoding (deserialize)": ("bathy_fix.bag.reader", "BagReader", ("deserialize",)),
    "conversion and dispatch (INS, DVL, truth, EKF I/O)": (
        "bathy_fix.replay.run", "ReplayRun",
        ("on_ins", "on_dvl", "on_imu", "on_truth", "on_ekf_ins", "_ekf_output", "_fuse")),
}


def overhead_breakdown(bag: Path, out: Path, bmap) -> None:
    """The closed-loop replay once more with a timer on each stage (STAGES; a stage's time
    excludes the stages it calls), per ping; what is left is the pass's own loop (reading,
    look-ahead, counting).  The timers add a little to each stage."""
    import importlib

    from bathy_fix.interfaces.params import fix_node as fp

    acc: dict[str, float] = {}
    stack: list[list] = []
    undo = []

    def timed(label, f):
        def g(*a, **k):
            stack.append([time.perf_counter(), 0.0])
            try:
                return f(*a, **k)
            finally:
                t0, inner = stack.pop()
                dt = time.perf_counter() - t0
                acc[label] = acc.get(label, 0.0) + dt - inner
                if stack:
                    stack[-1][1] += dt
        return g

    for label, (mod, cls, names) in STAGES.items():
        owner = importlib.import_module(mod)
        owner = getattr(owner, cls) if cls else owner
        for name in names:
            f = getattr(owner, name)
            undo.append((owner, name, f))
            setattr(owner, name, timed(label, f))
    try:
        shutil.rmtree(out, ignore_errors=True)
        t0 = time.perf_counter()
        data = replay(bag, out, ReplayOptions(params=fp.load_params([str(CLOSED_LOOP_YAML)]),
                                              bmap=bmap, progress=False, write_report=False))
        wall = time.perf_counter() - t0
    finally:
        for owner, name, f in undo:
            setattr(owner, name, f)
    n = max(len(data.outcomes), 1)
    print(f"\nclosed loop, jobs 1, per ping ({n} pings, {wall / n * 1e3:.2f} ms per ping "
          "with the timers):")
    for label, t in sorted(acc.items(), key=lambda kv: -kv[1]):
        print(f"  {label:<52} {t / n * 1e3:6.3f} ms")
    print(f"  {'the rest (reading, look-ahead, counting, set-up)':<52} "
          f"{(wall - sum(acc.values())) / n * 1e3:6.3f} ms")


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
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-profile", action="store_true")
    args = ap.parse_args(argv)

    bmap = BathymetryMap.from_file(ROOT / "maps" / "demo_bay.tif")
    tmp = Path(tempfile.mkdtemp(prefix="replay_speed_"))
    try:
        bag = tmp / "default"
        make_bag(bmap, bag, args.duration, args.ping_rate, args.region, sim.InsModel(),
                 args.seed)
        # warm the JIT caches (serial and threaded kernels, search and closed loop) so that
        # the first cases are not charged for compilation
        from bathy_fix.interfaces.params import fix_node as fp

        warm = tmp / "warm"
        make_bag(bmap, warm, 3.0, args.ping_rate, args.region, sim.InsModel(), args.seed)
        for files in ([], [str(CLOSED_LOOP_YAML)]):
            replay(warm, tmp / "warm_out", ReplayOptions(
                params=fp.load_params(files, overrides={"threads": 2}), bmap=bmap,
                progress=False, write_report=False))
        print(f"replay speed: {args.duration:g} s over the {args.region} region, "
              f"{args.ping_rate:g} Hz pings, {os.cpu_count()} CPUs "
              f"(load average {os.getloadavg()[0]:.1f}); numba threading layer "
              f"{_threading_layer()}, OMP_WAIT_POLICY "
              f"{os.environ.get('OMP_WAIT_POLICY', 'unset (spins)')}")
        print(HEADER)
        rows: list[dict] = []
        for name, closed, jobs, threads in CASES:
            ref = next((r for r in rows if r["closed"] == closed), None)
            rows.append(run_case(name, closed, jobs, threads, bag, tmp / f"o{len(rows)}",
                                 bmap, ref))
        print()
        report(rows, args.ping_rate)
        overhead_breakdown(bag, tmp / "breakdown", bmap)
        if not args.no_profile:
            profile_estimator(bag, bmap)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
