"""How well the search's coarse stage ranks the truth: the sounding screen against exact casts.

The coarse stage of the search lattice keeps only its best ``search_coarse_keep`` share for
exact casts, so what matters is the rank of the truth's lattice point (the best-scoring
lattice point within 0.75 lattice steps of the truth) among all candidates.  For each case
the same pings and lattices are scored by

* ``exact12``: exact ray casts on 12 of the 24 search beams (the coarse stage before the
  screen, ``search_screen: false, search_coarse_beams: 12``);
* ``screen24``: the sounding screen on all 24 search beams (the default);
* ``screen24_1``: the same with one Newton step instead of two;

each profiled over z and tempered as the search does.  Printed: the rank as a share of the
lattice (p50, p90, max), the share the coarse stage keeps, and the time per lattice.

Cases (rough region of maps/demo_bay.tif, 20 m above the seafloor, the paper's
configuration; pings of ``_pings.make_ping``): an INS-like prior (sigma 18 m, start drawn
from it), and starts 141 m and 300 m off with prior sigma = distance / 2.83 (as
bench/efficiency.py's far cases).

Run: ``.venv/bin/python bench/screen_ranks.py [--pings 60] [--seed 2007]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _pings import demo_map, make_ping, true_positions  # noqa: E402
from bathy_fix.core.estimator import FixConfig  # noqa: E402
from bathy_fix.core.estimator import search as S  # noqa: E402
from bathy_fix.core.estimator.ping import SONAR  # noqa: E402
from bathy_fix.core.estimator.problem import _Problem  # noqa: E402
from bathy_fix.core.terrain import DEMO_REGIONS  # noqa: E402


def _cases(m, rng, truths):
    """case -> (starts, prior covariance)."""
    out = {}
    s18 = [t + np.r_[rng.normal(0, 18.0, 2), rng.normal(0, 1.0)] for t in truths]
    out["ins18"] = (s18, np.diag([18.0**2, 18.0**2, 4.0]))
    for dist in (141.0, 300.0):
        starts = []
        for t in truths:
            b = rng.uniform(0, 2 * math.pi)
            starts.append(t + np.array([dist * math.cos(b), dist * math.sin(b),
                                        rng.normal(0, 1.0)]))
        sig = dist / 2.83
        out[f"far{dist:.0f}"] = (starts, np.diag([sig**2, sig**2, 4.0]))
    for name, (starts, cov) in out.items():
        out[name] = ([s if m.contains(s[0], s[1]) else 2 * t - s
                      for s, t in zip(starts, truths)], cov)
    return out


def _scorers(prob, cands, rows12, rows24, blur):
    return {
        "exact12": lambda: prob.loglik_many(cands, rows12, cap=True, blur=blur,
                                            profile_z=True)[0],
        "screen24": lambda: prob.screen_many(cands, rows24, blur, True, 2)[0],
        "screen24_1": lambda: prob.screen_many(cands, rows24, blur, True, 1)[0],
    }


def _ranks(m, ping, truth, start, cov, cfg, times):
    """{scorer: rank share} for one ping, or None when no lattice point is near the truth."""
    prob = _Problem(m, ping, cfg)
    prob = prob.with_sigmas(prob.widen(ping.sigmas))
    base = ping.valid.copy()
    xy, step = S._lattice(start[:2], cov[:2, :2], cfg)
    cands = np.column_stack([xy, S._candidate_z(prob, xy, start[2])])
    sonar = np.flatnonzero(base & (ping.kinds == SONAR))
    sel = sonar[np.linspace(0, sonar.size - 1, cfg.search_beams).round().astype(int)]
    others = np.flatnonzero(base & (ping.kinds != SONAR))
    rows12 = np.union1d(sel[np.linspace(0, sel.size - 1, 12).round().astype(int)], others)
    rows24 = np.union1d(sel, others)
    near = np.flatnonzero(np.hypot(*(cands[:, :2] - truth[:2]).T) <= 0.75 * step)
    if near.size == 0:
        return None, cands.shape[0]
    out = {}
    for name, fn in _scorers(prob, cands, rows12, rows24, 0.5 * step).items():
        t0 = time.perf_counter()
        sc = fn()
        times[name].append(time.perf_counter() - t0)
        out[name] = float(np.sum(sc > sc[near].max())) / cands.shape[0]
    return out, cands.shape[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pings", type=int, default=60)
    ap.add_argument("--seed", type=int, default=2007)
    args = ap.parse_args(argv)
    m = demo_map()
    rng = np.random.default_rng(args.seed)
    xmin, xmax, ymin, ymax = DEMO_REGIONS["rough"].bounds
    truths = true_positions(m, rng, args.pings, (xmin + 40, xmax - 40, ymin + 40, ymax - 40))
    pings = [make_ping(m, t, rng)[0] for t in truths]
    cfg = FixConfig(threads=1)
    print(f"truth's rank in the coarse stage, % of the lattice; {args.pings} pings, seed "
          f"{args.seed}")
    print(f"{'case':8s} {'scorer':11s} {'cands':>6s} {'kept %':>7s} {'p50':>6s} {'p90':>6s} "
          f"{'max':>6s} {'ms/lattice':>10s}")
    for case, (starts, cov) in _cases(m, rng, truths).items():
        ranks = {k: [] for k in ("exact12", "screen24", "screen24_1")}
        times = {k: [] for k in ranks}
        n = 0
        for ping, truth, start in zip(pings, truths, starts):
            r, n = _ranks(m, ping, truth, start, cov, cfg, times)
            if r is not None:
                for k, v in r.items():
                    ranks[k].append(v)
        kept = 100.0 * S._coarse_keep(cfg, n) / n
        for k, v in ranks.items():
            v = 100.0 * np.array(v)
            print(f"{case:8s} {k:11s} {n:6d} {kept:7.1f} {np.median(v):6.2f} "
                  f"{np.percentile(v, 90):6.2f} {v.max():6.2f} "
                  f"{1e3 * np.median(times[k]):10.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
