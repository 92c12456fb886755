"""Tests of bathy_fix.core.window: window fixes over the INS track and their correlated bound.

Pings use the paper's cone (bathy_fix.core.montecarlo) and a 4-beam Janus DVL over a rough
synthetic map; every random draw is seeded.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bathy_fix.core import frames, terrain
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.core.estimator import (FixConfig, correlated_information, crlb, crlb_correlated,
                                      estimate_fix, fisher_information, ping_from_beams,
                                      window_covariance)
from bathy_fix.core.montecarlo import model_ping
from bathy_fix.core.sensors import janus_beams
from bathy_fix.core.window import (RANDOM_WALK_GROUPS, MotionModel, WindowPing,
                                   estimate_window_fix, independent_sigmas, motion_mixing,
                                   stack_window)

ALTITUDE = 20.0


@pytest.fixture(scope="module")
def rough_map():
    t = terrain.rough(seed=3, relief_m=2.0)
    return BathymetryMap.from_grid(t.x, t.y, t.z)


def _truth(m, x, y):
    return np.array([x, y, float(m.elevation(x, y)) + ALTITUDE])


def _dvl_ping(m, truth, stamp, rng, cv=0.01):
    q = frames.quat_from_hpr(math.radians(90.0), 0.0, 0.0)
    mount = dict(mount_xyz=[0.0, 0.0, 0.0], mount_rotation=np.eye(3), attitude_q=q, eta=0.0)
    beams = janus_beams(30.0)
    rays = ping_from_beams(beams, np.ones(4), **mount)
    r = m.raycast(truth + rays.offsets, rays.directions).t
    if rng is not None:
        r = r * (1.0 + cv * rng.standard_normal(4))
    return ping_from_beams(beams, r, range_cv=cv, stamp=stamp, **mount)


def _track(m, n, rng, dt=0.5, speed=1.5, start=(150.0, 250.0)):
    """n DVL pings eastwards; INS positions exact up to a constant offset."""
    out, truth = [], None
    for k in range(n):
        xy = np.asarray(start) + [speed * dt * k, 0.0]
        truth = _truth(m, *xy)
        out.append(WindowPing(_dvl_ping(m, truth, dt * k, rng), truth + [4.0, -3.0, 0.0]))
    return out, truth


# ----------------------------------------------------------------------------- one ping
def test_window_of_one_ping_is_the_ping_fix(rough_map):
    rng = np.random.default_rng(5)
    truth = _truth(rough_map, 250.0, 250.0)
    ping = model_ping(rough_map, truth, rng, heading=0.7)[0]
    prior = truth + [6.0, -4.0, 0.0]
    cfg = FixConfig(max_horizontal_sigma=3.0)
    w = stack_window(rough_map, [WindowPing(ping, prior)], MotionModel(), prior, cfg)
    a = estimate_fix(rough_map, ping, prior, np.eye(2) * 64.0, cfg)
    b = estimate_window_fix(rough_map, w, prior, np.eye(2) * 64.0, cfg)
    assert w.n_pings == 1 and w.ping is ping
    assert a.status == b.status
    np.testing.assert_array_equal(a.position, b.position)
    np.testing.assert_array_equal(a.covariance, b.covariance)
    assert a.message == b.message


# ----------------------------------------------------------------------------- the bound
def test_identical_pings_exact_motion_bound_shrinks_as_one_over_sqrt_n(rough_map):
    rng = np.random.default_rng(2)
    truth = _truth(rough_map, 250.0, 250.0)
    ping = model_ping(rough_map, truth, rng, heading=0.3)[0]
    c1 = crlb(rough_map, ping, truth)
    exact = MotionModel(0.0, 0.0, 0.0)
    for n in (2, 4, 16):
        w = stack_window(rough_map, [WindowPing(_restamp(ping, k), truth) for k in range(n)],
                         exact, truth)
        cn = crlb_correlated(rough_map, w.measured, truth, w.mixing, w.group)
        np.testing.assert_allclose(np.sqrt(np.diag(cn)), np.sqrt(np.diag(c1)) / math.sqrt(n),
                                   rtol=1e-7)  # J^-1 regularised by 1e-8 m^-2


def _restamp(ping, k):
    from dataclasses import replace
    return replace(ping, stamp=float(k))


def test_correlated_information_equals_dense_covariance(rough_map):
    """Woodbury form against G^T (D + H S H^T)^-1 G built densely."""
    rng = np.random.default_rng(7)
    pings, truth = _track(rough_map, 12, rng)
    model = MotionModel(drift_fraction=0.02, random_walk=0.05, z_sigma=0.1)
    w = stack_window(rough_map, pings, model, truth)
    J = correlated_information(rough_map, w.measured, truth, w.mixing, w.group,
                               independent=w.independent)
    h = rough_map.raycast(truth + w.measured.offsets, w.measured.directions)
    ok = np.isfinite(h.t) & (h.cos_incidence >= FixConfig.min_cos_incidence) & w.measured.valid
    G = h.jacobian[ok]
    sig = w.measured.sigmas_at(np.where(ok, h.t, np.nan))[ok]
    # the shared errors' full 3K x 3K covariance, H placing each ray's gradient; each ping's
    # own z noise ray by ray in D
    K = w.n_pings
    S = np.einsum("jir,klr->jikl", w.mixing, w.mixing).reshape(3 * K, 3 * K)
    H = np.zeros((G.shape[0], 3 * K))
    for i, k in enumerate(w.group[ok]):
        H[i, 3 * k:3 * k + 3] = G[i]
    own = np.sum((G * w.independent[w.group[ok]]) ** 2, axis=1)
    C = np.diag(sig**2 + own) + H @ S @ H.T
    J_dense = G.T @ np.linalg.solve(C, G)
    np.testing.assert_allclose(J, J_dense, rtol=1e-8, atol=1e-10 * np.abs(J_dense).max())
    J0 = fisher_information(rough_map, w.measured, truth)
    assert np.all(np.linalg.eigvalsh(J0 - J) > -1e-9 * np.abs(J0).max())  # motion costs info


def test_window_covariance_is_the_fit_s_sandwich_and_above_the_bound(rough_map):
    """A^-1 G^T W C W G A^-1 with the fit's weights W and the ranges' covariance C, built
    densely; >= the correlated CRLB; = crlb / N for identical pings with exact motion."""
    rng = np.random.default_rng(8)
    pings, truth = _track(rough_map, 12, rng)
    w = stack_window(rough_map, pings, MotionModel(0.02, 0.05, 0.1), truth)
    cov = window_covariance(rough_map, w.ping, w.measured, truth, w.mixing, w.group,
                            independent=w.independent)
    h = rough_map.raycast(truth + w.measured.offsets, w.measured.directions)
    ok = np.isfinite(h.t) & (h.cos_incidence >= FixConfig.min_cos_incidence) & w.measured.valid
    G = h.jacobian[ok]
    t = np.where(ok, h.t, np.nan)
    W = np.diag(1.0 / w.ping.sigmas_at(t)[ok] ** 2)
    own = np.sum((G * w.independent[w.group[ok]]) ** 2, axis=1)
    Hm = np.einsum("mi,mir->mr", G, w.mixing[w.group[ok]])
    C = np.diag(w.measured.sigmas_at(t)[ok] ** 2 + own) + Hm @ Hm.T
    Ai = np.linalg.inv(G.T @ W @ G)
    np.testing.assert_allclose(cov, Ai @ G.T @ W @ C @ W @ G @ Ai, rtol=1e-6)
    bound = crlb_correlated(rough_map, w.measured, truth, w.mixing, w.group,
                            independent=w.independent)
    assert np.linalg.eigvalsh(cov - bound).min() > -1e-9 * np.abs(cov).max()
    ping = model_ping(rough_map, truth, rng, heading=0.3)[0]
    same = stack_window(rough_map, [WindowPing(_restamp(ping, k), truth) for k in range(4)],
                        MotionModel(0.0, 0.0, 0.0), truth)
    np.testing.assert_allclose(
        window_covariance(rough_map, same.ping, same.measured, truth, same.mixing, same.group),
        crlb(rough_map, ping, truth) / 4, rtol=1e-6)


def test_independent_ping_errors_widen_the_bound_as_derived(rough_map):
    """Each earlier ping offset by its own N(0, s^2 I): J = A_N + sum_k (A_k^-1 + s^2 I)^-1."""
    rng = np.random.default_rng(3)
    truth = _truth(rough_map, 250.0, 250.0)
    pings = [_restamp(model_ping(rough_map, truth, rng, heading=0.4 * k)[0], k)
             for k in range(4)]
    s = 0.7
    K = len(pings)
    mixing = np.zeros((K, 3, 3 * (K - 1)))
    for k in range(K - 1):
        mixing[k, :, 3 * k:3 * k + 3] = s * np.eye(3)
    w = stack_window(rough_map, [WindowPing(p, truth) for p in pings], MotionModel(0, 0, 0),
                     truth)
    J = correlated_information(rough_map, w.measured, truth, mixing, w.group)
    A = [fisher_information(rough_map, p, truth) for p in pings]
    expected = A[-1] + sum(np.linalg.inv(np.linalg.inv(a) + s**2 * np.eye(3)) for a in A[:-1])
    np.testing.assert_allclose(J, expected, rtol=1e-7)
    no_motion = sum(A)
    assert np.trace(np.linalg.inv(J)) > np.trace(np.linalg.inv(no_motion))


def test_motion_mixing_covariance_is_the_stated_model():
    t = np.array([0.0, 1.0, 3.0, 4.0])
    d = np.array([[-6.0, 0.0, 0.5], [-4.5, 0.5, 0.2], [-1.5, 0.0, 0.0], [0.0, 0.0, 0.0]])
    m = MotionModel(drift_fraction=0.01, random_walk=0.1, z_sigma=0.05)
    L = motion_mixing(t, d, m)
    S = np.einsum("jir,klr->jkil", L, L)               # (K, K, 3, 3) Cov(e_j, e_k)
    S[np.arange(4), np.arange(4)] += np.einsum("ki,ij->kij", independent_sigmas(4, m)**2,
                                               np.eye(3))
    for j in range(3):
        for k in range(3):
            dj, dk = d[j, :2], d[k, :2]
            sysm = m.drift_fraction**2 * (np.outer(dj, dk) + np.outer(_rot(dj), _rot(dk)))
            rw = m.random_walk**2 * (t[-1] - max(t[j], t[k])) * np.eye(2)
            np.testing.assert_allclose(S[j, k, :2, :2], sysm + rw, atol=1e-15)
            zz = m.z_sigma**2 * ((j == k) + 1.0)
            assert S[j, k, 2, 2] == pytest.approx(zz)
    np.testing.assert_array_equal(L[-1], 0.0)
    # straight track: systematic sigma per axis = drift_fraction * distance
    assert math.sqrt(S[0, 0, 0, 0] - m.random_walk**2 * 4.0) == pytest.approx(0.06)


def test_random_walk_groups_are_exact_at_the_group_ends_and_conservative_within():
    K = 3 * RANDOM_WALK_GROUPS + 1
    t = np.cumsum(np.full(K, 0.5)) - 0.5
    m = MotionModel(drift_fraction=0.0, random_walk=0.2, z_sigma=0.0)
    L = motion_mixing(t, np.zeros((K, 3)), m)
    assert L.shape[2] == 3 + 2 * RANDOM_WALK_GROUPS
    var = np.einsum("kr,kr->k", L[:, 0], L[:, 0])
    exact = m.random_walk**2 * (t[-1] - t)
    assert np.all(var >= exact - 1e-12)
    np.testing.assert_allclose(var[::3], exact[::3], atol=1e-12)   # group ends
    assert np.all(var <= exact + m.random_walk**2 * 1.5 + 1e-12)   # within one group

def _rot(v):
    return np.array([-v[1], v[0]])


# ----------------------------------------------------------------------------- fixes
def test_dvl_window_fixes_where_one_ping_cannot(rough_map):
    rng = np.random.default_rng(11)
    pings, truth = _track(rough_map, 40, rng)
    cfg = FixConfig(min_beams=4)
    prior = pings[-1].ins_position + [3.0, 2.0, 0.0]
    one = estimate_fix(rough_map, pings[-1].ping, prior, np.eye(2) * 25.0, cfg)
    assert not one.ok
    w = stack_window(rough_map, pings, MotionModel(), prior, cfg)
    fix = estimate_window_fix(rough_map, w, prior, np.eye(2) * 25.0, cfg)
    assert fix.ok, fix.message
    err = fix.position - truth
    assert float(err[:2] @ np.linalg.solve(fix.covariance[:2, :2], err[:2])) < 13.8  # 99.9 %
    assert np.hypot(*err[:2]) < 1.0
    assert "window covariance" in fix.message


def test_motion_uncertainty_inflates_earlier_rays_only(rough_map):
    rng = np.random.default_rng(4)
    pings, truth = _track(rough_map, 5, rng)
    w = stack_window(rough_map, pings, MotionModel(drift_fraction=0.05), truth)
    last = w.group == 4
    np.testing.assert_array_equal(w.ping.sigmas[last], w.measured.sigmas[last])
    assert np.all(w.ping.sigmas[~last] > w.measured.sigmas[~last])
    assert np.all(np.diff(w.motion_sigma()) < 0)           # grows back along the window
    np.testing.assert_allclose(w.ping.offsets[w.group == 0] - w.measured.offsets[w.group == 0],
                               0.0)
    np.testing.assert_allclose(w.measured.offsets[0] - pings[0].ping.offsets[0],
                               pings[0].ins_position - pings[-1].ins_position)


# ----------------------------------------------------------------------------- bad input
def test_bad_input_is_named(rough_map):
    rng = np.random.default_rng(0)
    pings, truth = _track(rough_map, 3, rng)
    with pytest.raises(ValueError, match="at least one ping"):
        stack_window(rough_map, [], MotionModel(), truth)
    with pytest.raises(ValueError, match="drift_fraction"):
        MotionModel(drift_fraction=-1.0)
    with pytest.raises(ValueError, match="ascending"):
        motion_mixing([0.0, 0.0], np.zeros((2, 3)), MotionModel())
    with pytest.raises(ValueError, match="ins_position"):
        WindowPing(pings[0].ping, [np.nan, 0.0, 0.0])
    w = stack_window(rough_map, pings, MotionModel(), truth)
    with pytest.raises(ValueError, match="mixing"):
        correlated_information(rough_map, w.measured, truth, np.zeros((3, 2)), w.group)
    with pytest.raises(ValueError, match="group"):
        correlated_information(rough_map, w.measured, truth, w.mixing, w.group + 5)
