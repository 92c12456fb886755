"""Error-state-augmented EKF fusing terrain fixes with INS / DVL dead reckoning and depth.

The filter (:class:`TrnEkf`) estimates the vehicle position together with the error sources
that make INS / DVL dead reckoning drift, so that every accepted fix also improves the dead
reckoning *between* fixes, and the two things a depth sensor cannot tell apart from the map:
vertical motion missing from the INS twist, and the offset between the depth sensor's
vertical datum and the map's.  It is pure: no ROS, no logging, times are float seconds.
filterpy >= 2's :class:`~filterpy.kalman.ExtendedKalmanFilter` does the Kalman algebra behind a
small adapter (:class:`_FilterpyEkf`); everything filterpy leaves out (gating, input checks,
delayed measurements, symmetry / PSD / finiteness guards) is done here.

State (:class:`State`, map frame ``map`` = ENU, metres)
-------------------------------------------------------
``X, Y, Z``
    vehicle (``base_link``) position in the map frame (the map's vertical datum), m.
``HEADING_BIAS``
    INS heading error b (rad): the INS yaw minus the true yaw, positive counter-clockwise seen
    from above (ENU yaw).  ``R_ins = Rz(b) R_true``, so the true yaw is ``yaw_ins - b``.
``VEL_SCALE``
    velocity scale-factor error s of the DVL / INS velocity (dimensionless):
    ``|v_measured| = (1 + s) |v_true|``.  s = 0.01 means the DVL reads 1 % fast.
``HEAVE``
    vertical velocity missing from the INS twist w (m/s, map z): the true vertical velocity
    is the twist's plus w.  An INS that reports a level attitude while the vehicle follows
    the terrain gives a twist without heave; only depth measurements (and fixes) see it.
    First-order Gauss-Markov: steady-state 1-sigma ``heave_sigma``, correlation time
    ``heave_time_constant`` (a terrain-following climb lasts seconds to tens of seconds).
``VERTICAL_OFFSET``
    d = (z of the depth sensor's datum) - (z of the map's datum), m: a depth measurement
    reads ``Z + d``.  Tide, chart datum vs mean sea level, the sound speed of the map's
    survey and the water density assumed by a pressure sensor all put it at metres in the
    field.  Random walk ``vertical_offset_rw``; initial 1-sigma
    ``initial_vertical_offset_sigma``.  Only fixes (in the map's datum) observe it.

Propagation (one mechanism: INS velocity and attitude, zero-order hold)
-----------------------------------------------------------------------
Each INS sample ``(t_k, v_body, q)`` — velocity in ``base_link`` (FLU) and attitude
body -> map (ENU) — is held from ``t_k`` until the next sample (forward zero-order hold)::

    u        = R(q) v_body                          INS velocity, map frame
    v_true   = Rz(-b) u / (1 + s) + w e_z
    p(t+dt)  = p(t) + dt * (Rz(-b) u / (1 + s)) + tau (1 - exp(-dt / tau)) w e_z
    w(t+dt)  = exp(-dt / tau) w,  b, s, d random walks

The position update is exact for a held input; the discrete process noise is the exact
integral of the linearised model (velocity white noise, bias / scale / offset random walks,
the Gauss-Markov heave), so splitting an interval (at a fix time, or into ``max_dt``
sub-steps) does not change the result beyond rounding.  A measurement stamped between two INS
samples propagates the held input to its own stamp.

Measurements
------------
``update_fix`` (position with the CRLB covariance of a map-matching fix: ``h = (X, Y, Z)``)
and ``update_depth`` (a depth sensor's z of the vehicle: ``h = Z + d``).  Both are validated,
gated by their normalised innovation squared (NIS) *before* the update (filterpy does no
gating), and applied with the Joseph-form covariance update.  A measurement stamped in the
past (estimator latency) is applied at its own time: the filter keeps a short history of
events and snapshots, restores the snapshot preceding the stamp, applies the measurement and
replays the later events (re-gating them), so a delayed fix gives the same result as the same
fix on time.

Gating a fix (in order; thresholds from :func:`gate_threshold` of the measurement dimension)
---------------------------------------------------------------------------------------------
1. The fix covariance's eigenvalues are floored at ``min_fix_variance`` *before* the test, so
   a fix claiming an impossible precision is tested (and, if fused, weighted) as a fix at the
   floor, never as one that would pin the filter.
2. With ``decouple_fix_vertical``, x-y and z become two measurements with the block-diagonal
   bound ``R = diag(C_xy / (1 - w), C_zz / w)`` (w = ``fix_vertical_share``): for any w in
   (0, 1), ``R - C`` is PSD whatever C's x-z block is (covariance intersection), so the
   fusion stays conservative without trusting that block.  The CRLB's x-z cross-covariance is
   a linearisation the relief does not honour (the whitened errors of simulated fixes on the
   demo map correlate at -0.16 to -0.33 where 0 is right), and once depth knows z to
   centimetres a fused cross-covariance turns every fix's vertical residual into a
   horizontal shift.
3. 3-D NIS within ``confirm_gate_sigmas``: fused.
4. 3-D NIS between ``confirm_gate_sigmas`` and ``fix_gate_sigmas``: fused only when the fix
   is *confirmed* (``update_fix(..., confirmed=True)``: another fix agreed with it, see
   :mod:`bathy_fix.core.ekf_runner`), else ``"unconfirmed"``.  While the filter is uncertain
   (P >> R) a single fix decides the state, so one fix far out in the prior's tail, however
   small its covariance, must be seconded before it may do so.
5. 3-D NIS beyond ``fix_gate_sigmas`` but the horizontal (x, y marginal, 2-D) NIS within the
   same gates (``horizontal_gate``): only x, y are fused (``"horizontal_only"``).  The
   vertical channel has error sources the horizontal does not (datum, tide, sound speed,
   depth sensor); a disagreement there says nothing against the fix's x, y, which are a
   consistent measurement on their own (their marginal covariance is the fix's x-y block).
6. Otherwise ``"gate"``.

Bad input (never raises for data problems, only for programming errors such as wrong shapes)
--------------------------------------------------------------------------------------------
- non-finite / non-PSD fix covariance, non-finite position: rejected (non-finite components
  are dropped first, as robot_localization does: an axis with NaN / inf position or variance
  carries no information); eigenvalues are clipped to [``min_fix_variance``,
  ``max_fix_variance``].
- INS sample older than the previous INS sample: ignored and counted (``ins_out_of_order``);
  older by more than ``time_jump_tolerance``: a clock jump — history is cleared, the state
  and covariance are kept and the filter clock restarts at the new stamp (``time_jumps``).
  A forward clock step cannot be told from an INS drop-out by the stamps alone: the caller
  decides (:meth:`TrnEkf.rebase_time`; the runner compares the INS's own dead-reckoned
  displacement with the held velocity).  An INS sample newer than the previous INS sample but
  older than the filter time (a measurement stamped ahead of the INS advanced the clock) is
  inserted in the history.
- INS samples that are non-finite, have a zero quaternion or a speed above ``max_speed``:
  ignored (``ins_invalid``).
- long gaps: propagated with the held input in sub-steps of at most ``max_dt`` (counted as
  ``ins_gaps`` when longer than ``input_timeout``); P grows with the gap, so the first fix
  after it is not locked out by the gate as long as it agrees with the grown uncertainty.
- after every operation x and P are checked: P symmetrised; an update that would produce a
  non-finite or non-PSD covariance, or a velocity scale error beyond +/-0.5, is refused and
  the previous state kept (``numerical``).
"""

from __future__ import annotations

import bisect
import math
from collections import Counter
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import NamedTuple

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.special import erfc
from scipy.stats import chi2

from bathy_fix.core.frames import quat_multiply, quat_to_matrix
from bathy_fix.errors import ConfigError

__all__ = ["State", "EkfConfig", "UpdateResult", "TrnEkf", "gate_threshold"]

#: Upper bound on the number of propagation sub-steps for one interval (a very long gap uses
#: longer sub-steps rather than millions of them; the propagation is exact for a held input).
_MAX_SUBSTEPS = 10_000
#: |VEL_SCALE| beyond this is physically meaningless (and 1 + s -> 0 is singular).
_MAX_ABS_SCALE = 0.5


class State(IntEnum):
    """Named indices of the state vector (robot_localization ``StateMembers`` style)."""

    X = 0
    """Easting of base_link in the map frame, m."""
    Y = 1
    """Northing of base_link in the map frame, m."""
    Z = 2
    """Up coordinate of base_link in the map frame (the map's vertical datum), m."""
    HEADING_BIAS = 3
    """INS yaw minus true yaw (ENU, counter-clockwise positive), rad."""
    VEL_SCALE = 4
    """Velocity scale-factor error: measured speed = (1 + s) * true speed, dimensionless."""
    HEAVE = 5
    """Vertical velocity missing from the INS twist (true minus twist, map z), m/s."""
    VERTICAL_OFFSET = 6
    """Depth-sensor datum minus map datum: a depth measurement reads Z + offset, m."""


DIM_X = len(State)
_POS = slice(State.X, State.Z + 1)
_BIAS = slice(State.HEADING_BIAS, State.VEL_SCALE + 1)
#: 1e-12 I (DIM_X, DIM_X): the jitter of the covariance check (scaled by the trace)
_EYE_1E12 = 1e-12 * np.eye(DIM_X)


@dataclass(frozen=True)
class EkfConfig:
    """Configuration of :class:`TrnEkf` (frozen; validated on construction).

    Attributes
    ----------
    velocity_noise_density : float
        Horizontal velocity white-noise spectral density, m/s/sqrt(Hz) = m/sqrt(s) (position
        random-walk coefficient).  For INS samples every dt_ins s with independent per-sample
        velocity noise sigma_v, this is ``sigma_v * sqrt(dt_ins)``.  Default 0.02.
    vertical_velocity_noise_density : float
        The same for the vertical (map z) axis, m/sqrt(s).  Default 0.02.
    heading_bias_rw : float
        Heading-bias random walk, rad/sqrt(s).  Default 2e-5 (about 0.07 deg per hour^0.5).
    velocity_scale_rw : float
        Velocity scale-error random walk, 1/sqrt(s).  Default 1e-5.
    initial_heading_bias_sigma : float
        1-sigma of the heading bias at initialisation, rad.  Default 0.02 (1.1 deg).
    initial_velocity_scale_sigma : float
        1-sigma of the velocity scale error at initialisation.  Default 0.02.
    heave_sigma : float
        Steady-state 1-sigma of the vertical velocity missing from the INS twist
        (``State.HEAVE``), m/s; also its initial 1-sigma.  0 trusts the twist's heave (the
        state stays 0).  Default 0.2: terrain following at 1.5 m/s over 10-20 % slopes
        climbs at 0.15-0.3 m/s, all of it missing from a twist computed with a level
        attitude.
    heave_time_constant : float
        Correlation time of that heave, s (> 0).  Default 10 (a climb over relief of a few
        tens of metres at 1.5 m/s).
    initial_vertical_offset_sigma : float
        Initial 1-sigma of ``State.VERTICAL_OFFSET`` (depth datum minus map datum), m.
        Default 3.0: chart datum vs mean sea level (1-3 m on tidal coasts) plus a tide.
    vertical_offset_rw : float
        Random walk of that offset, m/sqrt(s).  Default 0.005: a tide of amplitude A and
        angular frequency omega changes by at most A omega tau over tau s; with A = 0.5 m
        (semi-diurnal, omega = 1.4e-4 rad/s) that change stays within the random walk's
        1-sigma ``0.005 sqrt(tau)`` for every tau up to a quarter period (3.1 h).
    fix_gate_sigmas : float
        Gate of fixes, in sigmas (robot_localization ``*_rejection_threshold``); ``inf``
        disables the gate.  Default 5.  See :func:`gate_threshold` and ``gate_mode``.
    confirm_gate_sigmas : float
        Fixes whose NIS lies between this gate and ``fix_gate_sigmas`` are fused only when
        confirmed (module docstring, "Gating a fix").  ``>= fix_gate_sigmas`` (or inf)
        disables the band.  Default 3: a consistent filter holds back 0.27 % of its fixes
        until the next one seconds them.
    horizontal_gate : bool
        When the 3-D test fails, test and fuse the horizontal part alone
        (``"horizontal_only"``).  Default True.
    decouple_fix_vertical : bool
        Fuse a fix's x-y and z as two measurements with the block-diagonal bound of its
        covariance (module docstring, "Gating a fix", step 2) instead of the full 3x3.
        Default True.
    fix_vertical_share : float
        w in (0, 1) of that bound: the share of the fix's information given to z.  Default
        0.1: fixes are needed vertically only for the depth datum's offset (the depth carries
        the rest), and the horizontal keeps 90 % of its information.
    depth_gate_sigmas : float
        The same for depth updates.  Default 5.
    gate_mode : str
        ``"chi2"`` (default): reject when the NIS exceeds the chi-square quantile of the
        measurement dimension k with the tail probability of a two-sided n-sigma Gaussian
        event (2.9e-7 at n = 5), i.e. every dimension has the false-rejection rate of a 1-D
        n-sigma test.  ``"mahalanobis"``: reject when sqrt(NIS) > n, exactly as
        robot_localization does (stricter for k > 1).  The two agree for k = 1.
    min_fix_variance : float
        Floor of the eigenvalues of a fix covariance, m^2, applied before gating.  Default
        1e-3 (3.2 cm): no single-ping bathymetric fix of the paper's configuration can beat
        it.  Its vertical bound is the tightest: the DVL altitude alone gives 0.1 m, and 48
        beams at 15 deg depression with sigma = 0.05 range (>= 19 m at the 5 m minimum
        altitude, dt/dz = 1 / sin 15 deg on a flat floor) add at most 48 (3.9 / 0.97)^2 of
        information, so sigma_z >= 0.034 m; the horizontal bound is about 0.14 m.  On the
        shipped demo bag the smallest CRLB eigenvalue of 229 fixes is (0.087 m)^2.
    max_fix_variance : float
        Ceiling of the eigenvalues of a fix covariance, m^2: a direction with a larger
        variance carries no usable information, and the ceiling keeps the innovation
        covariance well conditioned (filterpy inverts it).  Default 1e8 (10 km).
    min_depth_sigma : float
        Floor of the depth 1-sigma, m.  Default 0.01.
    psd_tolerance : float
        A fix covariance whose smallest eigenvalue is below ``-psd_tolerance * largest`` is
        rejected as non-PSD (smaller negative eigenvalues are rounding: floored).  Default 1e-9.
    history_duration : float
        Span of the event history kept for delayed measurements, s.  A measurement older than
        the oldest snapshot is rejected (``too_old``).  Default 2.0 (estimator latency ~1 s).
    max_extrapolation : float
        A measurement stamped later than the last INS sample by more than this is rejected
        (``future``): the held INS input would be extrapolated too far.  Default 1.0 s.
    max_dt : float
        Longest propagation sub-step, s.  Default 0.5.
    time_jump_tolerance : float
        An INS sample older than the previous one by more than this is a clock jump
        (history reset), less than this is out of order (ignored).  Default 1.0 s.
    input_timeout : float
        An INS gap longer than this is counted in ``ins_gaps``.  Default 1.0 s.
    max_speed : float
        INS samples with a speed above this are implausible and ignored (``ins_invalid``),
        m/s.  Default 20.
    """

    velocity_noise_density: float = 0.02
    vertical_velocity_noise_density: float = 0.02
    heading_bias_rw: float = 2e-5
    velocity_scale_rw: float = 1e-5
    initial_heading_bias_sigma: float = 0.02
    initial_velocity_scale_sigma: float = 0.02
    heave_sigma: float = 0.2
    heave_time_constant: float = 10.0
    initial_vertical_offset_sigma: float = 3.0
    vertical_offset_rw: float = 0.005
    fix_gate_sigmas: float = 5.0
    confirm_gate_sigmas: float = 3.0
    horizontal_gate: bool = True
    decouple_fix_vertical: bool = True
    fix_vertical_share: float = 0.1
    depth_gate_sigmas: float = 5.0
    gate_mode: str = "chi2"
    min_fix_variance: float = 1e-3
    max_fix_variance: float = 1e8
    min_depth_sigma: float = 0.01
    psd_tolerance: float = 1e-9
    history_duration: float = 2.0
    max_extrapolation: float = 1.0
    max_dt: float = 0.5
    time_jump_tolerance: float = 1.0
    input_timeout: float = 1.0
    max_speed: float = 20.0

    def __post_init__(self) -> None:
        nonneg = ("velocity_noise_density", "vertical_velocity_noise_density",
                  "heading_bias_rw", "velocity_scale_rw", "initial_heading_bias_sigma",
                  "initial_velocity_scale_sigma", "heave_sigma",
                  "initial_vertical_offset_sigma", "vertical_offset_rw", "psd_tolerance",
                  "history_duration", "max_extrapolation")
        positive = ("min_fix_variance", "max_fix_variance", "min_depth_sigma", "max_dt",
                    "time_jump_tolerance", "input_timeout", "max_speed",
                    "heave_time_constant")
        gates = ("fix_gate_sigmas", "confirm_gate_sigmas", "depth_gate_sigmas")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "gate_mode":
                continue
            if f.name in ("horizontal_gate", "decouple_fix_vertical"):
                if not isinstance(v, bool):
                    raise ConfigError(f"EkfConfig.{f.name} must be a bool, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"EkfConfig.{f.name} must be a number, got {v!r}")
            if f.name in gates:
                if not (v > 0) or math.isnan(v):
                    raise ConfigError(f"EkfConfig.{f.name} must be > 0 (inf disables the "
                                      f"gate), got {v!r}")
                continue
            if not math.isfinite(v):
                raise ConfigError(f"EkfConfig.{f.name} must be finite, got {v!r}")
            if f.name in nonneg and v < 0:
                raise ConfigError(f"EkfConfig.{f.name} must be >= 0, got {v!r}")
            if f.name in positive and v <= 0:
                raise ConfigError(f"EkfConfig.{f.name} must be > 0, got {v!r}")
        if self.max_fix_variance <= self.min_fix_variance:
            raise ConfigError("EkfConfig.max_fix_variance must exceed min_fix_variance")
        if not 0.0 < self.fix_vertical_share < 1.0:
            raise ConfigError(f"EkfConfig.fix_vertical_share must be in (0, 1), got "
                              f"{self.fix_vertical_share!r}")
        if self.gate_mode not in ("chi2", "mahalanobis"):
            raise ConfigError(f"EkfConfig.gate_mode must be 'chi2' or 'mahalanobis', "
                              f"got {self.gate_mode!r}")


class UpdateResult(NamedTuple):
    """Outcome of a measurement update.

    Attributes
    ----------
    accepted : bool
        True when the measurement (or, for ``"horizontal_only"``, its x, y) was applied.
    reason : str
        ``"accepted"``, ``"horizontal_only"`` (the 3-D test failed, the horizontal one
        passed: x, y fused), ``"unconfirmed"`` (in the confirmation band, not confirmed: not
        applied), ``"gate"`` (outside the gate), ``"nonfinite"``, ``"non_psd"``,
        ``"too_old"`` (older than the history), ``"future"`` (beyond
        ``max_extrapolation``), ``"numerical"`` (the update would break P or the state),
        ``"not_initialized"``.
    mahalanobis : float
        sqrt of the NIS (NaN when not computed).
    nis : float
        Normalised innovation squared y^T S^-1 y of the full measurement (all ``dim``
        components, also for ``"horizontal_only"``; NaN when not computed).
    dim : int
        Number of measurement components tested (after dropping non-finite ones).
    threshold : float
        NIS threshold of the outer gate for ``dim`` (inf when gating is disabled, NaN when
        not computed).
    """

    accepted: bool
    reason: str
    mahalanobis: float = math.nan
    nis: float = math.nan
    dim: int = 0
    threshold: float = math.nan


def gate_threshold(sigmas: float, dim: int, mode: str = "chi2") -> float:
    """NIS threshold of an n-sigma gate for a dim-dimensional measurement.

    Parameters
    ----------
    sigmas : float
        Gate in sigmas (> 0, inf = no gate).
    dim : int
        Measurement dimension (>= 1).
    mode : {"chi2", "mahalanobis"}
        ``"chi2"``: the chi-square(dim) quantile whose upper tail equals the two-sided tail
        of an n-sigma Gaussian, ``erfc(n / sqrt 2)``.  ``"mahalanobis"``: ``n**2``
        (robot_localization's test sqrt(NIS) > n).

    Returns
    -------
    float
        Reject when NIS > threshold.
    """
    if not math.isfinite(sigmas):
        return math.inf
    if mode == "mahalanobis":
        return float(sigmas) ** 2
    return float(chi2.isf(erfc(sigmas / math.sqrt(2.0)), dim))


# --------------------------------------------------------------------------------------------
# small math helpers


def _wrap(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _true_velocity(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Corrected map-frame velocity Rz(-b) u / (1 + s) (3,)."""
    b, s = x[State.HEADING_BIAS], x[State.VEL_SCALE]
    c, sn = math.cos(b), math.sin(b)
    return np.array([c * u[0] + sn * u[1], -sn * u[0] + c * u[1], u[2]]) / (1.0 + s)


def _gauss_markov(dt: float, tau: float, sigma: float) -> tuple[float, float, np.ndarray]:
    """Exact discretisation of the heave w (Gauss-Markov) and its integral z over ``dt``.

    ``w' = -w / tau + n``, ``z' = w`` with white n of density ``q = 2 sigma^2 / tau``.

    Returns
    -------
    phi : float
        ``exp(-dt / tau)``: w(t + dt) = phi w(t) + noise.
    g : float
        ``tau (1 - phi)``: z(t + dt) = z(t) + g w(t) + noise.
    Q : (2, 2) ndarray
        Covariance of the noise on (z, w)::

            Q_ww = sigma^2 (1 - exp(-2x))
            Q_zw = q tau^2 ((1 - exp(-x)) - (1 - exp(-2x)) / 2)
            Q_zz = q tau^3 (x - 2 (1 - exp(-x)) + (1 - exp(-2x)) / 2),   x = dt / tau

        (series in x below 1e-3, where the differences cancel: q dt^2 / 2 and q dt^3 / 3 to
        first order, the integrated random walk's).
    """
    x = dt / tau
    e1, e2 = -math.expm1(-x), -math.expm1(-2.0 * x)
    q = 2.0 * sigma * sigma / tau
    if x < 1e-3:
        czw = x * x * (0.5 - x / 2.0 + 7.0 * x * x / 24.0)
        czz = x ** 3 * (1.0 / 3.0 - x / 4.0 + 7.0 * x * x / 60.0)
    else:
        czw = e1 - 0.5 * e2
        czz = x - 2.0 * e1 + 0.5 * e2
    Q = np.array([[q * tau ** 3 * czz, q * tau ** 2 * czw],
                  [q * tau ** 2 * czw, sigma * sigma * e2]])
    return 1.0 - e1, tau * e1, Q


def _velocity_jacobian(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """d v_true / d (HEADING_BIAS, VEL_SCALE), (3, 2)."""
    b, s = x[State.HEADING_BIAS], x[State.VEL_SCALE]
    c, sn = math.cos(b), math.sin(b)
    k = 1.0 + s
    kk = k * k
    u0, u1, u2 = float(u[0]), float(u[1]), float(u[2])
    return np.array([[(-sn * u0 + c * u1) / k, -(c * u0 + sn * u1) / kk],
                     [(-c * u0 - sn * u1) / k, -(-sn * u0 + c * u1) / kk],
                     [0.0 / k, -u2 / kk]])


# --------------------------------------------------------------------------------------------
# filterpy adapter


class _FilterpyEkf(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear transition set per step (``predict_x`` override).

    filterpy 2.0.0 stores x as a (dim_x, 1) column; ``predict()`` calls ``predict_x`` and
    then ``P = F P F^T + Q``; ``update(z, HJacobian, Hx, R)`` already uses the Joseph form
    ``(I-KH) P (I-KH)^T + K R K^T`` but does no gating, no symmetrisation and no checks, and
    broadcasts silently if z is 1-D while Hx returns a column (so z is passed as a column).
    """

    def __init__(self) -> None:
        super().__init__(dim_x=DIM_X, dim_z=3)
        self.fx = None

    def predict_x(self, u=0):  # noqa: D102 - filterpy hook
        self.x = self.fx(self.x)


class _Adapter:
    """Owns the filterpy filter; guarantees x finite and P symmetric PSD after every call."""

    def __init__(self) -> None:
        self.kf = _FilterpyEkf()

    @property
    def x(self) -> np.ndarray:
        return self.kf.x[:, 0]

    @property
    def P(self) -> np.ndarray:
        return self.kf.P

    def set(self, x: np.ndarray, P: np.ndarray) -> None:
        self.kf.x = np.array(x, dtype=float).reshape(DIM_X, 1)
        self.kf.P = np.array(P, dtype=float)

    def predict(self, fx, F: np.ndarray, Q: np.ndarray) -> bool:
        x0, P0 = self.kf.x.copy(), self.kf.P.copy()
        self.kf.fx = fx
        self.kf.F = F
        self.kf.Q = Q
        self.kf.predict()
        return self._check(x0, P0)

    def update(self, z: np.ndarray, H: np.ndarray, R: np.ndarray) -> bool:
        x0, P0 = self.kf.x.copy(), self.kf.P.copy()
        self.kf.update(z.reshape(-1, 1), HJacobian=lambda _x: H,
                       Hx=lambda x: H @ x, R=R)
        self.kf.x[State.HEADING_BIAS, 0] = _wrap(self.kf.x[State.HEADING_BIAS, 0])
        return self._check(x0, P0)

    def _check(self, x0: np.ndarray, P0: np.ndarray) -> bool:
        """Symmetrise P; restore the previous x, P if anything became unusable."""
        P = 0.5 * (self.kf.P + self.kf.P.T)
        ok = bool(np.isfinite(self.kf.x).all() and np.isfinite(P).all()
                  and abs(self.kf.x[State.VEL_SCALE, 0]) < _MAX_ABS_SCALE)
        if ok:
            try:
                np.linalg.cholesky(P + _EYE_1E12 * max(1.0, np.trace(P)))
            except np.linalg.LinAlgError:
                ok = False
        if ok:
            self.kf.P = P
        else:
            self.kf.x, self.kf.P = x0, P0
        return ok


# --------------------------------------------------------------------------------------------
# the filter


@dataclass
class _Event:
    """One input in the history: an INS sample or a measurement (kept for replay)."""

    t: float
    kind: str                      # "ins", "fix", "depth"
    data: tuple
    result: UpdateResult | None = None
    snap: tuple | None = None      # filter snapshot after the event


class TrnEkf:
    """EKF of position, INS heading bias, velocity scale error, missing heave and the
    depth-datum offset (see the module docstring).

    Parameters
    ----------
    config : EkfConfig, optional
        Noise densities, gates, history and time handling.

    Examples
    --------
    >>> ekf = TrnEkf()
    >>> ekf.initialize(0.0, [0, 0, -50], np.diag([25.0, 25.0, 1.0]))
    >>> ekf.predict(0.0, [1.5, 0, 0], [0, 0, 0, 1])      # INS sample at t = 0
    >>> ekf.predict(0.1, [1.5, 0, 0], [0, 0, 0, 1])
    >>> r = ekf.update_fix(0.1, [0.2, 0.1, -50.0], np.diag([0.64, 0.64, 0.04]))
    """

    def __init__(self, config: EkfConfig | None = None) -> None:
        if config is None:
            config = EkfConfig()
        if not isinstance(config, EkfConfig):
            raise ValueError(f"config must be an EkfConfig, got {type(config).__name__}")
        self.config = config
        self._kf = _Adapter()
        self._initialized = False
        self._counts: Counter[str] = Counter()
        self._gates: dict[tuple[float, int], float] = {}
        self._reset_clock(math.nan)

    # ---------------------------------------------------------------- initialisation

    def default_covariance(self, position_covariance) -> np.ndarray:
        """Full state covariance (DIM_X, DIM_X) from a (3, 3) position covariance: the other
        states independent, with their initial variances from the config."""
        cfg = self.config
        P = np.zeros((DIM_X, DIM_X))
        P[_POS, _POS] = np.asarray(position_covariance, dtype=float)
        P[State.HEADING_BIAS, State.HEADING_BIAS] = cfg.initial_heading_bias_sigma ** 2
        P[State.VEL_SCALE, State.VEL_SCALE] = cfg.initial_velocity_scale_sigma ** 2
        P[State.HEAVE, State.HEAVE] = cfg.heave_sigma ** 2
        P[State.VERTICAL_OFFSET, State.VERTICAL_OFFSET] = cfg.initial_vertical_offset_sigma ** 2
        return P

    def initialize(self, t: float, position, covariance, *, heading_bias: float = 0.0,
                   velocity_scale: float = 0.0, heave: float = 0.0,
                   vertical_offset: float = 0.0) -> None:
        """(Re)initialise from a pose: clears the history (also the ``set_pose`` service).

        Parameters
        ----------
        t : float
            Time of the pose, s.
        position : (3,) array_like
            Position of base_link in the map frame, m.
        covariance : (3, 3) or (DIM_X, DIM_X) array_like
            Position covariance (m^2; the other states then independent with the config's
            initial variances, :meth:`default_covariance`) or the full state covariance in
            :class:`State` order.  Must be finite, symmetric PSD.
        heading_bias, velocity_scale, heave, vertical_offset : float, optional
            Initial values of those states (rad, -, m/s, m).
        """
        t = self._check_time(t)
        p = np.asarray(position, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"position must be a finite (3,) array, got {np.shape(p)} {p}")
        C = np.asarray(covariance, dtype=float)
        if C.shape == (3, 3):
            P = self.default_covariance(C)
        elif C.shape == (DIM_X, DIM_X):
            P = C.copy()
        else:
            raise ValueError(f"covariance must be (3, 3) or ({DIM_X}, {DIM_X}), got {C.shape}")
        if not np.all(np.isfinite(P)):
            raise ValueError("covariance must be finite")
        if np.max(np.abs(P - P.T)) > 1e-9 * max(1.0, np.max(np.abs(P))):
            raise ValueError("covariance must be symmetric")
        if np.min(np.linalg.eigvalsh(P)) < -1e-12 * max(1.0, np.max(np.abs(P))):
            raise ValueError("covariance must be positive semi-definite")
        values = (("heading_bias", heading_bias), ("velocity_scale", velocity_scale),
                  ("heave", heave), ("vertical_offset", vertical_offset))
        for name, v in values:
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v!r}")
        if abs(velocity_scale) >= _MAX_ABS_SCALE:
            raise ValueError(f"velocity_scale must be within +/-{_MAX_ABS_SCALE}")
        x = np.zeros(DIM_X)
        x[_POS] = p
        x[State.HEADING_BIAS] = _wrap(heading_bias)
        x[State.VEL_SCALE] = velocity_scale
        x[State.HEAVE] = heave
        x[State.VERTICAL_OFFSET] = vertical_offset
        self._kf.set(x, 0.5 * (P + P.T))
        self._reset_clock(t)
        self._initialized = True

    def _reset_clock(self, t: float) -> None:
        self._t = t                       # filter time (state valid at this time)
        self._u = np.zeros(3)             # held INS velocity, map frame (R(q) v_body)
        self._t_ins = -math.inf           # stamp of the last INS sample
        self._events: list[_Event] = []
        self._base = self._snapshot()     # snapshot before the first event in history

    def rebase_time(self, t: float) -> None:
        """Declare that the current state refers to time ``t``: a clock discontinuity.

        x, P and the held INS input are kept; the history is cleared (measurements stamped
        before ``t`` become ``too_old``) and the filter clock and the INS clock restart at
        ``t``.  A clock jump backwards does this by itself (``time_jumps``); a forward step
        looks like an INS drop-out to the stamps, so the caller decides and calls this
        before feeding the first sample after the step (counted ``clock_rebases``).
        """
        if not self._initialized:
            raise RuntimeError("TrnEkf.rebase_time called before initialize()")
        t = self._check_time(t)
        u = self._u.copy()
        self._reset_clock(t)
        self._u = u
        self._t_ins = t
        self._base = self._snapshot()
        self._counts["clock_rebases"] += 1

    @property
    def is_initialized(self) -> bool:
        """True after :meth:`initialize`."""
        return self._initialized

    # ---------------------------------------------------------------- propagation

    def predict(self, t: float, velocity_body, attitude_q) -> None:
        """Feed one INS sample: propagate to ``t`` with the held input, then hold this one.

        Parameters
        ----------
        t : float
            Stamp of the sample, s.
        velocity_body : (3,) array_like
            INS / DVL velocity of base_link in base_link (FLU), m/s.
        attitude_q : (4,) array_like
            INS attitude, quaternion (x, y, z, w), base_link -> map (ENU); normalised here.

        Notes
        -----
        Non-finite samples, a zero quaternion or a speed above ``max_speed`` are ignored
        (``ins_invalid``).  See the module docstring for out-of-order samples, clock jumps
        and gaps.
        """
        if not self._initialized:
            raise RuntimeError("TrnEkf.predict called before initialize()")
        t = self._check_time(t)
        v = np.asarray(velocity_body, dtype=float)
        q = np.asarray(attitude_q, dtype=float)
        if v.shape != (3,):
            raise ValueError(f"velocity_body must have shape (3,), got {v.shape}")
        if q.shape != (4,):
            raise ValueError(f"attitude_q must have shape (4,), got {q.shape}")
        nq = float(np.linalg.norm(q))
        if not (np.all(np.isfinite(v)) and math.isfinite(nq) and nq > 1e-6
                and float(np.linalg.norm(v)) <= self.config.max_speed):
            self._counts["ins_invalid"] += 1
            return
        u = quat_to_matrix(q / nq) @ v
        self._counts["ins_samples"] += 1
        if t <= self._t_ins:
            if self._t_ins - t > self.config.time_jump_tolerance:
                # clock jump backwards: keep x, P; restart the clock and history
                self._counts["time_jumps"] += 1
                self._reset_clock(t)
                self._u = u
                self._t_ins = t
                self._base = self._snapshot()
            else:
                self._counts["ins_out_of_order"] += 1
            return
        if self._t_ins > -math.inf and t - self._t_ins > self.config.input_timeout:
            self._counts["ins_gaps"] += 1
        self._insert(_Event(t, "ins", (u,)))

    def _substeps(self, dt_total: float) -> tuple[int, float]:
        n = min(_MAX_SUBSTEPS, max(1, math.ceil(dt_total / self.config.max_dt - 1e-9)))
        return n, dt_total / n

    def _propagate_to(self, t: float) -> bool:
        """Propagate the state from the filter time to ``t`` with the held input."""
        dt_total = t - self._t
        if dt_total <= 0.0:
            return True
        n, dt = self._substeps(dt_total)
        ok = True
        for _ in range(n):
            F, Q = self.transition(self._kf.x, self._u, dt)
            u, h = self._u, dt
            ok &= self._kf.predict(lambda x, u=u, h=h: self._fx(x, u, h), F, Q)
        self._t = t
        return ok

    def _fx(self, x_col: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        x = x_col[:, 0].copy()
        tau = self.config.heave_time_constant
        e1 = -math.expm1(-dt / tau)            # as _gauss_markov: phi = 1 - e1, g = tau e1
        x[_POS] += dt * _true_velocity(x, u)
        x[State.Z] += tau * e1 * x[State.HEAVE]
        x[State.HEAVE] *= 1.0 - e1
        return x.reshape(-1, 1)

    def motion_model(self, x, u, dt: float) -> np.ndarray:
        """State (DIM_X,) after ``dt`` s with held map-frame INS velocity ``u`` (no noise)."""
        x = np.asarray(x, dtype=float)
        return self._fx(x.reshape(-1, 1), np.asarray(u, dtype=float), dt)[:, 0]

    def transition(self, x, u, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Jacobian F (DIM_X, DIM_X) of :meth:`motion_model` and the discrete process noise Q.

        Q is the exact integral over ``dt`` of the linearised continuous model: for the
        position and the bias / scale states::

            Q = [[Qv dt + J Qb J^T dt^3/3,  J Qb dt^2/2],
                 [Qb J^T dt^2/2,             Qb dt      ]]

        with Qv the velocity noise densities squared, Qb the bias / scale random-walk
        densities squared and J = d v_true / d (b, s); plus the heave's Gauss-Markov terms
        on (Z, HEAVE) (:func:`_gauss_markov`) and ``vertical_offset_rw^2 dt`` on the offset.
        The noises are independent, so their contributions add.
        """
        x = np.asarray(x, dtype=float).reshape(-1)
        cfg = self.config
        J = _velocity_jacobian(x, u)
        phi, g, Qw = _gauss_markov(dt, cfg.heave_time_constant, cfg.heave_sigma)
        F = np.eye(DIM_X)
        F[_POS, _BIAS] = dt * J
        F[State.Z, State.HEAVE] = g
        F[State.HEAVE, State.HEAVE] = phi
        Qb, Qv = self._noise_densities()
        Q = np.zeros((DIM_X, DIM_X))
        JQb = J @ Qb
        Q[_POS, _POS] = Qv * dt + JQb @ J.T * dt ** 3 / 3.0
        Q[_POS, _BIAS] = JQb * dt ** 2 / 2.0
        Q[_BIAS, _POS] = Q[_POS, _BIAS].T
        Q[_BIAS, _BIAS] = Qb * dt
        z, w = State.Z, State.HEAVE
        Q[z, z] += Qw[0, 0]
        Q[z, w] += Qw[0, 1]
        Q[w, z] += Qw[1, 0]
        Q[w, w] += Qw[1, 1]
        Q[State.VERTICAL_OFFSET, State.VERTICAL_OFFSET] = cfg.vertical_offset_rw ** 2 * dt
        return F, Q

    def _noise_densities(self) -> tuple[np.ndarray, np.ndarray]:
        """Qb (2, 2) and Qv (3, 3) of :meth:`transition` (the config's densities squared),
        made once per config: the filter steps at the INS rate and more in a replay."""
        cfg = self.config
        cached = getattr(self, "_densities", None)
        if cached is None or cached[0] is not cfg:
            Qb = np.diag([cfg.heading_bias_rw ** 2, cfg.velocity_scale_rw ** 2])
            Qv = np.diag([cfg.velocity_noise_density ** 2] * 2
                         + [cfg.vertical_velocity_noise_density ** 2])
            cached = self._densities = (cfg, Qb, Qv)
        return cached[1], cached[2]

    def peek(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """State and covariance propagated to ``t`` with the held input; the filter is unchanged.

        This is exactly what :meth:`predict` would produce at ``t`` before holding a new input
        (same sub-steps, same process noise), so an output stamped between INS samples is the
        zero-order-hold prediction.  Used to publish at a fixed rate.

        Parameters
        ----------
        t : float
            Time, s.  At or before :attr:`time` the current state is returned (the filter does
            not propagate backwards).

        Returns
        -------
        x : (DIM_X,) ndarray
            State in :class:`State` order.
        P : (DIM_X, DIM_X) ndarray
            Covariance (symmetric).
        """
        if not self._initialized:
            raise RuntimeError("TrnEkf.peek called before initialize()")
        t = self._check_time(t)
        x, P = self._kf.x.copy(), self._kf.P.copy()
        dt_total = t - self._t
        if dt_total <= 0.0:
            return x, P
        n, dt = self._substeps(dt_total)
        for _ in range(n):
            F, Q = self.transition(x, self._u, dt)
            x = self.motion_model(x, self._u, dt)
            P = F @ P @ F.T + Q
        return x, 0.5 * (P + P.T)

    # ---------------------------------------------------------------- updates

    def update_fix(self, t: float, position, covariance, *,
                   confirmed: bool = False) -> UpdateResult:
        """Fuse a map-matching fix (position and its CRLB covariance) at its own time.

        Parameters
        ----------
        t : float
            Stamp of the ping the fix was computed from, s (may be in the past).
        position : (3,) array_like
            Fix position of base_link, map frame, m.  Non-finite components are dropped.
        covariance : (3, 3) array_like
            Fix covariance, m^2 (symmetrised; eigenvalues clipped to
            [``min_fix_variance``, ``max_fix_variance``] before the gate).
        confirmed : bool, optional
            Another fix agreed with this one: the confirmation band does not apply (module
            docstring, "Gating a fix").

        Returns
        -------
        UpdateResult
            The outcome when applied.  If a measurement stamped earlier arrives later, this
            fix is replayed and re-gated; :attr:`counts` follow such changes.
        """
        t = self._check_time(t)
        z = np.asarray(position, dtype=float)
        C = np.asarray(covariance, dtype=float)
        if z.shape != (3,):
            raise ValueError(f"position must have shape (3,), got {z.shape}")
        if C.shape != (3, 3):
            raise ValueError(f"covariance must have shape (3, 3), got {C.shape}")
        return self._measure(t, "fix", (z.copy(), C.copy(), bool(confirmed)))

    def update_depth(self, t: float, z: float, sigma: float) -> UpdateResult:
        """Fuse a depth measurement: the vehicle's z in the depth sensor's datum.

        The measurement model is ``h = Z + VERTICAL_OFFSET``: the map-frame z plus the offset
        between the depth datum and the map's (estimated; fixes observe it).

        Parameters
        ----------
        t : float
            Stamp, s (may be in the past).
        z : float
            Up coordinate of base_link in the depth sensor's datum, m (minus the depth below
            that datum, lever arm already applied).
        sigma : float
            1-sigma, m (> 0; floored to ``min_depth_sigma``).

        Returns
        -------
        UpdateResult
        """
        t = self._check_time(t)
        return self._measure(t, "depth", (float(z), float(sigma)))

    def _measure(self, t: float, kind: str, data: tuple) -> UpdateResult:
        if not self._initialized:
            return self._count(kind, UpdateResult(False, "not_initialized"))
        if t < self._base[0]:
            return self._count(kind, UpdateResult(False, "too_old"))
        if t > max(self._t_ins, self._base[0]) + self.config.max_extrapolation:
            return self._count(kind, UpdateResult(False, "future"))
        ev = _Event(t, kind, data)
        self._insert(ev)
        return ev.result

    def confirm_fix(self, t: float, position) -> UpdateResult | None:
        """Confirm a fix this filter held back as ``"unconfirmed"``: re-gate it in place, at
        its stamp, without the confirmation band (its count moves to the new outcome, so the
        fix is counted and fused once).

        Parameters
        ----------
        t : float
            The fix's stamp, s.
        position : (3,) array_like
            Its position, as given to :meth:`update_fix`.

        Returns
        -------
        UpdateResult or None
            The new outcome; None when no such fix is in the history any more (older than
            ``history_duration``, or the history was cleared).
        """
        t = self._check_time(t)
        z = np.asarray(position, dtype=float)
        for i, e in enumerate(self._events):
            if e.kind == "fix" and e.t == t and e.result is not None \
                    and e.result.reason == "unconfirmed" \
                    and np.array_equal(e.data[0], z, equal_nan=True):
                e.data = (e.data[0], e.data[1], True)
                self._replay_from(i)
                return e.result
        return None

    def _count(self, kind: str, res: UpdateResult, old: UpdateResult | None = None):
        if old is not None:
            self._counts[f"{kind}_{old.reason}"] -= 1
        self._counts[f"{kind}_{res.reason}"] += 1
        return res

    def _build(self, kind: str, data: tuple):
        """Validated measurement: (z (k,), H (k, DIM_X), R (k, k), gate sigmas) or a reason."""
        cfg = self.config
        if kind == "depth":
            z, sigma = data
            if not (math.isfinite(z) and math.isfinite(sigma)):
                return "nonfinite"
            if sigma <= 0:
                return "non_psd"
            s = max(sigma, cfg.min_depth_sigma)
            H = np.zeros((1, DIM_X))
            H[0, State.Z] = H[0, State.VERTICAL_OFFSET] = 1.0
            return np.array([z]), H, np.array([[s * s]]), cfg.depth_gate_sigmas
        z, C = data[0], data[1]
        keep = np.isfinite(z) & np.isfinite(np.diag(C))
        if not np.any(keep):
            return "nonfinite"
        idx = np.flatnonzero(keep)
        C = C[np.ix_(idx, idx)]
        if not np.all(np.isfinite(C)):
            return "nonfinite"
        C = 0.5 * (C + C.T)
        w, V = np.linalg.eigh(C)
        if w[0] < -cfg.psd_tolerance * max(abs(w[-1]), cfg.min_fix_variance) or w[-1] <= 0:
            return "non_psd"
        R = (V * np.clip(w, cfg.min_fix_variance, cfg.max_fix_variance)) @ V.T
        R = 0.5 * (R + R.T)
        if cfg.decouple_fix_vertical and len(idx) == 3:
            # x-y and z as two measurements with the block-diagonal bound of the 3x3
            w_z = cfg.fix_vertical_share
            R[:2, :2] /= 1.0 - w_z
            R[2, 2] /= w_z
            R[:2, 2] = R[2, :2] = 0.0
        H = np.zeros((len(idx), DIM_X))
        H[np.arange(len(idx)), idx] = 1.0
        return z[idx], H, R, cfg.fix_gate_sigmas

    def _gate(self, sigmas: float, k: int) -> float:
        key = (sigmas, k)
        if key not in self._gates:
            self._gates[key] = gate_threshold(sigmas, k, self.config.gate_mode)
        return self._gates[key]

    def _nis(self, z: np.ndarray, H: np.ndarray, R: np.ndarray) -> float:
        """y^T S^-1 y of a measurement at the current state (NaN when S is not PD)."""
        y = z - H @ self._kf.x
        S = H @ self._kf.P @ H.T + R
        try:
            L = np.linalg.cholesky(0.5 * (S + S.T))
        except np.linalg.LinAlgError:
            return math.nan
        w = np.linalg.solve(L, y)
        return float(w @ w)

    def _verdict(self, nis: float, k: int, outer: float, confirmed: bool) -> str:
        """"pass", "band" (between the confirmation gate and the outer gate) or "fail"."""
        if nis > self._gate(outer, k):
            return "fail"
        if confirmed or nis <= self._gate(min(self.config.confirm_gate_sigmas, outer), k):
            return "pass"
        return "band"

    def _apply_measurement(self, ev: _Event) -> UpdateResult:
        built = self._build(ev.kind, ev.data)
        if isinstance(built, str):
            return UpdateResult(False, built)
        if not self._propagate_to(ev.t):
            return UpdateResult(False, "numerical")
        z, H, R, sigmas = built
        k = len(z)
        nis = self._nis(z, H, R)
        thr = self._gate(sigmas, k)
        if not math.isfinite(nis):
            return UpdateResult(False, "numerical", dim=k, threshold=thr)
        res = (math.sqrt(nis), nis, k, thr)
        if ev.kind == "depth":
            verdict = "pass" if nis <= thr else "fail"
        else:
            verdict = self._verdict(nis, k, sigmas, ev.data[2])
        reason = "accepted"
        if verdict == "band":
            return UpdateResult(False, "unconfirmed", *res)
        if verdict == "fail":
            rows = np.flatnonzero(H[:, State.X] + H[:, State.Y])
            if not (ev.kind == "fix" and self.config.horizontal_gate and k == 3
                    and len(rows) == 2):
                return UpdateResult(False, "gate", *res)
            z, H, R = z[rows], H[rows], R[np.ix_(rows, rows)]
            nis_h = self._nis(z, H, R)
            verdict = (self._verdict(nis_h, 2, sigmas, ev.data[2]) if math.isfinite(nis_h)
                       else "fail")
            if verdict != "pass":
                return UpdateResult(False, "gate" if verdict == "fail" else "unconfirmed",
                                    *res)
            reason = "horizontal_only"
        if not self._kf.update(z, H, R):
            return UpdateResult(False, "numerical", *res)
        return UpdateResult(True, reason, *res)

    # ---------------------------------------------------------------- history

    def _snapshot(self) -> tuple:
        return (self._t, self._kf.x.copy(), self._kf.P.copy(), self._u.copy(), self._t_ins)

    def _restore(self, snap: tuple) -> None:
        self._t, x, P, u, self._t_ins = snap
        self._kf.set(x, P)
        self._u = u.copy()

    def _apply(self, ev: _Event) -> None:
        """Apply one event at the current snapshot (no history bookkeeping)."""
        if ev.kind == "ins":
            if not self._propagate_to(ev.t):
                self._counts["numerical"] += 1
            (self._u,) = ev.data
            self._u = self._u.copy()
            self._t_ins = ev.t
            self._t = max(self._t, ev.t)
        else:
            res = self._apply_measurement(ev)
            self._count(ev.kind, res, ev.result)
            ev.result = res
        ev.snap = self._snapshot()

    def _insert(self, ev: _Event) -> None:
        """Insert an event in time order, replaying the later events when needed."""
        times = [e.t for e in self._events]
        i = bisect.bisect_right(times, ev.t)
        if i < len(self._events):
            self._events.insert(i, ev)
            self._replay_from(i)
        else:
            self._apply(ev)
            self._events.append(ev)
            self._trim()

    def _replay_from(self, i: int) -> None:
        """Restore the snapshot before event ``i`` and apply the events from ``i`` on."""
        self._counts["replays"] += 1
        self._restore(self._events[i - 1].snap if i > 0 else self._base)
        for e in self._events[i:]:
            self._apply(e)
        self._trim()

    def _trim(self) -> None:
        horizon = self._t - self.config.history_duration
        n = 0
        while n < len(self._events) - 1 and self._events[n + 1].t < horizon:
            n += 1
        if n:
            self._base = self._events[n - 1].snap
            del self._events[:n]

    @staticmethod
    def _check_time(t) -> float:
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise ValueError(f"t must be a float (seconds), got {t!r}") from None
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        return t

    # ---------------------------------------------------------------- outputs

    @property
    def time(self) -> float:
        """Time the state refers to, s."""
        return self._t

    @property
    def x(self) -> np.ndarray:
        """State vector (DIM_X,) in :class:`State` order (copy)."""
        return self._kf.x.copy()

    @property
    def P(self) -> np.ndarray:
        """State covariance (DIM_X, DIM_X) (copy)."""
        return self._kf.P.copy()

    @property
    def position(self) -> np.ndarray:
        """Position of base_link, map frame, m (3,)."""
        return self._kf.x[_POS].copy()

    @property
    def position_covariance(self) -> np.ndarray:
        """Position covariance, m^2 (3, 3)."""
        return self._kf.P[_POS, _POS].copy()

    @property
    def heading_bias(self) -> float:
        """Estimated INS heading bias (INS yaw minus true yaw), rad."""
        return float(self._kf.x[State.HEADING_BIAS])

    @property
    def velocity_scale(self) -> float:
        """Estimated velocity scale error (measured / true speed - 1)."""
        return float(self._kf.x[State.VEL_SCALE])

    @property
    def heave(self) -> float:
        """Estimated vertical velocity missing from the INS twist, m/s."""
        return float(self._kf.x[State.HEAVE])

    @property
    def vertical_offset(self) -> float:
        """Estimated depth-datum minus map-datum offset, m (a depth reads Z + offset)."""
        return float(self._kf.x[State.VERTICAL_OFFSET])

    @property
    def velocity(self) -> np.ndarray:
        """Corrected map-frame velocity from the held INS input and the heave, m/s (3,)."""
        v = _true_velocity(self._kf.x, self._u)
        v[2] += self._kf.x[State.HEAVE]
        return v

    @property
    def held_input(self) -> np.ndarray:
        """Held INS velocity R(q) v_body of the last INS sample, map frame, m/s (3,) (copy)."""
        return self._u.copy()

    @property
    def ins_time(self) -> float:
        """Stamp of the last INS sample accepted, s (-inf before the first one)."""
        return self._t_ins

    @property
    def counts(self) -> dict[str, int]:
        """Counters: ``fix_accepted``, ``fix_<reason>``, ``depth_*``, ``ins_samples``,
        ``ins_out_of_order``, ``ins_invalid``, ``ins_gaps``, ``time_jumps``,
        ``clock_rebases``, ``replays``."""
        return {k: v for k, v in self._counts.items() if v}

    def corrected_attitude(self, attitude_q) -> np.ndarray:
        """INS attitude with the heading bias removed: Rz(-b) R_ins, quaternion (x, y, z, w)."""
        q = np.asarray(attitude_q, dtype=float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-6:
            raise ValueError(f"attitude_q must be a finite non-zero (4,) array, got {q}")
        q = q / np.linalg.norm(q)
        h = -0.5 * self.heading_bias
        return quat_multiply([0.0, 0.0, math.sin(h), math.cos(h)], q)

    def pose_covariance(self, attitude_covariance=None, *, P=None) -> np.ndarray:
        """6x6 pose covariance (x, y, z, rot x, rot y, rot z) as geometry_msgs lays it out.

        Parameters
        ----------
        attitude_covariance : (3, 3) array_like, optional
            INS attitude covariance (rad^2, rotations about map x, y, z).  The heading-bias
            variance is added to the yaw term and its cross-covariance with the position
            placed in the off-diagonal blocks (the published attitude is
            :meth:`corrected_attitude`, yaw = yaw_ins - b).  Default zeros.
        P : (DIM_X, DIM_X) array_like, optional
            State covariance to use instead of the filter's (e.g. from :meth:`peek`).

        Returns
        -------
        (6, 6) ndarray, symmetric PSD (row-major flatten gives the ROS message array).
        """
        A = np.zeros((3, 3)) if attitude_covariance is None else np.asarray(
            attitude_covariance, dtype=float)
        if A.shape != (3, 3) or not np.all(np.isfinite(A)):
            raise ValueError(f"attitude_covariance must be a finite (3, 3) array, got {A.shape}")
        P = self._kf.P if P is None else np.asarray(P, dtype=float)
        if P.shape != (DIM_X, DIM_X):
            raise ValueError(f"P must have shape ({DIM_X}, {DIM_X}), got {P.shape}")
        out = np.zeros((6, 6))
        out[:3, :3] = P[_POS, _POS]
        out[3:, 3:] = 0.5 * (A + A.T)
        out[5, 5] += P[State.HEADING_BIAS, State.HEADING_BIAS]
        out[:3, 5] = -P[_POS, State.HEADING_BIAS]
        out[5, :3] = out[:3, 5]
        return out
