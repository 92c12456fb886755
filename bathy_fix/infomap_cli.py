"""``bathy_fix infomap``: fix-ability maps and route evaluation before the mission.

The computation is :mod:`bathy_fix.core.infomap` (pure); this module parses arguments, reads
the map, the parameter file and the waypoints, shows a progress bar, and writes the files:

* lattice mode: ``DIR/infomap.tif`` (the map's CRS, pixel-is-area, pixel centres at the
  lattice positions; bands named in their descriptions, band 1 = predicted horizontal 1-sigma
  ``sqrt(Cxx + Cyy)`` in metres, NaN = unobservable), ``DIR/infomap.png`` (the bound over
  shaded relief, depth contours, the ``--worth-sigma`` contour, log colour bar) and
  ``DIR/infomap.json`` (settings, timing, statistics);
* route mode (``--route waypoints.csv``): ``DIR/route.csv`` (one row per sample),
  ``DIR/route.png`` (the bound along track and a map view) and ``DIR/route.json``.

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

from bathy_fix.cli import command

__all__ = ["ARGUMENTS", "load_params", "read_waypoints", "run_infomap", "sensor_for",
           "plot_infomap", "plot_route", "write_route_csv"]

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
                       "help": "number of evenly spaced headings for --heading all (8)"}),
    (("--step",), {"type": int, "default": 1, "metavar": "CELLS",
                   "help": "lattice step in map nodes (1 = every node)"}),
    (("--params",), {"default": None, "metavar": "YAML",
                     "help": "fix_node parameter file (config/fix_node.yaml): sonar geometry, "
                             "mounts, noise, thresholds; default: the built-in defaults"}),
    (("--beams",), {"type": int, "default": 48, "metavar": "N",
                    "help": "sonar beams (LaserScan ranges per ping), 48"}),
    (("--beam-spacing",), {"type": float, "default": 2.5, "metavar": "DEG",
                           "help": "angle between beams (deg), 2.5: the fan is symmetric "
                                   "about the sonar x axis"}),
    (("--route",), {"default": None, "metavar": "CSV",
                    "help": "evaluate a route instead of the lattice: waypoints CSV with "
                            "columns x, y[, altitude][, heading]"}),
    (("--route-step",), {"type": float, "default": None, "metavar": "M",
                         "help": "route sample spacing (m); default the map node spacing"}),
    (("--worth-sigma",), {"type": float, "default": 3.0, "metavar": "M",
                          "help": "fixes are worth computing where the predicted horizontal "
                                  "1-sigma is at most this (m), 3"}),
    (("--max-sigma",), {"type": float, "default": None, "metavar": "M",
                        "help": "unobservable above this 1-sigma semi-major axis (m); default "
                                "max_horizontal_sigma of the parameters (10)"}),
    (("--map-crs",), {"default": None, "metavar": "CRS",
                      "help": "CRS of a map file that has none (e.g. EPSG:32619)"}),
    (("--depth-positive",), {"action": "store_true",
                             "help": "the map stores depth (positive down)"}),
    (("--chunk-rays",), {"type": int, "default": 1_000_000, "metavar": "N",
                         "help": "rays per batched ray cast (memory bound), 1000000"}),
    (("--quiet",), {"action": "store_true", "help": "no progress bar"}),
    (("--out",), {"required": True, "metavar": "DIR", "help": "output directory"}),
]


@command("infomap", help="predicted fix quality (CRLB) over a map or along a route",
         arguments=ARGUMENTS)
def _infomap(args: argparse.Namespace) -> int:
    return run_infomap(args)


# ----------------------------------------------------------------------------- inputs
def load_params(path: str | os.PathLike | None):
    """Validated fix_node parameters from ``path`` (None: the defaults)."""
    from bathy_fix.params import load_params as _load

    return _load(path)


def sensor_for(params, *, beams: int = 48, beam_spacing_deg: float = 2.5,
               max_sigma: float | None = None):
    """The core SensorModel for fix_node ``params`` and a symmetric fan of ``beams``."""
    import numpy as np

    from bathy_fix.core.infomap import sensor_from_params

    if isinstance(beams, bool) or beams < 1:
        raise ValueError(f"--beams must be >= 1, got {beams}")
    if not (math.isfinite(beam_spacing_deg) and beam_spacing_deg >= 0):
        raise ValueError(f"--beam-spacing must be >= 0 (deg), got {beam_spacing_deg}")
    angles = np.radians((0.5 * (beams - 1) - np.arange(beams)) * beam_spacing_deg)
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
def run_infomap(args: argparse.Namespace) -> int:
    """The ``infomap`` command (see :data:`ARGUMENTS`); returns the exit code."""
    import numpy as np

    from bathy_fix.core.bathymetry import BathymetryMap

    if args.step < 1:
        raise ValueError(f"--step must be >= 1, got {args.step}")
    if args.headings < 1:
        raise ValueError(f"--headings must be >= 1, got {args.headings}")
    if not (math.isfinite(args.worth_sigma) and args.worth_sigma > 0):
        raise ValueError(f"--worth-sigma must be > 0 (m), got {args.worth_sigma}")
    if args.altitude is not None and not (math.isfinite(args.altitude) and args.altitude > 0):
        raise ValueError(f"--altitude must be > 0 (m), got {args.altitude}")
    if args.chunk_rays < 1:
        raise ValueError(f"--chunk-rays must be >= 1, got {args.chunk_rays}")
    params = load_params(args.params)
    sensor = sensor_for(params, beams=args.beams, beam_spacing_deg=args.beam_spacing,
                        max_sigma=args.max_sigma)
    if args.map is None:
        if args.params is None:
            raise ValueError("give a MAP, or --params whose map_path names one")
        from bathy_fix.params import resolve_map_path

        args.map = str(resolve_map_path(params.map_path))
    bmap = BathymetryMap.from_file(args.map, crs=args.map_crs or params.map_crs or None,
                                   depth_positive=args.depth_positive
                                   or params.map_depth_positive)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.route is not None:
        return _run_route(args, bmap, sensor, out)
    if args.altitude is None:
        raise ValueError("--altitude is required (m above the seafloor)")
    if args.heading == "all":
        headings = np.arange(args.headings) * (2 * np.pi / args.headings)
    else:
        headings = np.array([math.radians(args.heading if args.heading is not None else 0.0)])
    return _run_lattice(args, bmap, sensor, headings, out)


def _progress(total: int, quiet: bool, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, unit=" pos", unit_scale=True, desc=desc, disable=quiet,
                file=sys.stderr, mininterval=0.5, dynamic_ncols=True)


def _run_lattice(args, bmap, sensor, headings, out: Path) -> int:
    import numpy as np

    from bathy_fix import __version__
    from bathy_fix.core.infomap import infomap, lattice_axes
    from bathy_fix.core.mapio import write_geotiff

    lx, ly = lattice_axes(bmap, args.step)
    total = lx.size * ly.size * headings.size
    with _progress(total, args.quiet, "infomap") as bar:
        im = infomap(bmap, args.altitude, headings, sensor, step=args.step,
                     chunk_rays=args.chunk_rays, progress=bar.update)
    sig = im.band("sigma_h")
    heading_deg = [round(math.degrees(h), 6) for h in headings]
    tags = {
        "BATHY_FIX_PRODUCT": "infomap (predicted one-ping fix CRLB)",
        "BATHY_FIX_VERSION": __version__,
        "SOURCE_MAP": str(args.map),
        "ALTITUDE_M": f"{args.altitude:g}",
        "HEADINGS_DEG": " ".join(f"{h:g}" for h in heading_deg),
        "HEADING_REFERENCE": sensor.heading_reference,
        "LATTICE_STEP_NODES": str(args.step),
        "SENSOR": sensor.describe(),
        "UNOBSERVABLE": (f"semi-major 1-sigma > {sensor.max_horizontal_sigma:g} m or fewer "
                         f"than {sensor.min_rays} usable rays"),
    }
    tif = out / "infomap.tif"
    write_geotiff(tif, im.x, im.y, im.bands, bmap.crs, descriptions=im.descriptions,
                  tags=tags)
    png = out / "infomap.png"
    plot_infomap(bmap, im, png, worth_sigma=args.worth_sigma,
                 vmax=sensor.max_horizontal_sigma, title=f"{Path(args.map).name}: altitude "
                 f"{args.altitude:g} m, " + ("heading " + f"{heading_deg[0]:g} deg"
                                             if headings.size == 1 else
                                             f"{headings.size} headings"))
    on_map = np.isfinite(bmap.elevation(*np.meshgrid(im.x, im.y)))
    n_on = int(np.count_nonzero(on_map))
    obs = np.isfinite(sig)
    stats: dict[str, Any] = {
        "map": str(args.map), "crs": bmap.crs.to_string() if bmap.crs else None,
        "map_shape": list(bmap.shape), "lattice_shape": [int(im.y.size), int(im.x.size)],
        "step": args.step, "altitude_m": args.altitude, "headings_deg": heading_deg,
        "sensor": sensor.describe(), "params": args.params,
        "max_horizontal_sigma_m": sensor.max_horizontal_sigma, "min_rays": sensor.min_rays,
        "worth_sigma_m": args.worth_sigma, "bands": list(im.descriptions),
        "positions": int(im.x.size * im.y.size), "positions_on_map": n_on,
        "elapsed_s": round(im.elapsed, 3),
        "position_headings_per_s": round(total / im.elapsed, 1) if im.elapsed > 0 else None,
        "observable_fraction": round(float(np.count_nonzero(obs)) / max(n_on, 1), 4),
        "worth_fraction": round(float(np.count_nonzero(obs & (np.nan_to_num(sig, nan=np.inf)
                                                              <= args.worth_sigma)))
                                / max(n_on, 1), 4),
        "sigma_h_percentiles_m": ({str(q): round(float(v), 4) for q, v in
                                   zip((5, 25, 50, 75, 95),
                                       np.percentile(sig[obs], (5, 25, 50, 75, 95)))}
                                  if obs.any() else None),
        "files": [str(tif), str(png)],
    }
    (out / "infomap.json").write_text(json.dumps(stats, indent=2) + "\n")
    med = stats["sigma_h_percentiles_m"]["50"] if obs.any() else float("nan")
    print(f"infomap: {im.x.size} x {im.y.size} positions x {headings.size} heading(s) in "
          f"{im.elapsed:.1f} s ({stats['position_headings_per_s']} /s); observable "
          f"{100 * stats['observable_fraction']:.1f} % of the map, median sigma_h {med:.2f} m, "
          f"worth fixing (<= {args.worth_sigma:g} m) {100 * stats['worth_fraction']:.1f} %")
    print(f"wrote {tif}, {png}, {out / 'infomap.json'}")
    return 0


def _run_route(args, bmap, sensor, out: Path) -> int:
    import numpy as np

    from bathy_fix.core.infomap import evaluate_route

    if args.heading == "all":
        raise ValueError("--heading all is for the lattice; a route has one heading per leg "
                         "(the leg direction by default, or the CSV heading column)")
    xy, alt, hd = read_waypoints(args.route, args.altitude, args.heading)
    spacing = args.route_step if args.route_step is not None else min(bmap.spacing)
    if not (math.isfinite(spacing) and spacing > 0):
        raise ValueError(f"--route-step must be > 0 (m), got {spacing}")
    t0 = time.perf_counter()
    rb = evaluate_route(bmap, xy, alt, spacing=spacing, headings=hd, sensor=sensor,
                        worth_sigma=args.worth_sigma, chunk_rays=args.chunk_rays)
    elapsed = time.perf_counter() - t0
    csv_path = out / "route.csv"
    write_route_csv(rb, csv_path)
    png = out / "route.png"
    plot_route(bmap, rb, xy, png, vmax=sensor.max_horizontal_sigma,
               title=f"{Path(args.route).name} on {Path(args.map).name}")
    length = float(rb.distance[-1])
    n = rb.distance.size
    worth = rb.worth_fixing
    # along-track length worth fixing: each sample stands for half its neighbour gaps
    w = np.gradient(rb.distance) if n > 1 else np.ones(1)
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
        "elapsed_s": round(elapsed, 3), "files": [str(csv_path), str(png)],
    }
    (out / "route.json").write_text(json.dumps(stats, indent=2) + "\n")
    print(f"route: {length:.0f} m, {n} samples every {spacing:g} m; worth fixing "
          f"(sigma_h <= {args.worth_sigma:g} m) along {worth_len:.0f} m "
          f"({100 * stats['worth_fraction']:.1f} %); observable at {stats['observable_samples']}"
          f" samples")
    print(f"wrote {csv_path}, {png}, {out / 'route.json'}")
    return 0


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


def _relief(ax, bmap, max_px: int = 1600):
    """Shaded relief and depth contours of the map on ``ax``; returns the extent."""
    import numpy as np
    from matplotlib.colors import LightSource
    from matplotlib.ticker import MaxNLocator

    s = max(1, int(math.ceil(max(bmap.shape) / max_px)))
    z = bmap.z[::s, ::s]
    x, y = bmap.x[::s], bmap.y[::s]
    dx, dy = bmap.spacing[0] * s, bmap.spacing[1] * s
    finite = np.isfinite(z)
    zf = np.where(finite, z, np.nanmean(z))
    shade = LightSource(azdeg=315, altdeg=45).hillshade(zf, vert_exag=3.0, dx=dx, dy=dy)
    shade = np.ma.masked_where(~finite, shade)
    extent = (x[0] - dx / 2, x[-1] + dx / 2, y[0] - dy / 2, y[-1] + dy / 2)
    ax.imshow(shade, cmap="gray", origin="lower", extent=extent, vmin=0, vmax=1,
              interpolation="bilinear")
    if finite.any() and np.nanmax(z) > np.nanmin(z):
        from scipy import ndimage

        # contours of the smoothed relief: the large-scale shape, not every boulder
        zs = ndimage.gaussian_filter(zf, sigma=max(1.0, min(z.shape) / 150.0))
        levels = MaxNLocator(nbins=8).tick_values(np.nanmin(z), np.nanmax(z))
        cs = ax.contour(x, y, np.ma.masked_where(~finite, zs), levels=levels, colors="k",
                        linewidths=0.4, alpha=0.55)
        ax.clabel(cs, cs.levels[::2], fmt="%g m", fontsize=6, inline=True)
    ax.set_aspect("equal")
    ax.set_xlabel("easting (m)")
    ax.set_ylabel("northing (m)")
    ax.ticklabel_format(useOffset=False, style="plain")
    return extent


def _log_norm(values, vmax: float):
    import numpy as np
    from matplotlib.colors import LogNorm

    v = values[np.isfinite(values)]
    lo = float(np.min(v)) if v.size else 0.1
    lo = 10 ** math.floor(math.log10(max(lo, 1e-3)))
    return LogNorm(vmin=min(lo, vmax / 10), vmax=vmax)


def _log_ticks(cb, norm) -> None:
    """1-2-5 ticks with plain labels on a log colour bar."""
    lo, hi = norm.vmin, norm.vmax
    ticks = [m * 10.0**e for e in range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1)
             for m in (1, 2, 5) if lo * (1 - 1e-9) <= m * 10.0**e <= hi * (1 + 1e-9)]
    cb.set_ticks(ticks)
    cb.set_ticklabels([f"{t:g}" for t in ticks])
    cb.minorticks_off()


def plot_infomap(bmap, im, path: str | os.PathLike, *, worth_sigma: float = 3.0,
                 vmax: float = 10.0, title: str = "") -> None:
    """PNG of an InfoMap: horizontal 1-sigma (log colours) over shaded relief.

    One panel for a single heading; worst and mean over headings for several.  Hatched:
    on the map but unobservable.  White contour: ``worth_sigma``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Patch

    panels = [("sigma_h", "predicted horizontal 1-sigma")]
    if im.headings.size > 1:
        panels = [("sigma_h", "worst heading: horizontal 1-sigma"),
                  ("sigma_h_mean", "mean over headings: horizontal 1-sigma")]
    w = bmap.x[-1] - bmap.x[0]
    h = bmap.y[-1] - bmap.y[0]
    pw = 7.0
    ph = max(3.0, min(pw * h / max(w, 1e-9), 12.0)) + 0.8
    fig, axes = plt.subplots(1, len(panels), figsize=(pw * len(panels) + 1.2, ph),
                             squeeze=False, constrained_layout=True)
    norm = _log_norm(np.concatenate([im.band(n).ravel() for n, _ in panels]), vmax)
    X, Y = np.meshgrid(im.x, im.y)
    on_map = np.isfinite(bmap.elevation(X, Y))
    sx = (im.x[1] - im.x[0]) / 2
    sy = (im.y[1] - im.y[0]) / 2
    ext = (im.x[0] - sx, im.x[-1] + sx, im.y[0] - sy, im.y[-1] + sy)
    cmap = matplotlib.colormaps["RdYlGn_r"].with_extremes(bad=(0.0, 0.0, 0.0, 0.0))
    art = None
    for ax, (name, label) in zip(axes[0], panels):
        extent = _relief(ax, bmap)
        band = im.band(name)
        art = ax.imshow(np.ma.masked_invalid(band), cmap=cmap, norm=norm, origin="lower",
                        extent=ext, alpha=0.72, interpolation="nearest")
        unobs = on_map & ~np.isfinite(band)
        if unobs.any() and im.x.size > 1 and im.y.size > 1:
            ax.contourf(X, Y, unobs.astype(float), levels=[0.5, 1.5], colors="none",
                        hatches=["////"])
        if np.isfinite(band).any() and np.nanmin(band) < worth_sigma < np.nanmax(band):
            ax.contour(X, Y, np.nan_to_num(band, nan=np.inf), levels=[worth_sigma],
                       colors="white", linewidths=1.1)
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.set_title(label, fontsize=10)
        ax.legend(handles=[Patch(facecolor="none", edgecolor="k", hatch="////",
                                 label="unobservable"),
                           Patch(facecolor="none", edgecolor="white",
                                 label=f"{worth_sigma:g} m contour")],
                  loc="lower right", fontsize=7, framealpha=0.7, facecolor="0.6")
    cb = fig.colorbar(art, ax=axes[0].tolist(), shrink=0.9)
    _log_ticks(cb, norm)
    cb.set_label("predicted horizontal 1-sigma sqrt(Cxx+Cyy) (m, log scale)")
    if title:
        fig.suptitle(title, fontsize=11)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_route(bmap, rb, waypoints, path: str | os.PathLike, *, vmax: float = 10.0,
               title: str = "") -> None:
    """PNG of a RouteBounds: the bound along track (top) and the route on the map (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.collections import LineCollection

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 11), constrained_layout=True,
                                 gridspec_kw={"height_ratios": [1, 2]})
    d = rb.distance
    top = max(vmax, float(np.nanmax(rb.sigma_h)) if np.isfinite(rb.sigma_h).any() else vmax)
    for lo, hi, colour, label in _runs(d, rb.worth_fixing, "tab:green", "worth fixing") + \
            _runs(d, ~np.isfinite(rb.sigma_h), "0.6", "unobservable"):
        a1.axvspan(lo, hi, color=colour, alpha=0.18, lw=0, label=label)
    a1.semilogy(d, rb.sigma_h, color="k", lw=1.2, label="horizontal 1-sigma")
    a1.semilogy(d, rb.cep90, color="tab:blue", lw=0.9, ls="--", label="CEP90")
    a1.semilogy(d, rb.semi_minor, color="tab:purple", lw=0.7, ls=":",
                label="ellipse semi-minor")
    a1.axhline(rb.worth_sigma, color="tab:green", lw=1.0,
               label=f"worth-fixing threshold {rb.worth_sigma:g} m")
    v = np.concatenate([rb.sigma_h, rb.semi_minor])
    v = v[np.isfinite(v)]
    a1.set_ylim(max(min(float(v.min()) * 0.7, rb.worth_sigma / 3), 1e-3) if v.size else 0.1,
                top * 1.5)
    a1.set_xlim(d[0], d[-1] if d[-1] > d[0] else d[0] + 1)
    a1.set_xlabel("along-track distance (m)")
    a1.set_ylabel("predicted bound (m)")
    handles, labels = a1.get_legend_handles_labels()
    seen = {}
    for hnd, lab in zip(handles, labels):
        seen.setdefault(lab, hnd)
    a1.legend(seen.values(), seen.keys(), fontsize=7, loc="upper right", ncol=2)
    a1.grid(True, which="both", alpha=0.3)
    if title:
        a1.set_title(title, fontsize=10)

    _relief(a2, bmap)
    pts = np.column_stack([rb.x, rb.y])
    segs = np.stack([pts[:-1], pts[1:]], axis=1)
    val = 0.5 * (rb.sigma_h[:-1] + rb.sigma_h[1:])
    norm = _log_norm(rb.sigma_h, vmax)
    cmap = matplotlib.colormaps["RdYlGn_r"]
    good = np.isfinite(val)
    if (~good).any():
        a2.add_collection(LineCollection(segs[~good], colors="0.35", linewidths=2.0,
                                         linestyles="dashed", label="unobservable"))
    lc = LineCollection(segs[good], cmap=cmap, norm=norm, linewidths=3.0)
    lc.set_array(val[good])
    a2.add_collection(lc)
    wp = np.asarray(waypoints)
    a2.plot(wp[:, 0], wp[:, 1], "o", ms=5, mfc="white", mec="k")
    for i, (x, y) in enumerate(wp):
        a2.annotate(str(i), (x, y), xytext=(4, 4), textcoords="offset points", fontsize=8)
    pad = 0.15 * max(np.ptp(wp[:, 0]), np.ptp(wp[:, 1]), 100.0)
    a2.set_xlim(max(wp[:, 0].min() - pad, bmap.x[0]), min(wp[:, 0].max() + pad, bmap.x[-1]))
    a2.set_ylim(max(wp[:, 1].min() - pad, bmap.y[0]), min(wp[:, 1].max() + pad, bmap.y[-1]))
    cb = fig.colorbar(lc, ax=a2, shrink=0.8)
    _log_ticks(cb, norm)
    cb.set_label("predicted horizontal 1-sigma (m, log scale)")
    a2.set_title("route (dashed grey: unobservable)", fontsize=10)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _runs(d, mask, colour, label):
    """(start, end, colour, label) of the contiguous True runs of ``mask`` along ``d``."""
    import numpy as np

    out = []
    m = np.asarray(mask, bool)
    if not m.any():
        return out
    edges = np.flatnonzero(np.diff(np.concatenate([[0], m.astype(int), [0]])))
    for s, e in zip(edges[::2], edges[1::2]):
        lo = d[s] - (0.5 * (d[s] - d[s - 1]) if s > 0 else 0.0)
        hi = d[e - 1] + (0.5 * (d[e] - d[e - 1]) if e < d.size else 0.0)
        out.append((lo, hi, colour, label))
    return out
