"""Per-cell map uncertainty from survey products: where it is, which kind, onto the map's nodes.

``map_uncertainty_path`` names it (design §3.7):

* ``band:N`` -- band N of the map file itself (a BAG's uncertainty is band 2);
* a raster path -- a separate raster (GeoTIFF, ...; for a BAG file, its uncertainty band).

The values become a 1-sigma in metres:

* a BAG's metadata (``bag:verticalUncertaintyType``) says which kind its uncertainty band
  holds: ``rawStdDev``, ``cUBEStdDev`` and ``historicalStdDev`` are standard deviations;
  ``productUncert`` (NOAA's product uncertainty) and ``averageTVU`` (total vertical
  uncertainty) are stated at 95 % confidence and are divided by 1.96; ``unknown`` is taken as
  a standard deviation;
* another raster may say the same with a dataset or band tag ``UNCERTAINTY_KIND``
  (``std_dev`` or ``ci95``), and its unit with the band's unit (``m``, ``cm``, ``mm``);
  without them the values are standard deviations in metres.

A raster on the map's grid is used as it is.  One in the map's CRS on another grid is
resampled bilinearly onto the map's nodes (a node is NaN unless the four source nodes around
it are valid, or outside the raster's footprint).  One in another CRS is refused with a
reason: resampling across projections would move every value by the grid convergence and
the scale difference, which the user should do knowingly.  NaN and negative sigmas make the
node a hole and zero is floored at ``map_sigma`` (:meth:`BathymetryMap.with_uncertainty`).
"""

from __future__ import annotations

import os
import re
from typing import NamedTuple

import numpy as np

from bathy_fix.errors import MapError

from .mapio import read_grid

__all__ = ["BAG_KINDS", "UncertaintyGrid", "read_uncertainty", "sigma_factor"]

#: BAG vertical-uncertainty codes -> factor from the stored value to a 1-sigma.
BAG_KINDS = {
    "unknown": 1.0,
    "rawstddev": 1.0,
    "cubestddev": 1.0,
    "historicalstddev": 1.0,
    "productuncert": 1.0 / 1.96,
    "averagetvu": 1.0 / 1.96,
}
#: ``UNCERTAINTY_KIND`` tag values -> factor to a 1-sigma.
_TAG_KINDS = {"std_dev": 1.0, "stddev": 1.0, "sigma": 1.0, "ci95": 1.0 / 1.96,
              "95": 1.0 / 1.96, "tvu95": 1.0 / 1.96}
_UNITS = {"": 1.0, "m": 1.0, "metre": 1.0, "meter": 1.0, "metres": 1.0, "meters": 1.0,
          "cm": 0.01, "mm": 0.001}
_BAG_CODE = re.compile(r"BAG_VertUncertCode[^>]*codeListValue=\"([^\"]*)\"")


class UncertaintyGrid(NamedTuple):
    """A per-node 1-sigma on a map's nodes.

    Attributes
    ----------
    sigma : (ny, nx) ndarray, 1-sigma of each node's elevation (m); NaN = none
    kind : str, what the file said it holds ("rawStdDev", "ci95", "std_dev (default)", ...)
    factor : float, the conversion applied to the stored values (unit and kind)
    source : str, the file and band, and "resampled" when it was
    """

    sigma: np.ndarray
    kind: str
    factor: float
    source: str


def sigma_factor(kind: str, origin: str = "") -> float:
    """Factor from a stored uncertainty of ``kind`` (a BAG code or an UNCERTAINTY_KIND tag)
    to a 1-sigma; MapError naming ``origin`` for a kind it does not know."""
    k = kind.strip().lower().replace("_", "").replace("-", "")
    for table in (BAG_KINDS, {a.replace("_", ""): v for a, v in _TAG_KINDS.items()}):
        if k in table:
            return table[k]
    raise MapError(f"{origin or 'uncertainty'}: unknown uncertainty kind {kind!r} (known: "
                   f"{sorted(BAG_KINDS)} in a BAG, {sorted(_TAG_KINDS)} as UNCERTAINTY_KIND)")


def _file_kind(path: str, band: int) -> tuple[str, float]:
    """(kind, factor to a 1-sigma in metres) from a raster's metadata."""
    import rasterio

    with rasterio.open(path) as ds:
        if ds.driver == "BAG":
            xml = "".join(ds.tags(ns="xml:BAG").values())
            m = _BAG_CODE.search(xml)
            kind = m.group(1) if m else "unknown"
            return kind, sigma_factor(kind, f"BAG {path!r}")
        tags = {**ds.tags(), **ds.tags(band)}
        kind = next((v for k, v in tags.items() if k.upper() == "UNCERTAINTY_KIND"), None)
        unit = (ds.units[band - 1] if ds.units else "") or ""
    if unit.strip().lower() not in _UNITS:
        raise MapError(f"uncertainty raster {path!r} band {band}: unit {unit!r} is not one of "
                       f"{sorted(u for u in _UNITS if u)}")
    scale = _UNITS[unit.strip().lower()]
    if kind is None:
        return "std_dev (default)", scale
    return kind, scale * sigma_factor(kind, f"uncertainty raster {path!r}")


def _source_of(spec: str, map_path: str) -> tuple[str, int]:
    """(path, band) that ``map_uncertainty_path`` names."""
    m = re.fullmatch(r"band:(\d+)", spec.strip())
    if m:
        band = int(m.group(1))
        if band < 1:
            raise MapError(f"map_uncertainty_path {spec!r}: band must be >= 1")
        return map_path, band
    if not os.path.exists(spec):
        raise MapError(f"map_uncertainty_path {spec!r}: no such file (or use band:N for a "
                       "band of the map file)")
    return spec, 2 if spec.lower().endswith(".bag") else 1


def _on_nodes(g, x: np.ndarray, y: np.ndarray) -> np.ndarray | None:
    """The grid ``g``'s values at the nodes (x, y): as they are when the grids agree, else
    bilinear (NaN where a support node is NaN or off ``g``)."""
    tol = 1e-6 * max(abs(x[1] - x[0]), abs(y[1] - y[0]))
    if (g.x.size == x.size and g.y.size == y.size and np.allclose(g.x, x, atol=tol)
            and np.allclose(g.y, y, atol=tol)):
        return None
    from scipy.interpolate import RegularGridInterpolator

    f = RegularGridInterpolator((g.y, g.x), g.z, method="linear", bounds_error=False,
                                fill_value=np.nan)
    Y, X = np.meshgrid(y, x, indexing="ij")
    return f(np.column_stack([Y.ravel(), X.ravel()])).reshape(Y.shape)


def read_uncertainty(spec: str, map_path: str, x: np.ndarray, y: np.ndarray,
                     crs) -> UncertaintyGrid:
    """The per-node 1-sigma (m) that ``spec`` (``map_uncertainty_path``) names, on a map's
    nodes.

    Parameters
    ----------
    spec : str, ``band:N`` (a band of ``map_path``) or a raster path
    map_path : str, the map file
    x : (nx,) ndarray, the map's node eastings (m); y : (ny,) its node northings (m)
    crs : pyproj.CRS or None, the map's CRS

    Raises
    ------
    MapError
        No such file or band, an unknown kind or unit, another CRS, or a grid that does not
        overlap the map; the message names the file and the reason.
    """
    path, band = _source_of(spec, os.fspath(map_path))
    if path.lower().endswith(".npz"):
        raise MapError(f"map_uncertainty_path {spec!r}: an .npz map has no bands; give a "
                       "raster of the uncertainty")
    g = read_grid(path, band=band, crs=None if crs is None or path != map_path else crs)
    if crs is not None and g.crs is not None and not g.crs.equals(crs):
        raise MapError(f"uncertainty raster {path!r}: its CRS ({g.crs.name}) is not the map's "
                       f"({crs.name}); reproject it onto the map's grid first")
    kind, factor = _file_kind(path, band)
    resampled = _on_nodes(g, x, y)
    sigma = g.z if resampled is None else resampled
    if not np.isfinite(sigma).any():
        raise MapError(f"uncertainty raster {path!r} band {band}: no value on the map's grid "
                       "(no overlap, or all nodata)")
    source = f"{path} band {band}" + ("" if resampled is None else ", resampled onto the map")
    return UncertaintyGrid(np.ascontiguousarray(sigma * factor), kind, factor, source)
