"""Maximum-likelihood position fix from one ping, and its Cramér-Rao bound (eqs 16-25).

Model (DESIGN.md 3.5)
---------------------
A ping is B rays (sonar beams, the DVL altitude as a ray straight down, ...) with map-frame
offsets from the vehicle position and unit directions, measured ranges ``d_i`` and standard
deviations ``sigma_i``; optionally a direct measurement of z (depth sensor).  For a vehicle
position ``p`` the predicted ranges ``t_i(p)`` come from the exact ray caster, and

* Gaussian: ``L = -sum (d_i - t_i)^2 / (2 sigma_i^2)``, Fisher weight ``1/sigma_i^2``;
* Laplace (the paper's L1): ``L = -sum |d_i - t_i| / b_i``, ``b_i = sigma_i / sqrt(2)``,
  Fisher weight ``1/b_i^2 = 2/sigma_i^2``.

The Fisher information is ``J = sum w_i grad t_i grad t_i^T`` and the CRLB is ``J^-1``.

The estimator
-------------
1. **Search** (when a prior covariance is given): a lattice over the prior's uncertainty
   ellipse (default 3 sigma) in x, y; each candidate's z comes from the DVL altitude (or the
   depth measurement, or the prior); the likelihood of every candidate is evaluated with one
   batched ray cast, with each beam's contribution capped so that occlusion jumps do not
   veto the right place.  The best few well-separated candidates are refined.
2. **Refinement**: Levenberg-Marquardt on the analytic Jacobian (Gauss-Newton steps; for
   Laplace, iteratively reweighted), or the paper's Polak-Ribière conjugate gradient
   (``method="cg"``), or the paper's z-grid variant (x, y refined at each of a set of fixed z).
   Beams beyond ``outlier_sigma`` are then dropped and the fit repeated.
3. **Polish**: probes at 1/2 and 1 sigma along the bound's principal axes and a micro-lattice
   of radius ``polish_radius`` (at least 5 bound sigmas) around the answer; a better probe
   restarts the refinement (occlusion edges make L jagged, with local maxima a climb cannot
   leave).  Rays dropped as outliers still count in that comparison, at least the floor each.
   The final round's 1/2-sigma probes give the whitened Hessian, its micro-lattice the
   nearby rivals.
4. **Judgement**: enough usable beams; converged; a local maximum (whitened Hessian of L
   concave along every principal axis); residuals consistent with the noise model
   (chi-square / gamma test); the bound observable (horizontal 1-sigma below
   ``max_horizontal_sigma``); no competing maximum with comparable posterior odds, neither
   among the search's other maxima nor next to the fix outside its own 99.9 % gate.
   ``Fix.ok`` only when all hold.
5. **Reweighting** (pings with a noise model, ``Ping.range_cv``: every ping
   :func:`ping_from_beams` builds): the answer moves by the effect of taking each sonar
   sigma at the range *predicted* there instead of the measured one (one Newton step,
   :func:`_reweighted`), and the bound is taken at the moved answer with those sigmas.  With
   ``sigma = cv * d`` from the measurement the weights follow the noise (a short range gets
   a small sigma, a large weight): the Gaussian estimate then behaves as if every range were
   ``2 cv^2`` (0.5 %) short, which at the paper's cv put z 0.06 m (0.3 sigma) low and, fused
   at 10 Hz, made the EKF overconfident.  The search and the judgement (step 4, and the
   residuals reported) keep the measured sigmas at the measured-sigma maximum: their scores
   must not move with the position they compare.  A noise-free ping is unchanged
   (predicted = measured).

The covariance reported is the CRLB at the estimate; when the information is singular it is
regularised to stay finite (``UNOBSERVABLE_SIGMA``) and the fix is not ok.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
from scipy import special, stats

from . import likelihood as _lk
from .bathymetry import BathymetryMap

__all__ = [
    "DVL",
    "SONAR",
    "STATUSES",
    "UNOBSERVABLE_SIGMA",
    "Fix",
    "FixConfig",
    "Ping",
    "cep",
    "crlb",
    "error_ellipse",
    "estimate_fix",
    "fisher_information",
    "ping_from_beams",
    "range_sigmas",
]

#: Kinds of ray in a ping.
SONAR = 0
DVL = 1

#: Statuses a fix can have; only "ok" is safe to fuse.
STATUSES = ("ok", "ambiguous", "unobservable", "bad_fit", "not_converged", "too_few_beams",
            "off_map")

#: A singular information matrix is regularised so that no axis exceeds this 1-sigma (m).
UNOBSERVABLE_SIGMA = 1.0e4

_NOISE = ("gaussian", "laplace")
_MAX_STEP = 5.0  # m, longest refinement step: the quadratic model is only locally valid
# A rejected step whose predicted gain in L is below this ends the refinement: at an occlusion
# kink the model keeps predicting gains the jagged likelihood does not give, and damping
# further only buys statistically meaningless gains at the price of one ray cast each.
_NEGLIGIBLE_GAIN = 1e-3
_GATE_3D = float(stats.chi2.ppf(0.999, 3))  # 99.9 % gate of a 3-D Gaussian (16.27)
#: the polish micro-lattice reaches at least this many bound sigmas (past the 99.9 % gate)
_RING_GATE_SIGMAS = 5.0
_RIVAL_MARGIN = 5.0  # a micro-lattice point this far below a rival's maximum may still climb it
# The rival of a search is polished only within this (plus ambiguity_loglik) of the answer's
# L: polish gains above 20 were not seen (bench/efficiency.py), and the priors of two points in
# a 3-sigma region differ by at most 4.5
_RIVAL_POLISH_MARGIN = 25.0
# search_max_step holds the lattice fine up to this many times search_max_candidates (a prior
# 3-sigma radius of ~500 m); beyond, the step coarsens again, so that one ping's search stays
# near a second instead of growing with the region's area without bound
_LATTICE_GROWTH_CAP = 16
#: reweighting (step 5): a ray's sigma is taken at most this many sigmas from its measurement
_REWEIGHT_CLIP = 2.0
#: ... and its correction is not taken beyond this (m): measured rms 0.2 m sideways, 0.08 m in
#: z on rough relief; a longer step (an unobservable axis: flat floor) is not this correction
_REWEIGHT_MAX_STEP = 1.0
_MIN_REJECT_DAMPING = 1.0  # lambda after a rejected step: (H + diag H) halves a GN step
_METHODS = ("lm", "cg")


# ----------------------------------------------------------------------------- measurements
@dataclass(frozen=True)
class Ping:
    """One ping's measurements, in the map frame.

    Parameters
    ----------
    offsets : (B, 3) ndarray, ray origin minus vehicle position, map frame (m): the rotated
        lever arms of the sensors
    directions : (B, 3) ndarray, unit ray directions, map frame
    ranges : (B,) ndarray, measured one-way ranges (m); NaN / inf / <= 0 = no detection
        (such rays are dropped and counted, not an error)
    sigmas : (B,) ndarray, range standard deviations (m), finite and > 0
    kinds : (B,) int ndarray, SONAR (0) or DVL (1) per ray; default all SONAR
    z : float or None, a direct measurement of the vehicle's map-frame z (m, up), e.g. from
        a depth sensor referred to the map datum
    z_sigma : float, its standard deviation (m)
    stamp : float, ping time (s); informational
    range_cv, range_sigma_min : None, or (B,) arrays: the noise model the sigmas came from,
        ``sigma_i = max(range_cv_i * range_i, range_sigma_min_i)`` (``range_cv_i = 0``: a
        fixed sigma, e.g. the DVL's).  When given, :func:`estimate_fix` and :func:`crlb` take
        the sigmas at the *predicted* ranges (:meth:`sigmas_at`, module docstring step 5);
        None keeps ``sigmas`` as they are.
    """

    offsets: np.ndarray
    directions: np.ndarray
    ranges: np.ndarray
    sigmas: np.ndarray
    kinds: np.ndarray | None = None
    z: float | None = None
    z_sigma: float = 0.1
    stamp: float = float("nan")
    range_cv: np.ndarray | None = None
    range_sigma_min: np.ndarray | None = None

    def __post_init__(self) -> None:
        d = np.asarray(self.directions, dtype=float)
        if d.ndim != 2 or d.shape[1] != 3:
            raise ValueError(f"Ping.directions must have shape (B, 3), got {d.shape}")
        b = d.shape[0]
        off = np.asarray(self.offsets, dtype=float)
        if off.shape == (3,):
            off = np.broadcast_to(off, (b, 3))
        if off.shape != (b, 3):
            raise ValueError(f"Ping.offsets must have shape ({b}, 3), got {off.shape}")
        if not (np.all(np.isfinite(off)) and np.all(np.isfinite(d))):
            raise ValueError("Ping.offsets and Ping.directions must be finite")
        n = np.linalg.norm(d, axis=1)
        if np.any(np.abs(n - 1.0) > 1e-6):
            raise ValueError("Ping.directions must be unit vectors "
                             f"(row norms {n.min():.6g} .. {n.max():.6g})")
        r = np.asarray(self.ranges, dtype=float).reshape(-1)
        if r.shape != (b,):
            raise ValueError(f"Ping.ranges must have shape ({b},), got {r.shape}")
        s = np.asarray(self.sigmas, dtype=float)
        if s.ndim == 0:
            s = np.full(b, float(s))
        if s.shape != (b,):
            raise ValueError(f"Ping.sigmas must have shape ({b},), got {s.shape}")
        if not np.all(np.isfinite(s) & (s > 0)):
            raise ValueError("Ping.sigmas must be finite and > 0 "
                             f"(bad at rows {np.flatnonzero(~(np.isfinite(s) & (s > 0)))[:5].tolist()})")
        k = np.zeros(b, dtype=np.int8) if self.kinds is None else np.asarray(self.kinds, np.int8)
        if k.shape != (b,):
            raise ValueError(f"Ping.kinds must have shape ({b},), got {k.shape}")
        if self.z is not None:
            if not math.isfinite(float(self.z)):
                raise ValueError("Ping.z must be finite or None")
            if not (math.isfinite(float(self.z_sigma)) and float(self.z_sigma) > 0):
                raise ValueError("Ping.z_sigma must be finite and > 0")
        object.__setattr__(self, "offsets", np.ascontiguousarray(off))
        object.__setattr__(self, "directions", np.ascontiguousarray(d))
        object.__setattr__(self, "ranges", r)
        object.__setattr__(self, "sigmas", s)
        object.__setattr__(self, "kinds", k)
        if (self.range_cv is None) != (self.range_sigma_min is None):
            raise ValueError("Ping.range_cv and Ping.range_sigma_min go together (both or "
                             "neither)")
        if self.range_cv is not None:
            cv = np.asarray(self.range_cv, dtype=float)
            smin = np.asarray(self.range_sigma_min, dtype=float)
            cv = np.full(b, float(cv)) if cv.ndim == 0 else cv
            smin = np.full(b, float(smin)) if smin.ndim == 0 else smin
            if cv.shape != (b,) or smin.shape != (b,):
                raise ValueError(f"Ping.range_cv and range_sigma_min must have shape ({b},), "
                                 f"got {cv.shape} and {smin.shape}")
            if not (np.all(np.isfinite(cv) & (cv >= 0)) and np.all(np.isfinite(smin)
                                                                     & (smin > 0))):
                raise ValueError("Ping.range_cv must be finite and >= 0, range_sigma_min "
                                 "finite and > 0")
            object.__setattr__(self, "range_cv", cv)
            object.__setattr__(self, "range_sigma_min", smin)

    def sigmas_at(self, t: np.ndarray) -> np.ndarray:
        """(B,) sigmas at ranges ``t`` (e.g. predicted): the noise model where ``range_cv``
        is positive and ``t`` finite, ``sigmas`` elsewhere (and everywhere without a model)."""
        if self.range_cv is None:
            return self.sigmas
        t = np.asarray(t, dtype=float)
        model = (self.range_cv > 0) & np.isfinite(t)
        tm = np.where(model, np.abs(t), 0.0)
        return np.where(model, np.maximum(self.range_cv * tm, self.range_sigma_min),
                        self.sigmas)

    @property
    def n_rays(self) -> int:
        return self.ranges.size

    @property
    def valid(self) -> np.ndarray:
        """(B,) bool: rays with a usable measured range (finite and > 0)."""
        return np.isfinite(self.ranges) & (self.ranges > 0)


def range_sigmas(ranges, cv: float = 0.05, sigma_min: float = 0.1) -> np.ndarray:
    """Sonar range standard deviations ``max(cv * d, sigma_min)`` from the MEASURED ranges.

    Taking sigma from the measurement (not the prediction) keeps the weights fixed while the
    position moves: the search and the judgement use these.  The final refinement takes them
    at the predicted ranges instead (:meth:`Ping.sigmas_at`; the module docstring's step 5
    says why).  Non-finite ranges get ``sigma_min`` (they are dropped anyway).
    """
    if not (cv >= 0 and sigma_min > 0):
        raise ValueError(f"need cv >= 0 and sigma_min > 0, got cv={cv}, sigma_min={sigma_min}")
    d = np.asarray(ranges, dtype=float)
    s = np.where(np.isfinite(d), cv * np.abs(d), sigma_min)
    return np.maximum(s, sigma_min)


def ping_from_beams(beam_dirs_sensor, ranges, *, mount_xyz, mount_rotation, attitude_q,
                    eta: float = 0.0, range_cv: float = 0.05, range_sigma_min: float = 0.1,
                    altitude: float | None = None, dvl_mount_xyz=(0.0, 0.0, 0.0),
                    dvl_sigma: float = 0.1, z: float | None = None, z_sigma: float = 0.1,
                    stamp: float = float("nan"), beam_noise_gain=None) -> Ping:
    """Build a Ping from sonar beams in the sensor frame plus the DVL altitude.

    Parameters
    ----------
    beam_dirs_sensor : (B, 3) unit beam vectors in the sonar frame (FLU), e.g. from
        :func:`bathy_fix.core.frames.cone_beams` or ``plane_beams``
    ranges : (B,) measured sonar ranges (m), NaN / inf = no detection
    mount_xyz : (3,) sonar lever arm in base_link (FLU, m)
    mount_rotation : (3, 3) sonar frame -> base_link rotation
    attitude_q : (4,) vehicle attitude quaternion (x, y, z, w), base_link -> true ENU
    eta : grid convergence (rad, paper sign); 0 if the heading is grid-referenced
    range_cv, range_sigma_min : sonar noise model ``sigma = max(cv d, sigma_min)``
    altitude : DVL altitude (m) or None; modelled as a ray straight down from the DVL
    dvl_mount_xyz : (3,) DVL lever arm in base_link (m)
    dvl_sigma : DVL altitude standard deviation (m)
    z, z_sigma : optional direct measurement of the vehicle's map-frame z and its sigma
    beam_noise_gain : None, or (B,) finite factors > 0 multiplying each sonar beam's sigma
        (its ``range_cv`` and ``range_sigma_min`` alike): beams weaker than the nominal one
        that ``range_cv`` describes
    """
    from .frames import beams_to_map, down_ray

    off, dirs = beams_to_map(beam_dirs_sensor, mount_xyz, mount_rotation, attitude_q, eta)
    r = np.asarray(ranges, dtype=float).reshape(-1)
    if r.shape != (dirs.shape[0],):
        raise ValueError(f"ranges has {r.size} values for {dirs.shape[0]} beams")
    sig = range_sigmas(r, range_cv, range_sigma_min)
    kinds = np.zeros(r.size, dtype=np.int8)
    cv = np.full(r.size, float(range_cv))
    smin = np.full(r.size, float(range_sigma_min))
    if beam_noise_gain is not None:
        g = np.asarray(beam_noise_gain, dtype=float).reshape(-1)
        if g.shape != r.shape:
            raise ValueError(f"beam_noise_gain has {g.size} values for {r.size} beams")
        if not np.all(np.isfinite(g) & (g > 0)):
            raise ValueError("beam_noise_gain must be finite and > 0 (bad at beams "
                             f"{np.flatnonzero(~(np.isfinite(g) & (g > 0)))[:5].tolist()})")
        sig, cv, smin = sig * g, cv * g, smin * g
    if altitude is not None:
        o_dvl, d_dvl = down_ray(dvl_mount_xyz, attitude_q, eta)
        off = np.vstack([off, o_dvl[None]])
        dirs = np.vstack([dirs, d_dvl[None]])
        r = np.append(r, float(altitude))
        sig = np.append(sig, float(dvl_sigma))
        kinds = np.append(kinds, np.int8(DVL))
        cv = np.append(cv, 0.0)  # the DVL's sigma is fixed
        smin = np.append(smin, float(dvl_sigma))
    return Ping(offsets=off, directions=dirs, ranges=r, sigmas=sig, kinds=kinds, z=z,
                z_sigma=z_sigma, stamp=stamp, range_cv=cv, range_sigma_min=smin)


# ----------------------------------------------------------------------------- config/result
@dataclass(frozen=True)
class FixConfig:
    """Settings of :func:`estimate_fix` (defaults: the paper's experiment, DESIGN.md 4).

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
    map_sigma : vertical uncertainty of the map itself (m), added in quadrature to every
        ray's sigma in the likelihood and in the bound.  The map is not the seafloor: on rough
        relief a 5 m grid misrepresents it by decimetres, and the DVL ray (sigma 0.1 m), which
        alone pins the tightest axis of the bound, is the most affected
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
    max_whitened_gradient: float = 4.0
    laplace_covariance_scale: float = 1.6

    def __post_init__(self) -> None:
        if self.noise not in _NOISE:
            raise ValueError(f"FixConfig.noise must be one of {_NOISE}, got {self.noise!r}")
        if self.method not in _METHODS:
            raise ValueError(f"FixConfig.method must be one of {_METHODS}, got {self.method!r}")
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
            raise ValueError(f"FixConfig.polish_radius must be >= 0, got {self.polish_radius!r}")
        if self.search_step is not None and not self.search_step > 0:
            raise ValueError(f"FixConfig.search_step must be > 0 or None, got {self.search_step!r}")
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
        if not (self.laplace_covariance_scale >= 1 and math.isfinite(self.laplace_covariance_scale)):
            raise ValueError("FixConfig.laplace_covariance_scale must be finite and >= 1, "
                             f"got {self.laplace_covariance_scale!r}")
        if not (self.map_sigma >= 0 and math.isfinite(self.map_sigma)):
            raise ValueError(f"FixConfig.map_sigma must be finite and >= 0, got {self.map_sigma!r}")
        if not (self.polish_min_gain >= 0 and math.isfinite(self.polish_min_gain)):
            raise ValueError("FixConfig.polish_min_gain must be finite and >= 0, "
                             f"got {self.polish_min_gain!r}")
        if self.outlier_sigma < 0 or self.ambiguity_loglik < 0:
            raise ValueError("FixConfig.outlier_sigma and ambiguity_loglik must be >= 0")
        if self.beam_loglik_floor >= 0:
            raise ValueError("FixConfig.beam_loglik_floor must be < 0")
        if self.z_grid is not None:
            hw, st = self.z_grid
            if not (hw >= 0 and st > 0):
                raise ValueError("FixConfig.z_grid must be (half_width >= 0, step > 0)")


@dataclass
class Fix:
    """Result of :func:`estimate_fix`.

    Attributes
    ----------
    position : (3,) ndarray, estimate in the map frame (m)
    covariance : (3, 3) ndarray, CRLB at the estimate (m^2), always finite; with the
        ping's noise model its sigmas are those at the predicted ranges (module step 5)
    ok : bool, safe to fuse (status == "ok")
    status : str, one of STATUSES
    loglik : float, log-likelihood of the measured-sigma fit the judgement compared (model
        terms, constants dropped) at its maximum, i.e. before the reweighting's few-cm move;
        rays dropped as outliers or without a usable predicted hit count ``beam_loglik_floor``
    iterations : int, refinement iterations of the chosen start
    residuals : (B,) ndarray, (d - t) / sigma per ray at the estimate, with the ping's
        (measured) sigmas, NaN where unused
    predicted : (B,) ndarray, predicted ranges at the estimate (m), NaN where no hit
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

    @property
    def sigmas(self) -> np.ndarray:
        """(3,) CRLB 1-sigma per axis (m)."""
        return np.sqrt(np.diag(self.covariance))


# ----------------------------------------------------------------------------- evaluation
class _Eval(NamedTuple):
    loglik: float  # model log-likelihood over active rays (+ depth), missing = floor
    grad: np.ndarray  # (3,) dL/dp over the usable rays (hit, not grazing): what LM climbs
    info: np.ndarray  # (3, 3) Gauss-Newton / IRLS curvature (positive semi-definite)
    t: np.ndarray  # (B,) predicted ranges
    jac: np.ndarray  # (B, 3) dt/dp
    hit: np.ndarray  # (B,) usable for the gradient (hit, not grazing); t finite = predicted
    grad_all: np.ndarray  # (3,) dL/dp of the whole L, grazing rays' residuals included: CG's
    #   line searches climb that L, so its directions must come from this gradient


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

    def with_sigmas(self, sigmas: np.ndarray) -> _Problem:
        """The same ping, map and settings with other sigmas; the ray count carries on."""
        other = _Problem(self.map, self.ping, self.cfg, sigmas=sigmas)
        other.ray_casts = self.ray_casts
        return other

    def evaluate(self, p: np.ndarray, active: np.ndarray) -> _Eval:
        """Likelihood, gradient and curvature at p over the active rays (bool (B,))."""
        B = self.ping.n_rays
        t = np.empty(B)
        jac = np.empty((B, 3))
        hit = np.empty(B, dtype=np.bool_)
        sums = np.empty(16)
        _lk.eval_ping(np.ascontiguousarray(p, dtype=float), self.ping.offsets,
                      self.ping.directions, self.ping.ranges, self.scale,
                      np.ascontiguousarray(active), self.laplace, self.cfg.beam_loglik_floor,
                      self.cfg.min_cos_incidence, self.cfg.max_range, *self.map.kernel_arrays,
                      t, jac, hit, sums)
        self.ray_casts += int(np.count_nonzero(active))
        ll = float(sums[0])
        grad = sums[1:4].copy()
        info = sums[4:13].reshape(3, 3).copy()
        grad_all = sums[13:16].copy()
        if self.ping.z is not None:
            ez = float(self.ping.z) - p[2]
            if self.laplace:
                bz = self.ping.z_sigma / math.sqrt(2.0)
                ll -= abs(ez) / bz
                wz = 1.0 / (bz * max(abs(ez), 1e-3 * bz))
            else:
                ll -= 0.5 * (ez / self.ping.z_sigma) ** 2
                wz = 1.0 / self.ping.z_sigma ** 2
            grad[2] += wz * ez
            grad_all[2] += wz * ez
            info[2, 2] += wz
        return _Eval(ll, grad, info, t, jac, hit, grad_all)

    def loglik_many(self, cands: np.ndarray, rows: np.ndarray, cap: bool,
                    blur: float = 0.0, profile_z: bool = False, cutoff: float = -np.inf,
                    depth: bool = True):
        """Log-likelihood of each candidate position (C, 3) over rays ``rows``, one batch.

        Rays that do not hit usably count ``beam_loglik_floor``; with ``cap`` every ray's
        contribution is also floored there (the robust score of the search lattice).
        ``blur`` (m) is added in quadrature to every sigma: a tempered likelihood whose peaks
        are wide enough to be seen from a lattice point ``~blur`` away.  Without ``cap`` and
        ``blur`` this equals ``evaluate(p, active).loglik`` for each candidate.
        With ``profile_z`` the likelihood is profiled over z (first order, see
        :func:`bathy_fix.core.likelihood.lattice_loglik`) and ``(scores, dz)`` is returned.
        ``cutoff``: candidates that cannot reach it stop early and score below it (their
        value is then only a bound).  ``depth=False`` leaves out the depth measurement's term
        (for a second batch over other rays of the same candidates).
        """
        cands = np.ascontiguousarray(cands, dtype=float)
        out = np.empty(cands.shape[0])
        dz = np.zeros(cands.shape[0])
        _lk.lattice_loglik(cands, np.ascontiguousarray(rows, dtype=np.int64),
                           self.ping.offsets, self.ping.directions, self.ping.ranges,
                           self.scale, self.laplace, self.cfg.beam_loglik_floor, bool(cap),
                           float(blur), self.cfg.min_cos_incidence, self.cfg.max_range,
                           *self.map.kernel_arrays, out, profile_z, dz,
                           -np.inf if profile_z else cutoff)
        self.ray_casts += cands.shape[0] * rows.size
        if depth and self.ping.z is not None:
            ez = float(self.ping.z) - cands[:, 2]
            s = self.ping.z_sigma
            out += -np.abs(ez) / (s / math.sqrt(2)) if self.laplace else -0.5 * (ez / s) ** 2
        return (out, dz) if profile_z else out


# ----------------------------------------------------------------------------- refinement
def _lm(prob: _Problem, p0: np.ndarray, active: np.ndarray, free: np.ndarray,
        max_iter: int) -> tuple[np.ndarray, _Eval, int, bool]:
    """Levenberg-Marquardt maximisation of L over the free axes. Returns p, eval, iters, conv.

    Damping follows the gain ratio rho = actual / predicted gain (Nielsen's rule): a step
    is taken when L rises; lambda shrinks by up to 3 when the quadratic model is good and
    grows (2, 4, 8, ...) when it is not.
    """
    p = p0.astype(float).copy()
    ev = prob.evaluate(p, active)
    lam = 1e-3
    nu = 2.0
    last_gain = math.inf  # gain of the last accepted step
    free = np.ascontiguousarray(free, dtype=np.bool_)
    step = np.empty(3)
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        improved = False
        for _ in range(6):
            # Keep steps modest (at most _MAX_STEP): the model is only locally valid
            # (occlusion jumps).
            solved, predicted, nstep = _lk.damped_step(ev.info, ev.grad, free, lam, _MAX_STEP,
                                                        step)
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
                # Converged: a full Gauss-Newton step gains nothing more (smooth case, to
                # machine precision), or heavy damping only creeps along an occlusion or
                # grazing edge for statistically negligible gains (< 0.01 in L), or the gains
                # fall below _NEGLIGIBLE_GAIN only linearly (each > 0.1 x the one before):
                # creeping along a jagged ridge of L, or Gauss-Newton's linear rate with
                # non-zero residuals; what is left to gain is then negligible too.  (Near a
                # zero-residual maximum the gains fall quadratically, and it goes on to
                # machine precision.)
                creeping = gain < _NEGLIGIBLE_GAIN and gain > 0.1 * last_gain
                last_gain = gain
                if nstep < 1e-9 or gain < 1e-10 or (lam >= 1.0 and gain < 1e-2) or creeping:
                    converged = True
                rho = gain / predicted if predicted > 0 else 1.0
                lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-9)
                nu = 2.0
                break
            if predicted < _NEGLIGIBLE_GAIN:
                break  # even the best local step would gain nothing that matters
            # A rejected step crossed an occlusion jump or left the model's reach: damp at
            # once to at least half the Gauss-Newton step (growing damping from 1e-3 by
            # doubling would first retry nearly the same step several times).
            lam = max(lam * nu, _MIN_REJECT_DAMPING)
            nu *= 2.0
        if not improved:
            # No ascent step exists at any damping: a (local) maximum to working precision.
            converged = True
            break
        if converged:
            break
    return p, ev, it, converged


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


def _reweighted(prob: _Problem, widened, p: np.ndarray, ev: _Eval, active: np.ndarray):
    """Step 5 of the module docstring: the answer with the sonar sigmas taken at the ranges
    predicted at p.  Returns (the problem with those sigmas, p, its eval).

    One Newton step on the change of weights alone, ``dp = J_new^-1 (g_new - g_old)`` with
    both gradients at p over the same rays (``ev``'s ranges and Jacobian: no extra cast):
    where the measured-sigma refinement stopped is kept, only the weights' effect on the
    maximum is added.  It is of order ``2 cv^2`` times the ranges, centimetres, a gain in L
    below the refinement's negligible-gain stops, and a re-climb on the jagged L of rough
    relief mostly rejects its own first step (in a trial, 125 of 150 rough pings), so it is
    not re-climbed.  A step longer than one sigma of the new bound is not such a correction and
    is not taken.  It moves z in the z-grid variant too: the grid is how that variant
    searches z, the weights' effect is the same for every method.  ``widened`` adds the map's
    sigma in quadrature.
    """
    ping = prob.ping
    sig_old = prob.sigmas
    # the model's sigma at the predicted range, but no further than _REWEIGHT_CLIP measured
    # sigmas from the measured range: where the prediction jumped to another ridge its sigma
    # says nothing about this ray, and the change of weight would grow with the residual cubed
    reach = _REWEIGHT_CLIP * ping.sigmas
    t_c = np.clip(ev.t, ping.ranges - reach, ping.ranges + reach)
    sig_new = widened(ping.sigmas_at(np.where(np.isfinite(ev.t), t_c, np.nan)))
    new = prob.with_sigmas(sig_new)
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
    return new.with_sigmas(widened(ping.sigmas_at(ev_q.t))), q, ev_q


def _fit_score(ev: _Eval, active: np.ndarray, base: np.ndarray, cfg: FixConfig) -> float:
    """L of a fit over its active rays, each ray of ``base`` it dropped as an outlier counting
    ``beam_loglik_floor``: comparable across active sets."""
    return ev.loglik + cfg.beam_loglik_floor * int(np.count_nonzero(base & ~active))


def _fit_outliers(prob: _Problem, p: np.ndarray, base: np.ndarray, cfg: FixConfig):
    """Refine, drop rays beyond outlier_sigma, refine again (at most 3 rounds)."""
    active = base.copy()
    p, ev, iters, conv = _refine(prob, p, active, cfg)
    if cfg.outlier_sigma > 0:
        for _ in range(3):
            r = (prob.ping.ranges - ev.t) / prob.sigmas
            out = active & np.isfinite(ev.t) & (np.abs(r) > cfg.outlier_sigma)
            if not out.any():
                break
            active = active & ~out
            p, ev, more, conv = _refine(prob, p, active, cfg)
            iters += more
    return p, ev, iters, conv, active


# ----------------------------------------------------------------------------- search
def _lattice(prior_xy: np.ndarray, cov_xy: np.ndarray, cfg: FixConfig):
    """(C, 2) lattice points inside the prior's search_sigmas ellipse (always incl. centre).

    The step is ``search_step``, or the finest step (not below ``search_min_step``) that keeps
    the lattice within ``search_max_candidates``, capped at ``search_max_step`` (but never
    more than ``_LATTICE_GROWTH_CAP`` times the candidates).  Returns (points, step).
    """
    k = cfg.search_sigmas
    half = k * np.sqrt(np.diag(cov_xy))
    area = math.pi * k * k * math.sqrt(max(np.linalg.det(cov_xy), 0.0))
    if cfg.search_step is not None:
        step = cfg.search_step
    else:
        step = min(cfg.search_max_step,
                   max(cfg.search_min_step, math.sqrt(area / cfg.search_max_candidates)))
        step = max(step, math.sqrt(area / (_LATTICE_GROWTH_CAP * cfg.search_max_candidates)))
    nx = int(np.ceil(half[0] / step))
    ny = int(np.ceil(half[1] / step))
    gx = np.arange(-nx, nx + 1) * step
    gy = np.arange(-ny, ny + 1) * step
    X, Y = np.meshgrid(gx, gy)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    inv = np.linalg.pinv(cov_xy)
    m2 = np.einsum("ni,ij,nj->n", pts, inv, pts)
    pts = pts[m2 <= k * k + 1e-9]
    return prior_xy[None, :] + pts, step


def _candidate_z(prob: _Problem, xy: np.ndarray, prior_z: float) -> np.ndarray:
    """z of each lattice candidate from the depth measurement, the DVL altitude, or the prior."""
    ping = prob.ping
    if ping.z is not None:
        return np.full(xy.shape[0], float(ping.z))
    dvl = np.flatnonzero((ping.kinds == DVL) & ping.valid)
    if dvl.size:
        k = dvl[0]
        off = ping.offsets[k]
        d = ping.directions[k]
        # The DVL ray points (nearly) straight down: its foot is below the DVL.
        foot = xy + off[None, :2] + ping.ranges[k] * d[None, :2]
        ground = prob.map.elevation(foot[:, 0], foot[:, 1])
        z = ground - ping.ranges[k] * d[2] - off[2]
        return np.where(np.isfinite(z), z, prior_z)
    return np.full(xy.shape[0], prior_z)


def _search(prob: _Problem, p0: np.ndarray, cov0: np.ndarray, base: np.ndarray):
    """Starts for refinement from a two-stage lattice over the prior's ellipse.

    Stage 1 scores a lattice of step s (see :func:`_lattice`) with up to ``search_beams`` sonar
    beams plus the other rays, tempered by ``blur = s / 2``, capped per ray and profiled over
    z.  When s is coarser than ``1.25 search_min_step``, stage 2 re-scores a 5 x 5 lattice of
    step s / 2.5 around each of the best ``refine_top`` distinct stage-1 points with every ray.
    Returns (the best ``refine_top`` distinct points -- more, in proportion, when the lattice
    exceeds ``search_max_candidates`` -- and the number of candidates scored).
    """
    cfg = prob.cfg
    ping = prob.ping
    xy, step = _lattice(p0[:2], cov0[:2, :2], cfg)
    cands = np.column_stack([xy, _candidate_z(prob, xy, p0[2])])
    sonar = np.flatnonzero(base & (ping.kinds == SONAR))
    if sonar.size > cfg.search_beams:
        sonar = sonar[np.linspace(0, sonar.size - 1, cfg.search_beams).round().astype(int)]
    rows = np.union1d(sonar, np.flatnonzero(base & (ping.kinds != SONAR)))
    prof = ping.z is None  # a depth measurement pins z; otherwise profile over it
    scores, dz = prob.loglik_many(cands, rows, cap=True, blur=0.5 * step, profile_z=prof)
    if prof:
        cands[:, 2] += dz
    # A lattice held at search_max_step beyond search_max_candidates covers a wider region
    # with as many look-alike maxima per area: its starts grow in proportion (from 300 m off,
    # 26,500 candidates and 12 starts missed the truth's maximum in 3 of 200 pings, each then
    # a gross false fix; bench/efficiency.py --seed 11)
    top = max(cfg.refine_top,
              round(cfg.refine_top * cands.shape[0] / cfg.search_max_candidates))
    if step <= 1.25 * cfg.search_min_step:
        pick = _pick_distinct(cands, scores, top, max(step, 5.0))
        return [cands[i] for i in pick], cands.shape[0]
    pick = _pick_distinct(cands, scores, 2 * top, 1.5 * step)
    fine = step / 2.5
    g = np.arange(-2, 3) * fine
    gx, gy = np.meshgrid(g, g)
    ring = np.column_stack([gx.ravel(), gy.ravel()])
    xy2 = (cands[pick, None, :2] + ring[None, :, :]).reshape(-1, 2)
    cands2 = np.column_stack([xy2, _candidate_z(prob, xy2, p0[2])])
    scores2, dz2 = prob.loglik_many(cands2, np.flatnonzero(base), cap=True, blur=0.5 * fine,
                                    profile_z=prof)
    if prof:
        cands2[:, 2] += dz2
    pick2 = _pick_distinct(cands2, scores2, top, max(step, 5.0))
    return [cands2[i] for i in pick2], cands.shape[0] + cands2.shape[0]


def _pick_distinct(cands: np.ndarray, scores: np.ndarray, k: int, radius: float) -> np.ndarray:
    """Indices of the k best candidates at least ``radius`` apart (greedy suppression).

    Each pick suppresses every candidate within ``radius`` of it at once (one vectorised
    distance per pick, not one per pair: the search hands over thousands of candidates).
    """
    order = np.argsort(-scores)
    order = order[np.isfinite(scores[order])]
    xy = cands[order, :2]
    alive = np.ones(order.size, dtype=bool)
    chosen: list[int] = []
    j = 0
    while len(chosen) < k:
        rest = np.flatnonzero(alive[j:])
        if rest.size == 0:
            break
        j += int(rest[0])
        chosen.append(int(order[j]))
        alive &= np.sum((xy - xy[j]) ** 2, axis=1) >= radius * radius
        j += 1
    return np.array(chosen, dtype=int)


# ----------------------------------------------------------------------------- bound
def fisher_information(bmap: BathymetryMap, ping: Ping, position, noise: str = "gaussian",
                       min_cos_incidence: float = FixConfig.min_cos_incidence,
                       max_range: float = 500.0,
                       rays: np.ndarray | None = None, map_sigma: float = 0.0) -> np.ndarray:
    """Fisher information J (3, 3) of the position at ``position`` (eqs 20-25).

    Uses the rays with a measured range that hit the seafloor (not grazing) at ``position``;
    ``rays`` (bool (B,)) restricts them further.  Weights: 1/sigma^2 (Gaussian) or
    2/sigma^2 (Laplace), with every ray's sigma first widened by ``map_sigma`` in quadrature
    (as :func:`estimate_fix` does with ``FixConfig.map_sigma``).  A ping with a noise model
    (``Ping.range_cv``) takes its sigmas at the ranges predicted at ``position``.  A depth
    measurement adds 1/z_sigma^2 (x 2 for Laplace) on z.
    """
    if noise not in _NOISE:
        raise ValueError(f"noise must be one of {_NOISE}, got {noise!r}")
    p = np.asarray(position, dtype=float).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"position must be a finite (3,) vector, got {position!r}")
    sel = ping.valid if rays is None else (ping.valid & np.asarray(rays, bool))
    rows = np.flatnonzero(sel)
    h = bmap.raycast(p[None, :] + ping.offsets[rows], ping.directions[rows], max_range=max_range)
    ok = np.isfinite(h.t) & (h.cos_incidence >= min_cos_incidence)
    ok &= np.isfinite(h.jacobian).all(axis=1)
    factor = 2.0 if noise == "laplace" else 1.0
    t_all = np.full(ping.n_rays, np.nan)
    t_all[rows] = h.t
    sig = ping.sigmas_at(t_all)[rows]
    w = factor / (sig[ok] ** 2 + map_sigma**2)
    J = (h.jacobian[ok] * w[:, None]).T @ h.jacobian[ok]
    if ping.z is not None:
        J[2, 2] += factor / ping.z_sigma**2
    return J


def _invert_information(J: np.ndarray) -> np.ndarray:
    """J^-1, regularised so no axis exceeds UNOBSERVABLE_SIGMA; symmetric and finite."""
    reg = J + np.eye(3) / UNOBSERVABLE_SIGMA**2
    C = np.linalg.inv(reg)
    return 0.5 * (C + C.T)


def crlb(bmap: BathymetryMap, ping: Ping, position, noise: str = "gaussian", **kwargs):
    """Cramér-Rao lower bound (3, 3) (m^2) of the position at ``position``: ``J^-1``.

    Where J is singular (flat seafloor: x, y unobservable) the result is regularised to stay
    finite with sigmas up to UNOBSERVABLE_SIGMA on the unobservable axes.  Keyword arguments
    (``min_cos_incidence``, ``max_range``, ``rays``, ``map_sigma``) go to
    :func:`fisher_information`; ``Fix.covariance`` equals ``crlb(..., rays=fix.used,
    map_sigma=config.map_sigma)`` at ``fix.position`` (Gaussian noise; Laplace fixes scale it
    by ``FixConfig.laplace_covariance_scale``).
    """
    return _invert_information(fisher_information(bmap, ping, position, noise, **kwargs))


def error_ellipse(cov2, k: float = 1.0) -> tuple[float, float, float]:
    """Semi-axes (major, minor) (m) and orientation (rad, CCW from +x) of the k-sigma ellipse.

    The k-sigma ellipse of a 2-D Gaussian holds 1 - exp(-k^2 / 2) of it (39 % for 1 sigma,
    86.5 % for 2 sigma).
    """
    c = np.asarray(cov2, dtype=float)[:2, :2]
    w, v = np.linalg.eigh(0.5 * (c + c.T))
    w = np.maximum(w, 0.0)
    angle = math.atan2(v[1, 1], v[0, 1])
    return k * math.sqrt(w[1]), k * math.sqrt(w[0]), angle


def cep(cov2, p: float = 0.9) -> float:
    """Radius (m) of the circle about the mean holding probability p of a 2-D Gaussian.

    Exact (CEP90 for p = 0.9), including needle ellipses; see
    :func:`bathy_fix.core.infomap.cep_from_axes`, which this calls.
    """
    from .infomap import cep_from_axes

    smaj, smin, _ = error_ellipse(cov2)
    return float(cep_from_axes(smaj, smin, p))


# ----------------------------------------------------------------------------- the fix
def _polish(prob: _Problem, p: np.ndarray, ev: _Eval, active: np.ndarray, cfg: FixConfig,
            prior_sigma: float | None = None, rounds: int = 3, base: np.ndarray | None = None):
    """Escape the jagged local maxima that occlusion edges create on rough relief.

    Probes L (one batched ray cast) at +-1/2 and 1 (Laplace also 1/4) CRLB sigma along the
    bound's principal axes and their diagonals, and on a horizontal micro-lattice (radius
    :func:`_ring_radius`, step ``cfg.polish_step``, z from the DVL as in the search); if a
    probe beats the current point (by ``cfg.polish_min_gain``, Gaussian), refinement restarts
    there.  When none does, it climbs from the likeliest micro-lattice points outside p's
    99.9 % gate (:func:`_climb_rivals`): a better maximum found so is moved to, a lesser one is
    the nearby rival.  Returns p, ev, extra iterations, the whitened Hessian (3, 3) of L at p
    from the final round's 1/2-sigma probes (:func:`_hessian_from`), the rival
    ``(loglik, point)`` (or None) and the active rays.  After ``rounds`` moves a last round
    only judges: a better maximum outside the gate then comes back as the rival (an
    ambiguous fix).  A point the polish moved away from that lies outside the final gate is
    a rival too.

    ``base`` (bool (B,)): the rays before outlier rejection.  For Gaussian fits, rays of
    ``base`` that ``active`` dropped as outliers still count in the probes' comparison with p,
    each at least ``beam_loglik_floor`` (as :func:`_fit_score` scores a fit): outliers
    decided at a point that was not yet the maximum otherwise lock the polish out of the
    maximum where they fit (on the shipped map, fixes 2-7 m off whose true maximum, 1-2 m
    away and up to 16 better in L, the active rays alone did not show).  A probe that wins so
    is refitted with outliers decided afresh (:func:`_fit_outliers`).
    """
    extra = 0
    base = active if base is None else base
    # the maxima a move left behind, as (_fit_score, point): one outside the final gate is as
    # much a rival as one climbed from the lattice (a move to a better maximum 7-15 m away on
    # weak relief otherwise forgot the truth's, 3-6 below it)
    left: list[tuple[float, np.ndarray]] = []
    min_gain = 1e-6 if prob.laplace else cfg.polish_min_gain
    # L1's maximum is a kink the reweighted refinement stops short of: Laplace fits also
    # probe at 1/4 sigma.  Gaussian gains that close are below polish_min_gain anyway.
    scales = (0.25, -0.25, 1.0, -1.0) if prob.laplace else (1.0, -1.0)
    for rnd in range(rounds + 1):  # the last round only judges: it does not move p
        last = rnd == rounds
        rows = np.flatnonzero(active)
        # Gaussian only: there the floor (-8) is the term at outlier_sigma (4), so the
        # score is estimate_fix's; for Laplace (floor at 5.7 sigma) see _ring_radius
        dropped = np.flatnonzero(base & ~active) if not prob.laplace else rows[:0]

        def with_dropped(pts, vals):  # + the dropped rays' terms, each floored
            if dropped.size == 0 or pts.shape[0] == 0:
                return vals
            return vals + prob.loglik_many(pts, dropped, cap=True, depth=False)

        cur = float(with_dropped(p[None, :], np.array([ev.loglik]))[0])  # = score(p), Gaussian
        J = _information_at(prob, ev, active)
        w, v = np.linalg.eigh(_invert_information(J))
        axes = (v * np.sqrt(np.maximum(w, 0.0))).T  # rows: 1-sigma principal displacements
        # principal axes and their pairwise diagonals, both signs: at 1/2 sigma the points of
        # the curvature check (evaluated in full, so that the last round gives the Hessian),
        # at 1 sigma (and 1/4 for Laplace) with early stopping
        dirs = [axes[0], axes[1], axes[2]]
        for i, j in _PAIRS:
            dirs += [(axes[i] + axes[j]) / math.sqrt(2.0), (axes[i] - axes[j]) / math.sqrt(2.0)]
        dirs = np.array(dirs)
        near = p[None, :] + _hessian_offsets(axes, _HESSIAN_H)
        probes = p[None, :] + np.concatenate([k * dirs for k in scales])
        f_near = prob.loglik_many(near, rows, cap=False)
        # the dropped rays' terms are <= 0: an active sum below cur + min_gain cannot win
        lls = prob.loglik_many(probes, rows, cap=False, cutoff=cur + min_gain)
        ring = _polish_ring(cfg, _ring_radius(cfg, prior_sigma, w, widen=not prob.laplace))
        # the gate is the reported covariance's (for Laplace the bound times its scale): a
        # maximum inside it is covered by the fix's own uncertainty, not a rival
        J_gate = J / cfg.laplace_covariance_scale if prob.laplace else J
        lattice_pts = _score_ring(prob, p, ev, J_gate, ring, rows, cfg, cur + min_gain)
        cand_sets = ((near, f_near), (probes, lls),
                     (lattice_pts.inside, lattice_pts.inside_ll),
                     (lattice_pts.outside, lattice_pts.outside_ll))
        # the best probe over the active rays (as before outliers counted), and with the
        # dropped rays' terms added (the same when no ray is dropped)
        best, best_ll = None, -np.inf
        best_r, best_r_ll = None, -np.inf
        for pts, vals in cand_sets:
            if vals.size and vals.max() > best_ll:
                k = int(np.argmax(vals))
                best, best_ll = pts[k], vals[k]
            vals_r = with_dropped(pts, vals)
            if vals_r.size and vals_r.max() > best_r_ll:
                k = int(np.argmax(vals_r))
                best_r, best_r_ll = pts[k], vals_r[k]
        if not last and best_r_ll > cur + min_gain and dropped.size:
            # a refit with the outliers decided afresh; kept only if its score is better
            q, ev_q, iters, _, act_q = _fit_outliers(prob, best_r, base, cfg)
            extra += iters
            if _fit_score(ev_q, act_q, base, cfg) > cur:
                left.append((_fit_score(ev, active, base, cfg), p))
                p, ev, active = q, ev_q, act_q
                continue
        # otherwise the move over the same rays, when a probe beats p over them
        if last or not best_ll > ev.loglik + min_gain:
            # no probe beats p: climb from the likeliest lattice points outside its gate
            rival, iters = _climb_rivals(prob, p, ev, active, J_gate, lattice_pts, cfg)
            extra += iters
            if last or rival is None or not rival[1].loglik > ev.loglik + min_gain:
                H = _hessian_from(ev.loglik, f_near, _HESSIAN_H)
                near_rival = None if rival is None else (rival[1].loglik, rival[0])
                # (a left maximum's L on this fit's rays: its score less this fit's floors)
                floors = cfg.beam_loglik_floor * int(np.count_nonzero(base & ~active))
                for sc, q in left:
                    dq = q - p
                    if (float(dq @ J_gate @ dq) > _GATE_3D
                            and (near_rival is None or sc - floors > near_rival[0])):
                        near_rival = (sc - floors, q)
                return p, ev, extra, H, near_rival, active
            best = rival[0]  # a better maximum the probes only grazed: move there
        left.append((_fit_score(ev, active, base, cfg), p))
        p, ev, iters, _ = _refine(prob, best, active, cfg)
        extra += iters
    raise AssertionError("unreachable: the last round returns")


class _RingScores(NamedTuple):
    """The polish micro-lattice around a point, split by that point's 99.9 % gate."""

    inside: np.ndarray  # (K1, 3) points inside the gate
    inside_ll: np.ndarray  # (K1,) L, exact where above the point's L + polish gain
    outside: np.ndarray  # (K2, 3) points outside the gate: candidate rivals
    outside_ll: np.ndarray  # (K2,) L, exact where above ``floor``
    floor: float  # L(p) - ambiguity_loglik - _RIVAL_MARGIN: no rival starts below it


def _score_ring(prob: _Problem, p: np.ndarray, ev: _Eval, J: np.ndarray, ring: np.ndarray,
                rows: np.ndarray, cfg: FixConfig, beat: float) -> _RingScores:
    """Score the micro-lattice ``ring`` (K, 2) around p (z from the DVL).

    Points inside p's 99.9 % gate (information ``J``) only matter if they beat p (early stop
    below ``beat``: L(p) plus the polish's gain); those outside may be rivals (see
    :func:`_climb_rivals`), so they are scored down to L(p) - ``ambiguity_loglik`` -
    ``_RIVAL_MARGIN``.
    """
    floor = ev.loglik - cfg.ambiguity_loglik - _RIVAL_MARGIN
    if ring.shape[0] < 2:
        e3 = np.empty((0, 3))
        return _RingScores(e3, np.empty(0), e3, np.empty(0), floor)
    xy = p[None, :2] + ring
    cands = np.column_stack([xy, _candidate_z(prob, xy, p[2])])
    d = cands - p[None, :]
    far = np.einsum("ni,ij,nj->n", d, J, d) > _GATE_3D
    inside, outside = cands[~far], cands[far]
    inside_ll = prob.loglik_many(inside, rows, cap=False, cutoff=beat)
    outside_ll = (prob.loglik_many(outside, rows, cap=False, cutoff=floor) if outside.size
                  else np.empty(0))
    return _RingScores(inside, inside_ll, outside, outside_ll, floor)


def _ring_radius(cfg: FixConfig, prior_sigma: float | None, bound_eigs: np.ndarray,
                 widen: bool = True) -> float:
    """Radius (m) of the polish micro-lattice.

    At least ``polish_radius``, and (``widen``) at least ``_RING_GATE_SIGMAS`` times the
    current bound's largest sigma (eigenvalues ``bound_eigs``): the rivals the lattice looks
    for lie outside the fix's 99.9 % gate (4.03 sigma along that axis), so a lattice inside
    the gate finds none.  Laplace fits do not widen: every gain moves their polish (its
    maxima are kinks), and with the wider lattice and the dropped rays counted (see
    :func:`_polish`) 3 of their ok fixes were gross false ones (bench/efficiency.py, seed 2007:
    shipped map 2 of 698, 141 m search 1 of 485; none without).
    With a prior (largest horizontal sigma ``prior_sigma``) no more than the region where the
    maximum can lie, ``search_sigmas`` times the prior's and the bound's sigmas added in
    quadrature: beyond it a rival's prior density alone would exceed the ambiguity test's
    odds, and with an EKF's prior (decimetres) the lattice shrinks to a few points."""
    big = math.sqrt(max(float(np.max(bound_eigs)), 0.0))
    r = max(cfg.polish_radius, _RING_GATE_SIGMAS * big) if widen else cfg.polish_radius
    if prior_sigma is None:
        return r
    return min(r, cfg.search_sigmas * math.hypot(prior_sigma, big))


def _polish_ring(cfg: FixConfig, r: float) -> np.ndarray:
    """(K, 2) horizontal offsets (m) of the polish micro-lattice within radius ``r`` (just the
    centre when it is below one step).  The step is ``polish_step``, widened in proportion
    where ``r`` exceeds ``polish_radius`` (a broad bound: its maxima are as broad), so that
    the lattice keeps its ~29 points."""
    step = cfg.polish_step * max(1.0, r / cfg.polish_radius) if cfg.polish_radius > 0 \
        else cfg.polish_step
    n = int(math.floor(r / step + 1e-9)) if r > 0 else 0
    g = np.arange(-n, n + 1) * step
    gx, gy = np.meshgrid(g, g)
    ring = np.column_stack([gx.ravel(), gy.ravel()])
    return ring[np.hypot(ring[:, 0], ring[:, 1]) <= r + 1e-9]


def _climb_rivals(prob: _Problem, p: np.ndarray, ev: _Eval, active: np.ndarray,
                  J: np.ndarray, ring: _RingScores, cfg: FixConfig):
    """The best maximum climbed from the micro-lattice outside p's 99.9 % gate.

    The search's starts are ``search_min_step`` or more apart, and on rough and on weak
    relief a second maximum a few sigma away, about as likely as p, is what puts a fix
    outside its gate.  Climbs (``search_iterations``) from the best two lattice points
    outside the gate of information ``J`` whose L is above ``ring.floor``.  Returns
    ``((point, eval), iterations)``, the point None when no climb ends outside the gate.
    """
    best = None
    iters = 0
    quick = replace(cfg, max_iterations=cfg.search_iterations)
    for k in np.argsort(-ring.outside_ll)[:2]:
        if not ring.outside_ll[k] > ring.floor:
            break
        q, evq, it, _ = _refine(prob, ring.outside[k], active, quick)
        iters += it
        dq = q - p
        if float(dq @ J @ dq) > _GATE_3D and (best is None or evq.loglik > best[1].loglik):
            best = (q, evq)
    return best, iters


def _information_at(prob: _Problem, ev: _Eval, rays: np.ndarray) -> np.ndarray:
    """Fisher information (3, 3) at the point ``ev`` was evaluated at, over ``rays`` (bool (B,)).

    Equals :func:`fisher_information` there without casting the rays again: ``ev`` holds each
    active ray's Jacobian and usability (hit, not grazing) already.  ``rays`` must lie within
    the rays ``ev`` was evaluated over.
    """
    ping = prob.ping
    ok = rays & ev.hit
    factor = 2.0 if prob.laplace else 1.0
    jac = ev.jac[ok]
    J = (jac * (factor / prob.sigmas[ok] ** 2)[:, None]).T @ jac
    if ping.z is not None:
        J[2, 2] += factor / ping.z_sigma**2
    return J


_HESSIAN_H = 0.5  # sigmas: the curvature check's step
_PAIRS = ((0, 1), (0, 2), (1, 2))


def _hessian_offsets(axes: np.ndarray, h: float) -> np.ndarray:
    """(18, 3) displacements of the central-difference Hessian: rows ``axes`` (3, 3) are the
    1-sigma principal displacements; order: +-h a_i (i = 0, 1, 2), then for each pair (i, j)
    of ``_PAIRS``: h (a_i + a_j), h (a_i - a_j), -h (a_i - a_j), -h (a_i + a_j)."""
    st = h * axes
    pts = []
    for i in range(3):
        pts += [st[i], -st[i]]
    for i, j in _PAIRS:
        pts += [st[i] + st[j], st[i] - st[j], -st[i] + st[j], -st[i] - st[j]]
    return np.array(pts)


def _hessian_from(f0: float, f: np.ndarray, h: float) -> np.ndarray:
    """Whitened Hessian (3, 3) from L at the centre (f0) and at :func:`_hessian_offsets` (f)."""
    H = np.zeros((3, 3))
    for i in range(3):
        H[i, i] = (f[2 * i] - 2 * f0 + f[2 * i + 1]) / h**2
    for k, (i, j) in enumerate(_PAIRS):
        fpp, fpm, fmp, fmm = f[6 + 4 * k: 10 + 4 * k]
        H[i, j] = H[j, i] = (fpp - fpm - fmp + fmm) / (4 * h * h)
    return H


def _fit_test(prob: _Problem, ev: _Eval, used: np.ndarray) -> tuple[float, float]:
    """Goodness-of-fit statistic and its upper-tail p-value over the used rays."""
    rows = np.flatnonzero(used)
    e = prob.ping.ranges[rows] - ev.t[rows]
    n = rows.size
    if prob.laplace:
        # |e|/b ~ Exp(1) per ray; the sum ~ Gamma(n); 3 fitted parameters lower it a little.
        s = float(np.sum(np.abs(e) / prob.scale[rows]))
        return s, float(special.gammaincc(max(n - 1.5, 1.0), s))  # = stats.gamma.sf, 30x faster
    s = float(np.sum((e / prob.scale[rows]) ** 2))
    return s, float(special.chdtrc(max(n - 3, 1), s))  # = stats.chi2.sf(s, n - 3)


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
    if not np.allclose(c, c.T, rtol=1e-6, atol=1e-9):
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
    by ``config.map_sigma`` (times ``config.laplace_covariance_scale`` for Laplace noise).
    Bad data never raises: it gives a status.  Programming errors (wrong shapes, non-finite
    or non-positive-definite prior) raise ValueError.
    """
    t_start = time.perf_counter()
    p0, cov0 = _validate_prior(prior_position, prior_covariance)
    cfg = config

    def widened(sig: np.ndarray) -> np.ndarray:  # the map's own uncertainty, in quadrature
        return np.sqrt(sig**2 + cfg.map_sigma**2) if cfg.map_sigma > 0 else sig

    prob = _Problem(bmap, ping, cfg, sigmas=widened(ping.sigmas))
    nan3 = np.full(3, np.nan)
    B = ping.n_rays
    base = ping.valid.copy()
    n_dropped = int(B - np.count_nonzero(base))

    def finish(status: str, p: np.ndarray, cov: np.ndarray | None, message: str, **kw) -> Fix:
        if cov is None:
            cov = np.eye(3) * UNOBSERVABLE_SIGMA**2
        return Fix(position=p, covariance=cov, ok=status == "ok", status=status,
                   n_dropped=n_dropped, ray_casts=prob.ray_casts,
                   elapsed=time.perf_counter() - t_start, message=message, **kw)

    if not bool(bmap.contains(p0[0], p0[1])):
        return finish("off_map", p0, None, f"prior position ({p0[0]:.1f}, {p0[1]:.1f}) is not "
                      "on the map (or lies in a hole)")
    if np.count_nonzero(base) < cfg.min_beams:
        return finish("too_few_beams", p0, None, f"{np.count_nonzero(base)} rays with a range, "
                      f"need {cfg.min_beams}")

    # ---- starts: the prior alone, or the best distinct points of a search lattice
    candidates = 0
    start = p0.copy()
    if ping.z is None:
        # z from the DVL altitude below the prior (sigma 0.1 m) rather than the prior's z: a
        # wrong z otherwise dominates the first steps and can throw the fit metres sideways.
        start[2] = _candidate_z(prob, p0[None, :2], p0[2])[0]
    starts = [start]
    prior_sigma = (None if cov0 is None
                   else math.sqrt(float(np.linalg.eigvalsh(cov0[:2, :2]).max())))
    # a region within polish_radius is covered by the polish lattice
    if prior_sigma is not None and cfg.search_sigmas * prior_sigma > cfg.polish_radius:
        starts, candidates = _search(prob, p0, cov0, base)
        if not starts:
            starts = [start]

    # ---- refine every start, keep the best
    results = []
    others: list[tuple[float, np.ndarray]] = []  # climbed maxima not refined further
    if len(starts) > 1:
        # A short climb from every start, then the full treatment for the best three.
        quick = replace(cfg, max_iterations=cfg.search_iterations)
        peaks = np.array([_refine(prob, s, base, quick)[0] for s in starts])
        # Ranked by the robust score (each ray's term floored at beam_loglik_floor), which is
        # what the full treatment's score comes to once outliers are dropped: by the plain L
        # a gross outlier or two decide the ranking (the demo bag's 24 m false fix: the truth's
        # climbs scored -346 with its outliers, -52.5 without, and were not refined)
        robust = prob.loglik_many(peaks, np.flatnonzero(base), cap=True)
        climbed = sorted(zip(robust.tolist(), peaks), key=lambda r: -r[0])
        # keep distinct maxima only (two starts may climb to the same one)
        kept: list[tuple[float, np.ndarray]] = []
        for ll_c, p in climbed:
            if all(np.hypot(*(p[:2] - q[:2])) > 1.0 for _, q in kept):
                kept.append((ll_c, p))
        starts = [p for _, p in kept[:3]]
        # The rest still testify in the ambiguity test, with the robust score of their short
        # climb (a lower bound of their maximum's): ranked by likelihood alone, a maximum the
        # prior favours can sit below the best three
        others = kept[3:]

    def score(ev: _Eval, active: np.ndarray) -> float:
        return _fit_score(ev, active, base, cfg)

    for s in starts[:3]:
        p, ev, iters, conv, active = _fit_outliers(prob, s, base, cfg)
        results.append([score(ev, active), p, ev, iters, conv, active])
    results.sort(key=lambda r: -r[0])
    for r in results:
        r += [None, None]  # the whitened Hessian and the nearby rival, when polished
    # results[0] is always polished, and a polish never lowers a score: the answer has its H
    for k, r in enumerate(results[:2]):  # polish the answer and its strongest rival
        if k and r[0] < results[0][0] - cfg.ambiguity_loglik - _RIVAL_POLISH_MARGIN:
            break  # a polish could not lift this rival into the ambiguity test's reach
        p, ev, extra, H, near, act = _polish(prob, r[1], r[2], r[5], cfg, prior_sigma,
                                             base=base)
        r[0:4] = [score(ev, act), p, ev, r[3] + extra]
        r[5] = act
        r[6:8] = [H, near]
    results.sort(key=lambda r: -r[0])
    for r in results:
        r.append(r[5] & np.isfinite(r[2].t))  # used: active rays with a predicted range
    ll, p, ev, iters, conv, active, H, near, used = results[0]
    # With a noise model the answer moves by the reweighting (step 5), and the bound is taken
    # there with the sigmas at its predicted ranges.  The judgement (fit test, gradient check,
    # usable rays) stays at the measured-sigma maximum it was made for: the move is ~0.2 m
    # rms sideways, and on rough relief that alone can carry a ray across an occlusion edge
    # (measured: judged after the move, 24 of 400 rough pings became bad_fit, against 1).
    j_prob, j_ev, j_used = prob, ev, used
    if ping.range_cv is not None:
        prob, p, ev = _reweighted(prob, widened, p, ev, active)
        used = active & np.isfinite(ev.t)

    n_used = int(np.count_nonzero(used))
    n_out = int(np.count_nonzero(base & ~active))
    resid = np.full(B, np.nan)
    resid[used] = (ping.ranges[used] - ev.t[used]) / j_prob.sigmas[used]
    bound = _invert_information(_information_at(prob, ev, used))
    cov = bound * cfg.laplace_covariance_scale if prob.laplace else bound
    common = dict(loglik=ll, iterations=iters, residuals=resid, predicted=ev.t, used=used,
                  n_used=n_used, n_outliers=n_out, candidates=candidates)

    n_judged = int(np.count_nonzero(j_used))
    if min(n_used, n_judged) < cfg.min_beams:
        return finish("too_few_beams", p, cov, f"only {min(n_used, n_judged)} rays hit the "
                      f"map usably at the estimate, need {cfg.min_beams}", **common)
    stat, pval = _fit_test(j_prob, j_ev, j_used)
    common.update(fit_statistic=stat, fit_pvalue=pval)
    sig_h = math.sqrt(max(np.linalg.eigvalsh(cov[:2, :2]).max(), 0.0))
    heig = np.linalg.eigvalsh(0.5 * (H + H.T))
    common.update(hessian_eigenvalues=heig)
    # Concave along each principal axis at the 1/2-sigma scale.  The cross terms are left
    # out of the verdict: on rough relief occlusion jumps make them noise (reported anyway).
    concave = bool(np.all(np.diag(H) < 0))

    # competing maxima, compared by posterior odds: likelihood times the prior's density
    # (the prior only weighs the competitors; the fix itself stays the ML estimate)
    sep = max(cfg.ambiguity_distance, 3.0 * sig_h)
    if cov0 is not None:
        cinv = np.linalg.inv(cov0[:2, :2])

        def logprior(q):
            dq = q[:2] - p0[:2]
            return -0.5 * float(dq @ cinv @ dq)
    else:
        def logprior(q):
            return 0.0
    # rivals as (score, point): the search's other maxima, and the polish's best one next to
    # the fix (outside its gate already; climbed with the fix's active rays)
    # A search maximum is distinct when it lies farther than sep or outside the fix's 99.9 %
    # gate (as the polish's rivals are): two of the search's maxima 2.8 and 4.2 m apart, each
    # outside the other's gate and 2.1 and 1.5 nats apart, were otherwise one maximum, and the
    # likelier, the wrong one, an ok fix (bench/efficiency.py, 141 m, seed 2007: pings 164, 429)
    info = np.linalg.inv(cov)

    def distinct(q):
        dq = q - p
        return bool(np.hypot(dq[0], dq[1]) > sep or float(dq @ info @ dq) > _GATE_3D)

    rivals = [(r[0], r[1]) for r in results[1:]] + others
    rivals = [(q_ll, q) for q_ll, q in rivals if distinct(q)]
    if near is not None:
        rivals.append((near[0] + cfg.beam_loglik_floor * n_out, near[1]))
    runner = None
    delta = float("inf")
    for q_ll, q in rivals:
        d = (ll + logprior(p)) - (q_ll + logprior(q))
        if d < delta:
            runner, delta = q, d
    if runner is not None:
        common.update(runner_up=runner, runner_up_delta=delta)

    if sig_h > cfg.max_horizontal_sigma:
        return finish("unobservable", p, cov, f"CRLB horizontal 1-sigma {sig_h:.1f} m exceeds "
                      f"{cfg.max_horizontal_sigma} m: the seafloor here does not fix x, y",
                      **common)
    n_valid = int(np.count_nonzero(base))
    n_unexplained = n_valid - n_judged  # outliers plus rays the map cannot explain (no hit)
    if n_unexplained > cfg.max_outlier_fraction * n_valid:
        return finish("bad_fit", p, cov, f"{n_unexplained} of {n_valid} measured rays are "
                      f"unexplained at the estimate ({n_out} outliers, "
                      f"{n_unexplained - n_out} with no predicted hit)", **common)
    if pval < cfg.fit_alpha:
        return finish("bad_fit", p, cov, f"residuals inconsistent with the {cfg.noise} noise "
                      f"model (statistic {stat:.1f} over {n_judged} rays, p = {pval:.2g})",
                      **common)
    if not concave:
        return finish("not_converged", p, cov, "refinement did not reach a local maximum "
                      f"(whitened curvature {np.round(np.diag(H), 3).tolist()}, optimiser "
                      f"converged={conv})", **common)
    if not prob.laplace and cfg.z_grid is None:  # L1's gradient is a sign sum, and a z grid
        # holds z off its optimum: neither is zero at its answer
        w_c, v_c = np.linalg.eigh(cov)
        g_w = (v_c * np.sqrt(np.maximum(w_c, 0.0))).T @ j_ev.grad
        if float(np.linalg.norm(g_w)) > cfg.max_whitened_gradient:
            return finish("not_converged", p, cov, "the estimate sits against an occlusion "
                          f"edge, not at a maximum (whitened gradient {np.round(g_w, 2).tolist()})",
                          **common)
    if runner is not None and delta < cfg.ambiguity_loglik:
        far = float(np.hypot(*(runner[:2] - p[:2])))
        return finish("ambiguous", p, cov, f"a distinct maximum {far:.1f} m away has posterior "
                      f"odds only exp({delta:.2f}) below the fix", **common)
    return finish("ok", p, cov, f"{n_used} rays, CRLB horizontal 1-sigma {sig_h:.2f} m",
                  **common)
