"""simulate -> replay round trips, replay outputs, and replay of bad bags."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from bathy_fix.bag.reader import BagReader
from bathy_fix.replay import ReplayOptions, replay
from bathy_fix.bag.writer import BagWriter, write_simulation
from bathy_fix.cli import main
from bathy_fix.core import terrain
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.errors import BagError

TS = get_typestore(Stores.ROS2_JAZZY)


@pytest.fixture(scope="module")
def replayed(sim_bags, demo_map, tmp_path_factory):
    """The short mission replayed: MCAP in process (with report), sqlite3 with 2 workers."""
    root = tmp_path_factory.mktemp("replay")
    a = replay(sim_bags["mcap"], root / "mcap",
               ReplayOptions(bmap=demo_map, jobs=1, progress=False))
    b = replay(sim_bags["sqlite3"], root / "sqlite3",
               ReplayOptions(bmap=demo_map, jobs=2, progress=False, write_report=False))
    return {"mcap": (root / "mcap", a), "sqlite3": (root / "sqlite3", b)}


def test_round_trip_fixes_consistent_with_their_covariance(replayed, checked_summary):
    out, data = replayed["mcap"]
    s = checked_summary(out)
    p, f = s["pings"], s["fixes"]
    assert f["vertical_error_m"]["median"] < 0.5
    # consistency: horizontal NEES near its chi-square(2) value, few outside the 99.9 % gate
    assert 0.5 < f["nees_horizontal"]["median"] < 3.0, f["nees_horizontal"]
    assert f["nees_horizontal"]["fraction_outside_99_9"] <= 0.1
    assert f["crlb_sigma_h_m"]["median"] < 1.5
    # the EKF pulls in from the INS's 15 m initial error and stays there
    assert s["ins"]["horizontal_error_m"]["final"] > 12.0
    assert s["ekf"]["horizontal_error_m"]["final"] < 2.0
    assert s["ekf"]["fixes_accepted"] >= 0.8 * p["ok"]
    assert s["truncated"] is None
    assert s["timing"]["per_fix_ms"]["n"] == p["total"]
    assert (out / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_storage_and_workers_do_not_change_the_outcomes(replayed):
    """Same statuses, and the same fixes to rounding (1e-9 m / 1e-12 m^2).

    Bit-for-bit equality failed once in ~30 runs (a 3e-15 m difference, not reproduced
    since); the uninitialised ray-walk scratch is not the cause (filled with 0, 1e300 or NaN
    the caster's outputs agree bit for bit).  The statuses are still compared exactly.
    """
    a = replayed["mcap"][1].outcomes
    b = replayed["sqlite3"][1].outcomes
    assert len(a) == len(b) == 50
    for x, y in zip(a, b):
        assert (x.stamp, x.status, x.reason) == (y.stamp, y.status, y.reason)
        if x.fix is not None:
            np.testing.assert_allclose(x.fix.position, y.fix.position, rtol=0, atol=1e-9)
            np.testing.assert_allclose(x.fix.covariance, y.fix.covariance, rtol=0, atol=1e-12)


def test_workers_share_the_pings_and_report_their_time(replayed, checked_summary):
    """Every ping matched by exactly one of the two workers (the claims), each worker's
    timing in the data and in summary.json."""
    out, data = replayed["sqlite3"]
    assert data.jobs == 2 and len(data.workers) == 2
    assert sum(w["pings"] for w in data.workers) == len(data.outcomes) == 50
    for w in data.workers:
        assert w["pings"] >= 1
        assert 0.0 < w["busy_s"] <= w["pass_s"]
        assert 0.0 < w["cpu_s"] and 0.0 <= w["ready_s"] < w["done_s"]
    timing = checked_summary(out)["timing"]
    assert [w["pings"] for w in timing["workers"]] == [w["pings"] for w in data.workers]
    assert checked_summary(replayed["mcap"][0])["timing"]["workers"] == []


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_output_bag_types_and_stamps(replayed, sim_bags, storage):
    out, data = replayed[storage]
    ok = [o for o in data.outcomes if o.ok]
    scans = {}
    with Reader(sim_bags[storage]) as r:
        inputs = {c.topic: c.msgcount for c in r.connections}
        for c, ns, raw in r.messages([x for x in r.connections if x.topic == "/sonar/scan"]):
            scans[ns] = TS.deserialize_cdr(raw, c.msgtype).header.stamp
    with Reader(out / "bag") as r:
        types = {c.topic: c.msgtype for c in r.connections}
        assert types["/bathy_fix/fix"] == "geometry_msgs/msg/PoseWithCovarianceStamped"
        assert types["/odometry/filtered"] == "nav_msgs/msg/Odometry"
        counts = {c.topic: c.msgcount for c in r.connections}
        for t, n in inputs.items():
            assert counts[t] == n                                   # inputs copied
        assert counts["/bathy_fix/fix"] == len(ok)
        fixes, odo = [], []
        for c, ns, raw in r.messages():
            if c.topic == "/bathy_fix/fix":
                fixes.append((ns, TS.deserialize_cdr(raw, c.msgtype)))
            elif c.topic == "/odometry/filtered":
                odo.append(TS.deserialize_cdr(raw, c.msgtype))
    for (ns, msg), o in zip(fixes, ok):
        st = msg.header.stamp
        assert (st.sec, st.nanosec) == (scans[ns].sec, scans[ns].nanosec)   # the ping stamp
        assert st.sec + st.nanosec * 1e-9 == pytest.approx(o.stamp, abs=1e-6)
        assert msg.header.frame_id == "map"
        np.testing.assert_allclose([msg.pose.pose.position.x, msg.pose.pose.position.y,
                                    msg.pose.pose.position.z], o.fix.position)
        cov = np.asarray(msg.pose.covariance).reshape(6, 6)
        np.testing.assert_allclose(cov[:3, :3], o.fix.covariance)
        assert np.all(np.isfinite(cov))
    t = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in odo])
    assert len(odo) >= 10 * 24
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(np.round(t * 10) / 10, t, atol=1e-6)       # the 10 Hz grid
    assert {m.header.frame_id for m in odo} == {"map"}
    assert {m.child_frame_id for m in odo} == {"base_link"}


def test_missing_topic_says_which_and_what_was_found(short_sim, demo_map, tmp_path):
    bag = tmp_path / "nodvl"
    write_simulation(short_sim, bag, topics={"dvl": None})
    with pytest.raises(BagError) as exc:
        replay(bag, tmp_path / "out", ReplayOptions(bmap=demo_map, progress=False))
    msg = str(exc.value)
    assert "missing topics: /dvl/altitude (sensor_msgs/msg/Range" in msg
    assert "/sonar/scan (sensor_msgs/msg/LaserScan, 50 msgs)" in msg
    assert "require_dvl" in msg or "--params" in msg


def test_unknown_message_type_on_a_configured_topic(short_sim, demo_map, tmp_path):
    bag = tmp_path / "wrongtype"
    write_simulation(short_sim, bag, topics={"ins": None, "depth": "/ins/odom"})
    with pytest.raises(BagError, match="/ins/odom has type geometry_msgs/msg/"
                                       "PoseWithCovarianceStamped, the ins input needs "
                                       "nav_msgs/msg/Odometry"):
        replay(bag, tmp_path / "out", ReplayOptions(bmap=demo_map, progress=False))


def test_truncated_bag_writes_what_could_be_processed(sim_bags, demo_map, tmp_path):
    bad = tmp_path / "cut"
    shutil.copytree(sim_bags["sqlite3"], bad)
    db = next(bad.glob("*.db3"))
    db.write_bytes(db.read_bytes()[: db.stat().st_size // 2])
    data = replay(bad, tmp_path / "out", ReplayOptions(bmap=demo_map, progress=False,
                                                       write_report=False))
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["truncated"] and "truncated" in s["truncated"]
    assert 5 < s["pings"]["total"] < 40
    assert s["pings"]["ok"] > 0
    with Reader(tmp_path / "out" / "bag") as r:       # a complete, readable output bag
        counts = {c.topic: c.msgcount for c in r.connections}
    assert counts["/bathy_fix/fix"] == s["pings"]["ok"] == len([o for o in data.outcomes
                                                               if o.ok])


def test_out_of_order_messages_are_counted_not_fatal(sim_bags, demo_map, tmp_path):
    src = sim_bags["mcap"]
    bag = tmp_path / "shuffled"
    with BagReader(src) as r, BagWriter(bag, "mcap") as w:
        for t in r.topics.values():
            w.add_topic(t.name, t.msgtype)
        k = {"/sonar/scan": 0, "/ins/odom": 0}
        for m in r.messages():
            data = m.data
            if m.topic in k:
                k[m.topic] += 1
                # header stamps in the past: two pings 1 s back, one INS sample 5 s back
                back = {("/sonar/scan", 10): 1, ("/sonar/scan", 20): 1,
                        ("/ins/odom", 100): 5}.get((m.topic, k[m.topic]))
                if back:
                    msg = BagReader.deserialize(m.data, m.msgtype)
                    msg.header.stamp.sec -= back
                    data = TS.serialize_cdr(msg, m.msgtype)
            w.write_raw(m.topic, m.log_ns, data)
    data = replay(bag, tmp_path / "out", ReplayOptions(bmap=demo_map, progress=False,
                                                       write_report=False))
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["stamps_out_of_order"] == {"/sonar/scan": 2, "/ins/odom": 1}
    assert s["pings"]["by_reason"]["stamp_backwards"] == 2
    assert any("out of order" in w for w in s["warnings"])
    assert s["pings"]["ok"] >= 30


def test_map_not_covering_the_track(sim_bags, tmp_path, capsys):
    t = terrain.rough(seed=1, extent=(500.0, 500.0), origin=(100000.0, 200000.0))
    small = tmp_path / "far.npz"
    np.savez(small, x=t.x, y=t.y, z=t.z, crs="EPSG:32619")
    bmap = BathymetryMap.from_grid(t.x, t.y, t.z, crs="EPSG:32619")
    data = replay(sim_bags["mcap"], tmp_path / "out",
                  ReplayOptions(bmap=bmap, progress=False, write_report=False, ekf=False))
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["pings"]["by_status"] == {"off_map": 50}
    assert any("does not cover the track" in w for w in s["warnings"])
    rc = main(["replay", str(sim_bags["mcap"]), "--out", str(tmp_path / "cli"), "--map",
               str(small), "--quiet", "--no-report", "-j", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and "does not cover the track" in err and "Traceback" not in err
    assert (tmp_path / "cli" / "summary.json").exists()
    assert len(data.outcomes) == 50


def test_cli_user_errors_have_no_traceback(tmp_path, capsys):
    rc = main(["replay", str(tmp_path / "nope"), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "bathy_fix replay: error:" in err and "does not exist" in err
    (tmp_path / "x.txt").write_text("not a bag")
    rc = main(["replay", str(tmp_path), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "is not a rosbag2" in err and "Traceback" not in err
    rc = main(["simulate", "--map", str(tmp_path / "none.tif"), "--duration", "5",
               "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert rc == 2 and "error:" in err and "Traceback" not in err


def test_cli_params_files_layer_in_order(sim_bags, tmp_path, capsys):
    """--params repeated: later files override earlier keys; a file may hold only an
    ekf_node section; a bad value in any of them is an error naming it (exit 2)."""
    def yaml(name, node, **kv):
        path = tmp_path / name
        path.write_text(f"{node}:\n  ros__parameters:\n"
                        + "".join(f"    {k}: {v}\n" for k, v in kv.items()))
        return str(path)

    strict = yaml("strict.yaml", "fix_node", min_beams=1000)
    ekf_only = yaml("ekf.yaml", "ekf_node", frequency=5.0)
    relaxed = yaml("relaxed.yaml", "fix_node", min_beams=10)

    def statuses(*files):
        out = tmp_path / f"r{len(files)}"
        args = ["replay", str(sim_bags["mcap"]), "--out", str(out), "--quiet", "--no-report",
                "-j", "1"]
        for f in files:
            args += ["--params", f]
        assert main(args) == 0, capsys.readouterr().err
        return json.loads((out / "summary.json").read_text())["pings"]["by_status"]

    assert statuses(strict, ekf_only) == {"too_few_beams": 50}
    assert "ok" in statuses(strict, ekf_only, relaxed)
    bad = yaml("bad.yaml", "ekf_node", frequency=-3.0)
    rc = main(["replay", str(sim_bags["mcap"]), "--out", str(tmp_path / "b"), "--quiet",
               "--params", strict, "--params", bad])
    err = capsys.readouterr().err
    assert rc == 2 and "frequency" in err and "Traceback" not in err
    none = yaml("none.yaml", "other_node", a=1)
    rc = main(["replay", str(sim_bags["mcap"]), "--out", str(tmp_path / "n"), "--quiet",
               "--params", none])
    assert rc == 2 and "has no 'fix_node:', 'ekf_node:' or '/**:' section" in \
        capsys.readouterr().err


def test_scan_intensities_auto_follows_the_bags_declaration(sim_bags, short_sim, demo_map,
                                                         tmp_path):
    """A bag from the simulator declares relative-amplitude intensities (explicitly; older
    ones by their simulator key); 'auto' then weights the beams by them, 'ignore' does not,
    and a bag that declares nothing (a bare storage file) is ignored; a replay's output bag
    keeps its input's declaration."""
    from bathy_fix.interfaces.params import fix_node as fp
    from bathy_fix.bag.metadata import declared_scan_intensities

    assert declared_scan_intensities(sim_bags["mcap"]) == "relative_amplitude"
    old = tmp_path / "old"  # a simulator bag of before the explicit key
    write_simulation(short_sim, old, metadata={})
    meta = old / "metadata.yaml"
    meta.write_text("\n".join(ln for ln in meta.read_text().splitlines()
                              if "bathy_fix.scan_intensities" not in ln) + "\n")
    assert declared_scan_intensities(old) == "relative_amplitude"
    bare = next(sim_bags["mcap"].glob("*.mcap"))
    assert declared_scan_intensities(bare) is None

    def run(name, bag, **params):
        data = replay(bag, tmp_path / name, ReplayOptions(
            params=fp.validate(params), bmap=demo_map, progress=False, write_report=False,
            ekf=False))
        s = json.loads((tmp_path / name / "summary.json").read_text())
        return data, s

    auto, s_auto = run("auto", sim_bags["mcap"])
    assert s_auto["scan_intensities"] == {"used": "relative_amplitude",
                                          "declared_by_bag": "relative_amplitude"}
    off, s_off = run("off", sim_bags["mcap"], scan_intensities="ignore")
    assert s_off["scan_intensities"]["used"] == "ignore"
    # the weak beams (36-47: noise up to 1.6x) get their larger sigmas: their whitened
    # residuals shrink to ~1, the nominal beams' stay.  The median over fixes of each fix's
    # RMS: one fix that reaches another maximum in one run must not decide the comparison
    def rms(data, beams):
        per_fix = [np.sqrt(np.nanmean(o.fix.residuals[beams] ** 2)) for o in data.outcomes
                   if o.ok and np.any(np.isfinite(o.fix.residuals[beams]))]
        return float(np.median(per_fix))

    weak, nominal = np.arange(40, 48), np.arange(0, 30)
    assert rms(auto, weak) < 0.85 * rms(off, weak), (rms(auto, weak), rms(off, weak))
    assert abs(rms(auto, nominal) / rms(off, nominal) - 1.0) < 0.1
    assert declared_scan_intensities(tmp_path / "auto" / "bag") == "relative_amplitude"
    _, s_bare = run("bare", bare)
    assert s_bare["scan_intensities"] == {"used": "ignore", "declared_by_bag": None}


def test_cli_simulate_writes_a_bag(tmp_path, capsys):
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "demo"
    rc = main(["simulate", "--map", str(root / "maps" / "demo_bay.tif"), "--duration", "8",
               "--seed", "3", "--out", str(out), "--storage", "sqlite3", "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "route demo" in text and "/sonar/scan 16" in text
    with BagReader(out) as r:
        assert r.storage == "sqlite3"
        assert r.topics["/ins/odom"].count == 81
    rc = main(["simulate", "--map", str(root / "maps" / "demo_bay.tif"), "--duration", "8",
               "--out", str(out), "--quiet"])
    assert rc == 2 and "exists already" in capsys.readouterr().err
    # replaying twice into one directory replaces the earlier replay's outputs (make demo)
    for _ in range(2):
        rc = main(["replay", str(out), "--out", str(tmp_path / "r"), "--quiet", "--no-report"])
        assert rc == 0, capsys.readouterr().err
    assert "pings 16" in capsys.readouterr().out
    (tmp_path / "other" / "bag").mkdir(parents=True)
    rc = main(["replay", str(out), "--out", str(tmp_path / "other"), "--quiet"])
    assert rc == 2 and "not a replay output" in capsys.readouterr().err
