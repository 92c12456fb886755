"""Integrity of the terrain-relative EKF: fix agreement, re-initialisation, health, clock steps.

The pieces :class:`bathy_fix.core.ekf_runner.EkfRunner` combines around
:class:`bathy_fix.core.ekf.TrnEkf`.  Pure: no ROS, no logging, float seconds.

INS-relative motion (:class:`Odometer`)
---------------------------------------
Two fixes taken seconds apart can only be compared after removing the motion between their
stamps.  The odometer accumulates the INS's own dead-reckoned displacement, sample by sample:
the difference of consecutive INS positions when both are finite (the INS integrates at its
own rate, also across gaps and clock steps), else the held map-frame INS velocity times the
interval.  :meth:`Odometer.at` interpolates it at a fix stamp.  Its error over a displacement
``D`` taking ``dt`` s (:func:`motion_covariance`) is modelled as the velocity white noise of
the filter plus a heading / scale error of the dead reckoning (the filter's initial 1-sigmas:
the comparison must hold when the filter itself is wrong) along the displacement; vertically,
the depth sensor's noise at both ends when the INS z is measured, else the heave the twist
may be missing (``heave_sigma * dt``).

Agreement (:func:`agree`) and re-initialisation (:func:`combine`)
---------------------------------------------------------------
Fixes ``i``, ``j`` agree when the NIS of ``(p_i + M_ij) - p_j`` -- ``M_ij`` the odometer's
displacement from ``t_i`` to ``t_j`` -- with covariance ``C_i + C_j + Q_ij``
(:func:`motion_covariance`) is inside the fix gate.  A set of fixes agrees when every pair
does.  :func:`combine` projects each fix to the newest stamp and takes the information-weighted
mean, covariance ``(sum (C_i + Q_iN)^-1)^-1``: what a filter re-initialised to them knows.

Health (:class:`HealthMonitor`)
-------------------------------
A window of the last ``window`` fixes that reached the gate, each with its NIS per dimension
and whether the filter took it.  The rule, first match wins:

1. ``lost``: the last ``lost_after`` fixes in a row failed the gate (the filter's estimate and
   covariance exclude what the estimator keeps saying);
2. ``degraded``: a clock step since the last accepted fix; or, with at least
   ``_MIN_JUDGED`` fixes judged in the window, more than ``rejected_fraction`` of them
   rejected (3-D test failed: outside the gate or x, y only), or their median NIS per
   dimension above ``nis_per_dim`` (consistent: chi2_k / k has median 0.79 for k = 3; 3 means
   the covariance is about 2x too small in sigma);
3. ``ok`` otherwise (also with no fixes at all: no evidence against the filter).
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple, Sequence

import numpy as np

__all__ = ["FixRecord", "HealthMonitor", "Odometer", "agree", "combine",
           "motion_covariance", "HEALTH_STATES"]

#: The health states, best first.
HEALTH_STATES = ("ok", "degraded", "lost")

#: Fewest judged fixes in the window before the fraction / NIS rules may say "degraded".
_MIN_JUDGED = 4


class FixRecord(NamedTuple):
    """A fix kept for comparison with later ones.

    Attributes
    ----------
    t : float
        Stamp, s.
    position : (3,) ndarray
        Map frame, m (finite).
    covariance : (3, 3) ndarray
        m^2, eigenvalues floored as the filter floors them.
    odometer : (3,) ndarray
        :meth:`Odometer.at` ``t``, m.
    z_variance : float
        Variance of the INS z at ``t`` when measured (m^2), else NaN.
    """

    t: float
    position: np.ndarray
    covariance: np.ndarray
    odometer: np.ndarray
    z_variance: float


class Odometer:
    """The INS's dead-reckoned displacement, accumulated sample by sample (module docstring).

    Parameters
    ----------
    span : float
        Seconds of history kept (s, > 0).
    """

    def __init__(self, span: float) -> None:
        self.span = float(span)
        self._t: deque[float] = deque()
        self._p: deque[np.ndarray] = deque()
        self._zvar: deque[float] = deque()
        self._last_pos: np.ndarray | None = None
        self._last_u = np.zeros(3)

    def clear(self) -> None:
        """Forget everything (a clock discontinuity: stamps before it are meaningless)."""
        self._t.clear()
        self._p.clear()
        self._zvar.clear()
        self._last_pos = None

    def add(self, t: float, position, velocity_map, z_variance: float = math.nan) -> None:
        """Record an INS sample at ``t`` (after the previous one).

        Parameters
        ----------
        t : float
            Stamp, s.
        position : (3,) array_like or None
            INS position, map frame, m (None or non-finite: use the held velocity).
        velocity_map : (3,) array_like
            INS velocity in the map frame, m/s, held until the next sample.
        z_variance : float
            Variance of the INS z when it is measured (depth aided), m^2; NaN otherwise.
        """
        pos = None if position is None else np.asarray(position, dtype=float)
        if pos is not None and not np.all(np.isfinite(pos)):
            pos = None
        if not self._t:
            p = np.zeros(3)
        elif pos is not None and self._last_pos is not None:
            p = self._p[-1] + (pos - self._last_pos)
        else:
            p = self._p[-1] + (t - self._t[-1]) * self._last_u
        self._t.append(float(t))
        self._p.append(p)
        self._zvar.append(float(z_variance))
        self._last_pos = pos
        self._last_u = np.asarray(velocity_map, dtype=float).copy()
        while len(self._t) > 2 and self._t[1] < t - self.span:
            self._t.popleft()
            self._p.popleft()
            self._zvar.popleft()

    def at(self, t: float) -> tuple[np.ndarray, float] | None:
        """Displacement (3,) m and the INS z variance at ``t`` (None before the first sample
        kept); after the last sample, extrapolated with the held velocity."""
        if not self._t or t < self._t[0] - 1e-9:
            return None
        ts = self._t
        if t >= ts[-1]:
            return self._p[-1] + (t - ts[-1]) * self._last_u, self._zvar[-1]
        i = int(np.searchsorted(np.fromiter(ts, float, len(ts)), t, side="right"))
        t0, t1 = ts[i - 1], ts[i]
        f = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
        return self._p[i - 1] + f * (self._p[i] - self._p[i - 1]), self._zvar[i - 1]

    def __len__(self) -> int:
        return len(self._t)


def motion_covariance(displacement, dt: float, *, velocity_noise_density: float,
                      vertical_velocity_noise_density: float, relative_sigma: float,
                      heave_sigma: float, z_variances: tuple[float, float]) -> np.ndarray:
    """Covariance (3, 3) m^2 of an odometer displacement (module docstring).

    Parameters
    ----------
    displacement : (3,) array_like
        m, map frame.
    dt : float
        Time it took, s (sign ignored).
    velocity_noise_density, vertical_velocity_noise_density : float
        m/sqrt(s), as in :class:`bathy_fix.core.ekf.EkfConfig`.
    relative_sigma : float
        Dead-reckoning error per metre travelled (heading and scale), dimensionless.
    heave_sigma : float
        Vertical velocity the twist may be missing, m/s.
    z_variances : (float, float)
        INS z variances at both ends (NaN: z not measured there).
    """
    d = np.asarray(displacement, dtype=float)
    dt = abs(float(dt))
    h = velocity_noise_density ** 2 * dt + float(d[0] ** 2 + d[1] ** 2) * relative_sigma ** 2
    v = vertical_velocity_noise_density ** 2 * dt
    za, zb = z_variances
    if math.isfinite(za) and math.isfinite(zb):
        v += za + zb
    else:
        v += (heave_sigma * dt) ** 2
    return np.diag([h, h, v])


def _nis(r: np.ndarray, S: np.ndarray) -> float:
    try:
        L = np.linalg.cholesky(0.5 * (S + S.T))
    except np.linalg.LinAlgError:
        return math.inf
    w = np.linalg.solve(L, r)
    return float(w @ w)


def agree(records: Sequence[FixRecord], threshold: float, motion) -> bool:
    """True when every pair of ``records`` agrees (module docstring).

    Parameters
    ----------
    records : sequence of FixRecord
    threshold : float
        NIS threshold of the pairwise test (3 dof).
    motion : callable (FixRecord a, FixRecord b) -> (3, 3) ndarray
        Covariance of the odometer displacement from a to b.
    """
    for i, a in enumerate(records):
        for b in records[i + 1:]:
            r = (a.position + (b.odometer - a.odometer)) - b.position
            S = a.covariance + b.covariance + motion(a, b)
            if not _nis(r, S) <= threshold:
                return False
    return True


def combine(records: Sequence[FixRecord], motion) -> tuple[float, np.ndarray, np.ndarray]:
    """The fixes projected to the newest stamp and fused: ``(t, position (3,), cov (3, 3))``.

    Parameters
    ----------
    records : sequence of FixRecord (non-empty)
    motion : callable, as for :func:`agree`
    """
    last = max(records, key=lambda r: r.t)
    info = np.zeros((3, 3))
    eta = np.zeros(3)
    for r in records:
        p = r.position + (last.odometer - r.odometer)
        W = np.linalg.inv(r.covariance + (motion(r, last) if r is not last else 0.0))
        info += W
        eta += W @ p
    cov = np.linalg.inv(info)
    cov = 0.5 * (cov + cov.T)
    return last.t, cov @ eta, cov


class HealthMonitor:
    """Windowed NIS monitor of the fixes (module docstring for the rule).

    Parameters
    ----------
    window : int
        Fixes kept (>= 1).
    lost_after : int
        Consecutive gate failures that make the filter ``lost`` (>= 1).
    rejected_fraction : float
        Above this fraction of rejected fixes in the window: ``degraded``.
    nis_per_dim : float
        Above this median NIS per dimension in the window: ``degraded``.
    """

    def __init__(self, window: int, lost_after: int, rejected_fraction: float,
                 nis_per_dim: float) -> None:
        self.lost_after = int(lost_after)
        self.rejected_fraction = float(rejected_fraction)
        self.nis_per_dim = float(nis_per_dim)
        self._window: deque[list] = deque(maxlen=int(window))
        self.streak = 0                  # consecutive gate failures
        self.note: str | None = None     # a clock step not yet followed by an accepted fix

    def reset(self) -> None:
        """Forget the window (the state it judged was replaced)."""
        self._window.clear()
        self.streak = 0
        self.note = None

    def add(self, nis: float, dim: int, outcome: str) -> list:
        """Record a fix that reached the gate.

        Parameters
        ----------
        nis : float
            Its NIS (``dim`` components).
        dim : int
        outcome : {"accepted", "rejected", "pending", "gate"}
            ``"gate"`` is a rejection by the outer gate (counts towards ``lost``);
            ``"rejected"`` another failed 3-D test (x, y only); ``"pending"`` waits for a
            confirmation (not judged until :meth:`resolve`).

        Returns
        -------
        list
            The window entry (pass it to :meth:`resolve`).
        """
        entry = [nis / max(dim, 1), "rejected" if outcome == "gate" else outcome]
        self._window.append(entry)
        if outcome == "gate":
            self.streak += 1
        elif outcome == "accepted":
            self.streak = 0
            self.note = None
        return entry

    @staticmethod
    def resolve(entry: list, accepted: bool) -> None:
        """Settle a pending entry (its fix was confirmed and fused, or dropped)."""
        entry[1] = "accepted" if accepted else "rejected"

    def state(self) -> tuple[str, str]:
        """``(health, reason)``: one of :data:`HEALTH_STATES` and why."""
        if self.streak >= self.lost_after:
            return "lost", f"{self.streak} fixes in a row outside the gate"
        if self.note:
            return "degraded", self.note
        judged = [e for e in self._window if e[1] != "pending"]
        if len(judged) >= _MIN_JUDGED:
            frac = sum(e[1] == "rejected" for e in judged) / len(judged)
            if frac > self.rejected_fraction:
                return "degraded", (f"{frac:.0%} of the last {len(judged)} fixes failed the "
                                    "3-D gate")
            med = float(np.median([e[0] for e in judged]))
            if med > self.nis_per_dim:
                return "degraded", (f"median NIS per dimension {med:.1f} over the last "
                                    f"{len(judged)} fixes (covariance too small)")
        return "ok", "fixes consistent with the filter" if judged else "no fixes judged yet"

    def stats(self) -> dict:
        """``window_n``, ``window_rejected_fraction``, ``window_nis_per_dim_median``."""
        judged = [e for e in self._window if e[1] != "pending"]
        if not judged:
            return dict(window_n=0, window_rejected_fraction=None,
                        window_nis_per_dim_median=None)
        return dict(window_n=len(judged),
                    window_rejected_fraction=sum(e[1] == "rejected" for e in judged)
                    / len(judged),
                    window_nis_per_dim_median=float(np.median([e[0] for e in judged])))
