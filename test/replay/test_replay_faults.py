"""Replay under faults and hostile use (issue 23): its input under its output, a replay of
a replay, signals half way, unwritable and full outputs, too many jobs, a huge scan, an INS
in the wrong frame and a corrupted bag.  The subprocess tests run the real command."""

from __future__ import annotations

import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from bathy_fix.bag.metadata import custom_data
from bathy_fix.bag.reader import BagReader
from bathy_fix.bag.writer import rewrite_bag, write_simulation
from bathy_fix.cli import main
from bathy_fix.core.pipeline import MAX_BEAMS_PER_PING
from bathy_fix.replay import ReplayOptions, replay
from bathy_fix.replay.run import REPLAY_STATUS
from bathy_fix.replay.workers import cap_jobs, usable_cpus

ROOT = Path(__file__).resolve().parents[2]


def _counts(bag: Path) -> dict[str, int]:
    with Reader(bag) as r:
        return {c.topic: c.msgcount for c in r.connections}


def _opts(demo_map, **kw) -> ReplayOptions:
    return ReplayOptions(bmap=demo_map, progress=False, write_report=False, jobs=1, **kw)


@pytest.fixture(scope="module")
def first(sim_bags, demo_map, tmp_path_factory):
    """The short mission replayed once (OUT/bag is a replay output)."""
    out = tmp_path_factory.mktemp("first")
    data = replay(sim_bags["mcap"], out, _opts(demo_map))
    return out, data


# ----------------------------------------------------------------------------- items 1, 2
def test_a_replay_never_replaces_its_own_input(first, tmp_path, capsys):
    """Item 1: `replay X/bag --out X --force` used to delete X/bag before reading it."""
    out, _ = first
    before = _counts(out / "bag")
    for argv in (["--force"], []):
        rc = main(["replay", str(out / "bag"), "--out", str(out), "--quiet", *argv])
        err = capsys.readouterr().err
        assert rc == 2 and "which this replay writes" in err and "Traceback" not in err
    # a storage file under OUT/bag, and a symlink to it, are inputs under OUT/bag as well
    mcap = next((out / "bag").glob("*.mcap"))
    (tmp_path / "link").symlink_to(out / "bag")
    for src in (mcap, tmp_path / "link"):
        rc = main(["replay", str(src), "--out", str(out), "--quiet", "--force"])
        assert rc == 2 and "which this replay writes" in capsys.readouterr().err
    assert _counts(out / "bag") == before


def test_a_replay_of_a_replay_drops_the_old_outputs(first, demo_map, tmp_path):
    """Item 2: the fix, fix_info and filter topics of the input are dropped, not
    interleaved."""
    out, data = first
    again = replay(out / "bag", tmp_path / "again", _opts(demo_map))
    a, b = _counts(out / "bag"), _counts(tmp_path / "again" / "bag")
    assert a == b
    assert b["/bathy_fix/fix"] == sum(o.ok for o in data.outcomes)
    notes = [w for w in again.warnings if "earlier replay" in w]
    assert len(notes) == 3 and all("dropped and replaced" in w for w in notes)
    assert b["/bathy_fix/fix_info"] == b["/bathy_fix/fix"]
    assert [o.status for o in again.outcomes] == [o.status for o in data.outcomes]


# ----------------------------------------------------------------------------- item 3
def _replay_process(bag: Path, out: Path, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "bathy_fix", "replay", str(bag), "--out", str(out),
           "--no-report", *args]
    return subprocess.Popen(cmd, cwd=ROOT, env=dict(os.environ), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)


def _wait_for_pings(proc: subprocess.Popen, n: int, timeout: float = 60.0) -> int:
    """Read the progress bar on stderr until it shows at least ``n`` pings done."""
    buf, end = b"", time.monotonic() + timeout
    fd = proc.stderr.fileno()
    while time.monotonic() < end:
        chunk = os.read(fd, 4096)
        if not chunk:
            break
        buf += chunk
        done = [int(m) for m in re.findall(rb"\| *(\d+)/\d+ \[", buf)]
        if done and done[-1] >= n:
            return done[-1]
    raise AssertionError(f"no progress to {n} pings: {buf[-2000:]!r}")


@pytest.mark.parametrize("jobs, sig", [(1, signal.SIGINT), (1, signal.SIGTERM),
                                       (2, signal.SIGINT), (2, signal.SIGTERM)])
def test_a_signal_half_way_keeps_a_readable_bag_and_says_interrupted(sim_bags, tmp_path,
                                                                       jobs, sig):
    out = tmp_path / "out"
    proc = _replay_process(sim_bags["mcap"], out, "--jobs", str(jobs))
    try:
        _wait_for_pings(proc, 5)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    stderr = stderr.decode(errors="replace")
    assert proc.returncode == 128 + sig, stderr
    assert "Traceback" not in stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["interrupted"] == sig.name
    assert 5 <= s["pings"]["total"] <= 50    # with 2 jobs: up to the last ping a worker did
    counts = _counts(out / "bag")          # rosbags opens it: metadata and MCAP footer
    assert counts["/sonar/scan"] == s["pings"]["total"]
    assert counts["/bathy_fix/fix"] == s["pings"]["ok"]
    assert custom_data(out / "bag")[REPLAY_STATUS] == "interrupted"
    assert not (out / "bag.partial").exists()
    assert "INTERRUPTED" in stdout.decode()


def test_a_killed_replay_leaves_the_previous_bag_and_a_partial_one(first, sim_bags, tmp_path):
    """SIGKILL cannot be handled: the new bag stays in OUT/bag.partial, the previous OUT/bag
    is untouched, and the next replay clears the partial one."""
    out = tmp_path / "out"
    shutil.copytree(first[0], out)
    before = _counts(out / "bag")
    proc = _replay_process(sim_bags["mcap"], out, "--jobs", "1")
    try:
        _wait_for_pings(proc, 3)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
    assert (out / "bag.partial").is_dir()
    assert _counts(out / "bag") == before
    assert main(["replay", str(sim_bags["mcap"]), "--out", str(out), "--quiet",
                 "--no-report", "-j", "1"]) == 0
    assert not (out / "bag.partial").exists() and _counts(out / "bag") == before


# ----------------------------------------------------------------------------- item 6
def test_unwritable_out_is_one_clear_line(sim_bags, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    cases = {str(tmp_path / "file"): "is a file", "/proc/bathy_fix_out": "cannot be created",
             "/proc": "is not writable"}
    for out, why in cases.items():
        rc = main(["replay", str(sim_bags["mcap"]), "--out", out, "--quiet"])
        err = capsys.readouterr().err
        assert rc == 2 and why in err and "--out" in err and "Traceback" not in err, err


def _limit_file_size(limit: int):
    def set_limit():  # a full disk for files over `limit` bytes (EFBIG on the write)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return set_limit


def test_a_full_disk_is_an_error_and_leaves_no_truncated_file(sim_bags, tmp_path):
    """The bag (about 0.1 MB) fits, report.png (about 0.7 MB) does not: exit 1, no
    report.png, not announced as written; the summary says why."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "bathy_fix", "replay", str(sim_bags["mcap"]), "--out",
           str(out), "--quiet", "-j", "1"]
    p = subprocess.run(cmd, cwd=ROOT, env=dict(os.environ), capture_output=True, text=True,
                       preexec_fn=_limit_file_size(300_000), timeout=120)
    assert p.returncode == 1, p.stderr
    assert "report.png not written" in p.stderr and "Traceback" not in p.stderr
    assert "report.png" not in p.stdout.splitlines()[-1]          # the "wrote ..." line
    assert sorted(f.name for f in out.iterdir()) == ["bag", "summary.json"]
    s = json.loads((out / "summary.json").read_text())
    assert any("report.png not written" in w for w in s["warnings"])
    assert _counts(out / "bag")["/sonar/scan"] == 50


# ----------------------------------------------------------------------------- item 7
def test_jobs_are_capped_at_the_usable_cpus():
    cpus = usable_cpus()
    jobs, why = cap_jobs(1000, 5000)
    assert jobs == cpus and f"--jobs 1000 capped to {cpus}" in why
    jobs, why = cap_jobs(1000, 1)
    assert jobs == 1 and "(1 pings)" in why
    assert cap_jobs(1, 50) == (1, None) and cap_jobs(cpus, 50) == (min(cpus, 50), None)


# ----------------------------------------------------------------------------- item 5
def huge_scan(msg, n: int = 96_000):
    """``msg`` (a LaserScan) made an ``n``-beam scan over the same fan, well formed."""
    msg.ranges = np.full(n, 30.0, dtype=np.float32)
    msg.intensities = np.ones(n, dtype=np.float32)
    msg.angle_increment = float((msg.angle_max - msg.angle_min) / (n - 1))
    return msg


def test_a_96000_beam_scan_is_refused_at_once_in_replay(sim_bags, demo_map, tmp_path):
    def huge(topic, k, msg):
        return huge_scan(msg) if topic == "/sonar/scan" and k == 20 else msg

    bag = tmp_path / "huge"
    rewrite_bag(sim_bags["mcap"], bag, huge)
    data = replay(bag, tmp_path / "out", _opts(demo_map))
    o = data.outcomes[20]
    assert o.reason == "too_many_beams" and o.n_beams == 96_000
    assert str(MAX_BEAMS_PER_PING) in o.message
    assert o.latency < 0.05
    assert sum(x.ok for x in data.outcomes) >= 35


# ----------------------------------------------------------------------------- item 9
def test_an_ins_in_the_wrong_frame_says_why_on_the_console(short_sim, tmp_path, capsys):
    bag = tmp_path / "odom"
    write_simulation(short_sim, bag, frames={"map": "odom"})
    rc = main(["replay", str(bag), "--out", str(tmp_path / "out"), "--quiet", "--no-report",
               "--map", str(ROOT / "maps" / "demo_bay.tif"), "-j", "1"])
    text = capsys.readouterr().out
    assert rc == 0
    line = next(ln for ln in text.splitlines() if "ins_wrong_frame" in ln)
    assert "frame 'odom', expected map_frame 'map'" in line


def test_corrupted_ins_samples_stay_out_of_the_statistics(sim_bags, demo_map, tmp_path):
    def garbage(topic, k, msg):
        if topic in ("/ins/odom", "/ground_truth/odom") and k % 17 == 5:
            msg.pose.pose.position.x = 6.8e91
            msg.pose.pose.position.y = -3.1e200 if k % 2 else float("nan")
        return msg

    bag = tmp_path / "garbage"
    rewrite_bag(sim_bags["mcap"], bag, garbage)
    with BagReader(bag) as r:
        bad = range(5, r.topics["/ins/odom"].count, 17)
    n_bad = len(bad)
    n_finite = sum(k % 2 for k in bad)    # the others have a NaN: the filter's "no position"
    replay(bag, tmp_path / "out", _opts(demo_map))
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["ins"]["n"] == s["messages"]["/ins/odom"] - n_bad
    assert s["ins"]["horizontal_error_m"]["max"] < 20.0     # was an RMSE of 6.8e91 m
    assert s["bad_messages"]["ins_implausible"] == n_bad
    assert s["bad_messages"]["truth_implausible"] == n_bad
    assert s["inputs"]["ins_bad_position"] == n_bad          # the pipeline refused them too
    assert s["bad_messages"]["ekf_ins_implausible"] == n_finite  # and the filter's input
    assert s["ekf"]["horizontal_error_m"]["max"] < 20.0
    assert s["pings"]["ok"] >= 35


def test_a_geographic_map_is_stated_and_its_resampling_error_counted(sim_bags, demo_map,
                                                                     tmp_path):
    import rasterio
    import rasterio.warp
    from affine import Affine

    from bathy_fix.core.bathymetry import BathymetryMap
    from bathy_fix.core.pipeline import FixPipeline

    with rasterio.open(ROOT / "maps" / "demo_bay.tif") as ds:
        z, t, crs = ds.read(1).astype(float), ds.transform, ds.crs
        bounds = rasterio.warp.transform_bounds(crs, "EPSG:4326", *ds.bounds)
    d = 5e-5                                                  # degrees: about 5.6 x 4.2 m
    w, h = int((bounds[2] - bounds[0]) / d), int((bounds[3] - bounds[1]) / d)
    geo = np.full((h, w), np.nan)
    gt = Affine(d, 0.0, bounds[0], 0.0, -d, bounds[3])
    rasterio.warp.reproject(z, geo, src_transform=t, src_crs=crs, dst_transform=gt,
                            dst_crs="EPSG:4326", resampling=rasterio.warp.Resampling.cubic,
                            src_nodata=np.nan, dst_nodata=np.nan)
    path = tmp_path / "geo.tif"
    with rasterio.open(path, "w", driver="GTiff", width=w, height=h, count=1, dtype="float32",
                       crs="EPSG:4326", transform=gt, nodata=np.nan) as out:
        out.write(geo.astype(np.float32), 1)
    m = BathymetryMap.from_file(path)
    assert "reprojected from EPSG:4326 to EPSG:32619" in m.provenance
    # the measured resampling error agrees with the error against the true surface
    rng = np.random.default_rng(1)
    px = rng.uniform(m.x[5], m.x[-5], 5000)
    py = rng.uniform(m.y[5], m.y[-5], 5000)
    err = m.elevation(px, py) - demo_map.elevation(px, py)
    true_rms = float(np.sqrt(np.nanmean(err ** 2)))
    assert 0.5 * true_rms < m.resampling_sigma < 2.0 * true_rms, (m.resampling_sigma, true_rms)
    pipe = FixPipeline(m)
    assert pipe.config.fix.map_sigma == pytest.approx(np.hypot(0.2, m.resampling_sigma))
    data = replay(sim_bags["mcap"], tmp_path / "out", _opts(m))
    note = next(w for w in data.warnings if "is geographic" in w)
    assert "resampling error RMS" in note and "supply the projected map" in note


# ----------------------------------------------------------------------------- item 4
def test_a_clock_stepped_mission_is_carried_across(sim_bags, demo_map, tmp_path):
    """Every stamp 100 s later from 10 s on (a time-sync correction), truth included so that
    errors compare like with like: one clock step, not propagated, every fix used."""
    from bathy_fix.replay.summary import interp_truth

    cut: list[int] = []

    def step(topic, k, msg):
        ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        cut.append(cut[0] if cut else ns + 10 * 10**9)
        if ns >= cut[0]:
            msg.header.stamp.sec += 100
        return msg

    bag = tmp_path / "stepped"
    rewrite_bag(sim_bags["mcap"], bag, step)
    data = replay(bag, tmp_path / "out", _opts(demo_map))
    d = data.ekf_diagnostics
    assert d["clock_steps"] == 1 and "+100.0 s" in d["last_clock_step"]
    assert d["reinitializations"] == 0
    assert d["fixes_accepted"] >= sum(o.ok for o in data.outcomes) - 2
    after = data.ekf[:, 0] >= cut[0] * 1e-9 + 100.0
    e = data.ekf[after, 1:3] - interp_truth(data.truth, data.ekf[after, 0])[:, :2]
    assert after.sum() > 100 and np.nanmax(np.hypot(e[:, 0], e[:, 1])) < 3.0


def test_no_report_removes_an_earlier_runs_figure(sim_bags, tmp_path, capsys):
    """--no-report leaves no report.png of an earlier replay beside this run's summary (it
    would pass for this run's), and says that it removed it."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.png").write_bytes(b"an earlier run's figure")
    assert main(["replay", str(sim_bags["mcap"]), "--out", str(out), "--quiet",
                 "--no-report", "-j", "1"]) == 0
    assert not (out / "report.png").exists() and (out / "summary.json").exists()
    assert "removed" in capsys.readouterr().out + "".join(
        json.loads((out / "summary.json").read_text()).get("warnings", []))
