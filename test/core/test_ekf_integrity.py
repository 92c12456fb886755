"""Depth in the filter, the vertical offset, split gating, the confirmation band, the fix
variance floor, re-initialisation, health and clock steps (bathy_fix.core.ekf, ekf_runner,
ekf_integrity)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bathy_fix.core.ekf import EkfConfig, State, TrnEkf, _gauss_markov, gate_threshold
from bathy_fix.core.ekf_integrity import FixRecord, HealthMonitor, Odometer, agree, combine
from bathy_fix.core.ekf_runner import EkfRunner, FixSample, InsSample, RunnerConfig

T0 = 1_700_000_000.0
P0 = np.array([330_000.0, 4_600_000.0, -40.0])
SPEED = 1.5
ZD = [State.Z, State.VERTICAL_OFFSET]


def truth(t):
    """East at SPEED, climbing and diving 5 m over 60 s (terrain following)."""
    t = np.asarray(t, dtype=float) - T0
    return np.stack([P0[0] + SPEED * t, np.full_like(t, P0[1]),
                     P0[2] + 5.0 * np.sin(2 * math.pi * t / 60.0)], axis=-1)


def heave(t):
    return 5.0 * 2 * math.pi / 60.0 * math.cos(2 * math.pi * (t - T0) / 60.0)


def ins(rng, duration, *, with_heave=True, datum=0.0, z_sigma=0.1, offset=(3.0, -2.0),
        cov_xy=4.0, z_measured=True, dt=0.1, t0=T0):
    """INS samples at 1/dt Hz: level attitude, twist with or without heave, pose z = depth
    (truth + datum + noise) with its variance, horizontal dead reckoning offset."""
    out = []
    for t in t0 + np.arange(0.0, duration, dt):
        p = truth(t) + [offset[0], offset[1], datum]
        p[2] += rng.normal(0, z_sigma)
        pc = np.diag([cov_xy, cov_xy, z_sigma ** 2 if z_measured else 0.0])
        if not z_measured:
            pc[:] = 0.0
        v = np.array([SPEED, 0.0, heave(t) if with_heave else 0.0])
        out.append(InsSample(float(t), v + rng.normal(0, 0.01, 3), [0, 0, 0, 1.0], p, pc,
                             np.diag([1e-6, 1e-6, 1e-4]), np.zeros(3),
                             np.diag([1e-4] * 3 + [1e-6] * 3)))
    return out


def fix_at(rng, t, sigma=(0.5, 0.5, 0.1), bias=(0.0, 0.0, 0.0)):
    C = np.diag(np.square(sigma))
    return FixSample(float(t), rng.multivariate_normal(truth(t) + bias, C), C)


def drive(runner, samples, fixes=(), latency=0.3):
    """Feed INS samples and fixes (delivered ``latency`` s after their stamp) in arrival
    order; returns the outputs and the fix results."""
    fixes = sorted(fixes, key=lambda f: f.t)
    outs, res, j = [], [], 0
    for s in samples:
        while j < len(fixes) and fixes[j].t + latency <= s.t:
            res.append(runner.add_fix(fixes[j]))
            j += 1
        outs += runner.add_ins(s)
    return outs, res


def errors(outs, shift=0.0):
    t = np.array([o.t for o in outs]) - shift
    return np.array([o.position for o in outs]) - truth(t), t


# --------------------------------------------------------------------------------------------
# the heave state's discretisation


@pytest.mark.parametrize("dt", [1e-4, 9.99e-4 * 10.0, 1.01e-3 * 10.0, 0.5, 3.0, 40.0])
def test_gauss_markov_noise_is_the_exact_integral(dt):
    """Against a fine Euler integration of the continuous covariance equation (and the series
    branch below x = 1e-3 against the closed form just above it)."""
    tau, sigma = 10.0, 0.2
    phi, g, Q = _gauss_markov(dt, tau, sigma)
    assert phi == pytest.approx(math.exp(-dt / tau)) and g == pytest.approx(tau * (1 - phi))
    n = 20000
    h = dt / n
    q = 2 * sigma ** 2 / tau
    A = np.array([[0.0, 1.0], [0.0, -1.0 / tau]])
    P = np.zeros((2, 2))
    for _ in range(n):                    # dP/dt = A P + P A^T + diag(0, q), midpoint rule
        k1 = A @ P + P @ A.T + np.diag([0.0, q])
        Pm = P + 0.5 * h * k1
        P = P + h * (A @ Pm + Pm @ A.T + np.diag([0.0, q]))
    np.testing.assert_allclose(Q, P, rtol=2e-4, atol=1e-18)


def test_gauss_markov_branches_meet():
    a = _gauss_markov(0.99999e-2, 10.0, 0.2)[2]
    b = _gauss_markov(1.00001e-2, 10.0, 0.2)[2]
    np.testing.assert_allclose(a, b, rtol=1e-4)


# --------------------------------------------------------------------------------------------
# depth in the filter


def test_z_bounded_with_a_heave_free_twist_and_depth_information_as_documented():
    """600 s without fixes, a twist without heave, the vehicle climbing and diving 5 m: with
    the INS pose z fused (once per depth_period) z stays within the depth's noise and the
    filter's vertical sigma covers it; without depth it drifts by metres."""
    rng = np.random.default_rng(1)
    samples = ins(rng, 600.0, with_heave=False)
    runner = EkfRunner()
    outs, _ = drive(runner, samples)
    e, t = errors(outs)
    zd_var = np.array([o.P[np.ix_(ZD, ZD)].sum() for o in outs])    # var(Z + offset)
    steady = t > T0 + 30
    ez = e[steady, 2]                  # no fixes: Z is known only up to the offset (3 m),
    zd = ez + np.array([o.x[State.VERTICAL_OFFSET] for o in outs])[steady]   # Z + d is not
    print(f"z + offset error RMS {np.sqrt(np.mean(zd ** 2)):.3f} m, max {np.abs(zd).max():.3f}")
    assert np.sqrt(np.mean(zd ** 2)) < 0.2 and np.abs(zd).max() < 0.7
    assert 0.5 < np.mean(zd ** 2 / zd_var[steady]) < 2.0            # consistent (1 in 1-D)
    # information taken: one INS depth per depth_period (1 s) of data time
    c = runner.counts
    assert c["depth_from_ins"] == pytest.approx(600, abs=2)
    assert c["depth_accepted"] >= 595
    # the heave state followed the climb and dive
    w = np.array([o.x[State.HEAVE] for o in outs])[steady]
    w_true = np.array([heave(tt) for tt in t[steady]])
    assert np.sqrt(np.mean((w - w_true) ** 2)) < 0.1 < np.sqrt(np.mean(w_true ** 2))
    # every 10 Hz sample as independent: the depth count is ten times higher
    every = EkfRunner(RunnerConfig(depth_period=0.0))
    drive(every, samples[:100])
    assert every.counts["depth_from_ins"] == 100
    # without depth the same mission drifts
    none = EkfRunner(RunnerConfig(ins_depth=False))
    outs_n, _ = drive(none, samples)
    assert np.abs(errors(outs_n)[0][:, 2]).max() > 3.0


def test_unmeasured_ins_z_is_not_fused_and_fixes_set_z():
    """An all-zero pose covariance means 'not measured': no INS depth, Z wide open until the
    first fix, then the fixes' z (the INS z here is garbage: 0)."""
    rng = np.random.default_rng(2)
    samples = [s._replace(position=np.array([s.position[0], s.position[1], 0.0]))
               for s in ins(rng, 120.0, z_measured=False)]
    fixes = [fix_at(rng, t) for t in np.arange(T0 + 1.0, T0 + 118.0, 1.0)]
    runner = EkfRunner()
    outs, res = drive(runner, samples, fixes)
    assert "depth_from_ins" not in runner.counts and runner.counts["init_z_unmeasured"] == 1
    assert "not measured" in runner.diagnostics()["depth_status"]
    assert runner.diagnostics()["depth_status"].endswith("depth messages (none received yet)")
    assert runner.diagnostics()["fixes_accepted"] == len(res)   # some after confirmation
    e, t = errors(outs)
    assert np.all(np.isfinite(e))
    assert np.sqrt(np.mean(e[t > T0 + 10, 2] ** 2)) < 0.3


# --------------------------------------------------------------------------------------------
# the vertical offset and split gating


def test_a_2m_datum_offset_is_estimated_and_every_fix_used():
    rng = np.random.default_rng(3)
    samples = ins(rng, 300.0, with_heave=False, datum=2.0)
    fixes = [fix_at(rng, t) for t in np.arange(T0 + 0.55, T0 + 298.0, 2.0)]
    runner = EkfRunner()
    outs, res = drive(runner, samples, fixes)
    d = runner.diagnostics()
    assert d["depth_status"].startswith("INS pose z (at most one per 1 s)")
    print(f"offset {d['vertical_offset']:.3f} +/- {d['vertical_offset_sigma']:.3f} m; "
          f"{d['fixes_accepted']} of {len(res)} fixes accepted")
    assert d["vertical_offset"] == pytest.approx(2.0, abs=0.05)
    assert d["vertical_offset_sigma"] < 0.05
    assert d["fixes_accepted"] == len(res) and d["fixes_horizontal_only"] == 0
    e, t = errors(outs)
    assert np.sqrt(np.mean(e[t > T0 + 10, 2] ** 2)) < 0.2       # map-datum z, not 2 m off
    assert np.sqrt(np.mean(np.sum(e[t > T0 + 10, :2] ** 2, axis=1))) < 0.3
    assert d["health"] == "ok"


def test_vertical_disagreement_keeps_the_horizontal_information():
    """Fixes 4 m off vertically (where the filter's z is known to 0.1 m): the 3-D test fails,
    the horizontal passes: x, y fused alone, z and the offset untouched."""
    ekf = TrnEkf()
    P = ekf.default_covariance(np.diag([4.0, 4.0, 0.01]))
    P[State.VERTICAL_OFFSET, State.VERTICAL_OFFSET] = 0.01
    ekf.initialize(T0, P0, P)
    ekf.predict(T0, [SPEED, 0, 0], [0, 0, 0, 1])
    x0, P0_ = ekf.x, ekf.P
    r = ekf.update_fix(T0, P0 + [1.0, -1.0, 4.0], np.diag([0.25, 0.25, 0.01]))
    assert r.accepted and r.reason == "horizontal_only" and r.dim == 3
    assert r.nis > gate_threshold(5.0, 3)
    x1 = ekf.x
    assert x1[State.X] == pytest.approx(x0[State.X] + 4.0 / 4.25)
    assert x1[State.Y] == pytest.approx(x0[State.Y] - 4.0 / 4.25)
    assert x1[State.Z] == x0[State.Z]
    assert x1[State.VERTICAL_OFFSET] == x0[State.VERTICAL_OFFSET]
    assert ekf.P[State.Z, State.Z] == P0_[State.Z, State.Z]
    assert ekf.counts["fix_horizontal_only"] == 1
    # off: the same fix is rejected
    off = TrnEkf(EkfConfig(horizontal_gate=False))
    off.initialize(T0, P0, P)
    off.predict(T0, [SPEED, 0, 0], [0, 0, 0, 1])
    assert off.update_fix(T0, P0 + [1.0, -1.0, 4.0], np.diag([0.25, 0.25, 0.01])).reason \
        == "gate"
    # horizontally off too: rejected
    assert ekf.update_fix(T0, P0 + [40.0, 0.0, 4.0], np.diag([0.25, 0.25, 0.01])).reason \
        == "gate"


def test_a_jump_of_the_map_datum_is_recovered_by_reinitialisation():
    """The fixes' vertical datum drops 6 m mid-mission (a map tile on another datum) when the
    offset is known to centimetres: the fixes go x, y only ("horizontal_only"), the run of
    them, agreeing, re-initialises; the depth datum's z is kept, the offset absorbs the jump."""
    rng = np.random.default_rng(4)
    samples = ins(rng, 240.0)
    fixes = [fix_at(rng, t, bias=(0, 0, -6.0 if t >= T0 + 120.0 else 0.0))
             for t in np.arange(T0 + 0.55, T0 + 238.0, 1.0)]
    runner = EkfRunner()
    outs, res = drive(runner, samples, fixes)
    d = runner.diagnostics()
    n = runner.config.reinit_min_fixes
    assert d["reinitializations"] == 1 and d["fixes_horizontal_only"] == n
    assert [r.reason for r in res].count("gate") == 0
    assert d["vertical_offset"] == pytest.approx(6.0, abs=0.1)
    e, t = errors(outs)
    e[t >= T0 + 120.0, 2] += 6.0                    # against the new datum
    assert np.abs(e[t > T0 + 130, 2]).max() < 0.5
    assert np.sqrt(np.mean(np.sum(e[t > T0 + 10, :2] ** 2, axis=1))) < 0.3


def test_a_jump_of_the_depth_datum_is_relearnt():
    """The depth reading jumps 6 m mid-mission (a sensor reset): the depths go outside the
    gate, agree with each other, and the offset is re-learnt; the fixes are never lost."""
    rng = np.random.default_rng(12)
    samples = [s._replace(position=s.position + [0, 0, 6.0 if s.t >= T0 + 120 else 0.0])
               for s in ins(rng, 240.0)]
    fixes = [fix_at(rng, t) for t in np.arange(T0 + 0.55, T0 + 238.0, 1.0)]
    runner = EkfRunner()
    outs, res = drive(runner, samples, fixes)
    d = runner.diagnostics()
    assert d["depth_datum_resets"] == 1 and "re-learnt" in d["last_depth_datum_reset"]
    assert d["vertical_offset"] == pytest.approx(6.0, abs=0.1)
    assert d["fixes_accepted"] == len(res) and d["reinitializations"] == 0
    assert d["counts"]["depth_gate"] == runner.config.reinit_min_fixes
    e, t = errors(outs)
    assert np.abs(e[t > T0 + 10, 2]).max() < 0.5


# --------------------------------------------------------------------------------------------
# the fix variance floor and the confirmation band


def test_fix_variance_floor_applies_before_the_gate():
    """A fix 5 cm off claiming 1e-12 m^2, the filter at 1 cm: the raw covariance would give a
    NIS of 25; floored at min_fix_variance (then bounded: x-y / (1 - w)) it is
    0.0025 / (1e-4 + 1e-3 / 0.9)."""
    ekf = TrnEkf()
    ekf.initialize(T0, P0, np.eye(3) * 1e-4)
    ekf.predict(T0, [0.0, 0, 0], [0, 0, 0, 1])
    r = ekf.update_fix(T0, P0 + [0.05, 0, 0], np.eye(3) * 1e-12)
    assert r.accepted
    r_xx = ekf.config.min_fix_variance / (1 - ekf.config.fix_vertical_share)
    assert r.nis == pytest.approx(0.0025 / (1e-4 + r_xx), rel=1e-6)
    assert ekf.P[0, 0] == pytest.approx(1 / (1 / 1e-4 + 1 / r_xx))


def test_a_tiny_false_fix_never_pins_an_uncertain_filter():
    """The filter uncertain (INS claims 10 m); a fix 50 m off claiming 1e-12 m^2 lies between
    the 3- and 5-sigma gates: held for confirmation, the next (true) fix disagrees, it is
    dropped; the filter converges on the true fixes."""
    rng = np.random.default_rng(5)
    samples = ins(rng, 60.0, cov_xy=100.0)
    false = FixSample(T0 + 2.0, truth(T0 + 2.0) + [50.0, 0, 0], np.eye(3) * 1e-12)
    fixes = [false] + [fix_at(rng, t) for t in np.arange(T0 + 2.5, T0 + 58.0, 1.0)]
    runner = EkfRunner()
    outs, res = drive(runner, samples, fixes)
    assert res[0].reason == "unconfirmed"
    c = runner.counts
    assert c["unconfirmed_dropped"] == 1 and "confirmed_fixes" not in c
    assert all(r.accepted for r in res[1:])
    e, t = errors(outs)
    assert np.max(np.hypot(e[t > T0 + 2.0, 0], e[t > T0 + 2.0, 1])) < 5.0
    d = runner.diagnostics()
    assert d["fix_rejected_by_reason"] == {"unconfirmed": 1}
    # without the band the same fix is accepted and pins the filter 50 m off
    bare = TrnEkf(EkfConfig(confirm_gate_sigmas=math.inf))
    bare.initialize(T0, P0, np.diag([100.0, 100.0, 1.0]))
    bare.predict(T0, [0.0, 0, 0], [0, 0, 0, 1])
    assert bare.update_fix(T0, P0 + [50.0, 0, 0], np.eye(3) * 1e-12).accepted
    assert bare.position[0] - P0[0] > 49.0 and bare.P[0, 0] < 2e-3


def test_a_true_fix_in_the_band_is_fused_once_confirmed():
    """INS 40 m off claiming 10 m: the first true fix is a 4-sigma event (held), the second
    agrees with it: both fused, each counted once."""
    rng = np.random.default_rng(6)
    samples = ins(rng, 20.0, offset=(40.0, 0.0), cov_xy=100.0)
    fixes = [fix_at(rng, t) for t in (T0 + 2.0, T0 + 3.0, T0 + 4.0)]
    runner = EkfRunner()
    outs, res = drive(runner, samples, fixes)
    assert [r.reason for r in res] == ["unconfirmed", "accepted", "accepted"]
    c = runner.counts
    assert c["confirmed_fixes"] == 1 and c["fix_accepted"] == 3 and "fix_unconfirmed" not in c
    assert runner.diagnostics()["fixes_rejected"] == 0
    e, _ = errors(outs[-5:])
    assert np.all(np.hypot(e[:, 0], e[:, 1]) < 1.5)


# --------------------------------------------------------------------------------------------
# re-initialisation


def test_started_50m_off_with_a_small_covariance_recovers_after_n_agreeing_fixes():
    rng = np.random.default_rng(7)
    samples = ins(rng, 60.0, offset=(50.0, 0.0), cov_xy=1.0)        # floored at 5 m
    fixes = [fix_at(rng, t) for t in np.arange(T0 + 1.0, T0 + 58.0, 1.0)]
    runner = EkfRunner()
    outs, res = drive(runner, samples, fixes)
    n = runner.config.reinit_min_fixes
    assert [r.reason for r in res[:n]] == ["gate"] * n
    assert all(r.accepted for r in res[n:])
    d = runner.diagnostics()
    assert d["reinitializations"] == 1 and "re-initialised" in d["last_reinitialization"]
    assert d["health"] == "ok"
    e, t = errors(outs)
    t_reinit = fixes[n - 1].t + 0.3
    assert np.hypot(e[t < t_reinit - 0.2, 0], e[t < t_reinit - 0.2, 1]).min() > 40.0
    late = t > t_reinit + 0.2
    assert np.hypot(e[late, 0], e[late, 1]).max() < 1.5
    nees = np.array([v @ np.linalg.solve(o.pose_covariance[:3, :3], v)
                     for v, o, k in zip(e, outs, late) if k])
    assert nees.mean() < 6.0


def test_outliers_never_reinitialise():
    """A converged filter: one 50 m outlier in every five fixes (the run is cleared by the
    good ones), then ten outliers in a row that disagree with each other: never re-initialised,
    and 'lost' after five in a row."""
    rng = np.random.default_rng(8)
    samples = ins(rng, 120.0)
    fixes = []
    for k, t in enumerate(np.arange(T0 + 1.0, T0 + 60.0, 1.0)):
        f = fix_at(rng, t)
        if k % 5 == 4:
            f = f._replace(position=f.position + [50.0, 30.0, 0.0])
        fixes.append(f)
    for t in np.arange(T0 + 60.0, T0 + 70.0, 1.0):
        ang = rng.uniform(0, 2 * math.pi)
        f = fix_at(rng, t)
        fixes.append(f._replace(position=f.position + 60.0 * np.array(
            [math.cos(ang), math.sin(ang), 0.0])))
    runner = EkfRunner()
    outs, res = drive(runner, samples[:700], fixes)
    d = runner.diagnostics()
    assert d["reinitializations"] == 0
    assert d["health"] == "lost" and "in a row" in d["health_reason"]
    assert sum(r.reason == "gate" for r in res) == 11 + 10
    e, _ = errors(outs)
    assert np.hypot(e[-1, 0], e[-1, 1]) < 1.5


# --------------------------------------------------------------------------------------------
# health


def test_health_monitor_rule():
    m = HealthMonitor(window=10, lost_after=3, rejected_fraction=0.25, nis_per_dim=3.0)
    assert m.state() == ("ok", "no fixes judged yet")
    for _ in range(3):
        m.add(2.0, 3, "accepted")
    assert m.state()[0] == "ok"                       # too few judged to say more
    m.add(2.0, 3, "accepted")
    assert m.state()[0] == "ok"
    m.add(100.0, 3, "gate")
    m.add(100.0, 3, "gate")                           # 2 of 6 rejected: 33 %
    h, why = m.state()
    assert h == "degraded" and "33%" in why
    m.add(100.0, 3, "gate")
    assert m.state() == ("lost", "3 fixes in a row outside the gate")
    e = m.add(20.0, 3, "pending")                     # pending: not judged, streak kept
    assert m.state()[0] == "lost"
    HealthMonitor.resolve(e, True)
    m.add(2.0, 3, "accepted")
    assert m.state()[0] == "degraded"                 # streak over; 3 of 9 rejected
    for _ in range(10):
        m.add(12.0, 3, "accepted")                    # accepted but NIS / dim 4
    h, why = m.state()
    assert h == "degraded" and "covariance too small" in why
    for _ in range(10):
        m.add(2.4, 3, "accepted")
    assert m.state()[0] == "ok"
    m.note = "clock step"
    assert m.state() == ("degraded", "clock step")
    m.add(2.0, 3, "accepted")                         # an accepted fix clears it
    assert m.state()[0] == "ok"


def test_health_transitions_and_lost_widens_the_published_covariance():
    """ok -> lost (fixes rejected in a row; published horizontal sigma >= 20 m, the filter's
    own P untouched) -> ok after the re-initialisation; outputs count their health."""
    rng = np.random.default_rng(9)
    samples = ins(rng, 40.0, offset=(50.0, 0.0), cov_xy=1.0)
    fixes = [fix_at(rng, t) for t in np.arange(T0 + 1.0, T0 + 38.0, 1.0)]
    runner = EkfRunner(RunnerConfig(lost_after_rejections=3, reinit_min_fixes=8))
    seen = []
    fixes = sorted(fixes, key=lambda f: f.t)
    j = 0
    for s in samples:
        while j < len(fixes) and fixes[j].t + 0.3 <= s.t:
            runner.add_fix(fixes[j])
            j += 1
        for o in runner.add_ins(s):
            seen.append((o.health, o.pose_covariance[0, 0], o.P[0, 0]))
    hs = [h for h, _, _ in seen]
    assert hs[0] == "ok" and "lost" in hs and hs[-1] == "ok"
    first_lost = hs.index("lost")
    back = first_lost + hs[first_lost:].index("ok")
    assert all(h == "lost" for h in hs[first_lost:back])
    for h, pub, own in seen:
        if h == "lost":
            assert pub >= 400.0 - 1e-9 and own < 30.0
        else:
            assert pub == pytest.approx(own)
    d = runner.diagnostics()
    assert d["reinitializations"] == 1
    assert d["outputs_by_health"]["lost"] == back - first_lost
    assert sum(d["outputs_by_health"].values()) == len(seen)


# --------------------------------------------------------------------------------------------
# clock steps and drop-outs


def test_clock_step_is_not_propagated_and_a_dropout_is():
    rng = np.random.default_rng(10)
    samples = ins(rng, 120.0)
    fixes = [fix_at(rng, t) for t in np.arange(T0 + 1.0, T0 + 118.0, 1.0)]
    t_step = T0 + 60.0
    stepped = [s._replace(t=s.t + 100.0) if s.t >= t_step else s for s in samples]
    fixes_s = [f._replace(t=f.t + 100.0) if f.t >= t_step else f for f in fixes]
    runner = EkfRunner()
    outs, res = drive(runner, stepped, fixes_s)
    d = runner.diagnostics()
    assert d["clock_steps"] == 1 and "clock step" in d["last_clock_step"]
    assert "+100.0 s" in d["last_clock_step"] and "not propagated" in d["last_clock_step"]
    assert d["reinitializations"] == 0
    t = np.array([o.t for o in outs])
    e, _ = errors(outs, shift=0.0)
    e = np.array([o.position for o in outs]) - truth(np.where(t >= t_step + 100, t - 100, t))
    assert np.hypot(e[:, 0], e[:, 1]).max() < 5.0                  # never 150 m off
    assert np.hypot(e[-100:, 0], e[-100:, 1]).max() < 1.0
    assert sum(not r.accepted for r in res) <= 2                    # in-flight fixes only
    hs = [o.health for o in outs]
    assert "degraded" in hs and hs[-1] == "ok"
    # a real 5 s drop-out (the INS moved as far as its velocity says): propagated
    gap = [s for s in samples if not (t_step <= s.t < t_step + 5.0)]
    drop = EkfRunner()
    outs_d, _ = drive(drop, gap, fixes)
    dd = drop.diagnostics()
    assert dd["clock_steps"] == 0 and dd["counts"]["ins_gaps"] == 1
    e_d, t_d = errors(outs_d)
    after = (t_d > t_step + 5.0) & (t_d < t_step + 5.5)
    assert after.any() and np.hypot(e_d[after, 0], e_d[after, 1]).max() < 1.0
    assert np.all(np.isfinite(e_d))


def test_clock_step_without_ins_positions_recovers_by_reinitialisation():
    """Without INS positions a step cannot be told from a drop-out: the gap is propagated
    (100 s of motion that never happened) and the agreeing fixes after it re-initialise."""
    rng = np.random.default_rng(11)
    first = ins(rng, 60.0, cov_xy=4.0)
    rest = [s._replace(t=s.t + 100.0, position=None, position_covariance=None)
            for s in ins(rng, 60.0, t0=T0 + 60.0)]
    fixes = [fix_at(rng, t) for t in np.arange(T0 + 1.0, T0 + 118.0, 1.0)]
    fixes = [f._replace(t=f.t + 100.0) if f.t >= T0 + 60.0 else f for f in fixes]
    runner = EkfRunner()
    outs, _ = drive(runner, first + rest, fixes)
    d = runner.diagnostics()
    assert d["clock_steps"] == 0 and d["reinitializations"] == 1
    t = np.array([o.t for o in outs])
    e = np.array([o.position for o in outs]) - truth(np.where(t >= T0 + 160, t - 100, t))
    assert np.hypot(e[-100:, 0], e[-100:, 1]).max() < 1.5
    assert np.all(np.isfinite(e))


# --------------------------------------------------------------------------------------------
# the pieces


def test_odometer_follows_the_ins_and_bridges_missing_positions():
    o = Odometer(span=100.0)
    o.add(0.0, [10.0, 0.0, -5.0], [1.0, 0.0, 0.0], 0.01)
    o.add(1.0, [11.0, 0.5, -5.0], [1.0, 0.0, 0.0], 0.01)
    o.add(2.0, None, [2.0, 0.0, 0.0])                      # no position: held velocity
    o.add(3.0, [20.0, 0.0, -5.0], [2.0, 0.0, 0.0])         # new position after a None
    np.testing.assert_allclose(o.at(0.5)[0], [0.5, 0.25, 0.0])
    np.testing.assert_allclose(o.at(2.0)[0], [2.0, 0.5, 0.0])
    np.testing.assert_allclose(o.at(3.0)[0], [4.0, 0.5, 0.0])
    np.testing.assert_allclose(o.at(3.5)[0], [5.0, 0.5, 0.0])       # extrapolated
    assert o.at(-1.0) is None and o.at(1.0)[1] == 0.01
    o.clear()
    assert o.at(1.0) is None and len(o) == 0


def test_agree_and_combine():
    C = np.diag([0.25, 0.25, 0.01])
    recs = [FixRecord(float(k), np.array([k * 1.5, 0.0, -40.0]), C, np.array([k * 1.5, 0, 0]),
                      math.nan) for k in range(5)]

    def motion(a, b):
        return np.zeros((3, 3))

    thr = gate_threshold(5.0, 3)
    assert agree(recs, thr, motion)
    t, p, P = combine(recs, motion)
    assert t == 4.0
    np.testing.assert_allclose(p, [6.0, 0.0, -40.0])
    np.testing.assert_allclose(P, C / 5)
    bad = recs[:4] + [recs[4]._replace(position=recs[4].position + [10.0, 0, 0])]
    assert not agree(bad, thr, motion)
    # the odometer's uncertainty widens the test
    assert agree(bad, thr, lambda a, b: np.eye(3) * 10.0)
