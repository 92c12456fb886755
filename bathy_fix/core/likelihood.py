"""Compiled ping likelihood: ray casts, residuals, gradient and information in one call.

The estimator evaluates the log-likelihood of a ping at a candidate position tens of times
per fix (refinement) and thousands of times per search (lattice).  Doing the ray casts and
the sums in one numba function removes the per-call array overhead of numpy, and the lattice
version runs candidates in parallel.

Model (see :mod:`bathy_fix.core.estimator`): ray i has measured range ``d_i`` and scale
``s_i`` (sigma for Gaussian, ``b = sigma / sqrt(2)`` for Laplace).  A ray that does not hit
with a hit contributes its residual term; one with no predicted hit contributes ``floor``.
A grazing hit (cosine of incidence below ``min_cos``) keeps its residual term but gives no
gradient or information: its range derivative grows as 1 / cos(incidence) and is
unstable, and dropping the whole term would make L jump where a ray crosses the threshold.

Per-cell map uncertainty (design §3.7): with an uncertainty grid ``usig`` (ny, nx) on the
map's nodes (``ux`` (nx,), ``uy`` (ny,)), each hit's map sigma ``m`` is the bilinear value
at the hit's (x, y), floored at ``ufloor`` (``FixConfig.map_sigma``; also where the value is
missing), and the ray's scale becomes ``sqrt(s^2 + k m^2)`` (k = 1 Gaussian, 1/2 Laplace:
``b = sigma / sqrt 2``).  ``m^2`` is held constant in the derivatives (the weights' own
dependence on the position is left out, as for the sonar's ``cv * d``).  An empty ``usig``
(shape (0, 0)) leaves every scale as given: the uniform ``map_sigma`` path, unchanged.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .raycast import PARALLEL_MIN_RAYS, _cast_one, scratch

__all__ = ["NO_UNCERTAINTY", "PARALLEL_MIN_RAYS", "damped_step", "eval_ping", "lattice_loglik",
           "map_variances"]

#: The uncertainty arrays (usig, ux, uy) of a map without per-cell uncertainty.
NO_UNCERTAINTY = (np.zeros((0, 0)), np.zeros(0), np.zeros(0))

_D_MIN = 1e-9  # below this |D| a hit is grazing (as bathymetry.GRAZING_D_MIN)


@numba.njit(cache=True, inline="always")
def _hit_geometry(buf, vx, vy, vz, min_cos):
    """From (t, p_x, p_y) -> (usable, t, dt/dx0, dt/dy0, dt/dz0).

    A grazing hit (cosine of incidence below ``min_cos``) is not usable but keeps its
    derivative; it is zero only without a hit or at a tangent (D <= _D_MIN).
    """
    t = buf[0]
    if not (t == t):
        return False, t, 0.0, 0.0, 0.0
    px = buf[1]
    py = buf[2]
    D = px * vx + py * vy - vz
    if D <= _D_MIN:
        return False, t, 0.0, 0.0, 0.0
    cos_inc = D / math.sqrt(1.0 + px * px + py * py)
    return cos_inc >= min_cos, t, -px / D, -py / D, 1.0 / D


@numba.njit(cache=True, inline="always")
def _axis_cell(u, v):
    """(index i, fraction f) of v on ascending nodes u: u[i] + f (u[i+1] - u[i]), f in [0, 1]."""
    n = u.size
    i = np.searchsorted(u, v) - 1
    i = min(max(i, 0), n - 2)
    f = (v - u[i]) / (u[i + 1] - u[i])
    return i, min(max(f, 0.0), 1.0)


@numba.njit(cache=True)
def _map_var(usig, ux, uy, ufloor, hx, hy):
    """Map variance (m^2) at the hit (hx, hy): max(bilinear usig, ufloor)^2; the floor also
    where the grid gives no finite value (NaN corner, hit off the grid)."""
    if not (hx >= ux[0] and hx <= ux[ux.size - 1] and hy >= uy[0] and hy <= uy[uy.size - 1]):
        return ufloor * ufloor
    i, fx = _axis_cell(ux, hx)
    j, fy = _axis_cell(uy, hy)
    v = ((1.0 - fx) * (1.0 - fy) * usig[j, i] + fx * (1.0 - fy) * usig[j, i + 1]
         + (1.0 - fx) * fy * usig[j + 1, i] + fx * fy * usig[j + 1, i + 1])
    if not (v > ufloor):  # below the floor, or NaN
        v = ufloor
    return v * v


@numba.njit(cache=True)
def map_variances(usig, ux, uy, ufloor, hx, hy):
    """(N,) map variances (m^2) at points hx, hy (N,): :func:`_map_var` of each."""
    out = np.empty(hx.size)
    for k in range(hx.size):
        out[k] = _map_var(usig, ux, uy, ufloor, hx[k], hy[k])
    return out


@numba.njit(cache=True, nogil=True)
def eval_ping(p, offsets, dirs, ranges, scale, active, laplace, floor, min_cos, tmax,
              bx, by, mx, my, coef, cellmax, blockmax, zmax, usig, ux, uy, ufloor,
              out_t, out_jac, out_hit, out_sums, out_m2):
    """Log-likelihood, gradient and curvature of one ping at position p (3,).

    With a per-cell uncertainty grid (``usig`` not empty) each hit's scale is widened by the
    map sigma at the hit, whose variance (m^2) goes to ``out_m2`` (B,) (NaN without a hit);
    without one ``out_m2`` is left untouched.

    Writes predicted ranges ``out_t`` (B,), Jacobians ``out_jac`` (B, 3) and usability
    ``out_hit`` (B,) for the active rays (others NaN / False), and ``out_sums`` (16,):
    [L, dL/dx, dL/dy, dL/dz, info (3 x 3) row-major, dL/dp (3) with the grazing rays].
    The first gradient and ``info`` (the Gauss-Newton curvature, Gaussian, or its
    iteratively reweighted form, Laplace) leave grazing rays out; the last gradient is the
    whole L's, which counts their residuals.
    """
    buf, a, tmp, brk, crit = scratch()
    for k in range(16):
        out_sums[k] = 0.0
    ll = 0.0
    percell = usig.shape[0] > 0
    kf = 0.5 if laplace else 1.0
    for i in range(ranges.size):
        out_t[i] = np.nan
        out_jac[i, 0] = np.nan
        out_jac[i, 1] = np.nan
        out_jac[i, 2] = np.nan
        out_hit[i] = False
        if not active[i]:
            continue
        vx = dirs[i, 0]
        vy = dirs[i, 1]
        vz = dirs[i, 2]
        _cast_one(p[0] + offsets[i, 0], p[1] + offsets[i, 1], p[2] + offsets[i, 2], vx, vy, vz,
                  tmax, bx, by, mx, my, coef, cellmax, blockmax, zmax, buf, a, tmp, brk, crit)
        ok, t, j0, j1, j2 = _hit_geometry(buf, vx, vy, vz, min_cos)
        out_t[i] = t
        if percell:
            out_m2[i] = np.nan
        if not (t == t):
            ll += floor  # the map predicts no hit for a ray that measured one
            continue
        e = ranges[i] - t
        s = scale[i]
        if percell:
            m2 = _map_var(usig, ux, uy, ufloor, p[0] + offsets[i, 0] + t * vx,
                          p[1] + offsets[i, 1] + t * vy)
            out_m2[i] = m2
            s = math.sqrt(s * s + kf * m2)
        if laplace:
            ll -= abs(e) / s
            w = 1.0 / (s * max(abs(e), 1e-3 * s))
        else:
            ll -= 0.5 * (e / s) ** 2
            w = 1.0 / (s * s)
        out_sums[13] += w * e * j0  # the whole L's gradient, grazing rays included
        out_sums[14] += w * e * j1
        out_sums[15] += w * e * j2
        if not ok:
            continue  # grazing: its range counts, its unstable derivative steers nothing else
        out_hit[i] = True
        out_jac[i, 0] = j0
        out_jac[i, 1] = j1
        out_jac[i, 2] = j2
        out_sums[1] += w * e * j0
        out_sums[2] += w * e * j1
        out_sums[3] += w * e * j2
        jj = (j0, j1, j2)
        for r in range(3):
            for c in range(3):
                out_sums[4 + 3 * r + c] += w * jj[r] * jj[c]
    out_sums[0] = ll


@numba.njit(cache=True, inline="always")
def _median_shift(es, ds, n, ws):
    """Median of ``es[k] / ds[k]`` over k < n (the z shifts that would zero each ray's
    residual), as ``np.median`` gives it (the mean of the two middle values for even n);
    ``ws`` (>= n,) is scratch.  Insertion sort: n is a ping's few dozen rays, and unlike
    ``np.median`` it allocates nothing."""
    for k in range(n):
        v = es[k] / ds[k]
        j = k
        while j > 0 and ws[j - 1] > v:
            ws[j] = ws[j - 1]
            j -= 1
        ws[j] = v
    h = n >> 1
    if n & 1:
        return ws[h]
    return (ws[h - 1] + ws[h]) / 2


@numba.njit(cache=True)
def _candidate_loglik(c, cands, rows, offsets, dirs, ranges, scale, laplace, floor, cap, blur,
                      profile_z, cutoff, min_cos, tmax, bx, by, mx, my, coef, cellmax, blockmax,
                      zmax, usig, ux, uy, ufloor, buf, a, tmp, brk, crit, es, ds, ss, ws):
    """(log-likelihood, dz) of candidate c; es, ds, ss, ws: scratch (rows.size,).

    With ``profile_z`` the likelihood is profiled over z to first order: every ray's range
    moves by dz / D_i (dt/dz0 = 1 / D), and dz = median(e_i D_i) aligns the typical ray, so a
    candidate is not judged by the error of its guessed z.  Without it, every ray's term is
    <= 0, so once the running sum falls below ``cutoff`` the candidate cannot reach it: the
    cast stops there and returns that partial (still below ``cutoff``) sum.
    """
    ll = 0.0
    n = 0
    for k in range(rows.size):
        if not profile_z and ll < cutoff:
            return ll, 0.0
        i = rows[k]
        vx = dirs[i, 0]
        vy = dirs[i, 1]
        vz = dirs[i, 2]
        _cast_one(cands[c, 0] + offsets[i, 0], cands[c, 1] + offsets[i, 1],
                  cands[c, 2] + offsets[i, 2], vx, vy, vz, tmax, bx, by, mx, my, coef,
                  cellmax, blockmax, zmax, buf, a, tmp, brk, crit)
        ok, t, j0, j1, j2 = _hit_geometry(buf, vx, vy, vz, min_cos)
        if not (t == t):
            ll += floor
            continue
        if not ok:
            # grazing: the range counts; for the z profile use the flat-seafloor slope
            j2 = 1.0 / max(-vz, 1e-3)
        s = scale[i]
        if usig.shape[0] > 0:
            m2 = _map_var(usig, ux, uy, ufloor, cands[c, 0] + offsets[i, 0] + t * vx,
                          cands[c, 1] + offsets[i, 1] + t * vy)
            s = math.sqrt(s * s + (0.5 if laplace else 1.0) * m2)
        if blur > 0.0:
            # sigma_eff = sqrt(sigma^2 + blur^2); the scale s is sigma (or sigma / sqrt 2)
            s = s * math.sqrt(1.0 + (blur * blur) / (s * s * (2.0 if laplace else 1.0)))
        if not profile_z:
            e = ranges[i] - t
            term = -abs(e) / s if laplace else -0.5 * (e / s) ** 2
            ll += floor if cap and term < floor else term
            continue
        es[n] = ranges[i] - t
        ds[n] = j2  # dt/dz0 = 1 / D
        ss[n] = s
        n += 1
    return _profiled_sum(ll, es, ds, ss, n, ws, laplace, floor, cap, profile_z)


@numba.njit(cache=True, inline="always")
def _profiled_sum(ll, es, ds, ss, n, ws, laplace, floor, cap, profile_z):
    """``ll`` plus the terms of n rays with residuals ``es``, range rates ``ds`` (dt/dz0) and
    scales ``ss`` (the first n entries), after the z shift ``dz`` of :func:`_median_shift`
    (0 unless ``profile_z``), each floored at ``floor`` with ``cap``; returns (sum, dz).
    The lattice's exact casts and the sounding screen (:mod:`bathy_fix.core.soundings`)
    share it."""
    dz = 0.0
    if profile_z and n > 0:
        dz = _median_shift(es, ds, n, ws)
    for k in range(n):
        e = es[k] - dz * ds[k]
        if laplace:
            term = -abs(e) / ss[k]
        else:
            term = -0.5 * (e / ss[k]) ** 2
        if cap and term < floor:
            term = floor
        ll += term
    return ll, dz


@numba.njit(cache=True, nogil=True)
def _lattice_serial(cands, rows, offsets, dirs, ranges, scale, laplace, floor, cap, blur,
                    profile_z, cutoff, min_cos, tmax, bx, by, mx, my, coef, cellmax, blockmax,
                    zmax, usig, ux, uy, ufloor, out, out_dz):
    buf, a, tmp, brk, crit = scratch()
    es = np.empty(rows.size)
    ds = np.empty(rows.size)
    ss = np.empty(rows.size)
    ws = np.empty(rows.size)
    for c in range(cands.shape[0]):
        out[c], out_dz[c] = _candidate_loglik(
            c, cands, rows, offsets, dirs, ranges, scale, laplace, floor, cap, blur, profile_z,
            cutoff[c], min_cos, tmax, bx, by, mx, my, coef, cellmax, blockmax, zmax, usig, ux,
            uy, ufloor, buf, a, tmp, brk, crit, es, ds, ss, ws)


@numba.njit(cache=True, parallel=True, nogil=True)
def _lattice_parallel(cands, rows, offsets, dirs, ranges, scale, laplace, floor, cap, blur,
                      profile_z, cutoff, min_cos, tmax, bx, by, mx, my, coef, cellmax, blockmax,
                      zmax, usig, ux, uy, ufloor, out, out_dz, nchunk):
    n = cands.shape[0]
    size = (n + nchunk - 1) // nchunk
    for ch in numba.prange(nchunk):
        buf, a, tmp, brk, crit = scratch()
        es = np.empty(rows.size)
        ds = np.empty(rows.size)
        ss = np.empty(rows.size)
        ws = np.empty(rows.size)
        for c in range(ch * size, min(n, (ch + 1) * size)):
            out[c], out_dz[c] = _candidate_loglik(
                c, cands, rows, offsets, dirs, ranges, scale, laplace, floor, cap, blur,
                profile_z, cutoff[c], min_cos, tmax, bx, by, mx, my, coef, cellmax, blockmax,
                zmax, usig, ux, uy, ufloor, buf, a, tmp, brk, crit, es, ds, ss, ws)


def lattice_loglik(cands, rows, offsets, dirs, ranges, scale, laplace, floor, cap, blur,
                   min_cos, tmax, bx, by, mx, my, coef, cellmax, blockmax, zmax, out,
                   profile_z=False, out_dz=None, cutoff=-np.inf,
                   min_parallel=PARALLEL_MIN_RAYS, uncertainty=NO_UNCERTAINTY, ufloor=0.0):
    """Log-likelihood of each candidate position (C, 3) over rays ``rows``; writes out (C,).

    ``uncertainty`` (usig, ux, uy) and ``ufloor``: the per-cell map sigma (module notes).

    With ``cap`` each ray's contribution is floored at ``floor``; ``blur`` (m) is added in
    quadrature to every ray's sigma (tempering); ``profile_z`` profiles each candidate's
    likelihood over z to first order and writes the z shift to ``out_dz`` (C,).
    ``cutoff`` (a scalar, or (C,) one per candidate; ignored with ``profile_z``): a candidate
    whose sum falls below it stops early and reports a value below it (for "does any beat
    this?").  Batches of at least ``min_parallel`` rays (candidates x rows) run on the
    calling thread's numba threads (``numba.get_num_threads()``; one: serially); each
    candidate's value is the same either way, bit for bit.
    """
    if out_dz is None:
        out_dz = np.empty(cands.shape[0])
    if profile_z or np.ndim(cutoff) == 0:
        cut = np.full(cands.shape[0], -np.inf if profile_z else float(cutoff))
    else:
        cut = np.ascontiguousarray(cutoff, dtype=float)
    args = (cands, rows, offsets, dirs, ranges, scale, laplace, floor, cap, blur,
            bool(profile_z), cut, min_cos, tmax, bx, by, mx, my, coef, cellmax,
            blockmax, zmax, uncertainty[0], uncertainty[1], uncertainty[2], float(ufloor), out,
            out_dz)
    threads = numba.get_num_threads()
    if threads > 1 and cands.shape[0] > 1 and cands.shape[0] * rows.size >= min_parallel:
        _lattice_parallel(*args, min(cands.shape[0], 8 * threads))
    else:
        _lattice_serial(*args)


@numba.njit(cache=True, nogil=True)
def damped_step(info, grad, free, lam, max_step, step):
    """One Levenberg-Marquardt trial step over the free axes; writes ``step`` (3,).

    Solves ``(H + lam diag(dH)) s = g`` on the free axes (others get 0), with ``H = info``,
    ``g = grad`` and ``dH = max(diag H, 1e-9 max(1, trace H))`` (Marquardt's scaling), by
    Gaussian elimination with partial pivoting; a step longer than ``max_step`` (m) is
    shortened to it.  Returns ``(solved, predicted gain g.s - s.H.s / 2, length before
    shortening)``; ``solved`` is False for a singular system.  Compiled because the
    refinement takes thousands of these per search and numpy's call overheads on 3 x 3
    arrays cost more than the solve.
    """
    idx = np.empty(3, dtype=np.int64)
    n = 0
    for i in range(3):
        step[i] = 0.0
        if free[i]:
            idx[n] = i
            n += 1
    tr = 0.0
    for a in range(n):
        tr += info[idx[a], idx[a]]
    floor = 1e-9 * max(1.0, tr)
    A = np.empty((3, 4))
    for a in range(n):
        for b in range(n):
            A[a, b] = info[idx[a], idx[b]]
        A[a, a] += lam * max(info[idx[a], idx[a]], floor)
        A[a, n] = grad[idx[a]]
    for c in range(n):  # elimination with partial pivoting
        piv = c
        for r in range(c + 1, n):
            if abs(A[r, c]) > abs(A[piv, c]):
                piv = r
        if not (abs(A[piv, c]) > 0.0) or not np.isfinite(A[piv, c]):
            return False, 0.0, 0.0
        if piv != c:
            for k in range(n + 1):
                A[c, k], A[piv, k] = A[piv, k], A[c, k]
        for r in range(c + 1, n):
            f = A[r, c] / A[c, c]
            for k in range(c, n + 1):
                A[r, k] -= f * A[c, k]
    x = np.zeros(3)
    for c in range(n - 1, -1, -1):
        acc = A[c, n]
        for k in range(c + 1, n):
            acc -= A[c, k] * x[k]
        x[c] = acc / A[c, c]
    norm = 0.0
    for a in range(n):
        norm += x[a] * x[a]
    norm = math.sqrt(norm)
    if not np.isfinite(norm):
        return False, 0.0, 0.0
    scale = max_step / norm if norm > max_step else 1.0
    for a in range(n):
        step[idx[a]] = x[a] * scale
    pred = 0.0
    for i in range(3):
        hs = 0.0
        for j in range(3):
            hs += info[i, j] * step[j]
        pred += grad[i] * step[i] - 0.5 * step[i] * hs
    return True, pred, norm
