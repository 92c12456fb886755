"""Maps shared by the command-line tests."""

from __future__ import annotations

import pytest

from bathy_fix.core import terrain as T
from bathy_fix.core.mapio import write_geotiff


@pytest.fixture(scope="module")
def small_map(tmp_path_factory):
    """A 61 x 41-node rough map (5 m) in UTM 19N near the demo site, as a GeoTIFF."""
    t = T.rough(seed=11, spacing=5.0, extent=(300.0, 200.0), relief_m=2.0,
                origin=(T.DEMO_ORIGIN[0] + 1000.0, T.DEMO_ORIGIN[1] + 500.0))
    path = tmp_path_factory.mktemp("maps") / "small.tif"
    write_geotiff(path, t.x, t.y, t.z, T.DEMO_CRS)
    return path
