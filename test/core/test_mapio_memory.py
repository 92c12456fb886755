"""A map too large for the memory is refused from its header, before any node is read
(issue 23 item 8: a 20,000^2 map used to end in a MemoryError traceback after 32 s)."""

from __future__ import annotations

import time

import numpy as np
import pytest
import rasterio
from affine import Affine

from bathy_fix.core import mapio
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.errors import MapError


def _sparse_tif(path, n: int) -> None:
    """An n x n float32 GeoTIFF with no block written (a few kB on disk, n^2 on reading)."""
    with rasterio.open(path, "w", driver="GTiff", width=n, height=n, count=1,
                       dtype="float32", crs="EPSG:32619", nodata=np.nan, tiled=True,
                       blockxsize=512, blockysize=512, compress="deflate", sparse_ok=True,
                       bigtiff="yes", transform=Affine(5.0, 0.0, 300000.0, 0.0, -5.0, 4600000.0)):
        pass


def test_a_20000_squared_map_is_refused_before_loading(tmp_path):
    path = tmp_path / "huge.tif"
    _sparse_tif(path, 20_000)
    t0 = time.perf_counter()
    with pytest.raises(MapError) as exc:
        mapio.read_grid(path, max_bytes=8_000_000_000)
    assert time.perf_counter() - t0 < 2.0
    msg = str(exc.value)
    assert "huge.tif" in msg and "20000 x 20000 nodes" in msg
    need = mapio.map_memory_estimate(20_000, 20_000)
    assert need > 8e9 and f"{need / 1e9:.1f} GB" in msg
    assert "8.0 GB limit" in msg and "gdal_translate" in msg


def test_the_default_limit_is_the_memory_available(tmp_path):
    avail = mapio.available_memory()
    assert avail is not None and avail > 0
    n = int(np.sqrt(2.0 * avail / mapio.MAP_BYTES_PER_NODE))   # twice what is available
    path = tmp_path / "huge.tif"
    _sparse_tif(path, n)
    with pytest.raises(MapError, match=f"{n} x {n} nodes need about .* GB available"):
        BathymetryMap.from_file(path)


def test_npz_maps_are_checked_from_their_header(tmp_path):
    x = 5.0 * np.arange(300)
    np.savez(tmp_path / "m.npz", x=x, y=x, z=np.zeros((300, 300)), crs="EPSG:32619")
    need = mapio.map_memory_estimate(300, 300)
    with pytest.raises(MapError, match="300 x 300 nodes"):
        mapio.read_grid(tmp_path / "m.npz", max_bytes=need - 1)
    assert mapio.read_grid(tmp_path / "m.npz", max_bytes=need).z.shape == (300, 300)
