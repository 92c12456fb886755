"""The judgement of a fix: the statuses, the evidence they are decided on, and the tests.

:func:`_evidence` gathers, at the measured-sigma maximum, what the tests look at (usable
rays, the goodness of fit, the curvature and gradient of L, the bound, the strongest
distinct rival by posterior odds); :func:`judge` turns it into ``(status, message)``.  Only
``"ok"`` is safe to fuse.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special

from .bound import _GATE_3D
from .config import FixConfig
from .problem import _Eval, _Problem
from .refine import _Candidate

__all__ = ["STATUSES", "judge"]

#: Statuses a fix can have; only "ok" is safe to fuse.
STATUSES = ("ok", "ambiguous", "unobservable", "bad_fit", "not_converged", "too_few_beams",
            "off_map")


@dataclass(frozen=True)
class _Evidence:
    """What the judgement of one fix looks at.

    Counts are rays.  The fit figures (from ``sigma_h`` on) are gathered only when enough
    rays are used (``min_beams``); until then they keep their defaults.

    Attributes
    ----------
    n_valid : rays with a measured range
    n_used : rays in the final fit with a predicted range at the reported position
    n_judged : the same at the measured-sigma maximum, which the tests judge
    n_outliers : rays dropped as outliers
    sigma_h : horizontal 1-sigma (m) of the reported covariance (largest eigenvalue)
    fit_statistic, fit_pvalue : the goodness-of-fit test (:func:`_fit_test`)
    hessian : (3, 3) whitened Hessian of L at the maximum, from the polish's probes
    converged : the optimiser's own convergence flag
    whitened_gradient : (3,) gradient of L in covariance-whitened units (Gaussian fits
        without a z grid; None otherwise)
    runner_up, runner_up_delta, runner_up_distance : the strongest distinct rival maximum,
        its log posterior deficit and its horizontal distance (m) from the fix, or None
    """

    n_valid: int
    n_used: int
    n_judged: int
    n_outliers: int
    sigma_h: float = float("nan")
    fit_statistic: float = float("nan")
    fit_pvalue: float = float("nan")
    hessian: np.ndarray | None = None
    converged: bool = False
    whitened_gradient: np.ndarray | None = None
    runner_up: np.ndarray | None = None
    runner_up_delta: float = float("inf")
    runner_up_distance: float = float("nan")

    def fix_fields(self) -> dict:
        """The :class:`~bathy_fix.core.estimator.Fix` fields this evidence holds (none of the
        fit's when too few rays were used)."""
        if self.hessian is None:
            return {}
        H = self.hessian
        out = dict(fit_statistic=self.fit_statistic, fit_pvalue=self.fit_pvalue,
                   hessian_eigenvalues=np.linalg.eigvalsh(0.5 * (H + H.T)))
        if self.runner_up is not None:
            out.update(runner_up=self.runner_up, runner_up_delta=self.runner_up_delta)
        return out


def judge(e: _Evidence, cfg: FixConfig) -> tuple[str, str]:
    """``(status, message)`` of a fix from its evidence: the first test that fails, or ok.

    In order: enough usable rays; the bound observable (horizontal 1-sigma at most
    ``max_horizontal_sigma``); few unexplained rays (outliers, or a measured range where the
    map predicts no usable hit); residuals consistent with the noise model; a local maximum
    (whitened Hessian concave along every principal axis; for Gaussian fits also a small
    whitened gradient); no distinct maximum with comparable posterior odds.
    """
    n = min(e.n_used, e.n_judged)
    if n < cfg.min_beams:
        return "too_few_beams", (f"only {n} rays hit the map usably at the estimate, need "
                                 f"{cfg.min_beams}")
    if e.sigma_h > cfg.max_horizontal_sigma:
        return "unobservable", (f"CRLB horizontal 1-sigma {e.sigma_h:.1f} m exceeds "
                                f"{cfg.max_horizontal_sigma} m: the seafloor here does not fix "
                                "x, y")
    n_unexplained = e.n_valid - e.n_judged  # outliers plus rays the map cannot explain
    if n_unexplained > cfg.max_outlier_fraction * e.n_valid:
        return "bad_fit", (f"{n_unexplained} of {e.n_valid} measured rays are unexplained at "
                           f"the estimate ({e.n_outliers} outliers, "
                           f"{n_unexplained - e.n_outliers} with no predicted hit)")
    if e.fit_pvalue < cfg.fit_alpha:
        return "bad_fit", (f"residuals inconsistent with the {cfg.noise} noise model "
                           f"(statistic {e.fit_statistic:.1f} over {e.n_judged} rays, "
                           f"p = {e.fit_pvalue:.2g})")
    # Concave along each principal axis at the 1/2-sigma scale.  The cross terms are left
    # out of the verdict: on rough relief occlusion jumps make them noise (reported anyway).
    curvature = np.diag(e.hessian)
    if not bool(np.all(curvature < 0)):
        return "not_converged", ("refinement did not reach a local maximum (whitened "
                                 f"curvature {np.round(curvature, 3).tolist()}, optimiser "
                                 f"converged={e.converged})")
    g_w = e.whitened_gradient
    if g_w is not None and float(np.linalg.norm(g_w)) > cfg.max_whitened_gradient:
        return "not_converged", ("the estimate sits against an occlusion edge, not at a "
                                 f"maximum (whitened gradient {np.round(g_w, 2).tolist()})")
    if e.runner_up is not None and e.runner_up_delta < cfg.ambiguity_loglik:
        return "ambiguous", (f"a distinct maximum {e.runner_up_distance:.1f} m away has "
                             f"posterior odds only exp({e.runner_up_delta:.2f}) below the fix")
    return "ok", f"{e.n_used} rays, CRLB horizontal 1-sigma {e.sigma_h:.2f} m"


def _evidence(j_prob: _Problem, best: _Candidate, n_used: int, p: np.ndarray,
              cov: np.ndarray, rivals: list[tuple[float, np.ndarray]], p0: np.ndarray,
              cov0: np.ndarray | None, base: np.ndarray) -> _Evidence:
    """The evidence on the fix ``best``, reported at ``p`` with covariance ``cov``.

    ``j_prob`` is the measured-sigma problem ``best`` was found on; ``n_used`` the rays used
    at ``p``; ``rivals`` the other maxima as ``(score, point)``; ``p0``, ``cov0`` the prior.
    """
    cfg = j_prob.cfg
    j_used = best.used
    counts = dict(n_valid=int(np.count_nonzero(base)), n_used=n_used,
                  n_judged=int(np.count_nonzero(j_used)),
                  n_outliers=int(np.count_nonzero(base & ~best.active)))
    if min(n_used, counts["n_judged"]) < cfg.min_beams:
        return _Evidence(**counts)
    stat, pval = _fit_test(j_prob, best.ev, j_used)
    sig_h = math.sqrt(max(np.linalg.eigvalsh(cov[:2, :2]).max(), 0.0))
    g_w = None
    if not j_prob.laplace and cfg.z_grid is None:  # L1's gradient is a sign sum, and a z
        # grid holds z off its optimum: neither is zero at its answer
        w_c, v_c = np.linalg.eigh(cov)
        g_w = (v_c * np.sqrt(np.maximum(w_c, 0.0))).T @ best.ev.grad
    near = best.near_rival
    if near is not None:  # L on the fix's active rays: add the floors of its dropped rays
        near = (near[0] + cfg.beam_loglik_floor * counts["n_outliers"], near[1])
    runner, delta = _strongest_rival(cfg, best.score, p, cov, sig_h, rivals, near, p0, cov0)
    far = float("nan") if runner is None else float(np.hypot(*(runner[:2] - p[:2])))
    return _Evidence(**counts, sigma_h=sig_h, fit_statistic=stat, fit_pvalue=pval,
                     hessian=best.hessian, converged=best.converged, whitened_gradient=g_w,
                     runner_up=runner, runner_up_delta=delta, runner_up_distance=far)


def _strongest_rival(cfg: FixConfig, ll: float, p: np.ndarray, cov: np.ndarray, sig_h: float,
                     rivals: list[tuple[float, np.ndarray]],
                     near: tuple[float, np.ndarray] | None, p0: np.ndarray,
                     cov0: np.ndarray | None) -> tuple[np.ndarray | None, float]:
    """The rival with the highest posterior odds against the fix at ``p`` (score ``ll``),
    and its log posterior deficit (inf without one).

    Rivals: the distinct ones of ``rivals`` (the search's other maxima, as (score, point)),
    and the polish's ``near`` one (outside the fix's gate already; its L over the fix's rays).

    Maxima are compared by posterior odds: likelihood times the prior's density (the prior
    only weighs the competitors; the fix itself stays the ML estimate).  A rival is distinct
    when it lies farther than max(ambiguity_distance, 3 sigma_h) or outside the fix's 99.9 %
    gate (as the polish's rivals are): two of the search's maxima 2.8 and 4.2 m apart, each
    outside the other's gate and 2.1 and 1.5 nats apart, were otherwise one maximum, and the
    likelier, the wrong one, an ok fix (bench/efficiency.py, 141 m, seed 2007: pings 164, 429).
    """
    sep = max(cfg.ambiguity_distance, 3.0 * sig_h)
    cinv = None if cov0 is None else np.linalg.inv(cov0[:2, :2])

    def logprior(q: np.ndarray) -> float:
        if cinv is None:
            return 0.0
        dq = q[:2] - p0[:2]
        return -0.5 * float(dq @ cinv @ dq)

    info = np.linalg.inv(cov)

    def distinct(q: np.ndarray) -> bool:
        dq = q - p
        return bool(np.hypot(dq[0], dq[1]) > sep or float(dq @ info @ dq) > _GATE_3D)

    candidates = [(q_ll, q) for q_ll, q in rivals if distinct(q)]
    if near is not None:
        candidates.append(near)
    runner, delta = None, float("inf")
    for q_ll, q in candidates:
        d = (ll + logprior(p)) - (q_ll + logprior(q))
        if d < delta:
            runner, delta = q, d
    return runner, delta


def _fit_test(prob: _Problem, ev: _Eval, used: np.ndarray) -> tuple[float, float]:
    """Goodness-of-fit statistic and its upper-tail p-value over the used rays."""
    rows = np.flatnonzero(used)
    e = prob.ping.ranges[rows] - ev.t[rows]
    n = rows.size
    if prob.percell:
        sig = prob.effective(ev)[rows]
        s = float(np.sum(np.abs(e) / (sig / np.sqrt(2.0)) if prob.laplace else (e / sig) ** 2))
        dof = max(n - 1.5, 1.0) if prob.laplace else max(n - 3, 1)
        return s, float(special.gammaincc(dof, s) if prob.laplace else special.chdtrc(dof, s))
    if prob.laplace:
        # |e|/b ~ Exp(1) per ray; the sum ~ Gamma(n); 3 fitted parameters lower it a little.
        s = float(np.sum(np.abs(e) / prob.scale[rows]))
        return s, float(special.gammaincc(max(n - 1.5, 1.0), s))  # = stats.gamma.sf, 30x faster
    s = float(np.sum((e / prob.scale[rows]) ** 2))
    return s, float(special.chdtrc(max(n - 3, 1), s))  # = stats.chi2.sf(s, n - 3)


