"""Search cost against the prior region's size: before/after in one run.

Issue 17 asks for a search whose cost grows slower than the prior region's area.  For each
prior sigma (horizontal, both axes; z sigma 2 m) the same pings are fixed by the working
tree's estimator and by the estimator of ``--baseline`` (default: the merge base with main;
``_pings.reference_estimator``), each ping by every variant in turn (the order rotating), on
``--threads`` threads.  The start is drawn from the prior (mirrored through the truth when
it falls off the map); pings are those of bench/fix_speed.py (the paper's configuration in
the 'rough' region of maps/demo_bay.tif, 20 m above the seafloor).

Printed per sigma and variant: lattice candidates, p50 time per fix, p50 time per lattice
candidate, the share of fixes ok and inside the 99.9 % gate of the truth, and, per variant,
the slope of log(time) against log(area) over the sigmas (1 = in proportion to the area).

Run: ``.venv/bin/python bench/search_scaling.py [--sigmas 10 18 35 75 150] [--pings 12]
[--threads 1] [--baseline REV]``.  Writes bench/results/search_scaling.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _pings import (REPO, baseline_fixer, current_fixer, demo_map, make_ping,  # noqa: E402
                    reference_estimator, true_positions)
from bathy_fix.core.terrain import DEMO_REGIONS  # noqa: E402

GATE_3D = 16.27  # chi-square 3 dof, 99.9 %


def _fixers(ref, threads: int):
    return {"before": baseline_fixer(ref, threads), "new": current_fixer(threads)}


def _run(m, pings, truths, rng, sigma, fixers):
    cov = np.diag([sigma**2, sigma**2, 4.0])
    starts = []
    for t in truths:
        s = t + np.r_[rng.normal(0, sigma, 2), rng.normal(0, 1.0)]
        starts.append(s if m.contains(s[0], s[1]) else 2 * t - s)
    out = {v: dict(times=[], cands=[], good=0) for v in fixers}
    names = list(fixers)
    for k, (ping, truth, start) in enumerate(zip(pings, truths, starts)):
        for v in names[k % len(names):] + names[: k % len(names)]:
            f = fixers[v](m, ping, start, cov)
            e = f.position - truth
            out[v]["times"].append(f.elapsed)
            out[v]["cands"].append(f.candidates)
            out[v]["good"] += int(f.ok and e @ np.linalg.solve(f.covariance, e) <= GATE_3D)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sigmas", type=float, nargs="+", default=[10.0, 18.0, 35.0, 75.0, 150.0])
    ap.add_argument("--pings", type=int, default=12)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--baseline", default="", metavar="REV")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "search_scaling.json")
    args = ap.parse_args(argv)
    ref = reference_estimator(args.baseline)
    m = demo_map()
    rng = np.random.default_rng(args.seed)
    xmin, xmax, ymin, ymax = DEMO_REGIONS["rough"].bounds
    truths = true_positions(m, rng, args.pings, (xmin + 40, xmax - 40, ymin + 40, ymax - 40))
    pings = [make_ping(m, t, rng)[0] for t in truths]
    fixers = _fixers(ref, args.threads)
    for fix in fixers.values():  # compile / load every kernel both estimators use
        fix(m, pings[0], truths[0] + [20.0, 0.0, 0.0], np.diag([30.0**2, 30.0**2, 4.0]))
    load0 = os.getloadavg()
    rows = []
    for sigma in args.sigmas:
        res = _run(m, pings, truths, rng, sigma, fixers)
        for v, r in res.items():
            t = np.array(r["times"]) * 1e3
            c = np.array(r["cands"], dtype=float)
            area = np.pi * (3.0 * sigma) ** 2
            rows.append(dict(sigma=sigma, variant=v, area_m2=area, candidates=float(np.median(c)),
                             p50_ms=float(np.median(t)),
                             us_per_candidate=float(np.median(t * 1e3 / np.maximum(c, 1))),
                             success=r["good"] / len(t)))
    load1 = os.getloadavg()
    print(f"search cost by prior sigma; before = {ref.REVISION[:10]}; {args.threads} thread(s); "
          f"{args.pings} pings each; load {load0[0]:.2f} at start, {load1[0]:.2f} at end")
    hdr = (f"{'sigma m':>8s} {'variant':8s} {'area m2':>9s} {'cands':>7s} {'p50 ms':>8s} "
           f"{'us/cand':>8s} {'new/before':>10s} {'success':>8s}")
    print(hdr)
    print("-" * len(hdr))
    by = {(r["sigma"], r["variant"]): r for r in rows}
    for r in rows:
        ratio = r["p50_ms"] / by[(r["sigma"], "before")]["p50_ms"]
        print(f"{r['sigma']:8.0f} {r['variant']:8s} {r['area_m2']:9.0f} {r['candidates']:7.0f} "
              f"{r['p50_ms']:8.2f} {r['us_per_candidate']:8.2f} {ratio:10.3f} "
              f"{100 * r['success']:7.1f}%")
    slopes = {}
    for v in fixers:
        a = np.log([by[(s, v)]["area_m2"] for s in args.sigmas])
        t = np.log([by[(s, v)]["p50_ms"] for s in args.sigmas])
        slopes[v] = float(np.polyfit(a, t, 1)[0])
        print(f"{v}: time grows as area^{slopes[v]:.2f} over sigma {args.sigmas[0]:g}-"
              f"{args.sigmas[-1]:g} m")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(dict(baseline=ref.REVISION, threads=args.threads,
                                        loadavg=[load0, load1], rows=rows, slopes=slopes),
                                   indent=1))
    out = args.out.resolve()
    print(f"wrote {out.relative_to(REPO) if out.is_relative_to(REPO) else out.name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
