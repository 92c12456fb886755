"""The ``simulate`` and ``replay`` subcommands of the ``bathy_fix`` command line.

Registered in :mod:`bathy_fix.cli` by importing this module; heavy imports happen inside the
handlers so that ``bathy_fix --help`` stays fast.

::

    bathy_fix simulate --map maps/demo_bay.tif --duration 300 --seed 1 --out bags/demo
    bathy_fix replay bags/demo --out demo_out [--params config/fix_node.yaml ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..cli import command
from ..errors import BagError

__all__: list[str] = []

_ROUTES = ("auto", "demo", "lawnmower", "straight")


def _xy(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.replace(",", " ").split())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'X,Y' (map metres), got {text!r}") from None
    return x, y


@command("simulate", help="simulate a mission over a map and write it as a rosbag2",
         arguments=[
             (("--map",), {"required": True, "help": "bathymetry map (GeoTIFF, ..., .npz)"}),
             (("--duration",), {"type": float, "required": True, "help": "seconds to simulate"}),
             (("--seed",), {"type": int, "default": 0, "help": "random seed (default 0)"}),
             (("--out",), {"required": True, "help": "bag directory to create"}),
             (("--storage",), {"choices": ("mcap", "sqlite3"), "default": "mcap",
                               "help": "rosbag2 storage (default mcap, zstd chunks)"}),
             (("--route",), {"choices": _ROUTES, "default": "auto",
                             "help": "track: demo (the demo map's 600 m run), lawnmower over "
                                     "the map, straight from --start along --heading; auto = "
                                     "demo on the demo map when it is long enough, else "
                                     "lawnmower"}),
             (("--start",), {"type": _xy, "help": "start X,Y for --route straight (map m)"}),
             (("--heading",), {"type": float, "default": 90.0,
                               "help": "grid bearing of a straight route (deg, default 90)"}),
             (("--speed",), {"type": float, "default": 1.5, "help": "m/s (default 1.5)"}),
             (("--altitude",), {"type": float, "default": 20.0,
                                "help": "m above the seafloor (default 20)"}),
             (("--depth",), {"type": float, "help": "fly at this depth (m) instead"}),
             (("--ping-rate",), {"type": float, "default": 2.0,
                                 "help": "sonar pings per second (default 2)"}),
             (("--geometry",), {"choices": ("cone", "plane"), "default": "cone",
                                "help": "multibeam geometry (default cone)"}),
             (("--noise",), {"choices": ("gaussian", "laplace"), "default": "gaussian",
                             "help": "range noise distribution (default gaussian)"}),
             (("--depth-topic",), {"default": "",
                                   "help": "also write the depth sensor (map z as "
                                           "PoseWithCovarianceStamped) on this topic"}),
             (("--quiet",), {"action": "store_true", "help": "no progress bar"}),
         ])
def _simulate(args: argparse.Namespace) -> int:
    import math

    from ..core import sim
    from ..core.bathymetry import BathymetryMap
    from ..core.terrain import DEMO_ORIGIN
    from .writer import write_simulation

    if not args.duration > 0:
        raise ValueError(f"--duration must be positive, got {args.duration}")
    out = Path(args.out)
    if out.exists():
        raise BagError(f"--out {out} exists already: remove it or choose another path")
    bmap = BathymetryMap.from_file(args.map)
    is_demo = (bmap.crs is not None and bmap.crs.to_epsg() == 32619
               and abs(bmap.x[0] - DEMO_ORIGIN[0]) < 1 and abs(bmap.y[0] - DEMO_ORIGIN[1]) < 1)
    route = args.route
    if route == "auto":  # the demo run while it is long enough, else a lawnmower
        fits = args.duration * args.speed <= sim.demo_path().length
        route = "demo" if is_demo and fits else "lawnmower"
    if route == "demo":
        path = sim.demo_path()
    elif route == "lawnmower":
        path = sim.map_lawnmower(bmap, args.duration, args.speed)
    else:
        if args.start is None:
            raise ValueError("--route straight needs --start X,Y")
        b = math.radians(args.heading)
        length = args.duration * args.speed + 1.0
        end = (args.start[0] + length * math.sin(b), args.start[1] + length * math.cos(b))
        path = sim.straight_run(args.start, end)
    sonar = sim.SonarModel(geometry=args.geometry, noise=args.noise, ping_rate=args.ping_rate,
                           mount_rpy_deg=(0.0, 15.0, 0.0) if args.geometry == "plane"
                           else (0.0, 0.0, 0.0))
    cfg = sim.SimConfig(path=path, duration=args.duration, speed=args.speed,
                        altitude=args.altitude, depth=args.depth, sonar=sonar)
    simulation = sim.simulate(bmap, cfg, seed=args.seed)
    topics = {"depth": args.depth_topic} if args.depth_topic else None
    counts = write_simulation(simulation, out, storage=args.storage, progress=not args.quiet,
                              topics=topics,
                              metadata={"bathy_fix.route": route,
                                        "bathy_fix.command": " ".join(sys.argv[1:])})
    size = sum(f.stat().st_size for f in out.iterdir())
    print(f"wrote {out} ({args.storage}, {size / 1e6:.2f} MB): "
          + ", ".join(f"{t} {n}" for t, n in counts.items()))
    print(f"  {args.duration:g} s at {args.speed:g} m/s, route {route} ({path.length:.0f} m "
          f"path), seed {args.seed}; INS heading bias "
          f"{math.degrees(simulation.heading_bias):+.2f} deg, velocity misalignment "
          f"{math.degrees(simulation.velocity_misalignment):+.2f} deg, scale "
          f"{simulation.velocity_scale:+.4f}, initial offset "
          f"{math.hypot(*simulation.initial_offset[:2]):.1f} m")
    return 0


@command("replay", help="run the fix node's pipeline and the EKF over a rosbag2; write "
                        "OUT/bag, OUT/summary.json, OUT/report.png",
         arguments=[
             (("bag",), {"help": "rosbag2 directory (or .mcap / .db3 file)"}),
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
                                   "help": "ground-truth Odometry topic ('' = none)"}),
             (("--no-ekf",), {"action": "store_true", "help": "do not run the EKF"}),
             (("--no-report",), {"action": "store_true", "help": "do not draw report.png"}),
             (("--jobs", "-j"), {"type": int, "default": 0,
                                 "help": "worker processes for the pings (default 0 = auto: "
                                         "the idle CPUs, at most 4, for bags of 200 pings or "
                                         "more; 1 = in process; a closed loop always runs in "
                                         "process)"}),
             (("--force",), {"action": "store_true",
                             "help": "replace OUT/bag even if it is not an earlier replay's "
                                     "output (an earlier replay's is always replaced)"}),
             (("--quiet",), {"action": "store_true", "help": "no progress bar"}),
         ])
def _replay(args: argparse.Namespace) -> int:
    import shutil

    from .. import ekf_params as ep
    from .. import params as fp
    from ..errors import ConfigError
    from ..paramtable import has_section
    from .replay import ReplayOptions, is_replay_output, replay
    from .summary import format_table, summarize

    out = Path(args.out)
    if (out / "bag").exists():
        # an earlier replay's output is replaced (make demo twice); anything else needs --force
        if not (args.force or is_replay_output(out / "bag")):
            raise BagError(f"{out / 'bag'} exists and is not a replay output: remove it, "
                           "choose another --out or pass --force")
        shutil.rmtree(out / "bag")
    paths = args.params or []
    for p in paths:
        if not (has_section(p, fp.NODE_NAME) or has_section(p, ep.NODE_NAME)):
            raise ConfigError(f"parameter file {p!r} has no '{fp.NODE_NAME}:', "
                              f"'{ep.NODE_NAME}:' or '/**:' section")
    params = fp.load_params(paths, missing_ok=True)
    ekf = (ep.load_params(args.ekf_params) if args.ekf_params
           else ep.load_params(paths, missing_ok=True))
    bmap = None
    if args.map:
        from ..core.bathymetry import BathymetryMap

        bmap = BathymetryMap.from_file(args.map)
    if args.jobs < 0:
        raise ValueError(f"--jobs must be >= 0, got {args.jobs}")
    opts = ReplayOptions(params=params, ekf_params=ekf, ekf=not args.no_ekf,
                         truth_topic=args.truth_topic, bmap=bmap, jobs=args.jobs,
                         progress=not args.quiet, write_report=not args.no_report)
    data = replay(args.bag, out, opts)
    s = summarize(data)
    print(format_table(s))
    outs = [str(out / "summary.json")]
    if (out / "report.png").exists() and not args.no_report:
        outs.append(str(out / "report.png"))
    if (out / "bag").exists():
        outs.append(str(out / "bag"))
    print("wrote " + ", ".join(outs))
    if s["pings"]["total"] and s["map_coverage"]["pings_off_map"] == s["pings"]["total"]:
        print(f"bathy_fix replay: error: the map {data.map_source} does not cover the track "
              "(every ping's INS position is off the map)", file=sys.stderr)
        return 2
    return 0
