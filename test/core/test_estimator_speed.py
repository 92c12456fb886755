"""The estimator's fast paths: threads, fused probe batches, the coarse-to-fine lattice.

Every fast path here claims the same answer as the slow one it replaces; each test checks
that against the slow route itself (serial kernels, one batch per probe kind, ``np.median``,
every candidate scored on every beam), bit for bit where the claim is bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numba
import numpy as np
import pytest

from bathy_fix.core import likelihood as lk
from bathy_fix.core import terrain
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.core.estimator import FixConfig, estimate_fix
from bathy_fix.core.estimator import search as search_mod
from bathy_fix.core.estimator.ping import SONAR
from bathy_fix.core.estimator.problem import _Problem, _widened
from bathy_fix.core.montecarlo import model_ping

REPO = Path(__file__).resolve().parents[2]
ALTITUDE = 20.0


@pytest.fixture(scope="module")
def demo_map():
    return BathymetryMap.from_file(REPO / "maps" / "demo_bay.tif")


def _rough_pings(m: BathymetryMap, n: int, seed: int):
    """(truths (n, 3), pings) on the demo map's rough region, 20 m above the seafloor."""
    rng = np.random.default_rng(seed)
    xmin, xmax, ymin, ymax = terrain.DEMO_REGIONS["rough"].bounds
    x = rng.uniform(xmin + 60, xmax - 60, n)
    y = rng.uniform(ymin + 60, ymax - 60, n)
    truths = np.column_stack([x, y, m.elevation(x, y) + ALTITUDE])
    return truths, [model_ping(m, t, rng)[0] for t in truths], rng


def _same_fix(a, b) -> bool:
    return (a.status == b.status and np.array_equal(a.position, b.position)
            and np.array_equal(a.covariance, b.covariance) and a.loglik == b.loglik
            and a.runner_up_delta == b.runner_up_delta and a.ray_casts == b.ray_casts
            and np.array_equal(a.hessian_eigenvalues, b.hessian_eigenvalues))


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_parallel_fixes_equal_serial_bit_for_bit(demo_map):
    """threads=2 (the lattice and the polish probes spread over threads) gives the fix of
    threads=1, bit for bit: local (EKF-like prior), INS-like (a search every ping) and from
    141 m off; and the caller's numba thread count is restored."""
    truths, pings, rng = _rough_pings(demo_map, 6, seed=17)
    before = numba.get_num_threads()
    for k, (truth, ping) in enumerate(zip(truths, pings)):
        sig = (0.7, 15.0, 50.0)[k % 3]
        a = rng.uniform(0.0, 2.0 * np.pi)
        off = 2.0 * sig if sig > 1 else 0.7
        start = truth + np.array([off * math.cos(a), off * math.sin(a), 0.3])
        cov = np.diag([sig**2, sig**2, 1.0])
        one = estimate_fix(demo_map, ping, start, cov, FixConfig(threads=1))
        two = estimate_fix(demo_map, ping, start, cov, FixConfig(threads=2))
        assert _same_fix(one, two), (k, one.status, two.status, one.position - two.position)
        assert numba.get_num_threads() == before
    assert one.candidates > 0  # the last ping (sigma 50 m) searched


def test_lattice_cutoff_per_candidate_equals_separate_batches(demo_map):
    """One batch with a cutoff per candidate (the polish's fused probes) gives, candidate by
    candidate, what separate batches with one scalar cutoff each give, in serial and parallel
    kernels alike; a candidate stopped early reports a value below its cutoff."""
    truths, pings, rng = _rough_pings(demo_map, 1, seed=5)
    prob = _Problem(demo_map, pings[0], FixConfig())
    rows = np.flatnonzero(pings[0].valid)
    pts = truths[0] + np.column_stack([rng.normal(0, 2.0, (600, 2)), rng.normal(0, 0.3, 600)])
    exact = prob.loglik_many(pts, rows, cap=False)
    cut = np.quantile(exact, 0.5) + rng.normal(0, 3.0, pts.shape[0])
    cut[:100] = -np.inf
    groups = np.array_split(np.arange(pts.shape[0]), 6)
    cut_g = np.concatenate([np.full(g.size, cut[g[0]]) for g in groups])
    for min_parallel in (1, 10**9):  # parallel, serial
        fused = prob.loglik_many(pts, rows, cap=False, cutoff=cut_g, min_parallel=min_parallel)
        separate = np.concatenate([prob.loglik_many(pts[g], rows, cap=False, cutoff=cut_g[g[0]],
                                                    min_parallel=min_parallel) for g in groups])
        assert np.array_equal(fused, separate)
        above = exact >= cut_g
        assert np.array_equal(fused[above], exact[above])
        assert np.all(fused[~above] < cut_g[~above])


@pytest.mark.parametrize("n", [1, 2, 7, 24, 25, 49])
def test_median_shift_is_numpys_median(n):
    """The lattice's z profile takes the median of the per-ray shifts without allocating:
    the same value as np.median (mean of the middle two for even n), ties included."""
    rng = np.random.default_rng(n)
    es = rng.normal(0.0, 3.0, n)
    es[: n // 3] = es[0]  # ties
    ds = rng.uniform(0.5, 2.0, n)
    ws = np.empty(n)

    @numba.njit
    def med(es, ds, n, ws):
        return lk._median_shift(es, ds, n, ws)

    assert med(es, ds, n, ws) == np.median(es / ds)


@pytest.mark.parametrize("screen", [True, False])
def test_coarse_stage_keeps_the_best_and_scores_them_in_full(demo_map, screen):
    """The lattice's coarse stage: every candidate scored on search_coarse_beams beams (by
    the sounding screen, or by exact casts), the best _coarse_keep of them cast on every
    beam (the same values as scoring all in full), the rest -inf; without a coarse stage
    (search_coarse_beams=0 and no screen) all are scored in full."""
    truths, pings, _ = _rough_pings(demo_map, 1, seed=9)
    ping = pings[0]
    # the screen on every search beam (the default), or exact casts on 12 of them
    cfg = FixConfig(search_screen=screen, search_coarse_beams=0 if screen else 12)
    prob = _Problem(demo_map, ping, cfg, sigmas=_widened(ping.sigmas, cfg.map_sigma))
    cov = np.diag([18.0**2, 18.0**2])
    xy, step = search_mod._lattice(truths[0][:2], cov, cfg)
    cands = np.column_stack([xy, search_mod._candidate_z(prob, xy, truths[0][2])])
    sonar = np.flatnonzero(ping.valid & (ping.kinds == SONAR))
    sonar = sonar[np.linspace(0, sonar.size - 1, cfg.search_beams).round().astype(int)]
    others = np.flatnonzero(ping.valid & (ping.kinds != SONAR))
    full, dz_full = prob.loglik_many(cands, np.union1d(sonar, others), cap=True,
                                     blur=0.5 * step, profile_z=True)
    scores, dz = search_mod._score_lattice(prob, cands, sonar, others, 0.5 * step, True)
    kept = np.isfinite(scores)
    assert kept.sum() == search_mod._coarse_keep(cfg, cands.shape[0]) < cands.shape[0]
    assert np.array_equal(scores[kept], full[kept]) and np.array_equal(dz[kept], dz_full[kept])
    assert np.all(dz[~kept] == 0.0)
    coarse = np.union1d(sonar, others) if screen else np.union1d(
        sonar[np.linspace(0, sonar.size - 1, cfg.search_coarse_beams).round().astype(int)],
        others)
    if screen:
        first, _ = prob.screen_many(cands, coarse, 0.5 * step, True)
    else:
        first, _ = prob.loglik_many(cands, coarse, cap=True, blur=0.5 * step, profile_z=True)
    assert first[kept].min() >= first[~kept].max()  # the best of the coarse scores
    off = _Problem(demo_map, ping, replace(cfg, search_coarse_beams=0, search_screen=False),
                   sigmas=prob.sigmas)
    all_s, _ = search_mod._score_lattice(off, cands, sonar, others, 0.5 * step, True)
    assert np.array_equal(all_s, full)


def test_coarse_keep_grows_slower_than_the_lattice():
    cfg = FixConfig()
    assert search_mod._coarse_keep(cfg, 100) == 100
    assert search_mod._coarse_keep(cfg, 1000) == 240  # at least 20 refine_top
    assert search_mod._coarse_keep(cfg, 2000) == 400
    assert search_mod._coarse_keep(cfg, 6000) == 1200
    assert search_mod._coarse_keep(cfg, 24000) == 1200 + 1200  # a third of the share beyond


def test_search_with_a_depth_measurement(demo_map):
    """A ping that measures z (depth sensor) and comes with a prior covariance is searched
    (at 618cf0e the lattice's scores were unpacked as (scores, dz) without the z profile,
    and such a ping raised ValueError)."""
    truths, pings, _ = _rough_pings(demo_map, 1, seed=3)
    ping = replace(pings[0], z=float(truths[0][2]), z_sigma=0.1)
    fix = estimate_fix(demo_map, ping, truths[0] + np.array([5.0, 5.0, 0.0]),
                       np.diag([10.0**2, 10.0**2, 1.0]))
    assert fix.candidates > 0
    if fix.ok:
        e = fix.position - truths[0]
        assert float(e @ np.linalg.solve(fix.covariance, e)) < 16.27


@pytest.mark.parametrize("kwargs, match", [
    (dict(threads=-1), "threads"),
    (dict(threads=1.5), "threads"),
    (dict(search_coarse_beams=-1), "search_coarse_beams"),
    (dict(search_coarse_keep=0.0), "search_coarse_keep"),
    (dict(search_coarse_keep=1.5), "search_coarse_keep"),
    (dict(search_screen=1), "search_screen"),
])
def test_fix_config_rejects_bad_speed_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FixConfig(**kwargs)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_climbs_on_threads_equal_the_serial_loop(demo_map):
    """refine._climbs: independent climbs on 2 threads give the serial loop's results and
    ray count, in order; a climb that climbs again inside runs serially (no wait on itself)."""
    from bathy_fix.core.estimator.fix import _numba_threads
    from bathy_fix.core.estimator.refine import _climbs, _refine

    truths, pings, rng = _rough_pings(demo_map, 1, seed=21)
    cfg = FixConfig()
    starts = [truths[0] + np.r_[rng.normal(0, 2.0, 2), 0.0] for _ in range(5)]
    active = pings[0].valid.copy()

    def work(pr, s):
        return _refine(pr, s, active, cfg)

    serial = _Problem(demo_map, pings[0], cfg)
    expected = [work(serial, s) for s in starts]
    threaded = _Problem(demo_map, pings[0], cfg)
    with _numba_threads(2):
        got = _climbs(threaded, work, starts)
        casts = threaded.ray_casts
        nested = _climbs(threaded, lambda pr, s: _climbs(pr, work, [s, s])[1], starts[:2])
    assert len(got) == len(starts) and casts == serial.ray_casts > 0
    for (p, ev, it, conv), (q, evq, itq, convq) in zip(expected, got):
        assert np.array_equal(p, q) and ev.loglik == evq.loglik and (it, conv) == (itq, convq)
    assert np.array_equal(nested[0][0], expected[0][0])
    assert np.array_equal(nested[1][0], expected[1][0])


def test_polish_probes_in_exit_order_equal_the_pings_order(demo_map, monkeypatch):
    """polish._exit_order (the rays worst fitted at p first) changes only the order of each
    probe's sum: a round's best probe, its Hessian probes and the rival lattice's values above
    their floor are those of the ping's own ray order (to rounding), and the probes that stop
    early stop after fewer rays than in the ping's order."""
    from bathy_fix.core.estimator import polish
    from bathy_fix.core.estimator.refine import _fit_outliers

    truths, pings, rng = _rough_pings(demo_map, 4, seed=29)
    cfg = FixConfig()
    fewer = moved = 0
    for truth, ping in zip(truths, pings):
        prob = _Problem(demo_map, ping, cfg)
        prob = prob.with_sigmas(prob.widen(ping.sigmas))
        base = ping.valid.copy()
        fit = _fit_outliers(prob, truth + np.r_[rng.normal(0, 0.7, 2), 0.2], base, cfg)
        rows = np.flatnonzero(fit.active)
        order = polish._exit_order(prob, fit.ev, rows)
        assert sorted(order.tolist()) == rows.tolist()
        sig = prob.effective(fit.ev)[order]
        bad = np.abs(ping.ranges[order] - fit.ev.t[order]) / sig
        bad = np.where(np.isfinite(bad), bad, np.inf)
        assert np.all(np.diff(bad) <= 0)  # no-hit rays first, then by |residual| / sigma

        args = (prob, fit.position, fit.ev, fit.active, base, 0.7, cfg.polish_min_gain)
        ours = polish._probe(*args)
        with monkeypatch.context() as mp:
            mp.setattr(polish, "_exit_order", lambda pr, ev, r: r)
            theirs = polish._probe(*args)
        # the best probe counts only when it beats p (below, a stopped probe's partial sum)
        beats = theirs.best_ll > fit.ev.loglik + cfg.polish_min_gain
        assert (ours.best_ll > fit.ev.loglik + cfg.polish_min_gain) == beats
        if beats:
            assert np.array_equal(ours.best, theirs.best)
            assert ours.best_ll == pytest.approx(theirs.best_ll, abs=1e-9)
        moved = moved + int(beats)
        np.testing.assert_allclose(ours.f_near, theirs.f_near, atol=1e-9)
        live = theirs.ring.outside_ll > theirs.ring.floor
        np.testing.assert_allclose(ours.ring.outside_ll[live], theirs.ring.outside_ll[live],
                                   atol=1e-9)
        assert np.all(ours.ring.outside_ll[~live] < ours.ring.floor)

        # rays each probe of the micro-lattice casts before its running sum falls below
        # the cutoff (L(p) + gain inside the gate, the floor outside), in either order
        pts = np.concatenate([ours.ring.inside, ours.ring.outside])
        cut = np.r_[np.full(len(ours.ring.inside), fit.ev.loglik + cfg.polish_min_gain),
                    np.full(len(ours.ring.outside), ours.ring.floor)]
        if len(pts) == 0:
            continue
        terms = np.column_stack([prob.loglik_many(pts, rows[k:k + 1], cap=False, depth=False)
                                 for k in range(rows.size)])

        def cast(idx):
            before = np.cumsum(np.c_[np.zeros(len(pts)), terms[:, idx][:, :-1]], axis=1)
            stop = before < cut[:, None]
            return np.where(stop.any(axis=1), stop.argmax(axis=1), rows.size).sum()

        where = {r: k for k, r in enumerate(rows.tolist())}
        fewer += cast(np.array([where[r] for r in order.tolist()])) < cast(np.arange(rows.size))
    assert fewer >= 3
    assert moved >= 1  # a probe beat its p: the best probe compared too
