"""The polish: escaping the jagged local maxima of rough relief, and finding nearby rivals.

Occlusion edges make the likelihood jagged, with local maxima a climb cannot leave.  After
refinement the answer is probed at 1/2 and 1 bound sigma along the bound's principal axes
and on a horizontal micro-lattice of radius ``polish_radius`` (at least 5 bound sigmas); a
better probe restarts the refinement.  The final round's 1/2-sigma probes give the whitened
Hessian of L, and climbs from its micro-lattice outside the fix's 99.9 % gate the nearby
rival (:func:`_polish`).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from .bound import _GATE_3D, _information_at, _invert_information
from .config import FixConfig
from .problem import _Eval, _Problem
from .refine import _Candidate, _climbs, _fit_outliers, _fit_score, _refine
from .search import _candidate_z

__all__: list[str] = []

#: the polish micro-lattice reaches at least this many bound sigmas (past the 99.9 % gate)
_RING_GATE_SIGMAS = 5.0
_RIVAL_MARGIN = 5.0  # a micro-lattice point this far below a rival's maximum may still climb it
# The rival of a search is polished only within this (plus ambiguity_loglik) of the answer's
# L: polish gains above 20 were not seen (bench/efficiency.py), and the priors of two points in
# a 3-sigma region differ by at most 4.5
_RIVAL_POLISH_MARGIN = 25.0
_HESSIAN_H = 0.5  # sigmas: the curvature check's step
_PAIRS = ((0, 1), (0, 2), (1, 2))
#: the polish probes of one round (~1,500-3,500 rays) are worth spreading over threads
_PROBE_PARALLEL = 1024


def _polish_best(prob: _Problem, cands: list[_Candidate], prior_sigma: float | None,
                 base: np.ndarray) -> list[_Candidate]:
    """Polish the answer ``cands[0]`` and its strongest rival; returns them best first.

    The answer is always polished (so it has its Hessian: a polish never lowers a score); the
    rival only when a polish could lift it into the ambiguity test's reach
    (``ambiguity_loglik + _RIVAL_POLISH_MARGIN`` of the polished answer).
    """
    cfg = prob.cfg
    for k in range(min(2, len(cands))):
        if k and cands[k].score < cands[0].score - cfg.ambiguity_loglik - _RIVAL_POLISH_MARGIN:
            break
        cands[k] = _polish(prob, cands[k], prior_sigma, base)
    cands.sort(key=lambda c: -c.score)
    return cands


def _polish(prob: _Problem, cand: _Candidate, prior_sigma: float | None, base: np.ndarray,
            rounds: int = 3) -> _Candidate:
    """Escape the jagged local maxima that occlusion edges create on rough relief.

    Probes L (one batched ray cast) at +-1/2 and 1 (Laplace also 1/4) CRLB sigma along the
    bound's principal axes and their diagonals, and on a horizontal micro-lattice (radius
    :func:`_ring_radius`, step ``cfg.polish_step``, z from the DVL as in the search); if a
    probe beats the current point (by ``cfg.polish_min_gain``, Gaussian), refinement restarts
    there.  When none does, it climbs from the likeliest micro-lattice points outside p's
    99.9 % gate (:func:`_climb_rivals`): a better maximum found so is moved to, a lesser one is
    the nearby rival.  Returns the candidate moved to its polished maximum, with the
    iterations added, the whitened Hessian (3, 3) of L there from the final round's
    1/2-sigma probes (:func:`_hessian_from`) and the rival ``(loglik, point)`` (or None).
    After ``rounds`` moves a last round only judges: a better maximum outside the gate then
    comes back as the rival (an ambiguous fix).  A point the polish moved away from that lies
    outside the final gate is a rival too.

    ``base`` (bool (B,)): the rays before outlier rejection.  For Gaussian fits, rays of
    ``base`` that the candidate dropped as outliers still count in the probes' comparison
    with p, each at least ``beam_loglik_floor`` (as :func:`_fit_score` scores a fit):
    outliers decided at a point that was not yet the maximum otherwise lock the polish out of
    the maximum where they fit (on the shipped map, fixes 2-7 m off whose true maximum, 1-2 m
    away and up to 16 better in L, the active rays alone did not show).  A probe that wins so
    is refitted with outliers decided afresh (:func:`_fit_outliers`).
    """
    cfg = prob.cfg
    p, ev, active = cand.position, cand.ev, cand.active
    extra = 0
    # the maxima a move left behind, as (_fit_score, point): one outside the final gate is as
    # much a rival as one climbed from the lattice (a move to a better maximum 7-15 m away on
    # weak relief otherwise forgot the truth's, 3-6 below it)
    left: list[tuple[float, np.ndarray]] = []
    min_gain = 1e-6 if prob.laplace else cfg.polish_min_gain
    for rnd in range(rounds + 1):  # the last round only judges: it does not move p
        last = rnd == rounds
        pr = _probe(prob, p, ev, active, base, prior_sigma, min_gain)
        if not last and pr.best_r_ll > pr.cur + min_gain and pr.any_dropped:
            # a refit with the outliers decided afresh; kept only if its score is better
            refit = _fit_outliers(prob, pr.best_r, base, cfg)
            extra += refit.iterations
            if refit.score > pr.cur:
                left.append((_fit_score(ev, active, base, cfg), p))
                p, ev, active = refit.position, refit.ev, refit.active
                continue
        # otherwise the move over the same rays, when a probe beats p over them
        best = pr.best
        if last or not pr.best_ll > ev.loglik + min_gain:
            # no probe beats p: climb from the likeliest lattice points outside its gate
            rival, iters = _climb_rivals(prob, p, ev, active, pr.J_gate, pr.ring, cfg)
            extra += iters
            if last or rival is None or not rival[1].loglik > ev.loglik + min_gain:
                floors = cfg.beam_loglik_floor * int(np.count_nonzero(base & ~active))
                near = _nearby_rival(rival, left, p, pr.J_gate, floors)
                return _Candidate(_fit_score(ev, active, base, cfg), p, ev,
                                  cand.iterations + extra, cand.converged, active,
                                  _hessian_from(ev.loglik, pr.f_near, _HESSIAN_H), near)
            best = rival[0]  # a better maximum the probes only grazed: move there
        left.append((_fit_score(ev, active, base, cfg), p))
        p, ev, iters, _ = _refine(prob, best, active, cfg)
        extra += iters
    raise AssertionError("unreachable: the last round returns")


class _RingScores(NamedTuple):
    """The polish micro-lattice around a point, split by that point's 99.9 % gate."""

    inside: np.ndarray  # (K1, 3) points inside the gate
    inside_ll: np.ndarray  # (K1,) L, exact where above the point's L + polish gain
    outside: np.ndarray  # (K2, 3) points outside the gate: candidate rivals
    outside_ll: np.ndarray  # (K2,) L, exact where above ``floor``
    floor: float  # L(p) - ambiguity_loglik - _RIVAL_MARGIN: no rival starts below it


class _Probes(NamedTuple):
    """One polish round's probes around a point p."""

    cur: float  # p's score: L over the active rays, plus (Gaussian) the dropped rays' terms
    f_near: np.ndarray  # (18,) L at p + _hessian_offsets (1/2 sigma): the Hessian's probes
    J_gate: np.ndarray  # (3, 3) information of the reported covariance: the rival gate
    ring: _RingScores  # the micro-lattice
    best: np.ndarray | None  # the best probe over the active rays, and its L
    best_ll: float
    best_r: np.ndarray | None  # the best probe with the dropped rays' terms added, and that
    best_r_ll: float  # score (the same as best, best_ll when no ray is dropped)
    any_dropped: bool  # rays of the base set are dropped (and counted: Gaussian only)


def _with_dropped(prob: _Problem, dropped: np.ndarray, pts: np.ndarray,
                  vals: np.ndarray) -> np.ndarray:
    """``vals`` (K,), L of ``pts`` (K, 3) over the active rays, plus the terms of the rays
    ``dropped`` (indices), each floored at ``beam_loglik_floor``."""
    if dropped.size == 0 or pts.shape[0] == 0:
        return vals
    return vals + prob.loglik_many(pts, dropped, cap=True, depth=False)


def _probe(prob: _Problem, p: np.ndarray, ev: _Eval, active: np.ndarray, base: np.ndarray,
           prior_sigma: float | None, min_gain: float) -> _Probes:
    """Score the probes of one polish round around p (:func:`_polish`).

    Every probe of the round (the Hessian's, the 1-sigma ones, the micro-lattice) is scored
    in one batch, each with its own early-exit cutoff, and the dropped rays' terms of all of
    them in a second: a handful of kernel calls fewer per round than one batch per kind, with
    the same values, and one batch large enough for the caller's threads.
    """
    cfg = prob.cfg
    rows = _exit_order(prob, ev, np.flatnonzero(active))
    # Gaussian only: there the floor (-8) is the term at outlier_sigma (4), so the
    # score is estimate_fix's; for Laplace (floor at 5.7 sigma) see _ring_radius
    dropped = np.flatnonzero(base & ~active) if not prob.laplace else rows[:0]
    cur = float(_with_dropped(prob, dropped, p[None, :], np.array([ev.loglik]))[0])
    J = _information_at(prob, ev, active)
    w, v = np.linalg.eigh(_invert_information(J))
    axes = (v * np.sqrt(np.maximum(w, 0.0))).T  # rows: 1-sigma principal displacements
    # principal axes and their pairwise diagonals, both signs: at 1/2 sigma the points of
    # the curvature check (evaluated in full, so that the last round gives the Hessian),
    # at 1 sigma (and 1/4 for Laplace, whose L1 maximum is a kink the reweighted refinement
    # stops short of; Gaussian gains that close are below polish_min_gain anyway) with
    # early stopping
    dirs = [axes[0], axes[1], axes[2]]
    for i, j in _PAIRS:
        dirs += [(axes[i] + axes[j]) / math.sqrt(2.0), (axes[i] - axes[j]) / math.sqrt(2.0)]
    dirs = np.array(dirs)
    scales = (0.25, -0.25, 1.0, -1.0) if prob.laplace else (1.0, -1.0)
    near = p[None, :] + _hessian_offsets(axes, _HESSIAN_H)
    probes = p[None, :] + np.concatenate([k * dirs for k in scales])
    # the gate is the reported covariance's (for Laplace the bound times its scale): a
    # maximum inside it is covered by the fix's own uncertainty, not a rival
    J_gate = J / cfg.laplace_covariance_scale if prob.laplace else J
    ring = _polish_ring(cfg, _ring_radius(cfg, prior_sigma, w, widen=not prob.laplace))
    inside, outside = _ring_points(prob, p, J_gate, ring)
    # cutoffs: the Hessian's probes in full; the others need only show whether they beat p
    # (the dropped rays' terms are <= 0: an active sum below cur + min_gain cannot win);
    # points outside the gate may be rivals, scored down to L(p) - ambiguity_loglik -
    # _RIVAL_MARGIN
    floor = ev.loglik - cfg.ambiguity_loglik - _RIVAL_MARGIN
    sets = (near, probes, inside, outside)
    pts = np.concatenate(sets)
    cut = np.concatenate([np.full(len(near), -np.inf),
                          np.full(len(probes) + len(inside), cur + min_gain),
                          np.full(len(outside), floor)])
    vals = prob.loglik_many(pts, rows, cap=False, cutoff=cut, min_parallel=_PROBE_PARALLEL)
    vals_r = _with_dropped(prob, dropped, pts, vals)
    edges = np.cumsum([0] + [len(x) for x in sets])
    part = [slice(edges[k], edges[k + 1]) for k in range(4)]
    best, best_ll = None, -np.inf
    best_r, best_r_ll = None, -np.inf
    for sl in part:
        v_k, vr_k = vals[sl], vals_r[sl]
        if v_k.size and v_k.max() > best_ll:
            k = int(np.argmax(v_k))
            best, best_ll = pts[sl][k], v_k[k]
        if vr_k.size and vr_k.max() > best_r_ll:
            k = int(np.argmax(vr_k))
            best_r, best_r_ll = pts[sl][k], vr_k[k]
    lattice_pts = _RingScores(inside, vals[part[2]], outside, vals[part[3]], floor)
    return _Probes(cur, vals[part[0]], J_gate, lattice_pts, best, best_ll, best_r, best_r_ll,
                   dropped.size > 0)


def _exit_order(prob: _Problem, ev: _Eval, rows: np.ndarray) -> np.ndarray:
    """``rows`` (indices) reordered for the probes' early exits: the rays worst fitted at p
    (no hit first, then by |residual| / sigma, descending) first.

    A probe stops once its running sum falls below its cutoff (about L(p)); every term is
    <= 0, and the probes near p misfit the same rays as p does, so summing those first brings
    the running sum down to the cutoff after fewer rays.  Only the order of the sum changes
    (the values agree to rounding)."""
    e = np.abs(prob.ping.ranges[rows] - ev.t[rows]) / prob.effective(ev)[rows]
    key = np.where(np.isfinite(e), e, np.inf)
    return rows[np.argsort(-key, kind="stable")]


def _nearby_rival(rival, left: list[tuple[float, np.ndarray]], p: np.ndarray,
                  J_gate: np.ndarray, floors: float) -> tuple[float, np.ndarray] | None:
    """The polish's rival ``(L, point)``: the climbed one (``rival`` = (point, eval) or None),
    or a maximum the polish left behind (``left``, as (score, point)) outside p's gate with a
    higher L on p's rays (its score less ``floors``, the floors of p's dropped rays)."""
    near_rival = None if rival is None else (rival[1].loglik, rival[0])
    for sc, q in left:
        dq = q - p
        if (float(dq @ J_gate @ dq) > _GATE_3D
                and (near_rival is None or sc - floors > near_rival[0])):
            near_rival = (sc - floors, q)
    return near_rival


def _ring_points(prob: _Problem, p: np.ndarray, J: np.ndarray,
                 ring: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The micro-lattice ``ring`` (K, 2) around p (z from the DVL), as (points inside p's
    99.9 % gate of information ``J``, points outside), each (K_i, 3).  Points inside the gate
    only matter if they beat p; those outside may be rivals (see :func:`_climb_rivals`)."""
    if ring.shape[0] < 2:
        e3 = np.empty((0, 3))
        return e3, e3
    xy = p[None, :2] + ring
    cands = np.column_stack([xy, _candidate_z(prob, xy, p[2])])
    d = cands - p[None, :]
    far = np.einsum("ni,ij,nj->n", d, J, d) > _GATE_3D
    return cands[~far], cands[far]


def _ring_radius(cfg: FixConfig, prior_sigma: float | None, bound_eigs: np.ndarray,
                 widen: bool = True) -> float:
    """Radius (m) of the polish micro-lattice.

    At least ``polish_radius``, and (``widen``) at least ``_RING_GATE_SIGMAS`` times the
    current bound's largest sigma (eigenvalues ``bound_eigs``): the rivals the lattice looks
    for lie outside the fix's 99.9 % gate (4.03 sigma along that axis), so a lattice inside
    the gate finds none.  Laplace fits do not widen: every gain moves their polish (its
    maxima are kinks), and with the wider lattice and the dropped rays counted (see
    :func:`_polish`) 3 of their ok fixes were gross false ones (bench/efficiency.py, seed 2007:
    shipped map 2 of 698, 141 m search 1 of 485; none without).
    With a prior (largest horizontal sigma ``prior_sigma``) no more than the region where the
    maximum can lie, ``search_sigmas`` times the prior's and the bound's sigmas added in
    quadrature: beyond it a rival's prior density alone would exceed the ambiguity test's
    odds, and with an EKF's prior (decimetres) the lattice shrinks to a few points."""
    big = math.sqrt(max(float(np.max(bound_eigs)), 0.0))
    r = max(cfg.polish_radius, _RING_GATE_SIGMAS * big) if widen else cfg.polish_radius
    if prior_sigma is None:
        return r
    return min(r, cfg.search_sigmas * math.hypot(prior_sigma, big))


def _polish_ring(cfg: FixConfig, r: float) -> np.ndarray:
    """(K, 2) horizontal offsets (m) of the polish micro-lattice within radius ``r`` (just the
    centre when it is below one step).  The step is ``polish_step``, widened in proportion
    where ``r`` exceeds ``polish_radius`` (a broad bound: its maxima are as broad), so that
    the lattice keeps its ~29 points."""
    return _ring_offsets(float(cfg.polish_step), float(cfg.polish_radius), float(r))


def _ring_offsets(polish_step: float, polish_radius: float, r: float) -> np.ndarray:
    """:func:`_polish_ring` of these settings.  The radius varies from call to call, so
    only its square grid of steps (:func:`_ring_grid`) is cached."""
    step = polish_step * max(1.0, r / polish_radius) if polish_radius > 0 else polish_step
    n = int(math.floor(r / step + 1e-9)) if r > 0 else 0
    ring = _ring_grid(n) * step
    return ring[np.hypot(ring[:, 0], ring[:, 1]) <= r + 1e-9]


@lru_cache(maxsize=64)
def _ring_grid(n: int) -> np.ndarray:
    """((2n+1)^2, 2) integer offsets -n..n of a square grid, x fastest (read-only)."""
    g = np.arange(-n, n + 1, dtype=float)
    gx, gy = np.meshgrid(g, g)
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    grid.flags.writeable = False
    return grid


def _climb_rivals(prob: _Problem, p: np.ndarray, ev: _Eval, active: np.ndarray,
                  J: np.ndarray, ring: _RingScores, cfg: FixConfig):
    """The best maximum climbed from the micro-lattice outside p's 99.9 % gate.

    The search's starts are ``search_min_step`` or more apart, and on rough and on weak
    relief a second maximum a few sigma away, about as likely as p, is what puts a fix
    outside its gate.  Climbs (``search_iterations``) from the best two lattice points
    outside the gate of information ``J`` whose L is above ``ring.floor``.  Returns
    ``((point, eval), iterations)``, the point None when no climb ends outside the gate.
    """
    best = None
    iters = 0
    quick = cfg.short_climb()
    picks = [k for k in np.argsort(-ring.outside_ll)[:2] if ring.outside_ll[k] > ring.floor]
    climbed = _climbs(prob, lambda pr, k: _refine(pr, ring.outside[k], active, quick), picks)
    for q, evq, it, _ in climbed:
        iters += it
        dq = q - p
        if float(dq @ J @ dq) > _GATE_3D and (best is None or evq.loglik > best[1].loglik):
            best = (q, evq)
    return best, iters


def _hessian_offsets(axes: np.ndarray, h: float) -> np.ndarray:
    """(18, 3) displacements of the central-difference Hessian: rows ``axes`` (3, 3) are the
    1-sigma principal displacements; order: +-h a_i (i = 0, 1, 2), then for each pair (i, j)
    of ``_PAIRS``: h (a_i + a_j), h (a_i - a_j), -h (a_i - a_j), -h (a_i + a_j)."""
    st = h * axes
    pts = []
    for i in range(3):
        pts += [st[i], -st[i]]
    for i, j in _PAIRS:
        pts += [st[i] + st[j], st[i] - st[j], -st[i] + st[j], -st[i] - st[j]]
    return np.array(pts)


def _hessian_from(f0: float, f: np.ndarray, h: float) -> np.ndarray:
    """Whitened Hessian (3, 3) from L at the centre (f0) and at :func:`_hessian_offsets` (f)."""
    H = np.zeros((3, 3))
    for i in range(3):
        H[i, i] = (f[2 * i] - 2 * f0 + f[2 * i + 1]) / h**2
    for k, (i, j) in enumerate(_PAIRS):
        fpp, fpm, fmp, fmm = f[6 + 4 * k: 10 + 4 * k]
        H[i, j] = H[j, i] = (fpp - fpm - fmp + fmm) / (4 * h * h)
    return H


