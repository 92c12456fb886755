"""Compiled Levenberg-Marquardt climb of a ping's log-likelihood, and the point evaluation it
repeats.

The estimator climbs the likelihood from every search start, every polish restart and every
rival (:mod:`bathy_fix.core.estimator.refine`); each climb is a dozen or so evaluations
(:func:`bathy_fix.core.likelihood.eval_ping`, ~25 us for a 49-ray ping) and as many damped
Gauss-Newton steps.  Driven from Python each evaluation also paid ~8 us of array set-up and
the loop held the GIL, so climbs on two threads overlapped only their ray casts.  Here the
whole climb is one compiled call that releases the GIL.

:func:`eval_point` is ``eval_ping`` plus the depth measurement's term (a depth sensor's z,
Gaussian or Laplace like the rays), the one definition the climb and
``_Problem.evaluate`` share.  Its ``sums`` (16,) are those of ``eval_ping``:
[L, dL/dp (3), info (3 x 3) row-major, dL/dp with the grazing rays (3)].
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .likelihood import damped_step, eval_ping

__all__ = ["eval_point", "lm_climb"]


@numba.njit(cache=True, nogil=True)
def eval_point(p, offsets, dirs, ranges, scale, active, laplace, floor, min_cos, tmax, bx, by,
               mx, my, coef, cellmax, blockmax, zmax, usig, ux, uy, ufloor, depth, out_t,
               out_jac, out_hit, out_sums, out_m2):
    """``eval_ping`` at p (3,), then the depth term: ``depth`` (3,) = (measured?, z, sigma);
    with a measured z, ``ez = z - p_z`` adds ``-ez^2 / 2 sigma^2`` (Laplace: ``-|ez| / b``,
    ``b = sigma / sqrt 2``, with the reweighted curvature) to L, its gradient to both
    gradients and its curvature to info[2, 2]."""
    eval_ping(p, offsets, dirs, ranges, scale, active, laplace, floor, min_cos, tmax, bx, by,
              mx, my, coef, cellmax, blockmax, zmax, usig, ux, uy, ufloor, out_t, out_jac,
              out_hit, out_sums, out_m2)
    if depth[0] == 0.0:
        return
    ez = depth[1] - p[2]
    if laplace:
        bz = depth[2] / math.sqrt(2.0)
        out_sums[0] -= abs(ez) / bz
        wz = 1.0 / (bz * max(abs(ez), 1e-3 * bz))
    else:
        out_sums[0] -= 0.5 * (ez / depth[2]) ** 2
        wz = 1.0 / depth[2] ** 2
    out_sums[3] += wz * ez
    out_sums[15] += wz * ez
    out_sums[12] += wz


@numba.njit(cache=True, nogil=True)
def lm_climb(p0, free, max_iter, max_step, negligible, min_reject, offsets, dirs, ranges,
             scale, active, laplace, floor, min_cos, tmax, bx, by, mx, my, coef, cellmax,
             blockmax, zmax, usig, ux, uy, ufloor, depth, out_p, out_t, out_jac, out_hit,
             out_sums, out_m2):
    """Levenberg-Marquardt maximisation of L from p0 (3,) over the ``free`` (3,) axes.

    A step (:func:`bathy_fix.core.likelihood.damped_step`, at most ``max_step`` m) is
    taken when L rises; the damping follows the gain ratio rho = actual / predicted gain
    (Nielsen's rule: lambda shrinks by up to 3 when the quadratic model is good, and a
    rejected step raises it to at least ``min_reject`` at once: it crossed an occlusion jump
    or left the model's reach).  The climb ends when a full step gains nothing more (step
    < 1e-9 m or gain < 1e-10), when heavy damping only creeps (lambda >= 1, gain < 1e-2),
    when gains below ``negligible`` fall only linearly (each > 0.1 x the one before: a
    jagged ridge, or Gauss-Newton's linear rate), when a rejected step's predicted gain is
    below ``negligible``, when no damping gives an ascent (six tries), or after
    ``max_iter`` iterations.

    Writes the final point to ``out_p`` (3,) and its evaluation (:func:`eval_point`) to the
    ``out_*`` arrays.  Returns (iterations, converged, evaluations).
    """
    B = ranges.size
    t2 = np.empty(B)
    jac2 = np.empty((B, 3))
    hit2 = np.empty(B, dtype=np.bool_)
    sums2 = np.empty(16)
    m22 = np.full(out_m2.size, np.nan)  # inactive rays keep NaN, as evaluate's
    step = np.empty(3)
    q = np.empty(3)
    for k in range(3):
        out_p[k] = p0[k]
    eval_point(out_p, offsets, dirs, ranges, scale, active, laplace, floor, min_cos, tmax, bx,
               by, mx, my, coef, cellmax, blockmax, zmax, usig, ux, uy, ufloor, depth, out_t,
               out_jac, out_hit, out_sums, out_m2)
    evals = 1
    lam = 1e-3
    nu = 2.0
    last_gain = np.inf
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        improved = False
        for _ in range(6):
            solved, predicted, nstep = damped_step(out_sums[4:13].reshape((3, 3)),
                                                   out_sums[1:4], free, lam, max_step, step)
            if not solved:
                lam *= nu
                nu *= 2.0
                continue
            for k in range(3):
                q[k] = out_p[k] + step[k]
            eval_point(q, offsets, dirs, ranges, scale, active, laplace, floor, min_cos, tmax,
                       bx, by, mx, my, coef, cellmax, blockmax, zmax, usig, ux, uy, ufloor,
                       depth, t2, jac2, hit2, sums2, m22)
            evals += 1
            gain = sums2[0] - out_sums[0]
            if gain >= 0.0:
                out_p[:] = q
                out_t[:] = t2
                out_jac[:, :] = jac2
                out_hit[:] = hit2
                out_sums[:] = sums2
                out_m2[:] = m22
                improved = True
                creeping = gain < negligible and gain > 0.1 * last_gain
                last_gain = gain
                if nstep < 1e-9 or gain < 1e-10 or (lam >= 1.0 and gain < 1e-2) or creeping:
                    converged = True
                rho = gain / predicted if predicted > 0 else 1.0
                lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-9)
                nu = 2.0
                break
            if predicted < negligible:
                break
            lam = max(lam * nu, min_reject)
            nu *= 2.0
        if not improved:
            converged = True
            break
        if converged:
            break
    return it, converged, evals
