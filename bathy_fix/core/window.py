"""Window fixes: the position at a window's last ping from the rays of all its pings.

One ping sees a 30-60 m patch; over gentle relief, or with the four beams of a DVL, that
is not enough.  The rays of N pings, placed along the track by the INS's short-term
relative motion, are one larger measurement of the same (x, y, z) (design §3.9):

* every earlier ping's rays leave from the vehicle position at the *last* ping plus that
  ping's lever arms plus the INS displacement ``p_ins(t_k) - p_ins(t_N)``, so the window is
  one stacked :class:`~bathy_fix.core.estimator.Ping` at the last ping and
  :func:`~bathy_fix.core.estimator.estimate_fix` (search, refinement, judgement and
  statuses) runs on it unchanged;
* the displacement is uncertain (:class:`MotionModel`): in the likelihood each earlier ray's
  variance grows by ``g_i^T S_k g_i`` (``g_i`` its range gradient, ``S_k`` the covariance of
  ping k's displacement error), and the fix's covariance is that of this fit with the
  errors' full correlation (:func:`~bathy_fix.core.estimator.window_covariance`, above the
  correlated bound :func:`~bathy_fix.core.estimator.crlb_correlated`): the rays of one ping
  share one displacement error, and the errors of different pings are correlated because
  they accumulate along the track.

::

    w = stack_window(bmap, [WindowPing(ping, ins_position), ...], MotionModel(), prior)
    fix = estimate_window_fix(bmap, w, prior, prior_cov, FixConfig())

A window of one ping is that ping: :func:`estimate_window_fix` returns exactly
``estimate_fix`` of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from .bathymetry import BathymetryMap
from .estimator import UNOBSERVABLE_SIGMA, Fix, FixConfig, Ping, estimate_fix, window_covariance

__all__ = ["RANDOM_WALK_GROUPS", "MotionModel", "Window", "WindowPing", "estimate_window_fix",
           "independent_sigmas", "motion_mixing", "predicted_window_bound", "stack_window"]

#: The random walk's segments between a window's pings are merged into at most this many
#: groups (:func:`motion_mixing`).
RANDOM_WALK_GROUPS = 8


@dataclass(frozen=True)
class MotionModel:
    """The error of the INS's relative motion from a window ping to the window's last one.

    Three independent parts, each with its own cause (``d_k = p_ins(t_k) - p_ins(t_N)``
    horizontal, ``tau_k = t_N - t_k``):

    * **systematic**: a velocity scale error s and a yaw misalignment a of the dead-reckoned
      velocity, constant over a window, each ~ N(0, ``drift_fraction^2``):
      ``e_k = s d_k + a J d_k`` (J the 90 deg rotation), so its 1-sigma per axis is
      ``drift_fraction * |d_k|`` (the "% of distance travelled" of an INS specification) and
      it is fully correlated along the window;
    * **random walk**: white velocity noise integrated, variance ``random_walk^2 tau`` per
      horizontal axis, the pings' errors sharing the segments they have in common (at most
      :data:`RANDOM_WALK_GROUPS` groups of consecutive segments, each counted in full for
      the pings within it: a little conservative, and the bound's cost stays flat);
    * **vertical**: each ping's INS z (a pressure depth) has its own noise ``z_sigma``, so
      the vertical displacement error is ``n_k - n_N``: ``n_N`` shared by the window,
      ``n_k`` ping k's own (:func:`independent_sigmas`).

    Attributes
    ----------
    drift_fraction : 1-sigma of the scale and of the misalignment (fraction, rad)
    random_walk : horizontal position random walk (m / sqrt(s))
    z_sigma : 1-sigma of one INS z sample (m)
    """

    drift_fraction: float = 0.01
    random_walk: float = 0.01
    z_sigma: float = 0.05

    def __post_init__(self) -> None:
        for name in ("drift_fraction", "random_walk", "z_sigma"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"MotionModel.{name} must be finite and >= 0, got {v!r}")


@dataclass(frozen=True)
class WindowPing:
    """One ping of a window.

    Attributes
    ----------
    ping : Ping, its rays relative to the vehicle position at its own stamp (map frame)
    ins_position : (3,) ndarray, the INS position at its stamp, map frame (m): only
        differences between the window's pings are used
    """

    ping: Ping
    ins_position: np.ndarray

    def __post_init__(self) -> None:
        p = np.asarray(self.ins_position, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"WindowPing.ins_position must be a finite (3,) vector, got "
                             f"{self.ins_position!r}")
        if not isinstance(self.ping, Ping):
            raise ValueError(f"WindowPing.ping must be a Ping, got {type(self.ping).__name__}")
        object.__setattr__(self, "ins_position", p)


@dataclass(frozen=True)
class Window:
    """A window stacked into one ping at its last ping (:func:`stack_window`).

    Attributes
    ----------
    ping : Ping, every ray of the window relative to the vehicle at the last ping, with the
        motion's variance added to the earlier pings' sigmas (what the estimator fits)
    measured : Ping, the same rays with the measurement's sigmas alone (the bound's D)
    group : (B,) int ndarray, the window ping (0 .. K-1, oldest first) of every ray
    mixing : (K, 3, r) ndarray, displacement error of each ping per unit error source (m;
        :func:`motion_mixing`)
    independent : (K, 3) ndarray, 1-sigma per axis of each ping's own error (m;
        :func:`independent_sigmas`)
    stamps : (K,) ndarray, the pings' stamps (s)
    displacements : (K, 3) ndarray, ``p_ins(t_k) - p_ins(t_N)``, map frame (m)
    """

    ping: Ping
    measured: Ping
    group: np.ndarray
    mixing: np.ndarray
    independent: np.ndarray
    stamps: np.ndarray
    displacements: np.ndarray

    @property
    def n_pings(self) -> int:
        return int(self.stamps.size)

    @property
    def span(self) -> float:
        """Time from the first ping to the last (s)."""
        return float(self.stamps[-1] - self.stamps[0])

    def motion_covariance(self) -> np.ndarray:
        """(K, 3, 3) covariance of each ping's displacement error (m^2)."""
        S = np.einsum("kir,kjr->kij", self.mixing, self.mixing)
        return S + np.einsum("ki,ij->kij", self.independent**2, np.eye(3))

    def motion_sigma(self) -> np.ndarray:
        """(K,) horizontal 1-sigma (largest eigenvalue, m) of each ping's displacement error."""
        S = self.motion_covariance()[:, :2, :2]
        return np.sqrt(np.maximum(np.linalg.eigvalsh(S)[:, -1], 0.0))


def motion_mixing(stamps, displacements, model: MotionModel) -> np.ndarray:
    """(K, 3, r) displacement errors per unit error source (design §3.9, :class:`MotionModel`):
    the errors the window's pings share.

    Parameters
    ----------
    stamps : (K,) ping stamps (s), ascending; the last is the window's reference
    displacements : (K, 3) INS displacements ``p_ins(t_k) - p_ins(t_N)``, map frame (m)
    model : MotionModel

    Returns
    -------
    (K, 3, r) with ``r = 2 + 2 G + 1``: two systematic columns, two random-walk columns per
    group of segments (``G = min(K - 1, RANDOM_WALK_GROUPS)``), one for the last ping's z
    noise.  The last ping's rows are zero: its displacement is zero by definition.  Each
    ping's own z noise is :func:`independent_sigmas`.
    """
    t = np.asarray(stamps, dtype=float).reshape(-1)
    d = np.asarray(displacements, dtype=float)
    K = t.size
    if d.shape != (K, 3):
        raise ValueError(f"displacements must have shape ({K}, 3), got {d.shape}")
    if K and np.any(np.diff(t) <= 0):
        raise ValueError("stamps must be strictly ascending")
    G = min(max(K - 1, 0), RANDOM_WALK_GROUPS)
    L = np.zeros((K, 3, 3 + 2 * G))
    f = model.drift_fraction
    L[:, 0, 0], L[:, 1, 0] = f * d[:, 0], f * d[:, 1]        # scale: e = s d
    L[:, 0, 1], L[:, 1, 1] = -f * d[:, 1], f * d[:, 0]       # misalignment: e = a J d
    # group j: segments a .. b-1 (segment s joins pings s and s + 1; ping k's error holds
    # the segments s >= k), counted in full for every ping before its end
    bounds = np.linspace(0, K - 1, G + 1).round().astype(int)
    for j in range(G):
        a, b = bounds[j], bounds[j + 1]
        sd = model.random_walk * math.sqrt(t[b] - t[a])
        L[:b, 0, 2 + 2 * j] = sd
        L[:b, 1, 3 + 2 * j] = sd
    if K > 1:
        L[:-1, 2, -1] = -model.z_sigma                        # the last ping's z noise
    L[-1] = 0.0
    return L


def independent_sigmas(n_pings: int, model: MotionModel) -> np.ndarray:
    """(K, 3) 1-sigma per axis (m) of each ping's own displacement error: the z noise of its
    INS sample (``z_sigma``; 0 for the last ping, the window's reference)."""
    out = np.zeros((n_pings, 3))
    out[:-1, 2] = model.z_sigma
    return out


def _gradients(bmap: BathymetryMap, ping: Ping, position: np.ndarray,
               cfg: FixConfig) -> np.ndarray:
    """(B, 3) range gradients at ``position`` (map frame; NaN rows: no usable hit)."""
    h = bmap.raycast(position[None, :] + ping.offsets, ping.directions, max_range=cfg.max_range)
    g = np.array(h.jacobian, dtype=float)
    bad = ~(np.isfinite(h.t) & (h.cos_incidence >= cfg.min_cos_incidence))
    g[bad] = np.nan
    return g


def stack_window(bmap: BathymetryMap, pings: Sequence[WindowPing], model: MotionModel,
                 position, config: FixConfig = FixConfig()) -> Window:
    """Stack a window's pings (oldest first) into one ping at the last one.

    Parameters
    ----------
    bmap : BathymetryMap
    pings : sequence of WindowPing, stamps strictly ascending (``Ping.stamp``)
    model : MotionModel of the displacement errors
    position : (3,) map-frame position (m) at the last ping where the range gradients of the
        likelihood's variance inflation are taken (the prior)
    config : FixConfig (``max_range``, ``min_cos_incidence``)

    Returns
    -------
    Window.  Rays of earlier pings get the sigma ``sqrt(sigma_i^2 + g_i^T S_k g_i)`` at their
    measured range (a fixed sigma: ``range_cv`` 0), with ``g_i`` from a cast at ``position``;
    a ray without a usable hit there takes ``lambda_max(S_k)`` times the mean ``|g|^2`` of
    the window's hits (1 when none).  The depth measurement is the last ping's.
    """
    if not pings:
        raise ValueError("a window needs at least one ping")
    p0 = np.asarray(position, dtype=float).reshape(-1)
    if p0.shape != (3,) or not np.all(np.isfinite(p0)):
        raise ValueError(f"position must be a finite (3,) vector, got {position!r}")
    last = pings[-1]
    if len(pings) == 1:
        g0 = np.zeros(last.ping.n_rays, dtype=int)
        return Window(last.ping, last.ping, g0, np.zeros((1, 3, 0)), np.zeros((1, 3)),
                      np.array([last.ping.stamp]), np.zeros((1, 3)))
    stamps = np.array([w.ping.stamp for w in pings], dtype=float)
    disp = np.array([w.ins_position - last.ins_position for w in pings])
    L = motion_mixing(stamps, disp, model)
    ind = independent_sigmas(len(pings), model)
    group = np.concatenate([np.full(w.ping.n_rays, k) for k, w in enumerate(pings)])
    measured = _stacked(pings, disp)
    grads = _gradients(bmap, measured, p0, config)
    S = (np.einsum("kir,kjr->kij", L, L)
         + np.einsum("ki,ij->kij", ind**2, np.eye(3)))[group]         # (B, 3, 3)
    hit = np.all(np.isfinite(grads), axis=1)
    var = np.zeros(group.size)
    var[hit] = np.einsum("bi,bij,bj->b", grads[hit], S[hit], grads[hit])
    g2 = float(np.mean(np.sum(grads[hit] ** 2, axis=1))) if hit.any() else 1.0
    var[~hit] = np.linalg.eigvalsh(S[~hit])[:, -1] * g2 if (~hit).any() else 0.0
    widened = var > 0
    cv = measured.range_cv.copy()
    smin = measured.range_sigma_min.copy()
    sig = np.sqrt(measured.sigmas**2 + var)
    cv[widened], smin[widened] = 0.0, sig[widened]
    ping = replace(measured, sigmas=sig, range_cv=cv, range_sigma_min=smin)
    return Window(ping, measured, group, L, ind, stamps, disp)


def _stacked(pings: Sequence[WindowPing], disp: np.ndarray) -> Ping:
    """The window's rays in one Ping relative to the vehicle at the last ping (measurement
    sigmas; every ping's noise model, a fixed sigma where a ping has none)."""
    parts = [w.ping for w in pings]
    cv = [p.range_cv if p.range_cv is not None else np.zeros(p.n_rays) for p in parts]
    smin = [p.range_sigma_min if p.range_sigma_min is not None else p.sigmas for p in parts]
    last = parts[-1]
    return Ping(offsets=np.vstack([p.offsets + d for p, d in zip(parts, disp)]),
                directions=np.vstack([p.directions for p in parts]),
                ranges=np.concatenate([p.ranges for p in parts]),
                sigmas=np.concatenate([p.sigmas for p in parts]),
                kinds=np.concatenate([p.kinds for p in parts]), z=last.z,
                z_sigma=last.z_sigma, stamp=last.stamp, range_cv=np.concatenate(cv),
                range_sigma_min=np.concatenate(smin))


def estimate_window_fix(bmap: BathymetryMap, window: Window, prior_position,
                        prior_covariance=None, config: FixConfig = FixConfig()) -> Fix:
    """Maximum-likelihood position at a window's last ping, with the correlated bound.

    :func:`~bathy_fix.core.estimator.estimate_fix` of ``window.ping`` (its search, judgement
    and statuses), then, for a window of more than one ping, the covariance replaced by that
    of this fit over the rays it used with the displacement errors' full correlation
    (:func:`~bathy_fix.core.estimator.window_covariance`, at least the correlated bound
    :func:`~bathy_fix.core.estimator.crlb_correlated`; times ``laplace_covariance_scale``
    for Laplace noise).  An ok fix whose correlated horizontal
    1-sigma exceeds ``config.max_horizontal_sigma`` becomes ``unobservable``, as a ping's
    would.  A window of one ping returns ``estimate_fix`` of that ping unchanged.
    """
    fix = estimate_fix(bmap, window.ping, prior_position, prior_covariance, config)
    if window.n_pings == 1 or fix.used.size != window.ping.n_rays or not fix.used.any():
        return fix
    if not np.all(np.isfinite(fix.position)):
        return fix
    cov = window_covariance(bmap, window.ping, window.measured, fix.position, window.mixing,
                            window.group, config.noise,
                            min_cos_incidence=config.min_cos_incidence,
                            max_range=config.max_range, rays=fix.used,
                            map_sigma=config.map_sigma, independent=window.independent)
    if config.noise == "laplace":
        cov = cov * config.laplace_covariance_scale
    fix.covariance = cov
    sig_h = math.sqrt(max(float(np.linalg.eigvalsh(cov[:2, :2])[-1]), 0.0))
    if fix.ok and sig_h > config.max_horizontal_sigma:
        fix.ok, fix.status = False, "unobservable"
        fix.message = (f"window covariance (INS motion correlated) horizontal 1-sigma "
                       f"{sig_h:.1f} m "
                       f"exceeds max_horizontal_sigma {config.max_horizontal_sigma} m")
    elif fix.ok:
        fix.message = (f"{fix.message}; window covariance with the INS motion correlated: "
                       f"{sig_h:.2f} m")
    return fix


def predicted_window_bound(bmap: BathymetryMap, positions, headings, stamps, sensor,
                           model: MotionModel = MotionModel()) -> tuple[np.ndarray, int]:
    """The bound (3, 3) (m^2) a window fix would have, before the mission (planning).

    Parameters
    ----------
    bmap : BathymetryMap
    positions : (K, 3) map-frame positions (m) of the window's pings, oldest first; the last
        is where the fix is; rows with NaN (off the map) are left out
    headings : (K,) paper headings (rad, true north unless the sensor's are grid)
    stamps : (K,) ping times (s), strictly ascending
    sensor : :class:`bathy_fix.core.infomap.SensorModel` (beams, noise, DVL, limits)
    model : MotionModel of the INS's relative motion

    Returns
    -------
    (covariance (3, 3), usable rays) of the noise-free pings the sensor would record there
    (:func:`bathy_fix.core.infomap.predicted_ping`), the INS displacements taken as the true
    ones (their errors are the model's): :func:`~bathy_fix.core.estimator.window_covariance`
    of the window fit there.  The covariance is regularised as ``crlb``'s where
    the window sees too little.
    """
    from .infomap import predicted_ping

    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    h = np.broadcast_to(np.asarray(headings, dtype=float), (p.shape[0],))
    t = np.asarray(stamps, dtype=float).reshape(-1)
    if t.shape != (p.shape[0],) or np.any(np.diff(t) <= 0):
        raise ValueError("stamps must be strictly ascending, one per position")
    good = np.flatnonzero(np.isfinite(p).all(axis=1))
    if good.size == 0 or good[-1] != p.shape[0] - 1:
        return np.eye(3) * UNOBSERVABLE_SIGMA**2, 0
    pings = [WindowPing(replace(predicted_ping(bmap, p[k], float(h[k]), sensor),
                                stamp=float(t[k])), p[k]) for k in good]
    cfg = FixConfig(min_cos_incidence=sensor.min_cos_incidence, max_range=sensor.max_range)
    w = stack_window(bmap, pings, model, p[-1], cfg)
    cov = window_covariance(bmap, w.ping, w.measured, p[-1], w.mixing, w.group, sensor.noise,
                            min_cos_incidence=sensor.min_cos_incidence,
                            max_range=sensor.max_range, map_sigma=sensor.map_sigma,
                            independent=w.independent)
    return cov, int(np.count_nonzero(w.measured.valid))
