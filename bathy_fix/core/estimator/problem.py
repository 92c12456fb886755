"""One ping's likelihood on one map: predicted ranges, log-likelihood, gradient, curvature.

:class:`_Problem` binds a ping, a map and the settings, evaluates the log-likelihood ``L``
of a position over a chosen set of rays (the compiled kernels of
:mod:`bathy_fix.core.likelihood`), scores many candidate positions in one batch, and counts
the rays it casts.

With a per-cell map uncertainty (``BathymetryMap.uncertainty``) the problem's ``sigmas``
are the sensors' alone and the kernels widen each ray by the map sigma at its hit
(:meth:`_Problem.effective`); without one they are widened by the uniform
``FixConfig.map_sigma`` up front (:meth:`_Problem.widen`), as before.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .. import likelihood as _lk
from .. import lm as _lm
from .. import soundings as _snd
from ..bathymetry import BathymetryMap
from .config import FixConfig
from .ping import Ping

__all__: list[str] = []


def _widened(sigmas: np.ndarray, map_sigma: float) -> np.ndarray:
    """(B,) sigmas with the map's own vertical uncertainty ``map_sigma`` added in quadrature."""
    return np.sqrt(sigmas**2 + map_sigma**2) if map_sigma > 0 else sigmas


_NO_M2 = np.zeros(0)  # eval_ping's map-variance output where there is none (left untouched)


class _Eval(NamedTuple):
    loglik: float  # model log-likelihood over active rays (+ depth), missing = floor
    grad: np.ndarray  # (3,) dL/dp over the usable rays (hit, not grazing): what LM climbs
    info: np.ndarray  # (3, 3) Gauss-Newton / IRLS curvature (positive semi-definite)
    t: np.ndarray  # (B,) predicted ranges
    jac: np.ndarray  # (B, 3) dt/dp
    hit: np.ndarray  # (B,) usable for the gradient (hit, not grazing); t finite = predicted
    grad_all: np.ndarray  # (3,) dL/dp of the whole L, grazing rays' residuals included: CG's
    #   line searches climb that L, so its directions must come from this gradient
    m2: np.ndarray | None = None  # (B,) map variance at each hit (m^2), per-cell maps only


class _Problem:
    """Ray casts and likelihood for one ping on one map (counts the rays it casts)."""

    def __init__(self, bmap: BathymetryMap, ping: Ping, cfg: FixConfig,
                 sigmas: np.ndarray | None = None) -> None:
        self.map = bmap
        self.ping = ping
        self.cfg = cfg
        self.laplace = cfg.noise == "laplace"
        #: (B,) the sigmas the likelihood uses: the ping's, or those of the reweighting
        self.sigmas = ping.sigmas if sigmas is None else sigmas
        self.scale = self.sigmas / math.sqrt(2.0) if self.laplace else self.sigmas
        self.ray_casts = 0
        #: the map carries a per-cell uncertainty: the kernels widen each ray at its hit
        self.percell = bmap.uncertainty is not None
        self._unc = bmap.uncertainty_arrays
        #: (measured?, z, sigma) of the depth measurement, as the compiled kernels take it
        self._depth = (np.array([1.0, float(ping.z), float(ping.z_sigma)]) if ping.z is not None
                       else np.zeros(3))

    def widen(self, sigmas: np.ndarray) -> np.ndarray:
        """(B,) sensor sigmas as this problem takes them: widened by the uniform map_sigma
        in quadrature, or as they are on a per-cell map (widened at each hit instead)."""
        return sigmas if self.percell else _widened(sigmas, self.cfg.map_sigma)

    def effective(self, ev: _Eval, sigmas: np.ndarray | None = None) -> np.ndarray:
        """(B,) each ray's total sigma (m) at the point of ``ev``: ``sigmas`` (default this
        problem's) with the map's variance at each hit added on a per-cell map; the
        ``sigmas`` themselves otherwise (the uniform map_sigma is in them already)."""
        sig = self.sigmas if sigmas is None else sigmas
        if not self.percell:
            return sig
        m2 = np.where(np.isfinite(ev.m2), ev.m2, self.cfg.map_sigma**2)
        return np.sqrt(sig**2 + m2)

    def with_sigmas(self, sigmas: np.ndarray) -> _Problem:
        """The same ping, map and settings with other sigmas; the ray count carries on."""
        other = _Problem(self.map, self.ping, self.cfg, sigmas=sigmas)
        other.ray_casts = self.ray_casts
        return other

    def evaluate(self, p: np.ndarray, active: np.ndarray) -> _Eval:
        """Likelihood, gradient and curvature at p over the active rays (bool (B,))."""
        out = self._outputs()
        _lm.eval_point(np.ascontiguousarray(p, dtype=float), *self._ray_args(active), *out)
        self.ray_casts += int(np.count_nonzero(active))
        return self._eval(*out)

    def climb(self, p0: np.ndarray, active: np.ndarray, free: np.ndarray, max_iter: int,
              max_step: float, negligible: float,
              min_reject: float) -> tuple[np.ndarray, _Eval, int, bool]:
        """Levenberg-Marquardt climb of L from p0 (3,) over the ``free`` (bool (3,)) axes and
        the active rays, in one compiled call (:func:`bathy_fix.core.lm.lm_climb`, whose
        docstring has the rule and the settings).  Returns (p, its eval, iterations,
        converged); the rays it casts are counted."""
        p = np.empty(3)
        out = self._outputs()
        it, converged, evals = _lm.lm_climb(
            np.ascontiguousarray(p0, dtype=float), np.ascontiguousarray(free, dtype=np.bool_),
            int(max_iter), float(max_step), float(negligible), float(min_reject),
            *self._ray_args(active), p, *out)
        self.ray_casts += evals * int(np.count_nonzero(active))
        return p, self._eval(*out), int(it), bool(converged)

    def _ray_args(self, active: np.ndarray) -> tuple:
        """The arguments of :func:`bathy_fix.core.lm.eval_point` from the ping's rays to the
        depth term, over the active rays."""
        ping = self.ping
        depth = self._depth
        return (ping.offsets, ping.directions, ping.ranges, self.scale,
                np.ascontiguousarray(active, dtype=np.bool_), self.laplace,
                self.cfg.beam_loglik_floor, self.cfg.min_cos_incidence, self.cfg.max_range,
                *self.map.kernel_arrays, *self._unc, self.cfg.map_sigma, depth)

    def _outputs(self) -> tuple:
        """Fresh output arrays of :func:`bathy_fix.core.lm.eval_point`: predicted ranges (B,),
        Jacobians (B, 3), usability (B,), the sums (16,) and the map variances (B,; empty
        without a per-cell uncertainty, which the kernels then leave untouched)."""
        B = self.ping.n_rays
        return (np.empty(B), np.empty((B, 3)), np.empty(B, dtype=np.bool_), np.empty(16),
                np.full(B, np.nan) if self.percell else _NO_M2)

    def _eval(self, t, jac, hit, sums, m2) -> _Eval:
        """The :class:`_Eval` of one evaluation's outputs (:meth:`_outputs`)."""
        return _Eval(float(sums[0]), sums[1:4].copy(), sums[4:13].reshape(3, 3).copy(), t, jac,
                     hit, sums[13:16].copy(), m2 if self.percell else None)

    def _depth_term(self, cands: np.ndarray) -> np.ndarray | float:
        """The depth measurement's term (C,) of candidates (C, 3) (0 without one), as
        :func:`bathy_fix.core.lm.eval_point` adds it at one point."""
        if self.ping.z is None:
            return 0.0
        ez = float(self.ping.z) - cands[:, 2]
        s = self.ping.z_sigma
        return -np.abs(ez) / (s / math.sqrt(2)) if self.laplace else -0.5 * (ez / s) ** 2

    def loglik_many(self, cands: np.ndarray, rows: np.ndarray, cap: bool,
                    blur: float = 0.0, profile_z: bool = False, cutoff=-np.inf,
                    depth: bool = True, min_parallel: int = _lk.PARALLEL_MIN_RAYS):
        """Log-likelihood of each candidate position (C, 3) over rays ``rows``, one batch.

        Rays that do not hit usably count ``beam_loglik_floor``; with ``cap`` every ray's
        contribution is also floored there (the robust score of the search lattice).
        ``blur`` (m) is added in quadrature to every sigma: a tempered likelihood whose peaks
        are wide enough to be seen from a lattice point ``~blur`` away.  Without ``cap`` and
        ``blur`` this equals ``evaluate(p, active).loglik`` for each candidate.
        With ``profile_z`` the likelihood is profiled over z (first order, see
        :func:`bathy_fix.core.likelihood.lattice_loglik`) and ``(scores, dz)`` is returned.
        ``cutoff`` (scalar or (C,)): candidates that cannot reach it stop early and score
        below it (their value is then only a bound).  ``depth=False`` leaves out the depth
        measurement's term (for a second batch over other rays of the same candidates).
        Batches of ``min_parallel`` rays or more run on the calling thread's numba threads
        (``FixConfig.threads``), with the same values.
        """
        cands = np.ascontiguousarray(cands, dtype=float)
        out = np.empty(cands.shape[0])
        dz = np.zeros(cands.shape[0])
        _lk.lattice_loglik(cands, np.ascontiguousarray(rows, dtype=np.int64),
                           self.ping.offsets, self.ping.directions, self.ping.ranges,
                           self.scale, self.laplace, self.cfg.beam_loglik_floor, bool(cap),
                           float(blur), self.cfg.min_cos_incidence, self.cfg.max_range,
                           *self.map.kernel_arrays, out, profile_z, dz,
                           -np.inf if profile_z else cutoff, min_parallel, self._unc,
                           self.cfg.map_sigma)
        self.ray_casts += cands.shape[0] * rows.size
        if depth:
            out += self._depth_term(cands)
        return (out, dz) if profile_z else out

    def screen_many(self, cands: np.ndarray, rows: np.ndarray, blur: float,
                    profile_z: bool, steps: int = 2) -> tuple[np.ndarray, np.ndarray]:
        """Capped scores (C,) and z shifts (C,) of candidates (C, 3) over rays ``rows`` by the
        sounding screen (:mod:`bathy_fix.core.soundings`: no ray cast, ``steps`` Newton steps
        along each ray from its measured end), with the depth measurement's term; counts no
        ray casts."""
        cands = np.ascontiguousarray(cands, dtype=float)
        scores, dz = _snd.sounding_loglik(cands, rows, self.ping.offsets, self.ping.directions,
                                          self.ping.ranges, self.scale, self.laplace,
                                          self.cfg.beam_loglik_floor, blur, profile_z,
                                          self.map.kernel_arrays, self._unc, self.cfg.map_sigma,
                                          steps)
        return scores + self._depth_term(cands), dz
