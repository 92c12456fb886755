"""Closed-loop replay: fix_node's ins_topic = the EKF's output, the filter's posterior as prior."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bathy_fix.interfaces.params import fix_node as fp
from bathy_fix.bag.reader import BagReader
from bathy_fix.replay import ReplayOptions, is_closed_loop, replay
from bathy_fix.interfaces.params.ekf_node import validate as ekf_validate
from bathy_fix.errors import ConfigError

CLOSED_YAML = Path(__file__).resolve().parents[2] / "config" / "closed_loop.yaml"
#: the shipped closed-loop overrides (ins_topic = the EKF's output, ...)
CLOSED = fp.load_params_yaml(CLOSED_YAML)


@pytest.fixture(scope="module")
def loops(sim_bags, demo_map, tmp_path_factory):
    """The short mission (INS 15 m off, sigma 10 m) replayed open and closed loop."""
    root = tmp_path_factory.mktemp("loops")
    out = {}
    for name, over in (("open", {}), ("closed", CLOSED)):
        data = replay(sim_bags["mcap"], root / name,
                      ReplayOptions(params=fp.validate(over), bmap=demo_map, jobs=1,
                                    progress=False, write_report=False))
        out[name] = (root / name, data)
    return out


def _ray_casts(data) -> int:
    return sum(o.fix.ray_casts for o in data.outcomes if o.fix is not None)


def _candidates(data) -> int:
    return sum(o.fix.candidates for o in data.outcomes if o.fix is not None)


def test_is_closed_loop_compares_the_prior_with_the_ekf_output():
    """prior_topic (or, in the older form, ins_topic) = the EKF's odom_topic."""
    assert not is_closed_loop(fp.validate({}), ekf_validate({}))
    assert is_closed_loop(fp.validate(CLOSED), ekf_validate({}))
    assert not is_closed_loop(fp.validate(CLOSED), ekf_validate({"odom_topic": "/nav/x"}))
    assert is_closed_loop(fp.validate(dict(CLOSED, prior_topic="/nav/filtered")),
                          ekf_validate({"odom_topic": "/nav/filtered"}))
    older = {"ins_topic": "/nav/filtered", "imu_topic": "/ins/imu",
             "ins_max_extrapolation": 0.25}
    assert is_closed_loop(fp.validate(older), ekf_validate({"odom_topic": "/nav/filtered"}))


def test_closed_loop_fixes_consistent_and_ekf_bounded(loops, checked_summary):
    out, data = loops["closed"]
    assert data.closed_loop and not loops["open"][1].closed_loop
    s = checked_summary(out)
    p, f = s["pings"], s["fixes"]
    # Below the open loop's (~1.3 here): a climb from an accurate prior stops short where
    # the seafloor pins the position weakly, so a fix's error partly inherits the prior's and
    # is smaller than its CRLB says.  The fixes are not independent of the filter any more.
    assert 0.3 < f["nees_horizontal"]["median"] < 3.0, f["nees_horizontal"]
    assert f["nees_horizontal"]["fraction_outside_99_9"] <= 0.1
    # the EKF pulls in from the 15 m initial error and stays there
    e = s["ekf"]["horizontal_error_m"]
    assert e["final"] < 2.0
    assert s["ekf"]["fixes_accepted"] >= 0.8 * p["ok"]
    # no worse than open loop (the fixes stay the ML estimate; only the prior changed)
    o = json.loads((loops["open"][0] / "summary.json").read_text())
    assert e["median"] <= 1.5 * o["ekf"]["horizontal_error_m"]["median"] + 0.1
    assert p["ok"] >= o["pings"]["ok"] - 5
    # the summary's INS track is still the INS (not the EKF that fed the pipeline)
    assert s["ins"]["horizontal_error_m"]["final"] > 12.0


def test_closed_loop_prior_is_the_ekf_output_at_the_ping(loops):
    """The pipeline's prior is the EKF's published state interpolated at the ping stamp
    (bracketing states, not extrapolation), with the EKF's covariance once converged."""
    _, data = loops["closed"]
    ekf = data.ekf
    n = 0
    for o in data.outcomes:
        if o.prior_position is None:
            continue
        i = np.searchsorted(ekf[:, 0], o.stamp)
        assert 0 < i < ekf.shape[0] and ekf[i - 1, 0] <= o.stamp <= ekf[i, 0]
        expect = np.array([np.interp(o.stamp, ekf[i - 1:i + 1, 0], ekf[i - 1:i + 1, c])
                           for c in (1, 2, 3)])
        assert np.allclose(o.prior_position, expect, atol=1e-6)
        n += 1
    assert n >= 45
    # after convergence the prior is the EKF's sub-metre uncertainty (clamped at
    # min_prior_sigma 0.5 m), not the INS's growing 10 m
    late = [o for o in data.outcomes[-20:] if o.prior_covariance is not None]
    sig = [np.sqrt(np.linalg.eigvalsh(o.prior_covariance).max()) for o in late]
    assert late and max(sig) < 1.0, sig
    op = [o for o in loops["open"][1].outcomes[-20:] if o.prior_covariance is not None]
    assert min(np.sqrt(np.linalg.eigvalsh(o.prior_covariance).max()) for o in op) > 9.0


def test_closed_loop_is_cheaper_than_open_loop(loops):
    """Counted, not timed: a converged filter turns the 30 m search into a local refinement."""
    op, cl = loops["open"][1], loops["closed"][1]
    assert _ray_casts(cl) < 0.5 * _ray_casts(op), (_ray_casts(cl), _ray_casts(op))
    assert _candidates(cl) < 0.2 * _candidates(op), (_candidates(cl), _candidates(op))
    # the search still runs while the filter is uncertain (the first pings)
    first = next(o for o in cl.outcomes if o.fix is not None)
    assert first.fix.candidates > 0


def test_closed_loop_output_bag(loops):
    out, data = loops["closed"]
    with BagReader(out / "bag") as r:
        assert r.topics["/bathy_fix/fix"].count == sum(o.ok for o in data.outcomes)
        assert r.topics["/odometry/filtered"].count == data.ekf.shape[0]
        last = -1
        for raw in r.messages(["/bathy_fix/fix", "/odometry/filtered"]):
            assert raw.log_ns >= last  # readers see log-time order
            last = raw.log_ns
            msg = BagReader.deserialize(raw.data, raw.msgtype)
            assert msg.header.frame_id == "map"
            assert np.all(np.isfinite(msg.pose.covariance))


def test_closed_loop_runs_in_one_job(sim_bags, demo_map, tmp_path):
    data = replay(sim_bags["mcap"], tmp_path / "o",
                  ReplayOptions(params=fp.validate(CLOSED), bmap=demo_map, jobs=2,
                                progress=False, write_report=False, write_bag=False))
    assert data.jobs == 1
    assert any("closed loop" in w and "2 jobs -> 1" in w for w in data.warnings)


def test_closed_loop_needs_the_ekf_and_the_ins_attitude(sim_bags, demo_map, tmp_path):
    with pytest.raises(ConfigError, match="needs the EKF"):
        replay(sim_bags["mcap"], tmp_path / "a",
               ReplayOptions(params=fp.validate(CLOSED), bmap=demo_map, ekf=False,
                             progress=False, write_report=False))
    # the EKF's published attitude has its heading-bias estimate removed: not for beams (the
    # older form, ins_topic = the EKF's output, needs the IMU's)
    with pytest.raises(ConfigError, match="imu_topic"):
        fp.validate({"ins_topic": "/odometry/filtered", "ins_max_extrapolation": 0.25})
    # over ROS the filtered pose lags a ping by up to two EKF periods
    with pytest.raises(ConfigError, match="ins_max_extrapolation"):
        fp.validate(dict(CLOSED, ins_max_extrapolation=0.1))
    p = fp.validate({"ins_topic": "/nav/filtered", "ins_max_extrapolation": 0.25})
    with pytest.raises(ConfigError, match="imu_topic"):
        replay(sim_bags["mcap"], tmp_path / "b",
               ReplayOptions(params=p, ekf_params=ekf_validate({"odom_topic": "/nav/filtered"}),
                             bmap=demo_map, progress=False, write_report=False))


def test_closed_loop_recovers_from_a_confident_wrong_start(demo_map, tmp_path):
    """The EKF starts 6 m off and claims 0.5 m (INS and filter both overconfident): the
    fixes (polish lattice +-4.5 m, then the climb) still find the seafloor's answer, the
    gate lets them in as the filter's covariance grows, and the loop pulls in instead of
    locking onto the wrong prior."""
    from bathy_fix.replay.summary import summarize
    from bathy_fix.bag.writer import write_simulation
    from bathy_fix.core import sim

    ins = sim.InsModel(initial_offset=6.0, initial_sigma=0.5)
    path = sim.straight_run((300480.0, 4597600.0), (300780.0, 4597600.0))
    s = sim.simulate(demo_map, sim.SimConfig(path=path, duration=40.0, ins=ins), seed=4)
    write_simulation(s, tmp_path / "bag")
    ekf = ekf_validate({"initial_position_sigma": [0.5, 0.5, 1.0]})
    data = replay(tmp_path / "bag", tmp_path / "out",
                  ReplayOptions(params=fp.validate(CLOSED), ekf_params=ekf, bmap=demo_map,
                                progress=False, write_report=False, write_bag=False))
    sm = summarize(data, demo_map)
    e = sm["ekf"]["horizontal_error_m"]
    assert e["max"] > 5.0            # it did start wrong
    assert e["final"] < 1.5, e       # and is not stuck there
    assert sm["ekf"]["fixes_accepted"] >= 40, sm["ekf"]
    late = [o for o in data.outcomes[-20:] if o.ok]
    assert len(late) >= 15


def test_auto_jobs_small_bags_and_busy_machines_in_process(monkeypatch):
    import os

    from bathy_fix import replay as rp

    assert rp.auto_jobs(rp.AUTO_JOBS_MIN_PINGS - 1) == 1
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(os, "getloadavg", lambda: (0.1, 0.1, 0.1))
    assert rp.auto_jobs(1000) == 2 and rp.auto_jobs(None) == 2
    monkeypatch.setattr(os, "getloadavg", lambda: (1.7, 1.0, 1.0))  # others use the cores
    assert rp.auto_jobs(1000) == 1
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(16)))
    monkeypatch.setattr(os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    assert rp.auto_jobs(1000) == 4


def test_shipped_closed_loop_config():
    """The prior from the EKF, the attitude and motion from /ins/odom: no Imu topic."""
    p = fp.load_params(CLOSED_YAML)
    assert is_closed_loop(p, ekf_validate({}))
    assert p.prior_topic == "odometry/filtered" and p.ins_topic == "ins/odom"
    # names compare as resolved in '/': an absolute prior_topic closes the loop as well
    assert is_closed_loop(p.replace(prior_topic="/odometry/filtered"), ekf_validate({}))
    assert p.imu_topic == "" and p.ins_max_extrapolation >= 0.2
    # every other key keeps fix_node.yaml's value
    base = fp.validate({}).to_dict()
    diff = {k for k, v in p.to_dict().items() if base[k] != v}
    assert diff == {"prior_topic", "ins_max_extrapolation"}, diff


@pytest.mark.slow
def test_ekf_consistent_when_fusing_every_ping_at_10_hz(demo_map, tmp_path):
    """30 s over the rough shelf at 10 Hz, closed loop: the EKF fuses ~290 fixes.  Its 3-D
    NEES after the first 10 s stays near its chi-square(3) mean of 3.

    Any systematic error in the fixes shows here: the EKF's sigma shrinks to centimetres
    while a bias does not average out.  With the sonar sigmas from the measured ranges alone
    (the fixes ~0.06 m low) this mission gave 6.9, and seeds 2 and 3 gave 12.7 and 13.1; with
    the estimator's reweighting it gives 1.3 (seeds 2, 3: 2.2, 1.8).
    """
    from bathy_fix.replay.summary import interp_truth
    from bathy_fix.bag.writer import write_simulation
    from bathy_fix.core import sim

    cfg = sim.SimConfig(path=sim.straight_run((300480.0, 4597600.0), (300900.0, 4597600.0)),
                        duration=30.0, sonar=sim.SonarModel(ping_rate=10.0), ins=sim.InsModel())
    write_simulation(sim.simulate(demo_map, cfg, seed=1), tmp_path / "bag")
    data = replay(tmp_path / "bag", tmp_path / "out",
                  ReplayOptions(params=fp.validate(CLOSED), bmap=demo_map, jobs=1,
                                progress=False, write_report=False))
    assert sum(o.ok for o in data.outcomes) >= 250
    t = data.ekf[:, 0]
    truth = interp_truth(data.truth, t)
    keep = np.all(np.isfinite(truth), axis=1) & (t - t[0] >= 10.0)
    assert keep.sum() >= 150
    err = data.ekf[keep, 1:4] - truth[keep]
    cov = data.ekf[keep, 4:].reshape(-1, 3, 3)
    nees = np.einsum("ni,ni->n", err, np.linalg.solve(cov, err[..., None])[..., 0])
    assert nees.mean() < 4.0, (nees.mean(), np.sqrt(np.mean(err**2, axis=0)))
