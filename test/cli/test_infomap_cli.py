"""Tests of `bathy_fix infomap` (bathy_fix.cli.infomap): files, georeferencing, routes, the
sensor model of the parameters, errors."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
import rasterio

from bathy_fix import cli
from bathy_fix.cli.infomap import ROUTE_COLUMNS, sensor_from_params
from bathy_fix.core import frames as F
from bathy_fix.core import infomap as I
from bathy_fix.core import terrain as T
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.core.mapio import write_geotiff
from bathy_fix.interfaces.params.fix_node import validate


def _run(*argv) -> int:
    return cli.main(["infomap", *map(str, argv), "--quiet"])


def test_lattice_step1_georeferencing_equals_input(small_map, tmp_path, capsys):
    out = tmp_path / "out"
    assert _run(small_map, "--altitude", 10, "--out", out) == 0
    assert "observable" in capsys.readouterr().out
    for name in ("infomap.tif", "infomap.png", "infomap.json"):
        assert (out / name).stat().st_size > 0
    with rasterio.open(small_map) as src, rasterio.open(out / "infomap.tif") as dst:
        assert dst.crs == src.crs
        assert dst.transform.almost_equals(src.transform, precision=1e-9)
        assert (dst.width, dst.height) == (src.width, src.height)
        assert dst.count == len(I.SINGLE_HEADING_BANDS)
        assert [d.split(":")[0] for d in dst.descriptions] == list(I.SINGLE_HEADING_BANDS)
        assert dst.tags()["AREA_OR_POINT"] == "Area"
        assert dst.tags()["ALTITUDE_M"] == "10"
        band1 = dst.read(1)[::-1]  # north-up rows -> ascending y
    # band 1 equals the core's horizontal 1-sigma (float32 on disk)
    m = BathymetryMap.from_file(small_map)
    im = I.infomap(m, 10.0, 0.0)
    np.testing.assert_allclose(band1, im.band("sigma_h"), rtol=1e-6, equal_nan=True)
    assert np.isfinite(band1).mean() > 0.5
    stats = json.loads((out / "infomap.json").read_text())
    assert stats["lattice_shape"] == [41, 61] and stats["headings_deg"] == [0.0]


def test_lattice_step3_is_consistent(small_map, tmp_path):
    out = tmp_path / "out"
    assert _run(small_map, "--altitude", 10, "--step", 3, "--heading", 45, "--out", out) == 0
    with rasterio.open(small_map) as src, rasterio.open(out / "infomap.tif") as dst:
        s, d = src.transform, dst.transform
        assert dst.crs == src.crs
        assert d.a == pytest.approx(3 * s.a) and d.e == pytest.approx(3 * s.e)
        assert (dst.width, dst.height) == (math.ceil(src.width / 3), math.ceil(src.height / 3))
        # pixel centres are the lattice nodes: every 3rd map node from the first (the output
        # extends half a lattice cell past them, i.e. beyond the map's edge by one node)
        cx, _ = d @ (0.5, 0.5)
        assert cx == pytest.approx((s @ (0.5, 0.5))[0])
        m = BathymetryMap.from_file(small_map)
        ys = [(d @ (0.5, r + 0.5))[1] for r in range(dst.height)]
        np.testing.assert_allclose(sorted(ys), m.y[::3], atol=1e-6)
        xs = [(d @ (c + 0.5, 0.5))[0] for c in range(dst.width)]
        np.testing.assert_allclose(xs, m.x[::3], atol=1e-6)


def test_heading_all(small_map, tmp_path):
    out = tmp_path / "out"
    assert _run(small_map, "--altitude", 12, "--step", 4, "--heading", "all", "--headings", 4,
                "--out", out) == 0
    with rasterio.open(out / "infomap.tif") as dst:
        assert dst.count == len(I.ALL_HEADINGS_BANDS)
        assert dst.descriptions[0].startswith("sigma_h: worst heading")
        assert dst.tags()["HEADINGS_DEG"] == "0 90 180 270"
        worst, mean = dst.read(1), dst.read(8)
    ok = np.isfinite(worst)
    assert ok.any() and np.all(worst[ok] >= mean[ok] - 1e-5)


def test_params_file_changes_the_bound(small_map, tmp_path):
    base = tmp_path / "base"
    assert _run(small_map, "--altitude", 10, "--step", 5, "--out", base) == 0
    yaml = tmp_path / "fix_node.yaml"
    yaml.write_text("fix_node:\n  ros__parameters:\n    range_cv: 0.02\n"
                    "    max_horizontal_sigma: 50.0\n")
    tuned = tmp_path / "tuned"
    assert _run(small_map, "--altitude", 10, "--step", 5, "--params", yaml, "--out", tuned) == 0
    with rasterio.open(base / "infomap.tif") as a, rasterio.open(tuned / "infomap.tif") as b:
        sa, sb = a.read(1), b.read(1)
    both = np.isfinite(sa) & np.isfinite(sb)
    assert both.any() and np.all(sb[both] < sa[both])
    assert np.isfinite(sb).sum() >= np.isfinite(sa).sum()
    assert json.loads((tuned / "infomap.json").read_text())["max_horizontal_sigma_m"] == 50.0


def _write_route(path, rows, header="x,y,altitude,heading"):
    path.write_text(header + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    return path


def test_route(small_map, tmp_path, capsys):
    m = BathymetryMap.from_file(small_map)
    x0, y0 = m.x[0], m.y[0]
    route = _write_route(tmp_path / "wp.csv", [(x0 + 40, y0 + 40, 10, ""),
                                               (x0 + 260, y0 + 40, 12, 30),
                                               (x0 + 260, y0 + 160, "", "")])
    out = tmp_path / "out"
    assert cli.main(["infomap", str(small_map), "--route", str(route), "--altitude", "15",
                     "--route-step", "10", "--worth-sigma", "2.5", "--out", str(out)]) == 0
    assert "worth fixing" in capsys.readouterr().out
    assert (out / "route.png").stat().st_size > 0
    with open(out / "route.csv") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == ROUTE_COLUMNS
    d = np.array([float(r["distance_m"]) for r in rows])
    assert d[0] == 0 and d[-1] == pytest.approx(220 + 120)
    assert np.all(np.diff(d) > 0) and np.all(np.diff(d) <= 10 + 1e-9)
    sig = np.array([float(r["sigma_h_m"]) for r in rows])
    worth = np.array([int(r["worth_fixing"]) for r in rows])
    np.testing.assert_array_equal(worth, (np.nan_to_num(sig, nan=99) <= 2.5).astype(int))
    alt = np.array([float(r["altitude_m"]) for r in rows])
    assert alt[0] == 10 and alt[-1] == 15  # the empty cell took --altitude
    hd = np.array([float(r["heading_deg"]) for r in rows])
    # leg 0 runs grid east: true heading 90 deg minus the convergence (about +1.6 deg here);
    # leg 1 takes the CSV heading of waypoint 1
    from bathy_fix.core.frames import grid_convergence

    eta = np.degrees(grid_convergence(m.crs, x0 + 100, y0 + 40))
    np.testing.assert_allclose(hd[d < 220], 90.0 - eta, atol=0.01)
    np.testing.assert_allclose(hd[d >= 220], 30.0)
    stats = json.loads((out / "route.json").read_text())
    assert stats["samples"] == len(rows) and stats["waypoints"] == 3


@pytest.mark.parametrize("argv, message", [
    (["--out", "{out}"], "--altitude is required"),
    (["--altitude", "-3", "--out", "{out}"], "--altitude must be > 0"),
    (["--altitude", "10", "--step", "0", "--out", "{out}"], "--step"),
    (["--altitude", "10", "--step", "100", "--out", "{out}"], "at least 2 x 2"),
    (["--altitude", "10", "--params", "{tmp}/missing.yaml", "--out", "{out}"], "missing.yaml"),
    (["--altitude", "10", "--params", "{tmp}/bad.yaml", "--out", "{out}"], "range_cvv"),
    (["--altitude", "10", "--route", "{tmp}/bad.csv", "--out", "{out}"], "header must name"),
    (["--altitude", "10", "--route", "{tmp}/nonnum.csv", "--out", "{out}"], "row 3"),
    (["--route", "{tmp}/noalt.csv", "--out", "{out}"], "no altitude"),
    (["--altitude", "10", "--heading", "all", "--route", "{tmp}/noalt.csv", "--out", "{out}"],
     "heading all"),
    (["--altitude", "10", "--beams", "0", "--out", "{out}"], "--beams"),
    (["--altitude", "10", "--heading", "all", "--headings", "100000", "--out", "{out}"],
     "--headings must be in 1..360"),
])
def test_errors_exit_2(small_map, tmp_path, capsys, argv, message):
    (tmp_path / "bad.yaml").write_text("fix_node:\n  ros__parameters:\n    range_cvv: 0.1\n")
    (tmp_path / "bad.csv").write_text("east,north\n1,2\n3,4\n")
    (tmp_path / "nonnum.csv").write_text("x,y\n1,2\nabc,4\n")
    (tmp_path / "noalt.csv").write_text("x,y\n1,2\n3,4\n")
    argv = [a.format(out=tmp_path / "o", tmp=tmp_path) for a in argv]
    assert cli.main(["infomap", str(small_map), *argv, "--quiet"]) == 2
    assert message in capsys.readouterr().err


def test_help_lists_infomap(capsys):
    with pytest.raises(SystemExit):
        cli.main(["infomap", "--help"])
    text = capsys.readouterr().out
    for flag in ("--altitude", "--heading", "--step", "--params", "--route", "--worth-sigma",
                 "--out"):
        assert flag in text


def test_map_from_params(small_map, tmp_path, capsys):
    yaml = tmp_path / "fix_node.yaml"
    yaml.write_text(f"fix_node:\n  ros__parameters:\n    map_path: {small_map}\n")
    out = tmp_path / "out"
    assert cli.main(["infomap", "--params", str(yaml), "--altitude", "10", "--step", "6",
                     "--out", str(out), "--quiet"]) == 0
    assert json.loads((out / "infomap.json").read_text())["map"] == str(small_map)
    assert cli.main(["infomap", "--altitude", "10", "--out", str(out), "--quiet"]) == 2
    assert "give a MAP" in capsys.readouterr().err


def test_sensor_from_params():
    d = I.default_sensor()
    s = sensor_from_params(validate({}))
    np.testing.assert_allclose(s.beams, d.beams, atol=1e-15)
    assert (s.range_cv, s.dvl_sigma, s.noise, s.min_rays, s.max_horizontal_sigma) == \
        (d.range_cv, d.dvl_sigma, d.noise, d.min_rays, d.max_horizontal_sigma)
    p = validate({"sonar_depression_deg": 25.0, "sonar_mount_xyz": [1.0, 0.0, -0.2],
                  "sonar_mount_rpy_deg": [0.0, 5.0, 0.0], "range_cv": 0.02,
                  "noise_model": "laplace", "heading_reference": "grid",
                  "min_beams": 12, "max_horizontal_sigma": 4.0})
    s = sensor_from_params(p, scan_angles=np.radians([-10.0, 0.0, 10.0]))
    # the node's construction (core.pipeline): cone_beams(-depression, -angles)
    np.testing.assert_allclose(s.beams, F.cone_beams(-math.radians(25.0),
                                                     -np.radians([-10.0, 0.0, 10.0])))
    np.testing.assert_allclose(s.sonar_mount_rotation, F.rotation_rpy_deg((0.0, 5.0, 0.0)))
    assert (s.range_cv, s.noise, s.heading_reference, s.min_rays,
            s.max_horizontal_sigma) == (0.02, "laplace", "grid", 12, 4.0)
    plane = sensor_from_params({"sonar_geometry": "plane"}, scan_angles=[0.0, 0.5])
    np.testing.assert_allclose(plane.beams, F.plane_beams([0.0, 0.5]))
    with pytest.raises(ValueError, match="sonar_geometry"):
        sensor_from_params({"sonar_geometry": "fan"})


def test_map_uncertainty_widens_a_route_and_is_refused_by_the_lattice(small_map, tmp_path,
                                                                       capsys):
    """A per-cell uncertainty named by --params (map_uncertainty_path) enters a route's
    bound; the tiled lattice, which takes the uniform map_sigma only, refuses it by name."""
    m = BathymetryMap.from_file(small_map)
    sig = tmp_path / "sigma.tif"
    write_geotiff(sig, m.x, m.y, np.full(m.z.shape, 1.5), T.DEMO_CRS)
    params = tmp_path / "p.yaml"
    params.write_text(f"fix_node:\n  ros__parameters:\n    map_uncertainty_path: '{sig}'\n")
    x0, y0 = m.x[0], m.y[0]
    route = _write_route(tmp_path / "wp.csv", [(x0 + 40, y0 + 40, 10, ""),
                                               (x0 + 260, y0 + 40, "", "")])
    sigmas = {}
    for name, extra in (("plain", []), ("uncertain", ["--params", params])):
        out = tmp_path / name
        assert _run(small_map, "--route", route, "--altitude", 12, "--route-step", 20,
                    "--out", out, *extra) == 0
        with open(out / "route.csv") as f:
            sigmas[name] = np.array([float(r["sigma_h_m"]) for r in csv.DictReader(f)])
    ok = np.isfinite(sigmas["plain"]) & np.isfinite(sigmas["uncertain"])
    assert ok.sum() >= 5
    assert np.all(sigmas["uncertain"][ok] > 1.1 * sigmas["plain"][ok])
    capsys.readouterr()
    assert _run(small_map, "--altitude", 10, "--params", params, "--out", tmp_path / "lat") == 2
    err = capsys.readouterr().err
    assert "map_uncertainty_path" in err and "--route" in err


def test_route_length_worth_fixing_is_at_most_the_route(small_map, tmp_path, capsys):
    """Each sample stands for half its neighbour gaps: a route fixable everywhere is worth
    fixing along exactly its length (100 %, never more)."""
    m = BathymetryMap.from_file(small_map)
    x0, y0 = m.x[0], m.y[0]
    route = _write_route(tmp_path / "wp.csv", [(x0 + 40, y0 + 40, 10, ""),
                                               (x0 + 260, y0 + 40, "", "")])
    out = tmp_path / "out"
    assert _run(small_map, "--route", route, "--altitude", 12, "--route-step", 20,
                "--worth-sigma", 1e3, "--out", out) == 0
    stats = json.loads((out / "route.json").read_text())
    assert stats["worth_length_m"] == pytest.approx(stats["length_m"])
    assert stats["worth_fraction"] == pytest.approx(1.0)
