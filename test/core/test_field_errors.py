"""Per-cell map uncertainty and the range scale (issue 20, design §3.7-3.8).

* a per-node uncertainty enters each ray's sigma at its hit, in the likelihood, the bound
  and the fix: exactly the uniform ``map_sigma``'s result when the grid is uniform, and the
  bilinear value at each hit (floored at ``map_sigma``) otherwise;
* the range scale ``k`` (sound-speed error): its 4 x 4 information against central finite
  differences of ``k t(p)``, its maximum against finite differences of L, a noise-free
  ping recovered exactly, and the fix's covariance the (x, y, z) block of the 4-D bound.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from bathy_fix.core import terrain
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.core.estimator import SONAR, FixConfig, crlb, estimate_fix, fisher_information
from bathy_fix.core.estimator import scale as _scale
from bathy_fix.core.estimator.problem import _Problem
from bathy_fix.core.montecarlo import model_ping
from bathy_fix.errors import MapError

ALTITUDE = 20.0


@pytest.fixture(scope="module")
def rough_map():
    t = terrain.rough(seed=3, relief_m=2.0)
    return BathymetryMap.from_grid(t.x, t.y, t.z)


def _truth(m: BathymetryMap, x: float = 250.0, y: float = 240.0) -> np.ndarray:
    return np.array([x, y, float(m.elevation(x, y)) + ALTITUDE])


def _uncertainty(m: BathymetryMap) -> np.ndarray:
    """A smooth, strongly varying per-node sigma (0.05 .. 1.25 m)."""
    X, Y = np.meshgrid(m.x, m.y)
    return 0.65 + 0.6 * np.sin(X / 37.0) * np.cos(Y / 23.0)


# ----------------------------------------------------------------------- per-cell sigma
def test_uniform_uncertainty_is_the_uniform_map_sigma(rough_map):
    """A grid of 0.35 m everywhere (floor 0.2) gives the bound and the fix of map_sigma 0.35."""
    rng = np.random.default_rng(5)
    truth = _truth(rough_map)
    ping, _ = model_ping(rough_map, truth, rng)
    percell = rough_map.with_uncertainty(np.full(rough_map.shape, 0.35))
    for noise in ("gaussian", "laplace"):
        a = fisher_information(percell, ping, truth, noise=noise, map_sigma=0.2)
        b = fisher_information(rough_map, ping, truth, noise=noise, map_sigma=0.35)
        np.testing.assert_allclose(a, b, rtol=1e-12)
    start = truth + [1.0, -1.0, 0.2]
    fa = estimate_fix(percell, ping, start, config=FixConfig(map_sigma=0.2))
    fb = estimate_fix(rough_map, ping, start, config=FixConfig(map_sigma=0.35))
    assert fa.ok and fb.ok, (fa.message, fb.message)
    np.testing.assert_allclose(fa.position, fb.position, atol=1e-8)
    np.testing.assert_allclose(fa.covariance, fb.covariance, rtol=1e-9)
    np.testing.assert_allclose(fa.residuals, fb.residuals, rtol=1e-9)
    # the judgement's fit test takes the per-cell sigmas too
    assert fa.fit_statistic == pytest.approx(fb.fit_statistic, rel=1e-9)
    assert fa.fit_pvalue == pytest.approx(fb.fit_pvalue, rel=1e-6)


def test_per_cell_sigma_enters_the_bound_at_each_hit(rough_map):
    """J = sum w_i g_i g_i^T with sigma_i^2 = sonar(t_i)^2 + max(u(hit_i), floor)^2, u the
    bilinear interpolant of the nodes (scipy), and the fix's covariance is that bound."""
    rng = np.random.default_rng(6)
    truth = _truth(rough_map)
    u = _uncertainty(rough_map)
    m = rough_map.with_uncertainty(u)
    ping, _ = model_ping(m, truth, rng)
    floor = 0.5
    h = m.raycast(truth + ping.offsets, ping.directions)
    ok = np.isfinite(h.t) & (h.cos_incidence >= FixConfig.min_cos_incidence)
    interp = RegularGridInterpolator((m.y, m.x), u, method="linear")
    uh = interp(np.column_stack([h.points[ok, 1], h.points[ok, 0]]))
    assert uh.min() < floor < uh.max()  # the floor is exercised
    sig2 = ping.sigmas_at(h.t)[ok] ** 2 + np.maximum(uh, floor) ** 2
    J = (h.jacobian[ok] / sig2[:, None]).T @ h.jacobian[ok]
    np.testing.assert_allclose(fisher_information(m, ping, truth, map_sigma=floor), J,
                               rtol=1e-10)
    # differs from the uniform map_sigma's bound: the grid does enter
    assert not np.allclose(J, fisher_information(rough_map, ping, truth, map_sigma=floor),
                           rtol=1e-2)
    fix = estimate_fix(m, ping, truth + [1.0, 0.5, 0.1], config=FixConfig(map_sigma=floor))
    assert fix.ok, fix.message
    np.testing.assert_allclose(fix.covariance, crlb(m, ping, fix.position, rays=fix.used,
                                                    map_sigma=floor), rtol=1e-9)


def test_bad_uncertainty_cells_are_holes_zero_is_floored(rough_map):
    u = np.full(rough_map.shape, 0.5)
    u[10, 10], u[20, 30], u[40, 40] = np.nan, -1.0, 0.0
    m = rough_map.with_uncertainty(u)
    assert np.isnan(m.z[10, 10]) and np.isnan(m.z[20, 30])  # NaN and negative: holes
    assert np.isfinite(m.z[40, 40])  # zero: a node, its sigma floored where used
    var = m.map_variance(m.x[40], m.y[40], 0.2)
    assert float(var) == pytest.approx(0.2**2)
    assert float(m.map_variance(m.x[5], m.y[5], 0.2)) == pytest.approx(0.25)
    assert rough_map.uncertainty is None and np.isfinite(rough_map.z[10, 10])  # unchanged
    with pytest.raises(MapError, match="map uncertainty must have the map's shape"):
        rough_map.with_uncertainty(np.ones((3, 3)), source="u.tif")


# ----------------------------------------------------------------------- range scale
def _scaled_ping(m, truth, k, rng=None, heading=0.3):
    if rng is None:
        ping, _ = model_ping(m, truth, None, heading=heading, noise_free=True)
    else:
        ping, _ = model_ping(m, truth, rng, heading=heading)
    r = ping.ranges.copy()
    r[ping.kinds == SONAR] *= k
    return replace(ping, ranges=r)


def test_scaled_information_against_finite_differences(rough_map):
    """J4 = sum w_i g_i g_i^T, g_i = d(k_i t_i)/d(x, y, z, k) by central differences of the
    ray caster (k_i = k on sonar rays, 1 on the DVL), sigmas at the ranges k_i t_i."""
    truth = _truth(rough_map)
    k = 1.013
    ping = _scaled_ping(rough_map, truth, k, np.random.default_rng(8))
    sonar = (ping.kinds == SONAR).astype(float)

    def pred(p, kk):
        t = rough_map.raycast(p + ping.offsets, ping.directions).t
        return t * (1.0 + (kk - 1.0) * sonar)

    h = 1e-4
    G = np.zeros((ping.n_rays, 4))
    for j in range(3):
        dp = np.zeros(3)
        dp[j] = h
        G[:, j] = (pred(truth + dp, k) - pred(truth - dp, k)) / (2 * h)
    G[:, 3] = (pred(truth, k + h) - pred(truth, k - h)) / (2 * h)
    t = rough_map.raycast(truth + ping.offsets, ping.directions)
    ok = np.isfinite(t.t) & (t.cos_incidence >= FixConfig.min_cos_incidence)
    sig2 = ping.sigmas_at(pred(truth, k))[ok] ** 2 + 0.2**2
    J_fd = (G[ok] / sig2[:, None]).T @ G[ok]
    J = fisher_information(rough_map, ping, truth, map_sigma=0.2, range_scale=k)
    assert J.shape == (4, 4)
    np.testing.assert_allclose(J, J_fd, rtol=1e-5, atol=1e-8 * np.abs(J).max())
    # at k = 1 its position block is the 3-D information
    np.testing.assert_allclose(
        fisher_information(rough_map, ping, truth, map_sigma=0.2, range_scale=1.0)[:3, :3],
        fisher_information(rough_map, ping, truth, map_sigma=0.2), rtol=1e-12)
    C4 = crlb(rough_map, ping, truth, map_sigma=0.2, range_scale=k)
    C3 = crlb(rough_map, ping, truth, map_sigma=0.2)
    assert np.all(np.diag(C4)[:3] >= np.diag(C3) * (1 - 1e-9))  # the unknown k costs
    with pytest.raises(ValueError, match="range_scale"):
        fisher_information(rough_map, ping, truth, range_scale=0.0)


def test_noise_free_scaled_ping_recovers_truth_and_scale(rough_map):
    truth = _truth(rough_map)
    ping = _scaled_ping(rough_map, truth, 1.01)
    cfg = FixConfig(map_sigma=0.0)
    plain = estimate_fix(rough_map, ping, truth + [1.0, -1.0, 0.2], config=cfg)
    fix = estimate_fix(rough_map, ping, truth + [1.0, -1.0, 0.2],
                       config=replace(cfg, estimate_range_scale=True))
    assert fix.ok, fix.message
    np.testing.assert_allclose(fix.position, truth, atol=1e-6)
    assert fix.range_scale == pytest.approx(1.01, abs=1e-9)
    # predicted as the sonar measures them (k t on sonar rays): the noise-free ranges
    np.testing.assert_allclose(fix.predicted[fix.used], ping.ranges[fix.used], rtol=1e-9)
    np.testing.assert_allclose(fix.residuals[fix.used], 0.0, atol=1e-6)
    assert 0 < fix.range_scale_sigma < 0.05
    assert np.linalg.norm(plain.position - truth) > 0.1  # the bias the scale removes
    assert plain.range_scale == 1.0 and np.isnan(plain.range_scale_sigma)
    C4 = crlb(rough_map, ping, fix.position, rays=fix.used, map_sigma=0.0,
              range_scale=fix.range_scale)
    np.testing.assert_allclose(fix.covariance, C4[:3, :3], rtol=1e-9)
    assert fix.range_scale_sigma == pytest.approx(np.sqrt(C4[3, 3]), rel=1e-9)


@pytest.mark.parametrize("noise", ["gaussian", "laplace"])
def test_scaled_maximum_against_finite_differences(hills_map, noise):
    """At the scale's fit L (its sigmas held) is stationary in (x, y, z, k): central
    differences of L are zero to well below one unit of the bound.  (Over the rays that
    meet the seafloor usably: a grazing ray keeps its residual in L but, as in the 3-D
    climbs, steers nothing.)"""
    rng = np.random.default_rng(9)
    truth = _truth(hills_map, 240.0, 260.0)
    ping = _scaled_ping(hills_map, truth, 0.99, rng)
    cfg = FixConfig(noise=noise, estimate_range_scale=True)
    prob = _Problem(hills_map, ping, cfg)
    prob = prob.with_sigmas(prob.widen(ping.sigmas))
    active = ping.valid & prob.evaluate(truth, ping.valid).hit  # less 3 grazing rays
    sf = _scale._scaled_fit(prob, truth, active)
    assert np.array_equal(sf.ev.hit, active), "a ray went grazing: pick another geometry"
    sonar = _scale._scaled_rays(ping)
    sig = _scale._sigmas(prob, sf.ev, sf.scale, sonar, clip=2.0)
    rows = np.flatnonzero(active)

    def L(theta):
        ev = prob.evaluate(theta[:3], active)
        return _scale._objective(prob, ev, theta[:3], theta[3], sonar, sig, rows)

    theta = np.r_[sf.position, sf.scale]
    sd = np.sqrt(np.diag(_scale.invert_scaled(sf.info)))
    for j in range(4):
        h = np.zeros(4)
        h[j] = 1e-3 * sd[j]
        if noise == "gaussian":
            g = (L(theta + h) - L(theta - h)) / 2e-3  # dL per bound sigma
            assert abs(g) < 1e-3, (j, g)
        else:  # a kink: L falls both ways
            assert L(theta + h) <= L(theta) + 1e-9 and L(theta - h) <= L(theta) + 1e-9, j


def test_infomap_takes_the_per_cell_sigma(rough_map):
    """The fix-ability map's bound: a uniform grid equals the uniform map_sigma; a varying
    one moves it (both ways: below the floor it is the floor)."""
    from bathy_fix.core import infomap as I

    sensor = I.default_sensor()
    sensor_35 = replace(sensor, map_sigma=0.35)
    uniform = rough_map.with_uncertainty(np.full(rough_map.shape, 0.35))
    a = I.infomap(uniform, 20.0, 0.3, sensor, step=20).band("sigma_h")
    b = I.infomap(rough_map, 20.0, 0.3, sensor_35, step=20).band("sigma_h")
    np.testing.assert_allclose(a, b, rtol=1e-12, equal_nan=True)
    varying = rough_map.with_uncertainty(_uncertainty(rough_map))
    c = I.infomap(varying, 20.0, 0.3, sensor, step=20).band("sigma_h")
    assert np.nanmax(np.abs(c / b - 1.0)) > 0.05


def test_parameters_reach_the_estimator():
    from bathy_fix.interfaces.params.fix_node import FixNodeParams

    assert FixNodeParams().fix_config().estimate_range_scale is False
    assert FixNodeParams(estimate_range_scale=True).fix_config().estimate_range_scale is True
    with pytest.raises(ValueError, match="estimate_range_scale must be a bool"):
        FixConfig(estimate_range_scale=1)


def test_an_implausible_scale_leaves_the_3d_answer(rough_map, monkeypatch):
    """A 4-D answer outside the plausible scales (within 10 % of 1; here narrowed to 0.5 %
    so that a 1 % error is outside) is not taken: the fix is the 3-D one, with a finite
    covariance and no scale estimate."""
    from bathy_fix.core.estimator import fix as _fix

    truth = _truth(rough_map)
    ping = _scaled_ping(rough_map, truth, 1.01)
    cfg = FixConfig(map_sigma=0.0)
    plain = estimate_fix(rough_map, ping, truth + [1.0, -1.0, 0.2], config=cfg)
    monkeypatch.setattr(_fix, "_MAX_SCALE_ERROR", 0.005)
    fix = estimate_fix(rough_map, ping, truth + [1.0, -1.0, 0.2],
                       config=replace(cfg, estimate_range_scale=True))
    assert fix.range_scale == 1.0 and np.isnan(fix.range_scale_sigma)
    np.testing.assert_array_equal(fix.position, plain.position)
    np.testing.assert_array_equal(fix.covariance, plain.covariance)
