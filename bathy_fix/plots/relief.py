"""The shaded relief of a bathymetry map, the background of every map figure.

The map is lit from the north-west (azimuth 315 deg, matplotlib's
:class:`~matplotlib.colors.LightSource` convention, the image north up) and either coloured
by elevation (the replay report) or left grey so that what is drawn over it keeps its own
colours (the fix-ability maps).  Large maps are decimated to at most ``max_px`` nodes a
side; holes (NaN) stay transparent.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

__all__ = ["Relief", "depth_contours", "shaded_relief"]


class Relief(NamedTuple):
    """The map window a :func:`shaded_relief` drew.

    Attributes
    ----------
    x : (nx,) ndarray, node eastings (m), decimated
    y : (ny,) ndarray, node northings (m), ascending
    z : (ny, nx) ndarray, elevations (m, up), NaN = hole; ``z[j, i]`` at ``(x[i], y[j])``
    extent : (xmin, xmax, ymin, ymax), the image's outer edges (m): node +- half a step
    mappable : matplotlib ScalarMappable of the elevation colours (for a colour bar), or
        None for a grey relief
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    extent: tuple[float, float, float, float]
    mappable: Any


def _window(bmap, bounds, max_px: int):
    """Node axes and elevations of the map inside ``bounds`` (xmin, ymin, xmax, ymax; None =
    the whole map) plus one node each side, every ``step``-th node so that neither side has
    more than ``max_px``; None when fewer than 2 x 2 nodes remain."""
    x, y = bmap.x, bmap.y
    if bounds is None:
        i0, i1, j0, j1 = 0, x.size, 0, y.size
    else:
        i0, i1 = np.searchsorted(x, [bounds[0], bounds[2]])
        j0, j1 = np.searchsorted(y, [bounds[1], bounds[3]])
        i0, j0 = max(i0 - 1, 0), max(j0 - 1, 0)
        i1, j1 = min(i1 + 1, x.size), min(j1 + 1, y.size)
    step = max(1, int(math.ceil(max(i1 - i0, j1 - j0) / max_px)))
    z = bmap.z[j0:j1:step, i0:i1:step]
    xs, ys = x[i0:i1:step], y[j0:j1:step]
    if z.size == 0 or xs.size < 2 or ys.size < 2:
        return None
    return xs, ys, z


def _filled(z: np.ndarray) -> np.ndarray:
    """``z`` with its holes at the mean elevation (0 if there is none): shading and smoothing
    need finite values; the holes are masked again where drawn."""
    finite = np.isfinite(z)
    return np.where(finite, z, np.nanmean(z) if finite.any() else 0.0)


def shaded_relief(ax, bmap, bounds=None, *, colormap: str | None = "viridis",
                  vert_exag: float = 2.0, altdeg: float = 40.0,
                  max_px: int = 900) -> Relief | None:
    """Draw the shaded relief of ``bmap`` on ``ax``; returns what was drawn (None: nothing).

    Parameters
    ----------
    ax : matplotlib Axes, map-frame metres on both axes
    bmap : BathymetryMap
    bounds : (xmin, ymin, xmax, ymax) in m, or None for the whole map
    colormap : name of the matplotlib colormap of the elevations (between their 1st and
        99th percentiles), blended with the shading ("soft light"); None: grey shading only
    vert_exag : vertical exaggeration of the shading
    altdeg : altitude of the light (deg above the horizon); its azimuth is 315 deg (NW)
    max_px : at most this many map nodes along either side of the image
    """
    from matplotlib import pyplot as plt
    from matplotlib.colors import LightSource

    win = _window(bmap, bounds, max_px)
    if win is None:
        return None
    xs, ys, z = win
    dx = float(np.mean(np.diff(xs)))
    dy = float(np.mean(np.diff(ys)))
    north_up = _filled(z)[::-1]  # image rows from the north: the light source's convention
    ls = LightSource(azdeg=315, altdeg=altdeg)
    sm = None
    if colormap is None:
        shade = ls.hillshade(north_up, vert_exag=vert_exag, dx=dx, dy=dy)
        rgba = np.stack([shade, shade, shade, np.ones_like(shade)], axis=-1)
    else:
        cmap = plt.get_cmap(colormap)
        vmin, vmax = float(np.nanpercentile(z, 1)), float(np.nanpercentile(z, 99))
        if not vmax > vmin:
            vmin, vmax = vmin - 1, vmax + 1
        rgba = ls.shade(north_up, cmap=cmap, vert_exag=vert_exag, dx=dx, dy=dy,
                        blend_mode="soft", vmin=vmin, vmax=vmax)
        sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(vmin, vmax))
    rgba[::-1][~np.isfinite(z)] = (1.0, 1.0, 1.0, 0.0)
    ext = (xs[0] - dx / 2, xs[-1] + dx / 2, ys[0] - dy / 2, ys[-1] + dy / 2)
    ax.imshow(rgba, extent=ext, origin="upper", interpolation="bilinear")
    return Relief(xs, ys, z, ext, sm)


def depth_contours(ax, relief: Relief, nbins: int = 8) -> None:
    """Contours of the smoothed relief (its large-scale shape, not every boulder), about
    ``nbins`` levels, every other one labelled in metres."""
    from matplotlib.ticker import MaxNLocator
    from scipy import ndimage

    z = relief.z
    finite = np.isfinite(z)
    if not (finite.any() and np.nanmax(z) > np.nanmin(z)):
        return
    zs = ndimage.gaussian_filter(_filled(z), sigma=max(1.0, min(z.shape) / 150.0))
    levels = MaxNLocator(nbins=nbins).tick_values(np.nanmin(z), np.nanmax(z))
    cs = ax.contour(relief.x, relief.y, np.ma.masked_where(~finite, zs), levels=levels,
                    colors="k", linewidths=0.4, alpha=0.55)
    ax.clabel(cs, cs.levels[::2], fmt="%g m", fontsize=6, inline=True)
