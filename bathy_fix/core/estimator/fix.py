"""The fix: :func:`estimate_fix`, one ping's maximum-likelihood position and its bound."""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numba
import numpy as np

from ..bathymetry import BathymetryMap
from .bound import (UNOBSERVABLE_SIGMA, _information_at, _invert_information, _predicted,
                    _scaled_rays, invert_scaled)
from .config import FixConfig
from .judge import _evidence, judge
from .ping import Ping
from .polish import _polish_best
from .problem import _Problem
from .refine import _climbs, _fit_outliers, _reweighted
from .scale import _scaled_fit
from .search import _starts

__all__ = ["Fix", "estimate_fix"]

#: a range scale further than this from 1 is not a sound-speed error (1400-1600 m/s)
_MAX_SCALE_ERROR = 0.1


@dataclass
class Fix:
    """Result of :func:`estimate_fix`.

    Attributes
    ----------
    position : (3,) ndarray, estimate in the map frame (m)
    covariance : (3, 3) ndarray, CRLB at the estimate (m^2), always finite; with the
        ping's noise model its sigmas are those at the predicted ranges (step 4 of
        :mod:`bathy_fix.core.estimator`)
    ok : bool, safe to fuse (status == "ok")
    status : str, one of STATUSES
    loglik : float, log-likelihood of the measured-sigma fit the judgement compared (model
        terms, constants dropped) at its maximum, i.e. before the reweighting's few-cm move;
        rays dropped as outliers or without a usable predicted hit count ``beam_loglik_floor``
    iterations : int, refinement iterations of the chosen start
    residuals : (B,) ndarray, (d - t) / sigma per ray at the estimate, with the ping's
        (measured) sigmas, NaN where unused
    predicted : (B,) ndarray, predicted ranges at the estimate (m), NaN where no hit; with
        a range scale estimated, as the sonar would measure them (``range_scale`` times the
        geometric range on sonar rays)
    used : (B,) bool ndarray, rays that entered the final fit
    n_used, n_dropped, n_outliers : int; dropped = no measured range
    fit_statistic : float, chi-square (Gaussian) or sum |r|/b (Laplace) over used rays
    fit_pvalue : float, upper-tail probability of that statistic under the model
    hessian_eigenvalues : (3,) ndarray, of the numerical Hessian of L at the estimate in
        CRLB-whitened coordinates (about -1 each for a well-modelled maximum; for Laplace the
        bound before ``laplace_covariance_scale``)
    runner_up : (3,) ndarray or None, strongest distinct competing maximum; runner_up_delta
        its log posterior deficit (log-likelihood plus prior log density)
    candidates : int, lattice candidates scored;  ray_casts : int, rays cast in total
    elapsed : float, wall time (s)
    message : str, a sentence on why the status is what it is
    range_scale : float, the sonar ranges' estimated scale ``k`` (``FixConfig.
        estimate_range_scale``; 1 when not estimated, or when the 4-D fit left the
        plausible scales, 0.9-1.1), and range_scale_sigma its bound's 1-sigma (times
        ``laplace_covariance_scale``'s root for Laplace; NaN when not estimated)
    """

    position: np.ndarray
    covariance: np.ndarray
    ok: bool
    status: str
    loglik: float = float("nan")
    iterations: int = 0
    residuals: np.ndarray = field(default_factory=lambda: np.zeros(0))
    predicted: np.ndarray = field(default_factory=lambda: np.zeros(0))
    used: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    n_used: int = 0
    n_dropped: int = 0
    n_outliers: int = 0
    fit_statistic: float = float("nan")
    fit_pvalue: float = float("nan")
    hessian_eigenvalues: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    runner_up: np.ndarray | None = None
    runner_up_delta: float = float("inf")
    candidates: int = 0
    ray_casts: int = 0
    elapsed: float = 0.0
    message: str = ""
    range_scale: float = 1.0
    range_scale_sigma: float = float("nan")

    @property
    def sigmas(self) -> np.ndarray:
        """(3,) CRLB 1-sigma per axis (m)."""
        return np.sqrt(np.diag(self.covariance))



def _validate_prior(prior_position, prior_covariance):
    p = np.asarray(prior_position, dtype=float).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"prior_position must be a finite (3,) vector, got {prior_position!r}")
    if prior_covariance is None:
        return p, None
    c = np.asarray(prior_covariance, dtype=float)
    if c.shape == (2, 2):
        c3 = np.zeros((3, 3))
        c3[:2, :2] = c
        c3[2, 2] = 1.0
        c = c3
    if c.shape != (3, 3) or not np.all(np.isfinite(c)):
        raise ValueError(f"prior_covariance must be a finite (3, 3) matrix, got shape {c.shape}")
    if not np.all(np.abs(c - c.T) <= 1e-9 + 1e-6 * np.abs(c.T)):  # np.allclose's test
        raise ValueError("prior_covariance must be symmetric")
    w = np.linalg.eigvalsh(c[:2, :2])
    if w.min() <= 0:
        raise ValueError(f"prior_covariance must be positive definite in x, y "
                         f"(eigenvalues {w.tolist()})")
    return p, c


def estimate_fix(bmap: BathymetryMap, ping: Ping, prior_position, prior_covariance=None,
                 config: FixConfig = FixConfig()) -> Fix:
    """Maximum-likelihood vehicle position from one ping, with its CRLB covariance.

    Parameters
    ----------
    bmap : BathymetryMap
    ping : Ping (map-frame rays relative to the vehicle position)
    prior_position : (3,) map-frame position (m): the INS estimate
    prior_covariance : None, or (3, 3) / (2, 2) covariance (m^2) of the prior.  None: refine
        locally from the prior.  Given: search its uncertainty region (config.search_sigmas)
        before refining, and test for competing maxima.
    config : FixConfig

    Returns
    -------
    Fix.  Its covariance is ``crlb`` of the ping at ``Fix.position`` with every sigma widened
    by ``config.map_sigma`` (times ``config.laplace_covariance_scale`` for Laplace noise); with
    ``config.estimate_range_scale`` the (x, y, z) block of the 4-D bound at
    ``Fix.range_scale``.
    Bad data never raises: it gives a status.  Programming errors (wrong shapes, non-finite
    or non-positive-definite prior) raise ValueError.

    Notes
    -----
    The steps are those of :mod:`bathy_fix.core.estimator`, after the refusals (0): the
    starts (1, a search over the prior's region when it is wider than the polish reaches),
    the refinement of each into a candidate (2), the polish of the best two (3), the
    reweighting of the answer and its bound (4), and the judgement (5, at the measured-sigma
    maximum, with the reported covariance).

    The batches (search lattice, polish probes) and the independent climbs run on
    ``config.threads`` threads (0: the calling thread's numba setting), numba's count set for
    this call only and restored after it; the result is the same for every thread count.
    Numba's thread count is per calling thread, so callers in different threads may choose
    differently.
    """
    with _numba_threads(config.threads):
        return _estimate(bmap, ping, prior_position, prior_covariance, config)


@contextmanager
def _numba_threads(n: int):
    """Run the block with ``n`` numba threads (0: unchanged), at most the caller's own
    setting (numba's pool unless the caller set fewer: a replay's worker process keeps to
    its share of the cores)."""
    if n <= 0:
        yield
        return
    before = numba.get_num_threads()
    numba.set_num_threads(max(1, min(n, before)))
    try:
        yield
    finally:
        numba.set_num_threads(before)


def _estimate(bmap: BathymetryMap, ping: Ping, prior_position, prior_covariance,
              config: FixConfig) -> Fix:
    """:func:`estimate_fix` on the threads already chosen."""
    t_start = time.perf_counter()
    p0, cov0 = _validate_prior(prior_position, prior_covariance)
    cfg = config
    prob = _Problem(bmap, ping, cfg)
    prob = prob.with_sigmas(prob.widen(ping.sigmas))
    base = ping.valid.copy()
    n_dropped = int(ping.n_rays - np.count_nonzero(base))

    # 0. refusals: a prior off the map, too few rays with a range
    refusal = _refusal(bmap, p0, base, cfg)
    if refusal is not None:
        return _fix(*refusal, p0, None, t_start, n_dropped=n_dropped, ray_casts=0)

    # 1. starts: the prior, or the best distinct maxima of a search over its region
    prior_sigma = (None if cov0 is None
                   else math.sqrt(float(np.linalg.eigvalsh(cov0[:2, :2]).max())))
    starts, others, n_candidates = _starts(prob, p0, cov0, base, prior_sigma)

    # 2. refinement: every start (at most three) into a candidate, outliers dropped
    fits = _climbs(prob, lambda pr, s: _fit_outliers(pr, s, base, cfg), starts[:3])
    cands = sorted(fits, key=lambda c: -c.score)

    # 3. polish: the answer and its strongest rival
    cands = _polish_best(prob, cands, prior_sigma, base)
    best = cands[0]

    # 4. reweighting: with a noise model the answer moves, and the bound is taken there with
    # the sigmas at its predicted ranges
    final, p, ev, used, bound, pred, scaled = _answer(prob, best)
    cov = bound * cfg.laplace_covariance_scale if final.laplace else bound
    n_used = int(np.count_nonzero(used))
    resid = np.full(ping.n_rays, np.nan)
    resid[used] = (ping.ranges[used] - pred[used]) / prob.effective(ev)[used]

    # 5. judgement, at the measured-sigma maximum it was made for (the reweighting's move is
    # ~0.2 m rms sideways, and on rough relief that alone can carry a ray across an occlusion
    # edge: judged after the move, 24 of 400 rough pings became bad_fit, against 1), with the
    # reported covariance
    rivals = [(c.score, c.position) for c in cands[1:]] + others
    evidence = _evidence(prob, best, n_used, p, cov, rivals, p0, cov0, base)
    status, message = judge(evidence, cfg)
    return _fix(status, message, p, cov, t_start, n_dropped=n_dropped,
                ray_casts=final.ray_casts, loglik=best.score, iterations=best.iterations,
                residuals=resid, predicted=pred, used=used, n_used=n_used,
                n_outliers=evidence.n_outliers, candidates=n_candidates,
                **evidence.fix_fields(), **scaled)


def _answer(prob: _Problem, best):
    """Step 4: the answer and its bound from the polished maximum ``best``.

    Returns (the problem the bound's sigmas belong to, position (3,), its eval, the rays
    used (B,), the bound (3, 3) before the Laplace scale, the predicted ranges (B,), and the
    range-scale fields of the Fix).  With ``estimate_range_scale`` the (x, y, z, k) fit
    (:func:`bathy_fix.core.estimator.scale._scaled_fit`) replaces the reweighting, unless it
    leaves the plausible scales (within 10 % of 1: sound speed is 1400-1600 m/s) or gives a
    non-finite result, when the 3-D answer stands and the scale's fields say so (NaN sigma).
    """
    ping, cfg = prob.ping, prob.cfg
    if cfg.estimate_range_scale:  # (x, y, z, k): the scale's fit replaces the reweighting
        sf = _scaled_fit(prob, best.position, best.active)
        c4 = invert_scaled(sf.info)
        if (abs(sf.scale - 1.0) <= _MAX_SCALE_ERROR and np.all(np.isfinite(sf.position))
                and np.all(np.isfinite(c4))):
            used = best.active & np.isfinite(sf.ev.t)
            factor = cfg.laplace_covariance_scale if prob.laplace else 1.0
            scaled = dict(range_scale=sf.scale, range_scale_sigma=math.sqrt(factor * c4[3, 3]))
            return (prob, sf.position, sf.ev, used, c4[:3, :3].copy(),
                    _predicted(sf.ev.t, sf.scale, _scaled_rays(ping)), scaled)
    final, p, ev, used = prob, best.position, best.ev, best.used
    if ping.range_cv is not None:
        final, p, ev = _reweighted(prob, best.position, best.ev, best.active)
        used = best.active & np.isfinite(ev.t)
    bound = _invert_information(_information_at(final, ev, used))
    return final, p, ev, used, bound, ev.t, {}


def _refusal(bmap: BathymetryMap, p0: np.ndarray, base: np.ndarray,
             cfg: FixConfig) -> tuple[str, str] | None:
    """``(status, message)`` of a ping refused before any work, or None."""
    if not bool(bmap.contains(p0[0], p0[1])):
        return "off_map", (f"prior position ({p0[0]:.1f}, {p0[1]:.1f}) is not on the map (or "
                           "lies in a hole)")
    if np.count_nonzero(base) < cfg.min_beams:
        return "too_few_beams", (f"{np.count_nonzero(base)} rays with a range, need "
                                 f"{cfg.min_beams}")
    return None


def _fix(status: str, message: str, position: np.ndarray, covariance: np.ndarray | None,
         t_start: float, **fields) -> Fix:
    """The :class:`Fix`; no covariance: the regularised bound of no information."""
    if covariance is None:
        covariance = np.eye(3) * UNOBSERVABLE_SIGMA**2
    return Fix(position=position, covariance=covariance, ok=status == "ok", status=status,
               elapsed=time.perf_counter() - t_start, message=message, **fields)
