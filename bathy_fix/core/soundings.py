"""The sounding screen: a ping's likelihood at many candidates without casting a ray.

The search lattice (:mod:`bathy_fix.core.estimator.search`) scores thousands of candidate
positions, most of them far from any maximum.  Casting every beam's ray at each (walking the
knot cells, solving a quartic per cell) costs ~0.5 us a ray; this screen replaces the
cast by two evaluations of the spline near where the measured range puts the beam's end
(~80 ns), and keeps the exact cast for the candidates that survive it
(``bench/screen_ranks.py`` measures both and how well each ranks the truth).

Ray i from the candidate c (3,) has offset ``o_i`` and unit direction ``v_i``; its measured
range ``d_i`` puts its end at ``q_i = c + o_i + d_i v_i``.  With the seafloor ``h(x, y)``
the end lies ``g_i = q_z - h(q_x, q_y)`` above the seafloor.  Along the ray the gap changes
at the rate ``-D_i``, ``D_i = h_x v_x + h_y v_y - v_z`` (the ``D`` of the exact caster's hit
geometry, :func:`bathy_fix.core.likelihood._hit_geometry`), so to first order the ray meets
the seafloor ``g_i / D_i`` beyond its end.  That is a Newton step on ``f(t) = z(t) -
h(x(t), y(t))`` from ``t = d_i``; a second step from there gives the hit ``t_i``, and the
range residual is ``e_i = d_i - t_i`` (exact for a planar seafloor after one step; within
2 cm of the cast 1-2 m from the truth on the test relief after two).  A vertical shift
``dz`` of the candidate moves every end, and so every gap, by ``dz``: the z profile of the
lattice (the first-order one of :func:`bathy_fix.core.likelihood.lattice_loglik`, with
``dt/dz = 1 / D_i``) is the median of ``e_i D_i``.

What the screen cannot see: a ridge that the exact ray would hit before its end (the screen
may score such a ray well, the cast does not), and, on steep relief, which of several
crossings near the end comes first.  Both only blur the ranking of candidates that are
wrong by metres, whose terms the cap (``floor``) bounds anyway; the survivors are re-scored
with exact casts.  An end off the map or in a cell touched by missing data scores
``floor``, as a ray without a hit does.  Where the seafloor falls away along the ray as
steeply as the ray descends (``D <= 0``, a grazing stretch) the Newton step uses half the
flat-seafloor rate ``-v_z`` instead, which still steps towards the seafloor and keeps the
step bounded (giving up there instead cost the truth its rank from 300 m off: as low as
48 % of the lattice).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .likelihood import _map_var, _profiled_sum
from .raycast import PARALLEL_MIN_RAYS, _cell_of

__all__ = ["sounding_loglik"]



@numba.njit(cache=True)
def _candidate(c, cands, rows, offsets, dirs, ranges, scale, laplace, floor, blur, profile_z,
               bx, by, mx, my, coef, cellmax, usig, ux, uy, ufloor, steps, es, ds, ss, ws):
    """(capped log-likelihood, dz) of candidate c by the screen; es, ds, ss, ws (rows.size,)
    scratch."""
    ncx = bx.size - 1
    ncy = by.size - 1
    ll = 0.0
    n = 0
    for k in range(rows.size):
        i = rows[k]
        vx = dirs[i, 0]
        vy = dirs[i, 1]
        vz = dirs[i, 2]
        r = ranges[i]
        x0 = cands[c, 0] + offsets[i, 0]
        y0 = cands[c, 1] + offsets[i, 1]
        z0 = cands[c, 2] + offsets[i, 2]
        t = r
        D = 0.0
        d_min = 0.5 * max(-vz, 1e-3)
        ok = True
        for _ in range(steps):
            # Newton on f(t) = z(t) - h(x(t), y(t)), f' = -D, from the measured range.  The
            # spline (value and slopes) is evaluated here, not in a helper: a compiled call
            # with the map's arrays as arguments costs several times the evaluation itself
            x = x0 + t * vx
            y = y0 + t * vy
            if not (bx[0] <= x <= bx[ncx] and by[0] <= y <= by[ncy]):  # also false for NaN
                ok = False
                break
            ix = _cell_of(bx, x)
            iy = _cell_of(by, y)
            if not cellmax[iy, ix] == cellmax[iy, ix]:  # a cell touched by missing data
                ok = False
                break
            X = x - bx[ix]
            Y = y - by[iy]
            h = 0.0
            hx = 0.0
            hy = 0.0
            for q in range(3):
                wy = Y * Y * my[iy, 0, q] + Y * my[iy, 1, q] + my[iy, 2, q]
                dwy = 2.0 * Y * my[iy, 0, q] + my[iy, 1, q]
                row = 0.0
                drow = 0.0
                for p in range(3):
                    cf = coef[iy + q, ix + p]
                    row += (X * X * mx[ix, 0, p] + X * mx[ix, 1, p] + mx[ix, 2, p]) * cf
                    drow += (2.0 * X * mx[ix, 0, p] + mx[ix, 1, p]) * cf
                h += wy * row
                hx += wy * drow
                hy += dwy * row
            # where the seafloor falls away as steeply as the ray (D <= 0, a grazing stretch)
            # the step is taken with half the flat-seafloor rate: towards the seafloor, and
            # bounded
            D = max(hx * vx + hy * vy - vz, d_min)
            t += (z0 + t * vz - h) / D
        if not ok or not t > 0.0:
            ll += floor
            continue
        qx = x0 + t * vx
        qy = y0 + t * vy
        s = scale[i]
        if usig.shape[0] > 0:
            s = math.sqrt(s * s + (0.5 if laplace else 1.0)
                          * _map_var(usig, ux, uy, ufloor, qx, qy))
        if blur > 0.0:
            s = s * math.sqrt(1.0 + (blur * blur) / (s * s * (2.0 if laplace else 1.0)))
        es[n] = r - t
        ds[n] = 1.0 / D
        ss[n] = s
        n += 1
    return _profiled_sum(ll, es, ds, ss, n, ws, laplace, floor, True, profile_z)


@numba.njit(cache=True, nogil=True)
def _serial(cands, rows, offsets, dirs, ranges, scale, laplace, floor, blur, profile_z, bx, by,
            mx, my, coef, cellmax, usig, ux, uy, ufloor, steps, out, out_dz):
    es = np.empty(rows.size)
    ds = np.empty(rows.size)
    ss = np.empty(rows.size)
    ws = np.empty(rows.size)
    for c in range(cands.shape[0]):
        out[c], out_dz[c] = _candidate(c, cands, rows, offsets, dirs, ranges, scale, laplace,
                                       floor, blur, profile_z, bx, by, mx, my, coef, cellmax,
                                       usig, ux, uy, ufloor, steps, es, ds, ss, ws)


@numba.njit(cache=True, parallel=True, nogil=True)
def _parallel(cands, rows, offsets, dirs, ranges, scale, laplace, floor, blur, profile_z, bx,
              by, mx, my, coef, cellmax, usig, ux, uy, ufloor, steps, out, out_dz, nchunk):
    n = cands.shape[0]
    size = (n + nchunk - 1) // nchunk
    for ch in numba.prange(nchunk):
        es = np.empty(rows.size)
        ds = np.empty(rows.size)
        ss = np.empty(rows.size)
        ws = np.empty(rows.size)
        for c in range(ch * size, min(n, (ch + 1) * size)):
            out[c], out_dz[c] = _candidate(c, cands, rows, offsets, dirs, ranges, scale,
                                           laplace, floor, blur, profile_z, bx, by, mx, my,
                                           coef, cellmax, usig, ux, uy, ufloor, steps, es, ds,
                                           ss, ws)


#: Batches of at least this many ends go to threads (an end costs ~80 ns: 8,192 of them
#: ~0.7 ms, well above the ~20 us a parallel region costs to start).
PARALLEL_MIN_SOUNDINGS = 2 * PARALLEL_MIN_RAYS


def sounding_loglik(cands, rows, offsets, dirs, ranges, scale, laplace, floor, blur,
                    profile_z, kernel_arrays, uncertainty, ufloor, steps=2):
    """Capped log-likelihood (C,) and z shifts (C,) of candidates (C, 3) by the screen.

    Parameters
    ----------
    cands : (C, 3) float64, map-frame candidate positions (m)
    rows : (R,) int64, the rays scored (indices into the ping's arrays)
    offsets, dirs, ranges, scale : the ping's (B, 3) ray offsets (m), (B, 3) unit directions,
        (B,) measured ranges (m) and (B,) noise scales (sigma, or b for Laplace; m)
    laplace : bool, Laplace (else Gaussian) terms;  floor : the cap of each ray's term
    blur : m added in quadrature to every sigma (the lattice's tempering)
    profile_z : bool, profile each candidate over z (its dz = -median gap); else dz = 0
    kernel_arrays : ``BathymetryMap.kernel_arrays`` (only the first six are used)
    uncertainty, ufloor : the per-cell map sigma (usig, ux, uy) and its floor, as
        :func:`bathy_fix.core.likelihood.lattice_loglik` takes them

    Batches of ``PARALLEL_MIN_SOUNDINGS`` rays or more run on the calling thread's numba
    threads; each candidate's value is the same either way.
    """
    cands = np.ascontiguousarray(cands, dtype=float)
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    out = np.empty(cands.shape[0])
    out_dz = np.zeros(cands.shape[0])
    args = (cands, rows, offsets, dirs, ranges, scale, bool(laplace), float(floor),
            float(blur), bool(profile_z), *kernel_arrays[:6], uncertainty[0], uncertainty[1],
            uncertainty[2], float(ufloor), int(steps), out, out_dz)
    threads = numba.get_num_threads()
    if threads > 1 and cands.shape[0] > 1 and cands.shape[0] * rows.size >= PARALLEL_MIN_SOUNDINGS:
        _parallel(*args, min(cands.shape[0], 8 * threads))
    else:
        _serial(*args)
    return out, out_dz
