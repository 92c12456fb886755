"""Climbing the likelihood: Levenberg-Marquardt, the paper's conjugate gradient, outliers.

:func:`_refine` climbs from a start with the configured method (and the paper's z-grid
variant); :func:`_fit_outliers` refines, drops the rays beyond ``outlier_sigma`` and refines
again, giving a :class:`_Candidate`; :func:`_reweighted` moves the answer by the effect of
taking the sonar sigmas at the predicted ranges (step 4 of :mod:`bathy_fix.core.estimator`).
"""

from __future__ import annotations

import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, TypeVar

import numba
import numpy as np

from .bound import _information_at, _invert_information
from .config import FixConfig
from .problem import _Eval, _Problem

__all__: list[str] = []

_T = TypeVar("_T")
_R = TypeVar("_R")
_POOL: ThreadPoolExecutor | None = None
_POOL_PID = -1
_POOL_LOCK = threading.Lock()
_POOL_PREFIX = "bathy_fix_climb"

_MAX_STEP = 5.0  # m, longest refinement step: the quadratic model is only locally valid
# A rejected step whose predicted gain in L is below this ends the refinement: at an occlusion
# kink the model keeps predicting gains the jagged likelihood does not give, and damping
# further only buys statistically meaningless gains at the price of one ray cast each.
_NEGLIGIBLE_GAIN = 1e-3
_MIN_REJECT_DAMPING = 1.0  # lambda after a rejected step: (H + diag H) halves a GN step
#: a residual beyond this many outlier_sigma at a climb's start is gross (:func:`_inliers_at`)
_GROSS = 2.0
#: reweighting (step 4): a ray's sigma is taken at most this many sigmas from its measurement
_REWEIGHT_CLIP = 2.0
#: ... and its correction is not taken beyond this (m): measured rms 0.2 m sideways, 0.08 m in
#: z on rough relief; a longer step (an unobservable axis: flat floor) is not this correction
_REWEIGHT_MAX_STEP = 1.0


@dataclass
class _Candidate:
    """A maximum of L on its way to becoming the fix, or a rival of it.

    Attributes
    ----------
    score : float, L over the active rays with every ray of the base set that the fit dropped
        as an outlier counted at ``beam_loglik_floor`` (:func:`_fit_score`): comparable
        between candidates with different active rays
    position : (3,) ndarray, map frame (m)
    ev : _Eval at ``position`` over ``active``
    iterations : int, refinement iterations spent on it
    converged : bool, the last refinement's own convergence flag
    active : (B,) bool ndarray, the rays in the fit (the base set less its outliers)
    hessian : (3, 3) ndarray or None, the whitened Hessian of L from the polish's probes
        (None until polished)
    near_rival : ``(loglik, point)`` or None, the polish's best maximum outside the 99.9 %
        gate, L over this candidate's active rays
    """

    score: float
    position: np.ndarray
    ev: _Eval
    iterations: int
    converged: bool
    active: np.ndarray
    hessian: np.ndarray | None = None
    near_rival: tuple[float, np.ndarray] | None = None

    @property
    def used(self) -> np.ndarray:
        """(B,) bool: active rays with a predicted range."""
        return self.active & np.isfinite(self.ev.t)


def _lm(prob: _Problem, p0: np.ndarray, active: np.ndarray, free: np.ndarray,
        max_iter: int) -> tuple[np.ndarray, _Eval, int, bool]:
    """Levenberg-Marquardt maximisation of L over the free axes. Returns p, eval, iters, conv.

    One compiled call (:meth:`_Problem.climb`, :func:`bathy_fix.core.lm.lm_climb`): steps of
    at most ``_MAX_STEP``, the damping by Nielsen's rule, a rejected step damped to at least
    ``_MIN_REJECT_DAMPING`` at once, and the climb ends on gains below ``_NEGLIGIBLE_GAIN``
    that fall only linearly (creeping along an occlusion or grazing edge, or Gauss-Newton's
    linear rate with non-zero residuals: what is left to gain is then negligible too; near a
    zero-residual maximum the gains fall quadratically and it goes on to machine precision).
    """
    return prob.climb(p0, active, free, max_iter, _MAX_STEP, _NEGLIGIBLE_GAIN,
                      _MIN_REJECT_DAMPING)


def _cg(prob: _Problem, p0: np.ndarray, active: np.ndarray, free: np.ndarray,
        max_iter: int) -> tuple[np.ndarray, _Eval, int, bool]:
    """The paper's Polak-Ribière conjugate gradient; stops when L changes < cfg.cg_rtol."""
    from scipy.optimize import minimize_scalar

    p = p0.astype(float).copy()
    ev = prob.evaluate(p, active)
    g = ev.grad_all * free
    dirn = g.copy()
    converged = False
    it = 0
    for it in range(1, 10 * max_iter + 1):
        nd = float(np.linalg.norm(dirn))
        if nd < 1e-12:
            converged = True
            break
        u = dirn / nd

        def neg(a, p=p, u=u):
            return -prob.evaluate(p + a * u, active).loglik

        # Bracket along the ascent direction, then Brent's line search.
        res = minimize_scalar(neg, bounds=(0.0, 20.0), method="bounded",
                              options={"xatol": 1e-4})
        q = p + res.x * u
        ev_q = prob.evaluate(q, active)
        if ev_q.loglik < ev.loglik:
            converged = True
            break
        change = abs(ev_q.loglik - ev.loglik) / max(abs(ev.loglik), 1e-12)
        g_new = ev_q.grad_all * free
        beta = max(0.0, float(g_new @ (g_new - g)) / max(float(g @ g), 1e-300))
        dirn = g_new + beta * dirn
        p, ev, g = q, ev_q, g_new
        if change < prob.cfg.cg_rtol:
            converged = True
            break
    return p, ev, it, converged


def _climbs(prob: _Problem, work: Callable[[_Problem, _T], _R], items: list[_T]) -> list[_R]:
    """``[work(prob, item) for item in items]``: independent climbs, spread over the calling
    thread's numba threads (:attr:`FixConfig.threads`) when there are several.

    Each climb's own problem counts its rays, added to ``prob``'s after: the results and the
    count are those of the serial loop, bit for bit (a climb is deterministic and shares
    nothing).  The climbs are Python loops around compiled kernels that release the GIL
    (the ray casts, the damped steps): two threads overlap the casts of one with the other's
    Python, not the Python parts.
    """
    n = min(numba.get_num_threads(), len(items))
    if n <= 1 or threading.current_thread().name.startswith(_POOL_PREFIX):
        # (a climb inside a climb runs serially: a worker waiting on the pool could wait on
        # itself)
        return [work(prob, item) for item in items]
    subs = [prob.with_sigmas(prob.sigmas) for _ in items]
    for sub in subs:
        sub.ray_casts = 0
    groups = [list(range(g, len(items), n)) for g in range(n)]

    def run(group: list[int]) -> list[_R]:
        return [work(subs[i], items[i]) for i in group]

    pool = _pool()
    futures = [pool.submit(run, g) for g in groups[1:]]
    done = {0: run(groups[0])}
    for k, f in enumerate(futures, start=1):
        done[k] = f.result()
    out: list = [None] * len(items)
    for k, group in enumerate(groups):
        for i, r in zip(group, done[k]):
            out[i] = r
    prob.ray_casts += sum(sub.ray_casts for sub in subs)
    return out


def _pool() -> ThreadPoolExecutor:
    """The climbs' worker threads (numba's pool size less the caller), made on first use and
    again in a forked child (a fork keeps the executor but not its threads)."""
    global _POOL, _POOL_PID
    with _POOL_LOCK:
        if _POOL is None or _POOL_PID != os.getpid():
            _POOL = ThreadPoolExecutor(max_workers=max(1, numba.config.NUMBA_NUM_THREADS - 1),
                                       thread_name_prefix=_POOL_PREFIX)
            _POOL_PID = os.getpid()
        return _POOL


def _refine(prob: _Problem, p0: np.ndarray, active: np.ndarray, cfg: FixConfig):
    """Refine from p0 with the configured method (and z-grid variant). -> p, ev, iters, conv."""
    method = _lm if cfg.method == "lm" else _cg
    if cfg.z_grid is None:
        return method(prob, p0, active, np.ones(3, bool), cfg.max_iterations)
    hw, st = cfg.z_grid
    zs = p0[2] + np.arange(-hw, hw + 0.5 * st, st)
    best = None
    total = 0
    for z in zs:
        q0 = p0.copy()
        q0[2] = z
        res = method(prob, q0, active, np.array([True, True, False]), cfg.max_iterations)
        total += res[2]
        if best is None or res[1].loglik > best[1].loglik:
            best = res
    return best[0], best[1], total, best[3]

def _inliers_at(prob: _Problem, p: np.ndarray, base: np.ndarray) -> np.ndarray:
    """The rays of ``base`` (bool (B,)) less those beyond ``_GROSS`` x ``outlier_sigma`` at
    ``p`` (3,): ``base`` itself (the same object) when there are none, when outlier_sigma is
    0, or when fewer than ``min_beams`` would remain.

    The climbs from a start are also made on these (:func:`_fit_outliers`, the search's
    short climbs): one gross outlier drags a plain-L climb off its basin.  The README's example
    mission, 116.5 s: a ray 22 sigma out at the truth's lattice point pulled its short climb
    0.8 m down in z onto a ledge (L -240, robust -52.5, against -25.3 at the truth's maximum)
    and its full refinement 16 m away, so the truth's maximum was never refined and an ok fix
    16.8 m off took its place.  Only gross residuals count: at a lattice point metres off,
    occlusion jumps put a ray beyond outlier_sigma at 87 % of the starts (beyond twice it at
    32 %; INS-like prior sigma 18 m, rough relief), and a false detection short of the
    seafloor, the kind that drags hardest, is beyond twice it below 0.71 of the range.
    """
    cfg = prob.cfg
    if cfg.outlier_sigma <= 0:
        return base
    ev = prob.evaluate(p, base)
    r = np.abs(prob.ping.ranges - ev.t) / prob.effective(ev)
    out = base & np.isfinite(ev.t) & (r > _GROSS * cfg.outlier_sigma)
    if not out.any() or np.count_nonzero(base & ~out) < cfg.min_beams:
        return base
    return base & ~out


def _fit_score(ev: _Eval, active: np.ndarray, base: np.ndarray, cfg: FixConfig) -> float:
    """L of a fit over its active rays, each ray of ``base`` it dropped as an outlier counting
    ``beam_loglik_floor``: comparable across active sets."""
    return ev.loglik + cfg.beam_loglik_floor * int(np.count_nonzero(base & ~active))


def _fit_outliers(prob: _Problem, p: np.ndarray, base: np.ndarray,
                  cfg: FixConfig) -> _Candidate:
    """Refine from p over the rays ``base``, drop rays beyond outlier_sigma, refine again
    (at most 3 rounds).

    When rays of ``base`` are grossly out at p already (:func:`_inliers_at`), the same is
    also done starting without them (each round then takes back those that the new point
    explains), and the better of the two fits by :func:`_fit_score` is kept: one gross
    outlier can drag the plain climb off its basin, while at a start metres off an occlusion
    jump puts good rays far out too, and dropping them alone lost the truth's maximum (an ok
    fix 4.3 m off, L 5 below the truth's, INS-like prior sigma 18 m, rough relief).
    """
    cand = _fit_from(prob, p, base, base, cfg)
    inliers = _inliers_at(prob, p, base)
    if inliers is base:
        return cand
    other = _fit_from(prob, p, base, inliers, cfg)
    return other if other.score > cand.score else cand


def _fit_from(prob: _Problem, p: np.ndarray, base: np.ndarray, active: np.ndarray,
              cfg: FixConfig) -> _Candidate:
    """:func:`_fit_outliers` from p starting on the rays ``active`` (within ``base``); the
    rays of ``base`` left out at the start come back once a round's point explains them."""
    held = base & ~active
    p, ev, iters, conv = _refine(prob, p, active, cfg)
    if cfg.outlier_sigma > 0:
        for _ in range(3):
            r = np.abs(prob.ping.ranges - ev.t) / prob.effective(ev)
            out = active & np.isfinite(ev.t) & (r > cfg.outlier_sigma)
            back = np.zeros_like(held)
            if held.any():
                ev_h = prob.evaluate(p, held)
                r_held = np.abs(prob.ping.ranges - ev_h.t) / prob.effective(ev_h)
                back = held & (r_held <= cfg.outlier_sigma)
                held &= ~back
            if not (out.any() or back.any()):
                break
            active = (active & ~out) | back
            p, ev, more, conv = _refine(prob, p, active, cfg)
            iters += more
    return _Candidate(_fit_score(ev, active, base, cfg), p, ev, iters, conv, active)


def _reweighted(prob: _Problem, p: np.ndarray, ev: _Eval, active: np.ndarray):
    """Step 4 of :mod:`bathy_fix.core.estimator`: the answer with the sonar sigmas taken at
    the ranges predicted at p.  Returns (the problem with those sigmas, p, its eval).

    One Newton step on the change of weights alone, ``dp = J_new^-1 (g_new - g_old)`` with
    both gradients at p over the same rays (``ev``'s ranges and Jacobian: no extra cast):
    where the measured-sigma refinement stopped is kept, only the weights' effect on the
    maximum is added.  It is of order ``2 cv^2`` times the ranges, centimetres, a gain in L
    below the refinement's negligible-gain stops, and a re-climb on the jagged L of rough
    relief mostly rejects its own first step (in a trial, 125 of 150 rough pings), so it is
    not re-climbed.  A step longer than one sigma of the new bound is not such a correction and
    is not taken.  It moves z in the z-grid variant too: the grid is how that variant
    searches z, the weights' effect is the same for every method.  Every sigma is widened by
    the map's (``FixConfig.map_sigma``, or the per-cell one at each hit) in quadrature.
    """
    ping = prob.ping
    sig_old = prob.effective(ev)
    # the model's sigma at the predicted range, but no further than _REWEIGHT_CLIP measured
    # sigmas from the measured range: where the prediction jumped to another ridge its sigma
    # says nothing about this ray, and the change of weight would grow with the residual cubed
    reach = _REWEIGHT_CLIP * ping.sigmas
    t_c = np.clip(ev.t, ping.ranges - reach, ping.ranges + reach)
    new = prob.with_sigmas(prob.widen(ping.sigmas_at(np.where(np.isfinite(ev.t), t_c, np.nan))))
    sig_new = new.effective(ev)
    rows = active & ev.hit
    r = ping.ranges[rows] - ev.t[rows]
    if new.laplace:  # L1's gradient: sign(r) / b per ray, b = sigma / sqrt(2)
        dw = math.sqrt(2.0) * np.sign(r) * (1.0 / sig_new[rows] - 1.0 / sig_old[rows])
    else:
        dw = r * (1.0 / sig_new[rows] ** 2 - 1.0 / sig_old[rows] ** 2)
    dg = ev.jac[rows].T @ dw
    J = _information_at(new, ev, active)
    dp = _invert_information(J) @ dg  # regularised: finite where J is singular (flat floor)
    if not (np.all(np.isfinite(dp)) and float(dp @ J @ dp) <= 1.0
            and float(np.linalg.norm(dp)) <= _REWEIGHT_MAX_STEP):
        dp = np.zeros(3)
    q = p + dp
    ev_q = new.evaluate(q, active)
    # the bound at q: the model's sigmas at q's predicted ranges, unclipped, as crlb() takes
    # them, so that Fix.covariance is crlb(...) at Fix.position
    return new.with_sigmas(prob.widen(ping.sigmas_at(ev_q.t))), q, ev_q

