"""Tests of bathy_fix.core.estimator: the single-ping ML fix, its CRLB, statuses, bad input.

Pings use the paper's configuration (bathy_fix.core.sensors): a forward-looking cone of 48
beams at 15 deg depression over a 120 deg fan (2.5 deg spacing), range sigma = 0.05 * range,
the DVL altitude as a ray straight down with sigma = 0.1 m, the vehicle 20 m above the
seafloor, 5 m maps.
Noise is drawn from the model under test; sigmas are taken from the MEASURED ranges, as the
estimator's users must.  Every random draw is seeded.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import stats

from bathy_fix.core import terrain
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.core.estimator import (DVL, SONAR, STATUSES, UNOBSERVABLE_SIGMA, FixConfig, Ping,
                                      cep, crlb, error_ellipse, estimate_fix, fisher_information,
                                      ping_from_beams, range_sigmas)
# the pings of bench/efficiency.py: the paper's cone, noise drawn from the model under test
from bathy_fix.core.montecarlo import CV, DVL_SIGMA, N_BEAMS
from bathy_fix.core.montecarlo import PAPER_BEAMS as BEAMS
from bathy_fix.core.montecarlo import model_ping as make_ping
from bathy_fix.core.montecarlo import ping_template as geometry

REPO = Path(__file__).resolve().parents[2]
ALTITUDE = 20.0
GATE_3D = float(stats.chi2.ppf(0.999, 3))  # 16.27
#: The smooth synthetic maps here (hills, bowl, egg crate) give bounds of 1.5-3 m and stay
#: consistent there; the default max_horizontal_sigma (2 m) is set for the weak relief of the
#: shipped map, so the tests that use them raise it to 3 m.
SMOOTH = dict(max_horizontal_sigma=3.0)
CENTRE = (150.0, 350.0, 150.0, 350.0)  # interior of the 500 m test maps: beams stay on them


# ----------------------------------------------------------------------------- helpers
def _map(t: terrain.Terrain) -> BathymetryMap:
    return BathymetryMap.from_grid(t.x, t.y, t.z)


def positions(m: BathymetryMap, rng, n: int, bounds=CENTRE) -> np.ndarray:
    xmin, xmax, ymin, ymax = bounds
    x = rng.uniform(xmin, xmax, n)
    y = rng.uniform(ymin, ymax, n)
    return np.column_stack([x, y, m.elevation(x, y) + ALTITUDE])


def horizontal_offset(rng, lo: float = 2.0, hi: float = 3.0, dz: float = 0.3) -> np.ndarray:
    a = rng.uniform(0.0, 2.0 * np.pi)
    r = rng.uniform(lo, hi)
    return np.array([r * math.cos(a), r * math.sin(a), dz])


def maha2(e, cov) -> float:
    e = np.asarray(e, dtype=float)
    return float(e @ np.linalg.solve(cov, e))


def assert_cov_valid(cov):
    cov = np.asarray(cov)
    assert cov.shape == (3, 3)
    assert np.all(np.isfinite(cov))
    np.testing.assert_allclose(cov, cov.T, rtol=0, atol=1e-12 * max(1.0, np.abs(cov).max()))
    assert np.linalg.eigvalsh(cov).min() > 0


# ----------------------------------------------------------------------------- maps
@pytest.fixture(scope="module")
def rough_map():
    """Rocky fractal relief, 2 m RMS (500 m x 500 m at 5 m)."""
    return _map(terrain.rough(seed=3, relief_m=2.0))


@pytest.fixture(scope="module")
def bowl_map():
    """A biquadratic bowl: the quadratic spline reproduces it exactly."""
    return _map(terrain.biquadratic([[-20.0, 0.0, 2e-3], [0.0, 5e-4, 0.0], [1.5e-3, 0.0, 0.0]]))


@pytest.fixture(scope="module")
def flat_map():
    return _map(terrain.flat(-20.0))


@pytest.fixture(scope="module")
def demo_map():
    return BathymetryMap.from_file(REPO / "maps" / "demo_bay.tif")


# ----------------------------------------------------------------------------- exactness
@pytest.mark.parametrize("which", ["rough_map", "bowl_map"])
def test_noise_free_ping_recovers_truth(which, request):
    """Noise-free ranges: local refinement from 2-3 m off lands on the truth to 1e-6 m.

    The smooth bowl's bound is ~3 m, at the default ``max_horizontal_sigma``; exactness is
    what is tested here, so the verdict threshold is lifted."""
    m = request.getfixturevalue(which)
    rng = np.random.default_rng(20)
    cfg = FixConfig(max_horizontal_sigma=10.0)
    for truth in positions(m, rng, 8):
        ping, _ = make_ping(m, truth, rng, noise_free=True)
        fix = estimate_fix(m, ping, truth + horizontal_offset(rng), config=cfg)
        err = np.abs(fix.position - truth).max()
        assert err < 1e-6, (which, truth, fix.position - truth, fix.status, fix.message)
        assert fix.ok, fix.message
        assert abs(fix.loglik) < 1e-9


def test_noise_free_truth_is_a_fixed_point_with_a_grazing_ray(rough_map):
    """Started AT the truth of a noise-free ping, the estimate must stay there.

    On rough relief a beam can meet the seafloor at the truth with cos(incidence) below
    0.05 (then the default ``min_cos_incidence``).  The likelihood then counted that
    measured ray as a miss (``beam_loglik_floor`` = -8) at the truth, so a nearby point where
    the ray is not grazing scored better than the truth itself and the estimator walked away
    from an exact answer
    (measured at cf2f481: 0.02-0.7 m, up to 0.7 sigma; with min_cos_incidence=0 the same pings
    were recovered to 1e-7 m).  Regression test.
    """
    m = rough_map
    rng = np.random.default_rng(7)
    found = 0
    for truth in positions(m, rng, 60):
        heading = rng.uniform(0.0, 2.0 * np.pi)
        g = geometry(heading)
        h = m.raycast(truth[None, :] + g.offsets, g.directions)
        if not np.nanmin(h.cos_incidence) < 0.05:
            continue
        found += 1
        ping, _ = make_ping(m, truth, rng, noise_free=True, heading=heading)
        fix = estimate_fix(m, ping, truth)
        assert np.abs(fix.position - truth).max() < 1e-6, (
            f"truth {truth.tolist()} heading {heading:.4f}: moved by "
            f"{(fix.position - truth).tolist()} (status {fix.status})")
        if found == 3:
            break
    assert found >= 1


def test_local_start_off_in_z_does_not_walk_to_a_wrong_ok():
    """A start 0.6 m off horizontally but 2.4 m off in z (the DVL, sigma 0.1 m, says otherwise):
    the fix must land on the truth, or at least not call a wrong place `ok`.

    Regression: at 29abbf6 the first LM step (cost 413 -> 30, dominated by the z residual of
    the DVL ray) jumped 8 m sideways; LM converged 11.9 m from the truth (NEES 229, CRLB sigma
    0.7/1.6 m) on a local maximum whose residuals passed the fit test (L = -12.7 on noise-free
    ranges), and the fix was `ok`.  Fixed by 7e5f77d (start z from the DVL, 5 m step cap).
    """
    m = _map(terrain.rough(seed=3, relief_m=1.0))
    truth = np.array([231.30206734962533, 331.9917923324594, 0.8608197021361441])
    truth[2] = m.elevation(truth[:1], truth[1:2])[0] + ALTITUDE
    ping, _ = make_ping(m, truth, None, noise_free=True, heading=0.27059724147768116)
    start = truth + np.array([0.40712682505764897, -0.45747254352297645, -2.4238330429798784])
    fix = estimate_fix(m, ping, start)
    if fix.ok:
        assert maha2(fix.position - truth, fix.covariance) < GATE_3D, (
            fix.position - truth, fix.sigmas, fix.loglik)


# ----------------------------------------------------------------------------- LM vs CG
def test_lm_and_cg_agree_noise_free(hills_map, bowl_map):
    rng = np.random.default_rng(3)
    cfg_cg = FixConfig(method="cg", **SMOOTH)
    for m in (hills_map, bowl_map):
        for truth in positions(m, rng, 3):
            ping, _ = make_ping(m, truth, rng, noise_free=True)
            start = truth + horizontal_offset(rng, 1.5, 2.5, 0.2)
            a = estimate_fix(m, ping, start, config=FixConfig(**SMOOTH))
            b = estimate_fix(m, ping, start, config=cfg_cg)
            assert a.ok and b.ok, (a.message, b.message)
            d = b.position - a.position
            assert math.sqrt(maha2(d, a.covariance)) < 0.05, (d, a.sigmas)


def test_lm_and_cg_agree_noisy(bowl_map):
    """Same noisy ping, same start: LM and CG within 0.05 sigma (Mahalanobis).

    On the bowl (exact spline, no grazing rays, one maximum) this isolates the optimisers.
    With the paper's stop (L changing < 0.01 %, ``cg_rtol=1e-4``) CG ended 0.02-0.25 sigma
    short of the maximum that LM (and scipy's least_squares) find, after 3-6 iterations (its L
    0.0002-0.03 below LM's); the default ``cg_rtol`` (1e-7 since 7e5f77d) meets 0.05 sigma.
    """
    m = bowl_map
    rng = np.random.default_rng(4)
    cfg_cg = FixConfig(method="cg", **SMOOTH)
    worst = []
    for truth in positions(m, rng, 6):
        ping, _ = make_ping(m, truth, rng)
        start = truth + horizontal_offset(rng, 1.5, 2.5, 0.2)
        a = estimate_fix(m, ping, start, config=FixConfig(**SMOOTH))
        b = estimate_fix(m, ping, start, config=cfg_cg)
        assert a.ok and b.ok, (a.message, b.message)
        d = b.position - a.position
        worst.append((round(math.sqrt(maha2(d, a.covariance)), 4), round(a.loglik - b.loglik, 5)))
    assert max(w[0] for w in worst) < 0.05, worst


def test_z_grid_variant(hills_map):
    """The paper's z-grid variant: noise-free it lands on the truth to within its z step; with
    noise it agrees with free LM within a fraction of a sigma.

    Measured at 162eb5b: on the second noisy ping they differ by 1.26 sigma and the z-grid
    answer is the better one (L -17.59 vs LM's -18.23; 1.56 sigma since 53fc8dc).  LM stops at
    an occlusion edge: 0.2 of the way toward the z-grid answer the edge beam's first hit jumps
    to a ridge crest at grazing incidence (t 74.9 -> 57.1 m, cos 0.001), L falls by 12, and LM
    sits at the edge with a whitened gradient of (0.05, 0.04, -1.74): not a stationary point of
    the smooth part, but a maximum that no probe within 1 sigma beats
    (FixConfig.max_whitened_gradient is 4).
    """
    m = hills_map
    rng = np.random.default_rng(5)
    cfg = FixConfig(z_grid=(1.0, 0.05), **SMOOTH)
    for truth in positions(m, rng, 2):
        ping, _ = make_ping(m, truth, rng, noise_free=True)
        start = truth + horizontal_offset(rng, 1.5, 2.5, 0.02)
        f = estimate_fix(m, ping, start, config=cfg)
        assert f.ok, f.message
        assert abs(f.position[2] - truth[2]) <= 0.025 + 1e-6
        assert math.sqrt(maha2((f.position - truth)[:2], f.covariance[:2, :2])) < 0.5
    for truth in positions(m, rng, 3):
        ping, _ = make_ping(m, truth, rng)
        start = truth + horizontal_offset(rng, 1.5, 2.5, 0.0)
        a = estimate_fix(m, ping, start, config=FixConfig(**SMOOTH))
        b = estimate_fix(m, ping, start, config=cfg)
        assert b.ok, b.message
        assert a.ok, a.message
        d = math.sqrt(maha2(b.position - a.position, a.covariance))
        # same maximum within half a sigma, or (the edge case above) the two answers of one
        # jagged basin, the z-grid's the better
        assert d < 0.5 or (d < 2.0 and b.loglik > a.loglik), (d, a.loglik, b.loglik)


# ----------------------------------------------------------------------------- search
def test_search_from_141m_recovers_truth(demo_map):
    """The paper's 141 m-off start (100 m east and north), with a prior covariance whose 3 sigma
    covers it, on the demo map's rough region: ok and within the 2-sigma ellipse."""
    m = demo_map
    rng = np.random.default_rng(141)
    reg = terrain.DEMO_REGIONS["rough"]
    xmin, xmax, ymin, ymax = reg.bounds
    prior_cov = np.diag([50.0**2, 50.0**2, 4.0])
    truths = positions(m, rng, 3, (xmin + 100, xmax - 100, ymin + 100, ymax - 100))
    # first ping noise-free: the search must find the exact global maximum (this ping also has
    # a grazing beam at the truth, cos(incidence) 0.03)
    for k, truth in enumerate(truths):
        ping, _ = make_ping(m, truth, rng, noise_free=(k == 0))
        start = truth + np.array([-100.0, -100.0, 0.0])
        fix = estimate_fix(m, ping, start, prior_cov)
        assert fix.ok, fix.message
        e = fix.position - truth
        if k == 0:
            assert np.abs(e).max() < 1e-6, e
        else:
            assert maha2(e[:2], fix.covariance[:2, :2]) <= 4.0, (e, fix.sigmas)
            assert maha2(e, fix.covariance) <= GATE_3D


def test_search_from_141m_does_not_miss_the_true_maximum(demo_map):
    """bench/efficiency.py, rough/gaussian/search141m, ping 39 (seed [2007, 9]), reproduced.

    Measured: the search returns `ok` 217 m from the truth (L = -42.1, fit p = 0.12, rival
    25 units worse), while refinement started at the truth reaches L = -22.1 (fit p = 0.55);
    the prior's log density differs by only 1 unit between the two.  The lattice missed the
    true (global) maximum and the judgement called a wrong local one ok.  6 % of the 200 pings
    of that case are ok-but-wrong (2 of them by > 100 m).
    """
    m = demo_map
    xmin, xmax, ymin, ymax = terrain.DEMO_REGIONS["rough"].bounds
    rng = np.random.default_rng([2007, 9])
    truths = positions(m, rng, 200, (xmin + 40, xmax - 40, ymin + 40, ymax - 40))
    for i, truth in enumerate(truths[:40]):
        ping, _ = make_ping(m, truth, rng)
        a, dz = rng.uniform(0.0, 2.0 * np.pi), rng.normal(0.0, 1.0)
    start = truth + np.array([141.0 * math.cos(a), 141.0 * math.sin(a), dz])
    assert m.contains(start[0], start[1])
    cov = np.diag([(141.0 / 2.83) ** 2, (141.0 / 2.83) ** 2, max(1.0, 4 * dz * dz)])
    fix = estimate_fix(m, ping, start, cov)
    at_truth = estimate_fix(m, ping, truth)
    assert at_truth.ok
    # Safety, with the defaults: whatever the search finds, a wrong place is never `ok`.
    # (Since the whitened-gradient check the default search's answer here is `not_converged`:
    # it still misses the true maximum with refine_top=8.)
    if fix.ok:
        assert maha2(fix.position - truth, fix.covariance) < GATE_3D, (
            fix.position - truth, fix.loglik, at_truth.loglik)
    # Refining more of the lattice's best points finds the true maximum.
    wide = estimate_fix(m, ping, start, cov, FixConfig(refine_top=16))
    assert wide.ok and maha2(wide.position - truth, wide.covariance) < GATE_3D
    assert wide.loglik >= at_truth.loglik - 5.0, (wide.status, wide.loglik, at_truth.loglik)


# ----------------------------------------------------------------------------- unobservable
def test_flat_seafloor_is_never_ok(flat_map, demo_map):
    rng = np.random.default_rng(8)
    m = flat_map
    for truth in positions(m, rng, 2):
        ping, _ = make_ping(m, truth, rng)
        for cov in (None, np.diag([30.0**2, 30.0**2, 4.0])):
            fix = estimate_fix(m, ping, truth + horizontal_offset(rng), cov)
            assert not fix.ok
            assert fix.status == "unobservable", fix.message
            assert_cov_valid(fix.covariance)
            assert fix.sigmas[2] < 0.5  # z is still fixed by the DVL and the cone
            assert fix.sigmas[:2].max() > 100.0
    # the demo map's sandy plain (3 cm roughness): no horizontal fix there either
    m = demo_map
    xmin, xmax, ymin, ymax = terrain.DEMO_REGIONS["flat"].bounds
    for truth in positions(m, rng, 3, (xmin + 100, xmax - 100, ymin + 100, ymax - 100)):
        ping, _ = make_ping(m, truth, rng)
        fix = estimate_fix(m, ping, truth + horizontal_offset(rng))
        assert not fix.ok, (fix.status, fix.sigmas)
        assert fix.status == "unobservable"
        assert_cov_valid(fix.covariance)


def test_crlb_on_flat_is_finite_and_large(flat_map):
    rng = np.random.default_rng(9)
    truth = positions(flat_map, rng, 1)[0]
    ping, _ = make_ping(flat_map, truth, rng)
    c = crlb(flat_map, ping, truth)
    assert_cov_valid(c)
    assert np.sqrt(np.diag(c))[:2].min() > 0.5 * UNOBSERVABLE_SIGMA
    assert np.sqrt(c[2, 2]) < 0.2


# ----------------------------------------------------------------------------- periodic terrain
def test_periodic_ridges_are_not_a_confident_fix():
    """Ridges (50 m wavelength, crests at 30 deg), the search covering ~5 periods across them:
    across the crests every wavelength fits equally well, along them nothing is observable.
    The verdict must be unobservable or ambiguous, never ok."""
    m = _map(terrain.ridges(50.0, 1.5, 30.0, extent=(600.0, 600.0)))
    rng = np.random.default_rng(10)
    for truth in positions(m, rng, 2, (250, 350, 250, 350)):
        ping, _ = make_ping(m, truth, rng)
        fix = estimate_fix(m, ping, truth + horizontal_offset(rng, 10, 20),
                           np.diag([40.0**2, 40.0**2, 4.0]))
        assert fix.status in ("unobservable", "ambiguous"), (fix.status, fix.message)
        assert_cov_valid(fix.covariance)


def test_egg_crate_is_ambiguous_not_ok():
    """Two perpendicular ridge sets (50 m): every position is locally well observed (a small
    CRLB) but repeats every 50 m in x and y.  Local refinement from 2 m off is fine; the search
    over a 40 m-sigma prior must report `ambiguous`, with a rival a multiple of 50 m away."""
    ext = (600.0, 600.0)
    a = terrain.ridges(50.0, 1.0, 0.0, extent=ext)
    b = terrain.ridges(50.0, 1.0, 90.0, extent=ext)
    m = BathymetryMap.from_grid(a.x, a.y, a.z + b.z + 20.0)
    rng = np.random.default_rng(11)
    for truth in positions(m, rng, 2, (250, 350, 250, 350)):
        ping, _ = make_ping(m, truth, rng)
        local = estimate_fix(m, ping, truth + horizontal_offset(rng, 1.5, 2.0, 0.0),
                             config=FixConfig(**SMOOTH))
        assert local.ok, local.message
        assert maha2(local.position - truth, local.covariance) < GATE_3D
        fix = estimate_fix(m, ping, truth + horizontal_offset(rng, 10, 20),
                           np.diag([40.0**2, 40.0**2, 4.0]), FixConfig(**SMOOTH))
        assert not fix.ok
        assert fix.status == "ambiguous", fix.message
        assert fix.runner_up is not None
        assert fix.runner_up_delta < FixConfig().ambiguity_loglik
        shift = fix.runner_up[:2] - fix.position[:2]
        assert np.hypot(*shift) > 40.0
        assert_cov_valid(fix.covariance)


def test_sand_waves_from_141m_never_a_wrong_ok(demo_map):
    """The demo map's sand waves (45 m wavelength): the search must not call a fix a
    wavelength away `ok`."""
    m = demo_map
    rng = np.random.default_rng(12)
    xmin, xmax, ymin, ymax = terrain.DEMO_REGIONS["sand_waves"].bounds
    for truth in positions(m, rng, 2, (xmin + 150, xmax - 150, ymin + 150, ymax - 150)):
        ping, _ = make_ping(m, truth, rng)
        fix = estimate_fix(m, ping, truth + np.array([100.0, 100.0, 0.0]),
                           np.diag([50.0**2, 50.0**2, 4.0]))
        if fix.ok:
            assert maha2(fix.position - truth, fix.covariance) < GATE_3D, fix.message


def _recorded_ping(name: str):
    """(Ping, the npz) of a regression ping in test/core/data: its rays, ``prior``,
    ``prior_covariance`` (when the fix had one), ``truth`` and, when recorded, the noise
    model (``range_cv``, ``range_sigma_min``)."""
    d = np.load(Path(__file__).parent / "data" / name)
    model = ({} if "range_cv" not in d else
             dict(range_cv=d["range_cv"], range_sigma_min=d["range_sigma_min"]))
    ping = Ping(offsets=d["offsets"], directions=d["directions"], ranges=d["ranges"],
                sigmas=d["sigmas"], kinds=d["kinds"], **model)
    return ping, d


def test_polish_counts_the_rays_dropped_as_outliers(demo_map):
    """A shipped-map ping refined from 3 m off (no prior covariance; bench/efficiency.py
    shipped/gaussian/local, 6000 pings, seed 2007).  Two rays were dropped as outliers at a
    point that was not yet the maximum; over the rest the polish saw no better point, and the
    fix was ok 1.8 m off with NEES 19.5 (outside its gate), while 1.8 m away lay the maximum
    where those rays fit, 15 higher in L.  The polish now scores its probes with the dropped
    rays too (each at least beam_loglik_floor) and refits from a winner: the fix lands there."""
    ping, d = _recorded_ping("shipped_ping_outlier_lock.npz")
    fix = estimate_fix(demo_map, ping, d["prior"])
    at_truth = estimate_fix(demo_map, ping, d["truth"])
    assert fix.ok, fix.message
    assert maha2(fix.position - d["truth"], fix.covariance) < GATE_3D
    assert np.hypot(*(fix.position - at_truth.position)[:2]) < 0.5
    assert fix.n_outliers == 0 and fix.loglik > at_truth.loglik - 1.0  # the same maximum


def test_polish_looks_for_rivals_beyond_a_broad_gate(demo_map):
    """A shipped-map ping with a bound of 1.5 m (gate ~6 m) refined from 3 m off: the polish
    lattice (radius polish_radius = 4.5 m) lay inside the gate, so it could find no rival,
    and the fix was ok 7.6 m off (NEES 25).  The lattice now reaches 5 bound sigmas: the
    maximum 9 m away is climbed, and the fix is not ok."""
    ping, d = _recorded_ping("shipped_ping_rival_beyond_ring.npz")
    fix = estimate_fix(demo_map, ping, d["prior"])
    if fix.ok:
        assert maha2(fix.position - d["truth"], fix.covariance) < GATE_3D, fix.message
    assert fix.runner_up is not None and fix.runner_up_delta < FixConfig().ambiguity_loglik


def test_a_maximum_the_polish_moved_away_from_is_a_rival(demo_map):
    """A rough-relief ping refined from 3 m off (bench/efficiency.py rough/gaussian/local, seed
    2007): the polish left the maximum it started on for one 2.2 m away, outside that one's
    99.9 % gate and only exp(1.6) likelier.  At 7b5f402 the maximum it left was forgotten and
    the fix was ok; a rival at such odds makes it ambiguous, as it would if the polish lattice
    had climbed it."""
    ping, d = _recorded_ping("rough_ping_left_maximum.npz")
    fix = estimate_fix(demo_map, ping, d["prior"])
    assert fix.status == "ambiguous", fix.message
    assert fix.runner_up is not None and 1.5 < np.hypot(*(fix.runner_up - fix.position)[:2]) < 3
    assert 0.0 <= fix.runner_up_delta < FixConfig().ambiguity_loglik


def test_a_rejected_outlier_refit_still_moves_over_the_same_rays(demo_map):
    """A simulated closed-loop ping with outliers (bench/replay_speed.py's bag, 60 s, seed 1;
    prior from the EKF).  A probe beat the fit; the refit with outliers decided afresh scored
    no better, and at 5d12902 the polish then stopped at a point a probe had beaten over its
    own rays: not a maximum (whitened curvature +0.11), so not_converged (7 of 600 pings of
    that bag, none at 5ec10b7).  It now makes the move over the same rays, as before."""
    ping, d = _recorded_ping("sim_ping_rejected_refit.npz")
    fix = estimate_fix(demo_map, ping, d["prior"], d["prior_covariance"])
    assert fix.status != "not_converged", fix.message
    assert np.all(fix.hessian_eigenvalues < 0)


def test_polish_ring_reaches_past_the_gate():
    """The polish micro-lattice covers at least 5 bound sigmas (the 99.9 % gate is 4.03), at
    most search_sigmas x (prior and bound sigmas in quadrature), with ~29 points."""
    from bathy_fix.core.estimator import _polish_ring, _ring_radius
    cfg = FixConfig()
    assert _ring_radius(cfg, None, np.array([0.01, 0.25, 0.5])) == cfg.polish_radius
    assert _ring_radius(cfg, None, np.array([0.01, 1.0, 4.0])) == pytest.approx(10.0)
    assert _ring_radius(cfg, 0.2, np.array([0.01, 0.25, 4.0])) == pytest.approx(
        3.0 * math.hypot(0.2, 2.0))
    assert _ring_radius(cfg, 0.1, np.array([0.01, 0.01, 0.04])) == pytest.approx(
        3.0 * math.hypot(0.1, 0.2))
    small, big = _polish_ring(cfg, cfg.polish_radius), _polish_ring(cfg, 10.0)
    assert len(small) == len(big) == 29
    assert np.abs(big).max() == pytest.approx(10.0)  # step 1.5 * 10 / 4.5: 3 steps out


def test_wide_search_finds_the_truths_maximum(demo_map):
    """A rough-relief ping searched from 300 m off (prior sigma 106 m, ~28,500 candidates):
    the fix may be declined, but must not be ok far from the truth.

    Regression (bench/efficiency.py --seed 11, search300m ping 98): with 12 starts for a lattice
    4.4 x search_max_candidates the truth's maximum (posterior 3.3 nats above the answer's)
    was never climbed, and the fix was ok 235 m off.  With the starts scaled it is found:
    the fix lands on it (ambiguous: a rival within the odds threshold).
    """
    ping, d = _recorded_ping("rough_ping_300m_search.npz")
    truth = d["truth"]
    fix = estimate_fix(demo_map, ping, d["prior"], d["prior_covariance"])
    assert np.hypot(*(fix.position - truth)[:2]) < 5.0, (fix.status, fix.position - truth)
    if fix.ok:
        assert maha2(fix.position - truth, fix.covariance) < GATE_3D, fix.message


def test_a_near_search_maximum_outside_the_gate_is_a_rival(demo_map):
    """A rough-relief ping searched from 141 m off (bench/efficiency.py rough/gaussian/
    search141m, seed 2007, ping 164).  The search refined two maxima 2.8 m apart, each outside
    the other's 99.9 % gate; the wrong one is 2.1 nats likelier.  At 6d45223 the other, closer
    than ambiguity_distance (5 m), counted as the same maximum, and the fix was ok 2.8 m off
    (NEES 34).  Outside the gate it is a rival: the fix is ambiguous."""
    ping, d = _recorded_ping("rough_ping_141m_near_search_maximum.npz")
    fix = estimate_fix(demo_map, ping, d["prior"], d["prior_covariance"])
    if fix.ok:
        assert maha2(fix.position - d["truth"], fix.covariance) < GATE_3D, fix.message
    assert fix.runner_up is not None
    assert np.hypot(*(fix.runner_up - fix.position)[:2]) < FixConfig().ambiguity_distance
    assert fix.runner_up_delta < FixConfig().ambiguity_loglik


def test_search_lattice_step_and_size_limits():
    """search_max_step holds the step at 3.5 m as the prior widens, up to 16 x
    search_max_candidates; a still wider prior coarsens the step again (bounded cost)."""
    from bathy_fix.core.estimator import _lattice
    cfg = FixConfig()
    centre = np.array([0.0, 0.0])
    sizes = {}
    for sigma in (10.0, 50.0, 106.0, 1000.0):
        pts, step = _lattice(centre, np.eye(2) * sigma**2, cfg)
        sizes[sigma] = (len(pts), step)
    assert sizes[10.0][1] == cfg.search_min_step                 # fine enough already
    assert 3.3 < sizes[50.0][1] < cfg.search_max_step            # 141 m off: the cap decides
    assert sizes[106.0][1] == cfg.search_max_step                # 300 m off: step held ...
    assert sizes[106.0][0] > 4 * cfg.search_max_candidates       # ... with ~26,000 candidates
    assert sizes[1000.0][1] > cfg.search_max_step                # 3 km: coarser again,
    assert sizes[1000.0][0] <= 16.5 * cfg.search_max_candidates  # and bounded


def test_search_ranks_its_climbs_robustly_with_gross_outliers(demo_map):
    """A ping of the demo bag (t = 128.0 s) with gross outliers, searched from the INS prior
    (17 m off, sigma 10 m): the search must find the truth's maximum, not call a worse one ok.

    Regression: at c829f37 the climbed starts were ranked by their plain L, which three gross
    outliers dominate: the climbs next to the truth scored -346, a wrong maximum 24 m away
    -325, so only the wrong ones were refined and the fix was ok 24 m off (L -55.8 once its
    outliers were dropped, against -52.5 at the truth's, unobservable, maximum).
    """
    ping, d = _recorded_ping("demo_ping_with_outliers.npz")
    truth = d["truth"]
    fix = estimate_fix(demo_map, ping, d["prior"], d["prior_covariance"])
    at_truth = estimate_fix(demo_map, ping, truth)
    # the truth's basin (its maximum is unobservable: sigma_h 2.8 m), not the one 24 m away
    assert np.hypot(*(fix.position - at_truth.position)[:2]) < 5.0, (fix.status,
                                                                     fix.position - truth)
    if fix.ok:
        assert maha2(fix.position - truth, fix.covariance) < GATE_3D, fix.message


# ----------------------------------------------------------------------------- consistency
@pytest.mark.parametrize("map_sigma", [0.0, None], ids=["exact_model", "default_map_sigma"])
@pytest.mark.parametrize("noise", ["gaussian", "laplace"])
def test_nees_consistent_on_data_from_the_model(hills_map, noise, map_sigma):
    """NEES of ok local fixes on a smooth hill field, 160 pings of data drawn from the model.

    The data carry range noise only (no map error), so ``map_sigma=0`` is the exact model;
    the default ``map_sigma`` (0.2 m, widening every ray's sigma, 0.1 -> 0.22 m for the DVL)
    should then be conservative.  For 3 dof the NEES mean is 3 (standard error ~0.2 at 160
    pings).  The band [1.75, 4.5] and at most 2 % beyond the 99.9 % gate allow for what one
    ping cannot avoid: measured-range sigmas bias the fit toward short ranges (forward of the
    vehicle; ~0.3 on the NEES), and the CRLB is taken at the estimate, not the truth; and for
    the conservative choices: the default map_sigma, and near-grazing rays (cos(incidence)
    below ``min_cos_incidence`` = 0.15) left out of the bound.  With that default (was 0.05):
    Gaussian 2.79 exact model / 2.19 default map_sigma (was 3.26 / 2.71), Laplace 3.37 / 1.93
    (was 3.62 / 2.29), beyond the gate 0 / 0 % and 1.9 / 0.7 %.

    Measured at 162eb5b (these seeds), exact model: Gaussian 3.23 (median 2.55), none beyond the
    gate; Laplace 5.73 (median 2.89), 8 % beyond.  Default map_sigma: Gaussian 2.66, Laplace
    3.74 but still 4.4 % beyond the gate.  An exact L1 optimiser (Nelder-Mead) started at the
    truth gives 4.8-5.0 with 3 % beyond on such pings: the Laplace CRLB (weight 2/sigma^2) is
    asymptotic -- the median of n Laplace draws has variance 1.24x (n = 49) to 1.45x (n = 10)
    the bound -- so the Laplace covariance is optimistic for one ping (a finite-sample
    inflation or the observed information would be honest); map_sigma hides it in the mean only.
    """
    m = hills_map
    rng = np.random.default_rng(30 if noise == "gaussian" else 31)
    cfg = (FixConfig(noise=noise, **SMOOTH) if map_sigma is None
           else FixConfig(noise=noise, map_sigma=map_sigma, **SMOOTH))
    nees = []
    declined = 0
    for truth in positions(m, rng, 160):
        ping, _ = make_ping(m, truth, rng, noise=noise)
        start = truth + np.array([*rng.normal(0.0, 1.5, 2), 0.0])
        fix = estimate_fix(m, ping, start, config=cfg)
        if not fix.ok:
            declined += 1
            continue
        nees.append(maha2(fix.position - truth, fix.covariance))
    nees = np.array(nees)
    assert declined <= 8
    outside = float(np.mean(nees > GATE_3D))
    assert 1.75 <= nees.mean() <= 4.5, (nees.mean(), np.median(nees), outside)
    assert outside <= 0.02, (nees.mean(), outside)


# ----------------------------------------------------------------------------- the bound
def test_crlb_is_inverse_of_fisher_information(rough_map):
    rng = np.random.default_rng(13)
    for truth in positions(rough_map, rng, 3):
        ping, _ = make_ping(rough_map, truth, rng)
        for noise in ("gaussian", "laplace"):
            J = fisher_information(rough_map, ping, truth, noise=noise)
            C = crlb(rough_map, ping, truth, noise=noise)
            np.testing.assert_allclose(C @ J, np.eye(3), atol=1e-6)
            np.testing.assert_allclose(C, np.linalg.inv(J), rtol=1e-6)
        np.testing.assert_allclose(fisher_information(rough_map, ping, truth, "laplace"),
                                   2.0 * fisher_information(rough_map, ping, truth), rtol=1e-12)


def test_fisher_information_against_finite_differences(bowl_map, hills_map):
    """J = sum w_i g_i g_i^T with g_i = dt_i/dp from central differences of the ray caster."""
    rng = np.random.default_rng(14)
    for m in (bowl_map, hills_map):
        truth = positions(m, rng, 1)[0]
        ping, _ = make_ping(m, truth, rng)
        h = 1e-4
        G = np.zeros((ping.n_rays, 3))
        for k in range(3):
            dp = np.zeros(3)
            dp[k] = h
            tp = m.raycast(truth + dp + ping.offsets, ping.directions).t
            tm = m.raycast(truth - dp + ping.offsets, ping.directions).t
            G[:, k] = (tp - tm) / (2 * h)
        assert np.all(np.isfinite(G))
        # the sigmas of the ranges predicted at truth (the ping's noise model), not measured
        t0 = m.raycast(truth + ping.offsets, ping.directions).t
        sig = np.append(np.maximum(CV * t0[:N_BEAMS], 0.1), DVL_SIGMA)
        np.testing.assert_allclose(ping.sigmas_at(t0), sig, rtol=1e-12)
        assert not np.allclose(sig, ping.sigmas, rtol=1e-3)  # noisy: they do differ
        w = 1.0 / sig**2
        J_fd = (G * w[:, None]).T @ G
        J = fisher_information(m, ping, truth)
        np.testing.assert_allclose(J, J_fd, rtol=1e-5, atol=1e-8 * np.abs(J).max())
        # a depth measurement adds 1/z_sigma^2 on z
        pz = replace(ping, z=float(truth[2]), z_sigma=0.05)
        Jz = fisher_information(m, pz, truth)
        np.testing.assert_allclose(Jz - J, np.diag([0.0, 0.0, 400.0]), atol=1e-6 * 400)


@pytest.mark.slow
def test_sigmas_at_predicted_ranges_remove_the_weighting_bias(bowl_map):
    """Sigmas from the measured ranges bias the Gaussian fix: a short range gets a small
    sigma, so the fit acts as if every range were 2 cv^2 (0.5 %) short.  The final
    reweighting (sigmas at the predicted ranges, estimator step 5) removes it.

    One geometry, 200 noisy pings, each fixed with and without the ping's noise model.
    Measured at its introduction: whitened bias (x, y, z) (0.14, 0.47, 0.29) without the
    model, (0.04, 0.13, 0.08) with it; standard errors 0.07.
    """
    rng = np.random.default_rng(21)
    truth = positions(bowl_map, rng, 1)[0]
    cfg = FixConfig(map_sigma=0.0, **SMOOTH)  # the data carry no map error
    white = {True: [], False: []}
    for _ in range(200):
        ping, _ = make_ping(bowl_map, truth, rng, heading=0.4)
        start = truth + np.r_[rng.normal(0.0, 0.3, 2), 0.0]
        for model in (True, False):
            p = ping if model else replace(ping, range_cv=None, range_sigma_min=None)
            fix = estimate_fix(bowl_map, p, start, config=cfg)
            assert fix.ok, fix.message
            white[model].append((fix.position - truth) / fix.sigmas)
    for model, w in white.items():
        w = np.array(w)
        bias, se = w.mean(axis=0), w.std(axis=0) / math.sqrt(len(w))
        if model:
            assert np.all(np.abs(bias) < 3.0 * se), (bias, se)
        else:  # the effect the reweighting is for is there to remove
            assert np.max(np.abs(bias) / se) > 4.0, (bias, se)


def test_fix_covariance_is_crlb_at_the_estimate(rough_map):
    rng = np.random.default_rng(15)
    truth = positions(rough_map, rng, 1)[0]
    ping, _ = make_ping(rough_map, truth, rng)
    fix = estimate_fix(rough_map, ping, truth + horizontal_offset(rng, 1, 2))
    assert fix.ok
    C = crlb(rough_map, ping, fix.position, rays=fix.used, map_sigma=FixConfig().map_sigma)
    np.testing.assert_allclose(fix.covariance, C, rtol=1e-9)
    # map_sigma widens every ray's sigma (the model's, at the predicted ranges) in quadrature
    t = rough_map.raycast(fix.position + ping.offsets, ping.directions).t
    w = ping.sigmas_at(t)**2 + 0.3**2
    J = fisher_information(rough_map, Ping(ping.offsets, ping.directions, ping.ranges,
                                           np.sqrt(w), ping.kinds), fix.position)
    np.testing.assert_allclose(fisher_information(rough_map, ping, fix.position, map_sigma=0.3),
                               J, rtol=1e-12)


def test_laplace_fix_covariance_is_the_scaled_crlb(rough_map):
    rng = np.random.default_rng(16)
    truth = positions(rough_map, rng, 1)[0]
    ping, _ = make_ping(rough_map, truth, rng, noise="laplace")
    lap = FixConfig(noise="laplace")
    fix = estimate_fix(rough_map, ping, truth + horizontal_offset(rng, 1, 2), config=lap)
    assert fix.ok, fix.message
    C = crlb(rough_map, ping, fix.position, noise="laplace", rays=fix.used,
             map_sigma=lap.map_sigma)
    np.testing.assert_allclose(fix.covariance, lap.laplace_covariance_scale * C, rtol=1e-9)


def test_error_ellipse_known_cases():
    smaj, smin, ang = error_ellipse(np.diag([9.0, 4.0]))
    assert (smaj, smin) == pytest.approx((3.0, 2.0))
    assert math.sin(ang) == pytest.approx(0.0, abs=1e-12)
    th = math.radians(30.0)
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    c = R @ np.diag([16.0, 1.0]) @ R.T
    smaj, smin, ang = error_ellipse(c, k=2.0)
    assert (smaj, smin) == pytest.approx((8.0, 2.0))
    assert math.tan(ang) == pytest.approx(math.tan(th))  # axis direction, modulo pi
    # a 3x3 covariance: its x, y block is used
    c3 = np.diag([9.0, 4.0, 100.0])
    assert error_ellipse(c3)[:2] == pytest.approx((3.0, 2.0))


def test_error_ellipse_monte_carlo():
    """The k-sigma ellipse holds 1 - exp(-k^2/2) of a 2-D Gaussian."""
    rng = np.random.default_rng(16)
    c = np.array([[5.0, 2.0], [2.0, 2.0]])
    x = rng.multivariate_normal([0.0, 0.0], c, 200_000)
    for k in (1.0, 2.0):
        smaj, smin, ang = error_ellipse(c, k)
        u = x @ np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
        inside = np.mean((u[:, 0] / smaj) ** 2 + (u[:, 1] / smin) ** 2 <= 1.0)
        assert inside == pytest.approx(1 - math.exp(-k * k / 2), abs=0.004)


def test_cep_circular_and_monte_carlo():
    s = 1.7
    assert cep(np.eye(2) * s * s) == pytest.approx(s * math.sqrt(2 * math.log(10)), rel=1e-6)
    assert cep(np.eye(2) * s * s, 0.5) == pytest.approx(s * math.sqrt(2 * math.log(2)), rel=1e-6)
    rng = np.random.default_rng(17)
    for c in (np.array([[9.0, 2.0], [2.0, 1.0]]), np.diag([100.0, 0.01])):
        r = cep(c, 0.9)
        x = rng.multivariate_normal([0.0, 0.0], c, 200_000)
        assert np.mean(np.hypot(x[:, 0], x[:, 1]) <= r) == pytest.approx(0.9, abs=0.003)
    assert cep(np.zeros((2, 2))) == 0.0
    for p in (0.0, 1.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="p must be"):
            cep(np.eye(2), p)


# ----------------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def good_ping(rough_map):
    rng = np.random.default_rng(18)
    truth = positions(rough_map, rng, 1)[0]
    ping, _ = make_ping(rough_map, truth, rng)
    return truth, ping


def test_bad_ranges_are_dropped_and_counted(rough_map, good_ping):
    truth, ping = good_ping
    r = ping.ranges.copy()
    bad = {3: np.nan, 10: np.inf, 17: -np.inf, 22: -5.0, 30: 0.0}
    for i, v in bad.items():
        r[i] = v
    p2 = Ping(ping.offsets, ping.directions, r, ping.sigmas, ping.kinds)
    assert np.count_nonzero(~p2.valid) == len(bad)
    fix = estimate_fix(rough_map, p2, truth + horizontal_offset(np.random.default_rng(0), 1, 2))
    assert fix.n_dropped == len(bad)
    assert not np.any(fix.used[list(bad)])
    assert fix.ok, fix.message
    assert maha2(fix.position - truth, fix.covariance) < GATE_3D
    assert np.all(np.isnan(fix.residuals[list(bad)]))


def test_too_few_beams(rough_map, good_ping):
    truth, ping = good_ping
    r = np.full(ping.n_rays, np.nan)
    r[:5] = ping.ranges[:5]
    fix = estimate_fix(rough_map, Ping(ping.offsets, ping.directions, r, ping.sigmas,
                                       ping.kinds), truth)
    assert fix.status == "too_few_beams" and not fix.ok
    assert fix.n_dropped == ping.n_rays - 5
    assert_cov_valid(fix.covariance)
    fix = estimate_fix(rough_map, Ping(ping.offsets, ping.directions,
                                       np.full(ping.n_rays, np.nan), ping.sigmas), truth,
                       np.diag([100.0, 100.0, 1.0]))
    assert fix.status == "too_few_beams"
    assert_cov_valid(fix.covariance)


@pytest.mark.parametrize("value", [0.0, -0.1, np.nan, np.inf])
def test_bad_sigmas_raise(good_ping, value):
    _, ping = good_ping
    s = ping.sigmas.copy()
    s[4] = value
    with pytest.raises(ValueError, match="sigmas"):
        Ping(ping.offsets, ping.directions, ping.ranges, s, ping.kinds)


def test_noise_model_fields_checked(good_ping):
    """Ping.range_cv / range_sigma_min: both or neither, shape (B,) (or a scalar), finite,
    cv >= 0 and sigma_min > 0; sigmas_at applies them only where cv > 0 and t is finite."""
    _, ping = good_ping
    B = ping.n_rays
    assert ping.range_cv is not None  # ping_from_beams sets the model; the DVL's cv is 0
    assert ping.range_cv[ping.kinds == DVL].tolist() == [0.0]
    for bad, match in (((np.full(B, 0.05), None), "together"),
                       ((np.full(B - 1, 0.05), np.full(B - 1, 0.1)), "shape"),
                       ((np.full(B, -0.05), np.full(B, 0.1)), ">= 0"),
                       ((np.full(B, np.nan), np.full(B, 0.1)), "finite"),
                       ((np.full(B, 0.05), np.zeros(B)), "> 0")):
        with pytest.raises(ValueError, match=match):
            replace(ping, range_cv=bad[0], range_sigma_min=bad[1])
    p = replace(ping, range_cv=0.05, range_sigma_min=0.1)  # scalars broadcast
    assert p.range_cv.shape == (B,)
    t = np.full(B, 40.0)
    t[0] = np.nan
    sig = ping.sigmas_at(t)
    assert sig[0] == ping.sigmas[0]  # no predicted range: the measured sigma
    sonar = (ping.kinds == SONAR) & np.isfinite(t)
    np.testing.assert_allclose(sig[sonar], 0.05 * 40.0)
    assert sig[ping.kinds == DVL] == ping.sigmas[ping.kinds == DVL]  # fixed
    bare = replace(ping, range_cv=None, range_sigma_min=None)
    assert bare.sigmas_at(t) is bare.sigmas


def test_shape_mismatch_raises(good_ping):
    _, ping = good_ping
    o, d, r, s, k = ping.offsets, ping.directions, ping.ranges, ping.sigmas, ping.kinds
    with pytest.raises(ValueError, match="ranges"):
        Ping(o, d, r[:-1], s, k)
    with pytest.raises(ValueError, match="sigmas"):
        Ping(o, d, r, s[:-1], k)
    with pytest.raises(ValueError, match="offsets"):
        Ping(o[:-1], d, r, s, k)
    with pytest.raises(ValueError, match="directions"):
        Ping(o, d[:, :2], r, s, k)
    with pytest.raises(ValueError, match="kinds"):
        Ping(o, d, r, s, k[:-1])
    with pytest.raises(ValueError, match="unit"):
        Ping(o, 2.0 * d, r, s, k)
    with pytest.raises(ValueError, match="finite"):
        Ping(np.where(np.arange(o.size).reshape(o.shape) == 0, np.nan, o), d, r, s, k)
    with pytest.raises(ValueError, match="ranges"):
        ping_from_beams(BEAMS, np.ones(N_BEAMS - 1), mount_xyz=[0, 0, 0],
                        mount_rotation=np.eye(3), attitude_q=[0, 0, 0, 1])
    # scalar sigma and one shared offset are accepted and broadcast
    p = Ping(o[0], d, r, 0.5, k)
    assert p.offsets.shape == o.shape and p.sigmas.shape == r.shape


def test_ping_from_beams_beam_noise_gain():
    """Each beam's sigma, range_cv and floor scale by its gain; the DVL's stay."""
    r = np.linspace(1.0, 60.0, N_BEAMS)  # short ranges sit on the floor, long ones on cv
    kw = dict(mount_xyz=[0, 0, 0], mount_rotation=np.eye(3), attitude_q=[0, 0, 0, 1],
              altitude=20.0, range_cv=0.05, range_sigma_min=0.5, dvl_sigma=0.1)
    g = np.linspace(1.0, 2.0, N_BEAMS)
    a = ping_from_beams(BEAMS, r, **kw)
    b = ping_from_beams(BEAMS, r, beam_noise_gain=g, **kw)
    np.testing.assert_allclose(b.sigmas[:-1], g * np.maximum(0.05 * r, 0.5), rtol=1e-15)
    np.testing.assert_allclose(b.range_cv[:-1], 0.05 * g, rtol=1e-15)
    np.testing.assert_allclose(b.range_sigma_min[:-1], 0.5 * g, rtol=1e-15)
    assert b.sigmas[-1] == a.sigmas[-1] == 0.1 and b.range_cv[-1] == 0.0
    t = r * 1.1  # the noise model at other (predicted) ranges follows the gain too
    np.testing.assert_allclose(b.sigmas_at(np.append(t, 20.0))[:-1],
                               g * np.maximum(0.05 * t, 0.5), rtol=1e-15)
    with pytest.raises(ValueError, match="beam_noise_gain has"):
        ping_from_beams(BEAMS, r, beam_noise_gain=g[:-1], **kw)
    for bad in (0.0, -1.0, np.nan, np.inf):
        h = g.copy()
        h[3] = bad
        with pytest.raises(ValueError, match=r"beam_noise_gain must be finite and > 0 .*\[3\]"):
            ping_from_beams(BEAMS, r, beam_noise_gain=h, **kw)


def test_model_ping_draws_from_the_named_model(rough_map):
    """The Monte Carlo pings: noise-free ranges are the ray caster's; the Gaussian and Laplace
    draws have the model's spread (sigma = cv x true range); an unknown model is an error."""
    truth = positions(rough_map, np.random.default_rng(3), 1)[0]
    ping, t = make_ping(rough_map, truth, None, noise_free=True, heading=0.3)
    np.testing.assert_array_equal(ping.ranges, t)
    for noise in ("gaussian", "laplace"):
        rng = np.random.default_rng(4)
        z = np.concatenate([(lambda p, t: (p.ranges - t)[:N_BEAMS] / (CV * t[:N_BEAMS]))(
            *make_ping(rough_map, truth, rng, noise=noise, heading=0.3)) for _ in range(200)])
        z = z[np.isfinite(z)]
        assert abs(np.std(z) - 1.0) < 0.05, noise
        kurt = float(stats.kurtosis(z))  # excess: 0 Gaussian, 3 Laplace
        assert (abs(kurt) < 0.5) if noise == "gaussian" else (2.0 < kurt < 4.5), (noise, kurt)
    with pytest.raises(ValueError, match="noise must be"):
        make_ping(rough_map, truth, np.random.default_rng(0), noise="cauchy")


def test_bad_prior_raises(rough_map, good_ping):
    truth, ping = good_ping
    with pytest.raises(ValueError, match="positive definite"):
        estimate_fix(rough_map, ping, truth, np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="positive definite"):
        estimate_fix(rough_map, ping, truth, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="positive definite"):
        estimate_fix(rough_map, ping, truth, np.array([[1.0, 2.0], [2.0, 1.0]]))
    with pytest.raises(ValueError, match="symmetric"):
        estimate_fix(rough_map, ping, truth, np.array([[1.0, 0.5, 0], [0, 1.0, 0], [0, 0, 1.0]]))
    with pytest.raises(ValueError, match="prior_covariance"):
        estimate_fix(rough_map, ping, truth, np.diag([1.0, np.nan, 1.0]))
    with pytest.raises(ValueError, match="prior_covariance"):
        estimate_fix(rough_map, ping, truth, np.eye(4))
    with pytest.raises(ValueError, match="prior_position"):
        estimate_fix(rough_map, ping, truth[:2])
    with pytest.raises(ValueError, match="prior_position"):
        estimate_fix(rough_map, ping, [np.nan, 0.0, 0.0])


def test_prior_off_the_map(rough_map, good_ping):
    truth, ping = good_ping
    for p in ([-50.0, 200.0, 0.0], [200.0, 1e6, 0.0]):
        for cov in (None, np.diag([100.0, 100.0, 1.0])):
            fix = estimate_fix(rough_map, ping, p, cov)
            assert fix.status == "off_map" and not fix.ok
            assert_cov_valid(fix.covariance)


@pytest.mark.parametrize("kwargs, match", [
    (dict(noise="l3"), "noise"),
    (dict(method="bfgs"), "method"),
    (dict(max_iterations=0), "max_iterations"),
    (dict(search_sigmas=-1.0), "search_sigmas"),
    (dict(search_max_candidates=0), "search_max_candidates"),
    (dict(search_beams=0), "search_beams"),
    (dict(refine_top=0), "refine_top"),
    (dict(min_beams=0), "min_beams"),
    (dict(max_horizontal_sigma=0.0), "max_horizontal_sigma"),
    (dict(ambiguity_distance=-1.0), "ambiguity_distance"),
    (dict(max_range=0.0), "max_range"),
    (dict(search_step=0.0), "search_step"),
    (dict(fit_alpha=0.0), "fit_alpha"),
    (dict(fit_alpha=1.0), "fit_alpha"),
    (dict(min_cos_incidence=1.0), "min_cos_incidence"),
    (dict(min_cos_incidence=-0.1), "min_cos_incidence"),
    (dict(max_outlier_fraction=1.0), "max_outlier_fraction"),
    (dict(outlier_sigma=-1.0), "outlier_sigma"),
    (dict(ambiguity_loglik=-1.0), "ambiguity_loglik"),
    (dict(beam_loglik_floor=0.0), "beam_loglik_floor"),
    (dict(z_grid=(1.0, 0.0)), "z_grid"),
    (dict(z_grid=(-1.0, 0.1)), "z_grid"),
    (dict(max_iterations=float("nan")), "max_iterations"),
    (dict(cg_rtol=0.0), "cg_rtol"),
    (dict(cg_rtol=1.0), "cg_rtol"),
    (dict(polish_step=0.0), "polish_step"),
    # accepted at 7e5f77d, then fail inside estimate_fix (TypeError from range(), or a
    # ValueError naming max_iterations for search_iterations=0) or are silently reinterpreted
    (dict(max_iterations=2.5), "max_iterations"),
    (dict(search_iterations=0), "search_iterations"),
    (dict(refine_top=1.5), "refine_top"),
    (dict(min_beams=2.5), "min_beams"),
    (dict(polish_radius=-1.0), "polish_radius"),
])
def test_fix_config_rejects_invalid_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FixConfig(**kwargs)


def test_other_bad_arguments(rough_map, good_ping):
    truth, ping = good_ping
    with pytest.raises(ValueError, match="noise"):
        crlb(rough_map, ping, truth, noise="cauchy")
    with pytest.raises(ValueError, match="position"):
        fisher_information(rough_map, ping, truth[:2])
    with pytest.raises(ValueError, match="cv"):
        range_sigmas([1.0, 2.0], cv=-0.1)
    with pytest.raises(ValueError, match="sigma_min"):
        range_sigmas([1.0, 2.0], sigma_min=0.0)
    np.testing.assert_allclose(range_sigmas([1.0, 100.0, np.nan]), [0.1, 5.0, 0.1])


# ----------------------------------------------------------------------------- invariants
@pytest.fixture(scope="module")
def mixed_map():
    """West third level (unobservable), the rest rocky: every status has somewhere to occur."""
    t = terrain.rough(seed=4, relief_m=2.0)
    z = t.z.copy()
    z[:, : z.shape[1] // 3] = -20.0
    return BathymetryMap.from_grid(t.x, t.y, z)


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(x=st.floats(-60.0, 560.0), y=st.floats(-60.0, 560.0), heading=st.floats(0.0, 6.283),
       dx=st.floats(-5.0, 5.0), dy=st.floats(-5.0, 5.0), seed=st.integers(0, 2**16),
       laplace=st.booleans())
def test_fix_invariants(mixed_map, x, y, heading, dx, dy, seed, laplace):
    """For every status: the covariance is finite, symmetric positive definite; ok iff 'ok'."""
    m = mixed_map
    rng = np.random.default_rng(seed)
    z = m.elevation(np.array([x]), np.array([y]))[0]
    truth = np.array([x, y, (z if np.isfinite(z) else -20.0) + ALTITUDE])
    ping, _ = make_ping(m, truth, rng, noise="laplace" if laplace else "gaussian",
                        heading=heading)
    fix = estimate_fix(m, ping, truth + np.array([dx, dy, 0.0]),
                       config=FixConfig(noise="laplace" if laplace else "gaussian"))
    assert fix.status in STATUSES
    assert fix.ok == (fix.status == "ok")
    assert_cov_valid(fix.covariance)
    assert fix.position.shape == (3,)
    assert fix.n_dropped == np.count_nonzero(~ping.valid)
    if fix.status != "off_map":
        assert np.all(np.isfinite(fix.position))


def test_judge_tests_in_order():
    """judge() reads the evidence in a fixed order; each failing test names itself, and the
    first failing one decides."""
    from bathy_fix.core.estimator.judge import _Evidence, judge

    cfg = FixConfig()
    good = _Evidence(n_valid=49, n_used=45, n_judged=45, n_outliers=2, sigma_h=0.8,
                     fit_statistic=40.0, fit_pvalue=0.5, hessian=-np.eye(3), converged=True,
                     whitened_gradient=np.array([0.1, -0.2, 0.3]), runner_up=None)
    status, message = judge(good, cfg)
    assert (status, message) == ("ok", "45 rays, CRLB horizontal 1-sigma 0.80 m")
    failing = [  # (change, status, words of the message), in the order of the tests
        (dict(n_used=7), "too_few_beams", "only 7 rays hit the map usably"),
        (dict(sigma_h=2.5), "unobservable", "CRLB horizontal 1-sigma 2.5 m exceeds 2.0 m"),
        (dict(n_judged=36), "bad_fit", "13 of 49 measured rays are unexplained"),
        (dict(fit_pvalue=1e-4), "bad_fit", "residuals inconsistent with the gaussian"),
        (dict(hessian=np.diag([-1.0, 0.2, -1.0])), "not_converged", "local maximum"),
        (dict(whitened_gradient=np.array([0.0, 4.5, 0.0])), "not_converged", "occlusion edge"),
        (dict(runner_up=np.array([3.0, 4.0, 0.0]), runner_up_delta=2.0,
              runner_up_distance=5.0), "ambiguous", "5.0 m away has posterior odds only exp(2"),
    ]
    for k, (change, expect, words) in enumerate(failing):
        status, message = judge(replace(good, **change), cfg)
        assert status == expect and words in message, (change, status, message)
        # with every later test failing too, this one still decides
        worse = good
        for later, _, _ in failing[k:]:
            worse = replace(worse, **later)
        assert judge(worse, cfg)[0] == expect
    # not judged: Laplace fits and the z grid carry no gradient test; a weak rival is no rival
    assert judge(replace(good, whitened_gradient=None), cfg)[0] == "ok"
    assert judge(replace(good, runner_up=np.zeros(3), runner_up_delta=6.0), cfg)[0] == "ok"


def test_a_gross_outlier_does_not_drag_the_truths_climb_away(demo_map):
    """The README's example mission (simulate --seed 1, 300 s; replay), the fix at 116.5 s on
    the east channel wall's shelf edge, INS prior sigma 10.2 m.  The truth's lattice point
    ranked 2nd of the search's distinct picks, but one ray lay 22 sigma out there: the plain-L
    short climb from it fell 0.8 m in z onto a ledge (robust score -52.5, below the best
    three's ~-40) and the full refinement from it 16 m away, so the truth's maximum was never
    refined; the fix was ok 16.8 m off (NEES 756) although the two maxima's log posteriors
    differ by ~0.1.  Where rays lie beyond outlier_sigma at a start, the climbs are now also
    made without them: the truth's maximum is refined, and the fix is not ok (or inside its
    gate)."""
    ping, d = _recorded_ping("wall_ping_search_missed_truth_basin.npz")
    fix = estimate_fix(demo_map, ping, d["prior"], d["prior_covariance"])
    if fix.ok:
        assert maha2(fix.position - d["truth"], fix.covariance) < GATE_3D, fix.message
    else:
        assert fix.status == "ambiguous", fix.message
        assert np.hypot(*(fix.runner_up - d["truth"])[:2]) < 2.0  # the truth's maximum
