"""Reading a map's per-cell uncertainty (bathy_fix.core.uncertainty, map_uncertainty_path):
a BAG's uncertainty band with its metadata's kind converted, band:N, a separate raster on
the map's grid or resampled onto it, another CRS refused, bad cells as holes."""

from __future__ import annotations

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.core.mapio import write_geotiff
from bathy_fix.core.uncertainty import read_uncertainty, sigma_factor
from bathy_fix.errors import MapError
from bathy_fix.interfaces.params import fix_node as P

NX, NY, DX = 30, 20, 5.0
X0, Y0 = 300000.0, 4600000.0  # top-left corner (north-up), UTM 19N


def _arrays():
    rng = np.random.default_rng(0)
    z = (-20.0 + rng.normal(0.0, 1.0, (NY, NX))).astype("float32")  # north-up rows
    u = (0.3 + 0.02 * np.arange(NX)[None, :] + 0.01 * np.arange(NY)[:, None]).astype("float32")
    return z, u


def _bag(path, code: str, u_override=None):
    z, u = _arrays()
    if u_override is not None:
        u = u_override
    with rasterio.open(path, "w", driver="BAG", width=NX, height=NY, count=2,
                       dtype="float32", crs="EPSG:32619",
                       transform=from_origin(X0, Y0, DX, DX),
                       VAR_VERTICAL_UNCERT_CODE=code) as ds:
        ds.write(z, 1)
        ds.write(u, 2)
    return z, u


@pytest.mark.parametrize("code, factor", [("rawStdDev", 1.0), ("cUBEStdDev", 1.0),
                                          ("productUncert", 1 / 1.96), ("unknown", 1.0)])
def test_bag_uncertainty_band_read_and_converted(tmp_path, code, factor):
    path = tmp_path / "survey.bag"
    _, u = _bag(path, code)
    m = BathymetryMap.from_file(path)
    g = read_uncertainty("band:2", str(path), m.x, m.y, m.crs)
    assert g.kind == code and g.factor == pytest.approx(factor)
    np.testing.assert_allclose(g.sigma, u[::-1].astype(float) * factor, rtol=1e-6)  # south-up
    # the same file named as a separate raster: its uncertainty band
    g2 = read_uncertainty(str(path), str(path), m.x, m.y, m.crs)
    np.testing.assert_array_equal(g2.sigma, g.sigma)
    # through the fix_node parameters
    bm = P.FixNodeParams(map_path=str(path), map_uncertainty_path="band:2").load_map()
    np.testing.assert_allclose(bm.uncertainty, g.sigma, rtol=1e-12)


def test_geotiff_raster_on_the_grid_and_resampled(tmp_path):
    m_path = tmp_path / "survey.bag"
    _bag(m_path, "rawStdDev")
    m = BathymetryMap.from_file(m_path)
    X, Y = np.meshgrid(m.x, m.y)
    sig = 0.2 + 1e-4 * (X - X.min()) + 2e-4 * (Y - Y.min())  # linear: bilinear is exact
    same = tmp_path / "u.tif"
    write_geotiff(same, m.x, m.y, sig * 100.0, "EPSG:32619", dtype="float64")
    with rasterio.open(same, "r+") as ds:
        ds.units = ("cm",)
        ds.update_tags(UNCERTAINTY_KIND="std_dev")
    g = read_uncertainty(str(same), str(m_path), m.x, m.y, m.crs)
    np.testing.assert_allclose(g.sigma, sig, rtol=1e-12)
    assert "resampled" not in g.source
    # a finer raster in the same CRS, stated at 95 %: resampled and converted
    xf = np.arange(m.x[0] - 5.0, m.x[-1] + 5.0 + 1e-9, 2.5)
    yf = np.arange(m.y[0] - 5.0, m.y[-1] + 5.0 + 1e-9, 2.5)
    Xf, Yf = np.meshgrid(xf, yf)
    fine = tmp_path / "fine.tif"
    write_geotiff(fine, xf, yf, 1.96 * (0.2 + 1e-4 * (Xf - X.min()) + 2e-4 * (Yf - Y.min())),
                  "EPSG:32619", dtype="float64", tags={"UNCERTAINTY_KIND": "ci95"})
    g = read_uncertainty(str(fine), str(m_path), m.x, m.y, m.crs)
    assert "resampled" in g.source and g.kind == "ci95"
    np.testing.assert_allclose(g.sigma, sig, rtol=1e-9)


def test_bad_uncertainty_inputs_are_refused_with_a_reason(tmp_path):
    m_path = tmp_path / "survey.bag"
    _bag(m_path, "rawStdDev")
    m = BathymetryMap.from_file(m_path)
    other = tmp_path / "other_crs.tif"
    write_geotiff(other, m.x, m.y, np.ones(m.shape), "EPSG:32618")
    with pytest.raises(MapError, match="CRS .* is not the map's"):
        read_uncertainty(str(other), str(m_path), m.x, m.y, m.crs)
    away = tmp_path / "away.tif"
    write_geotiff(away, m.x + 1e5, m.y, np.ones(m.shape), "EPSG:32619")
    with pytest.raises(MapError, match="no value on the map's grid"):
        read_uncertainty(str(away), str(m_path), m.x, m.y, m.crs)
    with pytest.raises(MapError, match="no such file"):
        read_uncertainty(str(tmp_path / "nope.tif"), str(m_path), m.x, m.y, m.crs)
    with pytest.raises(MapError, match="band 3 requested"):
        read_uncertainty("band:3", str(m_path), m.x, m.y, m.crs)
    with pytest.raises(MapError, match="unknown uncertainty kind 'fuzzy'"):
        sigma_factor("fuzzy", "x.tif")
    with pytest.raises(MapError, match="map_uncertainty_path"):
        P.FixNodeParams(map_path=str(m_path), map_uncertainty_path="nope.tif").load_map()


def test_negative_nan_cells_are_holes_zero_floored(tmp_path):
    path = tmp_path / "survey.bag"
    _, u = _arrays()
    u = u.copy()
    u[5, 5], u[10, 20], u[15, 8] = -0.5, np.nan, 0.0  # north-up rows
    _bag(path, "rawStdDev", u_override=u)
    bm = P.FixNodeParams(map_path=str(path), map_uncertainty_path="band:2").load_map()
    j = lambda r: NY - 1 - r  # noqa: E731  north-up row -> south-up row
    assert np.isnan(bm.z[j(5), 5]) and np.isnan(bm.z[j(10), 20])
    assert np.isfinite(bm.z[j(15), 8])
    assert float(bm.map_variance(bm.x[8], bm.y[j(15)], 0.2)) == pytest.approx(0.04)
