"""Bathymetry maps: a gridded seafloor, its quadratic spline, and exact ray casting.

Frame: the map's projected CRS, x = easting, y = northing, z = up (m, REP-103 ENU);
seafloor elevations are negative below the vertical datum.  See docs/design.md §2-§3.

Holes (no-data nodes) stay holes: a knot cell is usable only if the 3 x 3 nodes around it
are all valid (those are the nodes its B-spline coefficients chiefly rest on).  Missing nodes
are filled with their nearest valid neighbour only to solve the global interpolation
system; every valid node is still interpolated exactly, and surface values inside unusable
cells are reported as NaN, never invented.
"""

from __future__ import annotations

from os import PathLike
from typing import NamedTuple

import numpy as np
import pyproj
from scipy import ndimage

from ..errors import MapError
from . import raycast as _rc
from .spline import QuadraticSpline

__all__ = ["BathymetryMap", "RayHits"]

#: Below this |D| (see RayHits) a hit is grazing: its Jacobian is reported as NaN.
GRAZING_D_MIN = 1e-9


class RayHits(NamedTuple):
    """First intersections of N rays with the seafloor.

    Attributes
    ----------
    t : (N,) ndarray, distance (m) from the origin to the first hit; NaN = none
    points : (N, 3) ndarray, hit points in the map frame (m); NaN rows where no hit
    jacobian : (N, 3) ndarray, dt/d(x0, y0, z0) by implicit differentiation (DESIGN 3.4):
        ``(-p_x, -p_y, 1) / D`` with ``D = p_x vx + p_y vy - vz``; NaN where no hit or grazing
    slope : (N, 2) ndarray, surface slopes (dz/dx, dz/dy) at the hit
    cos_incidence : (N,) ndarray, cosine of the angle between the ray and the surface
        normal at the hit (1 = head-on, 0 = grazing)
    """

    t: np.ndarray
    points: np.ndarray
    jacobian: np.ndarray
    slope: np.ndarray
    cos_incidence: np.ndarray


def _axis(name: str, v, source: str = "grid") -> np.ndarray:
    """Node axis ``name`` of the map from ``source`` (named in every error)."""
    a = np.asarray(v, dtype=float)
    if a.ndim != 1 or a.size < 3:
        raise MapError(f"map {source}: {name} must be a 1-D array of at least 3 node "
                       f"coordinates (the quadratic spline needs 3 x 3 nodes), got shape "
                       f"{a.shape}")
    if not np.all(np.isfinite(a)):
        raise MapError(f"map {source}: {name} contains NaN or inf")
    if not np.all(np.diff(a) > 0):
        raise MapError(f"map {source}: {name} must be strictly ascending")
    return a


def _projected_crs(crs) -> pyproj.CRS | None:
    if crs is None:
        return None
    try:
        c = pyproj.CRS.from_user_input(crs)
    except pyproj.exceptions.CRSError as exc:
        raise MapError(f"crs {crs!r} is not a coordinate reference system: {exc}") from None
    if not c.is_projected:
        raise MapError(f"crs {c.name!r} is not projected: bathy_fix needs a metric map frame "
                       "(x easting, y northing in metres); reproject the map (e.g. to UTM)")
    units = {ax.unit_name for ax in c.axis_info[:2]}
    if not units <= {"metre", "meter", "m"}:
        raise MapError(f"crs {c.name!r} has axis units {sorted(units)}, expected metres")
    return c


def _as_rays(name: str, v, n: int | None = None) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {np.shape(v)}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name} has {a.shape[0]} rows but origins has {n}")
    if not np.all(np.isfinite(a)):
        bad = np.flatnonzero(~np.isfinite(a).all(1))[:5].tolist()
        raise ValueError(f"{name} contains NaN or inf (rows {bad})")
    return np.ascontiguousarray(a)


class BathymetryMap:
    """A bathymetry grid, its interpolating quadratic spline, and a ray caster.

    Build with :meth:`from_grid` or :meth:`from_file`.

    Attributes
    ----------
    x : (nx,) ndarray, node eastings (m), strictly ascending
    y : (ny,) ndarray, node northings (m), strictly ascending
    z : (ny, nx) ndarray, node elevations (m, up), NaN = no data
    crs : pyproj.CRS or None (a local metric frame with no geodetic reference)
    spline : QuadraticSpline
    valid_cells : (ny - 2, nx - 2) bool ndarray, knot cells free of missing data
    source : str, where the map came from (file path or "grid")
    provenance : str, the file's driver and band and any reprojection applied
        (:attr:`bathy_fix.core.mapio.GridData.source`; ``source`` for a grid)
    resampling_sigma : float, vertical RMS error (m) the reprojection of a geographic file
        added (:func:`bathy_fix.core.mapio.resampling_rms`; 0 otherwise)
    uncertainty : (ny, nx) ndarray or None, per-node vertical 1-sigma of the map (m), from
        :meth:`with_uncertainty`; None: the uniform ``FixConfig.map_sigma`` alone
    """

    uncertainty: np.ndarray | None = None

    def __init__(self, x, y, z, crs=None, source: str = "grid") -> None:
        self.x = _axis("x", x, source)
        self.y = _axis("y", y, source)
        z = np.asarray(z, dtype=float)
        if z.shape != (self.y.size, self.x.size):
            raise MapError(f"z must have shape (ny, nx) = ({self.y.size}, {self.x.size}), "
                           f"got {z.shape} ({source})")
        finite = np.isfinite(z)
        if not finite.any():
            raise MapError(f"map has no valid elevation (all NaN): {source}")
        self.crs = _projected_crs(crs)
        self.source = source
        self.provenance = source
        self.resampling_sigma = 0.0
        filled = _fill_nearest(z, finite)
        self.spline = QuadraticSpline(self.x, self.y, filled)
        del filled
        self.z = np.where(finite, z, np.nan)
        # A cell is valid if the 3 x 3 nodes around its centre node are all valid.
        self.valid_cells = ndimage.minimum_filter(finite.astype(np.uint8), size=3,
                                                  mode="constant", cval=0)[1:-1, 1:-1]
        self.valid_cells = self.valid_cells.astype(bool)
        if not self.valid_cells.any():
            raise MapError(f"map has no 3 x 3 block of valid nodes, nothing to interpolate: "
                           f"{source}")
        self._zmax = float(np.nanmax(self.spline.coef))
        self._cellmax = _rc.cell_max(self.spline, self.valid_cells)
        self._blockmax = _rc.block_max(self._cellmax)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_grid(cls, x, y, z, crs=None) -> "BathymetryMap":
        """Map from node coordinates and elevations.

        Parameters
        ----------
        x : (nx,) array, strictly ascending node eastings (m), nx >= 3
        y : (ny,) array, strictly ascending node northings (m), ny >= 3
        z : (ny, nx) array, elevation (m, up), NaN = no data
        crs : anything pyproj.CRS accepts (e.g. "EPSG:32619"), projected in metres; None for
            a local frame (grid convergence is then taken as zero)
        """
        return cls(x, y, z, crs=crs, source="grid")

    @classmethod
    def from_file(cls, path: str | PathLike, crs=None, depth_positive: bool = False,
                  band: int = 1) -> "BathymetryMap":
        """Map from any raster GDAL reads (GeoTIFF, BAG, netCDF/GMT, ESRI ASCII, XYZ) or .npz.

        See :func:`bathy_fix.core.mapio.read_grid` for the rules (CRS, nodata, pixel-is-area
        vs pixel-is-point, reprojection of geographic rasters, depth vs elevation).
        """
        from .mapio import read_grid

        g = read_grid(path, crs=crs, depth_positive=depth_positive, band=band)
        m = cls(g.x, g.y, g.z, crs=g.crs, source=str(path))
        m.provenance = g.source
        m.resampling_sigma = float(g.resampling_sigma)
        return m

    def with_uncertainty(self, sigma, source: str = "") -> "BathymetryMap":
        """This map with a per-node vertical uncertainty (design §3.7).

        Parameters
        ----------
        sigma : (ny, nx) array, 1-sigma of each node's elevation (m), on this map's nodes.
            A node whose sigma is NaN or negative is not trusted: it becomes a hole (its
            cells give no hit, as missing elevations do).  Zero (and anything below
            ``FixConfig.map_sigma``) is floored at ``map_sigma`` where it is used.
        source : str, where ``sigma`` came from (for messages)

        Returns
        -------
        BathymetryMap, a new map; this one is unchanged.
        """
        u = np.asarray(sigma, dtype=float)
        if u.shape != self.z.shape:
            raise MapError(f"map uncertainty must have the map's shape {self.z.shape}, got "
                           f"{u.shape} ({source or 'array'})")
        bad = ~(np.isfinite(u) & (u >= 0))
        z = np.where(bad, np.nan, self.z)
        out = BathymetryMap(self.x, self.y, z, crs=self.crs, source=self.source)
        out.provenance, out.resampling_sigma = self.provenance, self.resampling_sigma
        out.uncertainty = np.ascontiguousarray(np.where(bad, np.nan, u))
        return out

    @property
    def uncertainty_arrays(self) -> tuple:
        """(usig (ny, nx), x (nx,), y (ny,)) for the compiled kernels; empty arrays without a
        per-cell uncertainty."""
        from .likelihood import NO_UNCERTAINTY

        if self.uncertainty is None:
            return NO_UNCERTAINTY
        return self.uncertainty, self.x, self.y

    def map_variance(self, x, y, floor: float) -> np.ndarray:
        """Map variance (m^2) at points (x, y) (same shapes): the per-node uncertainty
        interpolated bilinearly and floored at ``floor`` (m), or ``floor^2`` everywhere
        without one (and where the grid has no value)."""
        from .likelihood import map_variances

        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        if self.uncertainty is None:
            return np.full(x.shape, float(floor) ** 2)
        out = map_variances(self.uncertainty, self.x, self.y, float(floor),
                            np.ascontiguousarray(x.ravel()), np.ascontiguousarray(y.ravel()))
        return out.reshape(x.shape)

    # ------------------------------------------------------------------ geometry
    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) node counts."""
        return self.z.shape

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the nodes, m."""
        return float(self.x[0]), float(self.y[0]), float(self.x[-1]), float(self.y[-1])

    @property
    def spacing(self) -> tuple[float, float]:
        """Mean node spacing (dx, dy), m."""
        return float(np.mean(np.diff(self.x))), float(np.mean(np.diff(self.y)))

    def _valid_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        inside = (x >= self.x[0]) & (x <= self.x[-1]) & (y >= self.y[0]) & (y <= self.y[-1])
        ix, iy = self.spline.cell_index(x, y)
        return inside & self.valid_cells[iy, ix]

    def contains(self, x, y) -> np.ndarray:
        """True where (x, y) lies on the map in a cell with valid data."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        return self._valid_at(x, y)

    def elevation(self, x, y) -> np.ndarray:
        """Spline elevation (m, up) at (x, y): same shape as the broadcast inputs.

        NaN outside the map, in cells touched by missing data, and for non-finite inputs.
        """
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        return _rc.surface_heights(x, y, *self.kernel_arrays[:6])

    def gradient(self, x, y) -> np.ndarray:
        """Surface slopes (dz/dx, dz/dy) at (x, y): shape (..., 2), NaN where no data."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        ok = self._valid_at(x, y)
        out = np.full(x.shape + (2,), np.nan)
        out[ok, 0] = self.spline.evaluate(x[ok], y[ok], dx=1)
        out[ok, 1] = self.spline.evaluate(x[ok], y[ok], dy=1)
        return out

    def cell_coefficients(self, ix, iy) -> np.ndarray:
        """Eq (13) coefficients (..., 3, 3) of knot cells (ix, iy); see QuadraticSpline."""
        return self.spline.cell_coefficients(ix, iy)

    def cell_corner(self, ix, iy) -> np.ndarray:
        """Lower-left corners (..., 2) of knot cells (ix, iy), m."""
        return np.stack([self.spline.bx[np.asarray(ix)], self.spline.by[np.asarray(iy)]], -1)

    # ------------------------------------------------------------------ ray casting
    def raycast(self, origins, directions, max_range: float | None = None) -> RayHits:
        """Exact first intersection of rays with the spline seafloor (eqs 14-15).

        Parameters
        ----------
        origins : (N, 3) array, ray origins in the map frame (m); a (3,) array is one ray
        directions : (N, 3) array, ray directions in the map frame (normalised here; t is
            metres along the unit direction)
        max_range : float or None, hits farther than this (m) are reported as none

        Returns
        -------
        RayHits.  ``t`` is NaN where the ray leaves the map, enters a cell touched by missing
        data before hitting, goes farther than ``max_range``, or starts below the seafloor.
        """
        o = _as_rays("origins", origins)
        d = _as_rays("directions", directions, o.shape[0])
        norm = np.linalg.norm(d, axis=1)
        if np.any(norm < 1e-12):
            raise ValueError(f"directions has zero-length rows "
                             f"{np.flatnonzero(norm < 1e-12)[:5].tolist()}")
        d = np.ascontiguousarray(d / norm[:, None])
        if max_range is None:
            tmax = np.inf
        else:
            tmax = float(max_range)
            if not tmax > 0:
                raise ValueError(f"max_range must be positive, got {max_range!r}")
        raw = _rc.cast_rays(self.spline, self._cellmax, self._blockmax, self._zmax, o, d, tmax)
        return _hits_from_raw(raw, o, d)

    @property
    def kernel_arrays(self) -> tuple:
        """(bx, by, mx, my, coef, cellmax, blockmax, zmax): the arrays compiled kernels walk."""
        sp = self.spline
        return sp.bx, sp.by, sp.mx, sp.my, sp.coef, self._cellmax, self._blockmax, self._zmax

    def raycast_unchecked(self, origins: np.ndarray, directions: np.ndarray,
                          max_range: float = np.inf) -> RayHits:
        """:meth:`raycast` without input checks, for inner loops.

        ``origins``, ``directions``: (N, 3) C-contiguous float64, directions already unit and
        finite; ``max_range`` a positive float (inf for none).
        """
        raw = _rc.cast_rays(self.spline, self._cellmax, self._blockmax, self._zmax, origins,
                            directions, max_range)
        return _hits_from_raw(raw, origins, directions)

    def raycast_reference(self, origins, directions, max_range: float = 300.0,
                          step: float = 0.25) -> np.ndarray:
        """The paper's slow route (marching bracket + Brent on the spline); (N,) ranges (m).

        Evaluates the surface with scipy's own ``RectBivariateSpline(kx=2, ky=2, s=0)``, an
        implementation independent of this package's cell coefficients.  For tests and
        benchmarks only.
        """
        from scipy.interpolate import RectBivariateSpline

        o = _as_rays("origins", origins)
        d = _as_rays("directions", directions, o.shape[0])
        d = d / np.linalg.norm(d, axis=1)[:, None]
        if not hasattr(self, "_rbs"):
            # the same gap filling as the map's own spline, or cells next to holes differ
            filled = _fill_nearest(self.z, np.isfinite(self.z))
            self._rbs = RectBivariateSpline(self.y, self.x, filled, kx=2, ky=2, s=0)

        def surface(x, y):
            out = self._rbs.ev(y, x)
            out[~self._valid_at(x, y)] = np.nan
            return out

        return _rc.raycast_reference(surface, o, d, max_range, step)


def _fill_nearest(z: np.ndarray, finite: np.ndarray) -> np.ndarray:
    """z with each missing node replaced by its nearest valid node (z itself if complete)."""
    if finite.all():
        return z
    idx = ndimage.distance_transform_edt(~finite, return_distances=False, return_indices=True)
    return z[idx[0], idx[1]]


def _hits_from_raw(raw: np.ndarray, o: np.ndarray, d: np.ndarray) -> RayHits:
    t = raw[:, 0]
    slope = raw[:, 1:3].copy()
    D = slope[:, 0] * d[:, 0] + slope[:, 1] * d[:, 1] - d[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        jac = np.stack([-slope[:, 0], -slope[:, 1], np.ones_like(D)], axis=1) / D[:, None]
        cos_inc = D / np.sqrt(1.0 + slope[:, 0] ** 2 + slope[:, 1] ** 2)
    jac[~(D > GRAZING_D_MIN)] = np.nan
    points = o + t[:, None] * d
    return RayHits(t=t, points=points, jacobian=jac, slope=slope, cos_incidence=cos_inc)
