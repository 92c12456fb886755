"""Replay's look-ahead: DVL altitudes written after their scan, at 1 Hz, or on their own
clock are used (the hold rule fix_node applies: sync_rule, sync_timeout); workers agree with
the single pass; closed loop from /ins/odom alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bathy_fix.interfaces.params import fix_node as fp
from bathy_fix.bag.reader import BagReader
from bathy_fix.replay import ReplayOptions, replay, replay_roles
from bathy_fix.replay.summary import interp_truth
from bathy_fix.bag.metadata import SCAN_INTENSITIES_KEY
from bathy_fix.bag.writer import BagWriter, write_simulation
from bathy_fix.core import sim
from bathy_fix.core.pipeline import SYNC_JITTER
from bathy_fix.interfaces.params.ekf_node import validate as ekf_validate
from bathy_fix.errors import BagError

CLOSED = fp.load_params_yaml(Path(__file__).resolve().parents[2] / "config" / "closed_loop.yaml")
DVL_TOPIC = "/dvl/altitude"
DVL_SKIPS = ("dvl_stale", "no_dvl", "dvl_ins_gap")


def retime(src: Path, dst: Path, lag: dict[str, float] | None = None,
           drop: tuple[str, ...] = ()) -> Path:
    """Copy bag ``src`` to ``dst`` with the messages of some topics logged ``lag`` s later
    than in ``src`` (their stamps unchanged) and the topics ``drop`` left out."""
    lag = lag or {}
    with BagReader(src) as r:
        types = {name: t.msgtype for name, t in r.topics.items() if name not in drop}
        msgs = [(raw.log_ns + int(round(lag.get(raw.topic, 0.0) * 1e9)), raw.topic, raw.data)
                for raw in r.messages() if raw.topic not in drop]
    msgs.sort(key=lambda x: x[0])
    with BagWriter(dst, "mcap") as w:
        w.set_custom_data(SCAN_INTENSITIES_KEY, "relative_amplitude")
        for name, msgtype in types.items():
            w.add_topic(name, msgtype)
        for ns, topic, data in msgs:
            w.write_raw(topic, ns, data)
    return dst


def _mission(demo_map, ping_rate: float, dvl_rate: float, dvl_phase: float,
             duration: float = 20.0) -> sim.Simulation:
    path = sim.straight_run((300480.0, 4597600.0), (300700.0, 4597600.0))
    cfg = sim.SimConfig(path=path, duration=duration, sonar=sim.SonarModel(ping_rate=ping_rate),
                        dvl=sim.DvlModel(rate=dvl_rate, phase=dvl_phase))
    return sim.simulate(demo_map, cfg, seed=7)


@pytest.fixture(scope="module")
def odd_bags(demo_map, tmp_path_factory):
    """name -> (bag, simulation): the DVL stamped at its ping's time and written 20 ms after
    the scan (2 Hz and 1 Hz), and a 1.3 Hz DVL on its own clock written 10 ms after its
    stamp."""
    root = tmp_path_factory.mktemp("odd")
    out = {}
    for name, (ping_rate, dvl_rate, phase, lag) in {
            "after_2hz": (2.0, 2.0, 0.037, 0.02),
            "after_1hz": (1.0, 1.0, 0.037, 0.02),
            "own_clock_1.3hz": (2.0, 1.3, 0.2, 0.01)}.items():
        s = _mission(demo_map, ping_rate, dvl_rate, phase)
        write_simulation(s, root / f"{name}_src")
        out[name] = (retime(root / f"{name}_src", root / name, {DVL_TOPIC: lag}), s)
    return out


def _replay(bag, out, demo_map, **kw):
    opts = dict(bmap=demo_map, jobs=1, progress=False, write_report=False, write_bag=False)
    opts.update(kw)
    return replay(bag, out, ReplayOptions(**opts))


@pytest.fixture(scope="module")
def odd_replays(odd_bags, demo_map, tmp_path_factory):
    root = tmp_path_factory.mktemp("odd_out")
    out = {name: _replay(bag, root / name, demo_map) for name, (bag, _) in odd_bags.items()}
    bag, _ = odd_bags["own_clock_1.3hz"]
    out["own_clock_1.3hz/stamp"] = _replay(bag, root / "stamp", demo_map,
                                           params=fp.validate({"sync_rule": "stamp"}))
    return out


def _next_dvl_after(s: sim.Simulation, t: float) -> float:
    """Stamp (s) of the first DVL sample of an own-clock simulation at or after t."""
    d, epoch = s.config.dvl, s.config.epoch_ns * 1e-9
    return epoch + d.phase + np.ceil((t - epoch - d.phase) * d.rate) / d.rate


def test_dvl_order_in_the_bag(odd_bags):
    """The bags are what they claim: each DVL message is logged after the scan it goes
    with (stamped at the same time), or on its own 1.3 Hz clock."""
    bag, _ = odd_bags["after_2hz"]
    with BagReader(bag) as r:
        seq = [(raw.topic, raw.log_ns) for raw in r.messages(["/sonar/scan", DVL_TOPIC])]
    topics = [t for t, _ in seq]
    assert topics[:4] == ["/sonar/scan", DVL_TOPIC] * 2


@pytest.mark.parametrize("name", ["after_2hz", "after_1hz", "own_clock_1.3hz"])
def test_every_ping_finds_its_dvl(odd_replays, odd_bags, name):
    """Every ping is matched with a DVL altitude, but where the 1.3 Hz DVL's newest sample is
    too old and its next arrives after the hold (sync_timeout after the ping: fix_node would
    not have it either)."""
    data = odd_replays[name]
    n = len(data.outcomes)
    skipped = [o for o in data.outcomes if o.reason in DVL_SKIPS]
    if name.startswith("own_clock"):
        _, s = odd_bags[name]
        hold = fp.FixNodeParams().sync_timeout
        late = [o for o in skipped
                if _next_dvl_after(s, o.stamp) + 0.01 + SYNC_JITTER > o.stamp + hold]
        assert len(late) == len(skipped) <= 0.1 * n, [(o.reason, o.message) for o in skipped]
        n -= len(skipped)
    else:
        assert not skipped, [(o.reason, o.message) for o in skipped[:3]]
    assert sum(o.used_dvl for o in data.outcomes) == n
    ok = sum(o.ok for o in data.outcomes)
    assert ok >= 0.85 * n, (ok, n, [o.reason for o in data.outcomes if not o.ok])
    fixes = np.array([o.position for o in data.outcomes if o.ok])
    truth = interp_truth(data.truth, np.array([o.stamp for o in data.outcomes if o.ok]))
    err = np.hypot(*(fixes - truth)[:, :2].T)
    assert np.median(err) < 1.0, np.median(err)
    if name.startswith("after"):  # the DVL sample at the ping's own stamp, exactly
        assert {o.dvl_rule for o in data.outcomes} <= {"own_stamp", "interpolated"}
        for o in data.outcomes:
            assert o.stamp in o.dvl_stamps
    else:  # its next sample is not taken yet when the ping comes: the newest, from its stamp
        rules = {o.dvl_rule for o in data.outcomes if o.used_dvl}
        assert rules == {"own_stamp"}, rules
        gaps = [max(abs(np.array(o.dvl_stamps) - o.stamp)) for o in data.outcomes
                if o.used_dvl]
        assert max(gaps) <= 0.5


def test_the_earlier_hold_on_a_dvl_on_its_own_clock(odd_replays):
    """sync_rule "stamp" (every ping held for the DVL sample after its stamp, up to
    dvl_max_age): no ping skipped, both rules, each stamp within dvl_max_age."""
    data = odd_replays["own_clock_1.3hz/stamp"]
    assert not [o for o in data.outcomes if o.reason in DVL_SKIPS]
    assert {o.dvl_rule for o in data.outcomes} == {"own_stamp", "interpolated"}
    gaps = [max(abs(np.array(o.dvl_stamps) - o.stamp)) for o in data.outcomes]
    assert max(gaps) <= 0.5


def test_own_stamp_cast_matches_the_true_altitude(odd_replays, odd_bags):
    """Independent route on the 1.3 Hz bag: the ray cast from the TRUE vehicle position at
    the ping plus the outcome's DVL offset returns the noise-free altitude at the DVL's own
    stamp (the simulator's), to the INS's relative-motion error (its z is a depth sample
    with 5 cm noise per message: the vertical trend keeps a fraction of it); from the ping
    position (no offset) it misses by the terrain's slope times the motion (pings more than
    0.3 s from their sample).  The default hold uses the single sample wherever the next is
    not taken yet: still closer than the altitude the earlier hold interpolated between two
    samples around the ping (the terrain is not linear over the 1.15 m between them)."""
    data = odd_replays["own_clock_1.3hz"]
    _, s = odd_bags["own_clock_1.3hz"]
    bmap, epoch = s.map, s.config.epoch_ns * 1e-9
    single = [o for o in data.outcomes if o.dvl_rule == "own_stamp"
              and abs(o.dvl_stamps[0] - o.stamp) > 0.3]
    assert len(single) >= 10
    truth = interp_truth(data.truth, np.array([o.stamp for o in single]))
    down = np.array([[0.0, 0.0, -1.0]])
    with_offset, without = [], []
    for o, p in zip(single, truth):
        exact = float(s.exact_altitudes(o.dvl_stamps[0] - epoch)[0])
        with_offset.append(bmap.raycast((p + o.dvl_offset)[None], down).t[0] - exact)
        without.append(bmap.raycast(p[None], down).t[0] - exact)
    with_offset, without = np.abs(with_offset), np.abs(without)
    # the trend of ~9 INS z samples over 0.9 s, none after the ping yet (it was not held for
    # the INS): a slope of ~0.065 m/s 1-sigma, ~2.5 cm over 0.4 s (1.5 cm when held)
    assert np.median(with_offset) < 0.03, with_offset
    assert np.median(without) > 3 * np.median(with_offset), (without, with_offset)
    old = odd_replays["own_clock_1.3hz/stamp"]
    inter = [o for o in old.outcomes if o.dvl_rule == "interpolated"]
    assert len(inter) >= 5
    exact = s.exact_altitudes(np.array([o.stamp for o in inter]) - epoch)
    inter_err = np.abs(np.array([o.altitude for o in inter]) - exact)
    assert np.median(with_offset) < np.median(inter_err), (with_offset, inter_err)


def test_workers_apply_the_same_look_ahead(odd_bags, odd_replays, demo_map, tmp_path):
    bag, _ = odd_bags["own_clock_1.3hz"]
    a = odd_replays["own_clock_1.3hz"]
    b = _replay(bag, tmp_path / "jobs2", demo_map, jobs=2)
    assert b.jobs == 2 and len(a.outcomes) == len(b.outcomes)
    for x, y in zip(a.outcomes, b.outcomes):
        assert (x.stamp, x.status, x.reason, x.dvl_rule, x.dvl_stamps) == (
            y.stamp, y.status, y.reason, y.dvl_rule, y.dvl_stamps)
        if x.fix is not None:
            np.testing.assert_allclose(x.fix.position, y.fix.position, rtol=0, atol=1e-9)
    ca, cb = a.pipeline_counters["inputs"], b.pipeline_counters["inputs"]
    assert ca["ping_dvl_own_stamp"] == cb["ping_dvl_own_stamp"] > 0
    assert ca.get("ping_dvl_interpolated", 0) == cb.get("ping_dvl_interpolated", 0)
    # the EKF was fed the same fixes at the same points of the bag
    np.testing.assert_allclose(a.ekf, b.ekf, rtol=0, atol=1e-9)


def test_closed_loop_without_an_imu_topic(sim_bags, demo_map, tmp_path, checked_summary):
    """config/closed_loop.yaml on a bag with only /ins/odom, /sonar/scan, /dvl/altitude (and
    the ground truth): the prior from the EKF, the attitude and motion from /ins/odom."""
    bag = retime(sim_bags["mcap"], tmp_path / "no_imu", drop=("/ins/imu",))
    with BagReader(bag) as r:
        assert "/ins/imu" not in r.topics
    p = fp.validate(CLOSED)
    roles = replay_roles(p, ekf_validate({}), True)
    assert "prior" not in roles and roles["ins"][0] == "/ins/odom" and "imu" not in roles
    data = _replay(bag, tmp_path / "out", demo_map, params=p)
    assert data.closed_loop
    s = checked_summary(tmp_path / "out")
    assert s["ekf"]["horizontal_error_m"]["final"] < 2.0
    assert s["ekf"]["fixes_accepted"] >= 0.8 * s["pings"]["ok"]
    # every prior is the EKF's published state at the ping (bracketed), the attitude the INS's
    ekf, ins = data.ekf, None
    with BagReader(bag) as r:
        ins = [(BagReader.deserialize(raw.data, raw.msgtype)) for raw in r.messages(["/ins/odom"])]
    t_ins = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in ins])
    n = 0
    for o in data.outcomes:
        if o.prior_position is None:
            continue
        i = np.searchsorted(ekf[:, 0], o.stamp)
        assert 0 < i < ekf.shape[0]
        expect = [np.interp(o.stamp, ekf[i - 1:i + 1, 0], ekf[i - 1:i + 1, c]) for c in (1, 2, 3)]
        np.testing.assert_allclose(o.prior_position, expect, atol=1e-6)
        j = np.searchsorted(t_ins, o.stamp)
        q = ins[j].pose.pose.orientation
        assert abs(abs(np.dot(o.attitude, [q.x, q.y, q.z, q.w])) - 1.0) < 1e-6
        n += 1
    assert n >= 45
    # the summary's INS track is the bag's INS, once
    assert data.ins.shape[0] == len(ins)
    # the older form needs the Imu topic the bag does not have
    old = fp.validate({"ins_topic": "/odometry/filtered", "imu_topic": "/ins/imu",
                       "ins_max_extrapolation": 0.25})
    with pytest.raises(BagError, match="missing topics: /ins/imu"):
        _replay(bag, tmp_path / "old", demo_map, params=old)


def test_closed_loop_attitude_from_an_imu_topic_when_asked(sim_bags, demo_map, tmp_path):
    """A check's own parameters may add imu_topic to closed_loop.yaml: the attitude then
    comes from /ins/imu; the older form (ins_topic = the EKF's output) still works."""
    both = fp.validate(dict(CLOSED, imu_topic="/ins/imu"))
    roles = replay_roles(both, ekf_validate({}), True)
    assert roles["imu"][0] == "/ins/imu"
    old = fp.validate({"ins_topic": "/odometry/filtered", "imu_topic": "/ins/imu",
                       "ins_max_extrapolation": 0.25})
    res = {}
    for name, p in (("new_imu", both), ("old", old)):
        data = _replay(sim_bags["mcap"], tmp_path / name, demo_map, params=p)
        assert data.closed_loop
        res[name] = data
        assert sum(o.ok for o in data.outcomes) >= 35, name
    # same prior source (the EKF), same attitude source (the IMU): the same fixes, except
    # that the older form also takes the motion to a DVL sample from the EKF's states
    a, b = res["new_imu"].outcomes, res["old"].outcomes
    same = sum(x.status == y.status for x, y in zip(a, b))
    assert same >= 0.9 * len(a)
