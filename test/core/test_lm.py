"""The compiled Levenberg-Marquardt climb (bathy_fix.core.lm) against the Python loop it
replaced, kept here as the slow reference: the same rule step for step, each evaluation by
``_Problem.evaluate``."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from bathy_fix.core import likelihood as lk
from bathy_fix.core import terrain
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.core.estimator import FixConfig
from bathy_fix.core.estimator import refine
from bathy_fix.core.estimator.problem import _Problem, _widened
from bathy_fix.core.montecarlo import model_ping

REPO = Path(__file__).resolve().parents[2]


def _reference_lm(prob, p0, active, free, max_iter):
    """The Python Levenberg-Marquardt of bathy_fix before the compiled climb."""
    p = p0.astype(float).copy()
    ev = prob.evaluate(p, active)
    lam, nu, last_gain = 1e-3, 2.0, math.inf
    free = np.ascontiguousarray(free, dtype=np.bool_)
    step = np.empty(3)
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        improved = False
        for _ in range(6):
            solved, predicted, nstep = lk.damped_step(ev.info, ev.grad, free, lam,
                                                      refine._MAX_STEP, step)
            if not solved:
                lam *= nu
                nu *= 2.0
                continue
            q = p + step
            ev_q = prob.evaluate(q, active)
            gain = ev_q.loglik - ev.loglik
            if gain >= 0.0:
                p, ev = q, ev_q
                improved = True
                creeping = gain < refine._NEGLIGIBLE_GAIN and gain > 0.1 * last_gain
                last_gain = gain
                if nstep < 1e-9 or gain < 1e-10 or (lam >= 1.0 and gain < 1e-2) or creeping:
                    converged = True
                rho = gain / predicted if predicted > 0 else 1.0
                lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-9)
                nu = 2.0
                break
            if predicted < refine._NEGLIGIBLE_GAIN:
                break
            lam = max(lam * nu, refine._MIN_REJECT_DAMPING)
            nu *= 2.0
        if not improved:
            converged = True
            break
        if converged:
            break
    return p, ev, it, converged


@pytest.fixture(scope="module")
def demo_map():
    return BathymetryMap.from_file(REPO / "maps" / "demo_bay.tif")


def _cases(m, n, seed):
    rng = np.random.default_rng(seed)
    xmin, xmax, ymin, ymax = terrain.DEMO_REGIONS["rough"].bounds
    out = []
    for _ in range(n):
        x, y = rng.uniform(xmin + 60, xmax - 60), rng.uniform(ymin + 60, ymax - 60)
        truth = np.array([x, y, float(m.elevation(x, y)) + 20.0])
        ping = model_ping(m, truth, rng)[0]
        start = truth + np.r_[rng.normal(0, 4.0, 2), rng.normal(0, 1.0)]
        out.append((truth, ping, start))
    return out


@pytest.mark.parametrize("noise, depth", [("gaussian", False), ("laplace", False),
                                          ("gaussian", True), ("laplace", True)])
def test_compiled_climb_follows_the_python_loop(demo_map, noise, depth):
    """Rough relief, starts ~4 m off, 8 and 40 iterations, x-y only and all three axes:
    the same end point (to 1e-9 m: the damping's cube may round differently in the last
    bit), iterations, convergence, L and ray count."""
    cfg = FixConfig(noise=noise)
    for truth, ping, start in _cases(demo_map, 6, seed=11):
        if depth:
            ping = replace(ping, z=float(truth[2]) + 0.05, z_sigma=0.1)
        prob = _Problem(demo_map, ping, cfg, sigmas=_widened(ping.sigmas, cfg.map_sigma))
        for max_iter in (8, 40):
            for free in (np.ones(3, bool), np.array([True, True, False])):
                ref = _Problem(demo_map, ping, cfg, sigmas=prob.sigmas)
                fast = _Problem(demo_map, ping, cfg, sigmas=prob.sigmas)
                p1, ev1, it1, c1 = _reference_lm(ref, start, ping.valid, free, max_iter)
                p2, ev2, it2, c2 = refine._lm(fast, start, ping.valid, free, max_iter)
                np.testing.assert_allclose(p2, p1, atol=1e-9, rtol=0)
                assert (it2, c2) == (it1, c1)
                assert ev2.loglik == pytest.approx(ev1.loglik, abs=1e-9)
                np.testing.assert_allclose(ev2.info, ev1.info, rtol=1e-9, atol=1e-9)
                np.testing.assert_array_equal(ev2.hit, ev1.hit)
                assert fast.ray_casts == ref.ray_casts


def test_climb_on_a_per_cell_map(demo_map):
    """With a per-cell uncertainty the climb's evaluation carries the map variances (NaN on
    rays without a hit or inactive), as ``evaluate`` gives them at the same point."""
    m = demo_map.with_uncertainty(np.full(demo_map.z.shape, 0.35))
    cfg = FixConfig()
    truth, ping, start = _cases(m, 1, seed=4)[0]
    active = ping.valid.copy()
    active[:3] = False
    prob = _Problem(m, ping, cfg)
    p, ev, _, _ = refine._lm(prob, start, active, np.ones(3, bool), 20)
    again = prob.evaluate(p, active)
    np.testing.assert_array_equal(ev.m2, again.m2)
    assert np.all(np.isnan(ev.m2[:3]))
    assert ev.loglik == again.loglik
