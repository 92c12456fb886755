"""Tests of bathy_fix.core.terrain: shapes, analytic formulas, determinism, demo site regions."""

from __future__ import annotations

import math

import numpy as np
import pyproj
import pytest

from bathy_fix.core import terrain as T


def _plane_fit(x, y, z):
    """Least-squares plane; returns (slope_deg, residual_std)."""
    A = np.c_[x - x.mean(), y - y.mean(), np.ones(x.size)]
    c, *_ = np.linalg.lstsq(A, z, rcond=None)
    return math.degrees(math.atan(math.hypot(c[0], c[1]))), float(np.std(z - A @ c))


def test_grid_axes():
    x, y = T.grid_axes((100.0, 50.0), 5.0, (10.0, 20.0))
    np.testing.assert_array_equal(x, 10.0 + 5.0 * np.arange(21))
    np.testing.assert_array_equal(y, 20.0 + 5.0 * np.arange(11))
    with pytest.raises(ValueError, match="spacing"):
        T.grid_axes((100.0, 50.0), 0.0)
    with pytest.raises(ValueError, match="multiple of spacing"):
        T.grid_axes((101.0, 50.0), 5.0)
    with pytest.raises(ValueError, match="extent"):
        T.grid_axes((-1.0, 50.0), 5.0)
    with pytest.raises(ValueError, match="origin"):
        T.grid_axes((100.0, 50.0), 5.0, (np.nan, 0.0))


@pytest.mark.parametrize(
    "make",
    [
        lambda **k: T.flat(-15.0, **k),
        lambda **k: T.plane(0.1, -0.05, **k),
        lambda **k: T.biquadratic(np.eye(3) * 1e-3, **k),
        lambda **k: T.ridges(40.0, 1.0, 30.0, **k),
        lambda **k: T.single_ridge(4.0, 15.0, 60.0, **k),
        lambda **k: T.rough(3, **k),
    ],
)
def test_shapes_and_axes(make):
    t = make(extent=(200.0, 100.0), spacing=5.0, origin=(1000.0, 2000.0))
    assert isinstance(t, T.Terrain)
    x, y, z = t
    assert x.shape == (41,) and y.shape == (21,) and z.shape == (21, 41)
    assert x[0] == 1000.0 and y[-1] == 2100.0
    assert np.all(np.isfinite(z))


def test_analytic_formulas():
    kw = dict(extent=(100.0, 60.0), spacing=5.0, origin=(0.0, 0.0))
    xc, yc = 50.0, 30.0
    x, y, z = T.flat(-12.5, **kw)
    assert np.all(z == -12.5)
    x, y, z = T.plane(0.1, -0.2, -20.0, **kw)
    X, Y = np.meshgrid(x, y)
    np.testing.assert_allclose(z, -20.0 + 0.1 * (X - xc) - 0.2 * (Y - yc))
    c = np.arange(9.0).reshape(3, 3) * 1e-3
    x, y, z = T.biquadratic(c, **kw)
    U, V = X - xc, Y - yc
    want = sum(c[i, j] * U**i * V**j for i in range(3) for j in range(3))
    np.testing.assert_allclose(z, want)
    with pytest.raises(ValueError, match="coeffs"):
        T.biquadratic(np.zeros((2, 3)))


def test_ridges_periodic_and_oriented():
    # crests east-west (direction 0): z depends on y only, period = wavelength
    x, y, z = T.ridges(50.0, 2.0, 0.0, -20.0, extent=(200.0, 200.0), spacing=5.0)
    np.testing.assert_allclose(z, z[:, :1] * np.ones((1, x.size)))
    np.testing.assert_allclose(z[10:, :], z[:-10, :], atol=1e-12)  # 10 nodes = 50 m
    assert -18.2 < z.max() <= -18.0 and -22.0 <= z.min() < -21.8
    # phase pi/2 puts a crest on the centre node
    _, yy, zp = T.ridges(50.0, 2.0, 0.0, -20.0, phase=np.pi / 2, extent=(200.0, 200.0))
    assert zp[yy.size // 2, 0] == pytest.approx(-18.0, abs=1e-12)
    # crests north-south (direction 90): z depends on x only
    _, _, z90 = T.ridges(50.0, 2.0, 90.0, extent=(200.0, 200.0), spacing=5.0)
    np.testing.assert_allclose(z90, z90[:1, :] * np.ones((y.size, 1)))
    # oblique: invariant along the crest direction (shift by (5, 5) m for 45 deg)
    _, _, z45 = T.ridges(50.0, 2.0, 45.0, extent=(200.0, 200.0), spacing=5.0)
    np.testing.assert_allclose(z45[1:, 1:], z45[:-1, :-1], atol=1e-12)
    with pytest.raises(ValueError, match="wavelength"):
        T.ridges(0.0)


def test_single_ridge():
    x, y, z = T.single_ridge(5.0, 10.0, 90.0, -30.0, position=(120.0, 0.0),
                             extent=(300.0, 100.0), spacing=5.0)
    i = int(np.argmax(z[0]))
    assert x[i] == 120.0 and z[0, i] == pytest.approx(-25.0)
    np.testing.assert_allclose(z, z[:1, :] * np.ones((y.size, 1)))  # along-crest invariant
    assert z[0, 0] == pytest.approx(-30.0, abs=1e-6)
    with pytest.raises(ValueError, match="width"):
        T.single_ridge(width=0.0)


def test_rough_deterministic_and_scaled():
    a = T.rough(7, 5.0, (500.0, 400.0), 2.5, elevation=-18.0)
    b = T.rough(7, 5.0, (500.0, 400.0), 2.5, elevation=-18.0)
    c = T.rough(8, 5.0, (500.0, 400.0), 2.5, elevation=-18.0)
    np.testing.assert_array_equal(a.z, b.z)
    assert not np.allclose(a.z, c.z)
    assert a.z.mean() == pytest.approx(-18.0, abs=1e-9)
    assert a.z.std() == pytest.approx(2.5, rel=1e-9)
    # realistic roughness at 5 m posting: steep enough to navigate on, not a cliff field
    gy, gx = np.gradient(a.z, 5.0)
    rms_slope = math.degrees(math.atan(np.sqrt(np.mean(gx**2 + gy**2))))
    assert 8.0 < rms_slope < 30.0
    # not periodic: opposite edges differ
    assert np.abs(a.z[:, 0] - a.z[:, -1]).mean() > 0.5
    # correlated over tens of metres: neighbours close, distant nodes independent
    d1 = np.std(a.z[:, 1:] - a.z[:, :-1])
    d20 = np.std(a.z[:, 20:] - a.z[:, :-20])
    assert d1 < 0.6 * d20
    with pytest.raises(ValueError, match="relief_m"):
        T.rough(0, relief_m=-1.0)
    with pytest.raises(ValueError, match="hurst"):
        T.rough(0, hurst=1.5)


# --------------------------------------------------------------------------------------
# demo_bay
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bay():
    return T.demo_bay(0)


def _region_values(bay, name):
    x, y, z = bay
    X, Y = np.meshgrid(x, y)
    m = T.DEMO_REGIONS[name].contains(X, Y)
    assert m.sum() > 100
    return X[m], Y[m], z[m]


def test_demo_bay_grid(bay):
    x, y, z = bay
    assert z.shape == T.DEMO_SHAPE == (400, 500)
    assert (x[0], y[0]) == T.DEMO_ORIGIN
    np.testing.assert_array_equal(np.diff(x), 5.0)
    np.testing.assert_array_equal(np.diff(y), 5.0)
    assert np.all(np.isfinite(z))
    assert -46.0 < z.min() < -43.0 and -12.0 < z.max() < -9.5  # depths ~10-45 m
    # around 41.5 N, 71.4 W, west of the central meridian: grid convergence ~ +1.6 deg
    inv = pyproj.Transformer.from_crs(T.DEMO_CRS, 4326, always_xy=True)
    lon, lat = inv.transform(x.mean(), y.mean())
    assert abs(lat - 41.5) < 0.05 and abs(lon + 71.4) < 0.05
    fwd = pyproj.Transformer.from_crs(4326, T.DEMO_CRS, always_xy=True)
    e1, n1 = fwd.transform(lon, lat)
    e2, n2 = fwd.transform(lon, lat + 0.01)
    assert math.degrees(math.atan2(e2 - e1, n2 - n1)) == pytest.approx(1.59, abs=0.02)


def test_demo_bay_deterministic():
    a, b, c = T.demo_bay(0), T.demo_bay(0), T.demo_bay(1)
    np.testing.assert_array_equal(a.z, b.z)
    assert not np.array_equal(a.z, c.z)


def test_demo_regions_inside_map(bay):
    x, y, _ = bay
    for r in T.DEMO_REGIONS.values():
        assert x[0] <= r.xmin < r.xmax <= x[-1] and y[0] <= r.ymin < r.ymax <= y[-1], r.name
        cx, cy = r.center
        assert r.contains(cx, cy) and not r.contains(r.xmax + 1.0, cy)
        assert r.bounds == (r.xmin, r.xmax, r.ymin, r.ymax) and r.description
    assert {"flat", "sloping", "rough"} <= set(T.DEMO_REGIONS)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_demo_regions_have_claimed_character(seed):
    bay = T.demo_bay(seed)
    gy, gx = np.gradient(bay.z, 5.0)
    slope = np.degrees(np.arctan(np.hypot(gx, gy)))
    X, Y = np.meshgrid(bay.x, bay.y)

    def stats(name):
        m = T.DEMO_REGIONS[name].contains(X, Y)
        sdeg, resid = _plane_fit(X[m], Y[m], bay.z[m])
        return bay.z[m], slope[m], sdeg, resid

    z, s, sdeg, resid = stats("flat")  # nearly featureless
    assert z.std() < 0.3 and resid < 0.06 and sdeg < 0.2 and np.percentile(s, 90) < 1.0
    assert -12.5 < z.min() and z.max() < -10.5
    z, s, sdeg, resid = stats("sloping")  # west channel wall
    assert 5.0 < sdeg < 10.0 and np.percentile(s, 10) > 3.0 and z.max() - z.min() > 15
    z, s, sdeg, _ = stats("sloping_east")
    assert 3.0 < sdeg < 6.0 and np.percentile(s, 10) > 1.5
    z, s, sdeg, resid = stats("rough")  # outcrops and boulders
    assert z.std() > 1.5 and resid > 1.5 and np.median(s) > 8.0 and z.max() - z.min() > 8
    # local relief: metres of height change within tens of metres
    zz = bay.z
    m = T.DEMO_REGIONS["rough"]
    i0, i1 = np.searchsorted(bay.x, [m.xmin, m.xmax])
    j0, j1 = np.searchsorted(bay.y, [m.ymin, m.ymax])
    win = [np.ptp(zz[j:j + 10, i:i + 10])
           for j in range(j0, j1 - 10, 10) for i in range(i0, i1 - 10, 10)]
    assert np.median(win) > 3.0  # 50 m x 50 m windows
    z, s, _, resid = stats("sand_waves")
    assert 0.3 < resid < 1.5 and np.median(s) > 2.0
    z, _, _, _ = stats("hole")
    assert z.min() < -43.0
    z, _, _, _ = stats("channel")
    assert np.median(z) == pytest.approx(-32.0, abs=1.0)
