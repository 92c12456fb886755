"""Benchmark: a batch of short bags replayed in process against a LocalCluster (issue 21).

``--bags`` missions of ``--duration`` s (``bathy_fix simulate``'s demo route over
``maps/demo_bay.tif``, seeds 1, 2, ...) are written to a temporary folder, then replayed as
``bathy_fix replay FOLDER --out DIR [--workers N]`` does (:class:`bathy_fix.replay.fleet.Fleet`,
reports drawn), each measurement in a fresh process so that each pays its own imports and
compiled-kernel loads, alternating the modes ``--rounds`` times:

* *command*: the wall time of the whole process (what a user waits for), as timed here;
* *batch*: the wall time of the batch itself (:meth:`Fleet.run`), cluster start excluded;
* *start*: the LocalCluster's start (0 in process);
* *CPU*: the CPU seconds of the replaying processes (this one, or the workers) during the
  batch, per bag: unlike the wall times, the machine's other load does not inflate it.

The ratio is in process / workers for the command's wall (>1: the cluster is faster).  Run:
``.venv/bin/python bench/fleet_replay.py [--bags 4] [--duration 30] [--workers 2]
[--rounds 3]``.  Not part of the test run; the load average is printed before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def _one(folder: str, out: str, workers: int) -> dict:
    """One measurement (in this process): the batch of ``folder`` into ``out``."""
    import psutil

    from bathy_fix.batch import Scheduler, local_worker_env
    from bathy_fix.interfaces.params import ekf_node as ep
    from bathy_fix.interfaces.params import fix_node as fp
    from bathy_fix.replay.fleet import Fleet, FleetSettings, find_bags

    settings = FleetSettings(params=fp.validate({}), ekf_params=ep.validate({}),
                             map_file=str(REPO / "maps" / "demo_bay.tif"), jobs=1)
    fleet = Fleet.plan(find_bags([folder]), out, settings, force=True)
    sched = (Scheduler(workers=workers, worker_env=local_worker_env(workers),
                       connect_timeout=120) if workers else Scheduler())
    t0 = time.perf_counter()
    with sched:
        start = time.perf_counter() - t0
        procs = ([psutil.Process(p) for p in sched.client.run(os.getpid).values()]
                 if workers else [psutil.Process()])
        cpu0 = sum(sum(p.cpu_times()[:2]) for p in procs)
        report = fleet.run(sched)
        cpu = sum(sum(p.cpu_times()[:2]) for p in procs) - cpu0
    assert report.ok, report.failed
    rows = fleet.table()
    return {"workers": workers, "where": report.where, "bags": len(rows),
            "pings": sum(r["pings_total"] for r in rows),
            "pings_ok": sum(r["pings_ok"] for r in rows), "start_s": round(start, 2),
            "batch_s": round(report.elapsed, 2), "cpu_s_per_bag": round(cpu / len(rows), 2),
            "bag_wall_s": [round(r["wall_s"], 2) for r in rows]}


def _bags(folder: Path, n: int, duration: float) -> None:
    for k in range(1, n + 1):
        subprocess.run([sys.executable, "-m", "bathy_fix", "simulate", "--map",
                        str(REPO / "maps" / "demo_bay.tif"), "--duration", str(duration),
                        "--seed", str(k), "--out", str(folder / f"m{k}"), "--quiet"],
                       check=True, capture_output=True, cwd=REPO)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bags", type=int, default=4)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--one", nargs=3, metavar=("FOLDER", "OUT", "WORKERS"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(_one(args.one[0], args.one[1], int(args.one[2]))))
        return
    print(f"# load average before: {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory(prefix="fleet_bench_") as tmp:
        folder = Path(tmp) / "bags"
        _bags(folder, args.bags, args.duration)
        print(f"fleet replay: {args.bags} bags of {args.duration:g} s, in process vs a "
              f"LocalCluster of {args.workers} workers, {args.rounds} rounds")
        print(f"{'round':>5} {'mode':<12} {'command s':>9} {'start s':>7} {'batch s':>7} "
              f"{'CPU s/bag':>9} {'pings ok':>9} {'load':>5}")
        walls: dict[int, list[float]] = {0: [], args.workers: []}
        for r in range(1, args.rounds + 1):
            for w in (0, args.workers):
                load = os.getloadavg()[0]
                t0 = time.perf_counter()
                proc = subprocess.run([sys.executable, __file__, "--one", str(folder),
                                       str(Path(tmp) / f"out{w}"), str(w)], check=True,
                                      capture_output=True, text=True, cwd=REPO)
                wall = time.perf_counter() - t0
                d = json.loads(proc.stdout.strip().splitlines()[-1])
                walls[w].append(wall)
                mode = "in process" if not w else f"{w} workers"
                print(f"{r:>5} {mode:<12} {wall:>9.1f} {d['start_s']:>7.1f} "
                      f"{d['batch_s']:>7.1f} {d['cpu_s_per_bag']:>9.2f} "
                      f"{d['pings_ok']:>4}/{d['pings']:<4} {load:>5.2f}")
        here, there = statistics.median(walls[0]), statistics.median(walls[args.workers])
        print(f"median command wall: in process {here:.1f} s, {args.workers} workers "
              f"{there:.1f} s: ratio {here / there:.2f}")
    print(f"# load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
