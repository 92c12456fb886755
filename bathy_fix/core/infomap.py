"""Fix-ability maps: the Cramér-Rao bound of a one-ping fix, evaluated before the mission.

The CRLB of a terrain fix depends only on the map, the sensor geometry and the noise model
(the paper's eqs 20-25), so it can be computed anywhere on the map in advance: to plan
routes through terrain that gives fixes, and to skip map-matching where it cannot help (the
paper's closing point).  The sensors come as a :class:`SensorModel`; the command line
builds one from the fix node's parameters.  This module evaluates the bound for many vehicle
positions at once: one batched ray cast of all positions x rays per chunk, and
``J = sum_i w_i grad t_i grad t_i^T`` per position with :func:`numpy.einsum`.  It is the
vectorised twin of :func:`bathy_fix.core.estimator.crlb` (equal to it to rounding) and uses
the same rules: rays that do not hit, that graze (``cos_incidence < min_cos_incidence``) or
reach beyond ``max_range`` carry no information, and a singular ``J`` is regularised with
:data:`~bathy_fix.core.estimator.UNOBSERVABLE_SIGMA`.

Noise before the mission
------------------------
No measurement exists when the map is planned, so the sonar range sigma is taken from the
*predicted* range, ``sigma_i = max(cv * t_i, sigma_min)``.  At a mission fix the estimator
takes it from the *measured* range (:func:`~bathy_fix.core.estimator.range_sigmas`); the two
agree in expectation.  The DVL altitude is a ray straight down with sigma ``dvl_sigma``; an
optional depth sensor adds ``1 / depth_sigma^2`` on z.

Frames and angles
-----------------
Positions are map-frame (x easting, y northing, z up; m).  Headings are the paper's heading
(rad, clockwise from north), referenced to true north unless ``heading_reference="grid"``:
as in the fix node, the grid convergence eta (:func:`bathy_fix.core.frames.grid_convergence`,
paper eq. 7) is evaluated at every position, so a true heading gamma points along the grid
bearing gamma + eta.  Pitch and roll are the paper's (nose up +, starboard down +); the
default is level flight.

What the bound does not see
---------------------------
The CRLB is local: it is the curvature of the likelihood at the true position.  It does not
see competing distant maxima (periodic sand waves, parallel ridges), where the estimator's
ambiguity test, not the bound, decides.  Occlusion jumps on rough relief also carry
information the derivatives miss: the bound is a planning figure, not a
guarantee.

Tiles
-----
A large map is computed tile by tile (:func:`infomap_tile`, :func:`lattice_tiles`): each
tile reads only a window of the map (:class:`bathy_fix.core.mapio.GridWindows`), its
positions plus a halo of ``ceil(reach / spacing) + SPLINE_MARGIN_NODES + 1`` nodes a side.
``reach`` is :func:`footprint_reach`: the horizontal distance no ray passes before its hit,
from the sensor's beams, lever arms and attitude, ``max_range`` and the drop from the
vehicle to the lowest seafloor in reach (known once the window is read, so a window that
turns out too small is widened).  The spline margin makes the window's own spline equal
the whole map's where the rays go (the interpolation's coefficients feel a window's edge
``SPLINE_DECAY`` times less per node inward).  Every position's figures depend on that
position alone, so tiled and whole-map results are the same bits, whatever the tile size,
order or machine that computes them.

Unobservable
------------
A position is *unobservable* where fewer than ``min_rays`` rays (sonar beams and DVL) hit
usably, or the 1-sigma semi-major axis of the horizontal error ellipse exceeds
``max_horizontal_sigma`` (the estimator's own "unobservable" rule; FixConfig's ``min_beams``
and ``max_horizontal_sigma`` by default), or the position is off the map / in a hole.  Its
summary values are NaN.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from .bathymetry import BathymetryMap
from .estimator import DVL, SONAR, FixConfig, Ping, cep_from_axes, ping_from_beams
from .estimator.bound import _invert_information
from .frames import grid_convergence, quat_from_hpr, quat_to_matrix, true_to_grid_matrix
from .sensors import (PAPER_DVL_SIGMA, PAPER_RANGE_CV, PAPER_RANGE_SIGMA_MIN, check_noise,
                      paper_beams, paper_scan_angles)

__all__ = [
    "ALL_HEADINGS_BANDS",
    "BAND_DESCRIPTIONS",
    "DEFAULT_SCAN_ANGLES",
    "DEFAULT_TILE",
    "SINGLE_HEADING_BANDS",
    "SPLINE_DECAY",
    "SPLINE_MARGIN_NODES",
    "Bounds",
    "InfoMap",
    "RouteBounds",
    "SensorModel",
    "Tile",
    "TileResult",
    "band_descriptions",
    "bounds_at",
    "cep_from_axes",
    "default_sensor",
    "ellipse_axes",
    "evaluate_route",
    "footprint_reach",
    "infomap",
    "infomap_tile",
    "infomap_tiled",
    "lattice_axes",
    "lattice_tiles",
    "positions_at_altitude",
    "predicted_ping",
    "route_samples",
    "sensor_ping",
    "summarize",
]

_HEADING_REFS = ("true_north", "grid")

#: Rays per batched ray cast (bounds memory to a few hundred MB; per-call overhead is
#: negligible at this size).
DEFAULT_CHUNK_RAYS = 1_000_000

#: LaserScan angles (rad, counter-clockwise) of the paper's sonar: 48 beams, 2.5 deg
#: (:func:`bathy_fix.core.sensors.paper_scan_angles`).
DEFAULT_SCAN_ANGLES = paper_scan_angles()


#: Bands of a single-heading map, in GeoTIFF order.
SINGLE_HEADING_BANDS = ("sigma_h", "cep90", "semi_major", "semi_minor", "orientation",
                        "sigma_z", "n_rays")

#: Bands of an all-headings map: the worst heading's figures, then means over headings.
ALL_HEADINGS_BANDS = ("sigma_h", "cep90", "semi_major", "semi_minor", "orientation",
                      "sigma_z", "n_rays", "sigma_h_mean", "cep90_mean", "worst_heading",
                      "observable_fraction")

#: GeoTIFF band descriptions (the all-headings map prefixes "worst heading: ").
BAND_DESCRIPTIONS = {
    "sigma_h": "predicted horizontal 1-sigma sqrt(Cxx+Cyy) (m), CRLB; NaN = unobservable",
    "cep90": "CEP90: radius (m) of the circle holding 90% of the horizontal error",
    "semi_major": "1-sigma error ellipse semi-major axis (m)",
    "semi_minor": "1-sigma error ellipse semi-minor axis (m)",
    "orientation": "error ellipse major-axis orientation (deg CCW from grid east, (-90, 90])",
    "sigma_z": "predicted vertical 1-sigma sqrt(Czz) (m)",
    "n_rays": "usable rays (sonar beams + DVL) that hit the map",
    "sigma_h_mean": "mean over headings of the horizontal 1-sigma (m), observable headings",
    "cep90_mean": "mean over headings of CEP90 (m), observable headings",
    "worst_heading": "heading with the largest horizontal 1-sigma (deg clockwise from north)",
    "observable_fraction": "fraction of the headings at which the fix is observable",
}


# ----------------------------------------------------------------------------- sensor model
@dataclass(frozen=True, eq=False, repr=False)
class SensorModel:
    """Sonar, DVL and noise of the vehicle, and the rules of a usable ray (frozen).

    Attributes
    ----------
    beams : (B, 3) ndarray, sonar beam unit vectors in ``sonar_link`` (FLU)
    sonar_mount_xyz : (3,) ndarray, sonar phase centre in ``base_link`` (FLU, m)
    sonar_mount_rotation : (3, 3) ndarray, sonar_link -> base_link rotation
    dvl : bool, include the DVL altitude ray (straight down in the world)
    dvl_mount_xyz : (3,) ndarray, DVL position in ``base_link`` (m)
    range_cv, range_sigma_min : sonar noise ``sigma = max(cv * range, sigma_min)`` (-, m)
    dvl_sigma : DVL altitude 1-sigma (m)
    map_sigma : the map's vertical uncertainty (m), added in quadrature to every ray's sigma
        as :class:`bathy_fix.core.estimator.FixConfig` ``map_sigma`` does for a fix
    depth_sigma : 1-sigma (m) of a depth sensor measuring z directly, or None (none used)
    noise : "gaussian" (weight 1/sigma^2) or "laplace" (2/sigma^2)
    heading_reference : "true_north" (apply grid convergence) or "grid"
    min_cos_incidence : rays meeting the seafloor more obliquely carry no information
    max_range : rays are cast at most this far (m)
    min_rays : fewer usable rays than this is unobservable
    max_horizontal_sigma : a 1-sigma semi-major axis above this (m) is unobservable
    """

    beams: np.ndarray
    sonar_mount_xyz: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sonar_mount_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    dvl: bool = True
    dvl_mount_xyz: np.ndarray = field(default_factory=lambda: np.zeros(3))
    range_cv: float = PAPER_RANGE_CV
    range_sigma_min: float = PAPER_RANGE_SIGMA_MIN
    dvl_sigma: float = PAPER_DVL_SIGMA
    map_sigma: float = FixConfig().map_sigma
    depth_sigma: float | None = None
    noise: str = "gaussian"
    heading_reference: str = "true_north"
    min_cos_incidence: float = FixConfig().min_cos_incidence
    max_range: float = 500.0
    min_rays: int = FixConfig().min_beams
    max_horizontal_sigma: float = FixConfig().max_horizontal_sigma

    def __post_init__(self) -> None:
        b = np.asarray(self.beams, dtype=float)
        if b.ndim != 2 or b.shape[1] != 3 or b.shape[0] < 1:
            raise ValueError(f"SensorModel.beams must have shape (B, 3), B >= 1, got {b.shape}")
        n = np.linalg.norm(b, axis=1)
        if not np.all(np.isfinite(b)) or np.any(n < 1e-12):
            raise ValueError("SensorModel.beams must be finite and non-zero")
        b = b / n[:, None]
        vec = {}
        for name in ("sonar_mount_xyz", "dvl_mount_xyz"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"SensorModel.{name} must be a finite (3,) vector (m), "
                                 f"got {getattr(self, name)!r}")
            vec[name] = v
        rot = np.asarray(self.sonar_mount_rotation, dtype=float)
        if (rot.shape != (3, 3) or not np.all(np.isfinite(rot))
                or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6)
                or np.linalg.det(rot) <= 0):
            raise ValueError("SensorModel.sonar_mount_rotation must be a (3, 3) rotation matrix")
        if not (math.isfinite(self.range_cv) and self.range_cv >= 0):
            raise ValueError(f"SensorModel.range_cv must be >= 0, got {self.range_cv!r}")
        for name in ("range_sigma_min", "dvl_sigma", "max_range", "max_horizontal_sigma"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"SensorModel.{name} must be finite and > 0, got {v!r}")
        if not (isinstance(self.map_sigma, (int, float)) and math.isfinite(self.map_sigma)
                and self.map_sigma >= 0):
            raise ValueError(f"SensorModel.map_sigma must be finite and >= 0, "
                             f"got {self.map_sigma!r}")
        if self.depth_sigma is not None and not (math.isfinite(self.depth_sigma)
                                                 and self.depth_sigma > 0):
            raise ValueError(f"SensorModel.depth_sigma must be > 0 or None, "
                             f"got {self.depth_sigma!r}")
        check_noise(self.noise, "SensorModel.noise")
        if self.heading_reference not in _HEADING_REFS:
            raise ValueError(f"SensorModel.heading_reference must be one of {_HEADING_REFS}, "
                             f"got {self.heading_reference!r}")
        if not 0 <= self.min_cos_incidence < 1:
            raise ValueError("SensorModel.min_cos_incidence must be in [0, 1), "
                             f"got {self.min_cos_incidence!r}")
        if isinstance(self.min_rays, bool) or int(self.min_rays) != self.min_rays \
                or self.min_rays < 1:
            raise ValueError(f"SensorModel.min_rays must be an integer >= 1, "
                             f"got {self.min_rays!r}")
        object.__setattr__(self, "beams", b)
        object.__setattr__(self, "sonar_mount_rotation", rot)
        for name, v in vec.items():
            object.__setattr__(self, name, v)

    @property
    def n_rays(self) -> int:
        """Rays per ping: sonar beams plus the DVL ray."""
        return self.beams.shape[0] + int(self.dvl)

    @property
    def kinds(self) -> np.ndarray:
        """(n_rays,) int8: SONAR per beam, then DVL."""
        k = np.full(self.n_rays, SONAR, dtype=np.int8)
        if self.dvl:
            k[-1] = DVL
        return k

    def __repr__(self) -> str:
        return f"SensorModel({self.describe()})"

    def describe(self) -> str:
        """One line for logs and file tags."""
        return (f"{self.beams.shape[0]} beams{' + DVL' if self.dvl else ''}, cv "
                f"{self.range_cv:g}, sigma_min {self.range_sigma_min:g} m, DVL sigma "
                f"{self.dvl_sigma:g} m, map sigma {self.map_sigma:g} m, {self.noise}, "
                f"heading {self.heading_reference}")


def default_sensor(**overrides: Any) -> SensorModel:
    """The paper's configuration (:mod:`bathy_fix.core.sensors`): the 48-beam cone.

    Azimuths ``-58.75 .. +58.75`` deg at 2.5 deg (the 120 deg fan), sonar and DVL at the
    vehicle origin with no mount rotation, cv 0.05, sigma_min 0.1 m, DVL sigma 0.1 m,
    Gaussian noise, true-north headings.  Keyword arguments override SensorModel fields.
    """
    return SensorModel(beams=paper_beams(), **overrides)


# ----------------------------------------------------------------------------- geometry
def _body_to_map(heading, pitch, roll, eta) -> np.ndarray:
    """(N, 3, 3) base_link -> map rotations; inputs broadcast to (N,)."""
    h, p, r, e = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, dtype=float))
                                       for v in (heading, pitch, roll, eta)))
    return true_to_grid_matrix(e) @ quat_to_matrix(quat_from_hpr(h, p, r))


def _etas(bmap: BathymetryMap, sensor: SensorModel, x: np.ndarray, y: np.ndarray,
          eta) -> np.ndarray:
    """Grid convergence (rad) at (x, y): zero (grid headings / no CRS), given, or eq. 7."""
    if sensor.heading_reference == "grid":
        return np.zeros(x.shape)
    if eta is not None:
        e = np.broadcast_to(np.asarray(eta, dtype=float), x.shape)
        if not np.all(np.isfinite(e)):
            raise ValueError("eta must be finite")
        return np.array(e)
    if bmap.crs is None or x.size == 0:
        return np.zeros(x.shape)
    e = np.asarray(grid_convergence(bmap.crs, x, y), dtype=float)
    return np.where(np.isfinite(e), e, 0.0)


def _rays(sensor: SensorModel, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Offsets and unit directions (N, n_rays, 3), map frame, for rotations R (N, 3, 3)."""
    body = sensor.beams @ sensor.sonar_mount_rotation.T            # (B, 3) in base_link
    dirs = body @ np.swapaxes(R, 1, 2)                             # (N, B, 3): R @ beam
    off = np.broadcast_to((R @ sensor.sonar_mount_xyz)[:, None, :], dirs.shape)
    if sensor.dvl:
        n = R.shape[0]
        d_dvl = np.broadcast_to(np.array([0.0, 0.0, -1.0]), (n, 1, 3))
        o_dvl = (R @ sensor.dvl_mount_xyz)[:, None, :]
        dirs = np.concatenate([dirs, d_dvl], axis=1)
        off = np.concatenate([off, o_dvl], axis=1)
    # rotations keep the unit beams unit (to ~1e-16): no renormalisation needed
    return np.ascontiguousarray(off), np.ascontiguousarray(dirs)


def _information(bmap: BathymetryMap, pos: np.ndarray, R: np.ndarray,
                 sensor: SensorModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fisher information (N, 3, 3), usable ray counts (N,) and ranges (N, n_rays).

    One batched ray cast of all positions x rays; ``pos`` (N, 3) finite.
    """
    off, dirs = _rays(sensor, R)
    n, k = dirs.shape[:2]
    org = np.ascontiguousarray((pos[:, None, :] + off).reshape(-1, 3))
    h = bmap.raycast_unchecked(org, np.ascontiguousarray(dirs.reshape(-1, 3)),
                               float(sensor.max_range))
    t = h.t.reshape(n, k)
    jac = h.jacobian.reshape(n, k, 3)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(t) & (h.cos_incidence.reshape(n, k) >= sensor.min_cos_incidence)
    ok &= np.isfinite(jac).all(axis=2)
    sig = np.maximum(sensor.range_cv * np.abs(np.nan_to_num(t)), sensor.range_sigma_min)
    if sensor.dvl:
        sig[:, -1] = sensor.dvl_sigma
    factor = 2.0 if sensor.noise == "laplace" else 1.0
    if bmap.uncertainty is None:
        w = np.where(ok, factor / (sig**2 + sensor.map_sigma**2), 0.0)
    else:  # per-cell map sigma at each hit, floored at map_sigma (design §3.7)
        hit = np.nan_to_num(h.points).reshape(n, k, 3)
        m2 = bmap.map_variance(hit[..., 0], hit[..., 1], sensor.map_sigma)
        w = np.where(ok, factor / (sig**2 + m2), 0.0)
    g = np.where(ok[:, :, None], jac, 0.0)
    J = np.einsum("nk,nki,nkj->nij", w, g, g, optimize=True)
    if sensor.depth_sigma is not None:
        J[:, 2, 2] += factor / sensor.depth_sigma**2
    return J, np.count_nonzero(ok, axis=1), t


def positions_at_altitude(bmap: BathymetryMap, x, y, altitude) -> np.ndarray:
    """Vehicle positions (..., 3) at ``altitude`` (m) above the seafloor: z = elevation + M.

    NaN z where (x, y) is off the map or in a hole.  Shapes of x, y, altitude broadcast.
    """
    x, y, a = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float),
                                  np.asarray(altitude, float))
    if not np.all(np.isfinite(a) & (a > 0)):
        raise ValueError(f"altitude must be finite and > 0 (m), got {np.unique(a)[:5]!r}")
    return np.stack([x, y, bmap.elevation(x, y) + a], axis=-1)


# ----------------------------------------------------------------------------- bound
class Bounds(NamedTuple):
    """CRLB at N positions.

    Attributes
    ----------
    covariance : (N, 3, 3) ndarray, CRLB (m^2), map frame (x, y, z); NaN rows where the
        position is not finite (off the map)
    n_rays : (N,) int ndarray, usable rays (sonar + DVL) per position
    """

    covariance: np.ndarray
    n_rays: np.ndarray


def _as_positions(positions) -> np.ndarray:
    p = np.asarray(positions, dtype=float)
    if p.ndim == 1:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions must have shape (N, 3), got {np.shape(positions)}")
    return p


def bounds_at(bmap: BathymetryMap, positions, heading, sensor: SensorModel | None = None,
              *, pitch=0.0, roll=0.0, eta=None, chunk_rays: int = DEFAULT_CHUNK_RAYS,
              progress: Callable[[int], Any] | None = None) -> Bounds:
    """Vectorised Cramér-Rao bound at many positions (equals estimator.crlb at each).

    Parameters
    ----------
    bmap : BathymetryMap
    positions : (N, 3) array, vehicle positions, map frame (m); rows with NaN (e.g. off the
        map, from :func:`positions_at_altitude`) give NaN covariance and 0 rays
    heading : float or (N,) array, rad, paper heading (clockwise from north), true north
        unless ``sensor.heading_reference == "grid"``
    sensor : SensorModel, default :func:`default_sensor`
    pitch, roll : float or (N,) array, rad (paper sign); default level
    eta : None (compute the grid convergence at every position, paper eq. 7), or float /
        (N,) array of it (rad); always 0 for ``heading_reference == "grid"``
    chunk_rays : rays per batched ray cast (memory bound)
    progress : optional callable, called with the number of positions finished per chunk

    Returns
    -------
    Bounds
    """
    sensor = default_sensor() if sensor is None else sensor
    p = _as_positions(positions)
    n = p.shape[0]
    vals = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, dtype=float))
                                 for v in (heading, pitch, roll)))
    if vals[0].size not in (1, n):
        raise ValueError(f"heading must be a scalar or have shape ({n},), "
                         f"got {np.shape(heading)}")
    h, pt, rl = (np.broadcast_to(v.reshape(-1), (n,)) for v in vals)
    if not (np.all(np.isfinite(h)) and np.all(np.isfinite(pt)) and np.all(np.isfinite(rl))):
        raise ValueError("heading, pitch and roll must be finite")
    good = np.isfinite(p).all(axis=1)
    e = np.zeros(n)
    e[good] = _etas(bmap, sensor, p[good, 0], p[good, 1],
                    None if eta is None else np.broadcast_to(eta, (n,))[good])
    cov = np.full((n, 3, 3), np.nan)
    cnt = np.zeros(n, dtype=np.int64)
    step = max(1, int(chunk_rays) // sensor.n_rays)
    idx = np.flatnonzero(good)
    for s in range(0, idx.size, step):
        sel = idx[s:s + step]
        R = _body_to_map(h[sel], pt[sel], rl[sel], e[sel])
        J, cnt[sel], _ = _information(bmap, p[sel], R, sensor)
        cov[sel] = _invert_information(J)
        if progress is not None:
            progress(int(sel.size))
    if progress is not None and idx.size < n:
        progress(int(n - idx.size))
    return Bounds(cov, cnt)


# ----------------------------------------------------------------------------- summaries
def ellipse_axes(cov) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised :func:`bathy_fix.core.estimator.error_ellipse` (1 sigma).

    Parameters
    ----------
    cov : (..., 2, 2) or (..., 3, 3) array, covariance (m^2); the x, y block is used

    Returns
    -------
    semi_major, semi_minor : (...) ndarray, m
    orientation : (...) ndarray, rad, of the major axis, counter-clockwise from +x (grid
        east), wrapped to (-pi/2, pi/2]
    NaN where the covariance is not finite.
    """
    c = np.asarray(cov, dtype=float)[..., :2, :2]
    shape = c.shape[:-2]
    c = c.reshape(-1, 2, 2)
    good = np.isfinite(c).all(axis=(1, 2))
    smaj = np.full(c.shape[0], np.nan)
    smin = np.full(c.shape[0], np.nan)
    ang = np.full(c.shape[0], np.nan)
    if good.any():
        cg = c[good]
        w, v = np.linalg.eigh(0.5 * (cg + np.swapaxes(cg, 1, 2)))
        w = np.maximum(w, 0.0)
        smaj[good], smin[good] = np.sqrt(w[:, 1]), np.sqrt(w[:, 0])
        a = np.arctan2(v[:, 1, 1], v[:, 0, 1])
        a = np.where(a > np.pi / 2, a - np.pi, a)
        ang[good] = np.where(a <= -np.pi / 2, a + np.pi, a)
    return smaj.reshape(shape), smin.reshape(shape), ang.reshape(shape)


def summarize(bounds: Bounds, sensor: SensorModel | None = None,
              mask: bool = True) -> dict[str, np.ndarray]:
    """Per-position figures of a :class:`Bounds` (the single-heading bands).

    ``mask=False`` keeps the figures of unobservable positions (e.g. the long axis of the
    ellipse along a ridge, up to the regularisation's UNOBSERVABLE_SIGMA).

    Returns
    -------
    dict of (N,) arrays: ``sigma_h`` sqrt(Cxx + Cyy), ``cep90``, ``semi_major``,
    ``semi_minor`` (m), ``orientation`` (deg CCW from grid east, (-90, 90]), ``sigma_z`` (m),
    ``n_rays`` (float), ``observable`` (bool).  With ``mask``, every figure is NaN where
    not observable (module docstring) except ``n_rays``.
    """
    sensor = default_sensor() if sensor is None else sensor
    C = bounds.covariance
    smaj, smin, ang = ellipse_axes(C)
    with np.errstate(invalid="ignore"):
        obs = ((bounds.n_rays >= sensor.min_rays) & np.isfinite(smaj)
               & (smaj <= sensor.max_horizontal_sigma))
        sig_h = np.sqrt(C[:, 0, 0] + C[:, 1, 1])
        sig_z = np.sqrt(C[:, 2, 2])
    out = {
        "sigma_h": sig_h,
        "cep90": cep_from_axes(smaj, smin, 0.9),
        "semi_major": smaj,
        "semi_minor": smin,
        "orientation": np.degrees(ang),
        "sigma_z": sig_z,
    }
    if mask:
        out = {k: np.where(obs, v, np.nan) for k, v in out.items()}
    out["n_rays"] = bounds.n_rays.astype(float)
    out["observable"] = obs
    return out


def _reduce_headings(per: list[dict[str, np.ndarray]], headings: np.ndarray) -> dict:
    """Worst (largest sigma_h; unobservable counts as worst) and mean over headings."""
    sh = np.stack([d["sigma_h"] for d in per], axis=1)                 # (N, H)
    bad = ~np.isfinite(sh)
    worst = np.argmax(np.where(bad, np.inf, sh), axis=1)
    rows = np.arange(sh.shape[0])
    out = {k: np.stack([d[k] for d in per], axis=1)[rows, worst]
           for k in ("sigma_h", "cep90", "semi_major", "semi_minor", "orientation", "sigma_z")}
    out["n_rays"] = np.min(np.stack([d["n_rays"] for d in per], axis=1), axis=1)
    cep = np.stack([d["cep90"] for d in per], axis=1)
    n_obs = np.count_nonzero(~bad, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out["sigma_h_mean"] = np.where(n_obs > 0, np.nansum(sh, axis=1) / n_obs, np.nan)
        out["cep90_mean"] = np.where(n_obs > 0, np.nansum(cep, axis=1) / n_obs, np.nan)
    out["worst_heading"] = np.degrees(headings[worst]) % 360.0
    out["observable_fraction"] = n_obs / sh.shape[1]
    out["observable"] = n_obs == sh.shape[1]
    return out


# ----------------------------------------------------------------------------- lattice
def lattice_axes(bmap: BathymetryMap, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Lattice node axes: every ``step``-th map node in x and y, starting at the first.

    A GeoTIFF written on these axes has its pixel centres at the lattice positions; for
    ``step = 1`` its georeferencing equals the map's.
    """
    if isinstance(step, bool) or int(step) != step or step < 1:
        raise ValueError(f"step must be an integer >= 1 (map cells), got {step!r}")
    step = int(step)
    x, y = bmap.x[::step], bmap.y[::step]
    if x.size < 2 or y.size < 2:
        raise ValueError(f"step {step} leaves a lattice of {x.size} x {y.size} nodes on a "
                         f"{bmap.shape[1]} x {bmap.shape[0]} map; need at least 2 x 2")
    return x, y


@dataclass(frozen=True)
class InfoMap:
    """A fix-ability map on a lattice of the bathymetry map's nodes.

    Attributes
    ----------
    x : (nx,) ndarray, lattice eastings (m), map frame
    y : (ny,) ndarray, lattice northings (m)
    bands : (nb, ny, nx) ndarray, ``bands[b, j, i]`` at ``(x[i], y[j])``; names below
    names : tuple of str, SINGLE_HEADING_BANDS or ALL_HEADINGS_BANDS
    headings : (H,) ndarray, rad, the headings evaluated (clockwise from north)
    altitude : float, m above the seafloor
    elapsed : float, s of computation
    """

    x: np.ndarray
    y: np.ndarray
    bands: np.ndarray
    names: tuple[str, ...]
    headings: np.ndarray
    altitude: float
    elapsed: float = 0.0

    def band(self, name: str) -> np.ndarray:
        """(ny, nx) band by name."""
        try:
            return self.bands[self.names.index(name)]
        except ValueError:
            raise ValueError(f"no band {name!r}; bands are {self.names}") from None

    @property
    def descriptions(self) -> tuple[str, ...]:
        """GeoTIFF band descriptions."""
        return band_descriptions(self.names, self.headings.size)


def band_descriptions(names: tuple[str, ...], n_headings: int) -> tuple[str, ...]:
    """GeoTIFF band descriptions ``"name: what it is"`` of bands ``names`` over
    ``n_headings`` headings (several: the worst heading's figures, "minimum" ray counts)."""
    multi = n_headings > 1
    worst = {"sigma_h", "cep90", "semi_major", "semi_minor", "orientation", "sigma_z"}
    out = []
    for n in names:
        d = BAND_DESCRIPTIONS[n]
        if multi and n in worst:
            d = "worst heading: " + d
        if multi and n == "n_rays":
            d = "minimum over headings: " + d
        out.append(f"{n}: {d}")
    return tuple(out)


def infomap(bmap: BathymetryMap, altitude: float, headings=0.0,
            sensor: SensorModel | None = None, *, step: int = 1, pitch: float = 0.0,
            roll: float = 0.0, chunk_rays: int = DEFAULT_CHUNK_RAYS,
            progress: Callable[[int], Any] | None = None) -> InfoMap:
    """The predicted fix bound on a lattice of map nodes, vehicle at ``altitude``.

    Parameters
    ----------
    bmap : BathymetryMap
    altitude : float, m above the seafloor (z = spline elevation + altitude)
    headings : float or (H,) array, rad (clockwise from north); with more than one the map
        holds the worst heading's figures and means over headings (ALL_HEADINGS_BANDS)
    sensor : SensorModel, default :func:`default_sensor`
    step : lattice step in map nodes (1 = every node)
    pitch, roll : rad, paper sign (level by default)
    chunk_rays : rays per batched ray cast
    progress : optional callable, called with the number of position-headings finished

    Returns
    -------
    InfoMap
    """
    import time

    t0 = time.perf_counter()
    sensor = default_sensor() if sensor is None else sensor
    a = _check_altitude(altitude)
    hs = _check_headings(headings)
    x, y = lattice_axes(bmap, step)
    bands, names = _lattice_bands(bmap, x, y, a, hs, sensor, pitch, roll, chunk_rays, progress)
    return InfoMap(x=x, y=y, bands=bands, names=names, headings=hs, altitude=a,
                   elapsed=time.perf_counter() - t0)


def _check_altitude(altitude) -> float:
    a = float(altitude)
    if not (math.isfinite(a) and a > 0):
        raise ValueError(f"altitude must be finite and > 0 (m), got {altitude!r}")
    return a


def _check_headings(headings) -> np.ndarray:
    hs = np.atleast_1d(np.asarray(headings, dtype=float)).reshape(-1)
    if hs.size < 1 or not np.all(np.isfinite(hs)):
        raise ValueError(f"headings must be finite, got {headings!r}")
    return hs


def _lattice_bands(bmap: BathymetryMap, x: np.ndarray, y: np.ndarray, a: float,
                   hs: np.ndarray, sensor: SensorModel, pitch: float, roll: float,
                   chunk_rays: int, progress: Callable[[int], Any] | None
                   ) -> tuple[np.ndarray, tuple[str, ...]]:
    """Bands (nb, ny, nx) at the positions ``(x[i], y[j])`` of ``bmap`` (any subset of its
    area), vehicle ``a`` m above the seafloor; and their names.

    Each position's figures depend on that position alone (one batched ray cast per chunk,
    per-position sums), so any partition of the positions gives the same bits.
    """
    xx, yy = np.meshgrid(x, y)
    pos = positions_at_altitude(bmap, xx.ravel(), yy.ravel(), a)
    good = np.isfinite(pos).all(axis=1)
    eta = np.zeros(pos.shape[0])
    eta[good] = _etas(bmap, sensor, pos[good, 0], pos[good, 1], None)
    names = SINGLE_HEADING_BANDS if hs.size == 1 else ALL_HEADINGS_BANDS
    bands = np.full((len(names), pos.shape[0]), np.nan)
    chunk = max(1, int(chunk_rays) // sensor.n_rays)
    idx = np.flatnonzero(good)
    for s in range(0, idx.size, chunk):
        sel = idx[s:s + chunk]
        per = []
        for h in hs:
            R = _body_to_map(h, pitch, roll, eta[sel])
            J, cnt, _ = _information(bmap, pos[sel], R, sensor)
            per.append(summarize(Bounds(_invert_information(J), cnt), sensor))
            if progress is not None:
                progress(int(sel.size))
        res = per[0] if hs.size == 1 else _reduce_headings(per, hs)
        for b, name in enumerate(names):
            bands[b, sel] = res[name]
    if progress is not None and idx.size < pos.shape[0]:
        progress(int((pos.shape[0] - idx.size) * hs.size))
    return bands.reshape(len(names), y.size, x.size), names


# ----------------------------------------------------------------------------- tiles
#: Per node, the factor by which a change of one node's B-spline coefficient falls off along
#: the grid: the root ``3 - 2 sqrt 2`` of ``z^2 - 6 z + 1``, the characteristic equation of
#: the interpolation system ``(c[i-1] + 6 c[i] + c[i+1]) / 8 = z[i]`` of the quadratic spline
#: with midpoint knots.
SPLINE_DECAY = 3.0 - 2.0 * math.sqrt(2.0)

#: Nodes of halo beyond the beams' footprint, so that a tile's own spline equals the whole
#: map's where its rays go: a window's edge changes the coefficients ``SPLINE_DECAY ** n``
#: times less ``n`` nodes in, and ``SPLINE_DECAY ** 24 = 4e-19``, below the rounding of
#: float64 coefficients unless a map's elevations are 1000 times smaller than its relief.
SPLINE_MARGIN_NODES = 24

#: Default tile side (lattice positions): 65,536 positions, ~2 s a heading on one core, and
#: a GeoTIFF block size.
DEFAULT_TILE = 256


def footprint_reach(sensor: SensorModel, drop: float, headings=0.0, *, pitch: float = 0.0,
                    roll: float = 0.0) -> float:
    """Horizontal distance (m) from the vehicle that no ray passes before its hit.

    A ray ``k`` leaves its origin (offset ``o_k`` from the vehicle, map frame) along the unit
    direction ``d_k`` and is cast at most ``max_range`` far.  A ray that descends
    (``d_k,z < 0``) has met the seafloor by the time it is below its lowest point, i.e.
    within ``t_k = (drop + o_k,z) / -d_k,z`` with ``drop`` the vehicle's height above that
    point; any other ray may go the whole ``max_range``.  So every ray stays within

        reach = max_k  |o_k,h| + |d_k,h| min(max_range, t_k)

    horizontally (``|.|_h``: the horizontal norm), for the sensor's beams and DVL at these
    ``headings``, ``pitch`` and ``roll`` (rad; the grid convergence turns about the vertical
    and changes no horizontal norm).  For the paper's 15 deg cone over a flat floor
    ``drop`` = altitude: ``reach = altitude / tan 15 deg`` = 3.73 altitude.

    Parameters
    ----------
    sensor : SensorModel
    drop : float, m, >= 0; ``inf`` (unknown floor) gives the max_range bound
    headings : float or (H,) array, rad;  pitch, roll : float, rad (paper sign)
    """
    d = float(drop)
    if not d >= 0:
        raise ValueError(f"drop must be >= 0 (m), got {drop!r}")
    hs = _check_headings(headings)
    R = _body_to_map(hs, pitch, roll, np.zeros(hs.size))
    off, dirs = _rays(sensor, R)                                     # (H, k, 3)
    t = np.full(dirs.shape[:2], float(sensor.max_range))
    down = dirs[..., 2] < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t_down = np.maximum(d + off[..., 2], 0.0) / -dirs[..., 2]
    t[down] = np.minimum(t[down], t_down[down])
    reach = np.hypot(off[..., 0], off[..., 1]) + np.hypot(dirs[..., 0], dirs[..., 1]) * t
    return float(np.max(reach))


class Tile(NamedTuple):
    """A block of lattice positions computed as one task.

    Attributes
    ----------
    row, col : tile indices, north-up (row 0 holds the northernmost positions), as the
        blocks of the GeoTIFF written from them
    j0, j1, i0, i1 : the lattice positions ``j0 <= j < j1`` (ascending northing) and
        ``i0 <= i < i1`` (ascending easting)
    """

    row: int
    col: int
    j0: int
    j1: int
    i0: int
    i1: int

    @property
    def key(self) -> str:
        """A stable name, e.g. ``r00003c00012``."""
        return f"r{self.row:05d}c{self.col:05d}"

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) of lattice positions."""
        return self.j1 - self.j0, self.i1 - self.i0


def lattice_tiles(shape: tuple[int, int], size: int = DEFAULT_TILE) -> list[Tile]:
    """The tiles of a lattice of ``shape`` (ny, nx) positions, ``size`` x ``size`` each.

    Tiles start at the lattice's north-west corner (the GeoTIFF's first pixel), so that each
    is whole blocks of a GeoTIFF with ``size``-pixel blocks; the last row and column of tiles
    may be smaller.  Ordered row by row from the north.
    """
    ny, nx = (int(v) for v in shape)
    if isinstance(size, bool) or int(size) != size or size < 1:
        raise ValueError(f"tile size must be an integer >= 1 (positions), got {size!r}")
    if ny < 1 or nx < 1:
        raise ValueError(f"lattice shape must be positive, got {shape!r}")
    size = int(size)
    out = []
    for r, top in enumerate(range(0, ny, size)):
        j1 = ny - top
        j0 = max(j1 - size, 0)
        for c, i0 in enumerate(range(0, nx, size)):
            out.append(Tile(r, c, j0, j1, i0, min(i0 + size, nx)))
    return out


class TileResult(NamedTuple):
    """The bands of one tile and how they were computed.

    Attributes
    ----------
    tile : Tile
    bands : (nb, rows, cols) ndarray, float64, ``bands[b, j, i]`` at lattice position
        ``(tile.j0 + j, tile.i0 + i)``; NaN as in :class:`InfoMap`
    names : tuple of str, the band names
    on_map : int, positions of the tile on the map (finite seafloor under them)
    halo : int, nodes read around the tile's nodes (each side, before clipping at the map)
    reach : float, m, the footprint the halo covers (:func:`footprint_reach`)
    elapsed : float, s
    """

    tile: Tile
    bands: np.ndarray
    names: tuple[str, ...]
    on_map: int
    halo: int
    reach: float
    elapsed: float


def _usable(z: np.ndarray) -> bool:
    """True if z has a 3 x 3 block of valid nodes (a knot cell BathymetryMap can use)."""
    from scipy import ndimage

    f = np.isfinite(z)
    if z.shape[0] < 3 or z.shape[1] < 3 or not f.any():
        return False
    return bool(ndimage.minimum_filter(f.astype(np.uint8), size=3, mode="constant",
                                       cval=0)[1:-1, 1:-1].any())


def _window(grid, tile: Tile, step: int, halo: int) -> tuple[int, int, int, int]:
    """Node window (j0, j1, i0, i1) of the tile's nodes plus ``halo`` nodes, in the grid."""
    ny, nx = grid.shape
    return (max(tile.j0 * step - halo, 0), min((tile.j1 - 1) * step + halo + 1, ny),
            max(tile.i0 * step - halo, 0), min((tile.i1 - 1) * step + halo + 1, nx))


def infomap_tile(grid, tile: Tile, altitude: float, headings=0.0,
                 sensor: SensorModel | None = None, *, step: int = 1, pitch: float = 0.0,
                 roll: float = 0.0, chunk_rays: int = DEFAULT_CHUNK_RAYS,
                 halo: int | None = None) -> TileResult:
    """The fix bound at one tile's lattice positions, from a window of the map.

    The window is the tile's nodes plus a halo on each side: the beams' footprint
    :func:`footprint_reach` in nodes, plus :data:`SPLINE_MARGIN_NODES` so that the window's
    own spline equals the whole map's along every ray, plus one node for the window's edge
    knot cell.  The footprint needs the drop from the vehicle to the lowest seafloor the rays
    can meet, which is known only once the window is read: the first window assumes a flat
    floor (drop = altitude); the drop is then taken from the window (highest vehicle z of the
    tile minus the lowest B-spline coefficient of the window, below which the spline cannot
    go), and the window is widened and read again until it covers the footprint of that
    drop (or the whole map).  The window depends only on the tile and the map, so the tile's
    bands are the same bits wherever and in whatever order tiles are computed, and equal to
    :func:`infomap` of the whole map at those positions (the test suite checks it bit for
    bit).

    Parameters
    ----------
    grid : :class:`bathy_fix.core.mapio.GridWindows` (or any object with ``x``, ``y``,
        ``crs``, ``shape`` and ``read(rows, cols)``)
    tile : Tile of :func:`lattice_tiles` of the lattice ``lattice_axes(grid, step)``
    altitude, headings, sensor, step, pitch, roll, chunk_rays : as :func:`infomap`
    halo : nodes, or None (computed as above); a fixed halo is for studies and tests

    Returns
    -------
    TileResult
    """
    import time

    t0 = time.perf_counter()
    sensor = default_sensor() if sensor is None else sensor
    a = _check_altitude(altitude)
    hs = _check_headings(headings)
    x, y = lattice_axes(grid, step)
    if not (0 <= tile.j0 < tile.j1 <= y.size and 0 <= tile.i0 < tile.i1 <= x.size):
        raise ValueError(f"tile {tile} lies outside the {y.size} x {x.size} lattice")
    tx, ty = x[tile.i0:tile.i1], y[tile.j0:tile.j1]
    spacing = float(min(np.min(np.diff(grid.x)), np.min(np.diff(grid.y))))
    reach = footprint_reach(sensor, a, hs, pitch=pitch, roll=roll)
    while True:
        h = halo if halo is not None else \
            math.ceil(reach / spacing) + SPLINE_MARGIN_NODES + 1
        w = _window(grid, tile, step, h)
        z = grid.read(w[:2], w[2:])
        if not _usable(z):
            names = SINGLE_HEADING_BANDS if hs.size == 1 else ALL_HEADINGS_BANDS
            bands = np.full((len(names),) + tile.shape, np.nan)
            return TileResult(tile, bands, names, 0, h, reach, time.perf_counter() - t0)
        wmap = BathymetryMap.from_grid(grid.x[w[2]:w[3]], grid.y[w[0]:w[1]], z, crs=grid.crs)
        if halo is not None:
            break
        zv = positions_at_altitude(wmap, *np.meshgrid(tx, ty), a)[..., 2]
        if not np.isfinite(zv).any():
            break
        drop = float(np.nanmax(zv)) - float(np.min(wmap.spline.coef))
        need = footprint_reach(sensor, max(drop, 0.0), hs, pitch=pitch, roll=roll)
        if need <= reach or w == (0, grid.shape[0], 0, grid.shape[1]):
            break
        reach = need
    bands, names = _lattice_bands(wmap, tx, ty, a, hs, sensor, pitch, roll, chunk_rays, None)
    on_map = int(np.count_nonzero(np.isfinite(
        positions_at_altitude(wmap, *np.meshgrid(tx, ty), a)[..., 2])))
    return TileResult(tile, bands, names, on_map, h, reach, time.perf_counter() - t0)


def infomap_tiled(grid, altitude: float, headings=0.0, sensor: SensorModel | None = None, *,
                  step: int = 1, tile: int = DEFAULT_TILE, pitch: float = 0.0,
                  roll: float = 0.0, chunk_rays: int = DEFAULT_CHUNK_RAYS,
                  progress: Callable[[int], Any] | None = None) -> InfoMap:
    """:func:`infomap` of a map read tile by tile (:func:`infomap_tile`), in this process.

    Reading and computing take memory by the tile, but the result is assembled here, so
    this is for maps whose fix-ability map fits in memory; ``bathy_fix infomap`` writes the
    tiles to a GeoTIFF instead.  ``progress`` is called with the positions of each finished
    tile.  Equal to ``infomap(BathymetryMap.from_file(...), ...)`` bit for bit.
    """
    import time

    t0 = time.perf_counter()
    hs = _check_headings(headings)
    x, y = lattice_axes(grid, step)
    names = SINGLE_HEADING_BANDS if hs.size == 1 else ALL_HEADINGS_BANDS
    bands = np.full((len(names), y.size, x.size), np.nan)
    for t in lattice_tiles((y.size, x.size), tile):
        r = infomap_tile(grid, t, altitude, hs, sensor, step=step, pitch=pitch, roll=roll,
                         chunk_rays=chunk_rays)
        bands[:, t.j0:t.j1, t.i0:t.i1] = r.bands
        if progress is not None:
            progress(t.shape[0] * t.shape[1])
    return InfoMap(x=x, y=y, bands=bands, names=names, headings=hs,
                   altitude=_check_altitude(altitude), elapsed=time.perf_counter() - t0)


# ----------------------------------------------------------------------------- pings
def sensor_ping(sensor: SensorModel, ranges, altitude, heading: float, *, eta: float = 0.0,
                pitch: float = 0.0, roll: float = 0.0, z: float | None = None) -> Ping:
    """An estimator :class:`~bathy_fix.core.estimator.Ping` of this sensor's rays.

    Parameters
    ----------
    ranges : (B,) measured sonar ranges (m), NaN = none
    altitude : DVL altitude (m) or None (ignored when the sensor has no DVL)
    heading, pitch, roll : rad, paper attitude (heading true unless grid-referenced)
    eta : grid convergence (rad) at the vehicle; ignored for grid-referenced headings
    z : depth-sensor z (m, map frame) when the sensor has one
    """
    q = quat_from_hpr(float(heading), float(pitch), float(roll))
    e = 0.0 if sensor.heading_reference == "grid" else float(eta)
    return ping_from_beams(
        sensor.beams, ranges, mount_xyz=sensor.sonar_mount_xyz,
        mount_rotation=sensor.sonar_mount_rotation, attitude_q=q, eta=e,
        range_cv=sensor.range_cv, range_sigma_min=sensor.range_sigma_min,
        altitude=altitude if sensor.dvl else None, dvl_mount_xyz=sensor.dvl_mount_xyz,
        dvl_sigma=sensor.dvl_sigma, z=z if sensor.depth_sigma is not None else None,
        z_sigma=sensor.depth_sigma if sensor.depth_sigma is not None else 0.1)


def predicted_ping(bmap: BathymetryMap, position, heading: float,
                   sensor: SensorModel | None = None, *, pitch: float = 0.0,
                   roll: float = 0.0, eta: float | None = None) -> Ping:
    """The noise-free ping the sensor would record at ``position`` (ranges = predictions).

    ``estimator.crlb(bmap, predicted_ping(...), position, noise=sensor.noise,
    min_cos_incidence=sensor.min_cos_incidence, max_range=sensor.max_range)`` equals
    :func:`bounds_at` there; a cross-check and a start for Monte Carlo studies.
    """
    sensor = default_sensor() if sensor is None else sensor
    p = _as_positions(position)[0]
    if not np.all(np.isfinite(p)):
        raise ValueError(f"position must be finite, got {position!r}")
    e = float(_etas(bmap, sensor, p[:1], p[1:2], eta)[0])
    R = _body_to_map(heading, pitch, roll, e)
    _, _, t = _information(bmap, p[None, :], R, sensor)
    t = t[0]
    b = sensor.beams.shape[0]
    return sensor_ping(sensor, t[:b], t[b] if sensor.dvl else None, heading, eta=e,
                       pitch=pitch, roll=roll, z=p[2])


# ----------------------------------------------------------------------------- routes
def route_samples(waypoints, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points every ``spacing`` metres along a polyline, plus every waypoint.

    Parameters
    ----------
    waypoints : (W, 2) array, map-frame (x, y) (m), W >= 2, consecutive points distinct
    spacing : float, m, > 0

    Returns
    -------
    distance : (S,) ndarray, along-track distance (m), ascending, 0 .. route length
    xy : (S, 2) ndarray, sample positions (m)
    leg : (S,) int ndarray, index of the leg (waypoint i -> i + 1) of each sample; a sample
        at a waypoint belongs to the leg that starts there (the last one to the last leg)
    """
    w = np.asarray(waypoints, dtype=float)
    if w.ndim != 2 or w.shape[1] != 2 or w.shape[0] < 2:
        raise ValueError(f"waypoints must have shape (W, 2) with W >= 2, got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("waypoints must be finite")
    if not (math.isfinite(spacing) and spacing > 0):
        raise ValueError(f"spacing must be > 0 (m), got {spacing!r}")
    seg = np.hypot(*np.diff(w, axis=0).T)
    if np.any(seg <= 0):
        i = int(np.flatnonzero(seg <= 0)[0])
        raise ValueError(f"waypoints {i} and {i + 1} coincide ({w[i].tolist()})")
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    d = np.unique(np.concatenate([np.arange(0.0, cum[-1], spacing), cum]))
    leg = np.clip(np.searchsorted(cum, d, side="right") - 1, 0, seg.size - 1)
    f = (d - cum[leg]) / seg[leg]
    xy = w[leg] + f[:, None] * (w[leg + 1] - w[leg])
    return d, xy, leg


class RouteBounds(NamedTuple):
    """Predicted fix quality along a route (all arrays (S,)).

    Attributes
    ----------
    distance : along-track distance (m);  x, y, z : sample positions (m, map frame)
    altitude : m above the seafloor;  heading : rad, true (or grid), clockwise from north
    leg : index of the route leg
    sigma_h, cep90, semi_major, semi_minor, sigma_z : m, NaN = unobservable
    orientation : deg CCW from grid east;  n_rays : usable rays
    worth_fixing : bool, observable and sigma_h <= worth_sigma
    worth_sigma : float, the threshold used (m)
    """

    distance: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    altitude: np.ndarray
    heading: np.ndarray
    leg: np.ndarray
    sigma_h: np.ndarray
    cep90: np.ndarray
    semi_major: np.ndarray
    semi_minor: np.ndarray
    orientation: np.ndarray
    sigma_z: np.ndarray
    n_rays: np.ndarray
    worth_fixing: np.ndarray
    worth_sigma: float


def evaluate_route(bmap: BathymetryMap, waypoints, altitude, *, spacing: float = 5.0,
                   headings=None, sensor: SensorModel | None = None,
                   worth_sigma: float = 3.0, pitch: float = 0.0, roll: float = 0.0,
                   chunk_rays: int = DEFAULT_CHUNK_RAYS) -> RouteBounds:
    """Predicted one-ping fix bound along a planned route, and where fixes are worth it.

    Parameters
    ----------
    bmap : BathymetryMap
    waypoints : (W, 2) array, map-frame (x, y) (m)
    altitude : float or (W,) array, m above the seafloor at each waypoint (linear between)
    spacing : m between samples (every waypoint is sampled too)
    headings : None, float or (W,) array, rad, paper heading of the leg starting at each
        waypoint (the last entry is unused); NaN entries (or None) mean "along the leg": the
        vehicle points along the leg's grid bearing (for true-north headings the heading is
        that bearing minus the grid convergence)
    sensor : SensorModel, default :func:`default_sensor`
    worth_sigma : m; samples with an observable sigma_h at or below it are worth fixing
    pitch, roll : rad, paper sign

    Returns
    -------
    RouteBounds
    """
    sensor = default_sensor() if sensor is None else sensor
    if not (math.isfinite(worth_sigma) and worth_sigma > 0):
        raise ValueError(f"worth_sigma must be > 0 (m), got {worth_sigma!r}")
    w = np.asarray(waypoints, dtype=float)
    dist, xy, leg = route_samples(w, spacing)
    nw = w.shape[0]
    alt_w = np.broadcast_to(np.asarray(altitude, dtype=float), (nw,)) \
        if np.ndim(altitude) == 0 else np.asarray(altitude, dtype=float)
    if alt_w.shape != (nw,) or not np.all(np.isfinite(alt_w) & (alt_w > 0)):
        raise ValueError(f"altitude must be > 0 (m), a scalar or one per waypoint ({nw}), "
                         f"got {altitude!r}")
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(w, axis=0).T))])
    alt = np.interp(dist, cum, alt_w)
    if headings is None:
        hw = np.full(nw, np.nan)
    else:
        hw = np.broadcast_to(np.asarray(headings, dtype=float), (nw,)) \
            if np.ndim(headings) == 0 else np.asarray(headings, dtype=float)
        if hw.shape != (nw,):
            raise ValueError(f"headings must be a scalar or one per waypoint ({nw}), "
                             f"got shape {np.shape(headings)}")
    pos = positions_at_altitude(bmap, xy[:, 0], xy[:, 1], alt)
    good = np.isfinite(pos).all(axis=1)
    eta = np.zeros(dist.size)
    eta[good] = _etas(bmap, sensor, pos[good, 0], pos[good, 1], None)
    d = np.diff(w, axis=0)
    bearing = np.arctan2(d[:, 0], d[:, 1])[leg]            # grid bearing of each leg
    along = bearing - (eta if sensor.heading_reference == "true_north" else 0.0)
    given = hw[leg]
    heading = np.where(np.isfinite(given), given, along) % (2 * np.pi)
    b = bounds_at(bmap, pos, heading, sensor, pitch=pitch, roll=roll, eta=eta,
                  chunk_rays=chunk_rays)
    s = summarize(b, sensor)
    worth = s["observable"] & (s["sigma_h"] <= worth_sigma)
    return RouteBounds(distance=dist, x=xy[:, 0], y=xy[:, 1], z=pos[:, 2], altitude=alt,
                       heading=heading, leg=leg, sigma_h=s["sigma_h"], cep90=s["cep90"],
                       semi_major=s["semi_major"], semi_minor=s["semi_minor"],
                       orientation=s["orientation"], sigma_z=s["sigma_z"],
                       n_rays=b.n_rays, worth_fixing=worth, worth_sigma=float(worth_sigma))
