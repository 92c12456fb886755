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
``diag(initial_position_sigma ** 2)``.  INS samples before that are counted
(``ins_before_init``).  :meth:`EkfRunner.set_pose` re-initialises at any time (as
robot_localization's ``set_pose``): heading bias from the INS attitude and the requested
attitude when one is given, velocity scale reset.

Outputs (:class:`FilteredState`)
--------------------------------
- pose of ``base_link`` in ``map``: filtered position, INS attitude with the heading bias
  removed (``Rz(-b) q_ins``), 6x6 covariance (x, y, z, rot x, rot y, rot z) with the INS
  attitude covariance and the heading-bias variance added to yaw (and its cross-covariance
  with the position);
- twist in ``base_link``: the INS velocity corrected for the scale error, ``v / (1 + s)``
  (the heading bias does not change a body-frame velocity), its covariance including the
  scale uncertainty; the INS angular velocity passed through;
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

from bathy_fix.core.ekf import DIM_X, EkfConfig, State, TrnEkf, UpdateResult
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
        (x, y, z, rot x, rot y, rot z), row-major flatten = geometry_msgs layout.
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
    x : (5,) ndarray
        Full state (:class:`~bathy_fix.core.ekf.State` order).
    P : (5, 5) ndarray
        Full state covariance.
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

    def __post_init__(self) -> None:
        if not isinstance(self.ekf, EkfConfig):
            raise ConfigError(f"RunnerConfig.ekf must be an EkfConfig, got "
                              f"{type(self.ekf).__name__}")
        for name in ("rate", "max_output_lag", "default_velocity_sigma",
                     "default_angular_velocity_sigma"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"RunnerConfig.{name} must be a finite number, got {v!r}")
            if v < 0 or (v == 0 and name != "max_output_lag"):
                raise ConfigError(f"RunnerConfig.{name} must be "
                                  f"{'>= 0' if name == 'max_output_lag' else '> 0'}, got {v!r}")
        if not isinstance(self.init_from_ins_covariance, bool):
            raise ConfigError("RunnerConfig.init_from_ins_covariance must be a bool, got "
                              f"{self.init_from_ins_covariance!r}")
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
        self._k_next: int | None = None          # next grid index to emit
        self._counts: Counter[str] = Counter()
        self._last_fix: UpdateResult | None = None
        self._last_gated: UpdateResult | None = None   # last fix that reached the gate
        self._last_fix_t: float | None = None    # stamp of the last accepted fix
        self._last_accepted_fix_t: float | None = None
        self._consecutive_rejections = 0
        self._attitude_cov = _CovCache(3)
        self._twist_cov = _CovCache(6)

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
            out += self._emit(t, inclusive=False)
        before = self.ekf.counts
        self.ekf.predict(t, s.velocity_body, s.attitude_q)
        after = self.ekf.counts

        def grew(key: str) -> bool:
            return after.get(key, 0) > before.get(key, 0)

        if grew("time_jumps"):
            self._k_next = None           # restart the output grid at the new time
            self._last_fix_t = self._last_accepted_fix_t = None
            self._ins = s
        elif grew("ins_samples") and not (grew("ins_out_of_order") or grew("ins_invalid")):
            self._ins = s
        else:
            return out
        if self._k_next is None:
            self._k_next = math.ceil(t * self.config.rate - 1e-9)
        out += self._emit(t, inclusive=True)
        return out

    def add_fix(self, fix: FixSample) -> UpdateResult:
        """Fuse a fix at its stamp (see :meth:`TrnEkf.update_fix`); returns the outcome."""
        t = float(fix.t)
        if not math.isfinite(t):
            res = UpdateResult(False, "nonfinite")
            self._counts["fix_invalid_stamp"] += 1
        else:
            res = self.ekf.update_fix(t, _vec(fix.position, 3, "position"),
                                      np.asarray(fix.covariance, dtype=float))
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
        return res

    def add_depth(self, depth: DepthSample) -> UpdateResult:
        """Fuse a depth measurement at its stamp (see :meth:`TrnEkf.update_depth`)."""
        t = float(depth.t)
        if not math.isfinite(t):
            self._counts["depth_invalid_stamp"] += 1
            return UpdateResult(False, "nonfinite")
        return self.ekf.update_depth(t, float(depth.z), float(depth.sigma))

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
        P = np.zeros((DIM_X, DIM_X))
        P[_POS, _POS] = C
        P[State.VEL_SCALE, State.VEL_SCALE] = cfg.ekf.initial_velocity_scale_sigma ** 2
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
        ins = self._ins
        if ins is not None:                 # hold the last INS input again (zero-order hold)
            if float(t) < ins.t:
                self.ekf.predict(float(t), ins.velocity_body, ins.attitude_q)
            self.ekf.predict(ins.t, ins.velocity_body, ins.attitude_q)
        self._counts["set_pose"] += 1
        self._consecutive_rejections = 0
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
        self.ekf.initialize(s.t, s.position, C)
        self._counts["init_from_ins"] += 1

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
            out.append(st)
        return out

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
        k = 1.0 + s
        q_ins = ins.attitude_q / math.sqrt(float(ins.attitude_q @ ins.attitude_q))
        orientation = quat_multiply(_yaw_quat(-b), q_ins)
        A = self._attitude_cov(ins.attitude_covariance)
        if A is None:
            A = np.diag(np.square(cfg.default_attitude_sigma))
        pose_cov = self.ekf.pose_covariance(A, P=P)

        v = ins.velocity_body / k
        w = np.zeros(3) if ins.angular_velocity is None else ins.angular_velocity
        T = self._twist_cov(ins.twist_covariance)
        if T is None:
            T = np.diag([cfg.default_velocity_sigma ** 2] * 3
                        + [cfg.default_angular_velocity_sigma ** 2] * 3)
        J = np.zeros((6, 6 + 1))        # d output / d (ins twist (6), s)
        J[:3, :3] = np.eye(3) / k
        J[3:, 3:6] = np.eye(3)
        J[:3, 6] = -ins.velocity_body / (k * k)
        Tin = np.zeros((7, 7))
        Tin[:6, :6] = T
        Tin[6, 6] = P[State.VEL_SCALE, State.VEL_SCALE]
        twist_cov = J @ Tin @ J.T
        twist_cov = 0.5 * (twist_cov + twist_cov.T)

        m2o = None
        if ins.position is not None and np.isfinite(ins.position).all():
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
            m2o = MapToOdom(trans, _yaw_quat(-b), 0.5 * (m2o_cov + m2o_cov.T))
        if not _finite(x, P, orientation, pose_cov, v, w, twist_cov,
                       None if m2o is None else m2o.translation,
                       None if m2o is None else m2o.covariance):
            return None
        return FilteredState(float(t), x[_POS].copy(), orientation, pose_cov, v, w.copy(),
                             twist_cov, b, s, m2o, x, P)

    # ---------------------------------------------------------------- diagnostics

    @property
    def counts(self) -> dict[str, int]:
        """Runner counters (``outputs``, ``outputs_skipped``, ``outputs_nonfinite``,
        ``ins_before_init``, ``init_from_ins``, ``init_default_covariance``, ``set_pose``,
        ``set_pose_invalid``, ``*_invalid_stamp``) merged with the filter's
        (:attr:`TrnEkf.counts`)."""
        out = dict(self.ekf.counts)
        out.update({k: v for k, v in self._counts.items() if v})
        return out

    def diagnostics(self) -> dict:
        """Summary for ``/diagnostics`` and replay reports.

        Returns
        -------
        dict
            ``initialized`` (bool), ``time`` (filter time, s, or None), ``fixes_accepted``,
            ``fixes_rejected`` (int), ``fix_rejected_by_reason`` (dict reason -> n),
            ``depth_accepted``, ``depth_rejected``, ``last_fix_reason`` (outcome of the last
            fix, str or None), ``last_fix_nis``, ``last_fix_mahalanobis`` (of the last fix
            that reached the gate, accepted or not; NaN if none),
            ``consecutive_fix_rejections`` (int), ``heading_bias_deg``, ``velocity_scale``,
            ``time_since_last_accepted_fix`` (s of data time, None if none yet),
            ``position_sigma_horizontal`` (m, sqrt of the largest horizontal eigenvalue),
            ``counts`` (all counters).
        """
        counts = self.counts
        init = self.ekf.is_initialized
        fix_rej = {k[4:]: v for k, v in counts.items()
                   if k.startswith("fix_") and k != "fix_accepted"}
        dep_rej = sum(v for k, v in counts.items()
                      if k.startswith("depth_") and k != "depth_accepted")
        now = max(self.ekf.time, self.ekf.ins_time) if init else None
        since = None
        if init and self._last_accepted_fix_t is not None:
            since = max(0.0, now - self._last_accepted_fix_t)
        last, gated = self._last_fix, self._last_gated
        sig_h = None
        if init:
            sig_h = float(math.sqrt(max(0.0, np.linalg.eigvalsh(self.ekf.P[:2, :2])[-1])))
        return dict(
            initialized=init,
            time=now,
            fixes_accepted=counts.get("fix_accepted", 0),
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
            time_since_last_accepted_fix=since,
            position_sigma_horizontal=sig_h,
            counts=counts,
        )
