"""``bathy_fix replay``: the fix node's pipeline and the EKF over a rosbag2.

::

    bathy_fix replay bags/demo --out demo_out [--params config/fix_node.yaml ...]

Several bags, a folder of bags, or ``--workers`` / ``--scheduler``: a batch
(:mod:`bathy_fix.cli.replay_fleet`).
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

__all__ = ["ARGUMENTS", "HELP", "run"]

HELP = ("run the fix node's pipeline and the EKF over a rosbag2; write OUT/bag, "
        "OUT/summary.json, OUT/report.png (several bags: OUT/<bag name>/ each, and "
        "OUT/fleet.csv)")

ARGUMENTS = [
    (("bag",), {"nargs": "+", "metavar": "BAG",
                "help": "rosbag2 directory (or .mcap / .db3 file); several, or a folder of "
                        "bags: a batch, each bag into OUT/<bag name>/, with OUT/fleet.csv, "
                        "OUT/fleet.json and OUT/fleet.png; a rerun skips the bags "
                        "already complete (--force: replays them again)"}),
    (("--out",), {"required": True, "help": "output directory"}),
    (("--params",), {"action": "append", "metavar": "YAML",
                     "help": "parameter YAML with a fix_node and / or an ekf_node "
                             "section (e.g. config/fix_node.yaml); repeat it to "
                             "layer files, later ones overriding earlier keys (as "
                             "--params-file)"}),
    (("--ekf-params",), {"help": "ekf_node parameter YAML (default: the ekf_node "
                                 "sections of --params, else defaults)"}),
    (("--map",), {"help": "map to use instead of the parameter map_path"}),
    (("--truth-topic",), {"default": "/ground_truth/odom",
                          "help": "ground-truth Odometry topic, %(default)s ('' = none)"}),
    (("--no-ekf",), {"action": "store_true", "help": "do not run the EKF"}),
    (("--no-report",), {"action": "store_true", "help": "do not draw report.png"}),
    (("--jobs", "-j"), {"type": int, "default": 0,
                        "help": "worker processes for the pings (default 0 = auto: "
                                "the idle CPUs, at most 4, for bags of 200 pings or "
                                "more; 1 = in process; at most the usable CPUs; a "
                                "closed loop always runs in process)"}),
    (("--force",), {"action": "store_true",
                    "help": "replace OUT/bag even if it is not an earlier replay's "
                            "output (an earlier replay's is always replaced, once the "
                            "new one is complete; an input under OUT/bag is refused)"}),
    (("--quiet",), {"action": "store_true", "help": "no progress bar"}),
    # a batch of bags (bathy_fix.cli.replay_fleet)
    (("--workers",), {"type": int, "default": None, "metavar": "N",
                      "help": "replay the bags on a Dask LocalCluster of N worker processes "
                              "(at most one per CPU), one bag per worker at a time; "
                              "default: one after the other in this process"}),
    (("--scheduler",), {"default": None, "metavar": "ADDRESS",
                        "help": "replay the bags on the Dask cluster of this scheduler "
                                "(tcp://host:8786); its workers must read the bags and the "
                                "map and write --out at the same paths"}),
    (("--scheduler-timeout",), {"type": float, "default": 10.0, "metavar": "S",
                                "help": "seconds to wait for the scheduler and a worker (10)"}),
]




def run(args: argparse.Namespace) -> int:
    """The ``replay`` command; returns the exit code (1 when an output could not be
    written, 2 for bad input or a map that does not cover the track, 128 + the signal's
    number when a signal interrupted it: 130 SIGINT, 143 SIGTERM)."""
    from .replay_fleet import fleet_mode, run_fleet

    if fleet_mode(args):
        return run_fleet(args)
    args.bag = args.bag[0]  # one bag, replayed as it always was

    from ..replay import ReplayOptions, replay
    from ..replay.outputs import ReplayOutputs
    from ..replay.summary import format_table, summarize

    out = Path(args.out)
    if args.jobs < 0:
        raise ValueError(f"--jobs must be >= 0, got {args.jobs}")
    # before any work: an input under what the replay replaces, an unwritable --out
    outputs = ReplayOutputs(out, replace_bag=args.force)
    outputs.check_input([args.bag, *(p for p in (args.map, args.ekf_params) if p),
                         *(args.params or [])])
    outputs.prepare(True, _is_replay_output)
    from .node_params import load_node_params

    paths, params, ekf = load_node_params(args)
    bmap = None
    if args.map:
        from ..core.bathymetry import BathymetryMap

        bmap = BathymetryMap.from_file(args.map)
    opts = ReplayOptions(params=params, ekf_params=ekf, ekf=not args.no_ekf,
                         params_files=tuple(paths),
                         ekf_params_files=(args.ekf_params,) if args.ekf_params else tuple(paths),
                         truth_topic=args.truth_topic, bmap=bmap, jobs=args.jobs,
                         progress=not args.quiet, write_report=not args.no_report,
                         replace_bag=args.force)
    data = replay(args.bag, out, opts)
    s = summarize(data)
    print(format_table(s))
    print("wrote " + ", ".join(data.written))
    if data.output_errors:
        for why in data.output_errors:
            print(f"bathy_fix replay: error: {why}", file=sys.stderr)
        return 1
    if data.interrupted:  # the shell's convention: 128 + the signal's number
        return 128 + int(getattr(signal, data.interrupted, signal.SIGINT))
    if s["pings"]["total"] and s["map_coverage"]["pings_off_map"] == s["pings"]["total"]:
        print(f"bathy_fix replay: error: the map {data.map_source} does not cover the track "
              "(every ping's INS position is off the map)", file=sys.stderr)
        return 2
    return 0


def _is_replay_output(path) -> bool:
    from ..replay import is_replay_output

    return is_replay_output(path)
