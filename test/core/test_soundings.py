"""The sounding screen (bathy_fix.core.soundings) against exact ray casts.

The screen's claims: exact on a planar seafloor (the Newton step along the ray lands on the
plane), close to the exact range near the seafloor on curved relief, the floor for ends it
cannot place, and the same values on one thread or several.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from bathy_fix.core import sensors
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.core.estimator import FixConfig, ping_from_beams
from bathy_fix.core.estimator.problem import _Problem, _widened
from bathy_fix.core.likelihood import NO_UNCERTAINTY
from bathy_fix.core.soundings import PARALLEL_MIN_SOUNDINGS, sounding_loglik

FLOOR = -1e12  # no cap: every term is the residual's own


def _grid(fz):
    x = np.arange(81) * 5.0
    y = np.arange(81) * 5.0
    X, Y = np.meshgrid(x, y)
    return BathymetryMap.from_grid(x, y, fz(X, Y))


@pytest.fixture(scope="module")
def plane():
    return _grid(lambda X, Y: -60.0 + 0.08 * X - 0.05 * Y)


@pytest.fixture(scope="module")
def hills():
    return _grid(lambda X, Y: -60.0 + 8.0 * np.sin(X / 37.0) * np.cos(Y / 23.0) + 0.02 * X)


def _ping(m, truth, noise=0.0, seed=0):
    beams = sensors.paper_beams()
    mount = dict(mount_xyz=[0.0, 0.0, 0.0], mount_rotation=np.eye(3),
                 attitude_q=np.array([0.0, 0.0, 0.0, 1.0]), eta=0.0)
    rays = ping_from_beams(beams, np.ones(len(beams)), **mount)
    ranges = m.raycast(truth + rays.offsets, rays.directions).t
    ranges = ranges + noise * np.random.default_rng(seed).standard_normal(ranges.size)
    return ping_from_beams(beams, ranges, altitude=20.0, **mount)  # truths are 20 m up


def _residuals(m, ping, cands, steps=2):
    """(C, B) |measured - screened range| per ray: each ray alone, Gaussian, sigma 1, no
    cap or blur, so its term is -e^2 / 2."""
    out = np.empty((cands.shape[0], ping.n_rays))
    for i in range(ping.n_rays):
        ll, _ = sounding_loglik(cands, np.array([i]), ping.offsets, ping.directions,
                                ping.ranges, np.ones(ping.n_rays), False, FLOOR, 0.0, False,
                                m.kernel_arrays, NO_UNCERTAINTY, 0.0, steps)
        out[:, i] = np.sqrt(-2.0 * ll)
    return out


def _exact(m, ping, cands):
    """(C, B) |measured - cast range| per ray."""
    out = np.empty((cands.shape[0], ping.n_rays))
    for c, p in enumerate(cands):
        out[c] = np.abs(ping.ranges - m.raycast(p + ping.offsets, ping.directions).t)
    return out


def test_exact_on_a_plane(plane):
    truth = np.array([200.0, 200.0, float(plane.elevation(200.0, 200.0)) + 20.0])
    ping = _ping(plane, truth)
    rng = np.random.default_rng(1)
    cands = truth + np.column_stack([rng.uniform(-6, 6, (20, 2)), rng.uniform(-2, 2, 20)])
    for steps in (1, 2):
        np.testing.assert_allclose(_residuals(plane, ping, cands, steps),
                                   _exact(plane, ping, cands), atol=1e-6)


def test_close_to_the_cast_near_the_seafloor(hills):
    """On curved relief, 1-2 m from the truth, two Newton steps put every range within
    2 cm of the exact cast's (one step: within 0.5 m)."""
    truth = np.array([200.0, 190.0, float(hills.elevation(200.0, 190.0)) + 20.0])
    ping = _ping(hills, truth)
    rng = np.random.default_rng(2)
    cands = truth + np.column_stack([rng.uniform(-1.5, 1.5, (20, 2)), rng.uniform(-0.5, 0.5, 20)])
    exact = _exact(hills, ping, cands)
    assert np.abs(_residuals(hills, ping, cands, 2) - exact).max() < 0.02
    assert np.abs(_residuals(hills, ping, cands, 1) - exact).max() < 0.5


def test_unplaceable_ends_score_the_floor(hills):
    truth = np.array([200.0, 190.0, float(hills.elevation(200.0, 190.0)) + 20.0])
    ping = _ping(hills, truth)
    rows = np.arange(ping.n_rays)
    off_map = np.array([[-5000.0, 0.0, -40.0], [np.nan, 10.0, -40.0]])
    ll, dz = sounding_loglik(off_map, rows, ping.offsets, ping.directions, ping.ranges,
                             ping.sigmas, False, -8.0, 0.0, True, hills.kernel_arrays,
                             NO_UNCERTAINTY, 0.0)
    assert np.array_equal(ll, np.full(2, -8.0 * rows.size)) and np.array_equal(dz, [0.0, 0.0])


def test_z_profile_is_the_median_vertical_gap(plane):
    """A candidate 1.3 m too high above a plane: every end lies 1.3 m above the seafloor,
    and the profile takes it back down exactly."""
    truth = np.array([200.0, 200.0, float(plane.elevation(200.0, 200.0)) + 20.0])
    ping = _ping(plane, truth)
    rows = np.arange(ping.n_rays)
    ll, dz = sounding_loglik((truth + [0.0, 0.0, 1.3])[None], rows, ping.offsets,
                             ping.directions, ping.ranges, ping.sigmas, False, -8.0, 0.0,
                             True, plane.kernel_arrays, NO_UNCERTAINTY, 0.0)
    assert dz[0] == pytest.approx(-1.3, abs=1e-9)
    assert ll[0] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_threads_give_the_same_values(hills):
    truth = np.array([200.0, 190.0, float(hills.elevation(200.0, 190.0)) + 20.0])
    ping = _ping(hills, truth, noise=0.3)
    rows = np.arange(ping.n_rays)
    n = PARALLEL_MIN_SOUNDINGS // rows.size + 7
    rng = np.random.default_rng(3)
    cands = truth + np.column_stack([rng.uniform(-30, 30, (n, 2)), rng.uniform(-1, 1, n)])
    args = (rows, ping.offsets, ping.directions, ping.ranges, ping.sigmas, True, -8.0, 1.0,
            True, hills.kernel_arrays, NO_UNCERTAINTY, 0.0)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = sounding_loglik(cands, *args)
        numba.set_num_threads(2)
        two = sounding_loglik(cands, *args)
    finally:
        numba.set_num_threads(before)
    assert np.array_equal(one[0], two[0]) and np.array_equal(one[1], two[1])


def test_problem_screen_adds_the_depth_term(hills):
    """``_Problem.screen_many`` is the screen plus the depth measurement's term, as
    ``loglik_many`` adds it."""
    truth = np.array([200.0, 190.0, float(hills.elevation(200.0, 190.0)) + 20.0])
    ping = _ping(hills, truth)
    from dataclasses import replace
    ping_z = replace(ping, z=float(truth[2]), z_sigma=0.1)
    cfg = FixConfig()
    rows = np.arange(ping.n_rays)
    cands = truth + np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.2]])
    a, _ = _Problem(hills, ping, cfg, sigmas=_widened(ping.sigmas, 0.2)).screen_many(
        cands, rows, 1.0, False)
    b, _ = _Problem(hills, ping_z, cfg, sigmas=_widened(ping.sigmas, 0.2)).screen_many(
        cands, rows, 1.0, False)
    assert b[0] == pytest.approx(a[0])
    assert b[1] == pytest.approx(a[1] - 0.5 * (0.2 / 0.1) ** 2)
    assert math.isfinite(a[0])
