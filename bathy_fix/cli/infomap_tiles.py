"""The tiled lattice run of ``bathy_fix infomap``: tiles, their store, the GeoTIFF, the figures.

A lattice is cut into tiles (:func:`bathy_fix.core.infomap.lattice_tiles`), each computed
from a window of the map (:func:`bathy_fix.core.infomap.infomap_tile`) as one task of a
:class:`bathy_fix.batch.Scheduler` (in process, LocalCluster or Dask scheduler; the workers
read their own windows).  Memory follows the tile, not the map:

* finished tiles go to the *tile store* ``DIR/infomap.tiles/``: one ``<key>.npz`` per tile
  (its float32 bands as the GeoTIFF will hold them), written to a temporary name and renamed,
  so that a tile file that exists is complete; ``manifest.json`` holds the run's
  *fingerprint* (map file, its size and modification time, lattice, tile size, altitude,
  headings, sensor, package version).  A rerun with the same fingerprint skips the tiles the
  store holds; one with another fingerprint is refused unless ``--force`` discards the store;
* when every tile is in, they are written block by block to a tiled GeoTIFF, copied to a
  Cloud Optimized GeoTIFF ``DIR/infomap.tif`` (GDAL's COG driver: deflate, 256-pixel blocks,
  nearest-neighbour overviews), the statistics are read back tile by tile (exact
  percentiles by a two-pass radix select on the float32 values), the figure is drawn from a
  decimated copy of the map and of the tiles (at most :data:`PREVIEW_NODES` a side), and
  ``infomap.json`` is written; then the store is removed.  A ``DIR/infomap.tif`` without a
  store is a finished map: a run that would overwrite it is refused unless ``--force``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["PREVIEW_NODES", "STORE_NAME", "TileStore", "compute_tiles", "exact_percentiles",
           "fingerprint", "open_store", "preview", "tile_counts", "write_tiles_geotiff"]

#: The tile store's folder, inside the output folder.
STORE_NAME = "infomap.tiles"

#: Nodes a side of the decimated map and lattice the figure is drawn from: about the
#: figure's own pixels (a 7-inch panel at 130 dpi), so that its memory stops growing there.
PREVIEW_NODES = 1000


# ----------------------------------------------------------------------------- fingerprint
def _digest(*arrays: Any) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(np.asarray(a, dtype=float)).tobytes())
    return h.hexdigest()[:16]


def fingerprint(grid, sensor, *, altitude: float, headings, step: int,
                tile: int) -> dict[str, Any]:
    """What a tile's bands depend on, as JSON-able values (two runs with equal fingerprints
    compute the same bits for every tile)."""
    from .. import __version__

    try:
        st = os.stat(grid.path)
        stamp = [st.st_size, st.st_mtime_ns]
    except OSError:
        stamp = None
    s = sensor
    return {
        "version": __version__,
        "map": os.path.abspath(grid.path) if os.path.exists(grid.path) else grid.path,
        "map_size_mtime": stamp,
        "map_shape": list(grid.shape),
        "map_band": int(grid.band),
        "map_crs": hashlib.sha256(grid.crs.to_wkt().encode()).hexdigest()[:16],
        "depth_positive": bool(grid.depth_positive),
        "altitude_m": float(altitude).hex(),
        "headings_rad": [float(h).hex() for h in np.atleast_1d(headings)],
        "step": int(step),
        "tile": int(tile),
        "sensor": s.describe(),
        "sensor_digest": _digest(s.beams, s.sonar_mount_xyz, s.sonar_mount_rotation,
                                 s.dvl_mount_xyz, [s.dvl, s.range_cv, s.range_sigma_min,
                                                   s.dvl_sigma, s.map_sigma,
                                                   -1.0 if s.depth_sigma is None
                                                   else s.depth_sigma, s.min_cos_incidence,
                                                   s.max_range, s.min_rays,
                                                   s.max_horizontal_sigma]),
    }


def _differences(old: dict, new: dict) -> str:
    keys = [k for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
    return "; ".join(f"{k}: {_show(old.get(k))} then, {_show(new.get(k))} now" for k in keys)


def _show(v: Any) -> str:
    if isinstance(v, str) and v.startswith(("0x", "-0x")):
        return f"{float.fromhex(v):g}"
    if isinstance(v, list) and v and isinstance(v[0], str) and v[0].startswith(("0x", "-0x")):
        return "[" + ", ".join(f"{float.fromhex(h):g}" for h in v) + "]"
    return json.dumps(v)


# ----------------------------------------------------------------------------- the store
class TileStore:
    """Finished tiles of a run that is not finished yet (module docstring).

    Parameters
    ----------
    root : the store folder (``DIR/infomap.tiles``)
    """

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)

    @property
    def manifest(self) -> dict | None:
        """The fingerprint this store was made for, or None when there is no store."""
        try:
            return json.loads((self.root / "manifest.json").read_text())["fingerprint"]
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def create(self, fp: dict) -> None:
        """Make an empty store for the fingerprint ``fp``."""
        self.root.mkdir(parents=True, exist_ok=True)
        _atomic_write_text(self.root / "manifest.json",
                           json.dumps({"fingerprint": fp}, indent=2) + "\n")

    def _path(self, key: str) -> Path:
        return self.root / f"{key}.npz"

    def has(self, key: str) -> bool:
        """True when the tile ``key`` is complete (its file exists: written, then renamed)."""
        return self._path(key).is_file()

    def save(self, result) -> None:
        """Keep a :class:`~bathy_fix.core.infomap.TileResult` (bands as float32)."""
        t = result.tile
        tmp = self.root / f".{t.key}.{os.getpid()}.tmp.npz"
        np.savez_compressed(tmp, bands=result.bands.astype(np.float32),
                            tile=np.array(t, dtype=np.int64), on_map=result.on_map,
                            halo=result.halo, reach=result.reach, elapsed=result.elapsed)
        os.replace(tmp, self._path(t.key))

    def load(self, key: str) -> dict[str, Any]:
        """A saved tile: ``bands`` (nb, rows, cols) float32 ascending northing, ``on_map``,
        ``halo``, ``reach``, ``elapsed``."""
        with np.load(self._path(key)) as f:
            return {k: f[k] if k == "bands" else f[k].item() if f[k].ndim == 0 else f[k]
                    for k in f.files}

    def remove(self) -> None:
        """Delete the store."""
        shutil.rmtree(self.root, ignore_errors=True)


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def open_store(out: Path, fp: dict, *, force: bool, finished: Sequence[str]) -> TileStore:
    """The tile store of a run into ``out``: resumed, new, or refused.

    Raises ValueError (the command line's one-line error) when a finished output (any of
    ``finished``, e.g. ``infomap.tif``) exists and there is no store, or when the store was
    made for another fingerprint; ``force`` removes both and starts afresh.
    """
    store = TileStore(out / STORE_NAME)
    old = store.manifest
    done = [out / f for f in finished if (out / f).exists()]
    if force:
        store.remove()
        for p in done:
            p.unlink()
        old = None
    elif old is None and store.root.exists():
        raise ValueError(f"{store.root} is not a tile store of bathy_fix infomap (no readable "
                         "manifest.json); remove it or pass --force")
    elif old is None and done:
        raise ValueError(f"{done[0]} is a finished fix-ability map; pass --force to "
                         "overwrite it")
    elif old is not None and old != fp:
        raise ValueError(f"{store.root} holds an unfinished run with other settings "
                         f"({_differences(old, fp)}); rerun with those settings to finish "
                         "it, or pass --force to discard it")
    if old is None:
        store.create(fp)
    return store


# ----------------------------------------------------------------------------- computing
def compute_tiles(store: TileStore, grid, tiles, scheduler, *, altitude: float, headings,
                  sensor, step: int, chunk_rays: int,
                  on_tile: Callable[[Any], None] | None = None,
                  progress: Callable[[int], Any] | None = None):
    """Compute the tiles the store lacks on ``scheduler``, saving each as it arrives.

    Returns the :class:`bathy_fix.batch.BatchReport` (tiles the store held are ``skipped``).
    ``on_tile(result)`` sees each TileResult after it is saved.
    """
    from ..batch import Task
    from ..core.infomap import infomap_tile

    kwargs = {"step": int(step), "chunk_rays": int(chunk_rays)}
    tasks = [Task(t.key, infomap_tile, (grid, t, float(altitude), np.asarray(headings),
                                        sensor), kwargs) for t in tiles]

    def keep(task, result) -> None:
        store.save(result)
        if on_tile is not None:
            on_tile(result)

    return scheduler.run(tasks, keep, skip=lambda task: store.has(task.key),
                         progress=progress)


def tile_counts(store: TileStore, tiles) -> tuple[int, np.ndarray, np.ndarray]:
    """(positions on the map, halos (T,) nodes, reaches (T,) m) of the stored tiles."""
    on_map, halos, reach = 0, [], []
    for t in tiles:
        d = store.load(t.key)
        on_map += int(d["on_map"])
        halos.append(int(d["halo"]))
        reach.append(float(d["reach"]))
    return on_map, np.array(halos), np.array(reach)


# ----------------------------------------------------------------------------- GeoTIFF
def write_tiles_geotiff(path: Path, store: TileStore, tiles, x: np.ndarray, y: np.ndarray,
                        crs, descriptions: Sequence[str], tags: dict[str, str], *,
                        tile: int, allow_missing: bool = False) -> None:
    """Write the stored tiles as a Cloud Optimized GeoTIFF (module docstring).

    The georeferencing is :func:`bathy_fix.core.mapio.write_geotiff`'s: north-up,
    pixel-is-area, pixel centres at the lattice positions ``x`` (nx,), ``y`` (ny,).  Tiles are
    written block by block into a tiled GeoTIFF of ``tile``-pixel blocks in the store, which
    GDAL then copies to ``path`` as a COG (both with a bounded block cache).
    ``allow_missing`` writes NaN for tiles the store lacks (benchmarks only).
    """
    import rasterio
    import rasterio.shutil
    from affine import Affine
    from rasterio.windows import Window

    ny, nx = y.size, x.size
    dx, dy = (x[-1] - x[0]) / (nx - 1), (y[-1] - y[0]) / (ny - 1)
    profile = dict(driver="GTiff", width=nx, height=ny, count=len(descriptions),
                   dtype="float32", crs=crs.to_wkt(), nodata=np.nan,
                   transform=Affine(dx, 0.0, x[0] - 0.5 * dx, 0.0, -dy, y[-1] + 0.5 * dy),
                   tiled=True, blockxsize=int(tile), blockysize=int(tile), compress="deflate",
                   predictor=3, zlevel=1, BIGTIFF="IF_SAFER")
    stage = store.root / "assembly.tif"
    with rasterio.Env(GTIFF_POINT_GEO_IGNORE="NO", GDAL_CACHEMAX=128):
        with rasterio.open(stage, "w", **profile) as ds:
            ds.update_tags(AREA_OR_POINT="Area", **tags)
            for t in tiles:
                if store.has(t.key):
                    bands = store.load(t.key)["bands"]
                elif allow_missing:
                    bands = np.full((len(descriptions),) + t.shape, np.nan, np.float32)
                else:
                    raise ValueError(f"tile {t.key} is missing from {store.root}")
                ds.write(bands[:, ::-1, :], window=Window(t.i0, ny - t.j1, t.shape[1],
                                                          t.shape[0]))
            for i, d in enumerate(descriptions, start=1):
                ds.set_band_description(i, str(d))
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        rasterio.shutil.copy(stage, tmp, driver="COG", COMPRESS="DEFLATE", LEVEL=9,
                             PREDICTOR="YES", BLOCKSIZE=256, OVERVIEW_RESAMPLING="NEAREST",
                             BIGTIFF="IF_SAFER")
    os.replace(tmp, path)
    stage.unlink()


# ----------------------------------------------------------------------------- statistics
def _keys(v: np.ndarray) -> np.ndarray:
    """float32 values -> uint32 keys in the same order (IEEE bits, sign folded)."""
    u = np.ascontiguousarray(v, dtype=np.float32).view(np.uint32)
    return np.where(u & np.uint32(0x80000000), ~u, u | np.uint32(0x80000000))


def _value(key: int) -> float:
    k = np.uint32(key)
    u = (k & np.uint32(0x7FFFFFFF)) if k & np.uint32(0x80000000) else ~k
    return float(np.array([u], dtype=np.uint32).view(np.float32)[0])


def exact_percentiles(chunks: Callable[[], Iterable[np.ndarray]],
                      qs: Sequence[float]) -> list[float] | None:
    """``np.percentile(values, qs)`` (linear) of float32 values seen in chunks, exactly.

    ``chunks()`` yields the values (finite float32 arrays) each time it is called; two passes
    (a 65,536-bin histogram of the upper 16 bits of the order-preserving keys, then of the
    lower 16 bits inside the bins that hold the ranks wanted) find the order statistics with
    memory independent of the count.  None when there are no values.
    """
    hist = np.zeros(1 << 16, dtype=np.int64)
    n = 0
    for c in chunks():
        k = _keys(c)
        hist += np.bincount(k >> 16, minlength=1 << 16)
        n += k.size
    if n == 0:
        return None
    # numpy's "linear" rule, operation for operation (so that the last bit agrees)
    pos = [(n - 1) * (float(q) / 100.0) for q in qs]
    ranks = sorted({r for p in pos for r in (math.floor(p), min(math.floor(p) + 1, n - 1))})
    cum = np.cumsum(hist)
    where = {r: int(np.searchsorted(cum, r, side="right")) for r in ranks}
    low = {b: np.zeros(1 << 16, dtype=np.int64) for b in set(where.values())}
    for c in chunks():
        k = _keys(c)
        hi = k >> 16
        for b, h in low.items():
            h += np.bincount(k[hi == b] & 0xFFFF, minlength=1 << 16)
    stat = {}
    for r, b in where.items():
        before = int(cum[b - 1]) if b > 0 else 0
        lo = int(np.searchsorted(np.cumsum(low[b]), r - before, side="right"))
        stat[r] = _value((b << 16) | lo)
    out = []
    for p in pos:
        r = math.floor(p)
        a, b = stat[r], stat[min(r + 1, n - 1)]
        t = p - r
        d = b - a
        out.append(b - d * (1 - t) if t >= 0.5 else a + d * t)
    return out


# ----------------------------------------------------------------------------- the figure
def preview(grid, store: TileStore, tiles, x: np.ndarray, y: np.ndarray, names, headings,
            altitude: float, max_nodes: int = PREVIEW_NODES):
    """A decimated (BathymetryMap, InfoMap) to draw: at most ``max_nodes`` a side.

    The map is every ``s``-th node (rows read a strip at a time), the fix-ability map every
    ``k``-th lattice position of the stored tiles; both whole below ``max_nodes``.
    """
    from ..core.bathymetry import BathymetryMap
    from ..core.infomap import InfoMap

    ny, nx = grid.shape
    s = max(1, math.ceil(max(ny, nx) / max_nodes))
    rows = []
    strip = max(s, 256 // s * s)
    for j0 in range(0, ny, strip):
        z = grid.read((j0, min(j0 + strip, ny)), (0, nx))
        rows.append(z[(-j0) % s::s, ::s].copy())  # not a view: the strip goes
    bmap = BathymetryMap.from_grid(grid.x[::s], grid.y[::s], np.vstack(rows), crs=grid.crs)
    k = max(1, math.ceil(max(y.size, x.size) / max_nodes))
    bands = np.full((len(names), len(range(0, y.size, k)), len(range(0, x.size, k))),
                    np.nan, dtype=np.float32)
    for t in tiles:
        b = store.load(t.key)["bands"]
        js = np.arange(t.j0 + (-t.j0) % k, t.j1, k)
        is_ = np.arange(t.i0 + (-t.i0) % k, t.i1, k)
        if js.size and is_.size:
            bands[:, (js // k)[:, None], (is_ // k)[None, :]] = \
                b[:, (js - t.j0)[:, None], (is_ - t.i0)[None, :]]
    im = InfoMap(x=x[::k], y=y[::k], bands=bands.astype(float), names=tuple(names),
                 headings=np.asarray(headings), altitude=float(altitude))
    return bmap, im
