"""Tests of bathy_fix.core.ekf (TrnEkf): Jacobians, consistency (NEES), gating, delayed fixes,
bad input, learning of the heading bias and velocity scale."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import mahalanobis as scipy_mahalanobis
from scipy.stats import chi2

from bathy_fix.core.ekf import DIM_X, EkfConfig, State, TrnEkf, UpdateResult, gate_threshold
from bathy_fix.core.frames import quat_to_matrix

#: The states the kinematic simulator below models (it has neither heave nor a depth datum).
MODELLED = slice(State.X, State.HEAVE)
N_MODELLED = State.HEAVE - State.X


def cfg_kinematic(**kw) -> EkfConfig:
    """A filter whose model is the simulator's: the twist's heave is right (heave_sigma 0),
    the fixes are drawn from their full covariance (so it is fused as is, not bounded), and
    every fix is fused on its own merits (no confirmation band: nothing here holds a fix
    back for a second one, the runner does)."""
    return EkfConfig(**{"heave_sigma": 0.0, "confirm_gate_sigmas": math.inf,
                        "decouple_fix_vertical": False, **kw})

# --------------------------------------------------------------------------------------------
# a small kinematic simulator consistent with the filter's error model


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def lawnmower_yaw(t: np.ndarray, speed: float, leg: float, spacing: float) -> np.ndarray:
    """ENU yaw of a lawnmower: east leg, left U-turn, west leg, right U-turn, ..."""
    t_leg = leg / speed
    t_turn = math.pi * spacing / 2 / speed
    period = 2 * (t_leg + t_turn)
    tau = np.mod(t, period)
    yaw = np.zeros_like(t)
    a = tau < t_leg
    b = (tau >= t_leg) & (tau < t_leg + t_turn)
    c = (tau >= t_leg + t_turn) & (tau < 2 * t_leg + t_turn)
    d = tau >= 2 * t_leg + t_turn
    yaw[a] = 0.0
    yaw[b] = math.pi * (tau[b] - t_leg) / t_turn
    yaw[c] = math.pi
    yaw[d] = math.pi - math.pi * (tau[d] - 2 * t_leg - t_turn) / t_turn
    return yaw


@dataclass
class Run:
    t: np.ndarray          # (K,) INS sample times
    p: np.ndarray          # (K, 3) true positions at the sample times
    yaw: np.ndarray        # (K,) true yaw
    b: np.ndarray          # (K,) true heading bias
    s: np.ndarray          # (K,) true velocity scale error
    v_meas: np.ndarray     # (K, 3) measured body velocity
    q_ins: np.ndarray      # (K, 4) INS attitude
    v_body: np.ndarray     # (3,) true body velocity


def simulate(rng, cfg: EkfConfig, duration=300.0, dt=0.2, speed=1.5, b0=0.02, s0=0.015,
             leg=200.0, spacing=40.0) -> Run:
    """Truth and INS samples with the filter's model: velocity held over each interval."""
    t = np.arange(0.0, duration + 1e-9, dt)
    k = len(t)
    yaw = lawnmower_yaw(t, speed, leg, spacing)
    v_body = np.array([speed, 0.0, 0.0])
    b = b0 + np.concatenate([[0], np.cumsum(rng.normal(0, cfg.heading_bias_rw * math.sqrt(dt),
                                                       k - 1))])
    s = s0 + np.concatenate([[0], np.cumsum(rng.normal(0, cfg.velocity_scale_rw * math.sqrt(dt),
                                                       k - 1))])
    sig_h = cfg.velocity_noise_density / math.sqrt(dt)
    sig_v = cfg.vertical_velocity_noise_density / math.sqrt(dt)
    noise = rng.normal(0, 1, (k, 3)) * [sig_h, sig_h, sig_v]
    v_meas = (1 + s)[:, None] * v_body + noise
    q_ins = np.array([yaw_quat(y + bb) for y, bb in zip(yaw, b)])
    vel = np.column_stack([speed * np.cos(yaw), speed * np.sin(yaw), np.zeros(k)])
    p = np.zeros((k, 3))
    p[0] = [0.0, 0.0, -50.0]
    p[1:] = p[0] + np.cumsum(vel[:-1] * dt, axis=0)
    return Run(t, p, yaw, b, s, v_meas, q_ins, v_body)


def truth_at(run: Run, tf: float) -> np.ndarray:
    """True state (DIM_X,) at time tf (held velocity since the previous sample)."""
    k = int(np.searchsorted(run.t, tf, side="right") - 1)
    dtf = tf - run.t[k]
    vel = run.v_body[0] * np.array([math.cos(run.yaw[k]), math.sin(run.yaw[k]), 0.0])
    x = np.zeros(DIM_X)
    x[:3] = run.p[k] + dtf * vel
    x[State.HEADING_BIAS] = run.b[k]
    x[State.VEL_SCALE] = run.s[k]
    return x


def random_fix_cov(rng) -> np.ndarray:
    """CRLB-like fix covariance: horizontal ellipse 0.3-1.2 m 1-sigma, vertical 0.3 m."""
    a, c = rng.uniform(0.6, 1.2), rng.uniform(0.3, 0.8)
    th = rng.uniform(0, math.pi)
    Rm = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    C = np.zeros((3, 3))
    C[:2, :2] = Rm @ np.diag([a * a, c * c]) @ Rm.T
    C[2, 2] = 0.09
    return C


def init_filter(rng, run: Run, cfg: EkfConfig, pos_sigma=3.0) -> TrnEkf:
    """Filter initialised with an error drawn from its own initial covariance."""
    ekf = TrnEkf(cfg)
    P0 = ekf.default_covariance(np.diag([pos_sigma ** 2, pos_sigma ** 2, 1.0]))
    x0 = truth_at(run, 0.0) + rng.multivariate_normal(np.zeros(DIM_X), P0)
    ekf.initialize(0.0, x0[:3], P0, heading_bias=x0[State.HEADING_BIAS],
                   velocity_scale=x0[State.VEL_SCALE], heave=x0[State.HEAVE],
                   vertical_offset=x0[State.VERTICAL_OFFSET])
    return ekf


def nees(ekf: TrnEkf, xt: np.ndarray, idx=MODELLED) -> float:
    e = ekf.x - xt
    e[State.HEADING_BIAS] = (e[State.HEADING_BIAS] + math.pi) % (2 * math.pi) - math.pi
    e = e[idx]
    return float(e @ np.linalg.solve(ekf.P[idx, idx], e))


def run_filter(rng, run: Run, ekf: TrnEkf, fix_every=10.0, false_rate=0.0,
               fix_gap=None):
    """Feed INS samples and mid-interval fixes; returns per-fix records."""
    dt = run.t[1] - run.t[0]
    next_fix = fix_every
    rec = []
    for k, tk in enumerate(run.t):
        ekf.predict(tk, run.v_meas[k], run.q_ins[k])
        tf = tk + 0.5 * dt
        if tf >= next_fix and k + 1 < len(run.t):
            next_fix += fix_every
            if fix_gap is not None and fix_gap[0] <= tf < fix_gap[1]:
                continue
            xt = truth_at(run, tf)
            C = random_fix_cov(rng)
            z = rng.multivariate_normal(xt[:3], C)
            false = false_rate > 0 and rng.random() < false_rate
            if false:
                ang = rng.uniform(0, 2 * math.pi)
                z = z + 50.0 * np.array([math.cos(ang), math.sin(ang), 0.0])
            r = ekf.update_fix(tf, z, C)
            rec.append(dict(t=tf, res=r, false=false, err=ekf.position - xt[:3],
                            nees=nees(ekf, xt), nees_pos=nees(ekf, xt, slice(0, 3))))
    return rec


def assert_healthy(ekf: TrnEkf) -> None:
    P = ekf.P
    assert np.all(np.isfinite(ekf.x)) and np.all(np.isfinite(P))
    assert np.allclose(P, P.T, rtol=0, atol=1e-12 * max(1.0, np.abs(P).max()))
    assert np.linalg.eigvalsh(P).min() >= -1e-12 * max(1.0, np.abs(P).max())
    assert np.linalg.eigvalsh(P[MODELLED, MODELLED]).min() > 0


# --------------------------------------------------------------------------------------------
# configuration


@pytest.mark.parametrize("field,value", [
    ("velocity_noise_density", -1.0), ("heading_bias_rw", math.nan),
    ("fix_gate_sigmas", 0.0), ("depth_gate_sigmas", math.nan), ("min_fix_variance", 0.0),
    ("max_dt", 0.0), ("history_duration", -1.0), ("time_jump_tolerance", math.inf),
    ("gate_mode", "sqrt"), ("initial_velocity_scale_sigma", "x"), ("max_speed", 0.0),
])
def test_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        EkfConfig(**{field: value})


def test_config_defaults_and_gate_threshold():
    cfg = EkfConfig()
    assert cfg.fix_gate_sigmas == 5.0 and cfg.gate_mode == "chi2"
    assert gate_threshold(5.0, 1) == pytest.approx(25.0)
    assert gate_threshold(5.0, 3, "mahalanobis") == 25.0
    # same tail probability as a 1-D 5-sigma event
    assert chi2.sf(gate_threshold(5.0, 3), 3) == pytest.approx(5.733e-7, rel=1e-3)
    assert gate_threshold(math.inf, 3) == math.inf
    assert EkfConfig(fix_gate_sigmas=math.inf).fix_gate_sigmas == math.inf


def test_initialize_validation():
    ekf = TrnEkf()
    with pytest.raises(RuntimeError):
        ekf.predict(0.0, [1, 0, 0], [0, 0, 0, 1])
    assert ekf.update_fix(0.0, [0, 0, 0], np.eye(3)).reason == "not_initialized"
    with pytest.raises(ValueError, match="position"):
        ekf.initialize(0.0, [0, 0], np.eye(3))
    with pytest.raises(ValueError, match="covariance"):
        ekf.initialize(0.0, [0, 0, 0], np.eye(2))
    with pytest.raises(ValueError, match="covariance"):
        ekf.initialize(0.0, [0, 0, 0], -np.eye(3))
    with pytest.raises(ValueError, match="t must be finite"):
        ekf.initialize(math.nan, [0, 0, 0], np.eye(3))
    with pytest.raises(ValueError, match="config"):
        TrnEkf(config={"max_dt": 1})


# --------------------------------------------------------------------------------------------
# Jacobians and process noise


def test_F_jacobian_against_central_differences():
    rng = np.random.default_rng(1)
    ekf = TrnEkf()
    for _ in range(20):
        x = np.concatenate([rng.normal(0, 100, 3), [rng.uniform(-0.5, 0.5)],
                            [rng.uniform(-0.2, 0.2)], [rng.normal(0, 0.3)], [rng.normal(0, 3)]])
        u = rng.normal(0, 2, 3)
        dt = rng.uniform(0.01, 2.0)
        F, _ = ekf.transition(x, u, dt)
        Fn = np.zeros((DIM_X, DIM_X))
        for j in range(DIM_X):
            h = 1e-6 * max(1.0, abs(x[j]))
            xp, xm = x.copy(), x.copy()
            xp[j] += h
            xm[j] -= h
            Fn[:, j] = (ekf.motion_model(xp, u, dt) - ekf.motion_model(xm, u, dt)) / (2 * h)
        np.testing.assert_allclose(F, Fn, atol=1e-7)


def test_H_jacobians_against_central_differences():
    rng = np.random.default_rng(2)
    ekf = TrnEkf()
    x = rng.normal(0, 10, DIM_X)
    z, H, R, _ = ekf._build("fix", (np.array([1.0, 2.0, 3.0]), np.eye(3), False))
    _, Hd, _, _ = ekf._build("depth", (-50.0, 0.1))
    for Hm, hx in ((H, lambda x: x[:3]),
                   (Hd, lambda x: x[[State.Z]] + x[[State.VERTICAL_OFFSET]])):
        Hn = np.zeros_like(Hm)
        for j in range(DIM_X):
            xp, xm = x.copy(), x.copy()
            xp[j] += 1e-6
            xm[j] -= 1e-6
            Hn[:, j] = (hx(xp) - hx(xm)) / 2e-6
        np.testing.assert_allclose(Hm, Hn, atol=1e-8)
    # a fix with a NaN z component is a horizontal fix: two rows
    z2, H2, _, _ = ekf._build("fix", (np.array([1.0, 2.0, math.nan]), np.eye(3), False))
    assert H2.shape == (2, DIM_X) and np.array_equal(z2, [1.0, 2.0])


def test_process_noise_is_exact_under_splitting():
    """Propagating dt in one step or in sub-steps gives the same mean and covariance."""
    cfg = EkfConfig(velocity_noise_density=0.05, heading_bias_rw=1e-3, velocity_scale_rw=1e-3,
                    heave_sigma=0.3, heave_time_constant=7.0, vertical_offset_rw=0.01,
                    max_dt=100.0)
    ekf = TrnEkf(cfg)
    P0 = np.diag([4.0, 4.0, 1.0, 1e-3, 1e-4, 0.04, 4.0])
    init = dict(heading_bias=0.03, velocity_scale=0.02, heave=0.2, vertical_offset=1.5)
    ekf.initialize(0.0, [0, 0, -10], P0, **init)
    ekf.predict(0.0, [1.5, 0.2, 0.1], yaw_quat(0.7))
    ekf.predict(30.0, [1.5, 0.2, 0.1], yaw_quat(0.7))
    fine = TrnEkf(EkfConfig(**{**cfg.__dict__, "max_dt": 0.01}))
    fine.initialize(0.0, [0, 0, -10], P0, **init)
    fine.predict(0.0, [1.5, 0.2, 0.1], yaw_quat(0.7))
    fine.predict(30.0, [1.5, 0.2, 0.1], yaw_quat(0.7))
    np.testing.assert_allclose(ekf.x, fine.x, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(ekf.P, fine.P, rtol=1e-9, atol=1e-12)


def test_propagation_corrects_bias_and_scale():
    ekf = TrnEkf()
    ekf.initialize(0.0, [0, 0, 0], np.eye(3), heading_bias=0.1, velocity_scale=0.05)
    # INS says yaw 0.1 and 1.05 m/s: the true motion is 1 m/s east
    ekf.predict(0.0, [1.05, 0, 0], yaw_quat(0.1))
    ekf.predict(10.0, [1.05, 0, 0], yaw_quat(0.1))
    np.testing.assert_allclose(ekf.position, [10.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ekf.velocity, [1.0, 0.0, 0.0], atol=1e-12)


# --------------------------------------------------------------------------------------------
# update algebra


def test_update_matches_filterpy_and_scipy_mahalanobis():
    rng = np.random.default_rng(3)
    ekf = TrnEkf(EkfConfig(decouple_fix_vertical=False))
    ekf.initialize(0.0, [0, 0, -50], np.diag([4.0, 9.0, 1.0]))
    ekf.predict(0.0, [1.5, 0, 0], yaw_quat(0.3))
    ekf.predict(5.0, [1.5, 0, 0], yaw_quat(0.3))
    x0, P0 = ekf.x, ekf.P
    C = random_fix_cov(rng)
    z = x0[:3] + np.array([1.0, -2.0, 0.5])
    r = ekf.update_fix(5.0, z, C)
    assert r.accepted and r.dim == 3
    S = P0[:3, :3] + C
    assert r.mahalanobis == pytest.approx(scipy_mahalanobis(z, x0[:3], np.linalg.inv(S)))
    assert r.mahalanobis == pytest.approx(ekf._kf.kf.mahalanobis)   # filterpy 2's value
    # Joseph form by hand
    H = np.zeros((3, DIM_X))
    H[:, :3] = np.eye(3)
    K = P0 @ H.T @ np.linalg.inv(S)
    IKH = np.eye(DIM_X) - K @ H
    np.testing.assert_allclose(ekf.P, IKH @ P0 @ IKH.T + K @ C @ K.T, atol=1e-12)
    np.testing.assert_allclose(ekf.x, x0 + K @ (z - x0[:3]), atol=1e-12)


def test_depth_update():
    """A depth reads Z + VERTICAL_OFFSET: with the offset unknown (sigma_d) it moves Z by
    P_ZZ / (P_ZZ + P_dd + R) of the innovation and the offset by P_dd / (...)."""
    ekf = TrnEkf()
    ekf.initialize(0.0, [0, 0, -50], np.diag([4.0, 4.0, 1.0]))
    var_d = EkfConfig().initial_vertical_offset_sigma ** 2
    r = ekf.update_depth(0.0, -49.0, 0.1)
    assert r.accepted and r.dim == 1
    assert r.nis == pytest.approx(1.0 / (1 + var_d + 0.01))
    assert ekf.position[2] == pytest.approx(-50 + 1.0 / (1 + var_d + 0.01))
    assert ekf.vertical_offset == pytest.approx(var_d / (1 + var_d + 0.01))
    # Z + offset is now known to about the depth sigma: a depth 20 m away is outside the gate
    assert ekf.P[[State.Z, State.VERTICAL_OFFSET]][:, [State.Z, State.VERTICAL_OFFSET]].sum() \
        == pytest.approx(1 / (1 / (1 + var_d) + 1 / 0.01))
    assert ekf.update_depth(0.0, -30.0, 0.1).reason == "gate"
    assert ekf.update_depth(0.0, math.nan, 0.1).reason == "nonfinite"
    assert ekf.update_depth(0.0, -50.0, -1.0).reason == "non_psd"
    c = ekf.counts
    assert c["depth_accepted"] == 1 and c["depth_gate"] == 1 and c["depth_nonfinite"] == 1


@settings(max_examples=200, deadline=None)
@given(st.floats(0.01, 0.99), st.floats(-0.95, 0.95), st.floats(-0.95, 0.95),
       st.floats(-0.95, 0.95), st.floats(0.05, 3.0), st.floats(0.05, 3.0), st.floats(0.02, 1.0))
def test_decoupled_fix_covariance_bounds_the_full_one(w, r_xy, r_xz, r_yz, sx, sy, sz):
    """diag(C_xy / (1 - w), C_zz / w) - C is PSD for any correlation (covariance
    intersection); the filter builds exactly that R."""
    Rho = np.array([[1.0, r_xy, r_xz], [r_xy, 1.0, r_yz], [r_xz, r_yz, 1.0]])
    if np.linalg.eigvalsh(Rho).min() <= 1e-6:
        return
    s = np.array([sx, sy, sz])
    C = Rho * np.outer(s, s)
    ekf = TrnEkf(EkfConfig(fix_vertical_share=w, min_fix_variance=1e-6))
    _, H, R, _ = ekf._build("fix", (np.zeros(3), C, False))
    B = np.zeros((3, 3))
    B[:2, :2] = C[:2, :2] / (1 - w)
    B[2, 2] = C[2, 2] / w
    np.testing.assert_allclose(R, B, rtol=1e-9, atol=1e-12)
    assert np.linalg.eigvalsh(R - C).min() >= -1e-9 * np.abs(C).max()


# --------------------------------------------------------------------------------------------
# consistency


def test_nees_within_chi2_band_monte_carlo():
    """100 seeded runs x 300 s lawnmower, fixes every 10 s: NEES of the 5 modelled states.

    NEES is taken after each fix update.  Its average over the runs at each fix time must lie
    in the 95 % two-sided band chi2(n_runs * 5) / n_runs for most fix times, and so must the
    grand mean (errors are strongly correlated in time within a run, so the grand mean is
    compared with the same band, not with a band for n_runs * n_times samples).
    """
    cfg = cfg_kinematic()
    n_runs = 100
    all_nees, all_pos = [], []
    for i in range(n_runs):
        rng = np.random.default_rng(1000 + i)
        run = simulate(rng, cfg, duration=300.0, dt=0.5)
        ekf = init_filter(rng, run, cfg)
        rec = run_filter(rng, run, ekf)
        assert all(r["res"].accepted for r in rec)
        all_nees.append([r["nees"] for r in rec])
        all_pos.append([r["nees_pos"] for r in rec])
    nees_k = np.mean(all_nees, axis=0)            # average over runs, per fix time
    lo, hi = chi2.ppf([0.025, 0.975], n_runs * N_MODELLED) / n_runs
    mean = float(np.mean(nees_k))
    print(f"NEES dim5 mean {mean:.3f} band [{lo:.3f}, {hi:.3f}] "
          f"in-band {np.mean((nees_k > lo) & (nees_k < hi)):.2f}; "
          f"pos NEES {np.mean(all_pos):.3f}")
    assert lo < mean < hi
    assert np.mean((nees_k > lo) & (nees_k < hi)) >= 0.85
    lo3, hi3 = chi2.ppf([0.025, 0.975], n_runs * 3) / n_runs
    assert lo3 < float(np.mean(all_pos)) < hi3


# --------------------------------------------------------------------------------------------
# gating


def test_gating_rejects_false_fixes_and_track_stays_good():
    cfg = cfg_kinematic()
    rng = np.random.default_rng(7)
    run = simulate(rng, cfg, duration=1200.0)
    ekf = init_filter(rng, run, cfg)
    rec = run_filter(rng, run, ekf, fix_every=10.0, false_rate=0.1)
    false = [r for r in rec if r["false"]]
    true = [r for r in rec if not r["false"]]
    assert len(false) >= 8
    assert all(r["res"].reason == "gate" for r in false)
    assert sum(r["res"].accepted for r in true) >= len(true) - 1
    err = np.array([r["err"][:2] for r in rec[5:]])
    rmse = float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))
    print(f"false {len(false)} rejected, horizontal RMSE {rmse:.2f} m")
    assert rmse < 1.0
    c = ekf.counts
    assert c["fix_gate"] == sum(r["res"].reason == "gate" for r in rec)
    assert c["fix_accepted"] == sum(r["res"].accepted for r in rec)
    assert_healthy(ekf)


def test_without_gate_false_fixes_hurt():
    cfg = cfg_kinematic(fix_gate_sigmas=math.inf)
    rng = np.random.default_rng(7)
    run = simulate(rng, cfg, duration=1200.0)
    ekf = init_filter(rng, run, cfg)
    rec = run_filter(rng, run, ekf, fix_every=10.0, false_rate=0.1)
    err = np.array([r["err"][:2] for r in rec[5:]])
    assert float(np.sqrt(np.mean(np.sum(err ** 2, axis=1)))) > 3.0


# --------------------------------------------------------------------------------------------
# delayed measurements


def _feed(ekf, run, k0, k1):
    for k in range(k0, k1):
        ekf.predict(run.t[k], run.v_meas[k], run.q_ins[k])


def test_delayed_fix_equals_on_time_fix():
    cfg = cfg_kinematic()
    rng = np.random.default_rng(11)
    run = simulate(rng, cfg, duration=60.0, dt=0.1)
    fixes = []
    for tf in (10.05, 10.73, 20.02, 30.5):
        xt = truth_at(run, tf)
        C = random_fix_cov(rng)
        fixes.append((tf, rng.multivariate_normal(xt[:3], C), C))
    depth = (15.33, truth_at(run, 15.33)[2] + 0.05, 0.1)

    def make():
        r = np.random.default_rng(5)
        return init_filter(r, run, cfg)

    # on time: each measurement arrives right after the INS sample preceding its stamp
    a = make()
    events = sorted([("fix",) + f for f in fixes] + [("depth",) + depth], key=lambda e: e[1])
    k = 0
    res_a = []
    for kind, tm, *args in events:
        k1 = int(np.searchsorted(run.t, tm, side="right"))
        _feed(a, run, k, k1)
        k = k1
        res_a.append(a.update_fix(tm, *args) if kind == "fix" else a.update_depth(tm, *args))
    _feed(a, run, k, len(run.t))
    assert a.counts.get("replays", 0) == 0

    # delayed: each measurement arrives 0.9 s after its stamp (several INS samples later)
    b = make()
    k = 0
    res_b = []
    for kind, tm, *args in events:
        k1 = int(np.searchsorted(run.t, tm + 0.9, side="right"))
        _feed(b, run, k, k1)
        k = k1
        res_b.append(b.update_fix(tm, *args) if kind == "fix" else b.update_depth(tm, *args))
    _feed(b, run, k, len(run.t))
    assert b.counts["replays"] == len(events)
    assert [r.accepted for r in res_b] == [True] * len(events)
    for ra, rb in zip(res_a, res_b):
        assert ra.nis == pytest.approx(rb.nis, rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.P, a.P, rtol=0, atol=1e-9)
    assert a.counts == {k: v for k, v in b.counts.items() if k != "replays"}

    # stamped ahead of the INS: the fix arrives before the INS samples preceding its stamp
    c = make()
    _feed(c, run, 0, int(np.searchsorted(run.t, 10.05, side="right")) - 3)
    assert c.update_fix(*fixes[0]).accepted
    _feed(c, run, int(np.searchsorted(run.t, 10.05, side="right")) - 3, len(run.t))
    d = make()
    _feed(d, run, 0, int(np.searchsorted(run.t, 10.05, side="right")))
    assert d.update_fix(*fixes[0]).accepted
    _feed(d, run, int(np.searchsorted(run.t, 10.05, side="right")), len(run.t))
    np.testing.assert_allclose(c.x, d.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(c.P, d.P, rtol=0, atol=1e-9)


def test_too_old_and_future_fixes_rejected():
    cfg = cfg_kinematic(history_duration=2.0, max_extrapolation=1.0)
    rng = np.random.default_rng(12)
    run = simulate(rng, cfg, duration=30.0, dt=0.1)
    ekf = init_filter(rng, run, cfg)
    _feed(ekf, run, 0, len(run.t))
    C = np.eye(3)
    assert ekf.update_fix(run.t[-1] - 5.0, ekf.position, C).reason == "too_old"
    assert ekf.update_fix(run.t[-1] + 5.0, ekf.position, C).reason == "future"
    assert ekf.update_fix(run.t[-1] - 1.0, truth_at(run, run.t[-1] - 1.0)[:3], C).accepted
    assert ekf.counts["fix_too_old"] == 1 and ekf.counts["fix_future"] == 1


# --------------------------------------------------------------------------------------------
# bad input


def _running_filter(seed=13, duration=30.0):
    cfg = cfg_kinematic()
    rng = np.random.default_rng(seed)
    run = simulate(rng, cfg, duration=duration, dt=0.1)
    ekf = init_filter(rng, run, cfg)
    _feed(ekf, run, 0, len(run.t))
    return ekf, run, rng


def test_bad_fix_covariances_rejected():
    ekf, run, _ = _running_filter()
    t = run.t[-1]
    x0, P0 = ekf.x, ekf.P
    p = ekf.position
    bad = {
        "nonfinite": [np.full((3, 3), math.nan), np.eye(3) * [1, 1, 1] + np.diag([0, 0, 0])],
        "non_psd": [np.diag([1.0, -1.0, 1.0]), np.zeros((3, 3)),
                    np.array([[1.0, 2.0, 0], [2.0, 1.0, 0], [0, 0, 1]])],
    }
    C = np.eye(3)
    C[0, 1] = math.inf
    bad["nonfinite"][1] = C
    for reason, covs in bad.items():
        for C in covs:
            r = ekf.update_fix(t, p, C)
            assert not r.accepted and r.reason == reason, (C, r)
    assert ekf.update_fix(t, [math.nan] * 3, np.eye(3)).reason == "nonfinite"
    np.testing.assert_array_equal(ekf.x, x0)
    np.testing.assert_array_equal(ekf.P, P0)
    # tiny / slightly negative (rounding) eigenvalues are floored, asymmetry symmetrised
    C = np.diag([1e-12, -1e-15, 0.5])
    C[0, 2] = 1e-10
    r = ekf.update_fix(t, p, C)
    assert r.accepted
    assert_healthy(ekf)
    floor = ekf.config.min_fix_variance
    assert 0.5 * floor < ekf.P[0, 0] < floor
    with pytest.raises(ValueError, match="covariance"):
        ekf.update_fix(t, p, np.eye(2))
    with pytest.raises(ValueError, match="position"):
        ekf.update_fix(t, p[:2], np.eye(3))


def test_out_of_order_ins_ignored_and_counted():
    ekf, run, _ = _running_filter()
    x0, P0 = ekf.x, ekf.P
    ekf.predict(run.t[-1] - 0.5, [10.0, 0, 0], yaw_quat(1.0))
    ekf.predict(run.t[-1], [10.0, 0, 0], yaw_quat(1.0))           # duplicate stamp
    np.testing.assert_array_equal(ekf.x, x0)
    np.testing.assert_array_equal(ekf.P, P0)
    assert ekf.counts["ins_out_of_order"] == 2


def test_invalid_ins_samples_ignored():
    ekf, run, _ = _running_filter()
    t = run.t[-1]
    ekf.predict(t + 0.1, [math.nan, 0, 0], yaw_quat(0.0))
    ekf.predict(t + 0.2, [1.0, 0, 0], [0, 0, 0, 0])
    ekf.predict(t + 0.3, [1.0, 0, 0], [math.inf, 0, 0, 1])
    ekf.predict(t + 0.35, [1e10, 0, 0], yaw_quat(0.0))
    assert ekf.counts["ins_invalid"] == 4
    with pytest.raises(ValueError, match="velocity_body"):
        ekf.predict(t + 0.4, [1.0, 0], yaw_quat(0.0))
    with pytest.raises(ValueError, match="attitude_q"):
        ekf.predict(t + 0.4, [1.0, 0, 0], [0, 0, 1])
    with pytest.raises(ValueError, match="t must be finite"):
        ekf.predict(math.nan, [1.0, 0, 0], yaw_quat(0.0))
    assert_healthy(ekf)


def test_time_jump_backwards_resets_clock_keeps_state():
    ekf, run, rng = _running_filter()
    x0, P0 = ekf.x, ekf.P
    ekf.predict(3.0, run.v_meas[-1], run.q_ins[-1])       # clock went back 27 s
    assert ekf.counts["time_jumps"] == 1
    assert ekf.time == 3.0
    np.testing.assert_array_equal(ekf.x, x0)
    np.testing.assert_array_equal(ekf.P, P0)
    ekf.predict(3.1, run.v_meas[-1], run.q_ins[-1])
    assert ekf.update_fix(3.1, ekf.position, np.eye(3)).accepted
    assert ekf.update_fix(2.0, ekf.position, np.eye(3)).reason == "too_old"
    assert_healthy(ekf)


def test_long_gap_no_divergence():
    ekf, run, rng = _running_filter()
    t = run.t[-1]
    sig0 = math.sqrt(ekf.P[0, 0])
    ekf.predict(t + 600.0, run.v_meas[-1], run.q_ins[-1])      # 10-minute INS gap
    assert ekf.counts["ins_gaps"] == 1
    assert_healthy(ekf)
    assert math.sqrt(ekf.P[0, 0]) > sig0
    ekf.predict(t + 1e7, run.v_meas[-1], run.q_ins[-1])        # absurd gap: bounded work
    assert_healthy(ekf)
    # P grew with the gap: a fix 200 m from the prediction is accepted and pulls the state
    target = ekf.position + [200.0, -150.0, 20.0]
    r = ekf.update_fix(t + 1e7, target, np.eye(3))
    assert r.accepted
    assert np.linalg.norm(ekf.position - target) < 1.0
    assert_healthy(ekf)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(
    st.sampled_from(["ins", "fix", "depth"]),
    st.floats(-3.0, 3.0),                       # time offset from the current time
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=12,
             max_size=12)), min_size=1, max_size=30))
def test_property_garbage_never_breaks_the_filter(ops):
    ekf = TrnEkf()
    ekf.initialize(0.0, [0, 0, -50], np.diag([4.0, 4.0, 1.0]))
    ekf.predict(0.0, [1.0, 0, 0], yaw_quat(0.0))
    for kind, dt, vals in ops:
        v = np.array(vals, dtype=float)
        t = ekf.time + dt
        if kind == "ins":
            ekf.predict(t, v[:3], v[3:7])
        elif kind == "fix":
            r = ekf.update_fix(t, v[:3], v[3:12].reshape(3, 3))
            assert isinstance(r, UpdateResult)
        else:
            ekf.update_depth(t, v[0], v[1])
        assert_healthy(ekf)


# --------------------------------------------------------------------------------------------
# learning the error sources


def test_learns_heading_bias_and_scale_and_dead_reckoning_improves():
    cfg = cfg_kinematic()
    rng = np.random.default_rng(21)
    b0, s0 = 0.03, 0.02
    run = simulate(rng, cfg, duration=1800.0, b0=b0, s0=s0, leg=300.0)
    ekf = TrnEkf(cfg)
    ekf.initialize(0.0, run.p[0] + [2.0, -2.0, 0.5], np.diag([9.0, 9.0, 1.0]))
    gap = (1200.0, 1800.0)
    rec = run_filter(rng, run, ekf, fix_every=10.0, fix_gap=gap)
    assert all(r["res"].accepted for r in rec)
    # estimates at the start of the gap (the filter freezes b, s without fixes)
    b_err = abs(ekf.heading_bias - run.b[-1])
    s_err = abs(ekf.velocity_scale - run.s[-1])
    print(f"bias {ekf.heading_bias:.5f} (true {run.b[-1]:.5f}, +/-"
          f"{math.sqrt(ekf.P[3, 3]):.5f}), scale {ekf.velocity_scale:.5f} "
          f"(true {run.s[-1]:.5f}, +/-{math.sqrt(ekf.P[4, 4]):.5f})")
    assert b_err < 0.1 * b0 and b_err < 3 * math.sqrt(ekf.P[3, 3])
    assert s_err < 0.2 * s0 and s_err < 3 * math.sqrt(ekf.P[4, 4])
    # dead reckoning over the 600 s gap: EKF drift vs raw INS drift from the same start
    k0 = int(np.searchsorted(run.t, gap[0]))
    ekf_drift = np.linalg.norm(ekf.position[:2] - run.p[-1, :2])
    ins = run.p[k0].copy()
    for k in range(k0, len(run.t) - 1):
        ins += (run.t[k + 1] - run.t[k]) * (quat_to_matrix(run.q_ins[k]) @ run.v_meas[k])
    ins_drift = np.linalg.norm(ins[:2] - run.p[-1, :2])
    print(f"600 s without fixes: EKF drift {ekf_drift:.2f} m, INS drift {ins_drift:.2f} m")
    assert ekf_drift < 0.25 * ins_drift


# --------------------------------------------------------------------------------------------
# outputs


def test_pose_covariance_and_corrected_attitude():
    ekf = TrnEkf()
    ekf.initialize(0.0, [0, 0, 0], np.diag([1.0, 2.0, 3.0]), heading_bias=0.2)
    q = ekf.corrected_attitude(yaw_quat(0.5))
    np.testing.assert_allclose(q, yaw_quat(0.3), atol=1e-12)
    A = np.diag([1e-4, 1e-4, 4e-4])
    C = ekf.pose_covariance(A)
    assert C.shape == (6, 6)
    np.testing.assert_allclose(C[:3, :3], np.diag([1.0, 2.0, 3.0]))
    assert C[5, 5] == pytest.approx(4e-4 + EkfConfig().initial_heading_bias_sigma ** 2)
    assert np.allclose(C, C.T) and np.linalg.eigvalsh(C).min() >= 0
    with pytest.raises(ValueError, match="attitude_covariance"):
        ekf.pose_covariance(np.eye(2))


def test_core_ekf_does_not_import_ros():
    code = ("import sys, bathy_fix.core.ekf; "
            "sys.exit(any(m.split('.')[0] in ('rclpy', 'rosbags') or m.endswith('_msgs') "
            "for m in sys.modules))")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
