"""The Cramér-Rao bound of a fix (paper eqs 20-25) and the figures drawn from it.

The Fisher information of the position is ``J = sum_i w_i grad t_i grad t_i^T`` over the
rays that hit the seafloor usably, with ``w_i = 1 / sigma_i^2`` (Gaussian) or
``2 / sigma_i^2`` (Laplace); the bound is ``J^-1``, regularised where ``J`` is singular so
that it stays finite (:data:`UNOBSERVABLE_SIGMA`).  With the range scale (design §3.8) the
information is 4 x 4 over (x, y, z, k) (:func:`scaled_information`, :func:`invert_scaled`;
``fisher_information(..., range_scale=k)``).  :func:`error_ellipse`, :func:`cep` and the
vectorised :func:`cep_from_axes` summarise a horizontal covariance.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from scipy import stats

from ..bathymetry import BathymetryMap
from ..sensors import check_noise
from .config import FixConfig
from .ping import SONAR, Ping

if TYPE_CHECKING:
    from .problem import _Eval, _Problem

__all__ = ["UNOBSERVABLE_SIGMA", "cep", "cep_from_axes", "correlated_information", "crlb",
           "crlb_correlated", "error_ellipse", "fisher_information", "window_covariance"]

#: A singular information matrix is regularised so that no axis exceeds this 1-sigma (m).
UNOBSERVABLE_SIGMA = 1.0e4
#: ... and the range scale (design §3.8) not this 1-sigma where nothing observes it
_UNOBSERVABLE_SCALE = 1.0

#: 99.9 % gate of a 3-D Gaussian (16.27): a point beyond it, in the fix's information
#: metric, is distinct from the fix.
_GATE_3D = float(stats.chi2.ppf(0.999, 3))


def fisher_information(bmap: BathymetryMap, ping: Ping, position, noise: str = "gaussian",
                       min_cos_incidence: float = FixConfig.min_cos_incidence,
                       max_range: float = 500.0,
                       rays: np.ndarray | None = None, map_sigma: float = 0.0,
                       range_scale: float | None = None) -> np.ndarray:
    """Fisher information J (3, 3) of the position at ``position`` (eqs 20-25).

    With ``range_scale`` (k, the sonar ranges' scale from a sound-speed error, design §3.8)
    J is (4, 4) over (x, y, z, k) at that scale: each sonar ray's gradient is
    ``(k dt/dp, t)``, its sigma taken at the range ``k t``.

    Uses the rays with a measured range that hit the seafloor (not grazing) at ``position``;
    ``rays`` (bool (B,)) restricts them further.  Weights: 1/sigma^2 (Gaussian) or
    2/sigma^2 (Laplace), with every ray's sigma first widened by ``map_sigma`` in quadrature
    (as :func:`estimate_fix` does with ``FixConfig.map_sigma``); on a map with a per-cell
    uncertainty (:meth:`BathymetryMap.with_uncertainty`) by the map sigma interpolated at
    each hit instead, floored at ``map_sigma`` (design §3.7).  A ping with a noise model
    (``Ping.range_cv``) takes its sigmas at the ranges predicted at ``position``.  A depth
    measurement adds 1/z_sigma^2 (x 2 for Laplace) on z.
    """
    check_noise(noise)
    p = np.asarray(position, dtype=float).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"position must be a finite (3,) vector, got {position!r}")
    if range_scale is not None:
        k = float(range_scale)
        if not (math.isfinite(k) and k > 0):
            raise ValueError(f"range_scale must be finite and > 0, got {range_scale!r}")
        return fisher_information_scaled(bmap, ping, p, k, noise, min_cos_incidence,
                                         max_range, rays, map_sigma)
    sel = ping.valid if rays is None else (ping.valid & np.asarray(rays, bool))
    rows = np.flatnonzero(sel)
    h = bmap.raycast(p[None, :] + ping.offsets[rows], ping.directions[rows], max_range=max_range)
    ok = np.isfinite(h.t) & (h.cos_incidence >= min_cos_incidence)
    ok &= np.isfinite(h.jacobian).all(axis=1)
    factor = 2.0 if noise == "laplace" else 1.0
    t_all = np.full(ping.n_rays, np.nan)
    t_all[rows] = h.t
    sig = ping.sigmas_at(t_all)[rows]
    if bmap.uncertainty is None:
        w = factor / (sig[ok] ** 2 + map_sigma**2)
    else:  # per-cell: the map's variance at each hit, floored at map_sigma (design §3.7)
        hit = h.points[ok]
        w = factor / (sig[ok] ** 2 + bmap.map_variance(hit[:, 0], hit[:, 1], map_sigma))
    J = (h.jacobian[ok] * w[:, None]).T @ h.jacobian[ok]
    if ping.z is not None:
        J[2, 2] += factor / ping.z_sigma**2
    return J


def _invert_information(J: np.ndarray) -> np.ndarray:
    """J^-1 of (..., 3, 3) information, regularised so no axis exceeds UNOBSERVABLE_SIGMA;
    symmetric and finite."""
    reg = J + np.eye(3) / UNOBSERVABLE_SIGMA**2
    C = np.linalg.inv(reg)
    return 0.5 * (C + np.swapaxes(C, -1, -2))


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
    J = (jac * (factor / prob.effective(ev)[ok] ** 2)[:, None]).T @ jac
    if ping.z is not None:
        J[2, 2] += factor / ping.z_sigma**2
    return J


def crlb(bmap: BathymetryMap, ping: Ping, position, noise: str = "gaussian", **kwargs):
    """Cramér-Rao lower bound (3, 3) (m^2) of the position at ``position``: ``J^-1``.

    With ``range_scale=k`` it is (4, 4) over (x, y, z, k) (m^2, m, -): the position's bound
    with the scale unknown is its (3, 3) block, which ``Fix.covariance`` equals for a fix
    made with ``FixConfig.estimate_range_scale`` (at ``fix.range_scale``).

    Where J is singular (flat seafloor: x, y unobservable) the result is regularised to stay
    finite with sigmas up to UNOBSERVABLE_SIGMA on the unobservable axes.  Keyword arguments
    (``min_cos_incidence``, ``max_range``, ``rays``, ``map_sigma``) go to
    :func:`fisher_information`; ``Fix.covariance`` equals ``crlb(..., rays=fix.used,
    map_sigma=config.map_sigma)`` at ``fix.position`` (Gaussian noise; Laplace fixes scale it
    by ``FixConfig.laplace_covariance_scale``).
    """
    J = fisher_information(bmap, ping, position, noise, **kwargs)
    if J.shape == (4, 4):
        return invert_scaled(J)
    return _invert_information(J)


# ----------------------------------------------------------------------- range scale
def _scaled_rays(ping: Ping) -> np.ndarray:
    """(B,) float: 1 where the ray's range scales with the sound speed (sonar), else 0."""
    return (ping.kinds == SONAR).astype(float)


def _predicted(t: np.ndarray, k: float, sonar: np.ndarray) -> np.ndarray:
    """(B,) predicted ranges ``k_i t_i`` (m)."""
    return t * (1.0 + (k - 1.0) * sonar)


def scaled_information(jac: np.ndarray, t: np.ndarray, sigmas: np.ndarray, k: float,
                       sonar: np.ndarray, factor: float, z_sigma: float | None) -> np.ndarray:
    """Fisher information (4, 4) over (x, y, z, k) of usable rays.

    Parameters
    ----------
    jac : (n, 3) dt_i/dp of the geometric ranges; t : (n,) geometric ranges (m)
    sigmas : (n,) total sigmas (m); k : range scale; sonar : (n,) 1 for scaled rays, else 0
    factor : 1 (Gaussian) or 2 (Laplace); z_sigma : a depth measurement's sigma (m) or None
    """
    ki = 1.0 + (k - 1.0) * sonar
    G = np.column_stack([jac * ki[:, None], t * sonar])
    J = (G * (factor / sigmas**2)[:, None]).T @ G
    if z_sigma is not None:
        J[2, 2] += factor / z_sigma**2
    return J


def invert_scaled(J: np.ndarray) -> np.ndarray:
    """J^-1 of a (4, 4) information, regularised so no position axis exceeds
    UNOBSERVABLE_SIGMA (m) and the scale not _UNOBSERVABLE_SCALE; symmetric and finite."""
    reg = J + np.diag([UNOBSERVABLE_SIGMA**-2] * 3 + [_UNOBSERVABLE_SCALE**-2])
    C = np.linalg.inv(reg)
    return 0.5 * (C + C.T)


def fisher_information_scaled(bmap: BathymetryMap, ping: Ping, position, range_scale: float,
                              noise: str, min_cos_incidence: float, max_range: float,
                              rays: np.ndarray | None, map_sigma: float) -> np.ndarray:
    """(4, 4) information over (x, y, z, k) at ``position`` and scale ``range_scale``:
    :func:`bathy_fix.core.estimator.fisher_information` with ``range_scale`` given."""
    p = np.asarray(position, dtype=float).reshape(-1)
    sel = ping.valid if rays is None else (ping.valid & np.asarray(rays, bool))
    rows = np.flatnonzero(sel)
    h = bmap.raycast(p[None, :] + ping.offsets[rows], ping.directions[rows], max_range=max_range)
    ok = np.isfinite(h.t) & (h.cos_incidence >= min_cos_incidence)
    ok &= np.isfinite(h.jacobian).all(axis=1)
    sonar = _scaled_rays(ping)
    t_all = np.full(ping.n_rays, np.nan)
    t_all[rows] = _predicted(h.t, range_scale, sonar[rows])
    sig2 = ping.sigmas_at(t_all)[rows][ok] ** 2
    hit = h.points[ok]
    sig2 = sig2 + (bmap.map_variance(hit[:, 0], hit[:, 1], map_sigma)
                   if bmap.uncertainty is not None else map_sigma**2)
    factor = 2.0 if noise == "laplace" else 1.0
    return scaled_information(h.jacobian[ok], h.t[ok], np.sqrt(sig2), range_scale,
                              sonar[rows][ok], factor,
                              ping.z_sigma if ping.z is not None else None)


def correlated_information(bmap: BathymetryMap, ping: Ping, position, mixing, group,
                           noise: str = "gaussian",
                           min_cos_incidence: float = FixConfig.min_cos_incidence,
                           max_range: float = 500.0, rays: np.ndarray | None = None,
                           map_sigma: float = 0.0, independent=None) -> np.ndarray:
    """Fisher information J (3, 3) of the position when groups of rays share offset errors.

    The rays of group k (a window's ping k, design §3.9) leave from ``position +
    ping.offsets + e_k``, and the offset errors of all groups are jointly Gaussian,
    ``e_k = mixing[k] u`` with ``u ~ N(0, I_r)`` (so ``Cov(e_j, e_k) = mixing[j]
    mixing[k]^T``).  To first order the ranges are ``t(position) + H e + noise``, with ``H``
    placing each ray's range gradient ``g_i`` in its group's columns, so their covariance is
    ``C = D + H S H^T`` and ``J = G^T C^-1 G``.  With ``M = H mixing`` (rays x r) Woodbury
    gives it without forming C: ``J = A - B (I + M^T W M)^-1 B^T``, ``A = G^T W G``,
    ``B = G^T W M``, ``W = D^-1``; all-zero ``mixing`` gives :func:`fisher_information`.

    Parameters
    ----------
    bmap, ping, position, noise, min_cos_incidence, max_range, rays, map_sigma
        as :func:`fisher_information` (the ping's sigmas are the measurement's alone)
    mixing : (K, 3, r) ndarray, offset error of each group per unit of the r independent
        standard normal error sources, map frame (m)
    group : (B,) int ndarray, the group (0 .. K-1) of every ray of ``ping``
    independent : None, or (K, 3) ndarray: 1-sigma per axis (m) of an offset error of each
        group that its rays do not share, ray by ray: ``(g_i * independent[k])^2`` summed
        over the axes joins ray i's variance in D (for an error that is small against the
        range noise, the sharing hardly matters and D stays diagonal)

    Notes
    -----
    With Laplace noise ``W`` is ``2 / sigma^2`` (the Laplace information) while the offset
    errors stay Gaussian: an approximation of the Laplace-Gaussian convolution that is exact
    in both limits (no motion error; motion error dominating).
    """
    check_noise(noise)
    p = np.asarray(position, dtype=float).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"position must be a finite (3,) vector, got {position!r}")
    L = np.asarray(mixing, dtype=float)
    g = np.asarray(group).reshape(-1)
    if L.ndim != 3 or L.shape[1] != 3 or not np.all(np.isfinite(L)):
        raise ValueError(f"mixing must be a finite (K, 3, r) array, got shape {L.shape}")
    if g.shape != (ping.n_rays,) or (g.size and (g.min() < 0 or g.max() >= L.shape[0])):
        raise ValueError(f"group must hold {ping.n_rays} indices in [0, {L.shape[0]}), got "
                         f"shape {g.shape}")
    sel = ping.valid if rays is None else (ping.valid & np.asarray(rays, bool))
    rows = np.flatnonzero(sel)
    h = bmap.raycast(p[None, :] + ping.offsets[rows], ping.directions[rows], max_range=max_range)
    ok = np.isfinite(h.t) & (h.cos_incidence >= min_cos_incidence)
    ok &= np.isfinite(h.jacobian).all(axis=1)
    t_all = np.full(ping.n_rays, np.nan)
    t_all[rows] = h.t
    sig = ping.sigmas_at(t_all)[rows][ok]
    G = h.jacobian[ok]
    var = sig**2 + map_sigma**2
    if independent is not None:
        ind = np.asarray(independent, dtype=float)
        if ind.shape != (L.shape[0], 3) or not np.all(np.isfinite(ind)):
            raise ValueError(f"independent must be a finite ({L.shape[0]}, 3) array, got "
                             f"shape {ind.shape}")
        var = var + np.sum((G * ind[g[rows[ok]]]) ** 2, axis=1)
    w = (2.0 if noise == "laplace" else 1.0) / var
    J = (G * w[:, None]).T @ G
    if L.shape[2] and G.shape[0]:
        M = np.einsum("mi,mir->mr", G, L[g[rows[ok]]])
        B = (G * w[:, None]).T @ M
        inner = np.eye(L.shape[2]) + (M * w[:, None]).T @ M
        J = J - B @ np.linalg.solve(inner, B.T)
        J = 0.5 * (J + J.T)
    if ping.z is not None:
        J[2, 2] += (2.0 if noise == "laplace" else 1.0) / ping.z_sigma**2
    return J


def crlb_correlated(bmap: BathymetryMap, ping: Ping, position, mixing, group,
                    noise: str = "gaussian", **kwargs) -> np.ndarray:
    """Cramér-Rao lower bound (3, 3) (m^2): the inverse of :func:`correlated_information`
    (same arguments), regularised as :func:`crlb` where it is singular."""
    return _invert_information(correlated_information(bmap, ping, position, mixing, group,
                                                      noise, **kwargs))

def window_covariance(bmap: BathymetryMap, fit: Ping, measured: Ping, position, mixing, group,
                      noise: str = "gaussian",
                      min_cos_incidence: float = FixConfig.min_cos_incidence,
                      max_range: float = 500.0, rays: np.ndarray | None = None,
                      map_sigma: float = 0.0, independent=None) -> np.ndarray:
    """Covariance (3, 3) (m^2) of a weighted fit whose rays share offset errors.

    A window fix (design §3.9) fits its rays with the weights ``W = 1 / sigma_fit^2`` of
    ``fit`` (each ray's sigma widened by its own share of the offset error), while the
    ranges' covariance is ``C = D + H S H^T`` (:func:`correlated_information`, D from
    ``measured``).  To first order such a fit errs by ``A^-1 G^T W (d - t)``, ``A = G^T W G``,
    so its covariance is the sandwich ``A^-1 G^T W C W G A^-1``: with ``M = H mixing``,
    ``A^-1 (G^T W D W G + (G^T W M)(G^T W M)^T) A^-1``.  It is never below the bound
    :func:`crlb_correlated` (which an estimator of the shared errors could reach), and equals
    it when nothing is shared (``mixing`` zero and ``fit`` = ``measured``).

    Parameters
    ----------
    fit, measured : Ping, the same rays: with the fit's sigmas, and with the measurement's
    bmap, position, mixing, group, noise, min_cos_incidence, max_range, rays, map_sigma,
    independent : as :func:`correlated_information`
    """
    check_noise(noise)
    p = np.asarray(position, dtype=float).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"position must be a finite (3,) vector, got {position!r}")
    if fit.n_rays != measured.n_rays:
        raise ValueError(f"fit and measured must hold the same rays, got {fit.n_rays} and "
                         f"{measured.n_rays}")
    L = np.asarray(mixing, dtype=float)
    g = np.asarray(group).reshape(-1)
    if L.ndim != 3 or L.shape[1] != 3 or g.shape != (measured.n_rays,):
        raise ValueError(f"mixing must be (K, 3, r) and group ({measured.n_rays},), got "
                         f"{L.shape} and {g.shape}")
    sel = measured.valid if rays is None else (measured.valid & np.asarray(rays, bool))
    rows = np.flatnonzero(sel)
    h = bmap.raycast(p[None, :] + measured.offsets[rows], measured.directions[rows],
                     max_range=max_range)
    ok = np.isfinite(h.t) & (h.cos_incidence >= min_cos_incidence)
    ok &= np.isfinite(h.jacobian).all(axis=1)
    t_all = np.full(measured.n_rays, np.nan)
    t_all[rows] = h.t
    G = h.jacobian[ok]
    idx = rows[ok]
    w = 1.0 / (fit.sigmas_at(t_all)[idx] ** 2 + map_sigma**2)
    var = measured.sigmas_at(t_all)[idx] ** 2 + map_sigma**2
    if independent is not None:
        var = var + np.sum((G * np.asarray(independent, dtype=float)[g[idx]]) ** 2, axis=1)
    GW = G * w[:, None]
    A = GW.T @ G
    mid = (GW * var[:, None]).T @ GW
    if L.shape[2] and G.shape[0]:
        B = GW.T @ np.einsum("mi,mir->mr", G, L[g[idx]])
        mid = mid + B @ B.T
    if measured.z is not None:
        A[2, 2] += 1.0 / measured.z_sigma**2
        mid[2, 2] += 1.0 / measured.z_sigma**2
    # A^-1 mid A^-1 with the regularised inverse, written A^-1 + A^-1 (mid - A) A^-1 so that
    # where A is singular the regularised (UNOBSERVABLE_SIGMA) variance stays, and with
    # mid = A it is crlb's exactly
    Ai = _invert_information(A)
    C = Ai + Ai @ (mid - A) @ Ai
    return 0.5 * (C + C.T)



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

    Exact (CEP90 for p = 0.9), including needle ellipses: :func:`cep_from_axes` of the
    ellipse's semi-axes.
    """
    smaj, smin, _ = error_ellipse(cov2)
    return float(cep_from_axes(smaj, smin, p))


def _prob_within(r: np.ndarray, k: np.ndarray, nodes: np.ndarray,
                 weights: np.ndarray) -> np.ndarray:
    """P(|e| <= r) for e ~ N(0, diag(1, k^2)), 0 < k <= 1; vectorised over r, k (same shape).

    Two smooth forms, each integrated by Gauss-Legendre (``nodes``, ``weights`` on [0, 1]):

    * k >= 0.2: ``2 int_0^r phi(x) erf(sqrt(r^2 - x^2) / (k sqrt 2)) dx`` with
      ``x = r sin u``, u in [0, pi/2];
    * k < 0.2: over the narrow axis, ``y = k s``:
      ``2 int_0^S phi(s) erf(sqrt(r^2 - k^2 s^2) / sqrt 2) ds``, S = min(r / k, 9) (the
      Gaussian weight is below 1e-17 beyond 9, and r / k > 8 here).
    """
    from scipy.special import erf

    rr, kk = r[:, None], k[:, None]
    out = np.empty(r.shape)
    wide = k >= 0.2
    if wide.any():
        u = 0.5 * np.pi * nodes[None, :]
        x = rr[wide] * np.sin(u)
        f = np.exp(-0.5 * x * x) * erf(rr[wide] * np.cos(u) / (kk[wide] * math.sqrt(2)))
        out[wide] = (f * rr[wide] * np.cos(u)) @ weights * (np.pi / math.sqrt(2 * np.pi))
    if (~wide).any():
        S = np.minimum(rr[~wide] / kk[~wide], 9.0)
        sn = S * nodes[None, :]
        arg = np.maximum(rr[~wide] ** 2 - (kk[~wide] * sn) ** 2, 0.0)
        f = np.exp(-0.5 * sn * sn) * erf(np.sqrt(arg) / math.sqrt(2))
        out[~wide] = (f @ weights) * S[:, 0] * (2.0 / math.sqrt(2 * np.pi))
    return out


@lru_cache(maxsize=8)
def _cep_table(p: float) -> tuple[np.ndarray, np.ndarray]:
    """CEP_p / semi_major as a function of k = semi_minor / semi_major on [0, 1]."""
    from scipy.special import ndtri

    k = np.linspace(0.0, 1.0, 201)
    gl_x, gl_w = np.polynomial.legendre.leggauss(200)
    nodes = 0.5 * (gl_x + 1.0)                              # on [0, 1]
    weights = 0.5 * gl_w
    lo = np.full(k.size, float(ndtri(0.5 + 0.5 * p)))     # the k = 0 value: 1-D Gaussian
    hi = np.full(k.size, math.sqrt(-2.0 * math.log1p(-p)) * 1.0001)  # circular: k = 1
    kk = k[1:]
    a, b = lo[1:].copy(), hi[1:].copy()
    for _ in range(48):                                     # bisection to ~1e-14
        mid = 0.5 * (a + b)
        below = _prob_within(mid, kk, nodes, weights) < p
        a = np.where(below, mid, a)
        b = np.where(below, b, mid)
    f = np.concatenate([lo[:1], 0.5 * (a + b)])
    return k, f


def cep_from_axes(semi_major, semi_minor, p: float = 0.9) -> np.ndarray:
    """Vectorised CEP (m): radius of the circle about the mean holding probability p.

    Exact for a 2-D Gaussian with the given 1-sigma semi-axes (m), from a table of
    ``CEP / semi_major`` against ``k = semi_minor / semi_major`` (Gauss-Legendre quadrature,
    cubic spline, even in k; relative error < 1e-9).  Also right for needle ellipses
    (k -> 0: ``Phi^-1((1 + p) / 2) + k^2 / (2 Phi^-1((1 + p) / 2))``), where a polar
    quadrature of the density fails (k < 0.01).
    NaN in, NaN out.
    """
    from scipy.interpolate import CubicSpline

    if not 0 < p < 1:
        raise ValueError(f"p must be in (0, 1), got {p}")
    a, b = np.broadcast_arrays(np.asarray(semi_major, float), np.asarray(semi_minor, float))
    hi, lo = np.maximum(a, b), np.minimum(a, b)
    k_tab, f_tab = _cep_table(float(p))
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(hi > 0, lo / hi, 1.0)
    spline = CubicSpline(k_tab, f_tab, bc_type=((1, 0.0), "not-a-knot"))
    kc = np.clip(np.nan_to_num(k, nan=1.0), 0.0, 1.0)
    out = hi * spline(kc)
    return np.where(np.isfinite(a) & np.isfinite(b), out, np.nan)


