"""Where the refinement starts: a lattice search over the prior's uncertainty region.

With a prior covariance, the likelihood is scored on a lattice over the prior's
``search_sigmas`` ellipse (each candidate's z from the DVL altitude, the depth measurement
or the prior), with each ray's contribution capped so that an occluded beam does not veto
the right place; the best well-separated candidates are climbed briefly and the best three
distinct maxima go on to the full refinement (:func:`_starts`).
"""

from __future__ import annotations

import math

import numpy as np

from .config import FixConfig
from .ping import DVL, SONAR
from .problem import _Problem
from .refine import _climbs, _inliers_at, _refine

__all__: list[str] = []

# search_max_step holds the lattice fine up to this many times search_max_candidates (a prior
# 3-sigma radius of ~500 m); beyond, the step coarsens again, so that one ping's search stays
# near a second instead of growing with the region's area without bound
_LATTICE_GROWTH_CAP = 16
#: with the screen, this many of each stage-2 ring's 25 points (on average) are cast exactly
_RING_CAST = 5


def _starts(prob: _Problem, p0: np.ndarray, cov0: np.ndarray | None, base: np.ndarray,
            prior_sigma: float | None):
    """Starts of the refinement from the prior ``p0`` (3,) and its covariance ``cov0``.

    Without a prior covariance, or when its region (``search_sigmas`` times its largest
    horizontal sigma ``prior_sigma``) lies within the polish's reach (``polish_radius``): the
    prior alone, its z taken from the DVL altitude below it unless the ping measures z (a
    wrong z otherwise dominates the first steps and can throw the fit metres sideways).
    Otherwise the lattice search's picks (:func:`_search`), each climbed briefly
    (:func:`_climb_starts`).

    Returns
    -------
    starts : list of (3,) ndarray, at most three, likeliest first
    others : list of ``(robust score, point)``, the other distinct climbed maxima: they are
        not refined further but still testify in the ambiguity test
    candidates : int, lattice candidates scored
    """
    cfg = prob.cfg
    start = p0.copy()
    if prob.ping.z is None:
        start[2] = _candidate_z(prob, p0[None, :2], p0[2])[0]
    if prior_sigma is None or not cfg.search_sigmas * prior_sigma > cfg.polish_radius:
        return [start], [], 0
    starts, candidates = _search(prob, p0, cov0, base)
    if not starts:
        return [start], [], candidates
    if len(starts) == 1:
        return starts, [], candidates
    starts, others = _climb_starts(prob, starts, base)
    return starts, others, candidates


def _climb_starts(prob: _Problem, starts: list[np.ndarray], base: np.ndarray):
    """A short climb (``search_iterations``) from every start (and where rays are grossly out
    at the start, a second one without them, :func:`_inliers_at`); the three best distinct
    maxima and the rest, as ``(robust score, point)``, best first.

    Ranked by the robust score (each ray's term floored at ``beam_loglik_floor``), which is
    what the full treatment's score comes to once outliers are dropped: by the plain L a gross
    outlier or two decide the ranking (the demo bag's 24 m false fix: the truth's climbs
    scored -346 with its outliers, -52.5 without, and were not refined).  Two maxima closer
    than 1 m are one.  The rest keep the robust score of their short climb (a lower bound of
    their maximum's): ranked by likelihood alone, a maximum the prior favours can sit below
    the best three.
    """
    cfg = prob.cfg
    quick = cfg.short_climb()

    def climb(pr: _Problem, s: np.ndarray) -> list[np.ndarray]:
        # the plain climb, and one without the rays grossly out at s
        out = [_refine(pr, s, base, quick)[0]]
        inliers = _inliers_at(pr, s, base)
        if inliers is not base:
            out.append(_refine(pr, s, inliers, quick)[0])
        return out

    peaks = np.array([q for qs in _climbs(prob, climb, starts) for q in qs])
    robust = prob.loglik_many(peaks, np.flatnonzero(base), cap=True)
    climbed = sorted(zip(robust.tolist(), peaks), key=lambda r: -r[0])
    kept: list[tuple[float, np.ndarray]] = []
    kept_xy = np.empty((len(climbed), 2))
    for ll_c, p in climbed:
        n = len(kept)
        if n == 0 or np.min(np.sum((kept_xy[:n] - p[:2]) ** 2, axis=1)) > 1.0:
            kept_xy[n] = p[:2]
            kept.append((ll_c, p))
    return [p for _, p in kept[:3]], kept[3:]


def _lattice(prior_xy: np.ndarray, cov_xy: np.ndarray, cfg: FixConfig):
    """(C, 2) lattice points inside the prior's search_sigmas ellipse (always incl. centre).

    The step is ``search_step``, or the finest step (not below ``search_min_step``) that keeps
    the lattice within ``search_max_candidates``, capped at ``search_max_step`` (but never
    more than ``_LATTICE_GROWTH_CAP`` times the candidates).  Returns (points, step).
    """
    k = cfg.search_sigmas
    half = k * np.sqrt(np.diag(cov_xy))
    area = math.pi * k * k * math.sqrt(max(np.linalg.det(cov_xy), 0.0))
    if cfg.search_step is not None:
        step = cfg.search_step
    else:
        step = min(cfg.search_max_step,
                   max(cfg.search_min_step, math.sqrt(area / cfg.search_max_candidates)))
        step = max(step, math.sqrt(area / (_LATTICE_GROWTH_CAP * cfg.search_max_candidates)))
    nx = int(np.ceil(half[0] / step))
    ny = int(np.ceil(half[1] / step))
    gx = np.arange(-nx, nx + 1) * step
    gy = np.arange(-ny, ny + 1) * step
    X, Y = np.meshgrid(gx, gy)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    inv = np.linalg.pinv(cov_xy)
    m2 = np.einsum("ni,ij,nj->n", pts, inv, pts)
    pts = pts[m2 <= k * k + 1e-9]
    return prior_xy[None, :] + pts, step


def _candidate_z(prob: _Problem, xy: np.ndarray, prior_z: float) -> np.ndarray:
    """z of each lattice candidate from the depth measurement, the DVL altitude, or the prior."""
    ping = prob.ping
    if ping.z is not None:
        return np.full(xy.shape[0], float(ping.z))
    dvl = np.flatnonzero((ping.kinds == DVL) & ping.valid)
    if dvl.size:
        k = dvl[0]
        off = ping.offsets[k]
        d = ping.directions[k]
        # The DVL ray points (nearly) straight down: its foot is below the DVL.
        foot = xy + off[None, :2] + ping.ranges[k] * d[None, :2]
        ground = prob.map.elevation(foot[:, 0], foot[:, 1])
        z = ground - ping.ranges[k] * d[2] - off[2]
        return np.where(np.isfinite(z), z, prior_z)
    return np.full(xy.shape[0], prior_z)


def _search(prob: _Problem, p0: np.ndarray, cov0: np.ndarray, base: np.ndarray):
    """Starts for refinement from a two-stage lattice over the prior's ellipse.

    Stage 1 scores a lattice of step s (see :func:`_lattice`) with up to ``search_beams`` sonar
    beams plus the other rays, tempered by ``blur = s / 2``, capped per ray and profiled over
    z, coarse to fine over the beams (:func:`_score_lattice`).  When s is coarser than
    ``1.25 search_min_step``, stage 2 re-scores a 5 x 5 lattice of step s / 2.5 around each of
    the best ``refine_top`` distinct stage-1 points with every ray.
    Returns (the best ``refine_top`` distinct points -- more, in proportion, when the lattice
    exceeds ``search_max_candidates`` -- and the number of candidates scored).
    """
    cfg = prob.cfg
    ping = prob.ping
    xy, step = _lattice(p0[:2], cov0[:2, :2], cfg)
    cands = np.column_stack([xy, _candidate_z(prob, xy, p0[2])])
    sonar = np.flatnonzero(base & (ping.kinds == SONAR))
    if sonar.size > cfg.search_beams:
        sonar = sonar[np.linspace(0, sonar.size - 1, cfg.search_beams).round().astype(int)]
    others = np.flatnonzero(base & (ping.kinds != SONAR))
    prof = ping.z is None  # a depth measurement pins z; otherwise profile over it
    scores, dz = _score_lattice(prob, cands, sonar, others, 0.5 * step, prof)
    if prof:
        cands[:, 2] += dz
    # A lattice held at search_max_step beyond search_max_candidates covers a wider region
    # with as many look-alike maxima per area: its starts grow in proportion (from 300 m off,
    # 26,500 candidates and 12 starts missed the truth's maximum in 3 of 200 pings, each then
    # a gross false fix; bench/efficiency.py --seed 11)
    top = max(cfg.refine_top,
              round(cfg.refine_top * cands.shape[0] / cfg.search_max_candidates))
    if step <= 1.25 * cfg.search_min_step:
        pick = _pick_distinct(cands, scores, top, max(step, 5.0))
        return [cands[i] for i in pick], cands.shape[0]
    pick = _pick_distinct(cands, scores, 2 * top, 1.5 * step)
    fine = step / 2.5
    g = np.arange(-2, 3) * fine
    gx, gy = np.meshgrid(g, g)
    ring = np.column_stack([gx.ravel(), gy.ravel()])
    xy2 = (cands[pick, None, :2] + ring[None, :, :]).reshape(-1, 2)
    cands2 = np.column_stack([xy2, _candidate_z(prob, xy2, p0[2])])
    # every ray: these few candidates decide each pick's peak; with the screen only a fifth
    # of them (five per pick, on average) are cast
    all_sonar = np.flatnonzero(base & (ping.kinds == SONAR))
    scores2, dz2 = _score_lattice(prob, cands2, all_sonar, others, 0.5 * fine, prof,
                                  coarse=cfg.search_screen, keep=_RING_CAST * pick.size)
    if prof:
        cands2[:, 2] += dz2
    pick2 = _pick_distinct(cands2, scores2, top, max(step, 5.0))
    return [cands2[i] for i in pick2], cands.shape[0] + cands2.shape[0]


def _coarse_keep(cfg: FixConfig, n: int) -> int:
    """How many of ``n`` lattice candidates the coarse stage of :func:`_score_lattice` keeps.

    ``search_coarse_keep`` of the first ``search_max_candidates``, a third of that share of
    the rest (a wider region has more look-alike places, but not in proportion: the truth's
    best lattice point ranked at worst 59th of 2,289 (INS prior sigma 18 m), 318th of 6,000
    (141 m off) and 99th of 25,900 (300 m off) on 8 beams, rough relief, 160 pings), and at
    least ``20 refine_top``."""
    c_max = cfg.search_max_candidates
    k = cfg.search_coarse_keep * (min(n, c_max) + max(n - c_max, 0) / 3.0)
    return min(n, max(math.ceil(k), 20 * cfg.refine_top))


def _score_lattice(prob: _Problem, cands: np.ndarray, sonar: np.ndarray, others: np.ndarray,
                   blur: float, prof: bool, coarse: bool = True,
                   keep: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Robust (capped, tempered by ``blur``) scores (C,) of the lattice ``cands`` (C, 3) over
    the sonar beams ``sonar`` and the other rays ``others`` (indices), and their z shifts
    (C,) (zeros unless ``prof``, the z profile).

    Coarse to fine (``coarse``): every candidate is first scored on ``search_coarse_beams``
    of the ``sonar`` beams (evenly chosen; all when 0 or more) and the other rays, by the
    sounding screen (``search_screen``, :mod:`bathy_fix.core.soundings`: no ray cast) or by
    exact casts, and only the best ``keep`` (default :func:`_coarse_keep`) are cast
    exactly on every ray; the rest score -inf.  With the screen the lattice costs about
    ``keep x (beams + 1)`` ray casts; the screen's ends cost about a sixth of a cast each.
    """
    cfg = prob.cfg
    rows = np.union1d(sonar, others)
    n = cands.shape[0]

    def score(c: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if prof:
            return prob.loglik_many(c, r, cap=True, blur=blur, profile_z=True)
        return prob.loglik_many(c, r, cap=True, blur=blur), np.zeros(c.shape[0])

    keep = _coarse_keep(cfg, n) if keep is None else min(keep, n)
    n_coarse = cfg.search_coarse_beams
    if not coarse or keep >= n or not (cfg.search_screen or 0 < n_coarse < sonar.size):
        return score(cands, rows)
    first_rows = rows
    if 0 < n_coarse < sonar.size:
        first_rows = np.union1d(
            sonar[np.linspace(0, sonar.size - 1, n_coarse).round().astype(int)], others)
    if cfg.search_screen:
        first, _ = prob.screen_many(cands, first_rows, blur, prof)
    else:
        first, _ = score(cands, first_rows)
    best = np.argpartition(-first, keep - 1)[:keep]
    scores = np.full(n, -np.inf)
    dz = np.zeros(n)
    scores[best], dz[best] = score(cands[best], rows)
    return scores, dz


def _pick_distinct(cands: np.ndarray, scores: np.ndarray, k: int, radius: float) -> np.ndarray:
    """Indices of the k best candidates at least ``radius`` apart (greedy suppression).

    Each pick suppresses every candidate within ``radius`` of it at once (one vectorised
    distance per pick, not one per pair: the search hands over thousands of candidates).
    """
    finite = np.flatnonzero(np.isfinite(scores))  # (the coarse stage leaves most at -inf)
    order = finite[np.argsort(-scores[finite], kind="stable")]
    xy = cands[order, :2]
    alive = np.ones(order.size, dtype=bool)
    chosen: list[int] = []
    j = 0
    while len(chosen) < k:
        rest = np.flatnonzero(alive[j:])
        if rest.size == 0:
            break
        j += int(rest[0])
        chosen.append(int(order[j]))
        alive &= np.sum((xy - xy[j]) ** 2, axis=1) >= radius * radius
        j += 1
    return np.array(chosen, dtype=int)

