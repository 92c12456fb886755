"""``bathy_fix replay BAG [BAG ...] --out DIR``: a batch of bags (:mod:`bathy_fix.replay.fleet`).

::

    bathy_fix replay archive/ --out fleet_out                 # a folder of bags, in process
    bathy_fix replay a.mcap b/ c/ --out fleet_out --workers 2  # on a Dask LocalCluster
    bathy_fix replay archive/ --out fleet_out --scheduler tcp://host:8786

Several bags, a folder of bags, or ``--workers`` / ``--scheduler``: each bag is replayed as a
single replay would be into ``DIR/<bag name>/``, with the table ``DIR/fleet.csv`` /
``DIR/fleet.json`` and the figure ``DIR/fleet.png``; a progress bar counts the bags.  One bag
without ``--workers`` / ``--scheduler`` is a single replay (``DIR/bag``, ``DIR/summary.json``,
``DIR/report.png``: :mod:`bathy_fix.cli.replay`).

A rerun skips the bags whose outputs are complete with the same inputs and parameters, and
refuses (naming them) to overwrite those replayed with others, unless ``--force`` (which
replays every bag again).  A bag that fails is a ``failed`` row (exit code 1); the others go
on.  A scheduler that does not answer within ``--scheduler-timeout`` seconds is an error
(exit code 2) before anything is written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["fleet_mode", "run_fleet"]

def fleet_mode(args: argparse.Namespace) -> bool:
    """True when the command is a batch: several bags, a folder of bags (a folder that is not
    a bag and holds sub-folders or storage files), or a cluster."""
    from ..replay.fleet import folder_bags, is_bag_like

    bags = args.bag
    if len(bags) > 1 or args.workers is not None or args.scheduler is not None:
        return True
    p = Path(bags[0])
    return p.is_dir() and not is_bag_like(p) and bool(folder_bags(p, exclude=[args.out]))


def _settings(args: argparse.Namespace):
    """The FleetSettings of the arguments: parameters loaded and the map resolved here."""
    from ..errors import MapError
    from ..interfaces.params.map_path import resolve_map_path
    from ..replay.fleet import FleetSettings
    from .node_params import load_node_params

    paths, params, ekf = load_node_params(args)
    map_file = None
    if args.map:
        if not Path(args.map).is_file():
            raise MapError(f"--map {args.map!r} does not exist")
        map_file = str(Path(args.map).resolve())
    else:  # the workers find the map at the path resolved here, whatever their directory
        params = params.replace(map_path=str(resolve_map_path(params.map_path).resolve()))
    if args.jobs < 0:
        raise ValueError(f"--jobs must be >= 0, got {args.jobs}")
    return FleetSettings(params=params, ekf_params=ekf, map_file=map_file,
                         ekf=not args.no_ekf, truth_topic=args.truth_topic,
                         write_report=not args.no_report, jobs=args.jobs,
                         params_files=tuple(paths),
                         ekf_params_files=((args.ekf_params,) if args.ekf_params
                                           else tuple(paths)))


def run_fleet(args: argparse.Namespace) -> int:
    """The batch ``replay`` command; returns the exit code (0 all ok, 1 a bag failed or
    its map does not cover it, 2 bad arguments or no scheduler, 130 interrupted)."""
    from tqdm import tqdm

    from ..batch import choose_scheduler
    from ..replay.fleet import Fleet, find_bags, format_fleet, load_map

    sched, why = choose_scheduler(address=args.scheduler, workers=args.workers,
                                  connect_timeout=args.scheduler_timeout, what="the bags")
    settings = _settings(args)
    fleet = Fleet.plan(find_bags(args.bag, exclude=[args.out]), args.out, settings,
                       force=args.force)
    if why:
        print(f"replay: {why}", file=sys.stderr)
    if sched.address is None and sched.workers is None:
        load_map(settings)  # here, once: a map that does not load is one error, not N rows
    elif args.jobs > 1:
        print(f"replay: --jobs {args.jobs} ignored on a cluster: each bag is replayed in "
              "its worker's process", file=sys.stderr)
    done = sum(j.complete for j in fleet.jobs)
    if done:
        print(f"replay: {done} of {len(fleet.jobs)} bags are complete in {fleet.out} with "
              "the same inputs: skipped (--force replays them again)", file=sys.stderr)
    if done == len(fleet.jobs):
        from ..batch import Scheduler

        sched = Scheduler()  # nothing to replay: no cluster to start
    report = None
    with sched, tqdm(total=len(fleet.jobs), initial=done, unit=" bag", desc="replay",
                     disable=args.quiet, file=sys.stderr, mininterval=0.5,
                     dynamic_ncols=True) as bar:
        try:
            report = fleet.run(sched, progress=bar.update)
        except KeyboardInterrupt:
            pass
    rows = fleet.table()
    print(format_fleet(rows))
    outs = [fleet.out / "fleet.csv", fleet.out / "fleet.json"]
    try:
        outs.append(fleet.write_figure())
    except Exception as exc:  # noqa: BLE001 - the figure must not lose the table
        print(f"replay: fleet.png could not be drawn: {type(exc).__name__}: {exc}",
              file=sys.stderr)
    print("wrote " + ", ".join(map(str, outs)))
    if report is None:
        print("replay: interrupted; the finished bags are kept: rerun the same command to "
              "replay the rest", file=sys.stderr)
        return 130
    failed = [r["name"] for r in rows if r["outcome"] == "failed"]
    uncovered = [r["name"] for r in rows if r["outcome"] == "off_map"]
    if failed:
        print(f"replay: {len(failed)} of {len(rows)} bags failed {report.where}: "
              f"{', '.join(failed)} (errors in fleet.csv); rerun the same command to retry "
              "only them", file=sys.stderr)
    if uncovered:
        print(f"replay: the map {settings.map_path} does not cover the track of "
              f"{', '.join(uncovered)} (every ping's INS position is off the map)",
              file=sys.stderr)
    return 1 if failed or uncovered else 0
