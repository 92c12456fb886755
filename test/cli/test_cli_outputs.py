"""The commands' outputs and messages under hostile arguments (issue 23 items 6, 9, 11):
an --out that is a file, cannot be created or is not writable; a route entirely off the
map; a map too small for the spline; --seed and --duration out of range.  One clear line
naming the option or the file, exit 2, no traceback."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rasterio
from affine import Affine

from bathy_fix import cli

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "maps" / "demo_bay.tif"


def _err(capsys, argv) -> tuple[int, str]:
    rc = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return rc, err


def _bad_outs(tmp_path) -> dict[str, str]:
    (tmp_path / "file").write_text("x")
    return {str(tmp_path / "file"): "is a file", "/proc/bathy_fix_out": "cannot be created",
            "/proc": "is not writable"}


def test_infomap_refuses_an_unwritable_out_before_the_work(small_map, tmp_path, capsys):
    for out, why in _bad_outs(tmp_path).items():
        rc, err = _err(capsys, ["infomap", small_map, "--altitude", 10, "--out", out,
                                "--quiet"])
        assert rc == 2 and f"--out {out} {why}" in err, err


def test_simulate_refuses_an_unwritable_out_and_bad_numbers(tmp_path, capsys):
    rc, err = _err(capsys, ["simulate", "--map", DEMO, "--duration", 5, "--out",
                            "/proc/bathy_fix_bag", "--quiet"])
    assert rc == 2 and "--out's folder /proc is not writable" in err
    (tmp_path / "file").write_text("x")
    rc, err = _err(capsys, ["simulate", "--map", DEMO, "--duration", 5, "--out",
                            tmp_path / "file" / "bag", "--quiet"])
    assert rc == 2 and "is a file" in err
    rc, err = _err(capsys, ["simulate", "--map", DEMO, "--duration", 5, "--seed", -1,
                            "--out", tmp_path / "s"])
    assert rc == 2 and "--seed must be >= 0" in err
    rc, err = _err(capsys, ["simulate", "--map", DEMO, "--duration", "1e300", "--out",
                            tmp_path / "s"])
    assert rc == 2 and "--duration must be in (0, 604800] s" in err and len(err) < 200
    assert not (tmp_path / "s").exists()


def test_a_simulated_bag_appears_only_when_complete(tmp_path, capsys):
    out = tmp_path / "bag"
    assert cli.main(["simulate", "--map", str(DEMO), "--duration", "3", "--out", str(out),
                     "--quiet"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]     # no staging left
    assert sorted(p.name for p in out.iterdir()) == ["bag.mcap", "metadata.yaml"]


def test_a_route_entirely_off_the_map_is_an_error(small_map, tmp_path, capsys):
    route = tmp_path / "far.csv"
    route.write_text("x,y\n0,0\n500,0\n")            # metres in UTM 19N: nowhere near the map
    rc, err = _err(capsys, ["infomap", small_map, "--route", route, "--altitude", 10,
                            "--out", tmp_path / "r", "--quiet"])
    assert rc == 2 and "every sample is off the map" in err and "map's CRS" in err
    assert not (tmp_path / "r" / "route.json").exists()


def test_a_route_partly_off_the_map_warns(small_map, tmp_path, capsys):
    with rasterio.open(small_map) as ds:
        left, bottom, right, top = ds.bounds
    y = 0.5 * (bottom + top)
    route = tmp_path / "half.csv"
    route.write_text(f"x,y\n{left + 20},{y}\n{right + (right - left)},{y}\n")
    rc, err = _err(capsys, ["infomap", small_map, "--route", route, "--altitude", 10,
                            "--out", tmp_path / "r", "--quiet"])
    assert rc == 0 and "of the route's samples are off the map" in err


@pytest.mark.parametrize("n", [1, 2])
def test_a_map_too_small_for_the_spline_names_the_file(tmp_path, capsys, n):
    path = tmp_path / f"m{n}.tif"
    with rasterio.open(path, "w", driver="GTiff", width=n, height=n, count=1,
                       dtype="float32", crs="EPSG:32619",
                       transform=Affine(5.0, 0.0, 300000.0, 0.0, -5.0, 4590000.0)) as ds:
        ds.write(np.full((1, n, n), -50.0, np.float32))
    for argv in (["infomap", path, "--altitude", 10, "--out", tmp_path / "o", "--quiet"],
                 ["simulate", "--map", path, "--duration", 5, "--out", tmp_path / "s"]):
        rc, err = _err(capsys, argv)
        assert rc == 2 and str(path) in err and "3 x 3" in err, err


def test_an_input_is_never_one_of_the_outputs(small_map, tmp_path, capsys):
    """Waypoints kept as OUT/route.csv, a map as OUT/infomap.tif, a map under OUT/bag."""
    out = tmp_path / "out"
    out.mkdir()
    route = out / "route.csv"
    route.write_text("x,y\n0,0\n1,1\n")
    before = route.read_text()
    rc, err = _err(capsys, ["infomap", small_map, "--route", route, "--altitude", 10,
                            "--out", out, "--quiet"])
    assert rc == 2 and "--route" in err and "is the route.csv this command writes" in err
    assert route.read_text() == before
    (out / "bag").mkdir()
    moved = out / "bag" / "map.tif"
    moved.write_bytes(Path(small_map).read_bytes())
    rc, err = _err(capsys, ["replay", tmp_path / "nobag", "--map", moved, "--out", out,
                            "--force", "--quiet"])
    assert rc == 2 and "which this replay writes" in err and moved.exists()


def test_simulate_on_a_full_disk_leaves_no_half_bag(tmp_path):
    import os
    import resource
    import subprocess
    import sys

    def full():  # files over 10 kB fail (EFBIG), as on a full disk
        resource.setrlimit(resource.RLIMIT_FSIZE, (10_000, 10_000))

    out = tmp_path / "bag"
    p = subprocess.run([sys.executable, "-m", "bathy_fix", "simulate", "--map", str(DEMO),
                        "--duration", "10", "--out", str(out), "--quiet"], cwd=ROOT,
                       env=dict(os.environ), capture_output=True, text=True, timeout=120,
                       preexec_fn=full)
    assert p.returncode == 1, p.stderr
    assert "bathy_fix simulate: error:" in p.stderr and "Traceback" not in p.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv, message", [
    (["--speed", "0"], "--speed must be in (0, 50] m/s, got 0"),
    (["--speed", "nan"], "--speed must be in (0, 50] m/s, got nan"),
    (["--ping-rate", "1e9"], "--ping-rate must be in (0, 50] Hz"),
    (["--altitude", "-1"], "--altitude must be > 0 m, got -1"),
    (["--depth", "nan"], "--depth must be >= 0 m"),
    (["--heading", "inf"], "--heading must be finite"),
    (["--route", "straight", "--start", "nan,1"], "--start must be two finite numbers"),
])
def test_simulate_numbers_are_checked_by_option_name(tmp_path, capsys, argv, message):
    rc, err = _err(capsys, ["simulate", "--map", DEMO, "--duration", 5, "--out",
                            tmp_path / "s", "--quiet", *argv])
    assert rc == 2 and message in err, err
    assert not (tmp_path / "s").exists()


def test_a_route_step_too_fine_is_refused_before_allocating(small_map, tmp_path, capsys):
    route = tmp_path / "wp.csv"
    route.write_text("x,y\n301500,4597000\n301700,4597000\n")
    rc, err = _err(capsys, ["infomap", small_map, "--route", route, "--altitude", 10,
                            "--route-step", "1e-9", "--out", tmp_path / "r", "--quiet"])
    assert rc == 2 and "--route-step 1e-09 m gives 2e+11 samples" in err, err
