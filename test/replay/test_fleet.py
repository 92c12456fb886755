"""Tests of the batch replay (``bathy_fix replay BAG [BAG ...] --out DIR``): a batch with bad
bags, reruns that skip complete bags, refusals and --force, an unfinished attempt cleared,
a LocalCluster batch, a killed worker's bag replayed again, a scheduler that does not
answer, and which commands are batches."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import socket
import time
from argparse import Namespace
from pathlib import Path

import pytest

from bathy_fix.bag.writer import write_simulation
from bathy_fix.batch import Scheduler, local_worker_env
from bathy_fix.cli import main
from bathy_fix.cli.replay_fleet import fleet_mode
from bathy_fix.core import sim
from bathy_fix.errors import BagError
from bathy_fix.interfaces.params import ekf_node as ep
from bathy_fix.interfaces.params import fix_node as fp
from bathy_fix.replay import is_replay_output
from bathy_fix.replay.fleet import (FLEET_COLUMNS, INPUTS_NAME, Fleet, FleetSettings,
                                    find_bags, is_bag_like, read_inputs)

ROOT = Path(__file__).resolve().parents[2]
MAP = ROOT / "maps" / "demo_bay.tif"


@pytest.fixture(scope="module")
def archive(demo_map, tmp_path_factory) -> Path:
    """A folder of two short bags (6 s, 12 pings each, over the demo map's rough shelf):
    ``north`` (MCAP) and ``south`` (sqlite3)."""
    root = tmp_path_factory.mktemp("archive")
    for name, y, seed, storage in (("north", 4597620.0, 4, "mcap"),
                                   ("south", 4597580.0, 5, "sqlite3")):
        path = sim.straight_run((300480.0, y), (300700.0, y))
        s = sim.simulate(demo_map, sim.SimConfig(path=path, duration=6.0), seed=seed)
        write_simulation(s, root / name, storage=storage)
    return root


def _replay(*argv) -> int:
    return main(["replay", *map(str, argv), "--quiet", "--map", str(MAP)])


def _rows(out: Path) -> dict[str, dict]:
    with open(out / "fleet.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return {r["name"]: r for r in rows}


@pytest.fixture(scope="module")
def batch(archive, tmp_path_factory):
    """``mixed/``: the bag ``north`` (a link), a folder that is not a bag and a file that is
    not one, replayed in process into ``out/``; (mixed, out, exit code, stderr)."""
    root = tmp_path_factory.mktemp("batch")
    mixed = root / "mixed"
    mixed.mkdir()
    (mixed / "north").symlink_to(archive / "north")
    (mixed / "notes").mkdir()
    (mixed / "notes" / "readme.txt").write_text("not a bag\n")
    (mixed / "broken.mcap").write_bytes(b"not an mcap file")
    out = root / "out"
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = _replay(mixed, "--out", out, "--no-report")
    return mixed, out, rc, err.getvalue()


def test_a_batch_with_bad_bags(batch):
    mixed, out, rc, err = batch
    assert rc == 1
    assert "2 of 3 bags failed in process: broken, notes" in err
    rows = _rows(out)
    assert list(rows) == ["broken", "north", "notes"]  # the folder's order
    assert list(next(iter(rows.values()))) == list(FLEET_COLUMNS)
    north = rows["north"]
    assert north["outcome"] == "ok" and north["skipped"] == "False"
    assert north["bag"] == str(mixed / "north")  # the link as given, not its target
    assert int(north["pings_total"]) == 12 and int(north["pings_ok"]) >= 8
    assert sum(int(v) for k, v in north.items() if k.startswith("status_")) == 12
    s = json.loads((out / "north" / "summary.json").read_text())
    assert float(north["fix_h_median_m"]) == pytest.approx(
        s["fixes"]["horizontal_error_m"]["median"], rel=1e-5)
    assert float(north["ekf_h_median_m"]) < 2.0
    assert is_replay_output(out / "north" / "bag")
    assert read_inputs(out / "north")["complete"] is True
    for name in ("broken", "notes"):
        assert rows[name]["outcome"] == "failed" and rows[name]["pings_total"] == ""
        assert "BagError:" in rows[name]["error"] and "not a rosbag2" in rows[name]["error"]
        assert not (out / name).exists()  # a failed bag leaves no folder
    fleet = json.loads((out / "fleet.json").read_text())
    assert fleet["outcomes"] == {"failed": 2, "ok": 1} and fleet["where"] == "in process"
    assert fleet["pings_total"] == 12 and len(fleet["rows"]) == 3
    assert (out / "fleet.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_rerun_skips_the_complete_bags(batch, capsys):
    mixed, out, _, _ = batch
    before = (out / "north" / "summary.json").stat().st_mtime_ns
    assert _replay(mixed, "--out", out, "--no-report") == 1  # the bad ones fail again
    err = capsys.readouterr().err
    assert "1 of 3 bags are complete" in err and "2 of 3 bags failed" in err
    rows = _rows(out)
    assert rows["north"]["outcome"] == "ok" and rows["north"]["skipped"] == "True"
    assert int(rows["north"]["pings_total"]) == 12
    assert (out / "north" / "summary.json").stat().st_mtime_ns == before


def _copy(out: Path, dst: Path) -> Path:
    shutil.copytree(out, dst, symlinks=True)
    return dst


def test_other_parameters_are_refused_and_force_replays(batch, tmp_path, capsys):
    mixed, out, _, _ = batch
    out = _copy(out, tmp_path / "out")
    summary = out / "north" / "summary.json"
    before = summary.stat().st_mtime_ns
    yaml = tmp_path / "p.yaml"
    yaml.write_text("fix_node:\n  ros__parameters:\n    range_cv: 0.06\n")
    argv = (mixed / "north", mixed / "notes", "--out", out, "--no-report", "--params", yaml)
    assert _replay(*argv) == 2
    err = capsys.readouterr().err
    assert "north: replayed with other inputs (params range_cv)" in err
    assert "pass --force" in err and summary.stat().st_mtime_ns == before
    (out / "north" / "keep.txt").write_text("mine")
    assert _replay(*argv, "--force") == 1  # notes is still not a bag
    row = _rows(out)["north"]
    assert row["skipped"] == "False" and summary.stat().st_mtime_ns != before
    assert (out / "north" / "keep.txt").read_text() == "mine"  # --force replaces outputs only
    assert read_inputs(out / "north")["fingerprint"]["params"]["range_cv"] == 0.06
    recorded = json.loads(summary.read_text())["parameters"]
    assert recorded["files"]["fix_node"] == [str(yaml)]
    assert recorded["changed"]["fix_node"]["range_cv"] == 0.06


def test_an_unfinished_attempt_is_cleared_and_replayed(batch, tmp_path):
    mixed, out, _, _ = batch
    out = _copy(out, tmp_path / "out")
    rec = json.loads((out / "north" / INPUTS_NAME).read_text())
    rec["complete"] = False  # as a worker that died mid bag leaves it
    (out / "north" / INPUTS_NAME).write_text(json.dumps(rec))
    (out / "north" / "bag" / "metadata.yaml").unlink()  # a bag cut short
    assert _replay(mixed / "north", mixed / "notes", "--out", out, "--no-report") == 1
    row = _rows(out)["north"]
    assert row["outcome"] == "ok" and row["skipped"] == "False"
    assert is_replay_output(out / "north" / "bag")
    assert read_inputs(out / "north")["complete"] is True


def _settings() -> FleetSettings:
    return FleetSettings(params=fp.validate({}), ekf_params=ep.validate({}),
                         map_file=str(MAP))


def test_outputs_no_fleet_made_are_refused_without_force(archive, tmp_path):
    out = tmp_path / "out"
    (out / "north").mkdir(parents=True)
    (out / "north" / "summary.json").write_text("{}")  # a single replay's output
    (out / "south" / "bag").mkdir(parents=True)  # not a replay output
    bags = find_bags([archive])
    with pytest.raises(BagError, match="north: its folder holds a replay's outputs that no "
                       "fleet replay made; south: its folder's bag/ exists and is not a "
                       "replay output"):
        Fleet.plan(bags, out, _settings())
    fleet = Fleet.plan(bags, out, _settings(), force=True)
    assert [j.name for j in fleet.jobs] == ["north", "south"]
    assert not any(j.complete for j in fleet.jobs)


def test_bags_of_one_name_and_outputs_that_overlap_inputs(archive, tmp_path):
    (tmp_path / "b" / "north").mkdir(parents=True)
    (tmp_path / "c" / "archive" / "north").mkdir(parents=True)
    fleet = Fleet.plan([archive / "north", tmp_path / "b" / "north", archive / "north",
                        tmp_path / "c" / "archive" / "north", archive / "south"],
                       tmp_path / "o", _settings())
    assert [(j.name, j.bag) for j in fleet.jobs] == [
        (f"{archive.name}_north", archive / "north"), ("b_north", tmp_path / "b" / "north"),
        ("archive_north", tmp_path / "c" / "archive" / "north"), ("south", archive / "south")]
    assert fleet.jobs[0].folder == (tmp_path / "o" / f"{archive.name}_north").resolve()
    with pytest.raises(BagError, match="overlap: choose another --out"):
        Fleet.plan([archive / "north"], archive, _settings())  # DIR/north is the input
    with pytest.raises(BagError, match="overlap"):
        Fleet.plan([archive / "north"], archive / "north" / "o", _settings())
    with pytest.raises(BagError, match="no bag to replay"):
        Fleet.plan([], tmp_path / "o", _settings())
    (tmp_path / "empty").mkdir()  # not a bag, holds none: a bag whose row will say so
    (tmp_path / "empty" / "x.txt").write_text("")
    assert find_bags([tmp_path / "empty", "nope"]) == [tmp_path / "empty",
                                                       Path.cwd() / "nope"]


def test_which_commands_are_batches(archive, tmp_path):
    def ns(*bags, workers=None, scheduler=None):
        return Namespace(bag=[str(b) for b in bags], workers=workers, scheduler=scheduler,
                         out=str(tmp_path / "o"))

    north = archive / "north"
    assert not fleet_mode(ns(north))  # one bag: as it always was
    assert fleet_mode(ns(north, workers=1)) and fleet_mode(ns(north, scheduler="h:1"))
    assert fleet_mode(ns(north, archive / "south"))
    assert fleet_mode(ns(archive))  # a folder of bags
    (tmp_path / "x.txt").write_text("")
    assert not fleet_mode(ns(tmp_path))  # not a bag, holds none: the single replay says so
    killed = tmp_path / "rec"  # a recording killed before its metadata.yaml
    killed.mkdir()
    shutil.copy(north / "north.mcap", killed / "rec_0.mcap")
    assert is_bag_like(killed) and not fleet_mode(ns(killed))
    (tmp_path / "loose").mkdir()  # bare storage files of other names: a folder of bags
    shutil.copy(north / "north.mcap", tmp_path / "loose" / "a.mcap")
    assert not is_bag_like(tmp_path / "loose")
    assert find_bags([tmp_path / "loose"]) == [tmp_path / "loose" / "a.mcap"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_scheduler_that_does_not_answer(archive, tmp_path, capsys):
    out = tmp_path / "out"
    t0 = time.monotonic()
    assert _replay(archive, "--out", out, "--scheduler", f"127.0.0.1:{_free_port()}",
                   "--scheduler-timeout", 1) == 2
    assert time.monotonic() - t0 < 15
    assert "no Dask scheduler answers at '127.0.0.1:" in capsys.readouterr().err
    assert not out.exists()
    assert _replay(archive, "--out", out, "--workers", 1, "--scheduler", "h:1") == 2
    assert "--scheduler and --workers exclude each other" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--workers", "0"], "--workers must be an integer >= 1"),
    (["--scheduler-timeout", "0", "--scheduler", "h:1"], "--scheduler-timeout must be > 0"),
    (["--scheduler", "no port"], "not one Dask understands"),
    (["--jobs", "-1"], "--jobs must be >= 0"),
    (["--map", "nowhere.tif"], "--map 'nowhere.tif' does not exist"),
])
def test_bad_arguments_exit_2(archive, tmp_path, capsys, argv, message):
    out = tmp_path / "o"
    assert main(["replay", str(archive), "--out", str(out), "--quiet", *argv]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_a_local_cluster_batch(archive, batch, tmp_path, capsys):
    """Two bags on a LocalCluster of one worker: the same rows as in process."""
    out = tmp_path / "out"
    assert _replay(archive, "--out", out, "--workers", 1, "--no-report") == 0
    fleet = json.loads((out / "fleet.json").read_text())
    assert fleet["where"] == "on a LocalCluster of 1 worker process"
    assert fleet["outcomes"] == {"ok": 2}
    rows, here = _rows(out), _rows(batch[1])["north"]
    for k in ("pings_total", "pings_ok", "status_ok", "fix_h_median_m", "ekf_h_final_m"):
        assert rows["north"][k] == here[k], k
    assert rows["north"]["worker"] != here["worker"]  # another process
    assert int(rows["south"]["pings_total"]) == 12
    assert is_replay_output(out / "south" / "bag")


@pytest.fixture(scope="module")
def cluster():
    with Scheduler(workers=1, worker_env=local_worker_env(1)) as s:
        yield s


@pytest.mark.slow
def test_one_bag_on_a_scheduler_is_a_batch(archive, cluster, tmp_path):
    out = tmp_path / "out"
    address = cluster.client.scheduler.address
    assert _replay(archive / "south", "--out", out, "--scheduler", address) == 0
    fleet = json.loads((out / "fleet.json").read_text())
    assert fleet["where"].startswith(f"on the Dask scheduler {address} (1 worker, 1 thread")
    assert fleet["outcomes"] == {"ok": 1}
    assert (out / "south" / "report.png").exists() and not (out / "summary.json").exists()
    # a rerun with nothing to do starts no cluster
    assert _replay(archive / "south", "--out", out, "--workers", 1) == 0
    assert json.loads((out / "fleet.json").read_text())["where"] == "in process"
    assert _rows(out)["south"]["skipped"] == "True"


@pytest.mark.slow
def test_a_killed_workers_bag_is_replayed_again(archive, demo_map, cluster, tmp_path):
    """SIGKILL the worker while it replays a bag: the bag is replayed on the worker that
    replaces it, which first clears what the dead one left."""
    path = sim.straight_run((300480.0, 4597600.0), (300700.0, 4597600.0))
    s = sim.simulate(demo_map, sim.SimConfig(path=path, duration=15.0), seed=6)
    write_simulation(s, tmp_path / "long", storage="mcap")  # a second or two to replay
    bags = [archive / "north", tmp_path / "long"]
    fleet = Fleet.plan(bags, tmp_path / "out", _settings())
    killed = []

    def kill_during_the_other(_):
        if killed:
            return
        job = next(j for j in fleet.jobs if fleet.rows[j.name]["outcome"] == "pending")
        t0 = time.monotonic()
        while read_inputs(job.folder) is None and time.monotonic() - t0 < 60:
            time.sleep(0.01)
        assert read_inputs(job.folder)["complete"] is False  # it is replaying
        pid = next(iter(cluster.client.run(os.getpid).values()))
        os.kill(pid, signal.SIGKILL)
        killed.append((job.name, pid))

    report = fleet.run(cluster, progress=kill_during_the_other)
    assert killed and report.ok, report.failed
    name, pid = killed[0]
    row = fleet.rows[name]
    assert name == "long" and row["outcome"] == "ok" and row["pings_total"] == 30
    assert not row["worker"].endswith(f":{pid}")
    assert is_replay_output(tmp_path / "out" / name / "bag")
    assert _rows(tmp_path / "out")[name]["outcome"] == "ok"
