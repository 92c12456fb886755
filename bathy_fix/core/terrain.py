"""Synthetic seafloor terrain on regular grids, for tests, simulations and the demo map.

Every generator returns a :class:`Terrain` ``(x, y, z)`` in node coordinates (the
convention of :mod:`bathy_fix.core.mapio`): ``x`` (nx,) and ``y`` (ny,) ascending node
eastings/northings (m), ``z`` (ny, nx) elevation (m, up; negative below datum), ``z[j, i]``
at ``(x[i], y[j])``. Grids are given by ``extent=(width, height)`` (m, the span from the first
to the last node), ``spacing`` (m) and ``origin=(x0, y0)`` (m, the first node), so
``nx = round(width / spacing) + 1``. Analytic generators are written relative to the grid
centre ``(xc, yc)``; random ones take a ``seed`` and are deterministic given it
(:func:`numpy.random.default_rng`).

:func:`demo_bay` builds the shipped test site (``maps/demo_bay.tif``); :data:`DEMO_REGIONS`
names its flat, sloping and rough parts.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

__all__ = [
    "Terrain",
    "Region",
    "grid_axes",
    "flat",
    "plane",
    "biquadratic",
    "ridges",
    "single_ridge",
    "rough",
    "demo_bay",
    "DEMO_CRS",
    "DEMO_ORIGIN",
    "DEMO_SPACING",
    "DEMO_SHAPE",
    "DEMO_REGIONS",
]


class Terrain(NamedTuple):
    """A gridded surface: ``x`` (nx,) m, ``y`` (ny,) m, ``z`` (ny, nx) elevation m (up)."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray


def grid_axes(
    extent: Sequence[float] = (500.0, 500.0),
    spacing: float = 5.0,
    origin: Sequence[float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Node axes of a regular grid.

    Parameters
    ----------
    extent : (2,) float
        ``(width, height)`` (m) spanned from the first to the last node; must be > 0 and
        (to within 1e-6) a multiple of ``spacing``.
    spacing : float
        Node spacing (m), > 0, same in x and y.
    origin : (2,) float
        ``(x0, y0)`` (m) of the first node (south-west corner).

    Returns
    -------
    x : (nx,) ndarray
        ``x0 + spacing * arange(nx)``.
    y : (ny,) ndarray
        ``y0 + spacing * arange(ny)``.
    """
    spacing = float(spacing)
    if not (math.isfinite(spacing) and spacing > 0):
        raise ValueError(f"spacing must be a positive finite number (m), got {spacing!r}")
    ext = np.asarray(extent, dtype=float)
    org = np.asarray(origin, dtype=float)
    if ext.shape != (2,) or not np.all(np.isfinite(ext)) or np.any(ext <= 0):
        raise ValueError(f"extent must be (width, height) > 0 in metres, got {extent!r}")
    if org.shape != (2,) or not np.all(np.isfinite(org)):
        raise ValueError(f"origin must be finite (x0, y0) in metres, got {origin!r}")
    n = np.rint(ext / spacing).astype(int)
    if np.any(np.abs(n * spacing - ext) > 1e-6 * np.maximum(ext, 1.0)):
        raise ValueError(f"extent {tuple(ext)} must be a multiple of spacing {spacing}")
    x = org[0] + spacing * np.arange(n[0] + 1)
    y = org[1] + spacing * np.arange(n[1] + 1)
    return x, y


def _mesh(extent, spacing, origin):
    x, y = grid_axes(extent, spacing, origin)
    xc, yc = 0.5 * (x[0] + x[-1]), 0.5 * (y[0] + y[-1])
    u, v = np.meshgrid(x - xc, y - yc)  # (ny, nx), relative to the centre
    return x, y, u, v


def flat(
    elevation: float = -20.0,
    *,
    extent: Sequence[float] = (500.0, 500.0),
    spacing: float = 5.0,
    origin: Sequence[float] = (0.0, 0.0),
) -> Terrain:
    """Level seafloor ``z = elevation`` (m). Horizontal position is unobservable on it."""
    x, y, u, _ = _mesh(extent, spacing, origin)
    return Terrain(x, y, np.full(u.shape, float(elevation)))


def plane(
    slope_x: float,
    slope_y: float,
    elevation: float = -20.0,
    *,
    extent: Sequence[float] = (500.0, 500.0),
    spacing: float = 5.0,
    origin: Sequence[float] = (0.0, 0.0),
) -> Terrain:
    """Inclined plane ``z = elevation + slope_x (x - xc) + slope_y (y - yc)``.

    Parameters
    ----------
    slope_x, slope_y : float
        Gradient dz/dx, dz/dy (m/m, dimensionless; 0.1 is 5.7 degrees).
    elevation : float
        Elevation (m) at the grid centre ``(xc, yc)``.
    """
    x, y, u, v = _mesh(extent, spacing, origin)
    return Terrain(x, y, float(elevation) + float(slope_x) * u + float(slope_y) * v)


def biquadratic(
    coeffs: Sequence[Sequence[float]] | np.ndarray,
    *,
    extent: Sequence[float] = (500.0, 500.0),
    spacing: float = 5.0,
    origin: Sequence[float] = (0.0, 0.0),
) -> Terrain:
    """Biquadratic surface ``z = sum_{i,j<=2} c[i, j] (x - xc)**i (y - yc)**j``.

    The quadratic tensor spline of the map reproduces it exactly, which makes it the
    analytic test case for interpolation, slopes and ray casting.

    Parameters
    ----------
    coeffs : (3, 3) array_like
        ``c[i, j]`` multiplies ``u**i v**j``, ``u = x - xc``, ``v = y - yc`` (units m^(1-i-j)).
    """
    c = np.asarray(coeffs, dtype=float)
    if c.shape != (3, 3) or not np.all(np.isfinite(c)):
        raise ValueError(f"coeffs must be a finite (3, 3) array, got shape {c.shape}")
    x, y, u, v = _mesh(extent, spacing, origin)
    z = np.zeros(u.shape)
    for i in range(3):
        for j in range(3):
            if c[i, j] != 0.0:
                z += c[i, j] * u**i * v**j
    return Terrain(x, y, z)


def ridges(
    wavelength: float = 50.0,
    amplitude: float = 1.0,
    direction: float = 0.0,
    elevation: float = -20.0,
    *,
    phase: float = 0.0,
    extent: Sequence[float] = (500.0, 500.0),
    spacing: float = 5.0,
    origin: Sequence[float] = (0.0, 0.0),
) -> Terrain:
    """Periodic parallel ridges (sinusoid): the ambiguous case for map matching.

    ``z = elevation + amplitude sin(2 pi s / wavelength + phase)`` with ``s`` the distance
    across the crests, ``s = -(x - xc) sin(theta) + (y - yc) cos(theta)``. Every shift by a
    multiple of ``wavelength`` across the crests, and any shift along them, fits equally well.

    Parameters
    ----------
    wavelength : float
        Crest-to-crest distance (m), > 0.
    amplitude : float
        Half the crest-to-trough height (m).
    direction : float
        Orientation of the crest lines, degrees counter-clockwise from the +x (east) axis:
        0 = crests run east-west (z varies with y), 90 = crests run north-south.
    elevation : float
        Mean elevation (m).
    phase : float
        Phase (rad) at the grid centre.
    """
    if not (math.isfinite(wavelength) and wavelength > 0):
        raise ValueError(f"wavelength must be > 0 (m), got {wavelength!r}")
    x, y, u, v = _mesh(extent, spacing, origin)
    th = math.radians(direction)
    s = -u * math.sin(th) + v * math.cos(th)
    z = float(elevation) + float(amplitude) * np.sin(2.0 * np.pi * s / wavelength + phase)
    return Terrain(x, y, z)


def single_ridge(
    height: float = 5.0,
    width: float = 20.0,
    direction: float = 90.0,
    elevation: float = -20.0,
    *,
    position: Sequence[float] | None = None,
    extent: Sequence[float] = (500.0, 500.0),
    spacing: float = 5.0,
    origin: Sequence[float] = (0.0, 0.0),
) -> Terrain:
    """One straight Gaussian ridge on a level floor.

    ``z = elevation + height exp(-s**2 / (2 width**2))``, ``s`` the signed distance from
    the crest line, which passes through ``position`` with orientation ``direction``.
    Position across the ridge is observable; position along it is not.

    Parameters
    ----------
    height : float
        Crest height above the floor (m); negative gives a trench.
    width : float
        Gaussian standard deviation of the cross-section (m), > 0.
    direction : float
        Crest orientation, degrees counter-clockwise from +x (90 = north-south ridge).
    elevation : float
        Floor elevation (m).
    position : (2,) float, optional
        A point ``(x, y)`` (m) on the crest; default the grid centre.
    """
    if not (math.isfinite(width) and width > 0):
        raise ValueError(f"width must be > 0 (m), got {width!r}")
    x, y, u, v = _mesh(extent, spacing, origin)
    if position is not None:
        p = np.asarray(position, dtype=float)
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise ValueError(f"position must be finite (x, y), got {position!r}")
        u = u + 0.5 * (x[0] + x[-1]) - p[0]
        v = v + 0.5 * (y[0] + y[-1]) - p[1]
    th = math.radians(direction)
    s = -u * math.sin(th) + v * math.cos(th)
    return Terrain(x, y, float(elevation) + float(height) * np.exp(-0.5 * (s / width) ** 2))


def _spectral_noise(
    rng: np.random.Generator,
    shape: tuple[int, int],
    spacing: float,
    corner_wavelength: float,
    hurst: float,
) -> np.ndarray:
    """Zero-mean unit-std Gaussian field with a von Karman spectrum (not periodic).

    Power spectral density ``P(f) ~ (1 + (f * corner_wavelength)**2) ** -(hurst + 1)``, f the
    radial spatial frequency (cycles/m): the Goff & Jordan (1988) seafloor model, fractal
    (dimension 3 - hurst) below the corner wavelength, flattening above it. Synthesised by
    FFT on a grid padded by at least two corner wavelengths, then cropped, so that the result
    does not wrap around.
    """
    ny, nx = shape
    pad = int(math.ceil(2.0 * corner_wavelength / spacing))
    my, mx = ny + pad, nx + pad
    fy = np.fft.fftfreq(my, d=spacing)[:, None]
    fx = np.fft.rfftfreq(mx, d=spacing)[None, :]
    psd = (1.0 + (np.hypot(fx, fy) * corner_wavelength) ** 2) ** (-(hurst + 1.0))
    psd[0, 0] = 0.0
    white = rng.standard_normal((my, mx))
    field = np.fft.irfft2(np.fft.rfft2(white) * np.sqrt(psd), s=(my, mx))[:ny, :nx]
    field -= field.mean()
    sd = field.std()
    return field / sd if sd > 0 else field


def rough(
    seed: int = 0,
    spacing: float = 5.0,
    extent: Sequence[float] = (500.0, 500.0),
    relief_m: float = 2.0,
    *,
    corner_wavelength_m: float = 60.0,
    hurst: float = 0.8,
    elevation: float = -20.0,
    origin: Sequence[float] = (0.0, 0.0),
) -> Terrain:
    """Random fractal seafloor relief (von Karman spectrum), deterministic given ``seed``.

    With the defaults at 5 m posting this is rocky, informative relief for terrain
    navigation: metres of height change over tens of metres (RMS slope about 15 degrees;
    peak-to-trough about 6-7 ``relief_m`` over 500 m).

    Parameters
    ----------
    seed : int
        Seed for :func:`numpy.random.default_rng`.
    spacing : float
        Node spacing (m).
    extent : (2,) float
        ``(width, height)`` (m) from first to last node.
    relief_m : float
        RMS height (standard deviation of z about ``elevation``, m), >= 0.
    corner_wavelength_m : float
        Corner (characteristic) wavelength of the spectrum (m), > 0: features are about
        half this across.
    hurst : float
        Hurst exponent in (0, 1]: larger is smoother at short scales.
    elevation : float
        Mean elevation (m).
    """
    if not (math.isfinite(relief_m) and relief_m >= 0):
        raise ValueError(f"relief_m must be >= 0 (m), got {relief_m!r}")
    if not (math.isfinite(corner_wavelength_m) and corner_wavelength_m > 0):
        raise ValueError(f"corner_wavelength_m must be > 0 (m), got {corner_wavelength_m!r}")
    if not (0.0 < hurst <= 1.0):
        raise ValueError(f"hurst must be in (0, 1], got {hurst!r}")
    x, y = grid_axes(extent, spacing, origin)
    rng = np.random.default_rng(seed)
    field = _spectral_noise(rng, (y.size, x.size), float(spacing), corner_wavelength_m, hurst)
    return Terrain(x, y, float(elevation) + float(relief_m) * field)


# --------------------------------------------------------------------------------------
# The demo site
# --------------------------------------------------------------------------------------

DEMO_CRS = "EPSG:32619"
"""CRS of :func:`demo_bay`: WGS 84 / UTM zone 19N (central meridian 69 W)."""

DEMO_ORIGIN = (298500.0, 4596000.0)
"""Easting, northing (m) of the demo map's south-west node (41.49 N, 71.41 W)."""

DEMO_SPACING = 5.0
"""Node spacing (m) of the demo map."""

DEMO_SHAPE = (400, 500)
"""(ny, nx) node count of the demo map: 1995 m north-south by 2495 m east-west."""


@dataclass(frozen=True)
class Region:
    """An axis-aligned box of the demo map (map coordinates, EPSG:32619, metres)."""

    name: str
    xmin: float
    xmax: float
    ymin: float
    ymax: float
    description: str

    @property
    def center(self) -> tuple[float, float]:
        """(x, y) centre of the box (m)."""
        return 0.5 * (self.xmin + self.xmax), 0.5 * (self.ymin + self.ymax)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) (m)."""
        return self.xmin, self.xmax, self.ymin, self.ymax

    def contains(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Boolean mask (same shape as broadcast x, y) of points inside the box."""
        x, y = np.asarray(x), np.asarray(y)
        return (x >= self.xmin) & (x <= self.xmax) & (y >= self.ymin) & (y <= self.ymax)


def _region(name: str, u0: float, u1: float, v0: float, v1: float, text: str) -> Region:
    x0, y0 = DEMO_ORIGIN
    return Region(name, x0 + u0, x0 + u1, y0 + v0, y0 + v1, text)


# Layout in site coordinates u = x - x0, v = y - y0 (m); 0 <= u <= 2495, 0 <= v <= 1995.
_CHANNEL_U = 1400.0  # channel axis (meanders +-_MEANDER)
_MEANDER = 25.0
_HOLE_UV = (1400.0, 1100.0)

DEMO_REGIONS: dict[str, Region] = {
    r.name: r
    for r in (
        _region("flat", 150, 850, 150, 1850,
                "sandy plain, -11.4 to -12.0 m, slope 0.06 deg, 3 cm roughness"),
        _region("sloping", 1090, 1210, 150, 1850,
                "west channel wall, -12 to -32 m, dipping east at 4-9 deg"),
        _region("sloping_east", 1590, 1760, 150, 1850,
                "east channel wall, -32 to -18 m, dipping west at 2-6 deg"),
        _region("channel", 1290, 1510, 150, 1850,
                "channel floor near -32 m, 15 cm roughness (contains the hole)"),
        _region("hole", 1250, 1550, 950, 1250,
                "scour hole in the channel floor, -32 to -45 m, walls up to 7 deg"),
        _region("rough", 1950, 2450, 1150, 1950,
                "rocky outcrops and boulders, -10.5 to -24 m, slopes 5-24 deg"),
        _region("sand_waves", 1950, 2450, 50, 850,
                "sand waves, 45 m wavelength, 1-2 m high, -16 to -20 m"),
    )
}
"""Named boxes of :func:`demo_bay` (map coordinates, EPSG:32619): see its docstring."""


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _cos_ramp(t: np.ndarray) -> np.ndarray:
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(t, 0.0, 1.0))


def demo_bay(seed: int = 0) -> Terrain:
    """The shipped test site: a deep channel with a scour hole in a bay.

    Modelled on Sarma 2007's Narragansett Bay site: 500 x 400 nodes at 5 m
    (2495 m east-west by 1995 m north-south), south-west node at (298500, 4596000) in
    EPSG:32619 (UTM 19N), about 41.49 N, 71.41 W, west of the zone's central meridian, so
    grid convergence is about +1.6 deg. Elevations span about -10 to -45 m. From west to
    east (``u = x - 298500``, ``v = y - 4596000``):

    * ``u < 1050``: sandy plain near -11.5 m, almost level, 3 cm roughness ("flat");
    * ``1050 <= u <= 1250``: west channel wall, cosine profile down to -32 m ("sloping");
    * ``1250 <= u <= 1550``: channel floor near -32 m (axis ``u = 1400 +- 25`` m meander),
      with an elongated scour hole centred at (1400, 1100), bottom near -45 m ("hole");
    * ``1550 <= u <= 1800``: east wall rising to the shelf at -18 m ("sloping_east");
    * ``u >= 1800``: east shelf, rough from ``u = 1850``: rocky outcrops and boulders north of
      ``v = 1000`` ("rough"), sand waves south of it ("sand_waves").

    Channel walls and floor carry 15 cm of sediment roughness. The boxes are in
    :data:`DEMO_REGIONS` (absolute coordinates); each lies inside its part for every seed.

    Parameters
    ----------
    seed : int
        Seed of the random components (roughness, outcrops, boulders, sand-wave modulation).

    Returns
    -------
    Terrain
        ``x`` (500,), ``y`` (400,), ``z`` (400, 500) elevation (m), no NaN.
    """
    ny, nx = DEMO_SHAPE
    h = DEMO_SPACING
    x0, y0 = DEMO_ORIGIN
    x = x0 + h * np.arange(nx)
    y = y0 + h * np.arange(ny)
    u, v = np.meshgrid(h * np.arange(nx), h * np.arange(ny))
    rng = np.random.default_rng(seed)  # drawn in this order: micro, sediment, rocks, sand
    z = _demo_cross_section(u, v)

    # Textures: weights by part.
    w_east = _smoothstep((u - 1800.0) / 100.0)  # rough shelf from u = 1900 fully
    w_channel = _smoothstep((u - 1000.0) / 50.0) * (1.0 - w_east)
    w_north = _smoothstep((v - 925.0) / 150.0)  # rocks north, sand waves south

    micro = _spectral_noise(rng, u.shape, h, 20.0, 0.9)
    z = z + 0.03 * micro * (1.0 - w_channel - w_east)
    sediment = _spectral_noise(rng, u.shape, h, 50.0, 0.8)
    z = z + 0.15 * sediment * w_channel
    rocks = _demo_rocks(rng, u, v, h)
    sand = _demo_sand_waves(rng, u, v, h)
    z = z + w_east * (w_north * rocks + (1.0 - w_north) * sand)

    # Plane off the highest outcrop tops smoothly: nothing shallower than about -10.5 m.
    top, soft = -13.0, 2.5
    high = z > top
    z[high] = top + soft * np.tanh((z[high] - top) / soft)
    return Terrain(x, y, z)


def _demo_cross_section(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """:func:`demo_bay`'s smooth relief at (u, v) (m from its origin): the plain, the channel
    walls about the meandering axis, the floor and the east shelf, and the scour hole."""
    axis = _CHANNEL_U + _MEANDER * np.sin(2.0 * np.pi * v / 2000.0 + 0.4)
    a = u - axis
    plain = -11.0 - 0.001 * u  # 1 mm/m: 0.06 deg
    floor = -32.0
    shelf = -18.0
    z = plain + (floor - plain) * _cos_ramp((a + 350.0) / 200.0)  # west wall
    z = z + (shelf - floor) * _cos_ramp((a - 150.0) / 250.0)  # east wall
    # Scour hole, elongated along the channel.
    du, dv = u - _HOLE_UV[0], v - _HOLE_UV[1]
    return z - 13.0 * np.exp(-0.5 * ((du / 55.0) ** 2 + (dv / 85.0) ** 2))


def _demo_rocks(rng: np.random.Generator, u: np.ndarray, v: np.ndarray,
                h: float) -> np.ndarray:
    """Rocky outcrops (skewed fractal relief: sharp crests, flatter hollows) plus 350
    Gaussian boulders 0.8-2.5 m high over the north-east shelf (m)."""
    rock = _spectral_noise(rng, u.shape, h, 70.0, 0.75)
    rock = 1.8 * (rock + 0.25 * np.maximum(rock, 0.0) ** 2)
    ny, nx = u.shape
    boulders = np.zeros(u.shape)
    n_b = 350
    bu = rng.uniform(1850.0, 2495.0, n_b)
    bv = rng.uniform(975.0, 1995.0, n_b)
    bh = rng.uniform(0.8, 2.5, n_b)
    bs = rng.uniform(2.5, 5.0, n_b)
    for cu, cv, hh, ss in zip(bu, bv, bh, bs):
        i0, i1 = max(int((cu - 4 * ss) / h), 0), min(int((cu + 4 * ss) / h) + 2, nx)
        j0, j1 = max(int((cv - 4 * ss) / h), 0), min(int((cv + 4 * ss) / h) + 2, ny)
        if i0 >= i1 or j0 >= j1:
            continue
        r2 = (u[j0:j1, i0:i1] - cu) ** 2 + (v[j0:j1, i0:i1] - cv) ** 2
        boulders[j0:j1, i0:i1] += hh * np.exp(-0.5 * r2 / ss**2)
    return rock + boulders


def _demo_sand_waves(rng: np.random.Generator, u: np.ndarray, v: np.ndarray,
                     h: float) -> np.ndarray:
    """Sand waves: asymmetric crests trending NNW (crest line 100 deg CCW from east),
    amplitude modulated along the crests, on a gentle 0.3 m background (m)."""
    th = math.radians(100.0)
    s = -u * math.sin(th) + v * math.cos(th)  # across-crest distance
    along = u * math.cos(th) + v * math.sin(th)
    phase = 2.0 * np.pi * s / 45.0 + 0.6 * np.sin(2.0 * np.pi * along / 400.0)
    profile = np.sin(phase) + 0.25 * np.sin(2.0 * phase)  # steeper lee face
    modulation = 0.8 + 0.2 * _spectral_noise(rng, u.shape, h, 300.0, 1.0)
    background = _spectral_noise(rng, u.shape, h, 80.0, 0.8)
    return 0.8 * modulation * profile + 0.3 * background
