"""``bathy_fix infomap``: fix-ability maps and route evaluation before the mission.

The computation is :mod:`bathy_fix.core.infomap` (pure) and the figures are
:mod:`bathy_fix.plots.infomap`; this module parses arguments, reads the map, the parameter
file and the waypoints, turns the fix node's parameters into the core's sensor model
(:func:`sensor_from_params`), shows a progress bar, and writes the files:

* lattice mode: ``DIR/infomap.tif``, a Cloud Optimized GeoTIFF (the map's CRS,
  pixel-is-area, pixel centres at the lattice positions; bands named in their descriptions,
  band 1 = predicted horizontal 1-sigma ``sqrt(Cxx + Cyy)`` in metres, NaN = unobservable),
  ``DIR/infomap.png`` (the bound over shaded relief, depth contours, the ``--worth-sigma``
  contour, log colour bar) and ``DIR/infomap.json`` (settings, timing, statistics, tiles);
* route mode (``--route waypoints.csv``): ``DIR/route.csv`` (one row per sample),
  ``DIR/route.png`` (the bound along track and a map view) and ``DIR/route.json``.

The lattice is computed in tiles of ``--tile`` x ``--tile`` positions, each from a window of
the map (:mod:`bathy_fix.cli.infomap_tiles`), so that memory follows the tile, not the map:
in this process by default, on a Dask LocalCluster of ``--workers N`` processes, or on the
cluster of the Dask scheduler at ``--scheduler ADDRESS`` (whose workers must read MAP at the
same path).  The GeoTIFF is the same bits whichever runs it.  A tile that fails is reported
(exit code 1) while the others are kept in ``DIR/infomap.tiles/``; rerunning the same
command computes only the missing tiles.  An output that would overwrite a finished one, or
an unfinished run made with other settings, is refused unless ``--force``.

Waypoint CSV: a header row naming the columns ``x, y`` (map-frame easting / northing in the
map's CRS, m) and optionally ``altitude`` (m above the seafloor; empty cells take
``--altitude``) and ``heading`` (deg clockwise from north, true unless the parameters say
``heading_reference: grid``; applies to the leg starting at that waypoint; an empty cell
takes ``--heading`` if given, else the leg direction).  Lines starting with ``#`` are skipped.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from ..core.sensors import PAPER_BEAM_SPACING_DEG, PAPER_N_BEAMS

__all__ = ["ARGUMENTS", "DEFAULT_MAX_SIGMA", "HELP", "ROUTE_COLUMNS", "above_datum_warning",
           "load_params", "read_waypoints", "run", "sensor_for", "sensor_from_params",
           "write_route_csv"]

HELP = "predicted fix quality (CRLB) over a map or along a route"

#: fix_node's default ``max_horizontal_sigma`` (m), what ``--max-sigma`` defaults to without
#: ``--params`` (written here so that ``--help`` imports no numpy; a test checks it).
DEFAULT_MAX_SIGMA = 2.0

#: --headings at most: one heading per degree.
MAX_HEADINGS = 360

ROUTE_COLUMNS = ("distance_m", "x", "y", "z", "altitude_m", "heading_deg", "sigma_h_m",
                 "cep90_m", "semi_major_m", "semi_minor_m", "orientation_deg", "sigma_z_m",
                 "n_rays", "worth_fixing")


def _heading_arg(text: str):
    if text.strip().lower() == "all":
        return "all"
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected degrees or 'all', got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"heading must be finite, got {text!r}")
    return v


ARGUMENTS = [
    (("map",), {"metavar": "MAP", "nargs": "?", "default": None,
                "help": "bathymetry map (GeoTIFF, BAG, netCDF, ASCII, XYZ, .npz); default the "
                        "map_path of --params"}),
    (("--altitude",), {"type": float, "metavar": "M",
                       "help": "vehicle altitude above the seafloor (m); in route mode the "
                               "default for waypoints without an altitude"}),
    (("--heading",), {"type": _heading_arg, "default": None, "metavar": "DEG|all",
                      "help": "vehicle heading (deg clockwise from north; true north unless "
                              "heading_reference is grid), or 'all': worst and mean over "
                              "--headings headings.  Lattice default 0; route default: along "
                              "each leg"}),
    (("--headings",), {"type": int, "default": 8, "metavar": "N",
                       "help": "number of evenly spaced headings for --heading all "
                               "(%(default)s)"}),
    (("--step",), {"type": int, "default": 1, "metavar": "CELLS",
                   "help": "lattice step in map nodes, %(default)s (1 = every node)"}),
    (("--params",), {"default": None, "metavar": "YAML",
                     "help": "fix_node parameter file (config/fix_node.yaml): sonar geometry, "
                             "mounts, noise, thresholds; default: the built-in defaults"}),
    (("--beams",), {"type": int, "default": PAPER_N_BEAMS, "metavar": "N",
                    "help": "sonar beams (LaserScan ranges per ping), %(default)s"}),
    (("--beam-spacing",), {"type": float, "default": PAPER_BEAM_SPACING_DEG, "metavar": "DEG",
                           "help": "angle between beams (deg), %(default)s: the fan is "
                                   "symmetric about the sonar x axis"}),
    (("--route",), {"default": None, "metavar": "CSV",
                    "help": "evaluate a route instead of the lattice: waypoints CSV with "
                            "columns x, y[, altitude][, heading]"}),
    (("--route-step",), {"type": float, "default": None, "metavar": "M",
                         "help": "route sample spacing (m); default the map node spacing"}),
    (("--window",), {"type": float, "default": None, "metavar": "SEC",
                     "help": "with --route: the bound of a window fix over the last SEC "
                             "seconds of track at each sample (fix_mode window: its pings "
                             "placed by the INS, the motion model from --params' window_* "
                             "keys), instead of one ping's; --speed and --ping-rate set the "
                             "pings"}),
    (("--speed",), {"type": float, "default": 1.5, "metavar": "M/S",
                    "help": "with --window: speed along the route (m/s, default 1.5)"}),
    (("--ping-rate",), {"type": float, "default": 2.0, "metavar": "HZ",
                        "help": "with --window: pings per second (default 2)"}),
    (("--worth-sigma",), {"type": float, "default": 3.0, "metavar": "M",
                          "help": "fixes are worth computing where the predicted horizontal "
                                  "1-sigma is at most this (m), %(default)s"}),
    (("--max-sigma",), {"type": float, "default": None, "metavar": "M",
                        "help": "unobservable above this 1-sigma semi-major axis (m); default "
                                "the max_horizontal_sigma of --params "
                                f"({DEFAULT_MAX_SIGMA:g} m with the built-in parameters)"}),
    (("--map-crs",), {"default": None, "metavar": "CRS",
                      "help": "CRS of a map file that has none (e.g. EPSG:32619)"}),
    (("--depth-positive",), {"action": "store_true",
                             "help": "the map stores depth (positive down)"}),
    (("--chunk-rays",), {"type": int, "default": 1_000_000, "metavar": "N",
                         "help": "rays per batched ray cast (memory bound), %(default)s"}),
    (("--tile",), {"type": int, "default": 256, "metavar": "N",
                   "help": "lattice positions a side per tile, a multiple of 16 "
                           "(%(default)s): the unit of work, of memory and of the GeoTIFF's "
                           "blocks"}),
    (("--workers",), {"type": int, "default": None, "metavar": "N",
                      "help": "compute the tiles on a Dask LocalCluster of N worker processes "
                              "(at most one per CPU); default: in this process"}),
    (("--scheduler",), {"default": None, "metavar": "ADDRESS",
                        "help": "compute the tiles on the Dask cluster of this scheduler "
                                "(tcp://host:8786); its workers must read MAP at the same "
                                "path"}),
    (("--scheduler-timeout",), {"type": float, "default": 10.0, "metavar": "S",
                                "help": "seconds to wait for the scheduler and a worker "
                                        "(%(default)s)"}),
    (("--force",), {"action": "store_true",
                    "help": "overwrite a finished output in --out, or discard an unfinished "
                            "run made there with other settings"}),
    (("--quiet",), {"action": "store_true", "help": "no progress bar"}),
    (("--out",), {"required": True, "metavar": "DIR", "help": "output directory"}),
]


# ----------------------------------------------------------------------------- inputs
def load_params(path: str | os.PathLike | None):
    """Validated fix_node parameters from ``path`` (None: the defaults)."""
    from ..interfaces.params.fix_node import load_params as _load

    return _load(path)


def sensor_from_params(params: Any, scan_angles=None):
    """The core SensorModel of the fix node's parameters
    (:func:`bathy_fix.interfaces.params.fix_node.sensor_from_params`; imported on call so
    that ``bathy_fix --help`` loads no numpy)."""
    from ..interfaces.params.fix_node import sensor_from_params as _sensor

    return _sensor(params, scan_angles)


def sensor_for(params, *, beams: int = PAPER_N_BEAMS,
               beam_spacing_deg: float = PAPER_BEAM_SPACING_DEG,
               max_sigma: float | None = None):
    """The core SensorModel for fix_node ``params`` and a symmetric fan of ``beams``."""
    import numpy as np

    from ..core.sensors import fan_angles

    if isinstance(beams, bool) or beams < 1:
        raise ValueError(f"--beams must be >= 1, got {beams}")
    if not (math.isfinite(beam_spacing_deg) and beam_spacing_deg >= 0):
        raise ValueError(f"--beam-spacing must be >= 0 (deg), got {beam_spacing_deg}")
    angles = fan_angles(beams, beam_spacing_deg)
    if np.any(np.abs(angles) >= np.pi):
        raise ValueError(f"{beams} beams at {beam_spacing_deg} deg span more than 360 deg")
    sensor = sensor_from_params(params, scan_angles=angles)
    if max_sigma is not None:
        from dataclasses import replace

        if not (math.isfinite(max_sigma) and max_sigma > 0):
            raise ValueError(f"--max-sigma must be > 0 (m), got {max_sigma}")
        sensor = replace(sensor, max_horizontal_sigma=float(max_sigma))
    return sensor


def read_waypoints(path: str | os.PathLike, default_altitude: float | None = None,
                   default_heading_deg: float | None = None):
    """Waypoints of a route CSV (module docstring).

    Returns
    -------
    xy : (W, 2) ndarray, m;  altitude : (W,) ndarray, m;  heading : (W,) ndarray, rad
    (NaN = along the leg)

    Raises
    ------
    ValueError naming the file and the row for a missing column, a bad number, a missing
    altitude without ``default_altitude``, or fewer than two waypoints.
    """
    import numpy as np

    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ValueError(f"route file {str(p)!r} cannot be read: {exc}") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ValueError(f"route file {str(p)!r} is empty")
    reader = csv.reader(lines)
    header = [h.strip().lower() for h in next(reader)]
    if "x" not in header or "y" not in header:
        raise ValueError(f"route file {str(p)!r}: the header must name columns x, y "
                         f"[, altitude][, heading]; got {header}")
    ix, iy = header.index("x"), header.index("y")
    ia = header.index("altitude") if "altitude" in header else None
    ih = header.index("heading") if "heading" in header else None
    xy, alt, hd = [], [], []

    def number(cells, i, row, name, default):
        cell = cells[i].strip() if i is not None and i < len(cells) else ""
        if cell == "":
            return default
        try:
            v = float(cell)
        except ValueError:
            raise ValueError(f"route file {str(p)!r} row {row}: {name} {cell!r} is not a "
                             "number") from None
        if not math.isfinite(v):
            raise ValueError(f"route file {str(p)!r} row {row}: {name} must be finite")
        return v

    for row, cells in enumerate(reader, start=2):
        x = number(cells, ix, row, "x", None)
        y = number(cells, iy, row, "y", None)
        if x is None or y is None:
            raise ValueError(f"route file {str(p)!r} row {row}: x and y are required")
        a = number(cells, ia, row, "altitude", default_altitude)
        if a is None:
            raise ValueError(f"route file {str(p)!r} row {row}: no altitude (give the column "
                             "or --altitude)")
        if not a > 0:
            raise ValueError(f"route file {str(p)!r} row {row}: altitude must be > 0, got {a}")
        h = number(cells, ih, row, "heading", default_heading_deg)
        xy.append((x, y))
        alt.append(a)
        hd.append(math.radians(h) if h is not None else math.nan)
    if len(xy) < 2:
        raise ValueError(f"route file {str(p)!r} needs at least two waypoints, has {len(xy)}")
    return np.array(xy, dtype=float), np.array(alt, dtype=float), np.array(hd, dtype=float)


# ----------------------------------------------------------------------------- run
def run(args: argparse.Namespace) -> int:
    """The ``infomap`` command (see :data:`ARGUMENTS`); returns the exit code."""
    import numpy as np

    from ..core.bathymetry import BathymetryMap

    if args.step < 1:
        raise ValueError(f"--step must be >= 1, got {args.step}")
    if not 1 <= args.headings <= MAX_HEADINGS:
        raise ValueError(f"--headings must be in 1..{MAX_HEADINGS} (one per degree: the "
                         f"bound changes little between closer headings, and each heading "
                         f"costs a whole lattice), got {args.headings}")
    if not (math.isfinite(args.worth_sigma) and args.worth_sigma > 0):
        raise ValueError(f"--worth-sigma must be > 0 (m), got {args.worth_sigma}")
    if args.altitude is not None and not (math.isfinite(args.altitude) and args.altitude > 0):
        raise ValueError(f"--altitude must be > 0 (m), got {args.altitude}")
    if args.chunk_rays < 1:
        raise ValueError(f"--chunk-rays must be >= 1, got {args.chunk_rays}")
    if args.tile < 16 or args.tile % 16:
        raise ValueError(f"--tile must be a multiple of 16 (GeoTIFF blocks), got {args.tile}")
    if args.scheduler is not None and args.workers is not None:
        raise ValueError("--scheduler and --workers exclude each other: the tiles run on the "
                         "scheduler's cluster or on a LocalCluster started here")
    if not (math.isfinite(args.scheduler_timeout) and args.scheduler_timeout > 0):
        raise ValueError(f"--scheduler-timeout must be > 0 (s), got {args.scheduler_timeout}")
    if args.window is not None and args.route is None:
        raise ValueError("--window is for --route (a window follows the track: give the "
                         "route, with the heading along each leg or the CSV's)")
    params = load_params(args.params)
    sensor = sensor_for(params, beams=args.beams, beam_spacing_deg=args.beam_spacing,
                        max_sigma=args.max_sigma)
    if args.map is None:
        if args.params is None:
            raise ValueError("give a MAP, or --params whose map_path names one")
        from ..interfaces.params.map_path import resolve_map_path

        args.map = str(resolve_map_path(params.map_path))
    crs = args.map_crs or params.map_crs or None
    depth = args.depth_positive or params.map_depth_positive
    from ..replay.outputs import check_output_dir

    out = check_output_dir(args.out)  # before the work: a file, /proc, a read-only folder
    _check_inputs_outside_outputs(args, out)
    if args.route is not None:
        if args.workers is not None or args.scheduler is not None:
            raise ValueError("--workers and --scheduler are for the lattice; a route is "
                             "evaluated in this process")
        bmap = params.with_map_uncertainty(
            BathymetryMap.from_file(args.map, crs=crs, depth_positive=depth), args.map)
        if (out / "route.json").exists() and not args.force:
            raise ValueError(f"{out / 'route.json'} is a finished route evaluation; pass "
                             "--force to overwrite it")
        return _run_route(args, bmap, sensor, out)
    if args.altitude is None:
        raise ValueError("--altitude is required (m above the seafloor)")
    if args.heading == "all":
        headings = np.arange(args.headings) * (2 * np.pi / args.headings)
    else:
        headings = np.array([math.radians(args.heading if args.heading is not None else 0.0)])
    if params.map_uncertainty_path:
        raise ValueError(f"map_uncertainty_path {params.map_uncertainty_path!r}: the tiled "
                         "fix-ability map takes the uniform map_sigma only; a --route takes "
                         "the per-cell uncertainty (or clear map_uncertainty_path)")
    from ..core.mapio import GridWindows

    path = os.path.abspath(args.map) if os.path.exists(args.map) else args.map
    grid = GridWindows(path, crs=crs, depth_positive=depth)
    if min(grid.shape) < 3:
        from ..errors import MapError

        raise MapError(f"map file {args.map!r}: {grid.shape[1]} x {grid.shape[0]} nodes; the "
                       "map's spline needs at least 3 x 3")
    return _run_lattice(args, grid, sensor, headings, out)


def _scheduler(args):
    """The :class:`bathy_fix.batch.Scheduler` of ``--workers`` / ``--scheduler``."""
    from ..batch import choose_scheduler

    sched, why = choose_scheduler(address=args.scheduler, workers=args.workers,
                                  connect_timeout=args.scheduler_timeout, what="the tiles")
    if why:
        print(f"infomap: {why}", file=sys.stderr)
    return sched


def _compute(args, grid, sensor, headings, tiles, store, sched):
    """Compute the missing tiles with a progress bar of tiles; (report, results) or None
    when interrupted."""
    from tqdm import tqdm

    from . import infomap_tiles as T

    have = sum(store.has(t.key) for t in tiles)
    if have:
        print(f"infomap: resuming: {have} of {len(tiles)} tiles are already in {store.root}",
              file=sys.stderr)
    with sched, tqdm(total=len(tiles), initial=have, unit=" tile", desc="infomap",
                     disable=args.quiet, file=sys.stderr, mininterval=0.5,
                     dynamic_ncols=True) as bar:
        try:
            return T.compute_tiles(store, grid, tiles, sched, altitude=args.altitude,
                                   headings=headings, sensor=sensor, step=args.step,
                                   chunk_rays=args.chunk_rays, progress=bar.update)
        except KeyboardInterrupt:
            return None


def _run_lattice(args, grid, sensor, headings, out: Path) -> int:
    from ..core.infomap import (ALL_HEADINGS_BANDS, SINGLE_HEADING_BANDS, band_descriptions,
                                lattice_axes, lattice_tiles)
    from . import infomap_tiles as T

    x, y = lattice_axes(grid, args.step)
    tiles = lattice_tiles((y.size, x.size), args.tile)
    fp = T.fingerprint(grid, sensor, altitude=args.altitude, headings=headings,
                       step=args.step, tile=args.tile)
    store = T.open_store(out, fp, force=args.force,
                         finished=("infomap.tif", "infomap.json", "infomap.png"))
    sched = _scheduler(args)
    try:
        report = _compute(args, grid, sensor, headings, tiles, store, sched)
    except ValueError:  # no scheduler: leave no empty store behind to block a changed rerun
        if not any(store.has(t.key) for t in tiles):
            store.remove()
        raise
    kept = sum(store.has(t.key) for t in tiles)
    if report is None:
        print(f"infomap: interrupted; {kept} of {len(tiles)} tiles are kept in {store.root}: "
              "rerun the same command to compute the rest", file=sys.stderr)
        return 130
    if report.failed:
        for f in report.failed:
            t = next(t for t in tiles if t.key == f.key)
            print(f"infomap: tile {f.key} (lattice rows {t.j0}:{t.j1}, columns {t.i0}:{t.i1}) "
                  f"failed: {f.error}: {f.message}", file=sys.stderr)
        print(f"infomap: {len(report.failed)} of {len(tiles)} tiles failed "
              f"{report.where}; the {kept} finished tiles are kept in {store.root}: rerun the "
              "same command to compute only the missing ones", file=sys.stderr)
        return 1
    names = SINGLE_HEADING_BANDS if headings.size == 1 else ALL_HEADINGS_BANDS
    descriptions = band_descriptions(names, headings.size)
    tif = out / "infomap.tif"
    T.write_tiles_geotiff(tif, store, tiles, x, y, grid.crs, descriptions,
                          _tags(args, sensor, headings), tile=args.tile)
    stats = _lattice_stats(args, grid, sensor, headings, x, y, tiles, store, report,
                           descriptions)
    png = out / "infomap.png"
    bmap, im = T.preview(grid, store, tiles, x, y, names, headings, args.altitude)
    from ..plots.infomap import plot_infomap

    heading_deg = stats["headings_deg"]
    plot_infomap(bmap, im, png, worth_sigma=args.worth_sigma,
                 vmax=sensor.max_horizontal_sigma, title=f"{Path(args.map).name}: altitude "
                 f"{args.altitude:g} m, " + ("heading " + f"{heading_deg[0]:g} deg"
                                             if headings.size == 1 else
                                             f"{headings.size} headings"))
    stats["files"] = [str(tif), str(png)]
    from ..replay.outputs import atomic_write_text

    atomic_write_text(out / "infomap.json", json.dumps(stats, indent=2) + "\n")
    store.remove()
    med = stats["sigma_h_percentiles_m"]["50"] if stats["sigma_h_percentiles_m"] else math.nan
    print(f"infomap: {x.size} x {y.size} positions x {headings.size} heading(s) in "
          f"{stats['elapsed_s']:.1f} s ({stats['position_headings_per_s']} /s); observable "
          f"{100 * stats['observable_fraction']:.1f} % of the map, median sigma_h {med:.2f} m, "
          f"worth fixing (<= {args.worth_sigma:g} m) {100 * stats['worth_fraction']:.1f} %")
    print(f"tiles: {len(tiles)} of {args.tile} x {args.tile} positions, "
          f"{len(report.completed)} computed {report.where}, {len(report.skipped)} kept from "
          f"an earlier run")
    print(f"wrote {tif}, {png}, {out / 'infomap.json'}")
    return 0


def _tags(args, sensor, headings) -> dict[str, str]:
    from .. import __version__

    return {
        "BATHY_FIX_PRODUCT": "infomap (predicted one-ping fix CRLB)",
        "BATHY_FIX_VERSION": __version__,
        "SOURCE_MAP": str(args.map),
        "ALTITUDE_M": f"{args.altitude:g}",
        "HEADINGS_DEG": " ".join(f"{round(math.degrees(h), 6):g}" for h in headings),
        "HEADING_REFERENCE": sensor.heading_reference,
        "LATTICE_STEP_NODES": str(args.step),
        "SENSOR": sensor.describe(),
        "UNOBSERVABLE": (f"semi-major 1-sigma > {sensor.max_horizontal_sigma:g} m or fewer "
                         f"than {sensor.min_rays} usable rays"),
    }


def _lattice_stats(args, grid, sensor, headings, x, y, tiles, store, report,
                   descriptions) -> dict[str, Any]:
    """infomap.json's figures, read back tile by tile (exact percentiles of float32 sigma_h
    as written)."""
    import numpy as np

    from . import infomap_tiles as T

    n_on, halos, reach = T.tile_counts(store, tiles)
    n_obs = n_worth = 0
    for t in tiles:
        sig = store.load(t.key)["bands"][0]
        ok = np.isfinite(sig)
        n_obs += int(np.count_nonzero(ok))
        n_worth += int(np.count_nonzero(ok & (np.nan_to_num(sig, nan=np.inf)
                                              <= args.worth_sigma)))

    def values():
        for t in tiles:
            sig = store.load(t.key)["bands"][0]
            yield sig[np.isfinite(sig)]

    qs = (5, 25, 50, 75, 95)
    pct = T.exact_percentiles(values, qs)
    done = {t.key: t for t in tiles}
    computed = sum(done[k].shape[0] * done[k].shape[1] for k in report.completed)
    el = report.elapsed
    return {
        "map": str(args.map), "crs": grid.crs.to_string() if grid.crs else None,
        "map_shape": list(grid.shape), "lattice_shape": [int(y.size), int(x.size)],
        "step": args.step, "altitude_m": args.altitude,
        "headings_deg": [round(math.degrees(h), 6) for h in headings],
        "sensor": sensor.describe(), "params": args.params,
        "max_horizontal_sigma_m": sensor.max_horizontal_sigma, "min_rays": sensor.min_rays,
        "worth_sigma_m": args.worth_sigma, "bands": list(descriptions),
        "positions": int(x.size * y.size), "positions_on_map": n_on,
        "elapsed_s": round(el, 3),
        "position_headings_per_s": (round(computed * headings.size / el, 1)
                                    if el > 0 and computed else None),
        "observable_fraction": round(n_obs / max(n_on, 1), 4),
        "worth_fraction": round(n_worth / max(n_on, 1), 4),
        "sigma_h_percentiles_m": ({str(q): round(float(v), 4) for q, v in zip(qs, pct)}
                                  if pct is not None else None),
        "tiles": {"size": args.tile, "count": len(tiles),
                  "computed": len(report.completed), "kept_from_earlier_run":
                  len(report.skipped), "halo_nodes": [int(halos.min()), int(halos.max())],
                  "footprint_m": [round(float(reach.min()), 2), round(float(reach.max()), 2)]},
        "scheduler": report.where,
        "complete": True,
    }


def _run_route(args, bmap, sensor, out: Path) -> int:
    import numpy as np

    from ..core.infomap import evaluate_route
    from ..plots.infomap import plot_route

    if args.heading == "all":
        raise ValueError("--heading all is for the lattice; a route has one heading per leg "
                         "(the leg direction by default, or the CSV heading column)")
    xy, alt, hd = read_waypoints(args.route, args.altitude, args.heading)
    spacing = args.route_step if args.route_step is not None else min(bmap.spacing)
    if not (math.isfinite(spacing) and spacing > 0):
        raise ValueError(f"--route-step must be > 0 (m), got {spacing}")
    length = float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))
    if length / spacing > MAX_ROUTE_SAMPLES:
        raise ValueError(f"--route-step {spacing:g} m gives {length / spacing:.3g} samples along "
                         f"the {length:.0f} m route, more than {MAX_ROUTE_SAMPLES:,}: choose a "
                         "larger step")
    t0 = time.perf_counter()
    rb = evaluate_route(bmap, xy, alt, spacing=spacing, headings=hd, sensor=sensor,
                        worth_sigma=args.worth_sigma, chunk_rays=args.chunk_rays)
    if args.window is not None:
        rb = _window_route(args, bmap, sensor, rb)
    elapsed = time.perf_counter() - t0
    _check_route_on_map(args, bmap, rb)
    from ..replay.outputs import atomic_path

    warning = above_datum_warning(rb)
    if warning:
        print(f"bathy_fix infomap: warning: {warning}", file=sys.stderr)
    csv_path = out / "route.csv"
    with atomic_path(csv_path) as tmp:
        write_route_csv(rb, tmp)
    png = out / "route.png"
    with atomic_path(png) as tmp:
        plot_route(bmap, rb, xy, tmp, vmax=sensor.max_horizontal_sigma,
                   title=f"{Path(args.route).name} on {Path(args.map).name}")
    length = float(rb.distance[-1])
    n = rb.distance.size
    worth = rb.worth_fixing
    # along-track length worth fixing: each sample stands for half its neighbour gaps
    # (the first and the last stand for half a gap: the weights sum to the route's length)
    w = np.zeros(n) if n > 1 else np.ones(1)
    if n > 1:
        gaps = np.diff(rb.distance)
        w[:-1] += 0.5 * gaps
        w[1:] += 0.5 * gaps
    worth_len = float(np.sum(w[worth]))
    obs = np.isfinite(rb.sigma_h)
    stats = {
        "map": str(args.map), "route": str(args.route), "waypoints": int(xy.shape[0]),
        "length_m": round(length, 3), "samples": int(n), "spacing_m": spacing,
        "sensor": sensor.describe(), "params": args.params,
        "worth_sigma_m": args.worth_sigma, "worth_length_m": round(worth_len, 3),
        "worth_fraction": round(worth_len / length, 4) if length > 0 else 0.0,
        "observable_samples": int(np.count_nonzero(obs)),
        "median_sigma_h_m": round(float(np.median(rb.sigma_h[obs])), 4) if obs.any() else None,
        "samples_above_datum": int(np.count_nonzero(rb.z > 0.0)), "warning": warning,
        "elapsed_s": round(elapsed, 3), "files": [str(csv_path), str(png)],
    }
    from ..replay.outputs import atomic_write_text

    atomic_write_text(out / "route.json", json.dumps(stats, indent=2) + "\n")
    print(f"route: {length:.0f} m, {n} samples every {spacing:g} m; worth fixing "
          f"(sigma_h <= {args.worth_sigma:g} m) along {worth_len:.0f} m "
          f"({100 * stats['worth_fraction']:.1f} %); observable at {stats['observable_samples']}"
          f" samples")
    print(f"wrote {csv_path}, {png}, {out / 'route.json'}")
    return 0


def _window_route(args, bmap, sensor, rb):
    """The route's bounds as window fixes (``--window``): at each sample, the pings of the
    last ``--window`` seconds at ``--speed`` and ``--ping-rate`` back along the route."""
    import numpy as np

    from ..core.infomap import Bounds, positions_at_altitude, summarize
    from ..core.window import predicted_window_bound

    for name in ("window", "speed", "ping_rate"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {v}")
    params = load_params(args.params)
    model = params.pipeline_config().motion_model
    k = int(args.window * args.ping_rate) + 1
    lag = np.arange(k - 1, -1, -1) / args.ping_rate                 # s before the sample
    cov = np.full((rb.distance.size, 3, 3), np.nan)
    n = np.zeros(rb.distance.size, dtype=np.int64)
    for i, d in enumerate(rb.distance):
        back = d - args.speed * lag
        back = back[back >= 0.0]
        x, y = np.interp(back, rb.distance, rb.x), np.interp(back, rb.distance, rb.y)
        pos = positions_at_altitude(bmap, x, y, np.interp(back, rb.distance, rb.altitude))
        hd = np.interp(back, rb.distance, np.unwrap(rb.heading))
        if not np.all(np.isfinite(pos[-1])):
            continue
        cov[i], n[i] = predicted_window_bound(bmap, pos, hd, -lag[-back.size:], sensor, model)
    s = summarize(Bounds(cov, n), sensor)
    worth = s["observable"] & (s["sigma_h"] <= args.worth_sigma)
    return rb._replace(sigma_h=s["sigma_h"], cep90=s["cep90"], semi_major=s["semi_major"],
                       semi_minor=s["semi_minor"], orientation=s["orientation"],
                       sigma_z=s["sigma_z"], n_rays=n, worth_fixing=worth)


#: Samples a route evaluation may have (a --route-step of 1e-9 m asked for 3.6 TB).
MAX_ROUTE_SAMPLES = 1_000_000

#: the files infomap writes into --out
OUTPUT_FILES = ("infomap.tif", "infomap.png", "infomap.json", "route.csv", "route.png",
                "route.json")


def _check_inputs_outside_outputs(args, out: Path) -> None:
    """Refuse a map, route or parameter file that is one of the files written into --out
    (waypoints kept as OUT/route.csv would be overwritten by the evaluation)."""
    written = {(out / f).resolve(): f for f in OUTPUT_FILES}
    for option, path in (("MAP", args.map), ("--route", args.route), ("--params", args.params)):
        if path and Path(path).resolve() in written:
            raise ValueError(f"{option} {path} is the {written[Path(path).resolve()]} this "
                             "command writes into --out: rename it or choose another --out")


def _check_route_on_map(args, bmap, rb) -> None:
    """A route entirely off the map is an error (exit 2: there is nothing to evaluate); one
    partly off it, a warning on stderr with the share off the map."""
    import numpy as np

    on = bmap.contains(rb.x, rb.y)
    b = bmap.bounds
    where = (f"the map {args.map} spans x {b[0]:.0f}..{b[2]:.0f}, y {b[1]:.0f}..{b[3]:.0f}; "
             f"the route x {rb.x.min():.0f}..{rb.x.max():.0f}, y {rb.y.min():.0f}.."
             f"{rb.y.max():.0f}")
    if not on.any():
        from ..errors import MapError

        raise MapError(f"route {args.route}: every sample is off the map ({where}; are the "
                       "waypoints in the map's CRS?)")
    if not on.all():
        print(f"bathy_fix infomap: warning: {np.mean(~on):.0%} of the route's samples are off "
              f"the map ({where})", file=sys.stderr)
def above_datum_warning(rb) -> str | None:
    """What is wrong with a route whose vehicle would leave the water: the samples where its
    depth z (seafloor + altitude) is above the vertical datum (z > 0), or where the seafloor
    itself is (land); None when there are none.  NaN samples (off the map) do not count."""
    import numpy as np

    z = np.asarray(rb.z, dtype=float)
    up = z > 0.0
    if not up.any():
        return None
    land = (z - np.asarray(rb.altitude, dtype=float)) > 0.0
    first = float(np.asarray(rb.distance)[np.argmax(up)])
    return (f"the route puts the vehicle above the vertical datum (z > 0 m, out of the "
            f"water) at {int(up.sum())} of {z.size} samples, first {first:.0f} m along track, "
            f"up to z = {float(np.nanmax(z)):.1f} m"
            + (f"; the seafloor itself is above the datum at {int(land.sum())} of them"
               if land.any() else "")
            + ": the altitude there exceeds the water depth; lower --altitude or the CSV's "
            "altitude, or move the route to deeper water")


# ----------------------------------------------------------------------------- outputs
def write_route_csv(rb, path: str | os.PathLike) -> None:
    """One row per route sample, columns :data:`ROUTE_COLUMNS` (NaN as ``nan``)."""
    import numpy as np

    cols = [rb.distance, rb.x, rb.y, rb.z, rb.altitude, np.degrees(rb.heading), rb.sigma_h,
            rb.cep90, rb.semi_major, rb.semi_minor, rb.orientation, rb.sigma_z]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(ROUTE_COLUMNS)
        for i in range(rb.distance.size):
            w.writerow([f"{c[i]:.3f}" if np.isfinite(c[i]) else "nan" for c in cols]
                       + [int(rb.n_rays[i]), int(bool(rb.worth_fixing[i]))])
