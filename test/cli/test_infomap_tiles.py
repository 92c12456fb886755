"""Tests of the tiled ``bathy_fix infomap``: the same bits in process, on a LocalCluster and
on a scheduler; a killed worker's tile; failed tiles kept apart and a rerun that computes only
the missing ones; refusal to overwrite; bad schedulers and arguments."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import time

import numpy as np
import pytest
import rasterio
from affine import Affine

from bathy_fix import cli
from bathy_fix.batch import Scheduler
from bathy_fix.cli import infomap_tiles as IT
from bathy_fix.core import infomap as I
from bathy_fix.core import terrain as T
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.core.mapio import GridWindows

ALT = 12.0


def _write_map(path, t, z):
    """North-up tiled (16-pixel blocks) deflate GeoTIFF, so that one block can be damaged."""
    dx = t.x[1] - t.x[0]
    with rasterio.open(path, "w", driver="GTiff", width=t.x.size, height=t.y.size, count=1,
                       dtype="float32", crs=T.DEMO_CRS, nodata=np.nan, tiled=True,
                       blockxsize=16, blockysize=16, compress="deflate",
                       transform=Affine(dx, 0, t.x[0] - dx / 2, 0, -dx, t.y[-1] + dx / 2)) as ds:
        ds.write(z[::-1].astype(np.float32), 1)
    return path


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """A 150 x 130-node rough 5 m map with a hole; the whole-map fix-ability maps (float32, as
    the GeoTIFF holds them) at lattice steps 1 and 2."""
    t = T.rough(seed=7, spacing=5.0, extent=(5.0 * 149, 5.0 * 129), relief_m=2.0,
                origin=(T.DEMO_ORIGIN[0] + 3000.0, T.DEMO_ORIGIN[1] + 1000.0))
    z = t.z.copy()
    z[90:100, 20:45] = np.nan
    path = _write_map(tmp_path_factory.mktemp("site") / "site.tif", t, z)
    m = BathymetryMap.from_file(path)
    whole = {s: I.infomap(m, ALT, 0.0, step=s).bands.astype(np.float32) for s in (1, 2)}
    return path, whole


def _run(*argv) -> int:
    return cli.main(["infomap", *map(str, argv), "--quiet"])


def _bands(out):
    with rasterio.open(out / "infomap.tif") as ds:
        assert ds.tags(ns="IMAGE_STRUCTURE")["LAYOUT"] == "COG"
        return ds.read()[:, ::-1, :]  # north-up rows -> ascending northing


@pytest.fixture(scope="module")
def in_process(site, tmp_path_factory):
    path, _ = site
    out = tmp_path_factory.mktemp("inproc") / "out"
    assert _run(path, "--altitude", ALT, "--step", 2, "--tile", 16, "--out", out) == 0
    return out


def test_in_process_tiles_equal_the_whole_map(site, in_process, capsys):
    _, whole = site
    np.testing.assert_array_equal(_bands(in_process), whole[2])
    stats = json.loads((in_process / "infomap.json").read_text())
    assert stats["complete"] and stats["scheduler"] == "in process"
    assert stats["tiles"]["count"] == stats["tiles"]["computed"] == 25
    assert stats["tiles"]["halo_nodes"][0] > I.SPLINE_MARGIN_NODES
    sig = whole[2][0]
    ref = np.percentile(sig[np.isfinite(sig)].astype(float), (5, 25, 50, 75, 95))
    assert list(stats["sigma_h_percentiles_m"].values()) == [round(float(v), 4) for v in ref]
    assert stats["positions_on_map"] < stats["positions"]  # the hole
    assert not (in_process / IT.STORE_NAME).exists()


@pytest.fixture(scope="module")
def cluster():
    with Scheduler(workers=2) as s:
        yield s


@pytest.mark.slow
def test_local_cluster_and_scheduler_give_the_same_bits(site, cluster, tmp_path, capsys):
    path, whole = site
    argv = (path, "--altitude", ALT, "--step", 4, "--tile", 16)  # 9 tiles
    assert _run(*argv, "--out", tmp_path / "here") == 0
    ref = _bands(tmp_path / "here")
    np.testing.assert_array_equal(ref, whole[1][:, ::4, ::4])
    out = tmp_path / "local"
    assert _run(*argv, "--workers", 1, "--out", out) == 0
    assert "computed on a LocalCluster of 1 worker process," in capsys.readouterr().out
    np.testing.assert_array_equal(_bands(out), ref)
    out = tmp_path / "remote"
    address = cluster.client.scheduler.address
    assert _run(*argv, "--scheduler", address, "--out", out) == 0
    assert f"computed on the Dask scheduler {address} (2 workers" in capsys.readouterr().out
    np.testing.assert_array_equal(_bands(out), ref)


def test_workers_beyond_the_cpus_are_capped(capsys):
    from argparse import Namespace

    from bathy_fix.batch import usable_cpus
    from bathy_fix.cli.infomap import _scheduler

    s = _scheduler(Namespace(scheduler=None, workers=99, scheduler_timeout=5.0))
    n = usable_cpus()
    assert s.workers == n and s.worker_env["NUMBA_NUM_THREADS"] == "1"
    assert f"--workers 99 capped to {n}: this machine gives this process {n} CPU" in \
        capsys.readouterr().err
    s = _scheduler(Namespace(scheduler=None, workers=1, scheduler_timeout=5.0))
    assert s.workers == 1 and s.worker_env["NUMBA_NUM_THREADS"] == str(n)
    assert _scheduler(Namespace(scheduler=None, workers=None, scheduler_timeout=5.0)).workers \
        is None


@pytest.mark.slow
def test_a_killed_workers_tile_is_computed_again(site, cluster, tmp_path):
    """SIGKILL a worker process that is computing a tile: the tile is computed elsewhere and
    the map comes out the same."""
    path, whole = site
    grid = GridWindows(path)
    x, y = I.lattice_axes(grid, 1)
    tiles = I.lattice_tiles((y.size, x.size), 48)
    store = IT.open_store(tmp_path, {"test": 1}, force=False, finished=())
    pids = cluster.client.run(os.getpid)
    killed = []

    def kill_one(_):
        if killed:
            return
        busy = {w: k for w, k in cluster.client.processing().items() if k}
        victim = next(iter(busy))
        os.kill(pids[victim], signal.SIGKILL)
        killed.append(pids[victim])

    report = IT.compute_tiles(store, grid, tiles, cluster, altitude=ALT, headings=[0.0],
                              sensor=I.default_sensor(), step=1, chunk_rays=1_000_000,
                              progress=kill_one)
    assert report.ok and sorted(report.completed) == sorted(t.key for t in tiles)
    assert killed
    bands = np.full_like(whole[1], np.nan)
    for t in tiles:
        bands[:, t.j0:t.j1, t.i0:t.i1] = store.load(t.key)["bands"]
    np.testing.assert_array_equal(bands, whole[1])
    t0 = time.monotonic()  # the nanny brings a new worker process up
    while len(cluster.client.scheduler_info()["workers"]) < 2 and time.monotonic() - t0 < 60:
        time.sleep(0.1)
    assert killed[0] not in cluster.client.run(os.getpid).values()


def _damage_block(path, col=0, row=0):
    """Overwrite one compressed block with garbage; returns (offset, original bytes)."""
    with rasterio.open(path) as ds:
        off = int(ds.get_tag_item(f"BLOCK_OFFSET_{col}_{row}", "TIFF", bidx=1))
        size = int(ds.get_tag_item(f"BLOCK_SIZE_{col}_{row}", "TIFF", bidx=1))
    with open(path, "r+b") as f:
        f.seek(off)
        good = f.read(size)
        f.seek(off)
        f.write(b"\xff" * size)
    return off, good


def test_failed_tiles_are_kept_apart_and_a_rerun_computes_only_them(site, in_process,
                                                                     tmp_path, capsys):
    src, _ = site
    path = tmp_path / "damaged.tif"
    shutil.copy(src, path)
    stamp = os.stat(path).st_mtime_ns
    off, good = _damage_block(path)              # the north-west corner of the map
    os.utime(path, ns=(stamp, stamp))
    out = tmp_path / "out"
    argv = (path, "--altitude", ALT, "--step", 2, "--tile", 16, "--out", out)
    assert _run(*argv) == 1
    err = capsys.readouterr().err
    failed = err.count(": MapError: ")
    assert 0 < failed < 25 and f"{failed} of 25 tiles failed" in err
    assert "tile r00000c00000 (lattice rows" in err and "cannot be read" in err
    store = out / IT.STORE_NAME
    kept = {p.name: p.stat().st_mtime_ns for p in store.glob("r*.npz")}
    assert len(kept) == 25 - failed and not (out / "infomap.tif").exists()
    # a rerun leaves the finished tiles alone and tries the failed ones again
    assert _run(*argv) == 1
    err = capsys.readouterr().err
    assert f"resuming: {25 - failed} of 25 tiles" in err and f"{failed} of 25 tiles failed" in err
    assert {p.name: p.stat().st_mtime_ns for p in store.glob("r*.npz")} == kept
    # other settings while the run is unfinished: refused
    assert _run(path, "--altitude", ALT + 2, "--step", 2, "--tile", 16, "--out", out) == 2
    assert "unfinished run with other settings (altitude_m: 12 then, 14 now)" in \
        capsys.readouterr().err
    # the block readable again (same file, same time stamp): the rerun finishes the map
    with open(path, "r+b") as f:
        f.seek(off)
        f.write(good)
    os.utime(path, ns=(stamp, stamp))
    assert _run(*argv) == 0
    assert f"{failed} computed in process, {25 - failed} kept from an earlier run" in \
        capsys.readouterr().out
    np.testing.assert_array_equal(_bands(out), _bands(in_process))
    assert not store.exists()


def test_a_finished_map_is_not_overwritten_without_force(site, tmp_path, capsys):
    path, _ = site
    out = tmp_path / "out"
    argv = (path, "--altitude", ALT, "--step", 6, "--out", out)
    assert _run(*argv) == 0
    before = (out / "infomap.tif").stat().st_mtime_ns
    assert _run(*argv) == 2
    assert "infomap.tif is a finished fix-ability map; pass --force" in capsys.readouterr().err
    assert (out / "infomap.tif").stat().st_mtime_ns == before
    assert _run(*argv, "--force") == 0
    assert (out / "infomap.tif").stat().st_mtime_ns != before
    # routes too
    route = tmp_path / "wp.csv"
    m = BathymetryMap.from_file(path)
    route.write_text(f"x,y\n{m.x[10]},{m.y[10]}\n{m.x[60]},{m.y[40]}\n")
    argv = (path, "--route", route, "--altitude", ALT, "--out", out)
    assert _run(*argv) == 0
    assert _run(*argv) == 2
    assert "route.json is a finished route evaluation; pass --force" in \
        capsys.readouterr().err
    assert _run(*argv, "--force") == 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_scheduler_that_does_not_answer(site, tmp_path, capsys):
    path, _ = site
    out = tmp_path / "out"
    t0 = time.monotonic()
    assert _run(path, "--altitude", ALT, "--scheduler", f"127.0.0.1:{_free_port()}",
                "--scheduler-timeout", 1, "--out", out) == 2
    assert time.monotonic() - t0 < 15
    assert "no Dask scheduler answers at '127.0.0.1:" in capsys.readouterr().err
    assert not (out / IT.STORE_NAME).exists()  # nothing left to block a changed rerun


@pytest.mark.parametrize("argv, message", [
    (["--tile", "20"], "--tile must be a multiple of 16"),
    (["--tile", "0"], "--tile must be a multiple of 16"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "exclude each other"),
    (["--workers", "0"], "--workers must be an integer >= 1"),
    (["--scheduler", "no port"], "not one Dask understands"),
    (["--scheduler-timeout", "0"], "--scheduler-timeout must be > 0"),
])
def test_bad_arguments_exit_2(site, tmp_path, capsys, argv, message):
    path, _ = site
    assert _run(path, "--altitude", ALT, "--step", 8, *argv, "--out", tmp_path / "o") == 2
    assert message in capsys.readouterr().err


def test_route_runs_in_process_only(site, tmp_path, capsys):
    path, _ = site
    route = tmp_path / "wp.csv"
    route.write_text("x,y\n1,2\n3,4\n")
    assert _run(path, "--route", route, "--altitude", ALT, "--workers", 2,
                "--out", tmp_path / "o") == 2
    assert "a route is evaluated in this process" in capsys.readouterr().err


def test_exact_percentiles_match_numpy():
    rng = np.random.default_rng(0)
    for v in (rng.lognormal(size=10_001), rng.normal(size=777) * 1e3,
              np.array([2.5]), np.repeat([1.0, 3.0, 3.0, 7.0], 50),
              np.concatenate([-np.zeros(3), np.zeros(3), [-1.0, 1e30]])):
        v = v.astype(np.float32)
        parts = np.array_split(v, 7)
        qs = (0, 5, 25, 50, 75, 95, 100)
        got = IT.exact_percentiles(lambda: iter(parts), qs)
        ref = np.percentile(v.astype(float), qs)
        np.testing.assert_array_equal(got, ref)
    assert IT.exact_percentiles(lambda: iter([np.zeros(0, np.float32)]), (50,)) is None
