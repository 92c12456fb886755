"""``bathy_fix simulate``: a simulated mission over a map, written as a rosbag2.

::

    bathy_fix simulate --map maps/demo_bay.tif --duration 300 --seed 1 --out bags/demo
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..core.sensors import NOISE_MODELS

__all__ = ["ARGUMENTS", "HELP", "run"]

HELP = "simulate a mission over a map and write it as a rosbag2"

_ROUTES = ("auto", "demo", "lawnmower", "straight")


def _xy(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.replace(",", " ").split())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'X,Y' (map metres), got {text!r}") from None
    return x, y


ARGUMENTS = [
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
    (("--geometry",), {"choices": ("cone", "plane", "janus"), "default": "cone",
                       "help": "multibeam geometry (default cone); janus: the four beams of a "
                               "Janus DVL (30 deg from vertical, fore, aft, port, starboard) "
                               "as a 4-point PointCloud2 on /sonar/points, for "
                               "config/dvl_only.yaml"}),
    (("--range-cv",), {"type": float,
                       "help": "range noise coefficient of variation (default 0.05; janus "
                               "0.01)"}),
    (("--noise",), {"choices": NOISE_MODELS, "default": "gaussian",
                    "help": "range noise distribution (default gaussian)"}),
    (("--depth-topic",), {"default": "",
                          "help": "also write the depth sensor (map z as "
                                  "PoseWithCovarianceStamped) on this topic"}),
    (("--quiet",), {"action": "store_true", "help": "no progress bar"}),
]


def _sonar(args: argparse.Namespace):
    """The SonarModel of the arguments: a multibeam, or a Janus DVL's four beams."""
    from ..core import sim
    from ..core.sensors import janus_beams

    if args.range_cv is not None and not 0 <= args.range_cv < 1:
        raise ValueError(f"--range-cv must be in [0, 1), got {args.range_cv}")
    if args.geometry == "janus":
        return sim.SonarModel(geometry="vectors", beam_vectors=tuple(janus_beams().ravel()),
                              points=True, noise=args.noise, ping_rate=args.ping_rate,
                              range_cv=0.01 if args.range_cv is None else args.range_cv,
                              outlier_fraction=0.0, max_range=120.0)
    return sim.SonarModel(geometry=args.geometry, noise=args.noise, ping_rate=args.ping_rate,
                          range_cv=0.05 if args.range_cv is None else args.range_cv,
                          mount_rpy_deg=(0.0, 15.0, 0.0) if args.geometry == "plane"
                          else (0.0, 0.0, 0.0))


def run(args: argparse.Namespace) -> int:
    """The ``simulate`` command; returns the exit code."""
    import math

    from ..bag.writer import write_simulation
    from ..core import sim
    from ..core.bathymetry import BathymetryMap
    from ..core.terrain import DEMO_ORIGIN
    from ..errors import BagError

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
    sonar = _sonar(args)
    cfg = sim.SimConfig(path=path, duration=args.duration, speed=args.speed,
                        altitude=args.altitude, depth=args.depth, sonar=sonar)
    simulation = sim.simulate(bmap, cfg, seed=args.seed)
    topics = {"depth": args.depth_topic} if args.depth_topic else {}
    if args.geometry == "janus":
        topics["dvl"] = None   # a DVL's altitude is its beams': not a second measurement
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
