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

#: Longest mission (s): a week, beyond any AUV's endurance (and some 2e7 messages).
MAX_DURATION = 7 * 86400.0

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
    (("--truth-resolution",), {"type": float, "metavar": "M",
                               "help": "draw the ranges from a seafloor finer than the map: "
                                       "nodes every M m, the map plus sub-grid relief "
                                       "(PSD ~ f^-(2H+2) below the map's Nyquist "
                                       "wavelength); default: the map itself"}),
    (("--truth-relief-rms",), {"type": float, "default": 0.2, "metavar": "M",
                               "help": "RMS of that sub-grid relief (m, default 0.2)"}),
    (("--truth-relief-hurst",), {"type": float, "default": 0.8, "metavar": "H",
                                 "help": "its Hurst exponent (default 0.8)"}),
    (("--range-scale",), {"type": float, "default": 1.0,
                          "help": "scale every sonar range (a sound-speed error: assumed / "
                                  "true sound speed; default 1)"}),
    (("--quiet",), {"action": "store_true", "help": "no progress bar"}),
]


#: Largest --speed (m/s) and --ping-rate (Hz): beyond any AUV and any multibeam (a ping
#: rate of 1e9 Hz had the simulator allocate 37 GB before it failed).
MAX_SPEED = 50.0
MAX_PING_RATE = 50.0


def _check_numbers(args: argparse.Namespace) -> None:
    """Every numeric option finite and in range, named as on the command line."""
    import math

    def need(ok: bool, option: str, rule: str, value) -> None:
        if not ok:
            raise ValueError(f"{option} must be {rule}, got {value:.6g}"
                             if isinstance(value, float) else f"{option} must be {rule}, got "
                             f"{value}")

    d = args.duration
    need(math.isfinite(d) and 0 < d <= MAX_DURATION, "--duration",
         f"in (0, {MAX_DURATION:.0f}] s (a week)", d)
    need(args.seed >= 0, "--seed", ">= 0 (numpy seeds are non-negative)", args.seed)
    need(math.isfinite(args.speed) and 0 < args.speed <= MAX_SPEED, "--speed",
         f"in (0, {MAX_SPEED:g}] m/s", args.speed)
    need(math.isfinite(args.ping_rate) and 0 < args.ping_rate <= MAX_PING_RATE, "--ping-rate",
         f"in (0, {MAX_PING_RATE:g}] Hz (no multibeam pings faster)", args.ping_rate)
    need(math.isfinite(args.altitude) and args.altitude > 0, "--altitude", "> 0 m",
         args.altitude)
    if args.depth is not None:
        need(math.isfinite(args.depth) and args.depth >= 0, "--depth", ">= 0 m", args.depth)
    need(math.isfinite(args.heading), "--heading", "finite (deg)", args.heading)
    if args.start is not None:
        need(all(math.isfinite(v) for v in args.start), "--start", "two finite numbers X,Y",
             f"{args.start[0]:.6g},{args.start[1]:.6g}")


def _sonar(args: argparse.Namespace):
    """The SonarModel of the arguments: a multibeam, or a Janus DVL's four beams."""
    from ..core import sim
    from ..core.sensors import janus_beams

    if args.range_cv is not None and not 0 <= args.range_cv < 1:
        raise ValueError(f"--range-cv must be in [0, 1), got {args.range_cv}")
    if args.geometry == "janus":
        return sim.SonarModel(geometry="vectors", beam_vectors=tuple(janus_beams().ravel()),
                              points=True, noise=args.noise, ping_rate=args.ping_rate,
                              range_scale=args.range_scale,
                              range_cv=0.01 if args.range_cv is None else args.range_cv,
                              outlier_fraction=0.0, max_range=120.0)
    return sim.SonarModel(geometry=args.geometry, noise=args.noise, ping_rate=args.ping_rate,
                          range_cv=0.05 if args.range_cv is None else args.range_cv,
                          mount_rpy_deg=(0.0, 15.0, 0.0) if args.geometry == "plane"
                          else (0.0, 0.0, 0.0), range_scale=args.range_scale)


def run(args: argparse.Namespace) -> int:
    """The ``simulate`` command; returns the exit code."""
    import math

    from ..bag.writer import write_simulation
    from ..core import sim
    from ..core.bathymetry import BathymetryMap
    from ..core.terrain import DEMO_ORIGIN
    from ..errors import BagError

    _check_numbers(args)
    out = Path(args.out)
    if out.exists():
        raise BagError(f"--out {out} exists already: remove it or choose another path")
    from ..replay.outputs import check_output_dir

    check_output_dir(out.parent if str(out.parent) else ".", "--out's folder")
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
                        altitude=args.altitude, depth=args.depth, sonar=sonar,
                        truth_resolution=args.truth_resolution,
                        truth_relief_rms=args.truth_relief_rms,
                        truth_relief_hurst=args.truth_relief_hurst)
    simulation = sim.simulate(bmap, cfg, seed=args.seed)
    topics = {"depth": args.depth_topic} if args.depth_topic else {}
    if args.geometry == "janus":
        topics["dvl"] = None   # a DVL's altitude is its beams': not a second measurement
    counts = _write_staged(out, lambda path: write_simulation(
        simulation, path, storage=args.storage, progress=not args.quiet, topics=topics,
        metadata={"bathy_fix.route": route, "bathy_fix.command": " ".join(sys.argv[1:])}))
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


def _write_staged(out: Path, write) -> dict:
    """``write(path)`` a bag into ``.OUT.partial/OUT`` beside ``out`` and move it to ``out``
    when it is complete: a full disk, a signal or an error leaves no half bag at ``out``
    (the staging folder is removed; a killed run leaves only the hidden one)."""
    import os
    import shutil

    stage = out.parent / f".{out.name}.partial"
    shutil.rmtree(stage, ignore_errors=True)
    try:
        counts = write(stage / out.name)
        os.replace(stage / out.name, out)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return counts
