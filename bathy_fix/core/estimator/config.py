"""The estimator's settings: :class:`FixConfig`, frozen and validated on construction."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from ..sensors import check_noise

__all__ = ["METHODS", "FixConfig"]

#: Refinement methods: Levenberg-Marquardt, or the paper's Polak-Ribière conjugate gradient.
METHODS = ("lm", "cg")


@dataclass(frozen=True)
class FixConfig:
    """Settings of :func:`estimate_fix` (defaults: the paper's experiment).

    Attributes
    ----------
    noise : "gaussian" (L2) or "laplace" (the paper's L1)
    method : "lm" (Levenberg-Marquardt, default) or "cg" (the paper's Polak-Ribière)
    max_iterations : refinement iterations per start
    cg_rtol : ``method="cg"`` stops when L changes by less than this fraction.  The paper
        used 0.01 % (1e-4), which stops 0.02-0.25 sigma short of the maximum; the default is
        tighter so that CG and LM agree (set 1e-4 to reproduce the paper)
    search_sigmas : the search covers the prior's ellipse out to this many sigmas
    search_step : lattice spacing (m); None = the finest step, not below
        ``search_min_step``, that keeps the lattice within ``search_max_candidates``, but
        never coarser than ``search_max_step``
    search_min_step : finest automatic lattice spacing (m)
    search_max_candidates : the lattice is coarsened to stay below this many candidates,
        down to ``search_max_step``
    search_max_step : coarsest automatic lattice spacing (m): a wider prior region gets more
        candidates instead (the cost of a search then grows with the region's area, up to 16
        times ``search_max_candidates``, a 3-sigma radius of ~500 m; beyond, the step grows).  On
        rough relief the likelihood's peaks are a few metres wide and a coarser lattice
        steps over them: from 300 m off (bench/efficiency.py, 200 pings, Gaussian) a 7.3 m
        step had 10 bad fits (wrong maxima) and 88.5 % success, a 3.5 m step 2 and 94 %
    search_beams : at most this many sonar beams (evenly chosen) score the lattice.  With 16
        the truth's basin ranked 31st to past 200th among the first stage's distinct picks in
        3 of 4 gross search misses from 141 m (bench/efficiency.py), 1st-4th with 24; 24
        also removed the one gross false fix of 500 such searches on seed 11 (196 m off)
    search_coarse_beams : the lattice's coarse stage scores every candidate on this many of
        the search beams (evenly chosen) and the other rays; 0: on all ``search_beams``.
        Only its best candidates (``search_coarse_keep``) are then cast on all of them
    search_screen : the coarse stage scores by the sounding screen
        (:mod:`bathy_fix.core.soundings`: the seafloor's height and slope where each measured
        range puts the beam's end, refined by two Newton steps along the ray; no ray cast,
        about a sixth of a cast's cost) instead of exact casts; the survivors are cast
        exactly either way.  On rough relief the lattice point nearest the truth ranked at
        worst within the best 2.9 % of the lattice (prior sigma 18 m), 0.8 % (141 m off)
        and 1.5 % (300 m off), against 1.8 %, 4.6 % and 3.6 % for exact casts on 12 beams,
        the coarse stage before the screen, at about three times the screen's cost
        (``bench/screen_ranks.py``, 60 searches each; docs/performance.md)
    search_coarse_keep : share of the lattice (of its first ``search_max_candidates``
        candidates; a third of this share beyond) that the coarse stage keeps, at least
        ``20 refine_top``.  With the screen, 0.15 and 0.25 gave the same false fixes (5) and
        successes within 2 pings per case in bench/efficiency.py's 1,600 searches from 141 m
        and 1,600 from 300 m, but with an INS-like prior (sigma 18 m, 300 pings) 0.15 lost
        one success (an ambiguous fix) that 0.20 and 0.25 kept.  0.20 keeps 20 % (prior
        sigma 18 m and 141 m off, sigma 50 m) and 9.8 % (300 m off) of those lattices
    refine_top : number of best, well-separated lattice candidates refined (times the
        lattice's size over ``search_max_candidates`` when ``search_max_step`` makes it larger)
    search_iterations : iterations of the short climb from each lattice start (the best
        maxima then get ``max_iterations``)
    polish_radius : after refinement the best maxima are probed on a horizontal lattice of
        this radius (m) and step ``polish_step`` (m) to escape occlusion-made local maxima
        and find nearby rivals; a bound broader than ``polish_radius / 5`` widens both in
        proportion (the lattice reaches 5 bound sigmas, past the 99.9 % gate); 0 disables
    polish_min_gain : (Gaussian) a polish probe restarts the refinement only if it beats the
        current point by more than this in L.  Smaller gains are the jagged steps of one
        occlusion edge next to the maximum, worth far less than the maximum's own uncertainty
        (a gain of 0.5 is a 1-sigma move), and each restart costs a climb and another probe
        round.  Laplace fits ignore it: the L1 maximum is a kink that the reweighted
        refinement approaches in small steps, so there every gain counts
    z_grid : None, or (half_width, step) in m: the paper's variant, x and y refined at each
        fixed z in ``prior_z +- half_width``
    outlier_sigma : after refinement, rays with |residual| > this many sigmas are dropped
        and the fit repeated (0 disables)
    max_outlier_fraction : more unexplained rays (outliers, or a measured range where the map
        predicts no usable hit) than this fraction makes the fit bad
    min_beams : fewer usable rays than this gives "too_few_beams"
    min_cos_incidence : rays meeting the seafloor more obliquely keep their residual in L
        but add nothing to the gradient or the bound.  Near grazing, dt/dp grows as
        1 / cos(incidence) and holds only within centimetres of an occlusion edge: counting
        it made the bound overconfident where beams graze ridges.  On the shipped map (2000
        local fixes, Gaussian) 0.05 put 2.9 % of ok fixes outside their 99.9 % gate, 0.15
        0.4 %, with as many ok fixes (bench/efficiency.py); the bound is then conservative
        (trace ratio 0.5-0.6 on rough relief, Gaussian, instead of 0.7-0.9)
    fit_alpha : significance of the goodness-of-fit test (chi-square / gamma)
    max_horizontal_sigma : CRLB horizontal 1-sigma above this (m) is "unobservable".  Weak
        relief makes the bound unreliable: on the shipped map (1500 local fixes started 3 m
        off, bench/efficiency.py's setting) 5 of 28 ok fixes with a bound of 2-3 m lay
        outside their 99.9 % gate, 6-22 m off (the likelihood's only maximum, not a missed
        one), against 2 of 173 below 2 m.  Smooth synthetic hills stay consistent to ~3 m
    max_whitened_gradient : (Gaussian) a gradient of L larger than this in CRLB-whitened
        units at the estimate means it sits against an occlusion edge, not at a maximum.
        A safety net only: the polish probes (1/4 to 1 sigma along every principal axis) are
        the convergence test that matters.  At 1.5 it declined 6 % of local fixes on rough
        relief and removed no false one (bench/efficiency.py); gradients of 1.5-3 are the
        common mark of an occlusion-edge maximum that no nearby point beats
    laplace_covariance_scale : the Laplace CRLB (weight 2 / sigma^2) is asymptotic; one
        ping of ~49 rays is not (the median of 49 Laplace draws already has 1.24 x its
        bound's variance), so Laplace fixes report the bound times this; the polish's rival
        gate is that reported covariance's (a maximum inside it is no rival)
    ambiguity_loglik : a distinct maximum whose log posterior (log-likelihood plus the
        prior's log density, when a prior covariance is given) is within this of the fix's
        makes the fix "ambiguous" (5: odds below ~150 : 1).  Distinct: another of the
        search's maxima (see ``ambiguity_distance``), or one climbed from the polish
        micro-lattice that lies outside the fix's 99.9 % gate.  The second kind is what
        made most false fixes on rough relief: a maximum 3-4 m (4-6 sigma) away, as likely
        as the fix (bench/efficiency.py)
    ambiguity_distance : the search's maxima closer than max(this, 3 CRLB sigma) (m) and
        inside the fix's 99.9 % gate count as one
    beam_loglik_floor : during the search, a ray contributes at least this to L (caps the
        penalty of one occluded or missing beam); also the penalty of a ray that does not hit
    max_range : rays are cast at most this far (m)
    threads : threads the estimator may use for its batches (the search lattice, each
        polish round's probes) and its independent climbs (the search's short climbs, the
        three refinements, the rival climbs): 1 (default) = serial, 0 = the calling thread's
        numba setting (``numba.get_num_threads()``: all cores unless the caller set fewer);
        at most the caller's numba setting (numba's pool, ``NUMBA_NUM_THREADS``, unless the
        caller set fewer, as a replay's worker process does).  Results are the same for
        every value, bit for bit: each candidate and each climb is one thread's.  Serial by
        default because two threads pay only where a core is free: on a loaded machine (load
        average 4-5 on 2 cores) they made a closed-loop fix 1.3-1.5 times slower than one
        thread and a search no faster (bench/fix_speed.py)
    map_sigma : vertical uncertainty of the map itself (m), added in quadrature to every
        ray's sigma in the likelihood and in the bound.  The map is not the seafloor: on rough
        relief a 5 m grid misrepresents it by decimetres, and the DVL ray (sigma 0.1 m), which
        alone pins the tightest axis of the bound, is the most affected.  On a map with a
        per-cell uncertainty (``BathymetryMap.with_uncertainty``) it is the floor of the
        map sigma at each hit and the fallback where the map gives none (design §3.7)
    estimate_range_scale : estimate a fourth unknown, the scale ``k`` of every sonar range
        that a sound-speed error makes (``k = c_assumed / c_water``; design §3.8).  The fix
        and its bound are then over (x, y, z, k): ``Fix.range_scale`` and its sigma, and a
        covariance that includes what not knowing ``k`` costs.  The search, the polish and
        the judgement run at ``k = 1`` first
    """

    noise: str = "gaussian"
    method: str = "lm"
    max_iterations: int = 40
    cg_rtol: float = 1e-7
    search_sigmas: float = 3.0
    search_step: float | None = None
    search_min_step: float = 2.0
    search_max_candidates: int = 6000
    search_max_step: float = 3.5
    search_beams: int = 24
    search_coarse_beams: int = 0
    search_screen: bool = True
    search_coarse_keep: float = 0.20
    refine_top: int = 12
    search_iterations: int = 8
    polish_radius: float = 4.5
    polish_step: float = 1.5
    polish_min_gain: float = 0.1
    z_grid: tuple[float, float] | None = None
    outlier_sigma: float = 4.0
    max_outlier_fraction: float = 0.25
    min_beams: int = 8
    min_cos_incidence: float = 0.15
    fit_alpha: float = 1e-3
    max_horizontal_sigma: float = 2.0
    ambiguity_loglik: float = 5.0
    ambiguity_distance: float = 5.0
    beam_loglik_floor: float = -8.0
    max_range: float = 500.0
    map_sigma: float = 0.2
    estimate_range_scale: bool = False
    max_whitened_gradient: float = 4.0
    laplace_covariance_scale: float = 1.6
    threads: int = 1

    def __post_init__(self) -> None:
        check_noise(self.noise, "FixConfig.noise")
        if self.method not in METHODS:
            raise ValueError(f"FixConfig.method must be one of {METHODS}, got {self.method!r}")
        integers = ("max_iterations", "search_iterations", "search_max_candidates",
                    "search_beams", "refine_top", "min_beams")
        for name in integers:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise ValueError(f"FixConfig.{name} must be a positive integer, got {v!r}")
        positive = ("search_min_step", "search_max_step", "polish_step", "search_sigmas",
                    "max_horizontal_sigma", "ambiguity_distance", "max_range",
                    "max_whitened_gradient")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"FixConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.polish_radius >= 0:
            raise ValueError("FixConfig.polish_radius must be >= 0, "
                             f"got {self.polish_radius!r}")
        if self.search_step is not None and not self.search_step > 0:
            raise ValueError("FixConfig.search_step must be > 0 or None, "
                             f"got {self.search_step!r}")
        if not 0 < self.cg_rtol < 1:
            raise ValueError(f"FixConfig.cg_rtol must be in (0, 1), got {self.cg_rtol!r}")
        if not 0 < self.fit_alpha < 1:
            raise ValueError(f"FixConfig.fit_alpha must be in (0, 1), got {self.fit_alpha!r}")
        if not self.search_max_step >= self.search_min_step:
            raise ValueError(f"FixConfig.search_max_step ({self.search_max_step!r}) must be >= "
                             f"search_min_step ({self.search_min_step!r})")
        if not 0 <= self.min_cos_incidence < 1:
            raise ValueError("FixConfig.min_cos_incidence must be in [0, 1)")
        if not 0 <= self.max_outlier_fraction < 1:
            raise ValueError("FixConfig.max_outlier_fraction must be in [0, 1)")
        scale = self.laplace_covariance_scale
        if not (scale >= 1 and math.isfinite(scale)):
            raise ValueError("FixConfig.laplace_covariance_scale must be finite and >= 1, "
                             f"got {self.laplace_covariance_scale!r}")
        if not (self.map_sigma >= 0 and math.isfinite(self.map_sigma)):
            raise ValueError("FixConfig.map_sigma must be finite and >= 0, "
                             f"got {self.map_sigma!r}")
        if not (self.polish_min_gain >= 0 and math.isfinite(self.polish_min_gain)):
            raise ValueError("FixConfig.polish_min_gain must be finite and >= 0, "
                             f"got {self.polish_min_gain!r}")
        if not isinstance(self.estimate_range_scale, (bool, np.bool_)):
            raise ValueError("FixConfig.estimate_range_scale must be a bool, "
                             f"got {self.estimate_range_scale!r}")
        for name in ("search_coarse_beams", "threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"FixConfig.{name} must be an integer >= 0, got {v!r}")
        if not isinstance(self.search_screen, (bool, np.bool_)):
            raise ValueError(f"FixConfig.search_screen must be a bool, got {self.search_screen!r}")
        if not 0 < self.search_coarse_keep <= 1:
            raise ValueError("FixConfig.search_coarse_keep must be in (0, 1], "
                             f"got {self.search_coarse_keep!r}")
        if self.outlier_sigma < 0 or self.ambiguity_loglik < 0:
            raise ValueError("FixConfig.outlier_sigma and ambiguity_loglik must be >= 0")
        if self.beam_loglik_floor >= 0:
            raise ValueError("FixConfig.beam_loglik_floor must be < 0")
        if self.z_grid is not None:
            hw, st = self.z_grid
            if not (hw >= 0 and st > 0):
                raise ValueError("FixConfig.z_grid must be (half_width >= 0, step > 0)")

    def short_climb(self) -> FixConfig:
        """These settings with ``max_iterations = search_iterations``: the short climbs of
        the search's starts and of the polish's rivals (made once per settings, not per
        fix: a validated copy costs ~30 us)."""
        return _short_climb(self)


@lru_cache(maxsize=32)
def _short_climb(cfg: FixConfig) -> FixConfig:
    return replace(cfg, max_iterations=cfg.search_iterations)
