"""A ping's measurements as the estimator sees them: map-frame rays, ranges and sigmas.

:class:`Ping` holds one ping's rays (sonar beams, the DVL altitude as a ray straight down)
relative to the vehicle position; :func:`ping_from_beams` builds it from sonar beams in the
sensor frame, the mounts and the vehicle attitude; :func:`range_sigmas` is the sonar noise
model ``sigma = max(cv x range, sigma_min)`` at the measured ranges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..frames import beams_to_map, down_ray
from ..sensors import PAPER_DVL_SIGMA, PAPER_RANGE_CV, PAPER_RANGE_SIGMA_MIN

__all__ = ["DVL", "SONAR", "Ping", "ping_from_beams", "range_sigmas"]

#: Kinds of ray in a ping.
SONAR = 0
DVL = 1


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
        fixed sigma, e.g. the DVL's).  When given, ``estimate_fix`` and ``crlb`` take the
        sigmas at the *predicted* ranges (:meth:`sigmas_at`; step 4 of
        :mod:`bathy_fix.core.estimator`); None keeps ``sigmas`` as they are.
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
        bad = ~(np.isfinite(s) & (s > 0))
        if bad.any():
            raise ValueError("Ping.sigmas must be finite and > 0 "
                             f"(bad at rows {np.flatnonzero(bad)[:5].tolist()})")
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


def range_sigmas(ranges, cv: float = PAPER_RANGE_CV,
                 sigma_min: float = PAPER_RANGE_SIGMA_MIN) -> np.ndarray:
    """Sonar range standard deviations ``max(cv * d, sigma_min)`` from the MEASURED ranges.

    Taking sigma from the measurement (not the prediction) keeps the weights fixed while the
    position moves: the search and the judgement use these.  The final refinement takes them
    at the predicted ranges instead (:meth:`Ping.sigmas_at`; step 4 of
    :mod:`bathy_fix.core.estimator` says why).  Non-finite ranges get ``sigma_min`` (they are
    dropped anyway).
    """
    if not (cv >= 0 and sigma_min > 0):
        raise ValueError(f"need cv >= 0 and sigma_min > 0, got cv={cv}, sigma_min={sigma_min}")
    d = np.asarray(ranges, dtype=float)
    s = np.where(np.isfinite(d), cv * np.abs(d), sigma_min)
    return np.maximum(s, sigma_min)


def ping_from_beams(beam_dirs_sensor, ranges, *, mount_xyz, mount_rotation, attitude_q,
                    eta: float = 0.0, range_cv: float = PAPER_RANGE_CV,
                    range_sigma_min: float = PAPER_RANGE_SIGMA_MIN,
                    altitude: float | None = None, dvl_mount_xyz=(0.0, 0.0, 0.0),
                    dvl_sigma: float = PAPER_DVL_SIGMA, z: float | None = None,
                    z_sigma: float = 0.1, stamp: float = float("nan"),
                    beam_noise_gain=None) -> Ping:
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

