"""The per-ping pipeline: sensor buffers -> Ping -> estimate_fix -> PingOutcome.

One implementation, used by the ROS fix node (:mod:`bathy_fix.ros.fix_node`) and by offline
replay (``bathy_fix replay``).  Pure: no ROS, no logging, times are float seconds.  Bad data
never raises: every call returns an explicit reason.

API
---
::

    from bathy_fix.core.pipeline import FixPipeline, PipelineConfig, PingOutcome

    pipe = FixPipeline(bmap, config)
    #   bmap   : BathymetryMap
    #   config : PipelineConfig, or a FixConfig (pipeline defaults around it), or any object
    #            with a .pipeline_config() method (the fix node's FixNodeParams), or None

    pipe.add_ins(t, position, q, cov6=None, now=None) -> None | reason str
    #   t float s; position (3,) map frame (m); q (4,) (x, y, z, w) base_link -> ENU
    #   (true ENU if heading_reference == "true_north"); cov6 (6, 6) or (36,) ROS pose
    #   covariance (x, y, z, rot x, rot y, rot z) or None; now = the receiver's clock (s) for
    #   the future-stamp check, None = no check.  Returns None when the sample was buffered.
    pipe.add_imu(t, q, cov3=None, now=None) -> None | reason str   # attitude_source "imu"
    pipe.add_prior(t, position, cov6=None, now=None) -> None | reason str  # prior_source
    #   "prior": the prior's position and covariance (a filter's posterior), map frame
    pipe.add_dvl(t, altitude, now=None, received=None) -> None | reason str  # altitude m
    #   received = when the sample arrived (s, the clock of ping_waits_for's now; default
    #   now): the DVL's period and arrival lag are learnt from it
    pipe.ping_waits_for(t, now=None, since=None) -> tuple of stream names  # () = ready
    pipe.ping_ready(t, now=None, since=None) -> bool
    #   since = when the ping arrived, on the clock of now (see "Time alignment")
    out = pipe.process_scan(t, ranges, angles, now=None, intensities=None) -> PingOutcome
    #   ranges (B,) m (NaN / inf / <= 0 / > max_range = no detection); angles (B,) rad,
    #   LaserScan convention (CCW from the sonar x axis); intensities (B,) relative beam
    #   amplitudes, used with range_sigma_from_intensity (fix_node: scan_intensities)
    out = pipe.process_points(t, points, now=None) -> PingOutcome
    #   points (N, 3) detections in the sonar frame (m); NaN rows dropped
    pipe.reject(t, reason, message, status="rejected") -> PingOutcome   # e.g. a message
    #   that did not convert, or a stale ping the node drops: counted like the others
    pipe.counters() -> {"outcomes": {reason: n}, "statuses": {status: n},
                        "inputs": {input reason: n}}
    pipe.reset()                                                   # forget buffers and stamps

``PingOutcome``: ``stamp, status, reason, message, fix (Fix | None), prior_position (3,),
prior_covariance (2, 2), attitude (4,), attitude_covariance (3, 3), eta, altitude,
used_dvl, dvl_rule, dvl_stamps, dvl_offset (3,), n_beams, n_valid, angles, ranges,
predicted_ranges, predicted_sigma, latency``; ``ok``, ``position``, ``covariance6()``.

Time alignment
--------------
A ping is matched with the sensor state *at its own stamp*, whatever order the messages
arrived in: arrival order between topics is never a reason to skip.  Samples of one topic
must come in stamp order; one older than (or equal to) the newest of its topic is refused
and counted (``ins_stamp_backwards``, ``dvl_duplicate_stamp``, ...).

* INS, IMU and prior: interpolated between the samples that bracket the stamp (step 3).
* DVL altitude (step 4): with samples on both sides of the ping, each within
  ``dvl_max_age``, the altitude is interpolated linearly between them (``dvl_rule``
  "interpolated").  With one sample within ``dvl_max_age`` only, its ray is cast from where
  the DVL was *at that sample's stamp*: the DVL row of the Ping gets the offset
  ``R(q(t_dvl)) dvl_mount_xyz + (p_ins(t_dvl) - p_ins(t_ping))``, the INS's own motion
  between the two stamps (relative motion: its drift over a fraction of a second, not its
  absolute error; vertically the trend of its z over ``dvl_max_age`` around the ping, since
  an INS z is often a noisy depth sample per message), so that a DVL at any rate and phase
  is used ("own_stamp").  Further than
  ``dvl_max_age``: ``dvl_stale``, the message says how far.  ``dvl_max_age`` bounds the time
  between the two stamps, not the arrival order.
* Readiness: :meth:`FixPipeline.ping_waits_for` names the streams a ping still waits for,
  ``now`` being the clock the samples arrive on (the node clock, a bag's log time) and
  ``since`` the moment the ping arrived on it.  With ``sync_rule`` "expected" (the default)
  a stream is waited for only while waiting can still change the ping's match:

  - INS / IMU: not at all when the ping lies within ``ins_max_extrapolation`` after the
    newest sample: the pose is then extrapolated from the last two samples (position
    linearly, attitude by slerp; with one sample, or the last two more than ``ins_max_gap``
    apart, the newest as it is), which for a vehicle's smooth motion over a tenth of a
    second costs millimetres, while the next sample of a 10 Hz INS is up to 0.1 s away.
    Beyond that span, as the prior: until a sample at or after the stamp arrives, as long as
    it could still bracket the ping (``ins_max_gap`` after the newest sample, at least
    ``ins_max_extrapolation`` after the stamp).
  - Prior (a filter's posterior jumps at its updates: never extrapolated beyond need): as
    just said.
  - DVL: its period and arrival lag are learnt from its last
    :data:`DVL_TIMING_SAMPLES` arrivals (median stamp spacing, largest arrival minus
    stamp; ``received`` of :meth:`~FixPipeline.add_dvl`).  The ping waits for the first
    sample expected at or after its stamp only when that sample lies within
    ``dvl_max_age`` of the stamp, is expected to arrive by ``since + sync_timeout``
    (:data:`SYNC_JITTER` of slack on the lag), and either is the ping's own (stamped at
    most :data:`SYNC_JITTER` after it: a DVL sampled with the ping and written after the
    scan, in transit; stamps against stamps, so a clock offset between the sensors' stamps
    and the arrival clock does not matter) or the newest sample is too old to be used alone
    (more than ``dvl_max_age`` before the stamp).  Otherwise the newest
    sample is used from its own stamp (step 4), as accurate as a bracket (more so where the
    terrain is not linear between two samples): a 5 Hz DVL on its own clock does not make
    every ping wait for its next sample, and a 1 Hz DVL whose next
    sample comes after the hold does not make a ping wait for nothing.  With one arrival
    known (its lag, not yet a period): for a sample stamped at or before the ping still in
    transit (until the lag after the stamp) when the newest can be used alone, else up to
    ``dvl_max_age`` after the stamp; without any, or without ``since``, as the "stamp" rule.

  Every hold ends at ``since + sync_timeout`` (:meth:`~FixPipeline.ping_ready`).  The DVL
  is waited for when ``require_dvl`` or once a DVL sample has arrived.  ``sync_rule``
  "stamp" is the earlier, fixed rule: every stream is waited for until a sample at or after
  the stamp arrives or its horizon passes (INS / IMU / prior as the prior above, the DVL
  ``dvl_max_age`` after the stamp), whatever ``since``; fix_node then ends the hold
  ``sync_timeout`` after the ping arrived.  fix_node holds a ping until it is ready
  (``since`` = the node clock at its callback); replay holds it until it is ready at the
  bag's log time (``since`` = the ping's log time), by the same rule.  Then the ping is
  processed with what there is.

What a ping goes through
------------------------
1. Stamp checks: finite; not more than ``max_future`` ahead of ``now``; strictly after the
   previous ping (``stamp_backwards`` / ``duplicate_stamp`` otherwise).
2. Input checks: ranges and angles 1-D of one length (``bad_scan``), not empty
   (``empty_scan``), at most :data:`MAX_BEAMS_PER_PING` beams (``too_many_beams``); ranges
   that are not finite, <= 0 or > max_range become NaN (counted in ``n_valid``).
3. INS pose at the ping stamp: position linear, attitude slerp between the bracketing
   samples (``no_ins``, ``ins_gap``); beyond the buffer by up to ``ins_max_extrapolation``
   the last (first) two samples are extrapolated, further is ``ins_extrapolation``.  With
   ``attitude_source="imu"`` the attitude comes from the IMU buffer the same way
   (``no_imu``, ``imu_gap``, ``imu_extrapolation``); with ``prior_source="prior"`` the prior's
   position and covariance come from the prior buffer (``no_prior``, ``prior_gap``,
   ``prior_extrapolation``) while the INS still gives the attitude and the motion.
4. DVL altitude as above (``no_dvl`` / ``dvl_stale``; ``dvl_ins_gap`` when the INS cannot
   place a single sample); without one: skip when ``require_dvl``, else fix from the sonar
   alone (reason ``ok_no_dvl`` when ok).
5. Grid convergence eta: ``heading_reference == "true_north"`` and the map has a CRS:
   :func:`bathy_fix.core.frames.grid_convergence` at the prior; else 0.
6. Beams: cone -> ``cone_beams(-depression, -angles)`` (LaserScan angles are CCW, the
   paper's azimuth is positive to starboard); plane -> ``plane_beams(angles)``; vectors ->
   ``beam_vectors``, one per range (``bad_scan`` when the counts differ); points -> unit
   vectors to the detections (any count: a 4-beam DVL's 4 points).  The sonar mount (xyz,
   rpy) and the attitude take them to the map frame
   (:func:`bathy_fix.core.estimator.ping_from_beams`); a single DVL sample's row gets its
   own-stamp offset (step 4).
7. Prior covariance: the INS (or prior) pose covariance x-y block, eigenvalues clamped to
   ``[min_prior_sigma^2, max_prior_sigma^2]``; unknown (all zero, negative diagonal,
   non-finite) -> ``default_prior_sigma``.
8. Optional skip: ``skip_if_predicted_sigma_above > 0`` evaluates the CRLB at the prior;
   horizontal ``sqrt(Cxx + Cyy)`` above it -> ``predicted_bound``.
9. :func:`bathy_fix.core.estimator.estimate_fix`; its status is the outcome status.  An ok
   fix with a non-finite position or covariance becomes ``rejected`` / ``non_finite``.
   With ``fix_mode`` "window" the fix is the window's instead, and with "auto" the window's
   where the ping's own is unobservable, ambiguous or has too few beams (below).

Window fixes
------------
With ``fix_mode`` "window" or "auto" every ping with a valid ray joins a window buffer with
the INS position at its stamp (``window_ping_without_beams`` counts the others, which are
left out).  The buffer is cut (``inputs['window_cut_ins_gap']`` / ``'window_cut_time_jump'``)
where the INS cannot carry the window from one ping to the next: a gap of more than
``ins_max_gap`` between its samples, or a pause longer than ``window_sec``; :meth:`reset`
empties it; beyond ``window_max_pings`` it is clamped (``window_clamped``; the fix message
says so).  The window at a ping is :func:`bathy_fix.core.window.stack_window` of the pings
of the last ``window_sec`` whose INS displacement stays within ``window_max_drift`` (every
k-th of them beyond ``window_max_rays`` rays), and its fix
:func:`bathy_fix.core.window.estimate_window_fix` (design §3.9): a measurement of the
position at this ping.  The outcome says what the fix is made of: ``fix_kind``,
``window_pings``, ``window_stamps``, ``window_track``.

Statuses are :data:`OUTCOME_STATUSES`: the estimator's ``STATUSES`` plus ``skipped``
(context missing or policy) and ``rejected`` (bad input).  :data:`REASONS` maps every reason
to its status.  The instance is thread-safe: buffers and counters are guarded by a lock
that is not held while the estimator runs (a node may add INS samples meanwhile).
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np

from .bathymetry import BathymetryMap
from .estimator import STATUSES, Fix, FixConfig, crlb, estimate_fix, ping_from_beams
from .frames import cone_beams, down_ray, grid_convergence, plane_beams, rotation_rpy_deg, slerp
from .window import MotionModel, WindowPing, estimate_window_fix, stack_window

__all__ = [
    "FIX_MODES",
    "MAX_BEAMS_PER_PING",
    "OUTCOME_STATUSES",
    "POSITION_LIMITS_M",
    "REASONS",
    "DVL_TIMING_SAMPLES",
    "SYNC_JITTER",
    "SYNC_RULES",
    "FixPipeline",
    "PingOutcome",
    "PipelineConfig",
    "plausible_position",
]

#: Beams (LaserScan ranges or PointCloud2 points) a ping may have; more is refused at once
#: (``too_many_beams``).  Survey multibeams give at most about 1,600 soundings a ping (the
#: paper's sonar 48), while the fix's cost grows with the beams: one 96,000-beam scan
#: stalled fix_node for 24 s, and bench/faults.py measures a fix of 480 beams at 8x, of
#: 2,048 at 37x the cost of the paper's 48 (0.9 s on a loaded 2-core machine;
#: docs/performance.md, "Faults and hostile input").  Anything above 2,048 is malformed or
#: hostile input, refused before any work, so that it cannot hold up the pings behind it.
MAX_BEAMS_PER_PING = 2048

#: Largest |x|, |y|, |z| (m) of a plausible map-frame position: projected coordinates on the
#: Earth stay within 4e7 m, depths and heights within 1.1e4 m.  A corrupted message decodes
#: to any float (1e91 m): such a position is refused as ``bad_position``, never buffered.
POSITION_LIMITS_M = (1e8, 1e8, 1e5)

OUTCOME_STATUSES: tuple[str, ...] = STATUSES + ("skipped", "rejected")

#: What a fix is made from: one ping, the window of pings ending at it, or a window where
#: the ping alone is not enough.
FIX_MODES = ("ping", "window", "auto")

#: ``PipelineConfig.sync_rule`` values (module docstring, "Time alignment")
SYNC_RULES = ("expected", "stamp")

#: DVL arrivals (stamp, arrival) from which its period and arrival lag are learnt
DVL_TIMING_SAMPLES = 16

#: Slack (s) of the hold's DVL expectation: a sample stamped this much after the ping
#: arrived still counts as taken (the sensors' and the clocks' jitter), and one is waited
#: for until this much after its expected arrival
SYNC_JITTER = 0.01

#: Ping-fix statuses after which fix_mode "auto" tries a window.
_AUTO_WINDOW_STATUSES = ("unobservable", "ambiguous", "too_few_beams")

#: reason -> status.  Estimator statuses are their own reasons (plus "ok_no_dvl").
REASONS: dict[str, str] = {s: s for s in STATUSES}
REASONS.update({
    "ok_no_dvl": "ok",
    # bad input
    "bad_stamp": "rejected", "stamp_future": "rejected", "stamp_backwards": "rejected",
    "duplicate_stamp": "rejected", "bad_scan": "rejected", "empty_scan": "rejected",
    "too_many_beams": "rejected",
    "bad_message": "rejected", "wrong_frame": "rejected", "non_finite": "rejected",
    "estimator_error": "rejected",
    # missing context / policy
    "no_ins": "skipped", "ins_extrapolation": "skipped", "ins_gap": "skipped",
    "no_imu": "skipped", "imu_extrapolation": "skipped", "imu_gap": "skipped",
    "no_prior": "skipped", "prior_extrapolation": "skipped", "prior_gap": "skipped",
    "no_dvl": "skipped", "dvl_stale": "skipped", "dvl_ins_gap": "skipped",
    "predicted_bound": "skipped",
    "stale_ping": "skipped",
    "interrupted": "skipped",  # replay: a signal stopped it before the ping was matched
})


# ----------------------------------------------------------------------------- config
@dataclass(frozen=True)
class PipelineConfig:
    """Settings of :class:`FixPipeline` (the parameters of the same names in
    :mod:`bathy_fix.interfaces.params.fix_node`; times in s, lengths in m, angles in deg).

    Attributes
    ----------
    sonar_geometry : "cone" or "plane" (LaserScan input)
    sonar_depression_deg : cone depression below the sonar x-y plane, downward positive
    sonar_mount_xyz, sonar_mount_rpy_deg : sonar_link in base_link (FLU m; roll, pitch, yaw)
    dvl_mount_xyz : DVL position in base_link (m)
    range_cv, range_sigma_min : sonar sigma = max(cv * range, sigma_min)
    range_sigma_from_intensity : divide each scan beam's sigma by its relative intensity,
        clipped to [intensity_min, 1] (:meth:`FixPipeline.process_scan`)
    dvl_sigma : DVL altitude sigma
    heading_reference : "true_north" (apply grid convergence) or "grid"
    attitude_source : "ins" (attitude of add_ins) or "imu" (add_imu)
    prior_source : "ins" (the prior is the INS pose of add_ins) or "prior" (add_prior: e.g. a
        filter's posterior; the INS still gives the attitude and the relative motion)
    require_dvl : skip pings with no DVL altitude within dvl_max_age
    dvl_max_age : largest |t_dvl - t_ping| of a DVL sample used (module docstring)
    ins_max_extrapolation : largest distance of a ping beyond the INS / IMU buffer; with
        ``sync_rule`` "expected" also the span after the newest INS / IMU sample within
        which a ping does not wait for the next one (module docstring, "Time alignment")
    sync_rule : "expected" (wait only for what can still change the match) or "stamp"
        (wait for a sample at or after the stamp of every stream; the earlier rule)
    sync_timeout : longest hold of a ping (s after it arrived, ``since``), node and replay
    ins_max_gap : largest spacing of two samples interpolated between
    buffer_sec : buffers keep this long back from their newest sample
    max_future : largest lead of a stamp over ``now``
    min_prior_sigma, max_prior_sigma : clamp of the prior's horizontal sigma (eigenvalues)
    default_prior_sigma : prior sigma when the INS reports no covariance
    attitude_sigma_default_deg : attitude sigma reported when the INS / IMU reports none
    skip_if_predicted_sigma_above : CRLB-at-prior skip threshold (0 = never skip)
    beam_vectors : with ``sonar_geometry == "vectors"``: the beams as unit vectors in the
        sonar frame (FLU), 3 numbers per beam (normalised here), in the order of a scan's
        ranges (a 4-beam DVL: :func:`bathy_fix.core.sensors.janus_beams`)
    fix_mode : "ping" (a fix from each ping alone), "window" (every fix from the window of
        pings ending at the ping) or "auto" (the ping's fix, and a window fix where that is
        unobservable, ambiguous, has too few beams, or is weaker than ``window_auto_sigma``)
    window_sec : longest window (s); where the window buffer (``window_max_pings``) holds
        less than that, the window is clamped to what it holds (stated in the fix message)
    window_max_drift : a window stops at the oldest ping whose INS displacement to the last
        ping has a horizontal 1-sigma (:class:`bathy_fix.core.window.MotionModel`) within this
        (m)
    window_max_pings : the window buffer's length (pings); older pings are dropped
    window_max_rays : a window whose pings hold more rays with a range than this uses every
        k-th ping (counted back from the last, k the smallest that brings it within): the
        cost of a fix grows with its rays, and successive pings of a multibeam see nearly the
        same patch
    window_drift_fraction, window_random_walk, window_z_sigma : the INS relative-motion error
        model (:class:`~bathy_fix.core.window.MotionModel`: fraction of distance, m/sqrt(s),
        m)
    window_auto_sigma : in "auto", also a window where the ping's ok fix has a horizontal
        1-sigma above this (m; 0 = only where the ping's fix is not ok)
    fix : FixConfig of the estimator (noise, method, min_beams, max_range, ...)
    """

    sonar_geometry: str = "cone"
    sonar_depression_deg: float = 15.0
    sonar_mount_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sonar_mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    dvl_mount_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    range_cv: float = 0.05
    range_sigma_min: float = 0.1
    range_sigma_from_intensity: bool = False
    intensity_min: float = 0.2
    dvl_sigma: float = 0.1
    heading_reference: str = "true_north"
    attitude_source: str = "ins"
    prior_source: str = "ins"
    require_dvl: bool = True
    dvl_max_age: float = 0.5
    ins_max_extrapolation: float = 0.1
    sync_rule: str = "expected"
    sync_timeout: float = 0.25
    ins_max_gap: float = 1.0
    buffer_sec: float = 10.0
    max_future: float = 0.5
    min_prior_sigma: float = 0.5
    max_prior_sigma: float = 50.0
    default_prior_sigma: float = 5.0
    attitude_sigma_default_deg: float = 1.0
    skip_if_predicted_sigma_above: float = 0.0
    beam_vectors: tuple[float, ...] = ()
    fix_mode: str = "ping"
    window_sec: float = 60.0
    window_max_drift: float = 2.0
    window_max_pings: int = 240
    window_max_rays: int = 400
    window_drift_fraction: float = 0.01
    window_random_walk: float = 0.01
    window_z_sigma: float = 0.05
    window_auto_sigma: float = 0.0
    fix: FixConfig = field(default_factory=FixConfig)

    def __post_init__(self) -> None:
        choices = {"sonar_geometry": ("cone", "plane", "vectors"),
                   "fix_mode": FIX_MODES,
                   "heading_reference": ("true_north", "grid"),
                   "attitude_source": ("ins", "imu"),
                   "prior_source": ("ins", "prior"),
                   "sync_rule": SYNC_RULES}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"PipelineConfig.{name} must be one of {allowed}, got "
                                 f"{getattr(self, name)!r}")
        for name in ("sonar_mount_xyz", "sonar_mount_rpy_deg", "dvl_mount_xyz"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"PipelineConfig.{name} must be 3 finite numbers, got "
                                 f"{getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(a) for a in v))
        if not -90.0 < self.sonar_depression_deg < 90.0:
            raise ValueError("PipelineConfig.sonar_depression_deg must be in (-90, 90), got "
                             f"{self.sonar_depression_deg!r}")
        positive = ("range_sigma_min", "dvl_sigma", "dvl_max_age", "ins_max_gap", "buffer_sec",
                    "min_prior_sigma", "max_prior_sigma", "default_prior_sigma",
                    "attitude_sigma_default_deg")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"PipelineConfig.{name} must be > 0, got "
                                 f"{getattr(self, name)!r}")
        if not 0.0 < self.intensity_min <= 1.0:
            raise ValueError("PipelineConfig.intensity_min must be in (0, 1], got "
                             f"{self.intensity_min!r}")
        for name in ("range_cv", "ins_max_extrapolation", "max_future",
                     "skip_if_predicted_sigma_above", "sync_timeout"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"PipelineConfig.{name} must be >= 0, got "
                                 f"{getattr(self, name)!r}")
        if not (self.min_prior_sigma <= self.default_prior_sigma <= self.max_prior_sigma):
            raise ValueError("PipelineConfig needs min_prior_sigma <= default_prior_sigma <= "
                             "max_prior_sigma")
        if not isinstance(self.fix, FixConfig):
            raise ValueError(f"PipelineConfig.fix must be a FixConfig, got {type(self.fix)}")
        self._check_window()

    def _check_window(self) -> None:
        """Validate (and normalise) the beam vectors and the window settings."""
        v = np.asarray(self.beam_vectors, dtype=float).reshape(-1)
        if v.size % 3 or not np.all(np.isfinite(v)):
            raise ValueError("PipelineConfig.beam_vectors must be finite numbers, 3 per beam, "
                             f"got {len(self.beam_vectors)} values")
        n = np.linalg.norm(v.reshape(-1, 3), axis=1)
        if np.any(n < 1e-9):
            raise ValueError("PipelineConfig.beam_vectors has a zero vector (beam "
                             f"{int(np.argmin(n))})")
        if self.sonar_geometry == "vectors" and v.size == 0:
            raise ValueError("PipelineConfig.sonar_geometry 'vectors' needs beam_vectors")
        object.__setattr__(self, "beam_vectors",
                           tuple(float(a) for a in (v.reshape(-1, 3) / n[:, None]).ravel()))
        for name in ("window_sec", "window_max_drift"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PipelineConfig.{name} must be > 0, got "
                                 f"{getattr(self, name)!r}")
        for name in ("window_max_pings", "window_max_rays"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"PipelineConfig.{name} must be an integer >= 1, got {v!r}")
        MotionModel(float(self.window_drift_fraction), float(self.window_random_walk),
                    float(self.window_z_sigma))
        if not self.window_auto_sigma >= 0:
            raise ValueError("PipelineConfig.window_auto_sigma must be >= 0, got "
                             f"{self.window_auto_sigma!r}")

    @property
    def motion_model(self) -> MotionModel:
        """The window's INS relative-motion error model."""
        return MotionModel(float(self.window_drift_fraction), float(self.window_random_walk),
                           float(self.window_z_sigma))



# ----------------------------------------------------------------------------- outcome
@dataclass
class PingOutcome:
    """What became of one ping.

    Attributes
    ----------
    stamp : float, ping time (s)
    status : str, one of OUTCOME_STATUSES ("ok" only for a fix safe to publish / fuse)
    reason : str, key of REASONS (machine-readable cause; equals status for estimator
        statuses except "ok_no_dvl")
    message : str, one human sentence
    fix : Fix or None (None when the estimator did not run)
    prior_position : (3,) ndarray or None, INS position at the stamp, map frame (m)
    prior_covariance : (2, 2) ndarray or None, prior x-y covariance given to the search (m^2)
    attitude : (4,) ndarray or None, attitude at the stamp (x, y, z, w), base_link -> ENU
        (true ENU when heading_reference is true_north): what a fix message carries
    attitude_covariance : (3, 3) ndarray or None, rotation covariance (rad^2), always finite
    eta : float, grid convergence used (rad)
    altitude : float or None, DVL altitude used (m)
    used_dvl : bool
    dvl_rule : "" (no DVL), "interpolated" (between two samples) or "own_stamp" (one sample,
        cast from the DVL's position at its stamp; module docstring)
    dvl_stamps : tuple of the stamps (s) of the DVL samples used
    dvl_offset : (3,) ndarray or None, the DVL ray's origin minus the vehicle position at the
        ping, map frame (m): the rotated lever arm, plus the INS motion to the DVL stamp
    n_beams : int, sonar beams in the input;  n_valid : int, of them with a usable range
    angles : (B,) ndarray or None, LaserScan angles (rad); None for point input
    ranges : (B,) ndarray or None, measured sonar ranges after sanitising (m, NaN = none)
    predicted_ranges : (B,) ndarray or None, ranges predicted at the fix position for every
        sonar beam (m, NaN = no hit)
    predicted_sigma : float, CRLB sqrt(Cxx + Cyy) at the prior when the skip test ran (m)
    latency : float, wall time spent in the pipeline on this ping (s)
    fix_kind : "ping" (the fix is this ping's alone), "window" (from the window of pings
        ending at this ping: a measurement at this ping's stamp) or "" (no fix)
    window_pings : int, pings whose rays the fix used (1 for a ping fix, 0 without a fix)
    window_stamps : tuple of the window's ping stamps (s), oldest first; () for a ping fix
    window_track : (K, 3) ndarray or None, the window's pings placed by the fix: the fix
        position plus the INS displacement from the last ping to each, map frame (m)
    fusion_scale : float, the factor (>= 1) on the fix covariance in what is published and
        fused (:meth:`covariance6`, :meth:`fusion_covariance`): a window fix shares most of
        its pings with the window fix before it, and a filter fusing both as independent
        would count the shared pings twice; with ``n`` pings of which ``n_new`` were in no
        earlier ok window fix, the factor is ``n / n_new`` (1 for a ping fix), so that a run
        of overlapping windows carries about one window's information per window length
    """

    stamp: float
    status: str
    reason: str
    message: str
    fix: Fix | None = None
    prior_position: np.ndarray | None = None
    prior_covariance: np.ndarray | None = None
    attitude: np.ndarray | None = None
    attitude_covariance: np.ndarray | None = None
    eta: float = 0.0
    altitude: float | None = None
    used_dvl: bool = False
    dvl_rule: str = ""
    dvl_stamps: tuple[float, ...] = ()
    dvl_offset: np.ndarray | None = None
    n_beams: int = 0
    n_valid: int = 0
    angles: np.ndarray | None = None
    ranges: np.ndarray | None = None
    predicted_ranges: np.ndarray | None = None
    predicted_sigma: float = float("nan")
    latency: float = 0.0
    fix_kind: str = ""
    window_pings: int = 0
    window_stamps: tuple[float, ...] = ()
    window_track: np.ndarray | None = None
    fusion_scale: float = 1.0

    @property
    def ok(self) -> bool:
        """A fix safe to publish: status "ok", finite position and covariance."""
        return self.status == "ok" and self.fix is not None

    @property
    def position(self) -> np.ndarray | None:
        """(3,) fix position (map frame, m) or None."""
        return None if self.fix is None else self.fix.position

    def fusion_covariance(self) -> np.ndarray:
        """(3, 3) covariance to publish and fuse: the fix's times ``fusion_scale`` (m^2).

        Raises ValueError when there is no fix."""
        if self.fix is None:
            raise ValueError(f"ping at {self.stamp} has no fix ({self.status}: {self.reason})")
        return np.asarray(self.fix.covariance, dtype=float) * float(self.fusion_scale)

    def covariance6(self) -> np.ndarray:
        """(6, 6) ROS pose covariance: the fix's (times ``fusion_scale``) in x, y, z;
        attitude covariance in rotation.

        Raises ValueError when there is no fix (check ``ok`` first).
        """
        if self.fix is None:
            raise ValueError(f"ping at {self.stamp} has no fix ({self.status}: {self.reason})")
        c = np.zeros((6, 6))
        c[:3, :3] = self.fusion_covariance()
        if self.attitude_covariance is not None:
            c[3:, 3:] = self.attitude_covariance
        return c


# ----------------------------------------------------------------------------- buffers
class _Buffer:
    """Time-ordered samples; prunes to ``length`` seconds behind the newest."""

    __slots__ = ("times", "values", "length")

    def __init__(self, length: float) -> None:
        self.times: list[float] = []
        self.values: list[Any] = []
        self.length = length

    def __len__(self) -> int:
        return len(self.times)

    def order(self, t: float) -> str | None:
        if self.times:
            if t < self.times[-1]:
                return "stamp_backwards"
            if t == self.times[-1]:
                return "duplicate_stamp"
        return None

    def append(self, t: float, value: Any) -> None:
        self.times.append(t)
        self.values.append(value)
        cut = bisect.bisect_left(self.times, t - self.length)
        if cut > 0 and cut > len(self.times) // 4:
            del self.times[:cut]
            del self.values[:cut]

    def clear(self) -> None:
        self.times.clear()
        self.values.clear()

    def bracket(self, t: float, tol: float, gap: float) -> tuple[int, int, float] | str:
        """(i0, i1, f) with value ~ v[i0] + f (v[i1] - v[i0]); or a reason string."""
        n = len(self.times)
        if n == 0:
            return "empty"
        t0, tn = self.times[0], self.times[-1]
        if t > tn + tol or t < t0 - tol:
            return "extrapolation"
        if n == 1:
            return 0, 0, 0.0
        if t >= tn:
            i0, i1 = n - 2, n - 1
            if self.times[i1] - self.times[i0] > gap:
                return i1, i1, 0.0
        elif t <= t0:
            i0, i1 = 0, 1
            if self.times[i1] - self.times[i0] > gap:
                return i0, i0, 0.0
        else:
            i1 = bisect.bisect_right(self.times, t)
            i0 = i1 - 1
            if self.times[i1] - self.times[i0] > gap:
                return "gap"
        ta, tb = self.times[i0], self.times[i1]
        return i0, i1, (t - ta) / (tb - ta)

    def newest(self) -> float | None:
        return self.times[-1] if self.times else None


class _Timing:
    """A stream's last arrivals: (stamp, arrival) pairs, whence its period and arrival lag
    (:meth:`FixPipeline.ping_waits_for`).  Fed under the pipeline's lock."""

    __slots__ = ("stamps", "lags")

    def __init__(self) -> None:
        self.stamps: deque[float] = deque(maxlen=DVL_TIMING_SAMPLES)
        self.lags: deque[float] = deque(maxlen=DVL_TIMING_SAMPLES)

    def add(self, t: float, received: float | None) -> None:
        if received is None or not math.isfinite(received):
            return
        self.stamps.append(t)
        self.lags.append(received - t)

    def clear(self) -> None:
        self.stamps.clear()
        self.lags.clear()

    def learnt(self) -> tuple[float | None, float] | None:
        """(period s, arrival lag s): the median stamp spacing (None with one arrival) and the
        largest arrival minus stamp of the kept arrivals; None without any."""
        if not self.stamps:
            return None
        if len(self.stamps) < 2:
            return None, float(self.lags[0])
        gaps = np.diff(np.asarray(self.stamps))
        return float(np.median(gaps)), float(max(self.lags))


class _Dvl(NamedTuple):
    """The DVL altitude chosen for a ping (under the lock; step 4 of the module docstring)."""

    altitude: float | None
    rule: str = ""                    # "", "interpolated", "own_stamp"
    stamps: tuple[float, ...] = ()
    motion: np.ndarray | None = None  # (3,) INS motion from the ping to the DVL stamp (m)
    q: np.ndarray | None = None       # attitude at the DVL stamp (own_stamp), or None
    reason: str | None = None         # why there is none
    message: str = ""


def _lerp_cov(c0: np.ndarray | None, c1: np.ndarray | None, f: float) -> np.ndarray | None:
    """Covariances of two bracketing samples interpolated (f clipped to [0, 1]); the one
    reported when the other is not; None when neither is."""
    if c0 is not None and c1 is not None:
        return c0 + min(max(f, 0.0), 1.0) * (c1 - c0)
    return c0 if c0 is not None else c1


def _stamp_reason(t: Any, now: float | None, max_future: float) -> tuple[float, str | None]:
    try:
        tf = float(t)
    except (TypeError, ValueError):
        return float("nan"), "bad_stamp"
    if not math.isfinite(tf):
        return tf, "bad_stamp"
    if now is not None and math.isfinite(float(now)) and tf > float(now) + max_future:
        return tf, "stamp_future"
    return tf, None


def _position(position: Any) -> np.ndarray | None:
    """(3,) finite, plausible float position (:data:`POSITION_LIMITS_M`), or None when
    ``position`` is not one."""
    try:
        p = np.asarray(position, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return None
    ok = p.shape == (3,) and np.all(np.isfinite(p)) and np.all(np.abs(p) <= POSITION_LIMITS_M)
    return p if ok else None


def plausible_position(position: Any) -> bool:
    """True for a (3,) map-frame position (m) that is finite and within
    :data:`POSITION_LIMITS_M` (what the pipeline buffers)."""
    return _position(position) is not None


def _quaternion(q: Any) -> np.ndarray | None:
    try:
        a = np.asarray(q, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return None
    if a.shape != (4,) or not np.all(np.isfinite(a)):
        return None
    n = float(np.linalg.norm(a))
    if n < 1e-6:
        return None
    return a / n


def _known_cov(c: Any, shape: tuple[int, int]) -> np.ndarray | None:
    """A usable covariance, or None for 'not reported' (zeros, -1, non-finite, wrong shape)."""
    if c is None:
        return None
    try:
        a = np.asarray(c, dtype=float)
    except (TypeError, ValueError):
        return None
    if a.size != shape[0] * shape[1]:
        return None
    a = a.reshape(shape)
    if not np.all(np.isfinite(a)) or not np.any(a) or np.any(np.diag(a) < 0):
        return None
    return 0.5 * (a + a.T)


# ----------------------------------------------------------------------------- pipeline
class FixPipeline:
    """Buffers of INS / IMU / DVL samples and the per-ping fix (see the module docstring).

    Parameters
    ----------
    bmap : BathymetryMap
    config : PipelineConfig, FixConfig, an object with ``pipeline_config()`` (such as
        :class:`bathy_fix.interfaces.params.fix_node.FixNodeParams`), or None (defaults)

    A map reprojected from a geographic file (``bmap.resampling_sigma`` > 0,
    :func:`bathy_fix.core.mapio.resampling_rms`) has its resampling error added to
    ``config.fix.map_sigma`` in quadrature: the fixes' bound then covers it.
    """

    def __init__(self, bmap: BathymetryMap, config: Any = None) -> None:
        if not isinstance(bmap, BathymetryMap):
            raise ValueError(f"bmap must be a BathymetryMap, got {type(bmap).__name__}")
        if config is None:
            config = PipelineConfig()
        elif isinstance(config, FixConfig):
            config = PipelineConfig(fix=config)
        elif not isinstance(config, PipelineConfig):
            make = getattr(config, "pipeline_config", None)
            if make is None:
                raise ValueError("config must be a PipelineConfig, a FixConfig or have a "
                                 f"pipeline_config() method, got {type(config).__name__}")
            config = make()
        resampling = float(getattr(bmap, "resampling_sigma", 0.0) or 0.0)
        if resampling > 0:  # a reprojected map: its resampling error is map error
            config = replace(config, fix=replace(
                config.fix, map_sigma=math.hypot(config.fix.map_sigma, resampling)))
        self.map = bmap
        self.config: PipelineConfig = config
        self._mount = rotation_rpy_deg(config.sonar_mount_rpy_deg)
        self._lock = threading.Lock()
        self._ins = _Buffer(config.buffer_sec)
        self._imu = _Buffer(config.buffer_sec)
        self._prior = _Buffer(config.buffer_sec)
        self._dvl = _Buffer(config.buffer_sec)
        self._dvl_timing = _Timing()
        self._window: list[WindowPing] = []
        self._window_clamped = False
        #: ping stamps of the last ok window fix (what the next one's overlap is counted on)
        self._fused_stamps: frozenset[float] = frozenset()
        self._beam_vectors = np.asarray(config.beam_vectors, dtype=float).reshape(-1, 3)
        self._last_ping: float | None = None
        self._outcomes: Counter[str] = Counter()
        self._statuses: Counter[str] = Counter()
        self._inputs: Counter[str] = Counter()
        self.last_outcome: PingOutcome | None = None
        self.last_ok: PingOutcome | None = None

    # ------------------------------------------------------------------ inputs
    def _add(self, kind: str, buf: _Buffer, t: Any, value_fn, now: float | None) -> str | None:
        tf, why = _stamp_reason(t, now, self.config.max_future)
        value = None
        if why is None:
            value, why = value_fn()
        with self._lock:
            if why is None:
                why = buf.order(tf)
            if why is None:
                buf.append(tf, value)
                self._inputs[f"{kind}_ok"] += 1
                return None
            self._inputs[f"{kind}_{why}"] += 1
            return f"{kind}_{why}"

    def add_ins(self, t: float, position, q, cov6=None, now: float | None = None) -> str | None:
        """Buffer an INS sample.  Returns None, or why it was refused (``ins_*`` reason).

        Parameters
        ----------
        t : stamp (s);  position : (3,) map frame (m);  q : (4,) (x, y, z, w)
        cov6 : (6, 6) or (36,) pose covariance (m^2, rad^2) or None; zeros / -1 / non-finite
            mean "not reported" (defaults are used)
        now : receiver clock (s) for the future check, or None
        """
        def value():
            p = _position(position)
            if p is None:
                return None, "bad_position"
            qq = _quaternion(q)
            if qq is None:
                return None, "bad_quaternion"
            c = _known_cov(cov6, (6, 6))
            return (p, qq, c), None

        return self._add("ins", self._ins, t, value, now)

    def add_imu(self, t: float, q, cov3=None, now: float | None = None) -> str | None:
        """Buffer an IMU attitude (used when ``attitude_source == "imu"``).

        ``q`` (4,) (x, y, z, w); ``cov3`` (3, 3) / (9,) orientation covariance or None.
        Returns None or an ``imu_*`` reason.
        """
        def value():
            qq = _quaternion(q)
            if qq is None:
                return None, "bad_quaternion"
            return (qq, _known_cov(cov3, (3, 3))), None

        return self._add("imu", self._imu, t, value, now)

    def add_prior(self, t: float, position, cov6=None, now: float | None = None) -> str | None:
        """Buffer a prior sample (used when ``prior_source == "prior"``): a position (3,) in the
        map frame (m) and its (6, 6) / (36,) pose covariance or None (zeros / -1 / non-finite:
        not reported).  Returns None or a ``prior_*`` reason."""
        def value():
            p = _position(position)
            if p is None:
                return None, "bad_position"
            return (p, _known_cov(cov6, (6, 6))), None

        return self._add("prior", self._prior, t, value, now)

    def add_dvl(self, t: float, altitude, now: float | None = None,
                received: float | None = None) -> str | None:
        """Buffer a DVL altitude (m, > 0).  NaN / inf / <= 0 is refused (``dvl_invalid``).

        ``received`` (s, default ``now``) is when the sample arrived, on the clock of
        :meth:`ping_waits_for`'s ``now``: the buffered samples' arrivals give the DVL's
        period and arrival lag (module docstring, "Time alignment")."""
        def value():
            try:
                a = float(altitude)
            except (TypeError, ValueError):
                return None, "invalid"
            if not (math.isfinite(a) and a > 0):
                return None, "invalid"
            return a, None

        why = self._add("dvl", self._dvl, t, value, now)
        if why is None:
            arrived = now if received is None else received
            with self._lock:
                self._dvl_timing.add(float(t), None if arrived is None else float(arrived))
        return why

    def reset(self) -> None:
        """Forget every buffered sample and the last ping stamp (counters are kept)."""
        with self._lock:
            self._ins.clear()
            self._imu.clear()
            self._prior.clear()
            self._dvl.clear()
            self._dvl_timing.clear()
            self._window.clear()
            self._fused_stamps = frozenset()
            self._last_ping = None

    # ------------------------------------------------------------------ readiness
    def _streams(self) -> list[tuple[str, _Buffer]]:
        """(name, buffer) of every stream a ping uses (the DVL's: see ping_waits_for)."""
        cfg = self.config
        out = [("ins", self._ins)]
        if cfg.attitude_source == "imu":
            out.append(("imu", self._imu))
        if cfg.prior_source == "prior":
            out.append(("prior", self._prior))
        if cfg.require_dvl or len(self._dvl):
            out.append(("dvl", self._dvl))
        return out

    def ping_waits_for(self, t: Any, now: float | None = None,
                       since: float | None = None) -> tuple[str, ...]:
        """The streams (``ins``, ``imu``, ``prior``, ``dvl``) a ping stamped ``t`` still
        waits for; empty = ready (module docstring, "Time alignment").

        ``now`` is the clock the samples arrive on (s; None = unknown: every stream whose
        newest sample is older than ``t`` is waited for; inf = the streams have ended) and
        ``since`` the moment the ping arrived on that clock (None = unknown: the DVL's
        expectation is not applied).  With ``sync_rule`` "stamp" ``since`` is not used.  The
        streams are named whether or not the hold is over (``sync_timeout`` after
        ``since``: :meth:`ping_ready`), so that a holder can say which ones it gave up on.
        A non-finite ``t`` waits for nothing.
        """
        try:
            tf = float(t)
        except (TypeError, ValueError):
            return ()
        if not math.isfinite(tf):
            return ()
        cfg = self.config
        clock = None if now is None or math.isnan(float(now)) else float(now)  # inf: past all
        arrived = None
        if cfg.sync_rule == "expected" and since is not None and math.isfinite(float(since)):
            arrived = float(since)
        waits = []
        with self._lock:
            for name, buf in self._streams():
                until = self._wait_until(name, buf, tf, arrived)
                if until is None:
                    continue
                if clock is None or clock <= until:
                    waits.append(name)
        return tuple(waits)

    def _wait_until(self, name: str, buf: _Buffer, t: float,
                    since: float | None) -> float | None:
        """The last clock time at which a sample of stream ``name`` is waited for by a ping
        at ``t`` (``since``: its arrival under the "expected" rule, else None), or None when
        it is not waited for; under the lock."""
        cfg = self.config
        newest = buf.newest()
        if newest is not None and newest >= t:
            return None
        expected = cfg.sync_rule == "expected"
        if name == "dvl":
            return self._dvl_until(t, newest, since) if expected else t + cfg.dvl_max_age
        if (expected and name in ("ins", "imu") and newest is not None
                and t - newest <= cfg.ins_max_extrapolation):
            return None  # extrapolated from the last samples (step 3)
        until = t + cfg.ins_max_extrapolation
        if newest is not None:
            until = max(until, newest + cfg.ins_max_gap)
        return until

    def _dvl_until(self, t: float, newest: float | None, since: float | None) -> float | None:
        """The "expected" rule's wait for the DVL (module docstring): the clock time until
        which a ping at ``t`` that arrived at ``since`` waits for the DVL, or None; under the
        lock."""
        cfg = self.config
        timing = self._dvl_timing.learnt()
        usable = newest is not None and t - newest <= cfg.dvl_max_age
        if since is None or newest is None or timing is None:
            return t + cfg.dvl_max_age
        period, lag = timing
        if period is None or not period > 0:  # one arrival: its lag, not yet its period
            return t + lag + SYNC_JITTER if usable else t + cfg.dvl_max_age
        # the first sample due at or after t (a tenth of a period of slack on the phase)
        k = max(1, math.ceil((t - newest) / period - 0.1))
        t_next = newest + k * period
        arrival = t_next + lag + SYNC_JITTER
        if t_next - t > cfg.dvl_max_age or arrival > since + cfg.sync_timeout:
            return None  # nothing usable can come within the hold
        if usable and t_next > t + SYNC_JITTER:
            return None  # taken after the ping: the newest, from its own stamp
        return arrival

    def ping_ready(self, t: Any, now: float | None = None, since: float | None = None) -> bool:
        """True when :meth:`ping_waits_for` names no stream, or (``sync_rule`` "expected")
        the hold is over: ``now`` more than ``sync_timeout`` after ``since``."""
        cfg = self.config
        if (cfg.sync_rule == "expected" and now is not None and since is not None
                and float(now) > float(since) + cfg.sync_timeout):
            return True
        return not self.ping_waits_for(t, now, since)

    # ------------------------------------------------------------------ bookkeeping
    def _finish(self, out: PingOutcome, t_start: float | None = None) -> PingOutcome:
        if t_start is not None:
            out.latency = time.perf_counter() - t_start
        with self._lock:
            self._outcomes[out.reason] += 1
            self._statuses[out.status] += 1
            self.last_outcome = out
            if out.ok:
                self.last_ok = out
        return out

    def reject(self, t: float, reason: str, message: str, status: str | None = None,
               **fields: Any) -> PingOutcome:
        """Record a ping that did not reach the pipeline proper (counted like the others).

        ``status`` defaults to ``REASONS[reason]`` (``rejected`` for unknown reasons).
        """
        st = status or REASONS.get(reason, "rejected")
        try:
            tf = float(t)
        except (TypeError, ValueError):
            tf = float("nan")
        return self._finish(PingOutcome(stamp=tf, status=st, reason=reason, message=message,
                                        **fields))

    def counters(self) -> dict[str, dict[str, int]]:
        """Snapshot: ``outcomes`` per reason, ``statuses`` per status, ``inputs`` per
        input result (``ins_ok``, ``ins_stamp_backwards``, ``dvl_invalid``, ...)."""
        with self._lock:
            return {"outcomes": dict(self._outcomes), "statuses": dict(self._statuses),
                    "inputs": dict(self._inputs)}

    @property
    def last_ping_stamp(self) -> float | None:
        return self._last_ping

    # ------------------------------------------------------------------ pings
    def process_scan(self, t: float, ranges, angles, now: float | None = None,
                     intensities=None) -> PingOutcome:
        """One LaserScan-style ping: ranges (B,) m and angles (B,) rad (CCW).

        ``intensities``: None, or (B,) relative beam amplitudes; with
        ``range_sigma_from_intensity`` each beam's sigma is divided by its intensity clipped to
        [intensity_min, 1] (a non-finite one counts as intensity_min).  Without one per beam the
        beams are nominal and the ping counts in ``inputs['scan_intensities_missing']``.
        """
        t_start = time.perf_counter()
        tf, early = self._check_stamp(t, now, t_start)
        if early is not None:
            return early
        try:
            r = np.asarray(ranges, dtype=float)
            a = np.asarray(angles, dtype=float)
        except (TypeError, ValueError) as exc:
            return self._finish(PingOutcome(tf, "rejected", "bad_scan",
                                            f"ranges / angles are not numeric: {exc}"), t_start)
        if r.ndim != 1 or a.ndim != 1 or r.shape != a.shape:
            return self._finish(PingOutcome(tf, "rejected", "bad_scan",
                                            f"ranges {r.shape} and angles {a.shape} must be "
                                            "1-D of one length"), t_start)
        if r.size == 0:
            return self._finish(PingOutcome(tf, "rejected", "empty_scan", "scan has no beams"),
                                t_start)
        if r.size > MAX_BEAMS_PER_PING:
            return self._too_many(tf, r.size, t_start)
        if not np.all(np.isfinite(a)):
            return self._finish(PingOutcome(tf, "rejected", "bad_scan",
                                            "scan angles are not all finite"), t_start)
        cfg = self.config
        if cfg.sonar_geometry == "cone":
            beams = cone_beams(-math.radians(cfg.sonar_depression_deg), -a)
        elif cfg.sonar_geometry == "plane":
            beams = plane_beams(a)
        elif r.size != self._beam_vectors.shape[0]:
            return self._finish(PingOutcome(tf, "rejected", "bad_scan",
                                            f"scan has {r.size} ranges for "
                                            f"{self._beam_vectors.shape[0]} beam_vectors"),
                                t_start)
        else:
            beams = self._beam_vectors
        gain = None
        if cfg.range_sigma_from_intensity:
            gain = self._intensity_gain(intensities, r.size)
        return self._process(tf, now, beams, r, a, t_start, gain)

    def _intensity_gain(self, intensities, n: int) -> np.ndarray | None:
        """(n,) sigma factors 1 / clip(intensity, intensity_min, 1), or None (nominal beams,
        counted) when ``intensities`` is not n numbers."""
        lo = self.config.intensity_min
        try:
            i = None if intensities is None else np.asarray(intensities, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            i = None
        if i is None or i.size != n:
            with self._lock:
                self._inputs["scan_intensities_missing"] += 1
            return None
        i = np.where(np.isfinite(i), i, lo)
        return 1.0 / np.clip(i, lo, 1.0)

    def process_points(self, t: float, points, now: float | None = None) -> PingOutcome:
        """One ping of detections (N, 3) in the sonar frame (m); NaN / zero rows dropped."""
        t_start = time.perf_counter()
        tf, early = self._check_stamp(t, now, t_start)
        if early is not None:
            return early
        try:
            pts = np.asarray(points, dtype=float)
        except (TypeError, ValueError) as exc:
            return self._finish(PingOutcome(tf, "rejected", "bad_scan",
                                            f"points are not numeric: {exc}"), t_start)
        if pts.ndim != 2 or pts.shape[1] != 3:
            if pts.size == 0:
                pts = pts.reshape(0, 3)
            else:
                return self._finish(PingOutcome(tf, "rejected", "bad_scan",
                                                f"points must have shape (N, 3), got "
                                                f"{pts.shape}"), t_start)
        n_in = pts.shape[0]
        if n_in > MAX_BEAMS_PER_PING:
            return self._too_many(tf, n_in, t_start)
        rng = np.linalg.norm(pts, axis=1) if n_in else np.zeros(0)
        keep = np.all(np.isfinite(pts), axis=1) & (rng > 1e-9)
        if not np.any(keep):
            return self._finish(PingOutcome(tf, "rejected", "empty_scan",
                                            f"point cloud has no finite detection ({n_in} "
                                            "points)", n_beams=n_in), t_start)
        pts, rng = pts[keep], rng[keep]
        return self._process(tf, now, pts / rng[:, None], rng, None, t_start)

    def _too_many(self, t: float, n: int, t_start: float) -> PingOutcome:
        return self._finish(PingOutcome(
            t, "rejected", "too_many_beams", f"ping has {n} beams, more than "
            f"MAX_BEAMS_PER_PING {MAX_BEAMS_PER_PING} (no multibeam gives that many, and the "
            "fix's cost grows with the beams)", n_beams=n), t_start)

    def _check_stamp(self, t: Any, now: float | None,
                     t_start: float) -> tuple[float, PingOutcome | None]:
        tf, why = _stamp_reason(t, now, self.config.max_future)
        if why == "bad_stamp":
            return tf, self._finish(PingOutcome(tf, "rejected", why,
                                                f"ping stamp {t!r} is not a finite time"),
                                    t_start)
        if why == "stamp_future":
            return tf, self._finish(PingOutcome(
                tf, "rejected", why, f"ping stamp {tf:.3f} s is {tf - float(now):.3f} s ahead "
                f"of the clock (max_future {self.config.max_future} s)"), t_start)
        with self._lock:
            last = self._last_ping
            if last is not None and tf <= last:
                reason = "duplicate_stamp" if tf == last else "stamp_backwards"
            else:
                reason = None
                self._last_ping = tf
        if reason is not None:
            return tf, self._finish(PingOutcome(
                tf, "rejected", reason, f"ping stamp {tf:.6f} s is not after the previous "
                f"ping's ({last:.6f} s)"), t_start)
        return tf, None

    def _ins_at(self, t: float, tol: float):
        """INS (position (3,), q (4,), cov6 or None) at t, or a bracket reason; under the lock."""
        b = self._ins.bracket(t, tol, self.config.ins_max_gap)
        if isinstance(b, str):
            return b
        i0, i1, f = b
        p0, q0, c0 = self._ins.values[i0]
        p1, q1, c1 = self._ins.values[i1]
        q = slerp(q0, q1, f) if i0 != i1 else q0
        return p0 + f * (p1 - p0), np.asarray(q, dtype=float), _lerp_cov(c0, c1, f)

    def _imu_at(self, t: float, tol: float):
        """IMU (q (4,), cov3 or None) at t, or a bracket reason; under the lock."""
        b = self._imu.bracket(t, tol, self.config.ins_max_gap)
        if isinstance(b, str):
            return b
        i0, i1, f = b
        (qa, ca), (qb, cb) = self._imu.values[i0], self._imu.values[i1]
        q = slerp(qa, qb, f) if i0 != i1 else qa
        return np.asarray(q, dtype=float), (ca if ca is not None else cb)

    def _prior_at(self, t: float, tol: float):
        """Prior (position (3,), cov6 or None) at t, or a bracket reason; under the lock."""
        b = self._prior.bracket(t, tol, self.config.ins_max_gap)
        if isinstance(b, str):
            return b
        i0, i1, f = b
        (p0, c0), (p1, c1) = self._prior.values[i0], self._prior.values[i1]
        return p0 + f * (p1 - p0), _lerp_cov(c0, c1, f)

    def _climb_rate(self, t: float, td: float) -> float | None:
        """Vertical speed (m/s) of the INS between a ping at t and a DVL stamp td: the slope
        of a least-squares line through the z of its samples from dvl_max_age before the
        earlier of the two to dvl_max_age after the later; None with fewer than 3.

        The vertical part of the motion to a DVL stamp comes from this trend rather than
        from two interpolated z values: an INS z is often a depth sample per message, whose
        noise over a fraction of a second can exceed the motion (the simulator's 0.05 m per
        sample gave 0.047 m rms of spurious motion where the vehicle held its depth); ten
        samples at 10 Hz divide it by ~20.  Horizontally the INS integrates its velocity:
        its interpolated positions are smooth.  The span reaches past both stamps because a
        ping that was not held for the INS (module docstring, "Time alignment") has no
        sample after it yet: a window around t alone would hold half the samples over half
        the span, a trend ~3x noisier.  Under the lock."""
        times = self._ins.times
        age = self.config.dvl_max_age
        lo = bisect.bisect_left(times, min(t, td) - age)
        hi = bisect.bisect_right(times, max(t, td) + age)
        if hi - lo < 3:
            return None
        dt = np.asarray(times[lo:hi]) - t
        z = np.array([v[0][2] for v in self._ins.values[lo:hi]])
        dt -= dt.mean()
        return float(dt @ (z - z.mean()) / (dt @ dt))

    def _dvl_at(self, t: float, ins_pos: np.ndarray) -> _Dvl:
        """The DVL altitude for a ping at t (step 4); under the lock."""
        cfg = self.config
        times, age = self._dvl.times, cfg.dvl_max_age
        n = len(times)
        if n == 0:
            return _Dvl(None, reason="no_dvl", message="no DVL altitude received yet")
        i = bisect.bisect_left(times, t)  # first sample at or after t
        near = [j for j in (i - 1, i) if 0 <= j < n and abs(times[j] - t) <= age]
        vals = self._dvl.values
        if len(near) == 2:
            ta, tb = times[near[0]], times[near[1]]
            f = (t - ta) / (tb - ta)
            alt = vals[near[0]] + f * (vals[near[1]] - vals[near[0]])
            return _Dvl(float(alt), "interpolated", (ta, tb))
        if near:
            td = times[near[0]]
            if td == t:
                return _Dvl(float(vals[near[0]]), "own_stamp", (td,), np.zeros(3))
            tol = cfg.ins_max_extrapolation + abs(td - t)
            ins = self._ins_at(td, tol)
            if isinstance(ins, str):
                return _Dvl(None, reason="dvl_ins_gap", message=(
                    f"the DVL altitude {td - t:+.3f} s from the ping cannot be placed: no INS "
                    f"motion to its stamp ({ins}; INS buffer {self._ins.times[0]:.3f} .. "
                    f"{self._ins.times[-1]:.3f} s)"))
            q_d = ins[1]
            if cfg.attitude_source == "imu":
                att = self._imu_at(td, tol)
                q_d = None if isinstance(att, str) else att[0]
            motion = ins[0] - ins_pos
            rate = self._climb_rate(t, td)
            if rate is not None:
                motion[2] = rate * (td - t)
            return _Dvl(float(vals[near[0]]), "own_stamp", (td,), motion, q_d)
        d = min(abs(times[j] - t) for j in (i - 1, i) if 0 <= j < n)
        return _Dvl(None, reason="dvl_stale", message=(
            f"nearest DVL altitude is {d:.3f} s from the ping (dvl_max_age {age} s; {n} "
            f"buffered, newest {times[-1] - t:+.3f} s from the ping)"))

    def _context(self, t: float):
        """INS pose / attitude / prior / DVL at t (steps 3-4): dict, or (reason, message)."""
        cfg = self.config
        tol = cfg.ins_max_extrapolation
        with self._lock:
            ins = self._ins_at(t, tol)
            if isinstance(ins, str):
                return self._context_reason("ins", self._ins, ins, t)
            pos, q, cov6 = ins
            att_cov = None if cov6 is None else _known_cov(cov6[3:, 3:], (3, 3))
            if cfg.attitude_source == "imu":
                att = self._imu_at(t, tol)
                if isinstance(att, str):
                    return self._context_reason("imu", self._imu, att, t)
                q, att_cov = att
            prior_pos, prior_cov6 = pos, cov6
            if cfg.prior_source == "prior":
                pr = self._prior_at(t, tol)
                if isinstance(pr, str):
                    return self._context_reason("prior", self._prior, pr, t)
                prior_pos, prior_cov6 = pr
            dvl = self._dvl_at(t, pos)
            if dvl.rule:
                self._inputs[f"ping_dvl_{dvl.rule}"] += 1
        if att_cov is None:
            att_cov = np.eye(3) * math.radians(cfg.attitude_sigma_default_deg) ** 2
        return dict(pos=prior_pos, q=q, cov6=prior_cov6, att_cov=att_cov, dvl=dvl, ins_pos=pos)

    @staticmethod
    def _context_reason(kind: str, buf: _Buffer, why: str, t: float) -> tuple[str, str]:
        if why == "empty":
            return f"no_{kind}", f"no {kind.upper()} sample received yet"
        if why == "gap":
            i1 = bisect.bisect_right(buf.times, t)
            return f"{kind}_gap", (f"{kind.upper()} samples around the ping are "
                                   f"{buf.times[i1] - buf.times[i1 - 1]:.3f} s apart")
        return f"{kind}_extrapolation", (
            f"ping at {t:.3f} s lies outside the {kind.upper()} buffer "
            f"[{buf.times[0]:.3f}, {buf.times[-1]:.3f}] s beyond the tolerance")

    def _prior_cov(self, cov6: np.ndarray | None) -> np.ndarray:
        cfg = self.config
        c = None if cov6 is None else _known_cov(cov6[:2, :2], (2, 2))
        if c is None:
            return np.eye(2) * cfg.default_prior_sigma ** 2
        w, v = np.linalg.eigh(c)
        w = np.clip(w, cfg.min_prior_sigma ** 2, cfg.max_prior_sigma ** 2)
        return (v * w) @ v.T

    def _build_ping(self, t: float, beams: np.ndarray, r: np.ndarray, q: np.ndarray,
                    eta: float, dvl: _Dvl, gain: np.ndarray | None):
        """Step 6: the Ping (map frame) of sanitised ranges ``r`` and the DVL choice ``dvl``.

        A single DVL sample ("own_stamp") is cast from where the DVL was at its stamp: its
        row's offset is the lever arm rotated by the attitude at that stamp plus the INS
        motion from the ping to it.  Raises ValueError (bad beams or gains)."""
        cfg = self.config
        ping = ping_from_beams(beams, r, mount_xyz=cfg.sonar_mount_xyz,
                               mount_rotation=self._mount, attitude_q=q, eta=eta,
                               range_cv=cfg.range_cv, range_sigma_min=cfg.range_sigma_min,
                               altitude=dvl.altitude, dvl_mount_xyz=cfg.dvl_mount_xyz,
                               dvl_sigma=cfg.dvl_sigma, stamp=t, beam_noise_gain=gain)
        if dvl.altitude is None or dvl.motion is None:
            return ping
        lever, _ = down_ray(cfg.dvl_mount_xyz, q if dvl.q is None else dvl.q, eta)
        off = ping.offsets.copy()
        off[-1] = lever + dvl.motion
        return replace(ping, offsets=off)

    def _process(self, t: float, now, beams: np.ndarray, ranges: np.ndarray,
                 angles: np.ndarray | None, t_start: float,
                 gain: np.ndarray | None = None) -> PingOutcome:
        cfg = self.config
        r = np.where(np.isfinite(ranges) & (ranges > 0) & (ranges <= cfg.fix.max_range),
                     ranges, np.nan)
        base = dict(n_beams=int(r.size), n_valid=int(np.count_nonzero(np.isfinite(r))),
                    angles=angles, ranges=r)
        ctx = self._context(t)
        if isinstance(ctx, tuple):
            reason, msg = ctx
            return self._finish(PingOutcome(t, REASONS[reason], reason, msg, **base), t_start)
        pos, q, dvl = ctx["pos"], ctx["q"], ctx["dvl"]
        base.update(prior_position=pos, attitude=q, attitude_covariance=ctx["att_cov"])
        if dvl.reason is not None and cfg.require_dvl:
            return self._finish(PingOutcome(t, "skipped", dvl.reason, dvl.message, **base),
                                t_start)
        eta = 0.0
        if cfg.heading_reference == "true_north" and self.map.crs is not None:
            eta = float(grid_convergence(self.map.crs, float(pos[0]), float(pos[1])))
            if not math.isfinite(eta):
                eta = 0.0
        altitude = dvl.altitude
        prior_cov = self._prior_cov(ctx["cov6"])
        base.update(eta=eta, altitude=altitude, used_dvl=altitude is not None,
                    prior_covariance=prior_cov, dvl_rule=dvl.rule, dvl_stamps=dvl.stamps)
        try:
            ping = self._build_ping(t, beams, r, q, eta, dvl, gain)
        except ValueError as exc:
            return self._finish(PingOutcome(t, "rejected", "bad_scan",
                                            f"ping could not be built: {exc}", **base), t_start)
        if altitude is not None:
            base["dvl_offset"] = ping.offsets[-1].copy()
        if cfg.fix_mode != "ping":
            self._window_add(t, ping, ctx["ins_pos"])
        skip = self._predicted_skip(t, ping, pos, base)
        if skip is not None and cfg.fix_mode != "auto":
            return self._finish(skip, t_start)
        try:
            fix, win = self._fixes(t, ping, pos, prior_cov, skipped=skip is not None)
        except ValueError as exc:
            return self._finish(PingOutcome(t, "rejected", "estimator_error",
                                            f"estimator refused the ping: {exc}", **base),
                                t_start)
        return self._finish(self._outcome(t, ping, fix, win, dvl, base), t_start)

    def _predicted_skip(self, t: float, ping, pos: np.ndarray, base: dict) -> PingOutcome | None:
        """Step 8: the ``predicted_bound`` outcome when the CRLB at the prior is too wide."""
        cfg = self.config
        if not (cfg.skip_if_predicted_sigma_above > 0 and bool(self.map.contains(pos[0],
                                                                                 pos[1]))):
            return None
        try:
            c = crlb(self.map, ping, pos, cfg.fix.noise,
                     min_cos_incidence=cfg.fix.min_cos_incidence, max_range=cfg.fix.max_range)
            sig = math.sqrt(max(float(c[0, 0] + c[1, 1]), 0.0))
        except ValueError:
            sig = float("inf")
        base["predicted_sigma"] = sig
        if sig <= cfg.skip_if_predicted_sigma_above:
            return None
        return PingOutcome(t, "skipped", "predicted_bound", f"CRLB at the prior sqrt(Cxx+Cyy) "
                           f"= {sig:.2f} m exceeds skip_if_predicted_sigma_above "
                           f"{cfg.skip_if_predicted_sigma_above} m", **base)

    def _outcome(self, t: float, ping, fix: Fix, win, dvl: _Dvl, base: dict) -> PingOutcome:
        """Step 9's outcome of the fix (``win``: the Window it came from, or None)."""
        cfg = self.config
        base["fix"] = fix
        status, reason, msg = fix.status, fix.status, fix.message
        finite = bool(np.all(np.isfinite(fix.position)) and np.all(np.isfinite(fix.covariance)))
        if status == "ok" and not finite:
            status, reason = "rejected", "non_finite"
            msg = "estimator returned a non-finite position or covariance"
        elif status == "ok" and dvl.altitude is None:
            reason = "ok_no_dvl"
            msg = f"{msg} (no DVL altitude: {dvl.message})"
        if win is None or win.n_pings == 1:
            base.update(fix_kind="ping", window_pings=1)
        else:
            stamps = tuple(float(a) for a in win.stamps)
            base.update(fix_kind="window", window_pings=win.n_pings, window_stamps=stamps)
            if status == "ok":
                fresh = len(set(stamps) - self._fused_stamps)
                base["fusion_scale"] = len(stamps) / max(fresh, 1)
                self._fused_stamps = frozenset(stamps)
            if np.all(np.isfinite(fix.position)):
                base["window_track"] = fix.position[None, :] + win.displacements
            msg = f"window of {win.n_pings} pings over {win.span:.1f} s: {msg}"
            if self._window_clamped:
                msg += (f" (window_sec {cfg.window_sec:g} s clamped to the "
                        f"{cfg.window_max_pings} pings of window_max_pings)")
        if np.all(np.isfinite(fix.position)):
            nb = base["n_beams"]
            hits = self.map.raycast(fix.position[None, :] + ping.offsets[:nb],
                                    ping.directions[:nb], max_range=cfg.fix.max_range)
            base["predicted_ranges"] = hits.t
        return PingOutcome(t, status, reason, msg, **base)

    # ------------------------------------------------------------------ windows
    def _fixes(self, t: float, ping, pos: np.ndarray, prior_cov: np.ndarray, skipped: bool):
        """``(fix, window or None)`` of the ping by ``fix_mode`` (step 9).

        "ping": the ping's fix.  "window": the window's.  "auto": the ping's, and the
        window's where the ping's is not ok for a reason more rays can cure
        (:data:`_AUTO_WINDOW_STATUSES`, or weaker than ``window_auto_sigma``, or skipped by
        ``predicted_bound``); a window that is not ok either leaves the ping's fix, its message
        saying what the window gave.  Raises ValueError (from the estimator)."""
        cfg = self.config
        fix = None
        if cfg.fix_mode != "window" and not skipped:
            fix = estimate_fix(self.map, ping, pos, prior_cov, cfg.fix)
            if cfg.fix_mode == "ping" or not self._wants_window(fix):
                return fix, None
        pings = self._window_pings(t)
        if fix is not None and len(pings) <= 1:
            return fix, None
        if not pings:                     # a ping without a valid ray is not in the window
            return estimate_fix(self.map, ping, pos, prior_cov, cfg.fix), None
        win = stack_window(self.map, pings, cfg.motion_model, pos, cfg.fix)
        wfix = estimate_window_fix(self.map, win, pos, prior_cov, cfg.fix)
        if fix is None or wfix.ok:
            return wfix, win
        fix.message = (f"{fix.message} (the window of {win.n_pings} pings: {wfix.status}, "
                       f"{wfix.message})")
        return fix, None

    def _wants_window(self, fix: Fix) -> bool:
        """fix_mode "auto": whether the ping's fix calls for a window."""
        if fix.status in _AUTO_WINDOW_STATUSES:
            return True
        lim = self.config.window_auto_sigma
        return (fix.ok and lim > 0
                and math.sqrt(max(float(np.linalg.eigvalsh(fix.covariance[:2, :2])[-1]), 0.0))
                > lim)

    def _window_add(self, t: float, ping, ins_pos: np.ndarray) -> None:
        """Put the ping into the window buffer, first cutting the window where the INS
        cannot carry it from the previous ping (a gap in its samples, or a pause longer than
        the window); a ping without a valid ray is skipped (counted)."""
        cfg = self.config
        with self._lock:
            if not ping.valid.any():
                self._inputs["window_ping_without_beams"] += 1
                return
            if self._window:
                cut = self._window_cut(self._window[-1].ping.stamp, t)
                if cut is not None:
                    self._inputs[f"window_cut_{cut}"] += 1
                    self._window.clear()
            self._window.append(WindowPing(ping, ins_pos))
            old = t - cfg.window_sec
            while self._window and self._window[0].ping.stamp < old:
                self._window.pop(0)
            self._window_clamped = len(self._window) > cfg.window_max_pings
            if self._window_clamped:
                self._inputs["window_clamped"] += 1
                del self._window[:-cfg.window_max_pings]

    def _window_cut(self, t0: float, t1: float) -> str | None:
        """Why the window cannot span the pings at t0 < t1 (``time_jump``, ``ins_gap``), or
        None; under the lock."""
        cfg = self.config
        if t1 - t0 > cfg.window_sec:
            return "time_jump"
        times = self._ins.times
        lo = bisect.bisect_right(times, t0) - 1
        hi = bisect.bisect_left(times, t1) + 1
        if lo < 0 or hi > len(times) or hi - lo < 2:
            return "ins_gap"
        if max(b - a for a, b in zip(times[lo:hi - 1], times[lo + 1:hi])) > cfg.ins_max_gap:
            return "ins_gap"
        return None

    def _window_pings(self, t: float) -> list[WindowPing]:
        """The window ending at the ping at ``t``: the buffered pings within ``window_sec``
        whose INS displacement to it has a horizontal 1-sigma within ``window_max_drift``
        (``sqrt(f^2 |d|^2 + q^2 tau)``, :class:`~bathy_fix.core.window.MotionModel`), every
        k-th of them counted back from it when their rays with a range exceed
        ``window_max_rays`` (so that a window fix costs about as much as that many rays)."""
        cfg = self.config
        with self._lock:
            pings = list(self._window)
        if not pings or pings[-1].ping.stamp != t:
            return []
        last = pings[-1]
        keep = 0
        for k, w in enumerate(pings):
            d = np.hypot(*(w.ins_position[:2] - last.ins_position[:2]))
            var = (cfg.window_drift_fraction * d) ** 2 + cfg.window_random_walk ** 2 * (
                t - w.ping.stamp)
            if math.sqrt(var) > cfg.window_max_drift:
                keep = k + 1
        pings = pings[keep:]
        n_rays = sum(int(np.count_nonzero(w.ping.valid)) for w in pings)
        stride = max(1, math.ceil(n_rays / cfg.window_max_rays))
        return pings[::-1][::stride][::-1]
