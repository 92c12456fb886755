"""Tests of bathy_fix.core.mapio.GridWindows: every window equals read_grid's, whatever the
file's orientation, masks, scale, depth sign or format; pickling; errors."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import rasterio
from affine import Affine

from bathy_fix.core.mapio import GridWindows, read_grid
from bathy_fix.errors import MapError

X0, Y0, H = 300000.0, 4600000.0, 5.0


def _raster(path, rows, transform, crs="EPSG:32619", **kw):
    prof = dict(driver="GTiff", width=rows.shape[1], height=rows.shape[0], count=1,
                dtype=kw.pop("dtype", "float32"), transform=transform, crs=crs, **kw)
    with rasterio.open(path, "w", **prof) as ds:
        ds.write(rows.astype(prof["dtype"]), 1)
    return path


def _stored(ny=37, nx=45, seed=0):
    rng = np.random.default_rng(seed)
    z = -30.0 + rng.normal(size=(ny, nx)).cumsum(axis=1)
    z[5:9, 10:20] = np.nan
    return z


def _assert_windows(grid, g, rng, n=25):
    np.testing.assert_array_equal(grid.x, g.x)
    np.testing.assert_array_equal(grid.y, g.y)
    assert grid.shape == g.z.shape and grid.crs == g.crs
    np.testing.assert_array_equal(grid.read((0, grid.shape[0]), (0, grid.shape[1])), g.z)
    for _ in range(n):
        j0, j1 = np.sort(rng.choice(grid.shape[0] + 1, 2, replace=False))
        i0, i1 = np.sort(rng.choice(grid.shape[1] + 1, 2, replace=False))
        w = grid.read((j0, j1), (i0, i1))
        assert w.dtype == np.float64 and w.flags.c_contiguous
        np.testing.assert_array_equal(w, g.z[j0:j1, i0:i1])


@pytest.mark.parametrize("orientation", ["north_up", "south_up", "east_to_west"])
def test_windows_equal_read_grid(tmp_path, orientation):
    rows = _stored()
    ny, nx = rows.shape
    t = {"north_up": Affine(H, 0, X0, 0, -H, Y0 + ny * H),
         "south_up": Affine(H, 0, X0, 0, H, Y0),
         "east_to_west": Affine(-H, 0, X0 + nx * H, 0, -H, Y0 + ny * H)}[orientation]
    p = _raster(tmp_path / "m.tif", np.nan_to_num(rows, nan=-9999.0), t, nodata=-9999.0,
                tiled=True, blockxsize=16, blockysize=16)
    grid = GridWindows(p)
    assert grid.windowed and "GTiff band 1" in grid.source
    _assert_windows(grid, read_grid(p), np.random.default_rng(1))
    # depth positive: negated, window by window too
    _assert_windows(GridWindows(p, depth_positive=True), read_grid(p, depth_positive=True),
                    np.random.default_rng(2), n=5)


def test_scaled_integers_masks_and_crs_override(tmp_path):
    rows = np.nan_to_num(_stored(), nan=-327.68)
    p = _raster(tmp_path / "cm.tif", np.rint(rows * 100), Affine(H, 0, X0, 0, -H, Y0),
                crs=None, dtype="int16", nodata=-32768)
    with rasterio.open(p, "r+") as ds:
        ds.scales = (0.01,)
        ds.offsets = (-1.5,)
    with pytest.raises(MapError, match="no CRS"):
        GridWindows(p)
    grid = GridWindows(p, crs="EPSG:32619")
    g = read_grid(p, crs="EPSG:32619")
    assert np.isnan(g.z).any()
    _assert_windows(grid, g, np.random.default_rng(3))


def test_npz_and_geographic_maps_are_read_whole(tmp_path):
    z = _stored(20, 30)
    x, y = X0 + H * np.arange(30), Y0 + H * np.arange(20)
    p = tmp_path / "m.npz"
    np.savez(p, x=x, y=y, z=z, crs="EPSG:32619")
    grid = GridWindows(p)
    assert not grid.windowed
    _assert_windows(grid, read_grid(p), np.random.default_rng(4))
    geo = _raster(tmp_path / "geo.tif", np.nan_to_num(z, nan=-50.0),
                  Affine(1e-4, 0, -71.4, 0, -1e-4, 41.5), crs="EPSG:4326")
    grid = GridWindows(geo)
    assert not grid.windowed and "reprojected" in grid.source
    _assert_windows(grid, read_grid(geo), np.random.default_rng(5), n=5)


def test_pickles_as_its_arguments(tmp_path):
    rows = _stored()
    p = _raster(tmp_path / "m.tif", np.nan_to_num(rows, nan=-9999.0),
                Affine(H, 0, X0, 0, -H, Y0 + rows.shape[0] * H), nodata=-9999.0)
    grid = GridWindows(p, depth_positive=True)
    blob = pickle.dumps(grid)
    assert len(blob) < 2000  # no array, no open file
    back = pickle.loads(blob)
    np.testing.assert_array_equal(back.read((3, 20), (4, 30)), grid.read((3, 20), (4, 30)))


def test_errors_name_the_file(tmp_path):
    with pytest.raises(MapError, match="no such file"):
        GridWindows(tmp_path / "missing.tif")
    with pytest.raises(MapError, match="is a directory"):
        GridWindows(tmp_path)
    (tmp_path / "junk.tif").write_bytes(b"not a tiff")
    with pytest.raises(MapError, match="junk.tif.*not a readable raster"):
        GridWindows(tmp_path / "junk.tif")
    rows = _stored()
    p = _raster(tmp_path / "m.tif", np.nan_to_num(rows, nan=-9999.0),
                Affine(H, 0, X0, 0, -H, Y0 + rows.shape[0] * H), nodata=-9999.0)
    with pytest.raises(MapError, match="band 2 requested"):
        GridWindows(p, band=2)
    grid = GridWindows(p)
    for rows_, cols in [((0, 0), (0, 3)), ((-1, 3), (0, 3)), ((0, 3), (0, 999))]:
        with pytest.raises(ValueError, match="empty or outside"):
            grid.read(rows_, cols)


def test_a_corrupt_block_is_a_map_error(tmp_path):
    """A damaged compressed block fails the windows that touch it, not the others."""
    rows = np.nan_to_num(_stored(64, 64), nan=-9999.0)
    p = _raster(tmp_path / "m.tif", rows, Affine(H, 0, X0, 0, -H, Y0 + 64 * H),
                nodata=-9999.0, tiled=True, blockxsize=16, blockysize=16, compress="deflate")
    with rasterio.open(p) as ds:
        off = int(ds.get_tag_item("BLOCK_OFFSET_0_0", "TIFF", bidx=1))
        size = int(ds.get_tag_item("BLOCK_SIZE_0_0", "TIFF", bidx=1))
    with open(p, "r+b") as f:
        f.seek(off)
        f.write(b"\xff" * size)
    grid = GridWindows(p)
    # raster block (0, 0) is the north-west corner: the last node rows, the first columns
    with pytest.raises(MapError, match="m.tif.*cannot be read"):
        grid.read((60, 64), (0, 4))
    np.testing.assert_array_equal(grid.read((0, 40), (20, 64)),
                                  rows.astype(np.float32)[::-1][0:40, 20:64])
