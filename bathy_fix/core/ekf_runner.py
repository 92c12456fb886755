"""Drive :class:`~bathy_fix.core.ekf.TrnEkf` from a time-ordered input stream; emit at a rate.

One implementation for the live node (``bathy_fix.ros.ekf_node``) and the offline replay
(``bathy_fix replay``): both convert their messages to the value objects below, feed them in
*arrival* order (the node: callback order; replay: bag log-time order) and publish / write
what comes out.  Pure: no ROS, no logging, float seconds.

API
---
::

    from bathy_fix.core.ekf_runner import (EkfRunner, RunnerConfig, InsSample, FixSample,
                                           DepthSample, SetPose, FilteredState)
    runner = EkfRunner(RunnerConfig(ekf=EkfConfig(), rate=10.0))
    states = runner.add_ins(InsSample(t, velocity_body, attitude_q, position=p_ins,
                                      position_covariance=C3, attitude_covariance=A3,
                                      angular_velocity=w, twist_covariance=T6))
    result = runner.add_fix(FixSample(t, position, covariance))        # -> UpdateResult
    result = runner.add_depth(DepthSample(t, z, sigma))                # -> UpdateResult
    ok = runner.set_pose(SetPose(t, position, covariance, attitude_q=None))
    states = runner.process(event)           # any of the four, dispatched by type
    for s in runner.run(events): ...         # generator over an iterable of events
    runner.diagnostics()                     # dict, see :meth:`EkfRunner.diagnostics`
    runner.ekf                               # the TrnEkf (read it, do not feed it directly)

``add_ins`` / ``process`` / ``run`` return the :class:`FilteredState` s due, a list that is
usually empty or holds one state.

Output timing
-------------
States are emitted on a fixed grid of *data* time, ``t_k = k / rate`` (integer k: stamps are
exact multiples of the period, so outputs of different runs line up).  The INS sample stream
is the clock: when a sample stamped ``t`` arrives, every grid time ``t_k < t`` not yet
emitted is emitted with the filter state predicted to ``t_k`` with the held input
(:meth:`TrnEkf.peek`, the zero-order hold the filter itself uses), then the sample is fed,
then ``t_k == t`` (if on the grid) is emitted.  So the output rate is ``rate`` whatever the INS
rate (faster or slower).  Fixes arriving late (estimator latency) are applied at their stamp
inside the filter and affect the states emitted after their arrival: outputs are causal, as
the live node's are.  After an INS gap, grid times older than ``max_output_lag`` before the
new sample are skipped (``outputs_skipped``) instead of being emitted in a burst.  After a
clock jump backwards (``TrnEkf`` keeps x and P) the grid restarts at the new time.  A state
that is not finite is never emitted (``outputs_nonfinite``).

Initialisation
--------------
From the first INS sample that carries a finite ``position``: covariance the INS's
``position_covariance`` (when ``init_from_ins_covariance`` and usable: finite, symmetric PSD,
not all zero) with its diagonal floored at ``initial_position_sigma ** 2``, else
``diag(initial_position_sigma ** 2)``.  Vertically the INS z is in the depth sensor's datum,
not the map's: when it is measured (its variance finite and > 0) the filter starts with
``Z + VERTICAL_OFFSET`` known to that variance (floored) and Z uncertain by the offset's
initial 1-sigma on top (``cov(Z, offset) = -sigma_d^2``); when it is not, Z starts with a
1-sigma of ``_UNMEASURED_Z_SIGMA`` (no information).  INS samples before that are counted
(``ins_before_init``).  :meth:`EkfRunner.set_pose` re-initialises at any time (as
robot_localization's ``set_pose``): heading bias from the INS attitude and the requested
attitude when one is given, velocity scale reset.

Depth
-----
The vertical position comes from a depth source, so that z never drifts with a twist that
lacks heave: the INS pose z when ``ins_depth`` and its variance says it is measured (an
all-zero pose covariance means "not measured"), and / or :meth:`EkfRunner.add_depth`
(``depth_messages``: the node's ``depth_topic``).  Both read ``Z + VERTICAL_OFFSET``.  An INS
reports its depth at 10-50 Hz from a filter that smooths a pressure sensor: consecutive
values share their error (waves, the INS's own filter), so fusing each as independent would
claim ten to fifty times the information there is.  At most one depth update is taken per
``depth_period`` s of data time (default 1 s, the correlation time of such errors); between
them the heave state carries the vertical motion.

Integrity (:mod:`bathy_fix.core.ekf_integrity`)
-----------------------------------------------
- *Confirmation*: a fix in the filter's confirmation band (``"unconfirmed"``, see
  :mod:`bathy_fix.core.ekf`) is held; if the next fix agrees with it (INS-relative motion
  removed, within ``reinit_max_span`` s), it is fused at its own stamp
  (:meth:`TrnEkf.confirm_fix`, while it is still in the filter's history) and the next one
  is fused as confirmed too (``confirmed_fixes``); otherwise it is dropped
  (``unconfirmed_dropped``; it stays counted ``fix_unconfirmed``).
- *Re-initialisation*: fixes that fail the 3-D test (``"gate"`` or ``"horizontal_only"``)
  and are finite in x, y, z form a run, cleared by an accepted fix.  When the last
  ``reinit_min_fixes`` of the run lie within ``reinit_max_span`` s and agree pairwise, the
  filter is re-initialised to their fused estimate (counted ``reinitializations``; the
  reason is kept in :meth:`EkfRunner.diagnostics`): position and covariance from the fixes;
  heading bias, scale and heave kept with their variances; the depth datum's z kept, so the
  vertical offset becomes the old ``Z + offset`` minus the new Z.  A single fix never
  re-initialises (``reinit_min_fixes >= 2``), nor do disagreeing ones.
- *Depth datum*: ``reinit_min_fixes`` depths in a row outside the depth gate whose residuals
  ``z - Z`` agree (pairwise within the gate) mean the depth datum moved (a sensor reset, a
  new reference): the offset is re-learnt from the last of them, Z kept
  (``depth_datum_resets``).  Rejected depths use their ``depth_period`` slot too.
- *Health*: :class:`~bathy_fix.core.ekf_integrity.HealthMonitor` (``ok`` / ``degraded`` /
  ``lost``); every output carries it.  A ``lost`` filter publishes its horizontal
  covariance widened to at least ``lost_position_sigma ** 2`` per axis (the prior a
  closed-loop fix_node searches over), so that the search can reach the vehicle again.
- *Clock steps*: an INS sample after a gap longer than ``input_timeout`` is a *clock step*,
  not a drop-out, when the held velocity says the vehicle should have covered at least
  ``clock_step_min_distance`` m across the gap and the INS's own dead-reckoned position moved
  less than half of that: the INS ran on while the stamps jumped.  The filter is then not
  propagated across the gap: its state is declared to refer to one nominal INS interval before
  the new sample (:meth:`TrnEkf.rebase_time`) and propagates over that interval only
  (``clock_steps``; health ``degraded`` with the reason until a fix is accepted or the filter
  re-initialises from the next agreeing fixes).  A real drop-out (the INS moved as far as the
  held velocity says) is propagated as before.  Without INS positions the two cannot be told
  apart: the gap is propagated and re-initialisation recovers if the fixes disagree.

Outputs (:class:`FilteredState`)
--------------------------------
- pose of ``base_link`` in ``map``: filtered position, INS attitude with the heading bias
  removed (``Rz(-b) q_ins``), 6x6 covariance (x, y, z, rot x, rot y, rot z) with the INS
  attitude covariance and the heading-bias variance added to yaw (and its cross-covariance
  with the position);
- twist in ``base_link``: the INS velocity corrected for the scale error, ``v / (1 + s)``
  (the heading bias does not change a body-frame velocity), plus the estimated heave rotated
  into ``base_link``, its covariance including the scale and heave uncertainties; the INS
  angular velocity passed through;
- ``health``: the health when the state was emitted (``"ok"``, ``"degraded"``, ``"lost"``);
- ``map_to_odom``: the transform ``T`` with ``T * T_ins = T_filtered`` where ``T_ins`` is the
  INS dead-reckoned pose (REP-105: ``odom`` is the INS's drifting frame), i.e. rotation
  ``Rz(-b)`` and translation ``p - Rz(-b) p_ins``, with its covariance from the filter state
  (the INS's own uncertainty is not part of it).  ``None`` when the INS gives no position.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Iterable, Iterator, NamedTuple, Union

import numpy as np

from bathy_fix.core.ekf import DIM_X, EkfConfig, State, TrnEkf, UpdateResult, gate_threshold
from bathy_fix.core.ekf_integrity import (HEALTH_STATES, FixRecord, HealthMonitor, Odometer,
                                          agree, combine, motion_covariance)
from bathy_fix.core.frames import quat_multiply, quat_to_matrix, rpy_from_quat
from bathy_fix.errors import ConfigError

__all__ = [
    "DepthSample",
    "EkfRunner",
    "Event",
    "FilteredState",
    "FixSample",
    "InsSample",
    "MapToOdom",
    "RunnerConfig",
    "SetPose",
]

_POS = slice(State.X, State.Z + 1)
#: 1-sigma of Z at initialisation when the INS z is not measured (no information), m.
_UNMEASURED_Z_SIGMA = 1000.0


# --------------------------------------------------------------------------------------------
# inputs


class InsSample(NamedTuple):
    """One INS / DVL sample (from ``nav_msgs/Odometry`` on ``/ins/odom``).

    Attributes
    ----------
    t : float
        Stamp, s.
    velocity_body : (3,) array_like
        Velocity of base_link in base_link (FLU), m/s.
    attitude_q : (4,) array_like
        Attitude (x, y, z, w), base_link -> map (ENU).
    position : (3,) array_like, optional
        INS dead-reckoned position of base_link in map, m (initialisation, map -> odom).
    position_covariance : (3, 3) array_like, optional
        Its covariance, m^2.
    attitude_covariance : (3, 3) array_like, optional
        Attitude covariance, rad^2 (rotations about map x, y, z).
    angular_velocity : (3,) array_like, optional
        Angular velocity in base_link, rad/s (passed through to the output).
    twist_covariance : (6, 6) array_like, optional
        Covariance of (vx, vy, vz, wx, wy, wz) in base_link.
    """

    t: float
    velocity_body: np.ndarray
    attitude_q: np.ndarray
    position: np.ndarray | None = None
    position_covariance: np.ndarray | None = None
    attitude_covariance: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None
    twist_covariance: np.ndarray | None = None


class FixSample(NamedTuple):
    """A map-matching fix (``/bathy_fix/fix``): stamp s, position (3,) m map, covariance (3, 3)
    m^2 (the CRLB)."""

    t: float
    position: np.ndarray
    covariance: np.ndarray


class DepthSample(NamedTuple):
    """A depth measurement: stamp s, map-frame z of base_link m (up), 1-sigma m."""

    t: float
    z: float
    sigma: float


class SetPose(NamedTuple):
    """A re-initialisation request (robot_localization ``set_pose``).

    Attributes
    ----------
    t : float or None
        Stamp, s; None = the last INS stamp.
    position : (3,) array_like
        Position of base_link in map, m.
    covariance : (3, 3) array_like
        Position covariance, m^2 (finite, symmetric PSD).
    attitude_q : (4,) array_like, optional
        Attitude (x, y, z, w) of base_link in map: the heading bias becomes the INS yaw minus
        this yaw.  None: heading bias 0.
    yaw_variance : float, optional
        Variance of that yaw, rad^2 (default: ``initial_heading_bias_sigma ** 2``).
    """

    t: float | None
    position: np.ndarray
    covariance: np.ndarray
    attitude_q: np.ndarray | None = None
    yaw_variance: float | None = None


Event = Union[InsSample, FixSample, DepthSample, SetPose]


# --------------------------------------------------------------------------------------------
# outputs


class MapToOdom(NamedTuple):
    """Pose of the INS frame ``odom`` in ``map``: translation (3,) m, rotation (4,) (x, y, z, w),
    covariance (6, 6) (x, y, z, rot x, rot y, rot z)."""

    translation: np.ndarray
    rotation: np.ndarray
    covariance: np.ndarray


class FilteredState(NamedTuple):
    """One output of the runner (becomes ``/odometry/filtered``).

    Attributes
    ----------
    t : float
        Stamp, s (a grid time k / rate).
    position : (3,) ndarray
        base_link in map, m.
    orientation : (4,) ndarray
        Corrected attitude (x, y, z, w), base_link -> map.
    pose_covariance : (6, 6) ndarray
        (x, y, z, rot x, rot y, rot z), row-major flatten = geometry_msgs layout; the
        horizontal block widened when ``health`` is ``"lost"`` (module docstring).
    velocity_body : (3,) ndarray
        Corrected linear velocity in base_link, m/s.
    angular_velocity_body : (3,) ndarray
        INS angular velocity in base_link, rad/s (zeros when the INS gives none).
    twist_covariance : (6, 6) ndarray
        (vx, vy, vz, wx, wy, wz) in base_link.
    heading_bias : float
        Estimated INS heading bias, rad.
    velocity_scale : float
        Estimated velocity scale error.
    map_to_odom : MapToOdom or None
        Correction of the INS dead reckoning (None without INS position).
    x : (DIM_X,) ndarray
        Full state (:class:`~bathy_fix.core.ekf.State` order).
    P : (DIM_X, DIM_X) ndarray
        Full state covariance (the filter's own: not widened when ``lost``).
    health : str
        ``"ok"``, ``"degraded"`` or ``"lost"`` when the state was emitted (module docstring).
    """

    t: float
    position: np.ndarray
    orientation: np.ndarray
    pose_covariance: np.ndarray
    velocity_body: np.ndarray
    angular_velocity_body: np.ndarray
    twist_covariance: np.ndarray
    heading_bias: float
    velocity_scale: float
    map_to_odom: MapToOdom | None
    x: np.ndarray
    P: np.ndarray
    health: str = "ok"


# --------------------------------------------------------------------------------------------
# configuration


def _sigma_tuple(value, n: int, name: str) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"RunnerConfig.{name} must be {n} numbers, got {value!r}") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ConfigError(f"RunnerConfig.{name} must be {n} finite numbers > 0, got {value!r}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class RunnerConfig:
    """Configuration of :class:`EkfRunner` (frozen; validated on construction).

    Attributes
    ----------
    ekf : EkfConfig
        The filter's configuration.
    rate : float
        Output rate, Hz (> 0).  Default 10.
    max_output_lag : float
        Grid times older than this before the INS sample being processed are skipped, s
        (>= 0).  Default 1.0.
    init_from_ins_covariance : bool
        Initialise the position covariance from the INS's (floored, see below).  Default True.
    initial_position_sigma : (3,) tuple of float
        Initial position 1-sigma (x, y, z), m, when the INS covariance is not used or not
        usable; with ``init_from_ins_covariance`` it is the floor of the INS's 1-sigmas (an
        INS that claims centimetres after a long transit would lock fixes out).
        Default (5, 5, 1).
    default_attitude_sigma : (3,) tuple of float
        Attitude 1-sigma (roll, pitch, yaw), rad, when the INS gives no usable attitude
        covariance.  Default (0.1, 0.1, 0.5) degrees.
    default_velocity_sigma : float
        Linear velocity 1-sigma per axis, m/s, when the INS gives no usable twist covariance.
        Default 0.05.
    default_angular_velocity_sigma : float
        Angular velocity 1-sigma per axis, rad/s, likewise.  Default 0.01.
    ins_depth : bool
        Fuse the INS pose z as a depth when its variance is measured.  Default True.
    depth_messages : bool
        Fuse :meth:`EkfRunner.add_depth` samples (else they are counted ``depth_ignored``).
        Default True.
    depth_period : float
        At most one depth update per this many seconds of data time (s, >= 0; 0 = every
        sample).  Default 1.0 (module docstring, "Depth").
    reinit_min_fixes : int
        Agreeing fixes outside the gate that re-initialise the filter (>= 2).  Default 5.
    reinit_max_span : float
        Those fixes lie within this many seconds; also the longest wait for a confirmation
        (s, > 0).  Default 60.
    health_window : int
        Fixes in the health monitor's window (>= 1).  Default 20.
    lost_after_rejections : int
        Consecutive gate failures that make the filter ``lost`` (>= 1).  Default 5.
    degraded_rejected_fraction : float
        ``degraded`` above this fraction of 3-D gate failures in the window (0-1).
        Default 0.25.
    degraded_nis_per_dim : float
        ``degraded`` above this median NIS per dimension in the window (> 0).  Default 3.
    lost_position_sigma : float
        While ``lost``, the published horizontal 1-sigma is at least this, m (> 0).
        Default 20.
    clock_step_min_distance : float
        A gap is judged a clock step only when the held velocity predicts at least this
        displacement across it, m (> 0).  Default 2.
    """

    ekf: EkfConfig = field(default_factory=EkfConfig)
    rate: float = 10.0
    max_output_lag: float = 1.0
    init_from_ins_covariance: bool = True
    initial_position_sigma: tuple[float, float, float] = (5.0, 5.0, 1.0)
    default_attitude_sigma: tuple[float, float, float] = (
        math.radians(0.1), math.radians(0.1), math.radians(0.5))
    default_velocity_sigma: float = 0.05
    default_angular_velocity_sigma: float = 0.01
    ins_depth: bool = True
    depth_messages: bool = True
    depth_period: float = 1.0
    reinit_min_fixes: int = 5
    reinit_max_span: float = 60.0
    health_window: int = 20
    lost_after_rejections: int = 5
    degraded_rejected_fraction: float = 0.25
    degraded_nis_per_dim: float = 3.0
    lost_position_sigma: float = 20.0
    clock_step_min_distance: float = 2.0

    def __post_init__(self) -> None:
        if not isinstance(self.ekf, EkfConfig):
            raise ConfigError(f"RunnerConfig.ekf must be an EkfConfig, got "
                              f"{type(self.ekf).__name__}")
        ge0 = ("max_output_lag", "depth_period")
        for name in ("rate", "max_output_lag", "default_velocity_sigma",
                     "default_angular_velocity_sigma", "depth_period", "reinit_max_span",
                     "degraded_rejected_fraction", "degraded_nis_per_dim",
                     "lost_position_sigma", "clock_step_min_distance"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"RunnerConfig.{name} must be a finite number, got {v!r}")
            if v < 0 or (v == 0 and name not in ge0):
                raise ConfigError(f"RunnerConfig.{name} must be "
                                  f"{'>= 0' if name in ge0 else '> 0'}, got {v!r}")
        if self.degraded_rejected_fraction > 1:
            raise ConfigError("RunnerConfig.degraded_rejected_fraction must be <= 1, got "
                              f"{self.degraded_rejected_fraction!r}")
        for name, lo in (("reinit_min_fixes", 2), ("health_window", 1),
                         ("lost_after_rejections", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ConfigError(f"RunnerConfig.{name} must be an integer >= {lo}, got {v!r}")
        for name in ("init_from_ins_covariance", "ins_depth", "depth_messages"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"RunnerConfig.{name} must be a bool, got "
                                  f"{getattr(self, name)!r}")
        for name in ("initial_position_sigma", "default_attitude_sigma"):
            object.__setattr__(self, name, _sigma_tuple(getattr(self, name), 3, name))


# --------------------------------------------------------------------------------------------
# helpers


def _vec(value, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    return arr


def _usable_cov(C, n: int) -> np.ndarray | None:
    """C symmetrised if it is a finite, PSD, not-all-zero (n, n) covariance, else None."""
    if C is None:
        return None
    C = np.asarray(C, dtype=float)
    if C.shape != (n, n) or not np.isfinite(C).all():
        return None
    C = 0.5 * (C + C.T)
    w = np.linalg.eigvalsh(C)
    if w[-1] <= 0.0 or w[0] < -1e-9 * w[-1]:
        return None
    return C


class _CovCache:
    """:func:`_usable_cov` of the last input seen: INS covariances rarely change between
    samples, and the eigen-decomposition was a tenth of the cost of an output."""

    __slots__ = ("n", "key", "value")

    def __init__(self, n: int) -> None:
        self.n, self.key, self.value = n, None, None

    def __call__(self, C) -> np.ndarray | None:
        if C is None:
            return None
        C = np.asarray(C, dtype=float)
        key = (C.shape, C.tobytes())
        if key != self.key:
            self.key, self.value = key, _usable_cov(C, self.n)
        return self.value


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _finite(*arrays) -> bool:
    return all(a is None or bool(np.isfinite(a).all()) for a in arrays)


# --------------------------------------------------------------------------------------------
# the runner


def _measured_z_variance(C) -> float:
    """The z variance of an INS position covariance (3, 3) when it says z is measured
    (finite, > 0), else NaN (None, all zero, non-finite)."""
    if C is None:
        return math.nan
    C = np.asarray(C, dtype=float)
    if C.shape != (3, 3):
        return math.nan
    v = float(C[2, 2])
    return v if math.isfinite(v) and v > 0 else math.nan


class _Held(NamedTuple):
    """A fix in the confirmation band waiting for the next one."""

    record: FixRecord
    entry: list                      # its HealthMonitor window entry


class EkfRunner:
    """Feeds :class:`TrnEkf` from INS samples, fixes, depths and set-pose requests; emits
    :class:`FilteredState` s on a fixed grid of data time (see the module docstring).

    Parameters
    ----------
    config : RunnerConfig, optional
    """

    def __init__(self, config: RunnerConfig | None = None) -> None:
        if config is None:
            config = RunnerConfig()
        if not isinstance(config, RunnerConfig):
            raise ValueError(f"config must be a RunnerConfig, got {type(config).__name__}")
        self.config = config
        self.ekf = TrnEkf(config.ekf)
        self._ins: InsSample | None = None      # last accepted INS sample (validated arrays)
        self._ins_period: float | None = None    # last regular INS interval, s
        self._k_next: int | None = None          # next grid index to emit
        self._counts: Counter[str] = Counter()
        self._last_fix: UpdateResult | None = None
        self._last_gated: UpdateResult | None = None   # last fix that reached the gate
        self._last_fix_t: float | None = None    # stamp of the last accepted fix
        self._last_accepted_fix_t: float | None = None
        self._consecutive_rejections = 0
        self._attitude_cov = _CovCache(3)
        self._twist_cov = _CovCache(6)
        self._last_depth_t: float | None = None
        self._odometer = Odometer(2.0 * config.reinit_max_span + config.ekf.history_duration)
        self._run: list[FixRecord] = []          # consecutive fixes that failed the 3-D test
        self._depth_run: list[tuple] = []        # consecutive gated depths: (z - Z, var, R)
        self._held: _Held | None = None
        self._monitor = HealthMonitor(config.health_window, config.lost_after_rejections,
                                      config.degraded_rejected_fraction,
                                      config.degraded_nis_per_dim)
        self._health = ("ok", "no fixes judged yet")
        self._notes: dict[str, str] = {}         # last re-initialisation / clock step
        self._agree_thr = gate_threshold(config.ekf.fix_gate_sigmas, 3, config.ekf.gate_mode)

    # ---------------------------------------------------------------- inputs

    def process(self, event: Event) -> list[FilteredState]:
        """Feed one event of any kind; returns the states due (empty for measurements)."""
        if isinstance(event, InsSample):
            return self.add_ins(event)
        if isinstance(event, FixSample):
            self.add_fix(event)
        elif isinstance(event, DepthSample):
            self.add_depth(event)
        elif isinstance(event, SetPose):
            self.set_pose(event)
        else:
            raise ValueError(f"event must be an InsSample, FixSample, DepthSample or SetPose, "
                             f"got {type(event).__name__}")
        return []

    def run(self, events: Iterable[Event]) -> Iterator[FilteredState]:
        """Feed events in arrival order; yield every state emitted."""
        for ev in events:
            yield from self.process(ev)

    def add_ins(self, sample: InsSample) -> list[FilteredState]:
        """Feed one INS sample; returns the states due (grid times up to its stamp).

        Raises
        ------
        ValueError
            Wrong array shapes or a non-float stamp (programming errors).  Non-finite values
            are data problems: the filter ignores and counts them.
        """
        t = float(sample.t)
        if not math.isfinite(t):
            self._counts["ins_invalid_stamp"] += 1
            return []
        s = self._clean_ins(sample, t)
        if not self.ekf.is_initialized:
            if s.position is None or not np.all(np.isfinite(s.position)):
                self._counts["ins_before_init"] += 1
                return []
            self._initialize_from_ins(s)
        out: list[FilteredState] = []
        forward = t > self.ekf.ins_time
        if forward and self._ins is not None:
            if self._clock_step(s):
                self._k_next = None
            else:
                out += self._emit(t, inclusive=False)
        before = self.ekf.counts
        prev = self._ins
        self.ekf.predict(t, s.velocity_body, s.attitude_q)
        after = self.ekf.counts

        def grew(key: str) -> bool:
            return after.get(key, 0) > before.get(key, 0)

        if grew("time_jumps"):
            self._k_next = None           # restart the output grid at the new time
            self._last_fix_t = self._last_accepted_fix_t = None
            self._discontinuity()
            self._ins = s
        elif grew("ins_samples") and not (grew("ins_out_of_order") or grew("ins_invalid")):
            if prev is not None and 0 < t - prev.t <= self.config.ekf.input_timeout:
                self._ins_period = t - prev.t
            self._ins = s
        else:
            return out
        zvar = _measured_z_variance(s.position_covariance)
        self._odometer.add(t, s.position, self.ekf.held_input,
                           zvar if s.position is not None else math.nan)
        if self.config.ins_depth and s.position is not None and math.isfinite(zvar) \
                and math.isfinite(s.position[2]) and self._depth_due(t):
            self._fuse_depth(t, float(s.position[2]), math.sqrt(zvar))
            self._counts["depth_from_ins"] += 1
        if self._k_next is None:
            self._k_next = math.ceil(t * self.config.rate - 1e-9)
        out += self._emit(t, inclusive=True)
        return out

    def add_fix(self, fix: FixSample) -> UpdateResult:
        """Fuse a fix at its stamp (see :meth:`TrnEkf.update_fix` and the module docstring:
        confirmation, re-initialisation, health); returns the outcome."""
        t = float(fix.t)
        if not math.isfinite(t):
            res = UpdateResult(False, "nonfinite")
            self._counts["fix_invalid_stamp"] += 1
        else:
            pos = _vec(fix.position, 3, "position")
            cov = np.asarray(fix.covariance, dtype=float)
            rec = self._record(t, pos, cov)
            confirmed = rec is not None and self._confirm_held(rec)
            res = self.ekf.update_fix(t, pos, cov, confirmed=confirmed)
            if math.isfinite(res.nis):
                self._judge(res, rec)
        self._last_fix = res
        if math.isfinite(res.nis):
            self._last_gated = res
        if res.accepted:
            self._consecutive_rejections = 0
            self._last_fix_t = t
            if self._last_accepted_fix_t is None or t > self._last_accepted_fix_t:
                self._last_accepted_fix_t = t
        elif res.reason != "not_initialized":
            self._consecutive_rejections += 1
        self._health = self._monitor.state()
        return res

    def add_depth(self, depth: DepthSample) -> UpdateResult:
        """Fuse a depth measurement at its stamp (see :meth:`TrnEkf.update_depth`), at most one
        per ``depth_period`` (``"decimated"`` otherwise; ``"ignored"`` when
        ``depth_messages`` is off)."""
        t = float(depth.t)
        if not math.isfinite(t):
            self._counts["depth_invalid_stamp"] += 1
            return UpdateResult(False, "nonfinite")
        if not self.config.depth_messages:
            self._counts["depth_ignored"] += 1
            return UpdateResult(False, "ignored")
        self._counts["depth_messages"] += 1
        if not self._depth_due(t):
            self._counts["depth_decimated"] += 1
            return UpdateResult(False, "decimated")
        return self._fuse_depth(t, float(depth.z), float(depth.sigma))

    def set_pose(self, request: SetPose) -> bool:
        """Re-initialise the filter (robot_localization ``set_pose``).

        Returns
        -------
        bool
            False (and ``set_pose_invalid`` counted) when the request is unusable: non-finite
            position, covariance not finite symmetric PSD, no stamp and no INS yet.
        """
        cfg = self.config
        t = request.t
        if t is None or not math.isfinite(float(t)):
            t = self._ins.t if self._ins is not None else None
        p = np.asarray(request.position, dtype=float)
        C = _usable_cov(request.covariance, 3)
        if t is None or p.shape != (3,) or not np.all(np.isfinite(p)) or C is None:
            self._counts["set_pose_invalid"] += 1
            return False
        P = self.ekf.default_covariance(C)
        bias, var_b = 0.0, cfg.ekf.initial_heading_bias_sigma ** 2
        q = request.attitude_q
        if q is not None and self._ins is not None:
            q = np.asarray(q, dtype=float)
            if q.shape == (4,) and np.all(np.isfinite(q)) and np.linalg.norm(q) > 1e-6:
                yaw_ins = float(rpy_from_quat(self._ins.attitude_q)[2])
                bias = _wrap(yaw_ins - float(rpy_from_quat(q)[2]))
                yv = request.yaw_variance
                if yv is not None and math.isfinite(yv) and yv > 0:
                    var_b = float(yv)
        P[State.HEADING_BIAS, State.HEADING_BIAS] = var_b
        try:
            self.ekf.initialize(float(t), p, P, heading_bias=bias)
        except ValueError:
            self._counts["set_pose_invalid"] += 1
            return False
        self._rehold(float(t))
        self._counts["set_pose"] += 1
        self._consecutive_rejections = 0
        self._reset_integrity()
        return True

    # ---------------------------------------------------------------- internals

    def _clean_ins(self, s: InsSample, t: float) -> InsSample:
        v = _vec(s.velocity_body, 3, "velocity_body")
        q = _vec(s.attitude_q, 4, "attitude_q")
        p = None if s.position is None else _vec(s.position, 3, "position")
        w = None if s.angular_velocity is None else _vec(s.angular_velocity, 3,
                                                           "angular_velocity")
        return InsSample(t, v, q, p, s.position_covariance, s.attitude_covariance, w,
                         s.twist_covariance)

    def _initialize_from_ins(self, s: InsSample) -> None:
        cfg = self.config
        floor = np.square(cfg.initial_position_sigma)
        C = _usable_cov(s.position_covariance, 3) if cfg.init_from_ins_covariance else None
        if C is None:
            C = np.diag(floor)
            self._counts["init_default_covariance"] += 1
        else:
            C = C + np.diag(np.maximum(0.0, floor - np.diag(C)))
        P = self.ekf.default_covariance(C)
        var_d = P[State.VERTICAL_OFFSET, State.VERTICAL_OFFSET]
        if math.isfinite(_measured_z_variance(s.position_covariance)):
            # the INS z is the depth datum's: Z + offset known, Z uncertain by the offset
            P[State.Z, State.Z] += var_d
            P[State.Z, State.VERTICAL_OFFSET] = P[State.VERTICAL_OFFSET, State.Z] = -var_d
        else:
            P[State.Z, :] = P[:, State.Z] = 0.0
            P[State.Z, State.Z] = _UNMEASURED_Z_SIGMA ** 2
            self._counts["init_z_unmeasured"] += 1
        self.ekf.initialize(s.t, s.position, P)
        self._counts["init_from_ins"] += 1

    def _restart(self, t: float, x: np.ndarray, P: np.ndarray) -> bool:
        """Initialise the filter at ``t`` to the full state ``x`` (DIM_X,) and covariance ``P``
        (symmetrised), then hold the last INS input again; False (counted) when the filter
        refuses them."""
        try:
            self.ekf.initialize(t, x[_POS], 0.5 * (P + P.T),
                                heading_bias=float(x[State.HEADING_BIAS]),
                                velocity_scale=float(x[State.VEL_SCALE]),
                                heave=float(x[State.HEAVE]),
                                vertical_offset=float(x[State.VERTICAL_OFFSET]))
        except ValueError:
            self._counts["reinitialization_failed"] += 1
            return False
        self._rehold(t)
        return True

    def _rehold(self, t: float) -> None:
        """After a re-initialisation at ``t``: hold the last INS input again (zero-order
        hold) up to the last INS stamp."""
        ins = self._ins
        if ins is not None:
            if t < ins.t:
                self.ekf.predict(t, ins.velocity_body, ins.attitude_q)
            self.ekf.predict(ins.t, ins.velocity_body, ins.attitude_q)

    def _fuse_depth(self, t: float, z: float, sigma: float) -> UpdateResult:
        """One depth update; a run of gated depths that agree with each other re-learns the
        depth datum's offset (module docstring, "Integrity")."""
        res = self.ekf.update_depth(t, z, sigma)
        if res.accepted:
            self._last_depth_t = t
            self._depth_run.clear()
            return res
        if res.reason != "gate":
            return res
        self._last_depth_t = t               # a rejected depth still used its slot
        x, P = self.ekf.x, self.ekf.P
        s2 = max(sigma, self.config.ekf.min_depth_sigma) ** 2
        self._depth_run.append((z - float(x[State.Z]), s2 + float(P[State.Z, State.Z]), s2))
        run = self._depth_run[-self.config.reinit_min_fixes:]
        thr = gate_threshold(self.config.ekf.depth_gate_sigmas, 1, self.config.ekf.gate_mode)
        if len(run) == self.config.reinit_min_fixes and all(
                (a[0] - b[0]) ** 2 <= thr * (a[1] + b[1]) for i, a in enumerate(run)
                for b in run[i + 1:]):
            self._reset_depth_datum(t, z, s2)
        return res

    def _reset_depth_datum(self, t: float, z: float, var: float) -> None:
        """offset = z - Z: the depth datum re-learnt from the last depth, Z kept."""
        x_old, P_old = self.ekf.x, self.ekf.P
        A = np.eye(DIM_X)
        A[State.VERTICAL_OFFSET, :] = 0.0
        A[State.VERTICAL_OFFSET, State.Z] = -1.0
        x = A @ x_old
        x[State.VERTICAL_OFFSET] += z
        P = A @ P_old @ A.T
        P[State.VERTICAL_OFFSET, State.VERTICAL_OFFSET] += var
        if not self._restart(self.ekf.time, x, P):
            return
        self._depth_run.clear()
        self._counts["depth_datum_resets"] += 1
        self._notes["last_depth_datum_reset"] = (
            f"depth datum re-learnt at t={t:.3f} from {self.config.reinit_min_fixes} "
            f"agreeing depths outside the gate: offset {x_old[State.VERTICAL_OFFSET]:+.2f} -> "
            f"{x[State.VERTICAL_OFFSET]:+.2f} m")

    def _depth_due(self, t: float) -> bool:
        last = self._last_depth_t
        return last is None or t < last or t - last >= self.config.depth_period - 1e-9

    def _emit(self, t: float, inclusive: bool) -> list[FilteredState]:
        """States for the grid times before (or at, when ``inclusive``) ``t``."""
        if self._k_next is None or self._ins is None:
            return []
        rate = self.config.rate
        k_min = math.ceil((t - self.config.max_output_lag) * rate - 1e-9)
        if self._k_next < k_min:
            self._counts["outputs_skipped"] += k_min - self._k_next
            self._k_next = k_min
        out = []
        while True:
            tk = self._k_next / rate
            if tk > t + 1e-9 or (not inclusive and tk >= t - 1e-9):
                break
            self._k_next += 1
            st = self.state_at(tk)
            if st is None:
                self._counts["outputs_nonfinite"] += 1
                continue
            self._counts["outputs"] += 1
            self._counts[f"outputs_{st.health}"] += 1
            out.append(st)
        return out

    # ---------------------------------------------------------------- integrity

    def _clock_step(self, s: InsSample) -> bool:
        """Detect a forward clock step before ``s`` (module docstring); if so, rebase the
        filter so that it propagates over one nominal interval only."""
        prev = self._ins
        gap = s.t - self.ekf.ins_time
        if gap <= self.config.ekf.input_timeout or prev is None:
            return False
        if s.position is None or prev.position is None or not (
                np.all(np.isfinite(s.position)) and np.all(np.isfinite(prev.position))):
            return False
        u = self.ekf.held_input
        due = math.hypot(u[0], u[1]) * gap
        moved = math.hypot(*(s.position[:2] - prev.position[:2]))
        if due < self.config.clock_step_min_distance or moved >= 0.5 * due:
            return False
        nominal = min(self._ins_period or 0.1, gap)
        self.ekf.rebase_time(s.t - nominal)
        self._counts["clock_steps"] += 1
        self._discontinuity()
        note = (f"clock step: INS stamps jumped {gap - nominal:+.1f} s at t={s.t:.3f} while "
                f"the INS moved {moved:.2f} m where the held velocity needs {due:.0f} m: not "
                f"propagated")
        self._notes["last_clock_step"] = note
        self._monitor.note = note
        self._health = self._monitor.state()
        return True

    def _discontinuity(self) -> None:
        """Stamps before a clock discontinuity cannot be compared with those after it."""
        self._odometer.clear()
        self._run.clear()
        self._depth_run.clear()
        if self._held is not None:
            HealthMonitor.resolve(self._held.entry, False)
            self._held = None
        self._last_depth_t = None

    def _reset_integrity(self) -> None:
        self._run.clear()
        self._held = None
        self._monitor.reset()
        self._health = self._monitor.state()

    def _record(self, t: float, pos: np.ndarray, cov: np.ndarray) -> FixRecord | None:
        """The fix as a FixRecord (covariance floored as the filter floors it), or None when
        it cannot be compared (non-finite, not PSD, no odometer at its stamp)."""
        if not (np.all(np.isfinite(pos)) and cov.shape == (3, 3) and np.all(np.isfinite(cov))):
            return None
        odo = self._odometer.at(t)
        if odo is None:
            return None
        C = 0.5 * (cov + cov.T)
        w, V = np.linalg.eigh(C)
        cfg = self.config.ekf
        if w[0] < -cfg.psd_tolerance * max(abs(w[-1]), cfg.min_fix_variance) or w[-1] <= 0:
            return None
        C = (V * np.clip(w, cfg.min_fix_variance, cfg.max_fix_variance)) @ V.T
        return FixRecord(t, pos.copy(), 0.5 * (C + C.T), odo[0], odo[1])

    def _motion(self, a: FixRecord, b: FixRecord) -> np.ndarray:
        cfg = self.config.ekf
        return motion_covariance(
            b.odometer - a.odometer, b.t - a.t,
            velocity_noise_density=cfg.velocity_noise_density,
            vertical_velocity_noise_density=cfg.vertical_velocity_noise_density,
            relative_sigma=math.hypot(cfg.initial_heading_bias_sigma,
                                      cfg.initial_velocity_scale_sigma),
            heave_sigma=cfg.heave_sigma, z_variances=(a.z_variance, b.z_variance))

    def _confirm_held(self, rec: FixRecord) -> bool:
        """Settle the held fix against ``rec``: True when they agree (the held fix is then
        fused at its stamp and ``rec`` counts as confirmed)."""
        held, self._held = self._held, None
        if held is None:
            return False
        h = held.record
        if abs(rec.t - h.t) <= self.config.reinit_max_span \
                and agree([h, rec], self._agree_thr, self._motion):
            r = self.ekf.confirm_fix(h.t, h.position)
            HealthMonitor.resolve(held.entry, r is not None and r.accepted)
            self._counts["confirmed_fixes"] += 1
            return True
        HealthMonitor.resolve(held.entry, False)
        self._counts["unconfirmed_dropped"] += 1
        return False

    def _judge(self, res: UpdateResult, rec: FixRecord | None) -> None:
        """Health window, confirmation hold and re-initialisation run for a gated fix."""
        if res.reason == "unconfirmed":
            entry = self._monitor.add(res.nis, res.dim, "pending")
            if rec is not None:
                self._held = _Held(rec, entry)
            else:
                HealthMonitor.resolve(entry, False)
            return
        if res.reason == "accepted":
            self._monitor.add(res.nis, res.dim, "accepted")
            self._run.clear()
            return
        if res.reason not in ("gate", "horizontal_only"):
            return
        self._monitor.add(res.nis, res.dim, "gate" if res.reason == "gate" else "rejected")
        if rec is None:
            return
        self._run.append(rec)
        n = self.config.reinit_min_fixes
        last = self._run[-n:]
        if len(last) == n and last[-1].t - min(r.t for r in last) <= self.config.reinit_max_span \
                and agree(last, self._agree_thr, self._motion):
            self._reinitialize(last)

    def _reinitialize(self, records: list[FixRecord]) -> None:
        """Re-initialise the filter to agreeing fixes (module docstring, "Integrity")."""
        t, p, C = combine(records, self._motion)
        x_old, P_old = self.ekf.x, self.ekf.P
        # x_new = A x_old + B p: position from the fixes; bias, scale, heave kept; the depth
        # datum's z (Z + offset) kept, so offset_new = Z_old + offset_old - Z_new
        A = np.zeros((DIM_X, DIM_X))
        B = np.zeros((DIM_X, 3))
        B[_POS, :] = np.eye(3)
        for k in (State.HEADING_BIAS, State.VEL_SCALE, State.HEAVE):
            A[k, k] = 1.0
        A[State.VERTICAL_OFFSET, State.Z] = A[State.VERTICAL_OFFSET, State.VERTICAL_OFFSET] = 1.0
        B[State.VERTICAL_OFFSET, 2] = -1.0
        x = A @ x_old + B @ p
        P = A @ P_old @ A.T + B @ C @ B.T
        jump = float(np.linalg.norm(p[:2] - x_old[:2]))
        if not self._restart(t, x, P):
            return
        self._counts["reinitializations"] += 1
        self._notes["last_reinitialization"] = (
            f"re-initialised at t={t:.3f} from {len(records)} agreeing fixes outside the gate: "
            f"moved {jump:.2f} m horizontally, {p[2] - x_old[State.Z]:+.2f} m vertically")
        self._consecutive_rejections = 0
        self._reset_integrity()
        self._health = ("ok", self._notes["last_reinitialization"])

    # ---------------------------------------------------------------- outputs

    def state_at(self, t: float) -> FilteredState | None:
        """The state predicted to ``t`` (>= the filter time) with the held INS input.

        Returns None before the first INS sample or when anything would be non-finite.  At or
        before the filter time (a measurement stamped ahead of the INS advanced it, by at most
        ``max_extrapolation``) the current state is used, stamped ``t``.
        """
        ins = self._ins
        if ins is None or not self.ekf.is_initialized:
            return None
        cfg = self.config
        x, P = self.ekf.peek(t)
        b, s = float(x[State.HEADING_BIAS]), float(x[State.VEL_SCALE])
        q_ins = ins.attitude_q / math.sqrt(float(ins.attitude_q @ ins.attitude_q))
        orientation = quat_multiply(_yaw_quat(-b), q_ins)
        A = self._attitude_cov(ins.attitude_covariance)
        if A is None:
            A = np.diag(np.square(cfg.default_attitude_sigma))
        pose_cov = self.ekf.pose_covariance(A, P=P)
        health = self._health[0]
        if health == "lost":
            w_min = float(np.linalg.eigvalsh(pose_cov[:2, :2])[0])
            pose_cov[:2, :2] += np.eye(2) * max(0.0, cfg.lost_position_sigma ** 2 - w_min)
        v, w, twist_cov = self._twist(ins, q_ins, x, P)
        m2o = self._map_to_odom(ins, q_ins, t, x, P)
        if not _finite(x, P, orientation, pose_cov, v, w, twist_cov,
                       None if m2o is None else m2o.translation,
                       None if m2o is None else m2o.covariance):
            return None
        return FilteredState(float(t), x[_POS].copy(), orientation, pose_cov, v, w.copy(),
                             twist_cov, b, s, m2o, x, P, health)

    def _twist(self, ins: InsSample, q_ins: np.ndarray, x: np.ndarray, P: np.ndarray):
        """Corrected body velocity ``v / (1 + s) + R^T (0, 0, w)``, angular velocity, and
        their 6x6 covariance from the INS twist covariance and the (s, w) block of P."""
        cfg = self.config
        k = 1.0 + float(x[State.VEL_SCALE])
        up_body = quat_to_matrix(q_ins)[2, :]            # R^T e_z: map up in base_link
        v = ins.velocity_body / k + float(x[State.HEAVE]) * up_body
        w = np.zeros(3) if ins.angular_velocity is None else ins.angular_velocity
        T = self._twist_cov(ins.twist_covariance)
        if T is None:
            T = np.diag([cfg.default_velocity_sigma ** 2] * 3
                        + [cfg.default_angular_velocity_sigma ** 2] * 3)
        J = np.zeros((6, 6 + 2))        # d output / d (ins twist (6), s, w)
        J[:3, :3] = np.eye(3) / k
        J[3:, 3:6] = np.eye(3)
        J[:3, 6] = -ins.velocity_body / (k * k)
        J[:3, 7] = up_body
        Tin = np.zeros((8, 8))
        Tin[:6, :6] = T
        sw = [State.VEL_SCALE, State.HEAVE]
        Tin[6:, 6:] = P[np.ix_(sw, sw)]
        twist_cov = J @ Tin @ J.T
        return v, w, 0.5 * (twist_cov + twist_cov.T)

    @staticmethod
    def _map_to_odom(ins: InsSample, q_ins: np.ndarray, t: float, x: np.ndarray,
                     P: np.ndarray) -> MapToOdom | None:
        """Pose of the INS frame odom in map (module docstring), None without INS position."""
        if ins.position is None or not np.isfinite(ins.position).all():
            return None
        b = float(x[State.HEADING_BIAS])
        dt = max(0.0, t - ins.t)
        p_ins = ins.position + dt * (quat_to_matrix(q_ins) @ ins.velocity_body)
        c, sn = math.cos(b), math.sin(b)
        Rc = np.array([[c, sn, 0.0], [-sn, c, 0.0], [0.0, 0.0, 1.0]])   # Rz(-b)
        trans = x[_POS] - Rc @ p_ins
        d_rc_db = np.array([-sn * p_ins[0] + c * p_ins[1], -c * p_ins[0] - sn * p_ins[1], 0.0])
        G = np.zeros((6, DIM_X))
        G[:3, _POS] = np.eye(3)
        G[:3, State.HEADING_BIAS] = -d_rc_db
        G[5, State.HEADING_BIAS] = -1.0
        m2o_cov = G @ P @ G.T
        return MapToOdom(trans, _yaw_quat(-b), 0.5 * (m2o_cov + m2o_cov.T))

    # ---------------------------------------------------------------- diagnostics

    def depth_status(self) -> str:
        """Which source gives the vertical position now, or why none does."""
        cfg = self.config
        parts = []
        if cfg.ins_depth:
            ins = self._ins
            if ins is None:
                parts.append("INS pose z (no INS yet)")
            elif ins.position is not None and math.isfinite(
                    _measured_z_variance(ins.position_covariance)):
                parts.append(f"INS pose z (at most one per {cfg.depth_period:g} s)")
            else:
                parts.append("none: the INS pose z is not measured (its variance, pose "
                             "covariance[14], is 0 or not finite)")
        if cfg.depth_messages:
            got = self._counts.get("depth_messages", 0)
            parts.append("depth messages" + ("" if got else " (none received yet)"))
        if not parts:
            return "none (no depth source configured): z from the twist and the fixes"
        return "; ".join(parts)

    @property
    def health(self) -> tuple[str, str]:
        """``(health, reason)`` now: ``"ok"``, ``"degraded"`` or ``"lost"`` (module
        docstring) and why."""
        return self._health

    @property
    def counts(self) -> dict[str, int]:
        """Runner counters (``outputs``, ``outputs_<health>``, ``outputs_skipped``,
        ``outputs_nonfinite``, ``ins_before_init``, ``init_from_ins``,
        ``init_default_covariance``, ``init_z_unmeasured``, ``set_pose``,
        ``set_pose_invalid``, ``*_invalid_stamp``, ``depth_from_ins``, ``depth_messages``,
        ``depth_decimated``,
        ``depth_ignored``, ``confirmed_fixes``, ``unconfirmed_dropped``,
        ``reinitializations``, ``depth_datum_resets``, ``clock_steps``) merged with the
        filter's
        (:attr:`TrnEkf.counts`)."""
        out = dict(self.ekf.counts)
        out.update({k: v for k, v in self._counts.items() if v})
        return out

    def diagnostics(self) -> dict:
        """Summary for ``/diagnostics`` and replay reports.

        Returns
        -------
        dict
            ``initialized`` (bool), ``time`` (filter time, s, or None), ``fixes_accepted``
            (fully), ``fixes_horizontal_only``, ``fixes_rejected`` (int; a fix held for
            confirmation and then confirmed is counted by its final outcome),
            ``fix_rejected_by_reason`` (dict reason -> n), ``depth_accepted``,
            ``depth_rejected``, ``last_fix_reason`` (outcome of the last fix, str or None),
            ``last_fix_nis``, ``last_fix_mahalanobis`` (of the last fix that reached the
            gate, accepted or not; NaN if none), ``consecutive_fix_rejections`` (int),
            ``heading_bias_deg``, ``velocity_scale``, ``depth_status`` (str: the vertical's
            source, or why there is none), ``heave`` (m/s), ``vertical_offset``
            (m), ``vertical_offset_sigma`` (m), ``time_since_last_accepted_fix`` (s of data
            time, None if none yet), ``position_sigma_horizontal`` (m, sqrt of the largest
            horizontal eigenvalue), ``health``, ``health_reason``, ``health_window_n``,
            ``health_window_rejected_fraction``, ``health_window_nis_per_dim_median``,
            ``outputs_by_health`` (dict health -> outputs emitted in it),
            ``reinitializations``, ``depth_datum_resets``, ``clock_steps``,
            ``last_reinitialization``, ``last_depth_datum_reset``, ``last_clock_step`` (str
            or None), ``counts`` (all counters).
        """
        counts = self.counts
        init = self.ekf.is_initialized
        fix_rej = {k[4:]: v for k, v in counts.items()
                   if k.startswith("fix_") and k not in ("fix_accepted", "fix_horizontal_only")}
        dep_rej = sum(v for k, v in counts.items()
                      if k.startswith("depth_") and k not in (
                          "depth_accepted", "depth_from_ins", "depth_messages",
                          "depth_decimated", "depth_ignored", "depth_datum_resets"))
        now = max(self.ekf.time, self.ekf.ins_time) if init else None
        since = None
        if init and self._last_accepted_fix_t is not None:
            since = max(0.0, now - self._last_accepted_fix_t)
        last, gated = self._last_fix, self._last_gated
        sig_h = None
        if init:
            sig_h = float(math.sqrt(max(0.0, np.linalg.eigvalsh(self.ekf.P[:2, :2])[-1])))
        stats = self._monitor.stats()
        d_var = self.ekf.P[State.VERTICAL_OFFSET, State.VERTICAL_OFFSET] if init else math.nan
        return dict(
            initialized=init,
            time=now,
            fixes_accepted=counts.get("fix_accepted", 0),
            fixes_horizontal_only=counts.get("fix_horizontal_only", 0),
            fixes_rejected=sum(fix_rej.values()),
            fix_rejected_by_reason=fix_rej,
            depth_accepted=counts.get("depth_accepted", 0),
            depth_rejected=dep_rej,
            last_fix_reason=None if last is None else last.reason,
            last_fix_nis=math.nan if gated is None else float(gated.nis),
            last_fix_mahalanobis=math.nan if gated is None else float(gated.mahalanobis),
            consecutive_fix_rejections=self._consecutive_rejections,
            heading_bias_deg=math.degrees(self.ekf.heading_bias) if init else 0.0,
            velocity_scale=self.ekf.velocity_scale if init else 0.0,
            heave=self.ekf.heave if init else 0.0,
            vertical_offset=self.ekf.vertical_offset if init else 0.0,
            vertical_offset_sigma=math.sqrt(max(0.0, d_var)) if init else None,
            time_since_last_accepted_fix=since,
            position_sigma_horizontal=sig_h,
            depth_status=self.depth_status(),
            health=self._health[0],
            health_reason=self._health[1],
            health_window_n=stats["window_n"],
            health_window_rejected_fraction=stats["window_rejected_fraction"],
            health_window_nis_per_dim_median=stats["window_nis_per_dim_median"],
            outputs_by_health={h: counts.get(f"outputs_{h}", 0) for h in HEALTH_STATES},
            reinitializations=counts.get("reinitializations", 0),
            clock_steps=counts.get("clock_steps", 0),
            depth_datum_resets=counts.get("depth_datum_resets", 0),
            last_reinitialization=self._notes.get("last_reinitialization"),
            last_depth_datum_reset=self._notes.get("last_depth_datum_reset"),
            last_clock_step=self._notes.get("last_clock_step"),
            counts=counts,
        )
