"""Tests of bathy_fix.plots.relief: the one shaded relief of the map figures."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from bathy_fix.core.bathymetry import BathymetryMap  # noqa: E402
from bathy_fix.plots.relief import depth_contours, shaded_relief  # noqa: E402


def _plane(cx: float, cy: float, n: int = 41) -> BathymetryMap:
    """A tilted plane z = cx x + cy y on n x n nodes 5 m apart."""
    x = np.arange(n) * 5.0
    y = 1000.0 + np.arange(n) * 5.0
    xx, yy = np.meshgrid(x, y)
    return BathymetryMap.from_grid(x, y, -50.0 + cx * xx + cy * (yy - 1000.0))


def _drawn(bmap, **kw):
    fig, ax = plt.subplots()
    try:
        relief = shaded_relief(ax, bmap, **kw)
        return relief, np.asarray(ax.images[0].get_array(), dtype=float)
    finally:
        plt.close(fig)


def test_lit_from_the_north_west():
    """A slope facing the light (north-west) is brighter than one facing away (south-east),
    and slopes facing north-east and south-west, across the light, are alike."""
    brightness = {}
    for facing, (cx, cy) in {"NW": (0.3, -0.3), "SE": (-0.3, 0.3), "NE": (-0.3, -0.3),
                             "SW": (0.3, 0.3)}.items():
        _, rgba = _drawn(_plane(cx, cy), colormap=None)
        brightness[facing] = float(rgba[5:-5, 5:-5, 0].mean())
    assert brightness["NW"] > brightness["NE"] + 0.1
    assert brightness["NE"] > brightness["SE"] + 0.1
    assert brightness["NE"] == pytest.approx(brightness["SW"], abs=1e-6)


def test_window_extent_holes_and_colours():
    m = _plane(0.1, 0.05)
    relief, rgba = _drawn(m)
    assert relief.extent == (-2.5, 202.5, 997.5, 1202.5)  # node +- half a step
    lo, hi = np.percentile(m.z, [1, 99])
    assert relief.mappable.norm.vmin == pytest.approx(lo) and relief.mappable.norm.vmax == \
        pytest.approx(hi)
    # a window: the nodes inside the bounds and one more each side
    part, _ = _drawn(m, bounds=(52.0, 1052.0, 98.0, 1098.0))
    assert (part.x[0], part.x[-1], part.y[0], part.y[-1]) == (50.0, 100.0, 1050.0, 1100.0)
    # decimation to max_px nodes a side
    small, _ = _drawn(m, max_px=10)
    assert small.x.size <= 11 and small.x[1] - small.x[0] == 25.0
    # holes stay transparent (rows of the image run north to south)
    z = m.z.copy()
    z[:5, :5] = np.nan
    holed = BathymetryMap.from_grid(m.x, m.y, z)
    for colormap in ("viridis", None):
        _, rgba = _drawn(holed, colormap=colormap)
        assert np.all(rgba[-5:, :5, 3] == 0) and np.all(rgba[:-5, 5:, 3] == 1)


def test_depth_contours_label_the_relief():
    m = _plane(0.1, 0.05)
    fig, ax = plt.subplots()
    try:
        depth_contours(ax, shaded_relief(ax, m))
        assert ax.collections and ax.texts  # contour lines and their labels
        flat, _ = _drawn(_plane(0.0, 0.0), colormap=None)
        n = len(ax.collections)
        depth_contours(ax, flat)  # a flat map has no contours to draw
        assert len(ax.collections) == n
    finally:
        plt.close(fig)
