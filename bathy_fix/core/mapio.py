"""Reading and writing gridded bathymetry: rasters (via rasterio / GDAL) and ``.npz``.

Everything here converts a file into *node* coordinates, the convention of
:class:`bathy_fix.core.bathymetry.BathymetryMap`:

* ``x`` (nx,) strictly ascending, uniformly spaced eastings of the grid nodes (m);
* ``y`` (ny,) strictly ascending, uniformly spaced northings of the nodes (m);
* ``z`` (ny, nx) elevation (m, positive up, negative below the vertical datum), NaN = no data;
* ``crs`` a projected :class:`pyproj.CRS` whose horizontal axes are in metres.

:func:`read_grid` reads a whole grid; :class:`GridWindows` reads any window of it, value for
value the same, with rasterio windows (memory by the window, not the map).

Georeferencing conventions
--------------------------
GDAL's geotransform always addresses pixel *corners* (the "area" convention), whatever the
file says: for a GeoTIFF tagged ``PixelIsPoint`` (``AREA_OR_POINT=Point``) GDAL itself shifts
the tie point by half a pixel on reading (and back on writing), and the BAG and XYZ drivers
and ESRI ASCII ``xllcenter`` headers are normalised the same way. The node value therefore
always sits at the pixel centre of the geotransform GDAL reports,
``x_i = left + (i + 0.5) dx``, and this module must *not* shift again for ``Point`` files.
The reader pins ``GTIFF_POINT_GEO_IGNORE=NO`` so that a user environment that sets it cannot
move the grid by half a cell.

Geographic (longitude/latitude) rasters are reprojected to the WGS 84 UTM zone of their
centre (EPSG:326zz north, 327zz south) with :func:`rasterio.warp.reproject` and bilinear
resampling, on a square grid whose spacing equals the raster's north-south spacing in metres
at its centre, rounded to two significant figures (1 arc-second, 30.9 m -> 31 m). NaN is
preserved strictly: a cell is NaN unless all four source nodes of its bilinear support are
valid (so holes grow by up to one source cell and the edge of the source footprint, which is
rotated by the grid convergence, leaves NaN slivers); rows and columns that are entirely
NaN after reprojection are trimmed. Resampling smooths the
surface: its error, measured at the file's nodes (:func:`resampling_rms`), is
``GridData.resampling_sigma`` and adds to the fixes' ``map_sigma``; for terrain-relative
navigation, supply projected maps where possible.
"""

from __future__ import annotations

import functools
import math
import os
import re
import warnings
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import pyproj
import rasterio
import rasterio.errors
import rasterio.warp
import rasterio.windows
from affine import Affine
from scipy import ndimage

from bathy_fix.errors import MapError

__all__ = ["MAP_BYTES_FIXED", "MAP_BYTES_PER_NODE", "MAP_MEMORY_SHARE", "GridData",
           "GridWindows", "available_memory", "check_map_memory", "map_memory_estimate",
           "read_grid", "resampling_rms", "write_geotiff", "utm_crs_for"]

#: Peak memory of loading a map (:func:`read_grid` and the BathymetryMap built on it: the
#: float64 grid, the nearest-valid fill of holes, the spline's coefficients, the ray
#: caster's cell and block bounds), per node and fixed, rounded up from what
#: ``bench/map_memory.py`` measures (``ru_maxrss`` of GeoTIFFs with holes of 3,000^2 and
#: 6,000^2 nodes: 35.7 bytes a node over about 104 MB; docs/performance.md, "Map memory"),
#: so that the estimate is not below the peak.
MAP_BYTES_PER_NODE = 40
MAP_BYTES_FIXED = 150_000_000
#: A map may take at most this share of the memory available when it is loaded (the rest
#: is the process's and the system's).
MAP_MEMORY_SHARE = 0.8

# Relative tolerance on the uniformity of node spacing (npz input).
_SPACING_RTOL = 1e-6


class GridData(NamedTuple):
    """A bathymetry grid in node coordinates (see the module docstring).

    Attributes
    ----------
    x : (nx,) ndarray of float64
        Node eastings (m), strictly ascending, uniform spacing.
    y : (ny,) ndarray of float64
        Node northings (m), strictly ascending, uniform spacing.
    z : (ny, nx) ndarray of float64
        Elevation (m, up; negative below datum). NaN = no data. ``z[j, i]`` is at
        ``(x[i], y[j])``.
    crs : pyproj.CRS
        Projected CRS, metres.
    source : str
        Human-readable provenance: path, driver, band, and any reprojection applied.
    resampling_sigma : float
        RMS (m) of the reprojected surface minus the file's nodes, at those nodes (0 when
        the file was not reprojected): the vertical error the resampling added, which the
        fix pipeline adds to ``map_sigma`` (:func:`resampling_rms`).
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    crs: pyproj.CRS
    source: str
    resampling_sigma: float = 0.0


# --------------------------------------------------------------------------------------
# CRS helpers
# --------------------------------------------------------------------------------------


def utm_crs_for(lon: float, lat: float) -> pyproj.CRS:
    """WGS 84 / UTM zone CRS (EPSG:326zz or 327zz) containing a longitude/latitude (deg).

    Uses the regular 6-degree zones (no Norway/Svalbard exceptions).
    """
    lon = (float(lon) + 180.0) % 360.0 - 180.0
    zone = min(int(math.floor((lon + 180.0) / 6.0)) + 1, 60)
    return pyproj.CRS.from_epsg((32600 if lat >= 0.0 else 32700) + zone)


def _to_pyproj(crs: Any, what: str) -> pyproj.CRS:
    """Convert anything pyproj or rasterio understands into a pyproj.CRS."""
    if isinstance(crs, pyproj.CRS):
        out = crs
    else:
        if hasattr(crs, "to_wkt") and not isinstance(crs, str):  # rasterio.crs.CRS
            crs = crs.to_wkt()
        if isinstance(crs, (int, np.integer)):
            crs = f"EPSG:{int(crs)}"
        if isinstance(crs, str) and crs.strip().isdigit():
            crs = f"EPSG:{crs.strip()}"
        try:
            out = pyproj.CRS.from_user_input(crs)
        except (pyproj.exceptions.CRSError, TypeError, ValueError) as exc:
            raise MapError(f"{what}: not a valid CRS ({crs!r:.80}): {exc}") from exc
    if out.is_compound:  # e.g. BAG: horizontal + vertical; keep the horizontal part
        horiz = [c for c in out.sub_crs_list if c.is_projected or c.is_geographic]
        if horiz:
            out = horiz[0]
    if not out.is_projected:
        return out
    code = out.to_epsg(min_confidence=100)
    return pyproj.CRS.from_epsg(code) if code is not None else out


def _check_metric(crs: pyproj.CRS, what: str) -> None:
    """Raise MapError unless crs is projected with metre horizontal axes."""
    if not crs.is_projected:
        kind = "geographic" if crs.is_geographic else crs.type_name
        raise MapError(f"{what}: CRS {crs.name!r} is {kind}, not a projected metric CRS")
    axes = crs.axis_info[:2]
    bad = [a.unit_name for a in axes if abs(a.unit_conversion_factor - 1.0) > 1e-12]
    if bad or len(axes) < 2:
        raise MapError(
            f"{what}: CRS {crs.name!r} has horizontal units {bad or 'unknown'}; "
            "bathy_fix needs metres (reproject the map, e.g. gdalwarp -t_srs EPSG:326zz)"
        )


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------


def map_memory_estimate(nx: int, ny: int) -> int:
    """Bytes that loading an ``nx`` x ``ny``-node map needs at its peak
    (:data:`MAP_BYTES_PER_NODE`, :data:`MAP_BYTES_FIXED`)."""
    return int(MAP_BYTES_FIXED + MAP_BYTES_PER_NODE * int(nx) * int(ny))


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation now (Linux ``MemAvailable``: free
    memory plus the caches it can reclaim), or None when the system does not say."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return None


def check_map_memory(path: str, nx: int, ny: int, max_bytes: int | None = None) -> None:
    """Refuse, before reading any node, a map whose load would not fit.

    Parameters
    ----------
    path : the map file (named in the error)
    nx, ny : its node counts
    max_bytes : the limit; None = :data:`MAP_MEMORY_SHARE` of :func:`available_memory`
        (no check when the system does not say)

    Raises
    ------
    MapError
        Naming the nodes, the estimate and the limit.
    """
    need = map_memory_estimate(nx, ny)
    if max_bytes is None:
        avail = available_memory()
        if avail is None:
            return
        limit, why = int(MAP_MEMORY_SHARE * avail), (f"{MAP_MEMORY_SHARE:.0%} of the "
                                                     f"{avail / 1e9:.1f} GB available")
    else:
        limit, why = int(max_bytes), "max_bytes"
    if need > limit:
        raise MapError(f"map file {path!r}: {nx} x {ny} nodes need about {need / 1e9:.1f} GB "
                       f"to load ({MAP_BYTES_PER_NODE} bytes a node), more than the "
                       f"{limit / 1e9:.1f} GB limit ({why}): crop or coarsen the map first "
                       "(e.g. gdal_translate -srcwin or -tr)")


def _is_gdal_name(path: str) -> bool:
    """True for GDAL connection strings (NETCDF:"f.nc":z, /vsizip/..., HDF5:...)."""
    return path.startswith("/vsi") or re.match(r"^[A-Za-z0-9_]{2,}:", path) is not None


def read_grid(
    path: str | os.PathLike[str],
    *,
    crs: Any = None,
    depth_positive: bool = False,
    band: int = 1,
    max_bytes: int | None = None,
) -> GridData:
    """Read a gridded bathymetry file into node coordinates.

    Parameters
    ----------
    path : str or path-like
        Any raster rasterio/GDAL opens (GeoTIFF, BAG, netCDF / GMT ``.grd``, ESRI ASCII
        ``.asc``, gridded ``.xyz``, ...; also GDAL names such as ``NETCDF:"f.nc":depth``),
        or a ``.npz`` archive with keys ``x`` (nx,) node eastings, ``y`` (ny,) node
        northings (either order), ``z`` (ny, nx) with ``z[j, i]`` at ``(x[i], y[j])``,
        ``crs`` (EPSG code or ``"EPSG:n"`` or WKT string) and optionally ``depth_positive``
        (bool; True if ``z`` holds depths). Non-finite ``z`` is no data.
    crs : optional
        CRS (anything :func:`pyproj.CRS.from_user_input` accepts). Overrides the file's
        CRS, or supplies it when the file has none (XYZ, ESRI ASCII without ``.prj``).
    depth_positive : bool
        True if the file stores depth (positive down): values are negated to elevation.
        A ``.npz`` ``depth_positive`` key of True has the same effect.
    band : int
        1-based raster band (BAG: 1 = elevation, 2 = uncertainty).
    max_bytes : int, optional
        Memory limit of the load (:func:`check_map_memory`, checked from the file's header
        before any node is read); None = 80 % of the memory available.

    Returns
    -------
    GridData
        ``x`` and ``y`` ascending with uniform spacing, ``z`` (ny, nx) float64 elevation with
        NaN for nodata and masked cells, projected metric ``crs``. North-up rasters are
        flipped so that row ``j`` of ``z`` is at ``y[j]``. Band scale/offset are applied.
        Geographic rasters are reprojected to UTM (module docstring).

    Raises
    ------
    MapError
        Missing or unreadable file, not a raster, no CRS, rotated or sheared geotransform,
        CRS neither projected-metric nor geographic, bad band, no valid data, or more nodes
        than the memory limit allows. The message names the file.
    """
    spath = os.fspath(path)
    if not os.path.exists(spath) and not _is_gdal_name(spath):
        raise MapError(f"map file {spath!r}: no such file")
    if os.path.isdir(spath):
        raise MapError(f"map file {spath!r}: is a directory, not a raster file")
    if spath.lower().endswith(".npz"):
        z, transform, file_crs, file_depth, source = _read_npz(spath, max_bytes)
    else:
        z, transform, file_crs, source = _read_raster(spath, band, max_bytes)
        file_depth = False

    out_crs = _resolve_crs(spath, crs, file_crs)
    _check_transform(spath, transform)

    if out_crs.is_geographic:
        z, transform, out_crs, note, resampling = _reproject_to_utm(spath, z, transform,
                                                                    out_crs, max_bytes)
        source += note
    else:
        resampling = 0.0
    _check_metric(out_crs, f"map file {spath!r}")

    x, y, z = _node_axes(z, transform, depth_positive or file_depth)
    if not np.isfinite(z).any():
        raise MapError(f"map file {spath!r}: no valid data (every cell is nodata/NaN)")
    return GridData(x, y, z, out_crs, source, resampling)


def _node_axes(z: np.ndarray, transform: Affine,
               depth: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ascending node axes (pixel centres) and the grid flipped to match; elevation up."""
    ny, nx = z.shape
    x = transform.c + (np.arange(nx) + 0.5) * transform.a
    y = transform.f + (np.arange(ny) + 0.5) * transform.e
    if transform.a < 0.0:
        x, z = x[::-1], z[:, ::-1]
    if transform.e < 0.0:  # north-up: first row is the northernmost
        y, z = y[::-1], z[::-1, :]
    if depth:
        z = -z
    return (np.ascontiguousarray(x), np.ascontiguousarray(y),
            np.ascontiguousarray(z, dtype=np.float64))


def _resolve_crs(spath: str, crs: Any, file_crs: Any) -> pyproj.CRS:
    """The map's CRS: ``crs`` if given, else the file's; MapError when there is none."""
    if crs is not None:
        return _to_pyproj(crs, f"map file {spath!r}: crs=")
    if file_crs is not None:
        return _to_pyproj(file_crs, f"map file {spath!r}")
    raise MapError(f"map file {spath!r} has no CRS; pass crs=... (e.g. 'EPSG:32619')")


def _check_transform(spath: str, transform: Affine) -> None:
    """MapError for a rotated, sheared or degenerate geotransform."""
    if transform.b != 0.0 or transform.d != 0.0:
        raise MapError(
            f"map file {spath!r}: rotated or sheared geotransform {tuple(transform)[:6]} is "
            "not supported (warp it to a north-up grid first)"
        )
    if transform.a == 0.0 or transform.e == 0.0:
        raise MapError(f"map file {spath!r}: degenerate geotransform {tuple(transform)[:6]}")


class GridWindows:
    """A bathymetry file in node coordinates, read window by window.

    The windowed twin of :func:`read_grid` (same parameters, rules and errors): the
    constructor reads only the file's metadata, and :meth:`read` returns any window of the
    grid that ``read_grid`` would return, value for value (same masking, scale, offset,
    flips and depth sign).  Rasters are read with rasterio windows, so memory follows the
    window, not the map.  ``.npz`` archives and geographic rasters (reprojected to UTM as a
    whole) are read whole, once per process, and windows are cut from memory.

    An instance holds no open file and pickles as its arguments, so that Dask workers that
    see the same file at the same path can read their own windows.

    Attributes
    ----------
    path : str, the file (or GDAL name)
    x : (nx,) ndarray, node eastings (m), ascending;  y : (ny,) ndarray, node northings (m)
    crs : pyproj.CRS, projected, metres
    shape : (ny, nx)
    source : str, as :attr:`GridData.source`
    depth_positive : bool, band : int, as given
    windowed : bool, False when the file is held whole in memory (npz, geographic)
    """

    def __init__(self, path: str | os.PathLike[str], *, crs: Any = None,
                 depth_positive: bool = False, band: int = 1) -> None:
        spath = os.fspath(path)
        self._args = (spath, crs if crs is None or isinstance(crs, (str, int)) else
                      _to_pyproj(crs, "crs").to_wkt(), bool(depth_positive), band)
        self._setup()

    def __getstate__(self) -> tuple:
        return self._args

    def __setstate__(self, state: tuple) -> None:
        self._args = state
        self._setup()

    def _setup(self) -> None:
        spath, crs, depth, band = self._args
        self.path = spath
        self.depth_positive = depth
        self.band = band
        if not os.path.exists(spath) and not _is_gdal_name(spath):
            raise MapError(f"map file {spath!r}: no such file")
        if os.path.isdir(spath):
            raise MapError(f"map file {spath!r}: is a directory, not a raster file")
        meta = None if spath.lower().endswith(".npz") else self._raster_meta(spath, band)
        if meta is None or meta[2].is_geographic:
            g = _whole_grid(spath, crs, depth, band, _file_stamp(spath))
            self.x, self.y, self.crs, self.source = g.x, g.y, g.crs, g.source
            self.windowed = False
            return
        transform, (scale, offset), out_crs, driver = meta
        _check_metric(out_crs, f"map file {spath!r}")
        ny, nx = self._raster_shape
        x = transform.c + (np.arange(nx) + 0.5) * transform.a
        y = transform.f + (np.arange(ny) + 0.5) * transform.e
        self._flip_x, self._flip_y = transform.a < 0.0, transform.e < 0.0
        self.x = np.ascontiguousarray(x[::-1] if self._flip_x else x)
        self.y = np.ascontiguousarray(y[::-1] if self._flip_y else y)
        self.crs = out_crs
        self.source = f"{spath} [{driver} band {band}]"
        self._scale, self._offset = scale, offset
        self.windowed = True

    def _raster_meta(self, spath: str, band: int):
        """(transform, (scale, offset), CRS, driver) of a raster, with read_grid's checks."""
        _check_band(spath, band)
        try:
            with warnings.catch_warnings(), rasterio.Env(GTIFF_POINT_GEO_IGNORE="NO"):
                warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
                with rasterio.open(spath) as ds:
                    band_meta = _band_meta(ds, spath, band)
                    transform, file_crs, driver = ds.transform, ds.crs, ds.driver
                    self._raster_shape = (ds.height, ds.width)
        except MapError:
            raise
        except (rasterio.errors.RasterioError, OSError) as exc:
            raise MapError(f"map file {spath!r}: not a readable raster ({exc})") from exc
        if transform.is_identity and file_crs is None:
            raise MapError(f"map file {spath!r}: not georeferenced (no geotransform, no CRS)")
        out_crs = _resolve_crs(spath, self._args[1], file_crs)
        _check_transform(spath, transform)
        return transform, band_meta, out_crs, driver

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) node counts."""
        return self.y.size, self.x.size

    def read(self, rows: tuple[int, int], cols: tuple[int, int]) -> np.ndarray:
        """Elevations of the nodes ``rows[0] <= j < rows[1]``, ``cols[0] <= i < cols[1]``.

        Returns
        -------
        (rows[1] - rows[0], cols[1] - cols[0]) ndarray of float64, ``z[j, i]`` at
        ``(x[cols[0] + i], y[rows[0] + j])``, elevation (m, up), NaN = no data.

        Raises
        ------
        ValueError for a window outside the grid or empty; MapError when the file cannot be
        read (it names the file).
        """
        ny, nx = self.shape
        j0, j1 = (int(v) for v in rows)
        i0, i1 = (int(v) for v in cols)
        if not (0 <= j0 < j1 <= ny and 0 <= i0 < i1 <= nx):
            raise ValueError(f"window rows {rows}, cols {cols} is empty or outside the "
                             f"{ny} x {nx} grid of {self.path!r}")
        spath, crs, depth, band = self._args
        if not self.windowed:
            g = _whole_grid(spath, crs, depth, band, _file_stamp(spath))
            return g.z[j0:j1, i0:i1].copy()
        r0, r1 = (ny - j1, ny - j0) if self._flip_y else (j0, j1)
        c0, c1 = (nx - i1, nx - i0) if self._flip_x else (i0, i1)
        window = rasterio.windows.Window(c0, r0, c1 - c0, r1 - r0)
        try:
            with warnings.catch_warnings(), rasterio.Env(GTIFF_POINT_GEO_IGNORE="NO"):
                warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
                with rasterio.open(spath) as ds:
                    data = ds.read(band, window=window, masked=True)
        except (rasterio.errors.RasterioError, OSError) as exc:
            raise MapError(f"map file {spath!r}: window rows {r0}:{r1}, cols {c0}:{c1} "
                           f"cannot be read ({exc})") from exc
        z = _to_float(data, self._scale, self._offset)
        if self._flip_y:
            z = z[::-1, :]
        if self._flip_x:
            z = z[:, ::-1]
        if depth:
            z = -z
        return np.ascontiguousarray(z)


def _file_stamp(path: str) -> tuple[int, int]:
    """(size, mtime ns) of a file, (0, 0) for a GDAL name: part of the whole-grid cache key."""
    try:
        st = os.stat(path)
    except OSError:
        return 0, 0
    return st.st_size, st.st_mtime_ns


@functools.lru_cache(maxsize=2)
def _whole_grid(path: str, crs: Any, depth_positive: bool, band: int,
                stamp: tuple[int, int]) -> GridData:
    """read_grid, kept per process for GridWindows of maps that are read whole."""
    del stamp  # a key only: a rewritten file is read again
    return read_grid(path, crs=crs, depth_positive=depth_positive, band=band)


def _check_band(path: str, band: Any) -> None:
    if isinstance(band, bool) or not isinstance(band, (int, np.integer)) or band < 1:
        raise MapError(f"map file {path!r}: band must be an integer >= 1, got {band!r}")


def _band_meta(ds: Any, path: str, band: int) -> tuple[Any, Any]:
    """(scale, offset) of ``band`` of an open dataset; MapError when it has no such band."""
    if ds.count == 0:
        subs = list(ds.subdatasets)
        hint = f"; open one of its subdatasets: {subs[:8]}" if subs else ""
        raise MapError(f"map file {path!r}: contains no raster bands{hint}")
    if band > ds.count:
        raise MapError(f"map file {path!r}: band {band} requested, file has {ds.count}")
    scale = ds.scales[band - 1] if ds.scales else 1.0
    offset = ds.offsets[band - 1] if ds.offsets else 0.0
    return scale, offset


def _to_float(data: np.ma.MaskedArray, scale: Any, offset: Any) -> np.ndarray:
    """A masked band (window) as float64 with NaN for nodata, scale and offset applied."""
    z = np.ma.filled(data.astype(np.float64), np.nan)
    z[~np.isfinite(z)] = np.nan
    if scale not in (None, 1.0) or offset not in (None, 0.0):
        z = z * (1.0 if scale is None else scale) + (0.0 if offset is None else offset)
    return z


def _read_raster(path: str, band: int,
                 max_bytes: int | None = None) -> tuple[np.ndarray, Affine, Any, str]:
    """Open with rasterio; return (z with NaN, transform, CRS or None, source)."""
    _check_band(path, band)
    try:
        with warnings.catch_warnings(), rasterio.Env(GTIFF_POINT_GEO_IGNORE="NO"):
            warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
            with rasterio.open(path) as ds:
                scale, offset = _band_meta(ds, path, band)
                check_map_memory(path, ds.width, ds.height, max_bytes)
                data = ds.read(band, masked=True)
                transform = ds.transform
                file_crs = ds.crs
                driver = ds.driver
    except MapError:
        raise
    except (rasterio.errors.RasterioError, OSError) as exc:
        raise MapError(f"map file {path!r}: not a readable raster ({exc})") from exc
    if transform.is_identity and file_crs is None:
        raise MapError(f"map file {path!r}: not georeferenced (no geotransform, no CRS)")
    return _to_float(data, scale, offset), transform, file_crs, f"{path} [{driver} band {band}]"


def _npz_shape(f: Any, key: str) -> tuple[int, ...] | None:
    """The shape of array ``key`` of an open NpzFile, from its header only (None: absent or
    unreadable; the full read then says why)."""
    try:
        with f.zip.open(f"{key}.npy") as fp:
            fmt = np.lib.format
            read = (fmt.read_array_header_1_0 if fmt.read_magic(fp) == (1, 0)
                    else fmt.read_array_header_2_0)
            return read(fp)[0]
    except (KeyError, OSError, ValueError):
        return None


def _read_npz(path: str, max_bytes: int | None = None
              ) -> tuple[np.ndarray, Affine, Any, bool, str]:
    """Read the documented npz layout; return north-up (z, transform, crs, depth, source)."""
    try:
        with np.load(path, allow_pickle=False) as f:
            shape = _npz_shape(f, "z")
            if shape is not None and len(shape) == 2:
                check_map_memory(path, shape[1], shape[0], max_bytes)
            arrays = {k: f[k] for k in f.files}
    except (OSError, ValueError, EOFError) as exc:
        raise MapError(f"map file {path!r}: not a readable .npz archive ({exc})") from exc
    missing = [k for k in ("x", "y", "z") if k not in arrays]
    if missing:
        raise MapError(f"map file {path!r}: .npz lacks key(s) {missing} (needs x, y, z, crs)")
    try:
        x = np.asarray(arrays["x"], dtype=np.float64)
        y = np.asarray(arrays["y"], dtype=np.float64)
        z = np.array(arrays["z"], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MapError(f"map file {path!r}: x, y, z must be numeric ({exc})") from exc
    if x.ndim != 1 or y.ndim != 1 or z.shape != (y.size, x.size):
        raise MapError(
            f"map file {path!r}: need x (nx,), y (ny,), z (ny, nx); got x {x.shape}, "
            f"y {y.shape}, z {z.shape}"
        )
    if x.size < 2 or y.size < 2:
        raise MapError(f"map file {path!r}: need at least 2 nodes along x and y")
    for name, v in (("x", x), ("y", y)):
        d = np.diff(v)
        if not np.all(np.isfinite(v)) or not (np.all(d > 0) or np.all(d < 0)):
            raise MapError(f"map file {path!r}: {name} must be finite and strictly monotonic")
        if np.max(np.abs(d - d[0])) > _SPACING_RTOL * abs(d[0]) + 1e-9:
            raise MapError(f"map file {path!r}: {name} spacing is not uniform")
    z[~np.isfinite(z)] = np.nan
    dx = (x[-1] - x[0]) / (x.size - 1)
    dy = (y[-1] - y[0]) / (y.size - 1)
    transform = Affine(dx, 0.0, x[0] - 0.5 * dx, 0.0, dy, y[0] - 0.5 * dy)
    if dy > 0:  # present north-up like a raster (flipped back by read_grid)
        z = z[::-1]
        transform = Affine(dx, 0.0, x[0] - 0.5 * dx, 0.0, -dy, y[-1] + 0.5 * dy)
    file_crs = None
    if "crs" in arrays:
        c = arrays["crs"]
        file_crs = c.item() if c.ndim == 0 else None
        if isinstance(file_crs, bytes):
            file_crs = file_crs.decode()
        if file_crs is None or (isinstance(file_crs, str) and not file_crs.strip()):
            file_crs = None
    depth = bool(arrays["depth_positive"]) if "depth_positive" in arrays else False
    return z, transform, file_crs, depth, f"{path} [npz]"


def _ns_spacing_m(transform: Affine, lon: float, lat: float) -> float:
    """North-south pixel spacing (m) of a geographic grid at (lon, lat), on WGS 84."""
    dlat = abs(transform.e)
    geod = pyproj.Geod(ellps="WGS84")
    _, _, dist = geod.inv(lon, lat - 0.5 * dlat, lon, lat + 0.5 * dlat)
    return float(dist)


def _round_sig(v: float, sig: int = 2) -> float:
    """Round v to `sig` significant figures."""
    if v <= 0:
        return v
    return round(v, sig - 1 - int(math.floor(math.log10(v))))


def _reproject_to_utm(
    path: str, z: np.ndarray, transform: Affine, src_crs: pyproj.CRS,
    max_bytes: int | None = None,
) -> tuple[np.ndarray, Affine, pyproj.CRS, str, float]:
    """Bilinear-reproject a geographic grid to its centre's UTM zone (module docstring);
    (z, transform, crs, provenance note, :func:`resampling_rms`)."""
    ny, nx = z.shape
    lon_c, lat_c = transform @ (nx / 2.0, ny / 2.0)
    if not (-90.0 <= lat_c <= 90.0):
        raise MapError(f"map file {path!r}: geographic raster centre latitude {lat_c} invalid")
    dst_crs = utm_crs_for(lon_c, lat_c)
    res = _round_sig(_ns_spacing_m(transform, lon_c, lat_c))
    if not res > 0:
        raise MapError(f"map file {path!r}: cannot determine metric spacing")
    src_wkt = src_crs.to_wkt()
    left, bottom, right, top = rasterio.warp.transform_bounds(
        src_wkt, dst_crs.to_wkt(), *_bounds(transform, nx, ny), densify_pts=51
    )
    # Nodes (pixel centres) on multiples of res, covering the footprint.
    i0, i1 = math.floor(left / res), math.ceil(right / res)
    j0, j1 = math.floor(bottom / res), math.ceil(top / res)
    width, height = i1 - i0 + 1, j1 - j0 + 1
    x0, y1 = (i0 - 0.5) * res, (j1 + 0.5) * res
    if width * height > 400_000_000:
        raise MapError(f"map file {path!r}: reprojected grid {width}x{height} too large")
    check_map_memory(f"{path} (reprojected to {width} x {height})", width, height,
                     None if max_bytes is None else max_bytes - z.nbytes)
    dst_transform = Affine(res, 0.0, x0, 0.0, -res, y1)
    common = dict(
        src_crs=src_wkt,
        dst_transform=dst_transform,
        dst_crs=dst_crs.to_wkt(),
        resampling=rasterio.warp.Resampling.bilinear,
    )
    dst = np.full((height, width), np.nan, dtype=np.float64)
    rasterio.warp.reproject(
        source=np.ascontiguousarray(z, dtype=np.float64),
        destination=dst,
        src_transform=transform,
        src_nodata=np.nan,
        dst_nodata=np.nan,
        **common,
    )
    # GDAL's bilinear kernel renormalises over the valid neighbours, extrapolating next to
    # holes and edges. Keep only cells whose whole 2 x 2 support is valid: warp a validity
    # mask padded with a ring of zeros and require it to stay at 1.
    valid = np.zeros((ny + 2, nx + 2), dtype=np.float64)
    valid[1:-1, 1:-1] = np.isfinite(z)
    support = np.zeros((height, width), dtype=np.float64)
    rasterio.warp.reproject(
        source=valid,
        destination=support,
        src_transform=transform @ Affine.translation(-1, -1),
        **common,
    )
    dst[~(support > 1.0 - 1e-6)] = np.nan
    # Trim rows/columns that are entirely NaN (outside the rotated source footprint).
    good = np.isfinite(dst)
    if good.any():
        rows = np.flatnonzero(good.any(axis=1))
        cols = np.flatnonzero(good.any(axis=0))
        dst = dst[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
        dst_transform = dst_transform @ Affine.translation(cols[0], rows[0])
    src_name = src_crs.to_epsg() or src_crs.name
    rms = resampling_rms(z, transform, src_crs, dst, dst_transform, dst_crs)
    note = (
        f"; reprojected from {'EPSG:' if isinstance(src_name, int) else ''}{src_name} to "
        f"EPSG:{dst_crs.to_epsg()} at {res:g} m (bilinear; resampling error RMS {rms:.2f} m "
        "at the file's nodes)"
    )
    return dst, dst_transform, dst_crs, note, rms


def resampling_rms(z: np.ndarray, transform: Affine, src_crs: Any, dst: np.ndarray,
                   dst_transform: Affine, dst_crs: Any, max_nodes: int = 200_000) -> float:
    """RMS (m) of a reprojected grid minus the source grid, at the source's nodes.

    Parameters
    ----------
    z : (ny, nx) source elevations (NaN = no data), pixel centres of ``transform`` in
        ``src_crs``
    dst : (my, mx) reprojected elevations, pixel centres of ``dst_transform`` in
        ``dst_crs``
    max_nodes : at most this many valid source nodes (a fixed random subset) are compared

    The reprojected surface is evaluated bilinearly at every compared source node: what the
    resampling lost (the source's curvature between the new nodes, its relief finer than
    their spacing).  0.0 when no node can be compared.
    """
    jj, ii = np.nonzero(np.isfinite(z))
    if jj.size > max_nodes:
        pick = np.random.default_rng(0).choice(jj.size, max_nodes, replace=False)
        jj, ii = jj[pick], ii[pick]
    if jj.size == 0:
        return 0.0
    lon, lat = transform @ (ii + 0.5, jj + 0.5)
    tr = pyproj.Transformer.from_crs(pyproj.CRS.from_user_input(src_crs),
                                     pyproj.CRS.from_user_input(dst_crs), always_xy=True)
    e, n = tr.transform(lon, lat)
    col, row = (~dst_transform) @ (np.asarray(e), np.asarray(n))
    vals = ndimage.map_coordinates(dst, [np.asarray(row) - 0.5, np.asarray(col) - 0.5],
                                   order=1, mode="constant", cval=np.nan)
    d = vals - z[jj, ii]
    d = d[np.isfinite(d)]
    return float(np.sqrt(np.mean(d * d))) if d.size else 0.0


def _bounds(t: Affine, nx: int, ny: int) -> tuple[float, float, float, float]:
    """(left, bottom, right, top) of a north-up or south-up unrotated grid."""
    xa, xb = sorted((t.c, t.c + nx * t.a))
    ya, yb = sorted((t.f, t.f + ny * t.e))
    return xa, ya, xb, yb


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------


def _uniform_axis(v: Any, name: str) -> tuple[np.ndarray, float]:
    a = np.asarray(v, dtype=np.float64)
    if a.ndim != 1 or a.size < 2 or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite 1-D array of >= 2 nodes, got shape {a.shape}")
    d = np.diff(a)
    if not np.all(d > 0):
        raise ValueError(f"{name} must be strictly ascending")
    step = (a[-1] - a[0]) / (a.size - 1)
    if np.max(np.abs(d - step)) > _SPACING_RTOL * step + 1e-9:
        raise ValueError(f"{name} must be uniformly spaced (GeoTIFF needs a regular grid)")
    return a, step


def write_geotiff(
    path: str | os.PathLike[str],
    x: Any,
    y: Any,
    z: Any,
    crs: Any,
    *,
    nodata: float = np.nan,
    dtype: str = "float32",
    descriptions: Sequence[str] | None = None,
    tags: dict[str, str] | None = None,
) -> None:
    """Write node-coordinate grid(s) as a north-up, pixel-is-area, deflate GeoTIFF.

    Pixel centres of the written raster are the nodes: the geotransform's top-left corner is
    ``(x[0] - dx/2, y[-1] + dy/2)`` and rows are flipped (first row = northernmost node
    row). :func:`read_grid` returns exactly ``x``, ``y``, ``z`` (within ``dtype`` precision).

    Parameters
    ----------
    path : str or path-like
        Output file (overwritten).
    x : (nx,) array_like
        Node eastings (m), strictly ascending, uniform.
    y : (ny,) array_like
        Node northings (m), strictly ascending, uniform.
    z : (ny, nx) or (bands, ny, nx) array_like
        Values, ``z[..., j, i]`` at ``(x[i], y[j])``. NaN = no data.
    crs : any
        CRS (pyproj, rasterio, EPSG code, ``"EPSG:n"`` or WKT).
    nodata : float
        Nodata value written for NaN cells (default NaN; must be finite for integer dtypes).
    dtype : str
        Output sample type (``'float32'`` default; ``'float64'``, integer types allowed).
    descriptions : sequence of str, optional
        One description per band.
    tags : dict, optional
        Extra dataset metadata tags.

    Raises
    ------
    ValueError
        Bad shapes, non-uniform or non-ascending axes, descriptions count mismatch, NaN
        nodata with an integer dtype.
    """
    xs, dx = _uniform_axis(x, "x")
    ys, dy = _uniform_axis(y, "y")
    arr = _band_stack(z, ys.size, xs.size)
    nb = arr.shape[0]
    if descriptions is not None and len(descriptions) != nb:
        raise ValueError(f"descriptions has {len(descriptions)} entries for {nb} band(s)")
    data, is_float = _encode_samples(arr, dtype, nodata)
    pcrs = _to_pyproj(crs, "crs") if not isinstance(crs, pyproj.CRS) else crs
    transform = Affine(dx, 0.0, xs[0] - 0.5 * dx, 0.0, -dy, ys[-1] + 0.5 * dy)
    profile: dict[str, Any] = dict(
        driver="GTiff",
        width=xs.size,
        height=ys.size,
        count=nb,
        dtype=data.dtype.name,
        crs=pcrs.to_wkt(),
        transform=transform,
        nodata=nodata,
        compress="deflate",
        predictor=3 if is_float else 2,
        zlevel=9,
    )
    if xs.size >= 256 and ys.size >= 256:
        profile.update(tiled=True, blockxsize=256, blockysize=256)
    with rasterio.Env(GTIFF_POINT_GEO_IGNORE="NO"), rasterio.open(
        os.fspath(path), "w", **profile
    ) as ds:
        ds.update_tags(AREA_OR_POINT="Area", **(tags or {}))
        ds.write(data)
        if descriptions is not None:
            for i, desc in enumerate(descriptions, start=1):
                ds.set_band_description(i, str(desc))


def _band_stack(z: Any, ny: int, nx: int) -> np.ndarray:
    """``z`` as a float64 ``(bands, ny, nx)`` stack; ValueError naming the expected shape."""
    arr = np.asarray(z, dtype=np.float64)
    if arr.ndim == 2:
        arr = arr[np.newaxis]
    if arr.ndim != 3 or arr.shape[1:] != (ny, nx):
        raise ValueError(
            f"z must have shape (ny, nx) or (bands, ny, nx) = (..., {ny}, {nx}), "
            f"got {np.shape(z)}"
        )
    return arr


def _encode_samples(arr: np.ndarray, dtype: str, nodata: float) -> tuple[np.ndarray, bool]:
    """Rows flipped north-first, non-finite cells set to ``nodata``, cast to ``dtype``.

    Returns the ``(bands, ny, nx)`` samples to write and whether ``dtype`` is a float type
    (integer types are rounded to nearest; their ``nodata`` must be finite).
    """
    np_dtype = np.dtype(dtype)
    is_float = bool(np.issubdtype(np_dtype, np.floating))
    if not is_float and not np.isfinite(nodata):
        raise ValueError(f"nodata must be finite for integer dtype {dtype!r}, got {nodata!r}")
    data = arr[:, ::-1, :].copy()
    if np.isfinite(nodata):
        data[~np.isfinite(data)] = nodata
    data = data.astype(np_dtype) if is_float else np.rint(data).astype(np_dtype)
    return data, is_float
