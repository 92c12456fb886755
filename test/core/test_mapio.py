"""Tests of bathy_fix.core.mapio: every supported format, georeferencing conventions, errors."""

from __future__ import annotations

import os
import re
import struct
import warnings
from pathlib import Path

import numpy as np
import pyproj
import pytest
import rasterio
import rasterio.shutil
from affine import Affine

from bathy_fix.core.mapio import GridData, read_grid, utm_crs_for, write_geotiff
from bathy_fix.errors import MapError

REPO = Path(__file__).resolve().parents[2]
UTM19 = pyproj.CRS.from_epsg(32619)
X0, Y0, H = 300000.0, 4600000.0, 5.0  # first node and spacing of the small test grids


def small_grid(nx: int = 6, ny: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Asymmetric grid (float32-exact values): z[j, i] = -20 - i - 10 j."""
    x = X0 + H * np.arange(nx)
    y = Y0 + H * np.arange(ny)
    z = -20.0 - np.arange(nx)[None, :] - 10.0 * np.arange(ny)[:, None]
    return x, y, z


def write_raw(path, data_rows_as_stored, transform, crs="EPSG:32619", **kw) -> None:
    """Write rows exactly as stored in the file (row 0 first) with rasterio."""
    a = np.asarray(data_rows_as_stored)
    prof = dict(driver="GTiff", width=a.shape[1], height=a.shape[0], count=1,
                dtype=kw.pop("dtype", "float32"), transform=transform, **kw)
    if crs is not None:
        prof["crs"] = crs
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        with rasterio.open(path, "w", **prof) as ds:
            ds.write(a.astype(prof["dtype"]), 1)


def north_up(x, z) -> tuple[Affine, np.ndarray]:
    """Pixel-is-area north-up transform whose pixel centres are the nodes, rows flipped."""
    return Affine(H, 0, x[0] - H / 2, 0, -H, Y0 + H * (z.shape[0] - 1) + H / 2), z[::-1]


def assert_small_grid(g: GridData, x, y, z) -> None:
    assert isinstance(g, GridData)
    np.testing.assert_array_equal(g.x, x)
    np.testing.assert_array_equal(g.y, y)
    np.testing.assert_array_equal(g.z, z)
    assert g.z.dtype == np.float64 and g.z.shape == (y.size, x.size)


# --------------------------------------------------------------------------------------
# GeoTIFF
# --------------------------------------------------------------------------------------


def test_geotiff_roundtrip_exact(tmp_path):
    x, y, z = small_grid()
    p = tmp_path / "g.tif"
    write_geotiff(p, x, y, z, "EPSG:32619")
    g = read_grid(p)
    assert_small_grid(g, x, y, z)
    assert g.crs == UTM19 and g.crs.to_epsg() == 32619
    assert str(p) in g.source and "GTiff" in g.source
    with rasterio.open(p) as ds:  # the file itself: north-up, pixel centres at the nodes
        assert ds.transform == Affine(H, 0, X0 - H / 2, 0, -H, y[-1] + H / 2)
        assert ds.tags()["AREA_OR_POINT"] == "Area"
        assert ds.profile["compress"] == "deflate"
        assert ds.read(1)[0, 0] == z[-1, 0]  # first stored row is the northernmost


def test_geotiff_north_up_and_south_up_agree(tmp_path):
    x, y, z = small_grid()
    t, rows = north_up(x, z)
    write_raw(tmp_path / "n.tif", rows, t)
    south = Affine(H, 0, X0 - H / 2, 0, H, Y0 - H / 2)  # positive dy, rows already ascending
    write_raw(tmp_path / "s.tif", z, south)
    assert_small_grid(read_grid(tmp_path / "n.tif"), x, y, z)
    assert_small_grid(read_grid(tmp_path / "s.tif"), x, y, z)


def _patch_raster_type_to_point(src: Path, dst: Path) -> None:
    """Change GTRasterTypeGeoKey (1025) from PixelIsArea (1) to PixelIsPoint (2) in place.

    This produces a file as a non-GDAL writer would make it: tie point at the centre of the
    first pixel (which is where the node is), PixelIsPoint, no half-pixel shift.
    """
    raw = src.read_bytes()
    area = struct.pack("<4H", 1025, 0, 1, 1)
    assert raw.count(area) == 1
    dst.write_bytes(raw.replace(area, struct.pack("<4H", 1025, 0, 1, 2)))


def test_pixel_is_point_geotiff_nodes_at_tiepoints(tmp_path):
    x, y, z = small_grid()
    # Raw tie point = first node (north-west), as a PixelIsPoint file stores it.
    tie = Affine(H, 0, x[0], 0, -H, y[-1])
    write_raw(tmp_path / "area.tif", z[::-1], tie)
    _patch_raster_type_to_point(tmp_path / "area.tif", tmp_path / "point.tif")
    with rasterio.open(tmp_path / "point.tif") as ds:
        assert ds.tags()["AREA_OR_POINT"] == "Point"
        # GDAL already shifts PixelIsPoint georeferencing to the corner convention.
        assert ds.transform.c == x[0] - H / 2 and ds.transform.f == y[-1] + H / 2
    g = read_grid(tmp_path / "point.tif")
    assert_small_grid(g, x, y, z)  # node = tie point, not shifted twice
    # The same raw numbers tagged PixelIsArea put the nodes half a cell inside the corner.
    ga = read_grid(tmp_path / "area.tif")
    np.testing.assert_array_equal(ga.x, x + H / 2)
    np.testing.assert_array_equal(ga.y, y - H / 2)


def test_pixel_is_point_ignores_user_gtiff_point_geo_ignore(tmp_path):
    x, y, z = small_grid()
    write_raw(tmp_path / "area.tif", z[::-1], Affine(H, 0, x[0], 0, -H, y[-1]))
    _patch_raster_type_to_point(tmp_path / "area.tif", tmp_path / "point.tif")
    with rasterio.Env(GTIFF_POINT_GEO_IGNORE="YES"):
        g = read_grid(tmp_path / "point.tif")
    assert_small_grid(g, x, y, z)


def test_pixel_is_point_written_by_gdal_roundtrips(tmp_path):
    """GDAL writing AREA_OR_POINT=Point shifts the stored tie point; reading shifts back."""
    x, y, z = small_grid()
    t, rows = north_up(x, z)
    p = tmp_path / "gdal_point.tif"
    with rasterio.open(p, "w", driver="GTiff", width=x.size, height=y.size, count=1,
                       dtype="float32", crs="EPSG:32619", transform=t) as ds:
        ds.update_tags(AREA_OR_POINT="Point")
        ds.write(rows.astype("float32"), 1)
    with rasterio.Env(GTIFF_POINT_GEO_IGNORE="YES"), rasterio.open(p) as ds:
        assert ds.transform.c == x[0]  # stored tie point: the first node itself
    assert_small_grid(read_grid(p), x, y, z)


def test_nodata_and_mask_become_nan(tmp_path):
    x, y, z = small_grid()
    t, rows = north_up(x, z)
    # float with a sentinel nodata
    r = rows.copy()
    r[0, 0] = -9999.0
    write_raw(tmp_path / "f.tif", r, t, nodata=-9999.0)
    g = read_grid(tmp_path / "f.tif")
    assert np.isnan(g.z[-1, 0]) and np.isfinite(g.z).sum() == z.size - 1
    # int16 with nodata, scaled (centimetres): scale/offset applied
    cm = np.rint(rows * 100).astype(np.int16)
    cm[1, 2] = -32768
    p = tmp_path / "i.tif"
    write_raw(p, cm, t, dtype="int16", nodata=-32768)
    with rasterio.open(p, "r+") as ds:
        ds.scales = (0.01,)
        ds.offsets = (0.0,)
    g = read_grid(p)
    assert np.isnan(g.z[-2, 2])
    ok = np.isfinite(g.z)
    np.testing.assert_allclose(g.z[ok], z[ok], atol=1e-9)
    # an internal mask band without a nodata value
    p = tmp_path / "m.tif"
    write_raw(p, rows, t)
    with rasterio.Env(GDAL_TIFF_INTERNAL_MASK=True), rasterio.open(p, "r+") as ds:
        mask = np.full(rows.shape, 255, np.uint8)
        mask[0, :2] = 0
        ds.write_mask(mask)
    g = read_grid(p)
    assert np.isnan(g.z[-1, :2]).all() and np.isfinite(g.z).sum() == z.size - 2


def test_nan_nodata_written_and_read(tmp_path):
    x, y, z = small_grid()
    z = z.copy()
    z[1, 3] = np.nan
    write_geotiff(tmp_path / "n.tif", x, y, z, UTM19)
    g = read_grid(tmp_path / "n.tif")
    assert np.isnan(g.z[1, 3]) and np.isfinite(g.z).sum() == z.size - 1
    with rasterio.open(tmp_path / "n.tif") as ds:
        assert np.isnan(ds.nodata)


def test_depth_positive_negates(tmp_path):
    x, y, z = small_grid()
    write_geotiff(tmp_path / "d.tif", x, y, -z, UTM19)  # file holds depth (positive down)
    assert_small_grid(read_grid(tmp_path / "d.tif", depth_positive=True), x, y, z)
    assert_small_grid(read_grid(tmp_path / "d.tif"), x, y, -z)


def test_crs_argument_overrides_and_supplies(tmp_path):
    x, y, z = small_grid()
    t, rows = north_up(x, z)
    write_raw(tmp_path / "nocrs.tif", rows, t, crs=None)
    with pytest.raises(MapError, match=re.escape(str(tmp_path / "nocrs.tif")) + ".*no CRS"):
        read_grid(tmp_path / "nocrs.tif")
    assert read_grid(tmp_path / "nocrs.tif", crs="EPSG:32619").crs == UTM19
    assert read_grid(tmp_path / "nocrs.tif", crs=32619).crs == UTM19
    write_raw(tmp_path / "crs.tif", rows, t, crs="EPSG:32618")
    assert read_grid(tmp_path / "crs.tif").crs.to_epsg() == 32618
    assert read_grid(tmp_path / "crs.tif", crs=UTM19).crs == UTM19


def test_band_selection(tmp_path):
    x, y, z = small_grid()
    p = tmp_path / "multi.tif"
    write_geotiff(p, x, y, np.stack([z, 2 * z, 3 * z]), UTM19,
                  descriptions=["elevation", "twice", "thrice"])
    with rasterio.open(p) as ds:
        assert ds.count == 3 and ds.descriptions == ("elevation", "twice", "thrice")
    assert_small_grid(read_grid(p, band=3), x, y, 3 * z)
    with pytest.raises(MapError, match=re.escape(str(p)) + ".*band 4"):
        read_grid(p, band=4)
    with pytest.raises(MapError, match=re.escape(str(p)) + ".*band"):
        read_grid(p, band=0)


# --------------------------------------------------------------------------------------
# Other formats
# --------------------------------------------------------------------------------------


def test_esri_ascii_corner_center_nodata_prj(tmp_path):
    x, y, z = small_grid()
    zz = z.copy()
    zz[0, 0] = np.nan
    body = "\n".join(" ".join("-9999" if np.isnan(v) else f"{v:g}" for v in row)
                     for row in zz[::-1]) + "\n"
    hdr = f"ncols {x.size}\nnrows {y.size}\n"
    corner = tmp_path / "corner.asc"
    corner.write_text(hdr + f"xllcorner {X0 - H / 2}\nyllcorner {Y0 - H / 2}\n"
                      f"cellsize {H}\nNODATA_value -9999\n" + body)
    center = tmp_path / "center.asc"
    center.write_text(hdr + f"xllcenter {X0}\nyllcenter {Y0}\ncellsize {H}\n"
                      "NODATA_value -9999\n" + body)
    with pytest.raises(MapError, match=re.escape(str(corner)) + ".*no CRS"):
        read_grid(corner)
    for p in (corner, center):
        g = read_grid(p, crs="EPSG:32619")
        np.testing.assert_array_equal(g.x, x)
        np.testing.assert_array_equal(g.y, y)
        np.testing.assert_array_equal(np.isnan(g.z), np.isnan(zz))
        np.testing.assert_array_equal(g.z[1:], zz[1:])
        assert "AAIGrid" in g.source
    (tmp_path / "center.prj").write_text(UTM19.to_wkt("WKT1_ESRI"))
    assert read_grid(center).crs.to_epsg() == 32619


def test_gridded_xyz(tmp_path):
    x, y, z = small_grid()
    p = tmp_path / "g.xyz"
    lines = [f"{x[i]:.1f} {y[j]:.1f} {z[j, i]:g}" for j in range(y.size - 1, -1, -1)
             for i in range(x.size)]
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(MapError, match=re.escape(str(p)) + ".*no CRS"):
        read_grid(p)
    g = read_grid(p, crs="EPSG:32619")
    assert_small_grid(g, x, y, z)
    assert "XYZ" in g.source


def _write_netcdf(path, x, y, z, *, cf=True, gmt=False):
    from scipy.io import netcdf_file

    f = netcdf_file(str(path), "w")
    f.Conventions = "COARDS, CF-1.5" if gmt else "CF-1.7"
    if gmt:
        f.node_offset = np.int32(0)  # gridline registration: coordinates are the nodes
    f.createDimension("x", x.size)
    f.createDimension("y", y.size)
    vx = f.createVariable("x", "d", ("x",))
    vx[:] = x
    vy = f.createVariable("y", "d", ("y",))
    vy[:] = y
    if gmt:  # as GMT 5/6 writes projected grids
        vx.long_name, vx.axis, vx.actual_range = "x", "X", np.array([x[0], x[-1]])
        vy.long_name, vy.axis, vy.actual_range = "y", "Y", np.array([y[0], y[-1]])
    else:
        vx.standard_name, vx.units = "projection_x_coordinate", "m"
        vy.standard_name, vy.units = "projection_y_coordinate", "m"
    vz = f.createVariable("z", "f", ("y", "x"))
    vz[:] = np.where(np.isnan(z), -9999.0, z)
    vz._FillValue = np.float32(-9999.0)
    if cf:
        c = f.createVariable("crs", "i", ())
        c.grid_mapping_name = "transverse_mercator"
        c.crs_wkt = UTM19.to_wkt("WKT1_GDAL")
        vz.grid_mapping = "crs"
    f.close()


def test_netcdf_cf_with_crs(tmp_path):
    x, y, z = small_grid()
    z = z.copy()
    z[2, 1] = np.nan
    p = tmp_path / "cf.nc"
    _write_netcdf(p, x, y, z)
    g = read_grid(p)
    assert "netCDF" in g.source and g.crs == UTM19
    np.testing.assert_array_equal(g.x, x)
    np.testing.assert_array_equal(g.y, y)
    np.testing.assert_array_equal(np.isnan(g.z), np.isnan(z))
    np.testing.assert_array_equal(np.nan_to_num(g.z), np.nan_to_num(z))


def test_gmt_grd_netcdf(tmp_path):
    x, y, z = small_grid()
    p = tmp_path / "bay.grd"
    _write_netcdf(p, x, y, z, cf=False, gmt=True)
    with pytest.raises(MapError, match=re.escape(str(p)) + ".*no CRS"):
        read_grid(p)
    assert_small_grid(read_grid(p, crs="EPSG:32619"), x, y, z)


def test_netcdf_written_by_gdal(tmp_path):
    # rasterio blacklists the netCDF driver in "w" mode; CreateCopy (shutil.copy) works.
    x, y, z = small_grid()
    write_geotiff(tmp_path / "g.tif", x, y, z, UTM19)
    rasterio.shutil.copy(tmp_path / "g.tif", tmp_path / "g.nc", driver="netCDF")
    g = read_grid(tmp_path / "g.nc")
    assert_small_grid(g, x, y, z)
    assert g.crs == UTM19


def test_bag(tmp_path):
    x, y, z = small_grid()
    t, rows = north_up(x, z)
    p = tmp_path / "g.bag"
    with rasterio.open(p, "w", driver="BAG", width=x.size, height=y.size, count=1,
                       dtype="float32", crs="EPSG:32619", transform=t) as ds:
        ds.write(rows.astype("float32"), 1)
    with rasterio.open(p) as ds:
        assert ds.count == 2 and ds.crs.to_wkt().startswith("COMPD_CS")  # UTM + vertical
        xml = ds.tags(ns="xml:BAG")["xml:BAG"]
    # BAG stores node positions (pixel-is-point): the corner points are the first/last nodes.
    m = re.search(r"<gml:coordinates[^>]*>([^<]+)</gml:coordinates>", xml)
    (llx, lly), (urx, ury) = (map(float, c.split(",")) for c in m.group(1).split())
    assert (llx, lly, urx, ury) == (x[0], y[0], x[-1], y[-1])
    g = read_grid(p)
    assert_small_grid(g, x, y, z)
    assert g.crs == UTM19  # horizontal part of the compound CRS
    with pytest.raises(MapError, match=re.escape(str(p)) + ".*band 3 requested, file has 2"):
        read_grid(p, band=3)


def test_npz_variants(tmp_path):
    x, y, z = small_grid()
    p = tmp_path / "a.npz"
    np.savez(p, x=x, y=y, z=z, crs="EPSG:32619")
    g = read_grid(p)
    assert_small_grid(g, x, y, z)
    assert g.crs == UTM19 and "npz" in g.source
    # WKT crs, descending y with rows to match, depth flag
    np.savez(p, x=x, y=y[::-1], z=-z[::-1], crs=UTM19.to_wkt(), depth_positive=True)
    assert_small_grid(read_grid(p), x, y, z)
    # integer EPSG, crs= override, NaN and inf as no data
    zz = z.copy()
    zz[0, 0] = np.inf
    np.savez(p, x=x, y=y, z=zz, crs=32618)
    g = read_grid(p, crs="EPSG:32619")
    assert g.crs == UTM19 and np.isnan(g.z[0, 0])
    # no crs key
    np.savez(p, x=x, y=y, z=z)
    with pytest.raises(MapError, match=re.escape(str(p)) + ".*no CRS"):
        read_grid(p)
    assert read_grid(p, crs="EPSG:32619").crs == UTM19


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(z=np.zeros((3, 3))), "z"),  # wrong shape
        (dict(x=X0 + np.array([0.0, 5.0, 10.0, 20.0, 25.0, 30.0])), "not uniform"),
        (dict(x=X0 + np.array([0.0, 5.0, 5.0, 10.0, 15.0, 20.0])), "monotonic"),
    ],
)
def test_npz_bad_layout(tmp_path, kw, match):
    x, y, z = small_grid()
    arrays = dict(x=x, y=y, z=z, crs="EPSG:32619")
    arrays.update(kw)
    p = tmp_path / "bad.npz"
    np.savez(p, **arrays)
    with pytest.raises(MapError, match=re.escape(str(p)) + ".*" + match):
        read_grid(p)
    np.savez(p, x=x, z=z)
    with pytest.raises(MapError, match=re.escape(str(p)) + ".*lacks"):
        read_grid(p)


# --------------------------------------------------------------------------------------
# Geographic rasters -> UTM
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "lon0, lat0, epsg",
    [(-71.42, 41.49, 32619), (151.20, -33.90, 32756)],
)
def test_geographic_reprojected_to_utm(tmp_path, lon0, lat0, epsg):
    dlon = dlat = 0.0001  # ~11.1 m north-south
    nx, ny = 300, 200
    lon = lon0 + dlon * (np.arange(nx) + 0.5)
    lat = lat0 + dlat * (ny - np.arange(ny) - 0.5)  # north-up rows
    lon2, lat2 = np.meshgrid(lon, lat)
    utm = pyproj.CRS.from_epsg(epsg)
    fwd = pyproj.Transformer.from_crs(4326, utm, always_xy=True)
    e, n = fwd.transform(lon2, lat2)
    e0, n0 = e.mean(), n.mean()
    plane = -25.0 + 0.01 * (e - e0) - 0.02 * (n - n0)  # a plane in metric coordinates
    plane[100:103, 150:153] = np.nan  # a hole survives reprojection
    t = Affine(dlon, 0, lon0, 0, -dlat, lat0 + ny * dlat)
    p = tmp_path / "geo.tif"
    write_raw(p, plane, t, crs="EPSG:4326", nodata=np.nan)
    g = read_grid(p)
    assert g.crs.to_epsg() == epsg
    assert "reprojected from EPSG:4326" in g.source and f"EPSG:{epsg}" in g.source
    dx, dy = np.diff(g.x), np.diff(g.y)
    np.testing.assert_allclose(dx, 11.0)
    np.testing.assert_allclose(dy, 11.0)
    np.testing.assert_array_equal(g.x % 11.0, 0.0)  # nodes on multiples of the spacing
    # Extent: the valid grid reaches to within a few cells of the source footprint's corners.
    assert e.min() - 11 <= g.x[0] <= e.min() + 33 and e.max() - 33 <= g.x[-1] <= e.max() + 11
    assert n.min() - 11 <= g.y[0] <= n.min() + 33 and n.max() - 33 <= g.y[-1] <= n.max() + 11
    X, Y = np.meshgrid(g.x, g.y)
    want = -25.0 + 0.01 * (X - e0) - 0.02 * (Y - n0)
    ok = np.isfinite(g.z)
    assert ok.mean() > 0.9  # NaN only in the edge slivers of the rotated footprint and hole
    np.testing.assert_allclose(g.z[ok], want[ok], atol=0.02)
    # the hole is still a hole
    hole_e, hole_n = fwd.transform(lon[151], lat[101])
    j, i = np.argmin(np.abs(g.y - hole_n)), np.argmin(np.abs(g.x - hole_e))
    assert np.isnan(g.z[j, i])


def test_utm_crs_for():
    assert utm_crs_for(-71.4, 41.5).to_epsg() == 32619
    assert utm_crs_for(-69.0 - 1e-9, 41.5).to_epsg() == 32619
    assert utm_crs_for(151.2, -33.9).to_epsg() == 32756
    assert utm_crs_for(180.0, 10.0).to_epsg() == 32601
    assert utm_crs_for(179.99, 10.0).to_epsg() == 32660


# --------------------------------------------------------------------------------------
# Bad inputs: MapError naming the path
# --------------------------------------------------------------------------------------


def test_missing_file_text_file_directory(tmp_path):
    missing = tmp_path / "nope.tif"
    with pytest.raises(MapError, match=re.escape(str(missing)) + ".*no such file"):
        read_grid(missing)
    txt = tmp_path / "notes.txt"
    txt.write_text("this is not a raster\njust text\n")
    with pytest.raises(MapError, match=re.escape(str(txt)) + ".*not a readable raster"):
        read_grid(txt)
    fake = tmp_path / "fake.tif"
    fake.write_bytes(b"II*\x00garbage")
    with pytest.raises(MapError, match=re.escape(str(fake))):
        read_grid(fake)
    fakez = tmp_path / "fake.npz"
    fakez.write_text("not a zip")
    with pytest.raises(MapError, match=re.escape(str(fakez))):
        read_grid(fakez)
    with pytest.raises(MapError, match=re.escape(str(tmp_path)) + ".*directory"):
        read_grid(tmp_path)
    assert issubclass(MapError, ValueError)


def test_rotated_geotransforms_rejected(tmp_path):
    z = np.full((10, 10), -20.0)
    geo = tmp_path / "geo_rot.tif"
    write_raw(geo, z, Affine(1e-4, 2e-5, -71.4, 2e-5, -1e-4, 41.5), crs="EPSG:4326")
    with pytest.raises(MapError, match=re.escape(str(geo)) + ".*rotated"):
        read_grid(geo)
    utm = tmp_path / "utm_shear.tif"
    write_raw(utm, z, Affine(5, 0.5, X0, 0, -5, Y0))
    with pytest.raises(MapError, match=re.escape(str(utm)) + ".*rotated or sheared"):
        read_grid(utm)


def test_all_nan_rejected(tmp_path):
    x, y, z = small_grid()
    p = tmp_path / "empty.tif"
    write_geotiff(p, x, y, np.full_like(z, np.nan), UTM19)
    with pytest.raises(MapError, match=re.escape(str(p)) + ".*no valid data"):
        read_grid(p)
    q = tmp_path / "empty.npz"
    np.savez(q, x=x, y=y, z=np.full_like(z, np.nan), crs="EPSG:32619")
    with pytest.raises(MapError, match=re.escape(str(q)) + ".*no valid data"):
        read_grid(q)


def test_non_metre_and_non_projected_crs_rejected(tmp_path):
    x, y, z = small_grid()
    p = tmp_path / "feet.tif"
    write_geotiff(p, x, y, z, "EPSG:2249")  # NAD83 / Massachusetts Mainland (ftUS)
    with pytest.raises(MapError, match=re.escape(str(p)) + ".*metres"):
        read_grid(p)
    q = tmp_path / "g.tif"
    write_geotiff(q, x, y, z, UTM19)
    with pytest.raises(MapError, match=re.escape(str(q)) + ".*not a projected metric CRS"):
        read_grid(q, crs="EPSG:4978")  # geocentric
    with pytest.raises(MapError, match=re.escape(str(q)) + ".*not a valid CRS"):
        read_grid(q, crs="EPSG:999999")


# --------------------------------------------------------------------------------------
# write_geotiff validation
# --------------------------------------------------------------------------------------


def test_write_geotiff_validation(tmp_path):
    x, y, z = small_grid()
    p = tmp_path / "w.tif"
    with pytest.raises(ValueError, match="z must have shape"):
        write_geotiff(p, x, y, z.T, UTM19)
    with pytest.raises(ValueError, match="x must be uniformly spaced"):
        write_geotiff(p, np.r_[x[:-1], x[-1] + 1.0], y, z, UTM19)
    with pytest.raises(ValueError, match="y must be strictly ascending"):
        write_geotiff(p, x, y[::-1], z, UTM19)
    with pytest.raises(ValueError, match="descriptions"):
        write_geotiff(p, x, y, z, UTM19, descriptions=["a", "b"])
    with pytest.raises(ValueError, match="nodata must be finite"):
        write_geotiff(p, x, y, z, UTM19, dtype="int16")
    write_geotiff(p, x, y, z, UTM19, dtype="int16", nodata=-32768)
    assert_small_grid(read_grid(p), x, y, z)


# --------------------------------------------------------------------------------------
# The shipped demo map
# --------------------------------------------------------------------------------------


def test_shipped_demo_map():
    p = REPO / "maps" / "demo_bay.tif"
    assert os.path.getsize(p) <= 2_000_000
    g = read_grid(p)
    assert g.crs.to_epsg() == 32619
    assert g.z.shape == (400, 500)
    assert (g.x[0], g.y[0], g.x[1] - g.x[0], g.y[1] - g.y[0]) == (298500.0, 4596000.0, 5.0, 5.0)
    assert np.isnan(g.z).sum() == 16 and np.isnan(g.z[380:384, 10:14]).all()
    assert -46 < np.nanmin(g.z) < -40 and -12 < np.nanmax(g.z) < -9
