"""Tests of bathy_fix.core.ekf_runner (EkfRunner): equivalence with a hand-driven TrnEkf,
output grid and rate, initialisation, set_pose, map -> odom, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bathy_fix.core.ekf import EkfConfig, State, TrnEkf
from bathy_fix.core.ekf_runner import (DepthSample, EkfRunner, FilteredState, FixSample,
                                       InsSample, RunnerConfig, SetPose)
from bathy_fix.core.frames import quat_multiply, quat_to_matrix
from bathy_fix.errors import ConfigError

T0 = 1_700_000_000.25          # realistic epoch stamps (float rounding matters there)
P0 = np.array([330_000.0, 4_600_000.0, -40.0])   # UTM-sized coordinates


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def ins_stream(rng, duration=60.0, dt=0.2, speed=1.5, bias=0.02, scale=0.02, jitter=0.0,
               offset=0.013):
    """INS samples of a vehicle turning slowly; the INS position is raw dead reckoning."""
    t = T0 + offset + np.arange(0.0, duration, dt)
    if jitter:
        t = t + rng.uniform(-jitter, jitter, len(t))
    yaw = 0.3 + 0.01 * (t - T0)
    p_true = P0.copy()
    p_ins = P0 + np.array([3.0, -2.0, 0.0])
    samples, truth = [], []
    for k, tk in enumerate(t):
        v_meas = np.array([speed * (1 + scale), 0.0, 0.0]) + rng.normal(0, 0.01, 3)
        q = yaw_quat(yaw[k] + bias)
        samples.append(InsSample(tk, v_meas, q, position=p_ins.copy(),
                                 position_covariance=np.diag([4.0, 4.0, 0.25]),
                                 attitude_covariance=np.diag([1e-6, 1e-6, 1e-4]),
                                 angular_velocity=np.array([0.0, 0.0, 0.01]),
                                 twist_covariance=np.diag([1e-4] * 3 + [1e-6] * 3)))
        truth.append(p_true.copy())
        if k + 1 < len(t):
            h = t[k + 1] - tk
            p_true = p_true + h * speed * np.array([math.cos(yaw[k]), math.sin(yaw[k]), 0.0])
            p_ins = p_ins + h * (quat_to_matrix(q) @ v_meas)
    return samples, np.array(truth)


def with_fixes(rng, samples, truth, period=5.0, latency=0.7, false_every=0):
    """Events in arrival order: INS samples plus fixes stamped at INS times, delivered late."""
    events, arrivals = [], []
    next_fix = samples[0].t + period
    n = 0
    for k, s in enumerate(samples):
        events.append((s.t, 0, s))
        if s.t >= next_fix:
            next_fix += period
            n += 1
            C = np.diag([0.5, 0.3, 0.04])
            z = rng.multivariate_normal(truth[k], C)
            if false_every and n % false_every == 0:
                z = z + np.array([60.0, -40.0, 0.0])
            arrivals.append((s.t + latency, 1, FixSample(s.t, z, C)))
    merged = sorted(events + arrivals, key=lambda e: (e[0], e[1]))
    return [e[2] for e in merged]


# --------------------------------------------------------------------------------------------
# equivalence with TrnEkf driven by hand


def test_runner_equals_trnekf_driven_by_hand():
    rng = np.random.default_rng(1)
    samples, truth = ins_stream(rng)
    events = with_fixes(rng, samples, truth)
    cfg = RunnerConfig(rate=10.0)
    runner = EkfRunner(cfg)
    out = list(runner.run(events))

    # by hand: the same initialisation and inputs; the runner's grid outputs reproduced by
    # feeding an extra INS sample at each grid time with the held input (zero-order hold)
    hand, plain = TrnEkf(cfg.ekf), TrnEkf(cfg.ekf)
    s0 = samples[0]
    P = hand.default_covariance(np.diag([25.0, 25.0, 1.0]))  # INS 2 m / 0.5 m floored
    var_d = cfg.ekf.initial_vertical_offset_sigma ** 2          # the INS z is measured:
    P[State.Z, State.Z] += var_d                                # Z + offset known to 1 m
    P[State.Z, State.VERTICAL_OFFSET] = P[State.VERTICAL_OFFSET, State.Z] = -var_d
    for f in (hand, plain):
        f.initialize(s0.t, s0.position, P)
    expected = []
    k_next = math.ceil(s0.t * 10 - 1e-9)
    held = None
    last_depth = -math.inf
    for ev in events:
        if isinstance(ev, InsSample):
            while held is not None and k_next / 10 < ev.t - 1e-9:
                hand.predict(k_next / 10, *held)
                expected.append((k_next / 10, hand.x, hand.P))
                k_next += 1
            hand.predict(ev.t, ev.velocity_body, ev.attitude_q)
            plain.predict(ev.t, ev.velocity_body, ev.attitude_q)
            held = (ev.velocity_body, ev.attitude_q)
            if ev.t - last_depth >= cfg.depth_period - 1e-9:   # the INS z, once a second
                last_depth = ev.t
                for f in (hand, plain):
                    assert f.update_depth(ev.t, ev.position[2], 0.5).accepted
            if abs(k_next / 10 - ev.t) <= 1e-9:
                expected.append((k_next / 10, hand.x, hand.P))
                k_next += 1
        else:
            r1 = hand.update_fix(ev.t, ev.position, ev.covariance)
            r2 = plain.update_fix(ev.t, ev.position, ev.covariance)
            assert r1.accepted and r2.accepted
    assert len(out) == len(expected) > 500
    for st_, (te, xe, Pe) in zip(out, expected):
        assert st_.t == pytest.approx(te, abs=1e-9)
        np.testing.assert_allclose(st_.x, xe, rtol=0, atol=1e-6)
        np.testing.assert_allclose(st_.P, Pe, rtol=1e-6, atol=1e-12)
    # the runner's filter itself went through exactly the plain sequence
    np.testing.assert_allclose(runner.ekf.x, plain.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(runner.ekf.P, plain.P, rtol=1e-9, atol=1e-15)
    d = runner.diagnostics()
    assert d["fixes_accepted"] == plain.counts["fix_accepted"] and d["fixes_rejected"] == 0
    assert d["depth_accepted"] == plain.counts["depth_accepted"] == 60    # 60 s, 1 Hz


# --------------------------------------------------------------------------------------------
# output timing


@pytest.mark.parametrize("ins_dt,jitter", [(0.2, 0.0), (0.05, 0.01), (0.02, 0.004),
                                           (1.0, 0.0), (0.37, 0.05)])
def test_output_grid_at_configured_rate(ins_dt, jitter):
    rng = np.random.default_rng(2)
    samples, _ = ins_stream(rng, duration=30.0, dt=ins_dt, jitter=jitter)
    samples.sort(key=lambda s: s.t)
    runner = EkfRunner(RunnerConfig(rate=10.0))
    out = list(runner.run(samples))
    t = np.array([s.t for s in out])
    k = np.round(t * 10)
    np.testing.assert_allclose(t, k / 10, rtol=0, atol=1e-9)   # on the grid
    assert np.all(np.diff(k) == 1)                              # every grid time, once
    span = samples[-1].t - samples[0].t
    assert abs(len(out) - span * 10) <= 1.5
    assert t[0] >= samples[0].t - 1e-9 and t[-1] <= samples[-1].t + 1e-9


def test_rate_parameter():
    rng = np.random.default_rng(3)
    samples, _ = ins_stream(rng, duration=20.0, dt=0.1)
    for rate in (1.0, 4.0, 25.0):
        out = list(EkfRunner(RunnerConfig(rate=rate)).run(samples))
        assert np.allclose(np.diff([s.t for s in out]), 1.0 / rate)
        assert abs(len(out) - 19.9 * rate) <= 1.5


def test_gap_skips_old_grid_times_and_no_burst():
    rng = np.random.default_rng(4)
    samples, _ = ins_stream(rng, duration=60.0, dt=0.2)
    kept = [s for s in samples if not (T0 + 10 < s.t < T0 + 40)]
    runner = EkfRunner(RunnerConfig(rate=10.0, max_output_lag=1.0))
    per_sample = [runner.add_ins(s) for s in kept]
    assert max(len(o) for o in per_sample) <= 11
    assert runner.counts["outputs_skipped"] > 250
    t = np.array([s.t for o in per_sample for s in o])
    assert np.all(np.diff(t) > 0)
    assert runner.counts["ins_gaps"] == 1


def test_time_jump_backwards_restarts_grid_and_keeps_state():
    rng = np.random.default_rng(5)
    samples, _ = ins_stream(rng, duration=20.0, dt=0.2)
    runner = EkfRunner()
    first = list(runner.run(samples[:50]))
    x_before = runner.ekf.x
    jumped = [s._replace(t=s.t - 1000.0) for s in samples[50:]]
    after = list(runner.run(jumped))
    assert runner.counts["time_jumps"] == 1
    assert after and after[0].t == pytest.approx(math.ceil(jumped[0].t * 10 - 1e-9) / 10)
    assert np.all(np.diff([s.t for s in after]) > 0)
    assert np.linalg.norm(after[0].position - x_before[:3]) < 1.0
    assert first[-1].t > after[-1].t


def test_out_of_order_ins_emits_nothing():
    rng = np.random.default_rng(6)
    samples, _ = ins_stream(rng, duration=10.0, dt=0.2)
    runner = EkfRunner()
    list(runner.run(samples[:30]))
    assert runner.add_ins(samples[25]) == []
    assert runner.counts["ins_out_of_order"] == 1
    assert len(runner.add_ins(samples[30])) == 2


# --------------------------------------------------------------------------------------------
# initialisation and set_pose


def test_initialisation_from_ins_covariance_floored_or_default():
    s = InsSample(T0, [1.0, 0, 0], [0, 0, 0, 1], position=P0,
                  position_covariance=np.diag([100.0, 0.01, 4.0]))
    var_d = EkfConfig().initial_vertical_offset_sigma ** 2
    r = EkfRunner(RunnerConfig(initial_position_sigma=(2.0, 2.0, 0.5), ins_depth=False))
    r.add_ins(s)
    # the measured INS z is the depth datum's: Z is uncertain by the datum offset on top
    np.testing.assert_allclose(np.diag(r.ekf.position_covariance), [100.0, 4.0, 4.0 + var_d])
    zd = [State.Z, State.VERTICAL_OFFSET]
    assert r.ekf.P[np.ix_(zd, zd)].sum() == pytest.approx(4.0)     # var(Z + offset)
    for bad in (None, np.zeros((3, 3)), np.full((3, 3), np.nan), -np.eye(3)):
        r = EkfRunner(RunnerConfig(initial_position_sigma=(2.0, 2.0, 0.5)))
        r.add_ins(s._replace(position_covariance=bad))
        # z not measured: no information on Z; no depth from the INS
        np.testing.assert_allclose(np.diag(r.ekf.position_covariance), [4.0, 4.0, 1e6])
        assert r.counts["init_default_covariance"] == 1 and r.counts["init_z_unmeasured"] == 1
        assert "depth_from_ins" not in r.counts
    r = EkfRunner(RunnerConfig(init_from_ins_covariance=False, ins_depth=False))
    r.add_ins(s)
    np.testing.assert_allclose(np.diag(r.ekf.position_covariance), [25.0, 25.0, 1.0 + var_d])


def test_no_output_before_an_ins_position():
    r = EkfRunner()
    assert r.add_ins(InsSample(T0, [1.0, 0, 0], [0, 0, 0, 1])) == []
    assert r.add_ins(InsSample(T0 + 0.1, [1.0, 0, 0], [0, 0, 0, 1],
                               position=[np.nan, 0, 0])) == []
    assert r.counts["ins_before_init"] == 2
    assert not r.diagnostics()["initialized"]
    assert not r.add_fix(FixSample(T0, P0, np.eye(3))).accepted
    assert len(r.add_ins(InsSample(T0 + 0.25, [1.0, 0, 0], [0, 0, 0, 1], position=P0))) == 1


def test_set_pose_reinitialises():
    rng = np.random.default_rng(7)
    samples, _ = ins_stream(rng, duration=20.0, dt=0.2, bias=0.0)
    runner = EkfRunner()
    list(runner.run(samples[:50]))
    target = P0 + [100.0, 50.0, 0.0]
    q_ins = samples[49].attitude_q
    q_set = quat_multiply(yaw_quat(-0.05), q_ins)            # true yaw 0.05 rad less
    assert runner.set_pose(SetPose(None, target, np.diag([0.01, 0.01, 0.01]), q_set, 1e-6))
    assert runner.ekf.time == pytest.approx(samples[49].t)
    assert runner.ekf.heading_bias == pytest.approx(0.05, abs=1e-9)
    out = runner.add_ins(samples[50])
    assert out
    v_map = quat_to_matrix(quat_multiply(yaw_quat(-0.05), q_ins)) @ samples[49].velocity_body
    v_map /= 1 + runner.ekf.velocity_scale
    dt = out[-1].t - samples[49].t
    np.testing.assert_allclose(out[-1].position, target + dt * v_map, atol=1e-6)
    assert out[-1].pose_covariance[0, 0] < 0.1
    assert runner.counts["set_pose"] == 1
    # a stamp in the past propagates the held input from that stamp
    assert runner.set_pose(SetPose(samples[50].t - 0.5, target, np.eye(3)))
    assert runner.ekf.heading_bias == 0.0
    assert runner.ekf.time == pytest.approx(samples[50].t)
    v = quat_to_matrix(samples[50].attitude_q) @ samples[50].velocity_body
    np.testing.assert_allclose(runner.ekf.position, target + 0.5 * v, atol=1e-9)
    # unusable requests
    for bad in (SetPose(None, [np.nan, 0, 0], np.eye(3)), SetPose(None, P0, -np.eye(3)),
                SetPose(None, P0, np.full((3, 3), np.inf)), SetPose(None, P0, np.eye(2))):
        assert not runner.set_pose(bad)
    assert runner.counts["set_pose_invalid"] == 4
    assert not EkfRunner().set_pose(SetPose(None, P0, np.eye(3)))   # no stamp, no INS


# --------------------------------------------------------------------------------------------
# outputs


def _check_state(s: FilteredState):
    for C in (s.pose_covariance, s.twist_covariance, s.P, s.map_to_odom.covariance):
        assert np.all(np.isfinite(C)) and np.allclose(C, C.T)
        assert np.linalg.eigvalsh(C).min() >= -1e-9 * max(1.0, np.abs(C).max())
    assert np.linalg.norm(s.orientation) == pytest.approx(1.0)


def test_outputs_map_to_odom_twist_and_covariances():
    rng = np.random.default_rng(8)
    samples, truth = ins_stream(rng, duration=120.0, dt=0.2, bias=0.03, scale=0.03)
    events = with_fixes(rng, samples, truth, period=3.0)
    runner = EkfRunner()
    out = list(runner.run(events))
    for s in out[::50]:
        _check_state(s)
    last = out[-1]
    ins = max((x for x in samples if x.t <= last.t), key=lambda x: x.t)
    # T_map_odom * T_ins == T_filtered, with the INS pose held to the output time
    p_ins = ins.position + (last.t - ins.t) * (quat_to_matrix(ins.attitude_q)
                                                 @ ins.velocity_body)
    m2o = last.map_to_odom
    np.testing.assert_allclose(quat_to_matrix(m2o.rotation) @ p_ins + m2o.translation,
                               last.position, atol=1e-6)
    np.testing.assert_allclose(quat_multiply(m2o.rotation, ins.attitude_q), last.orientation,
                               atol=1e-12)
    assert m2o.covariance[5, 5] == pytest.approx(last.P[State.HEADING_BIAS,
                                                        State.HEADING_BIAS])
    # twist: scale-corrected body velocity plus the heave (map up in base_link); angular
    # passed through
    up_body = quat_to_matrix(ins.attitude_q).T @ [0.0, 0.0, 1.0]
    np.testing.assert_allclose(last.velocity_body,
                               ins.velocity_body / (1 + last.velocity_scale)
                               + last.x[State.HEAVE] * up_body, atol=1e-12)
    np.testing.assert_allclose(last.angular_velocity_body, [0, 0, 0.01])
    assert last.twist_covariance[0, 0] > 1e-4 / (1 + last.velocity_scale) ** 2
    # the filter learnt the INS errors, so the output is near the truth, and yaw corrected
    assert last.heading_bias == pytest.approx(0.03, abs=0.01)
    assert last.velocity_scale == pytest.approx(0.03, abs=0.01)
    k = int(np.argmin([abs(x.t - last.t) for x in samples]))
    assert np.linalg.norm(last.position[:2] - truth[k][:2]) < 3.0


def test_false_and_bad_fixes_counted_and_never_break_output():
    rng = np.random.default_rng(9)
    samples, truth = ins_stream(rng, duration=200.0, dt=0.2)
    events = with_fixes(rng, samples, truth, period=2.0, false_every=10)
    bad = [FixSample(samples[100].t, truth[100], np.diag([1.0, -1.0, 1.0])),
           FixSample(samples[101].t, truth[101], np.full((3, 3), np.nan)),
           FixSample(samples[102].t, [np.nan] * 3, np.eye(3)),
           FixSample(samples[103].t, truth[103], np.array([[1, 2, 0], [2, 1, 0], [0, 0, 1.0]]))]
    i = events.index(samples[110])
    events[i:i] = bad
    runner = EkfRunner()
    out = list(runner.run(events))
    d = runner.diagnostics()
    n_fix = sum(isinstance(e, FixSample) for e in events)
    assert d["fixes_accepted"] + d["fixes_rejected"] == n_fix
    assert d["fix_rejected_by_reason"]["gate"] >= (n_fix - 4) // 10 - 1
    assert d["fix_rejected_by_reason"]["non_psd"] == 2
    assert d["fix_rejected_by_reason"]["nonfinite"] == 2
    assert d["fixes_accepted"] >= 0.85 * (n_fix - 4) - 2
    assert all(np.all(np.isfinite(s.pose_covariance)) for s in out)
    assert d["time_since_last_accepted_fix"] is not None
    assert d["time_since_last_accepted_fix"] < 3.0
    assert math.isfinite(d["last_fix_nis"])


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["ins", "fix", "depth", "pose"]),
                          st.floats(-5, 5),
                          st.sampled_from([0.0, np.nan, np.inf, -1.0, 1e12, 1.0]),
                          st.booleans()),
                min_size=1, max_size=40))
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_property_garbage_never_emits_nonfinite(ops):
    runner = EkfRunner(RunnerConfig(rate=20.0))
    runner.add_ins(InsSample(T0, [1.0, 0, 0], [0, 0, 0, 1], position=P0))
    t = T0
    for kind, dt, val, flag in ops:
        t = t + dt if flag else t + abs(dt) * 0.1
        if kind == "ins":
            out = runner.add_ins(InsSample(t, [1.0, val, 0], [0, 0, 0.1, 1],
                                           position=P0 + val,
                                           attitude_covariance=np.eye(3) * val,
                                           twist_covariance=np.eye(6) * val))
        elif kind == "fix":
            runner.add_fix(FixSample(t, P0 + [1, 0, val], np.eye(3) * val))
            out = []
        elif kind == "depth":
            runner.add_depth(DepthSample(t, P0[2] + val, val))
            out = []
        else:
            runner.set_pose(SetPose(t if flag else None, P0 + val, np.eye(3) * val))
            out = []
        for s in out:
            assert all(np.all(np.isfinite(a)) for a in (s.position, s.orientation,
                                                          s.pose_covariance, s.velocity_body,
                                                          s.twist_covariance))
            C = s.pose_covariance
            assert np.linalg.eigvalsh(C).min() > -1e-9 * max(1.0, np.abs(C).max())
    d = runner.diagnostics()
    assert d["initialized"]


def test_depth_update_through_runner():
    rng = np.random.default_rng(10)
    samples, truth = ins_stream(rng, duration=10.0, dt=0.2)
    runner = EkfRunner(RunnerConfig(ins_depth=False))
    list(runner.run(samples[:20]))
    r = runner.add_depth(DepthSample(samples[19].t, truth[19][2] + 0.05, 0.1))
    assert r.accepted
    zd = [State.Z, State.VERTICAL_OFFSET]
    assert runner.ekf.P[np.ix_(zd, zd)].sum() < 0.011          # var(Z + offset)
    assert runner.diagnostics()["depth_accepted"] == 1
    # at most one per depth_period (1 s) of data time
    assert runner.add_depth(DepthSample(samples[19].t + 0.5, truth[19][2], 0.1)).reason \
        == "decimated"
    assert runner.add_depth(DepthSample(samples[19].t + 1.0, truth[19][2], 0.1)).accepted
    assert runner.counts["depth_decimated"] == 1
    off = EkfRunner(RunnerConfig(depth_messages=False))
    list(off.run(samples[:5]))
    assert off.add_depth(DepthSample(samples[4].t, truth[4][2], 0.1)).reason == "ignored"


# --------------------------------------------------------------------------------------------
# configuration and bad calls


@pytest.mark.parametrize("kwargs,match", [
    (dict(rate=0.0), "rate"), (dict(rate=-1.0), "rate"), (dict(rate=math.inf), "rate"),
    (dict(max_output_lag=-1.0), "max_output_lag"), (dict(init_from_ins_covariance=1), "init"),
    (dict(initial_position_sigma=(1.0, 1.0)), "initial_position_sigma"),
    (dict(initial_position_sigma=(1.0, 0.0, 1.0)), "initial_position_sigma"),
    (dict(default_attitude_sigma="x"), "default_attitude_sigma"),
    (dict(default_velocity_sigma=0.0), "default_velocity_sigma"),
    (dict(ekf={}), "ekf"),
])
def test_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        RunnerConfig(**kwargs)


def test_bad_calls_raise_value_error():
    r = EkfRunner()
    with pytest.raises(ValueError, match="config"):
        EkfRunner(EkfConfig())
    with pytest.raises(ValueError, match="velocity_body"):
        r.add_ins(InsSample(T0, [1.0, 0], [0, 0, 0, 1], position=P0))
    with pytest.raises(ValueError, match="attitude_q"):
        r.add_ins(InsSample(T0, [1.0, 0, 0], [0, 0, 1], position=P0))
    with pytest.raises(ValueError, match="event"):
        r.process("nope")
    r.add_ins(InsSample(T0, [1.0, 0, 0], [0, 0, 0, 1], position=P0))
    with pytest.raises(ValueError, match="position"):
        r.add_fix(FixSample(T0, [1.0, 2.0], np.eye(3)))
    assert r.add_ins(InsSample(math.nan, [1.0, 0, 0], [0, 0, 0, 1])) == []
    assert r.counts["ins_invalid_stamp"] == 1
    assert not r.add_fix(FixSample(math.inf, P0, np.eye(3))).accepted


def test_covariance_cache_follows_its_input():
    from bathy_fix.core.ekf_runner import _CovCache

    c = _CovCache(3)
    A = np.diag([1.0, 2.0, 3.0])
    assert np.array_equal(c(A), A)
    assert c(np.zeros((3, 3))) is None          # all zero: unusable
    assert c(np.diag([1.0, -2.0, 3.0])) is None  # not PSD
    assert np.array_equal(c(A * 2), A * 2)       # a changed input is re-checked
    assert c(None) is None
