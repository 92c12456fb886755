"""Exact ray casting against the quadratic spline surface, and the paper's slow reference.

The exact caster (eqs 14-15)
----------------------------
A ray ``(x0 + t vx, y0 + t vy, z0 + t vz)`` is walked through the knot cells its horizontal
projection crosses, in order.  Inside a cell the surface is one biquadratic ``p``, so
``f(t) = p(x(t), y(t)) - z(t)`` is a quartic in ``t``; the first root of ``f`` inside the
cell's t-interval is isolated exactly: the roots of ``f''`` (a quadratic, closed form) split
the interval where ``f'`` is monotone, the roots of ``f'`` found there split it where ``f`` is
monotone, and the first monotone piece on which ``f`` changes sign holds the hit, found by
safeguarded Newton.  No crossing can be missed, unlike bracketing by marching.

Cells the ray passes above are skipped without forming the quartic: the spline over a cell
lies below the largest of its nine B-spline coefficients (convex hull property).  Before
that, a coarse walk skips whole blocks of ``BLOCK`` x ``BLOCK`` cells the ray passes above
(:func:`block_max`); it starts the cell walk at the first block the ray may touch, at the
same parameter the cell walk would have reached there, so hits are bit-identical.

The kernel works in a cell-local parameter ``s = t - t_enter`` and local coordinates, which
keeps the quartic well conditioned; :func:`quartic_coefficients` gives the paper's global
form (eq 15) for checking.

Slow reference (eq 12)
----------------------
:func:`raycast_reference` marches along the ray with a fixed step to bracket the first sign
change of ``f`` and refines it with Brent's method (``scipy.optimize.brentq``), as the paper
does with MATLAB's ``fzero``.  It can miss a crossing when two fall in one step; it is kept
for tests and benchmarks only.
"""

from __future__ import annotations

import math
from typing import Callable

import numba
import numpy as np
from scipy.optimize import brentq

__all__ = ["cast_rays", "quartic_coefficients", "raycast_reference", "surface_heights",
           "PARALLEL_MIN_RAYS"]

#: Batches smaller than this run on one thread (thread start-up costs more than it saves).
PARALLEL_MIN_RAYS = 4096

#: Side (cells) of the blocks the coarse walk skips (see :func:`block_max`).
BLOCK = 4

_NEWTON_TOL = 1e-12  # m, on the cell-local parameter
_MAX_NEWTON = 60


@numba.njit(cache=True, inline="always")
def _poly4(c0, c1, c2, c3, c4, s):
    return (((c0 * s + c1) * s + c2) * s + c3) * s + c4


@numba.njit(cache=True, inline="always")
def _poly3(c0, c1, c2, c3, s):
    return ((c0 * s + c1) * s + c2) * s + c3


@numba.njit(cache=True)
def _root_quartic_monotone(c0, c1, c2, c3, c4, lo, hi):
    """Root of quartic f in [lo, hi], f(lo) < 0 <= f(hi), f monotone there.

    Newton steps from the bracket end nearer the root, falling back to bisection whenever a
    step leaves the bracket; converges to ~1e-12 in a few steps for simple roots.
    """
    s = 0.5 * (lo + hi)
    for _ in range(_MAX_NEWTON):
        f = _poly4(c0, c1, c2, c3, c4, s)
        if f < 0.0:
            lo = s
        else:
            hi = s
        df = _poly3(4.0 * c0, 3.0 * c1, 2.0 * c2, c3, s)
        step_ok = False
        if df != 0.0:
            sn = s - f / df
            if lo < sn < hi:
                step_ok = True
        if not step_ok:
            sn = 0.5 * (lo + hi)
        if abs(sn - s) < _NEWTON_TOL or hi - lo < _NEWTON_TOL:
            return sn
        s = sn
    return s


@numba.njit(cache=True, inline="always")
def _cell_of(b, x):
    """Index i of the cell [b[i], b[i+1]) holding x, for b[0] <= x <= b[-1] (the last cell
    for x == b[-1]): ``searchsorted(b, x, "right") - 1``, clipped.

    Guesses from the mean cell width, then steps: on a regular grid (every knot axis of a
    raster: uniform but for the 1.5-spacing end cells) that is a step or two instead of a
    binary search, whose mispredicted branches cost ~50 ns per call.  Any axis stays correct.
    """
    n = b.size - 1
    i = int((x - b[0]) * n / (b[n] - b[0]))
    if i > n - 1:
        i = n - 1
    if i < 0:
        i = 0
    while i > 0 and b[i] > x:
        i -= 1
    while i < n - 1 and b[i + 1] <= x:
        i += 1
    return i


@numba.njit(cache=True, inline="always")
def _first_root(c0, c1, c2, c3, c4, length, brk, crit):
    """Smallest s in [0, length] with f(s) >= 0 for f(0) < 0, or -1 if none.

    f(s) = c0 s^4 + c1 s^3 + c2 s^2 + c3 s + c4 (surface minus ray height).
    """
    # Bernstein bound on [0, length]: f lies in the convex hull of its Bernstein
    # coefficients, so if all are negative the ray stays above the surface in this cell.
    L = length
    a1 = c3 * L
    a2 = c2 * L * L
    a3 = c1 * L * L * L
    a4 = c0 * L * L * L * L
    b1 = c4 + 0.25 * a1
    b2 = c4 + 0.5 * a1 + a2 / 6.0
    b3 = c4 + 0.75 * a1 + 0.5 * a2 + 0.25 * a3
    b4 = c4 + a1 + a2 + a3 + a4
    if b1 < 0.0 and b2 < 0.0 and b3 < 0.0 and b4 < 0.0:
        return -1.0
    # Break points: where f'' = 12 c0 s^2 + 6 c1 s + 2 c2 vanishes.  brk, crit: scratch (6,)
    nb = 0
    brk[nb] = 0.0
    nb += 1
    qa = 12.0 * c0
    qb = 6.0 * c1
    qc = 2.0 * c2
    r1 = -1.0
    r2 = -1.0
    if qa != 0.0:
        disc = qb * qb - 4.0 * qa * qc
        if disc > 0.0:
            sq = math.sqrt(disc)
            # numerically stable pair
            qq = -0.5 * (qb + math.copysign(sq, qb))
            r1 = qq / qa
            r2 = qc / qq if qq != 0.0 else -1.0
            if r1 > r2:
                r1, r2 = r2, r1
    elif qb != 0.0:
        r1 = -qc / qb
    if 0.0 < r1 < length:
        brk[nb] = r1
        nb += 1
    if 0.0 < r2 < length and r2 != r1:
        brk[nb] = r2
        nb += 1
    brk[nb] = length
    nb += 1
    # Roots of f' = 4 c0 s^3 + 3 c1 s^2 + 2 c2 s + c3 on each monotone piece of f'.
    d0 = 4.0 * c0
    d1 = 3.0 * c1
    d2 = 2.0 * c2
    d3 = c3
    nc = 0
    crit[nc] = 0.0
    nc += 1
    for k in range(nb - 1):
        lo = brk[k]
        hi = brk[k + 1]
        flo = _poly3(d0, d1, d2, d3, lo)
        fhi = _poly3(d0, d1, d2, d3, hi)
        if (flo < 0.0 and fhi > 0.0) or (flo > 0.0 and fhi < 0.0):
            # the cubic is the quartic with c0 = 0, its sign flipped where it falls
            sg = 1.0 if flo < 0.0 else -1.0
            crit[nc] = _root_quartic_monotone(0.0, sg * d0, sg * d1, sg * d2, sg * d3, lo, hi)
            nc += 1
    crit[nc] = length
    nc += 1
    # First monotone piece of f on which f reaches 0.
    for k in range(nc - 1):
        lo = crit[k]
        hi = crit[k + 1]
        if hi <= lo:
            continue
        fhi = _poly4(c0, c1, c2, c3, c4, hi)
        if fhi >= 0.0:
            flo = _poly4(c0, c1, c2, c3, c4, lo)
            if flo >= 0.0:
                return lo
            return _root_quartic_monotone(c0, c1, c2, c3, c4, lo, hi)
    return -1.0


@numba.njit(cache=True, inline="always")
def _exit_t(b, lo, hi, x0, v, s):
    """Ray parameter at which ``x0 + t v`` leaves [b[lo], b[hi]] along one axis (``s``: the
    sign of v; inf when the ray does not move along it)."""
    if s > 0:
        return (b[hi] - x0) / v
    if s < 0:
        return (b[lo] - x0) / v
    return np.inf


@numba.njit(cache=True, inline="always")
def _next(ix, iy, sx, sy, tx, ty, nx, ny, t_exit, tmax, z_exit, vz, zmax):
    """The (x, y) index pair of the cell or block a ray enters on leaving this one at
    ``t_exit`` = min(tx, ty) (both at a corner; ray height there ``z_exit``), and whether the
    walk goes on: not past ``tmax``, not climbing above every node (``zmax``), still on the
    nx x ny grid."""
    if t_exit >= tmax or (vz >= 0.0 and z_exit > zmax):
        return ix, iy, False
    if tx <= ty:
        ix += sx
    if ty <= tx:
        iy += sy
    return ix, iy, 0 <= ix < nx and 0 <= iy < ny


@numba.njit(cache=True, inline="always")
def _cast_one(x0, y0, z0, vx, vy, vz, tmax, bx, by, mx, my, coef, cellmax, blockmax, zmax, out,
              a, tmp, brk, crit):
    """Cast one ray; writes t, p_x, p_y into out[0:3] (t NaN = no hit).

    a, tmp : (3, 3) and brk, crit : (6,) scratch arrays (no allocation per ray).
    """
    out[0] = np.nan
    out[1] = np.nan
    out[2] = np.nan
    ncx = bx.size - 1
    ncy = by.size - 1
    if not (bx[0] <= x0 <= bx[ncx] and by[0] <= y0 <= by[ncy]):
        return
    ix = _cell_of(bx, x0)
    iy = _cell_of(by, y0)
    sx = 1 if vx > 0.0 else (-1 if vx < 0.0 else 0)
    sy = 1 if vy > 0.0 else (-1 if vy < 0.0 else 0)
    t_enter = 0.0
    first = True
    if sx != 0 or sy != 0:
        # Coarse walk: whole blocks of BLOCK x BLOCK cells the ray passes above are skipped.
        nbx = blockmax.shape[1]
        nby = blockmax.shape[0]
        jx = ix // BLOCK
        jy = iy // BLOCK
        while True:
            bmax = blockmax[jy, jx]
            if not bmax == bmax:  # NaN: a cell of the block is unusable; the fine walk says
                break
            tx = _exit_t(bx, jx * BLOCK, min((jx + 1) * BLOCK, ncx), x0, vx, sx)
            ty = _exit_t(by, jy * BLOCK, min((jy + 1) * BLOCK, ncy), y0, vy, sy)
            t_exit = max(min(tx, ty, tmax), t_enter)
            if min(z0 + vz * t_enter, z0 + vz * t_exit) <= bmax:
                break  # the ray may meet the surface in this block: walk its cells
            jx, jy, go_on = _next(jx, jy, sx, sy, tx, ty, nbx, nby, t_exit, tmax,
                                  z0 + vz * t_exit, vz, zmax)
            if not go_on:
                return
            t_enter = t_exit
            first = False
        if not first:
            # the block's entry point lies above the surface (above the skipped block's
            # bound), so the origin check below is not needed
            ix = _cell_of(bx, min(max(x0 + vx * t_enter, bx[0]), bx[ncx]))
            iy = _cell_of(by, min(max(y0 + vy * t_enter, by[0]), by[ncy]))
    while True:
        cmax = cellmax[iy, ix]
        if not cmax == cmax:  # NaN: a cell touched by missing data
            return
        # Parameter at which the ray leaves this cell.
        tx = _exit_t(bx, ix, ix + 1, x0, vx, sx)
        ty = _exit_t(by, iy, iy + 1, y0, vy, sy)
        z_in = z0 + vz * t_enter
        t_exit = min(tx, ty, tmax)
        if t_exit == np.inf:
            # A vertical ray stays in this cell: a downward one is below the lowest possible
            # surface by the time it reaches cmin; an upward one never hits.
            if vz < 0.0:
                cmin = coef[iy, ix]
                for q in range(3):
                    for p in range(3):
                        cmin = min(cmin, coef[iy + q, ix + p])
                t_exit = t_enter + (cmin - z_in) / vz + 1.0
            else:
                t_exit = t_enter
        if t_exit < t_enter:
            t_exit = t_enter
        # Lowest ray height inside the cell against the cell's highest possible surface.
        z_out = z0 + vz * t_exit
        # (In the first cell an origin above cmax is above the seafloor: no quartic needed.)
        if min(z_in, z_out) <= cmax:
            # a = Mx @ C_sub^T @ My^T ;  C_sub^T[p, q] = coef[iy + q, ix + p]
            for i in range(3):
                for q in range(3):
                    acc = 0.0
                    for p in range(3):
                        acc += mx[ix, i, p] * coef[iy + q, ix + p]
                    tmp[i, q] = acc
            for i in range(3):
                for j in range(3):
                    acc = 0.0
                    for q in range(3):
                        acc += tmp[i, q] * my[iy, j, q]
                    a[i, j] = acc
            # Local coordinates at the cell entry.
            X = x0 + vx * t_enter - bx[ix]
            Y = y0 + vy * t_enter - by[iy]
            # p along the ray: P(s) = sum a_ij (X + s vx)^(2-i) (Y + s vy)^(2-j)
            # Expand each factor in s: (X + s v)^2 = v^2 s^2 + 2 X v s + X^2, etc.
            ux0 = vx * vx
            ux1 = 2.0 * X * vx
            ux2 = X * X
            uy0 = vy * vy
            uy1 = 2.0 * Y * vy
            uy2 = Y * Y
            # rows of s-polynomials (degree <= 2) for powers 2,1,0 in x and y: [s^2, s, 1]
            px00, px01, px02 = ux0, ux1, ux2
            px10, px11, px12 = 0.0, vx, X
            py00, py01, py02 = uy0, uy1, uy2
            py10, py11, py12 = 0.0, vy, Y
            c0 = 0.0
            c1 = 0.0
            c2 = 0.0
            c3 = 0.0
            c4 = 0.0
            for i in range(3):
                if i == 0:
                    e0, e1, e2 = px00, px01, px02
                elif i == 1:
                    e0, e1, e2 = px10, px11, px12
                else:
                    e0, e1, e2 = 0.0, 0.0, 1.0
                for j in range(3):
                    if j == 0:
                        g0, g1, g2 = py00, py01, py02
                    elif j == 1:
                        g0, g1, g2 = py10, py11, py12
                    else:
                        g0, g1, g2 = 0.0, 0.0, 1.0
                    aij = a[i, j]
                    # (e0 s^2 + e1 s + e2)(g0 s^2 + g1 s + g2)
                    c0 += aij * e0 * g0
                    c1 += aij * (e0 * g1 + e1 * g0)
                    c2 += aij * (e0 * g2 + e1 * g1 + e2 * g0)
                    c3 += aij * (e1 * g2 + e2 * g1)
                    c4 += aij * e2 * g2
            # minus the ray height z_in + s vz
            c3 -= vz
            c4 -= z_in
            if first and c4 > 0.0:
                return  # origin below the seafloor
            length = t_exit - t_enter
            if length >= 0.0:
                s = _first_root(c0, c1, c2, c3, c4, length, brk, crit)
                if s >= 0.0:
                    t = t_enter + s
                    Xh = X + s * vx
                    Yh = Y + s * vy
                    # slopes of p at the hit
                    r0 = Xh * Xh
                    r1 = Xh
                    q0 = Yh * Yh
                    q1 = Yh
                    dpx = (2.0 * Xh) * (a[0, 0] * q0 + a[0, 1] * q1 + a[0, 2]) + (
                        a[1, 0] * q0 + a[1, 1] * q1 + a[1, 2]
                    )
                    dpy = (2.0 * Yh) * (a[0, 0] * r0 + a[1, 0] * r1 + a[2, 0]) + (
                        a[0, 1] * r0 + a[1, 1] * r1 + a[2, 1]
                    )
                    out[0] = t
                    out[1] = dpx
                    out[2] = dpy
                    return
        first = False
        if sx == 0 and sy == 0:
            return  # a vertical ray has only this cell
        # (a ray climbing above every node of the map never comes down again)
        ix, iy, go_on = _next(ix, iy, sx, sy, tx, ty, ncx, ncy, t_exit, tmax,
                              z0 + vz * t_exit, vz, zmax)
        if not go_on:
            return
        t_enter = t_exit


@numba.njit(cache=True)
def scratch():
    """Scratch arrays of one ray walk: (buf (3,), a (3, 3), tmp (3, 3), brk (6,), crit (6,))."""
    return np.empty(3), np.empty((3, 3)), np.empty((3, 3)), np.empty(6), np.empty(6)


@numba.njit(cache=True, nogil=True)
def _cast_serial(org, dirs, tmax, bx, by, mx, my, coef, cellmax, blockmax, zmax, out):
    buf, a, tmp, brk, crit = scratch()
    for r in range(org.shape[0]):
        _cast_one(org[r, 0], org[r, 1], org[r, 2], dirs[r, 0], dirs[r, 1], dirs[r, 2],
                  tmax, bx, by, mx, my, coef, cellmax, blockmax, zmax, buf, a, tmp, brk,
                  crit)
        out[r, 0] = buf[0]
        out[r, 1] = buf[1]
        out[r, 2] = buf[2]


@numba.njit(cache=True, parallel=True, nogil=True)
def _cast_parallel(org, dirs, tmax, bx, by, mx, my, coef, cellmax, blockmax, zmax, out,
                   nchunk):
    n = org.shape[0]
    size = (n + nchunk - 1) // nchunk
    for c in numba.prange(nchunk):
        buf, a, tmp, brk, crit = scratch()
        for r in range(c * size, min(n, (c + 1) * size)):
            _cast_one(org[r, 0], org[r, 1], org[r, 2], dirs[r, 0], dirs[r, 1], dirs[r, 2],
                      tmax, bx, by, mx, my, coef, cellmax, blockmax, zmax, buf, a, tmp, brk,
                      crit)
            out[r, 0] = buf[0]
            out[r, 1] = buf[1]
            out[r, 2] = buf[2]


@numba.njit(cache=True, nogil=True)
def _heights(xs, ys, bx, by, mx, my, coef, cellmax, out):
    ncx = bx.size - 1
    ncy = by.size - 1
    for k in range(xs.size):
        x = xs[k]
        y = ys[k]
        out[k] = np.nan
        if not (bx[0] <= x <= bx[ncx] and by[0] <= y <= by[ncy]):  # also false for NaN
            continue
        ix = _cell_of(bx, x)
        iy = _cell_of(by, y)
        if not cellmax[iy, ix] == cellmax[iy, ix]:  # a cell touched by missing data
            continue
        X = x - bx[ix]
        Y = y - by[iy]
        acc = 0.0
        for q in range(3):
            wy = Y * Y * my[iy, 0, q] + Y * my[iy, 1, q] + my[iy, 2, q]
            row = 0.0
            for p in range(3):
                wx = X * X * mx[ix, 0, p] + X * mx[ix, 1, p] + mx[ix, 2, p]
                row += wx * coef[iy + q, ix + p]
            acc += wy * row
        out[k] = acc


def surface_heights(xs, ys, bx, by, mx, my, coef, cellmax) -> np.ndarray:
    """Spline elevation (m) at points (xs, ys) (any one shape); NaN off the map or in cells
    whose ``cellmax`` is NaN.  The compiled twin of ``QuadraticSpline.evaluate`` (same
    basis, summed in another order: equal to ~1e-12 m), for the many points of a search."""
    xs = np.asarray(xs, dtype=float)
    shape = xs.shape
    xs = np.ascontiguousarray(xs.reshape(-1))
    ys = np.ascontiguousarray(np.asarray(ys, dtype=float).reshape(-1))
    out = np.empty(xs.size)
    _heights(xs, ys, bx, by, mx, my, coef, cellmax, out)
    return out.reshape(shape)


def cell_max(spline, valid_cells) -> np.ndarray:
    """(ncy, ncx) float32 upper bound of the surface over each knot cell; NaN = unusable cell.

    The largest of the cell's nine B-spline coefficients (convex hull property), rounded up
    to float32 so that it stays an upper bound.
    """
    from scipy import ndimage

    m = ndimage.maximum_filter(spline.coef, size=3, mode="nearest")[1:-1, 1:-1]
    m32 = m.astype(np.float32)
    m32 = np.where(m32 < m, np.nextafter(m32, np.float32(np.inf)), m32).astype(np.float32)
    m32[~valid_cells] = np.nan
    return np.ascontiguousarray(m32)


def block_max(cellmax: np.ndarray) -> np.ndarray:
    """(ceil(ncy / BLOCK), ceil(ncx / BLOCK)) float32 upper bound of the surface over each
    block of ``BLOCK`` x ``BLOCK`` knot cells (the last row and column of blocks may be
    smaller): the largest ``cellmax`` of its cells, NaN if any of them is NaN (unusable).
    The block size is the compiled walk's constant, so it is not a parameter here.

    The ray walk skips a whole block the ray passes above (about 4x fewer steps over the
    first tens of metres of a shallow sonar ray); a block with an unusable cell is always
    walked cell by cell, so that a ray crossing that cell ends there as before.
    """
    ncy, ncx = cellmax.shape
    nby, nbx = -(-ncy // BLOCK), -(-ncx // BLOCK)
    pad = np.full((nby * BLOCK, nbx * BLOCK), -np.inf, dtype=np.float32)
    pad[:ncy, :ncx] = cellmax
    blocks = pad.reshape(nby, BLOCK, nbx, BLOCK)
    # NaN propagates through max: a block with an unusable cell gets NaN
    return np.ascontiguousarray(blocks.max(axis=(1, 3)))


def cast_rays(spline, cellmax, blockmax, zmax, origins, directions, max_range=np.inf):
    """Exact first hits of rays on the spline surface (low level; see BathymetryMap.raycast).

    Parameters
    ----------
    spline : QuadraticSpline
    cellmax : (ncy, ncx) float32 ndarray from :func:`cell_max` (NaN = cell touched by
        missing data)
    blockmax : float32 ndarray from :func:`block_max` of ``cellmax``
    zmax : float, largest B-spline coefficient (upper bound of the surface), m
    origins : (N, 3) float64 C-contiguous ndarray, map frame (m)
    directions : (N, 3) float64 C-contiguous ndarray, unit vectors, map frame
    max_range : float, m

    Returns
    -------
    (N, 3) ndarray: columns t (m, NaN = no hit), p_x and p_y (surface slopes at the hit).
    """
    out = np.empty((origins.shape[0], 3))
    args = (origins, directions, float(max_range), spline.bx, spline.by, spline.mx, spline.my,
            spline.coef, cellmax, blockmax, float(zmax), out)
    if origins.shape[0] >= PARALLEL_MIN_RAYS:
        _cast_parallel(*args, 8 * numba.get_num_threads())
    else:
        _cast_serial(*args)
    return out


def quartic_coefficients(a: np.ndarray, corner: np.ndarray, origin: np.ndarray,
                         direction: np.ndarray) -> np.ndarray:
    """The paper's eq (15): coefficients (a, b, c, d, e) of q(t) = p(t) - (z0 + t vz).

    Parameters
    ----------
    a : (3, 3) biquadratic coefficients of the cell (eq 13 ordering)
    corner : (2,) lower-left corner (x_a, y_a) of the cell, m
    origin : (3,) ray origin (x0, y0, z0), m
    direction : (3,) ray direction (vx, vy, vz)

    Returns
    -------
    (5,) ndarray, highest power first (numpy.polyval order), t measured from the origin.
    """
    vx, vy, vz = direction
    X = origin[0] - corner[0]
    Y = origin[1] - corner[1]
    z0 = origin[2]
    A = a  # a[i, j] multiplies X^(2-i) Y^(2-j)
    qa = A[0, 0] * vx**2 * vy**2
    qb = (2 * A[0, 0] * vx * vy**2 * X + 2 * A[0, 0] * vx**2 * vy * Y
          + A[0, 1] * vx**2 * vy + A[1, 0] * vx * vy**2)
    qc = (A[0, 0] * vy**2 * X**2 + A[0, 0] * vx**2 * Y**2 + 4 * A[0, 0] * vx * vy * X * Y
          + 2 * A[0, 1] * vx * vy * X + A[0, 1] * vx**2 * Y + 2 * A[1, 0] * vx * vy * Y
          + A[1, 0] * vy**2 * X + A[1, 1] * vx * vy + A[0, 2] * vx**2 + A[2, 0] * vy**2)
    qd = (2 * A[0, 0] * vy * X**2 * Y + 2 * A[0, 0] * vx * X * Y**2 + A[0, 1] * vy * X**2
          + 2 * A[0, 1] * vx * X * Y + A[1, 0] * vx * Y**2 + 2 * A[1, 0] * vy * X * Y
          + A[1, 1] * vx * Y + A[1, 1] * vy * X + 2 * A[0, 2] * vx * X + 2 * A[2, 0] * vy * Y
          + A[1, 2] * vx + A[2, 1] * vy - vz)
    qe = (A[0, 0] * X**2 * Y**2 + A[0, 1] * X**2 * Y + A[1, 0] * X * Y**2 + A[1, 1] * X * Y
          + A[0, 2] * X**2 + A[2, 0] * Y**2 + A[1, 2] * X + A[2, 1] * Y + A[2, 2] - z0)
    return np.array([qa, qb, qc, qd, qe])


def raycast_reference(surface: Callable[[np.ndarray, np.ndarray], np.ndarray],
                      origins: np.ndarray, directions: np.ndarray, max_range: float,
                      step: float = 0.25) -> np.ndarray:
    """The paper's route (eq 12): bracket the first sign change by marching, then Brent.

    Parameters
    ----------
    surface : callable (x, y) -> elevation (m), NaN outside the map or in holes
    origins, directions : (N, 3) map frame; directions unit vectors
    max_range : float, the march stops there (m)
    step : float, marching step along the ray (m)

    Returns
    -------
    t : (N,) ndarray, m; NaN where no sign change was found before max_range or NaN terrain.
    """
    out = np.full(origins.shape[0], np.nan)
    ts = np.arange(0.0, max_range + step, step)
    for r in range(origins.shape[0]):
        o = origins[r]
        d = directions[r]
        pts = o[None, :] + ts[:, None] * d[None, :]
        f = surface(pts[:, 0], pts[:, 1]) - pts[:, 2]
        if not np.isfinite(f[0]) or f[0] > 0.0:
            continue
        # first index where f >= 0 or where the terrain stops being known
        bad = ~np.isfinite(f)
        hit = f >= 0.0
        k_hit = np.argmax(hit) if hit.any() else ts.size
        k_bad = np.argmax(bad) if bad.any() else ts.size
        if k_hit >= ts.size or k_bad < k_hit:
            continue
        if f[k_hit] == 0.0:
            out[r] = ts[k_hit]
            continue

        def g(t, o=o, d=d):
            p = o + t * d
            return float(surface(np.array([p[0]]), np.array([p[1]]))[0] - p[2])

        out[r] = brentq(g, ts[k_hit - 1], ts[k_hit], xtol=1e-12, rtol=4 * np.finfo(float).eps)
    return out
