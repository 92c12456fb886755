"""``bathy_fix infomap --route CSV --window SEC``: the window fix's bound along a route."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from bathy_fix import cli
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.core.estimator import crlb
from bathy_fix.core.infomap import positions_at_altitude, predicted_ping
from bathy_fix.core.window import MotionModel, predicted_window_bound
from bathy_fix.interfaces.params.fix_node import sensor_from_params

REPO = Path(__file__).resolve().parents[2]
MAP = REPO / "maps" / "demo_bay.tif"
DVL = {"sonar_geometry": "vectors", "range_cv": 0.01, "min_beams": 4}


def test_window_bound_of_one_ping_is_the_ping_bound():
    bmap = BathymetryMap.from_file(MAP)
    sensor = sensor_from_params(DVL)
    p = positions_at_altitude(bmap, np.array([300600.0]), np.array([4597300.0]), 20.0)
    cov, n = predicted_window_bound(bmap, p, [0.7], [0.0], sensor)
    ping = predicted_ping(bmap, p[0], 0.7, sensor)
    ref = crlb(bmap, ping, p[0], sensor.noise, min_cos_incidence=sensor.min_cos_incidence,
               max_range=sensor.max_range, map_sigma=sensor.map_sigma)
    np.testing.assert_allclose(cov, ref, rtol=1e-9)
    assert n == 5                                            # 4 beams and the altitude
    xy = np.array([[300560.0, 300600.0], [4597260.0, 4597300.0]])
    k = np.linspace(0.0, 1.0, 20)
    track = positions_at_altitude(bmap, np.interp(k, [0, 1], xy[0]),
                                  np.interp(k, [0, 1], xy[1]), 20.0)
    exact, _ = predicted_window_bound(bmap, track, 0.7, np.arange(20.0), sensor,
                                      MotionModel(0.0, 0.0, 0.0))
    loose, _ = predicted_window_bound(bmap, track, 0.7, np.arange(20.0), sensor,
                                      MotionModel(0.05, 0.05, 0.2))
    assert np.trace(exact[:2, :2]) < np.trace(loose[:2, :2]) < np.trace(ref[:2, :2])


def test_infomap_route_window(tmp_path):
    route = tmp_path / "r.csv"
    route.write_text("x,y\n300520,4597220\n300600,4597300\n")
    params = tmp_path / "p.yaml"
    params.write_text("fix_node:\n  ros__parameters:\n" + "".join(
        f"    {k}: {json.dumps(v)}\n" for k, v in DVL.items()))
    med = []
    for extra, out in (([], "one"), (["--window", "20"], "win")):
        assert cli.main(["infomap", str(MAP), "--route", str(route), "--altitude", "20",
                         "--params", str(params), "--route-step", "10", "--out",
                         str(tmp_path / out)] + extra) == 0
        med.append(json.loads((tmp_path / out / "route.json").read_text())["median_sigma_h_m"])
    assert med[1] < 0.5 * med[0] and math.isfinite(med[1])
    assert cli.main(["infomap", str(MAP), "--route", str(route), "--altitude", "20",
                     "--window", "-1", "--out", str(tmp_path / "bad")]) == 2
    assert cli.main(["infomap", str(MAP), "--altitude", "20", "--window", "20", "--out",
                     str(tmp_path / "lattice")]) == 2
