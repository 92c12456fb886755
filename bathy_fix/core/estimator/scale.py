"""The range scale: a sound-speed error as a fourth unknown of the fix (design §3.8).

A sonar converts two-way travel time to range with the sound speed it assumes, ``c_a``.
When the water's is ``c``, every sonar range is scaled: ``d_i = k t_i(p)`` with
``k = c_a / c`` (a 1 % error: ``k = 1.01`` or ``0.99``).  The DVL altitude and a depth
sensor are not scaled (the DVL applies its own sound speed; a depth sensor measures
pressure).  With ``FixConfig.estimate_range_scale`` the fix maximises the likelihood over
``theta = (x, y, z, k)``:

* Gaussian: ``L = -sum (d_i - k_i t_i)^2 / (2 sigma_i^2)``, ``k_i = k`` for sonar rays,
  ``1`` for the DVL; Laplace: ``L = -sum |d_i - k_i t_i| / b_i``;
* the prediction's gradient is ``g_i = (k_i dt_i/dp, t_i [ray i is sonar])``, and the Fisher
  information ``J = sum w_i g_i g_i^T`` (4 x 4; a depth measurement adds ``w_z`` on z);
* the fix's covariance is the (x, y, z) block of ``J^-1``: the bound with ``k`` unknown,
  wider than the 3 x 3 one by what the scale costs; ``Fix.range_scale_sigma`` is
  ``sqrt(J^-1[3, 3])``.

The sonar sigmas are taken at the predicted ranges ``k_i t_i`` (estimator step 4) and,
on a per-cell map, widened by the map sigma at each hit.  :func:`_scaled_fit` climbs from
the estimator's 3-D answer (``k = 1``) by Gauss-Newton steps (iteratively reweighted for
Laplace), recomputing the sigmas at each step: the fixed point where every sigma belongs to
its own prediction.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .bound import _predicted, _scaled_rays, invert_scaled, scaled_information
from .problem import _Eval, _Problem

__all__: list[str] = []

#: longest step of the scale's climb: position (m) and scale (-)
_MAX_STEP_P = 5.0
_MAX_STEP_K = 0.05
_ITERATIONS = 20


class _ScaledFit(NamedTuple):
    position: np.ndarray  # (3,) map frame (m)
    scale: float  # k = c_assumed / c_water (-)
    ev: _Eval  # at position, over the active rays
    sigmas: np.ndarray  # (B,) total sigmas at the fit (m): sensor at k t, map at each hit
    info: np.ndarray  # (4, 4) Fisher information over (x, y, z, k)
    loglik: float
    iterations: int


def _gradients(ev: _Eval, k: float, sonar: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(n, 4) d(k_i t_i)/d(x, y, z, k) of the rows."""
    ki = 1.0 + (k - 1.0) * sonar[rows]
    return np.column_stack([ev.jac[rows] * ki[:, None], ev.t[rows] * sonar[rows]])


def _sigmas(prob: _Problem, ev: _Eval, k: float, sonar: np.ndarray,
            clip: float | None) -> np.ndarray:
    """(B,) total sigmas at the predictions of ``ev`` with scale k: the ping's noise model at
    ``k_i t_i`` (within ``clip`` measured sigmas of the measured range when given), widened
    by the map (uniform or per cell)."""
    ping = prob.ping
    pred = _predicted(ev.t, k, sonar)
    if clip is not None:
        reach = clip * ping.sigmas
        pred = np.clip(pred, ping.ranges - reach, ping.ranges + reach)
    sensor = prob.widen(ping.sigmas_at(np.where(np.isfinite(ev.t), pred, np.nan)))
    return prob.effective(ev, sensor)


def _objective(prob: _Problem, ev: _Eval, p: np.ndarray, k: float, sonar: np.ndarray,
               sig: np.ndarray, rows: np.ndarray) -> float:
    """L at (p, k) over ``rows`` with the sigmas ``sig`` held, rays without a hit at the
    floor (as the kernels count them), plus the depth term."""
    e = prob.ping.ranges[rows] - _predicted(ev.t[rows], k, sonar[rows])
    s = sig[rows]
    hit = np.isfinite(e)
    if prob.laplace:
        ll = -float(np.sum(np.abs(e[hit]) / (s[hit] / math.sqrt(2.0))))
    else:
        ll = -0.5 * float(np.sum((e[hit] / s[hit]) ** 2))
    ll += prob.cfg.beam_loglik_floor * int(np.count_nonzero(~hit))
    if prob.ping.z is not None:
        ez = float(prob.ping.z) - p[2]
        zs = prob.ping.z_sigma
        ll += -abs(ez) / (zs / math.sqrt(2.0)) if prob.laplace else -0.5 * (ez / zs) ** 2
    return ll


def _step(prob: _Problem, ev: _Eval, p: np.ndarray, k: float, sonar: np.ndarray,
          sig: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """(4,) Gauss-Newton (IRLS for Laplace) step in (x, y, z, k), shortened to the caps."""
    ping = prob.ping
    rows = np.flatnonzero(usable)
    G = _gradients(ev, k, sonar, rows)
    e = ping.ranges[rows] - _predicted(ev.t[rows], k, sonar[rows])
    s = sig[rows]
    if prob.laplace:
        b = s / math.sqrt(2.0)
        w = 1.0 / (b * np.maximum(np.abs(e), 1e-3 * b))
    else:
        w = 1.0 / s**2
    H = (G * w[:, None]).T @ G
    g = G.T @ (w * e)
    if ping.z is not None:
        ez = float(ping.z) - p[2]
        zs = ping.z_sigma
        wz = (1.0 / ((zs / math.sqrt(2.0)) * max(abs(ez), 1e-3 * zs / math.sqrt(2.0)))
              if prob.laplace else 1.0 / zs**2)
        H[2, 2] += wz
        g[2] += wz * ez
    d = invert_scaled(H) @ g
    n = float(np.linalg.norm(d[:3]))
    if n > _MAX_STEP_P:
        d *= _MAX_STEP_P / n
    if abs(d[3]) > _MAX_STEP_K:
        d *= _MAX_STEP_K / abs(d[3])
    return d


def _scaled_fit(prob: _Problem, p: np.ndarray, active: np.ndarray,
                k: float = 1.0) -> _ScaledFit:
    """Maximise L over (x, y, z, k) from (p, k) on the rays ``active`` (bool (B,)).

    Each iteration casts the rays at the current point, takes the sigmas at its predictions
    (clipped to 2 measured sigmas, as the 3-D reweighting does), and takes the Gauss-Newton
    step, halved until L (at those sigmas) does not fall.  Stops when a step moves less
    than 1e-6 m and 1e-9 in k.  The information is evaluated at the answer with the sigmas
    at its own predictions, unclipped (as :func:`crlb` takes them).
    """
    sonar = _scaled_rays(prob.ping)
    p = np.asarray(p, dtype=float).copy()
    ev = prob.evaluate(p, active)
    it = 0
    for it in range(1, _ITERATIONS + 1):
        sig = _sigmas(prob, ev, k, sonar, clip=2.0)
        usable = active & ev.hit
        rows = np.flatnonzero(active)
        ll = _objective(prob, ev, p, k, sonar, sig, rows)
        d = _step(prob, ev, p, k, sonar, sig, usable)
        for _ in range(6):
            q, kq = p + d[:3], k + float(d[3])
            ev_q = prob.evaluate(q, active)
            if _objective(prob, ev_q, q, kq, sonar, sig, rows) >= ll:
                break
            d = 0.5 * d
        else:
            break
        p, k, ev = q, kq, ev_q
        if float(np.linalg.norm(d[:3])) < 1e-6 and abs(float(d[3])) < 1e-9:
            break
    sig = _sigmas(prob, ev, k, sonar, clip=None)
    usable = active & ev.hit
    factor = 2.0 if prob.laplace else 1.0
    J = scaled_information(ev.jac[usable], ev.t[usable], sig[usable], k, sonar[usable],
                           factor, prob.ping.z_sigma if prob.ping.z is not None else None)
    ll = _objective(prob, ev, p, k, sonar, sig, np.flatnonzero(active))
    return _ScaledFit(p, k, ev, sig, J, ll, it)
