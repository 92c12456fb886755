"""Tests of bathy_fix.core.bathymetry.BathymetryMap: construction, elevation, gradient, holes.

Ray casting is tested in test_raycast.py; file reading rules in test_mapio.py (one GeoTIFF
round trip through ``from_file`` is repeated here).
"""

from __future__ import annotations

import numpy as np
import pyproj
import pytest
from scipy import ndimage
from scipy.interpolate import RectBivariateSpline

from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.errors import MapError

RNG_SEED = 20071002
X0, Y0 = 322_000.0, 4_596_000.0


def _rough_grid(seed: int, nx: int = 60, ny: int = 50, spacing: float = 5.0):
    rng = np.random.default_rng(seed)
    x = X0 + spacing * np.arange(nx)
    y = Y0 + spacing * np.arange(ny)
    n = ndimage.gaussian_filter(rng.standard_normal((ny, nx)), 1.5)
    z = -60.0 + 10.0 * (n - n.min()) / (n.max() - n.min())
    return x, y, z


@pytest.fixture(scope="module")
def rough():
    return BathymetryMap.from_grid(*_rough_grid(RNG_SEED), crs="EPSG:32619")


# ----------------------------------------------------------------- construction


def test_from_grid_attributes(rough):
    x, y, z = _rough_grid(RNG_SEED)
    assert rough.shape == (50, 60)
    assert rough.bounds == (x[0], y[0], x[-1], y[-1])
    assert rough.spacing == pytest.approx((5.0, 5.0))
    assert isinstance(rough.crs, pyproj.CRS) and rough.crs.to_epsg() == 32619
    assert rough.source == "grid"
    np.testing.assert_array_equal(rough.z, z)
    assert rough.valid_cells.shape == (48, 58) and rough.valid_cells.all()
    assert BathymetryMap.from_grid(x, y, z).crs is None  # local metric frame


def test_from_grid_accepts_lists_and_float32():
    x, y, z = _rough_grid(RNG_SEED, nx=5, ny=4)
    m = BathymetryMap.from_grid(list(x), tuple(y), z.astype(np.float32))
    assert m.z.dtype == np.float64
    np.testing.assert_allclose(m.elevation(x[2], y[1]), np.float32(z[1, 2]), atol=1e-9)


def test_map_error_is_a_value_error():
    assert issubclass(MapError, ValueError)


def _bad(**kw):
    x, y, z = _rough_grid(RNG_SEED, nx=8, ny=6)
    args = dict(x=x, y=y, z=z, crs=None)
    args.update(kw)
    return args


@pytest.mark.parametrize("kw, match", [
    (dict(x=np.r_[0.0, 5.0, 4.0, 15.0, 20.0, 25.0, 30.0, 35.0]), "x must be strictly ascending"),
    (dict(x=np.r_[0.0, 5.0, 5.0, 15.0, 20.0, 25.0, 30.0, 35.0]), "x must be strictly ascending"),
    (dict(y=5.0 * np.arange(6)[::-1]), "y must be strictly ascending"),
    (dict(x=np.zeros((2, 4))), r"x must be a 1-D array .* shape \(2, 4\)"),
    (dict(x=np.r_[0.0, 5.0], z=np.zeros((6, 2))), "x must be a 1-D array of at least 3"),
    (dict(y=np.r_[0.0, np.nan, 10, 15, 20, 25]), "y contains NaN or inf"),
    (dict(z=np.zeros((8, 6))), r"z must have shape \(ny, nx\) = \(6, 8\), got \(8, 6\)"),
    (dict(z=np.zeros(48)), r"z must have shape \(ny, nx\)"),
    (dict(z=np.full((6, 8), np.nan)), "no valid elevation"),
    (dict(z=np.where(np.add.outer(np.arange(6), np.arange(8)) % 2 == 0, 1.0, np.nan)),
     "no 3 x 3 block of valid nodes"),
    (dict(crs="EPSG:4326"), "is not projected"),
    (dict(crs="OGC:CRS84"), "is not projected"),
    (dict(crs="EPSG:2263"), "axis units"),  # NY state plane, US feet
    (dict(crs="not a crs at all"), "is not a coordinate reference system"),
])
def test_from_grid_bad_input_raises_map_error(kw, match):
    with pytest.raises(MapError, match=match):
        BathymetryMap.from_grid(**_bad(**kw))


def test_from_file_geotiff_round_trip(tmp_path):
    rasterio = pytest.importorskip("rasterio")
    from affine import Affine

    x, y, z = _rough_grid(RNG_SEED + 1, nx=30, ny=20)
    path = tmp_path / "m.tif"
    # north-up, pixel-is-area: node (x_i, y_j) is the centre of pixel (row ny-1-j, col i)
    transform = Affine(5.0, 0.0, x[0] - 2.5, 0.0, -5.0, y[-1] + 2.5)
    with rasterio.open(path, "w", driver="GTiff", width=30, height=20, count=1,
                       dtype="float32", crs="EPSG:32619", transform=transform,
                       nodata=-9999.0) as ds:
        zz = z[::-1].astype(np.float32)
        zz[3, 4] = -9999.0
        ds.write(zz, 1)
    m = BathymetryMap.from_file(path)
    assert m.crs.to_epsg() == 32619
    assert str(path) in m.source
    np.testing.assert_allclose(m.x, x)
    np.testing.assert_allclose(m.y, y)
    expect = z.astype(np.float32).astype(float)
    expect[20 - 1 - 3, 4] = np.nan
    np.testing.assert_array_equal(m.z, expect)


def test_from_file_missing_file_raises(tmp_path):
    with pytest.raises(MapError, match="no such file"):
        BathymetryMap.from_file(tmp_path / "nope.tif")


# ----------------------------------------------------------------- elevation and gradient


def test_elevation_interpolates_nodes_and_matches_scipy(rough):
    x, y, z = _rough_grid(RNG_SEED)
    gx, gy = np.meshgrid(x, y)
    np.testing.assert_allclose(rough.elevation(gx, gy), z, rtol=0, atol=1e-9)
    rng = np.random.default_rng(RNG_SEED)
    px = rng.uniform(x[0], x[-1], 2000)
    py = rng.uniform(y[0], y[-1], 2000)
    rbs = RectBivariateSpline(y, x, z, kx=2, ky=2, s=0)
    np.testing.assert_allclose(rough.elevation(px, py), rbs.ev(py, px), rtol=0, atol=1e-9)


def test_elevation_shapes_and_out_of_map(rough):
    x0, y0, x1, y1 = rough.bounds
    assert np.shape(rough.elevation(x0 + 10.0, y0 + 10.0)) == ()
    out = rough.elevation(np.linspace(x0, x1, 7)[:, None], np.linspace(y0, y1, 5)[None, :])
    assert out.shape == (7, 5) and np.all(np.isfinite(out))  # edges and corners inclusive
    outside = rough.elevation([x0 - 1e-6, x1 + 1e-6, x0 + 10.0, x0 + 10.0, np.nan, np.inf],
                              [y0 + 10.0, y0 + 10.0, y0 - 1e-6, y1 + 1e-6, y0 + 10.0, y0])
    assert outside.shape == (6,) and np.all(np.isnan(outside))
    assert rough.gradient([x0 - 1.0, x0 + 1.0], [y0 + 1.0, y0 + 1.0]).shape == (2, 2)
    assert np.all(np.isnan(rough.gradient(x0 - 1.0, y0 + 1.0)))
    assert not rough.contains(x1 + 1.0, y0 + 1.0) and rough.contains(x1, y1)


def test_gradient_against_finite_differences(rough):
    rng = np.random.default_rng(RNG_SEED + 3)
    x0, y0, x1, y1 = rough.bounds
    px = rng.uniform(x0 + 1.0, x1 - 1.0, 2000)
    py = rng.uniform(y0 + 1.0, y1 - 1.0, 2000)
    h = 1e-3
    fdx = (rough.elevation(px + h, py) - rough.elevation(px - h, py)) / 2 / h
    fdy = (rough.elevation(px, py + h) - rough.elevation(px, py - h)) / 2 / h
    g = rough.gradient(px, py)
    assert g.shape == (2000, 2)
    assert np.abs(g).max() > 0.1  # not a flat map
    # the spline is C1 with piecewise-constant second derivative: FD error <= h * |jump|
    np.testing.assert_allclose(g[:, 0], fdx, rtol=0, atol=1e-5)
    np.testing.assert_allclose(g[:, 1], fdy, rtol=0, atol=1e-5)


def test_gradient_of_a_plane_is_exact():
    x = np.arange(20) * 5.0
    y = np.arange(15) * 4.0
    gx, gy = np.meshgrid(x, y)
    m = BathymetryMap.from_grid(x, y, -30.0 + 0.12 * gx - 0.31 * gy)
    g = m.gradient(np.array([3.3, 51.0, 94.9]), np.array([1.0, 30.0, 55.9]))
    np.testing.assert_allclose(g, np.broadcast_to([0.12, -0.31], (3, 2)), atol=1e-12)


# ----------------------------------------------------------------- holes


@pytest.fixture(scope="module")
def holed():
    x, y, z = _rough_grid(RNG_SEED + 5)
    z = z.copy()
    z[20:26, 30:34] = np.nan
    z[5, 7] = np.nan
    z[0, 0] = np.nan  # at the map corner
    return x, y, z, BathymetryMap.from_grid(x, y, z, crs="EPSG:32619")


def test_valid_cells_exclude_every_cell_touched_by_missing_data(holed):
    x, y, z, m = holed
    missing = ~np.isfinite(z)
    # knot cell (ix, iy) rests on nodes ix..ix+2, iy..iy+2
    expect = np.ones((z.shape[0] - 2, z.shape[1] - 2), bool)
    for j, i in zip(*np.nonzero(missing)):
        expect[max(0, j - 2):j + 1, max(0, i - 2):i + 1] = False
    np.testing.assert_array_equal(m.valid_cells, expect)
    # the single missing node invalidates exactly 3 x 3 cells
    assert (~m.valid_cells[3:6, 5:8]).all() and m.valid_cells[3:6, 4].all()


def test_elevation_is_nan_in_hole_cells_and_exact_elsewhere(holed):
    x, y, z, m = holed
    sp = m.spline
    rng = np.random.default_rng(RNG_SEED + 6)
    ncx, ncy = sp.n_cells
    ix = np.repeat(np.arange(ncx), ncy * 5)
    iy = np.tile(np.repeat(np.arange(ncy), 5), ncx)
    px = sp.bx[ix] + rng.uniform(0.01, 0.99, ix.size) * np.diff(sp.bx)[ix]
    py = sp.by[iy] + rng.uniform(0.01, 0.99, iy.size) * np.diff(sp.by)[iy]
    e = m.elevation(px, py)
    bad = ~m.valid_cells[iy, ix]
    assert bad.sum() > 0 and np.all(np.isnan(e[bad]))
    assert np.all(np.isfinite(e[~bad]))
    assert np.all(np.isnan(m.gradient(px[bad], py[bad])))
    np.testing.assert_array_equal(m.contains(px, py), ~bad)
    # valid nodes: interpolated exactly (where their cell is valid, they are reported)
    gx, gy = np.meshgrid(x, y)
    ez = m.elevation(gx, gy)
    shown = np.isfinite(ez)
    assert shown.sum() > 0.9 * z.size
    assert np.all(np.isfinite(z[shown]))  # never a value at a missing node
    np.testing.assert_allclose(ez[shown], z[shown], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(m.z, np.where(np.isfinite(z), z, np.nan))


def test_far_from_holes_the_surface_matches_the_complete_map(holed):
    """Gap filling perturbs the spline only near holes (its influence decays ~0.17/node)."""
    x, y, z, m = holed
    full = BathymetryMap.from_grid(*_rough_grid(RNG_SEED + 5))
    dist = ndimage.distance_transform_edt(np.isfinite(z))  # nodes to nearest missing node
    far = dist >= 15
    gx, gy = np.meshgrid(x, y)
    px, py = gx[far] + 1.3, gy[far] + 0.7
    ok = m.contains(px, py)
    assert ok.sum() > 200
    np.testing.assert_allclose(m.elevation(px[ok], py[ok]), full.elevation(px[ok], py[ok]),
                               rtol=0, atol=1e-6)
