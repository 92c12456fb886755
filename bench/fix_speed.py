"""Per-fix time of the ML fix: before/after in one run, 1 and 2 threads, and the paper's route.

Issue 17 targets: closed loop (an EKF-like prior) p50 <= 2 ms; an INS-like open-loop prior
(sigma 18 m, a search every ping) p50 <= 20 ms; search from 141 m (prior sigma 75 m) p50 <=
50 ms.  Issue 3's: local refinement p50 <= 5 ms, >= 100x faster than the paper's route.

Cases, on the same pings for every estimator (each ping run by every variant in turn, so that
the load of a shared machine falls on all alike):

* closed: prior sigma 0.7 m horizontally (0.3 m in z), the start drawn from it (no search:
  its 3-sigma region lies within the polish's reach);
* local: no prior covariance, started 3 m off (horizontal, random bearing; z off by
  N(0, 0.5) m);
* ins: prior sigma 18 m, the start drawn from it (an open-loop replay's INS prior);
* search141: prior sigma 75 m, started 141 m off.

Variants (their order rotating from ping to ping: the first on a ping pays for the caches):
the working tree's estimator with ``FixConfig(threads=1)`` and ``threads=2``, and
the estimator of ``--baseline`` (default: the merge base with main;
``_pings.reference_estimator``) the same way when it has ``FixConfig.threads``, else with
numba's threads set to 1 and 2 (its only parallel batches were lattices of 4,096 rays or
more).  A second pass repeats the closed and ins cases
with the other core kept busy by a spinning process this bench starts (a shared vehicle
computer).  Results are bit-identical across thread counts; the bench counts the fixes
that differ.

Reference (the paper's route, implemented here): ranges by marching + Brent on scipy's
``RectBivariateSpline`` (``BathymetryMap.raycast_reference``), derivatives of each range by
implicit differentiation at the Brent hit (slopes from the spline, docs/design.md 3.4), and
Polak-Ribière conjugate gradient on the Gaussian log-likelihood with a Brent line search,
stopping when L changes by < 0.01 % (the paper's rule).  It starts from the same 3 m-off point
as the local fix; it is slow, so it runs on the first ``--ref-pings`` pings only.

Pings: the paper's configuration (48-beam 15 deg cone, sigma = 0.05 range, DVL sigma 0.1 m)
in the 'rough' region of maps/demo_bay.tif, 20 m above the seafloor, Gaussian range noise.
Times are wall-clock per call (``Fix.elapsed``) after a warm-up that compiles the numba
kernels; ratios are paired (the same ping's times) medians; the process CPU time per call (all
threads) is reported beside it, and the load average, because wall times on a shared machine
include other processes' time slices.

Run: ``.venv/bin/python bench/fix_speed.py [--pings 200] [--search-pings 40] [--ref-pings 8]
[--baseline REV] [--no-busy]``.  Writes bench/results/fix_speed.json.  Not part of the test
run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numba  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import minimize_scalar  # noqa: E402

from _pings import (REPO, baseline_fixer, current_fixer, demo_map, make_ping,  # noqa: E402
                    reference_estimator, true_positions)
from bathy_fix.core.terrain import DEMO_REGIONS  # noqa: E402

#: issue 17 (closed, ins, search141) and issue 3 (local, speed-up) targets
TARGETS = {"closed_p50_ms": 2.0, "ins_p50_ms": 20.0, "search141_p50_ms": 50.0,
           "local_p50_ms": 5.0, "speedup": 100.0}
REF_MAX_RANGE = 200.0  # the cone's ranges here are 40-120 m


class Reference:
    """The paper's estimator: Brent ranges + implicit derivatives + Polak-Ribière CG."""

    def __init__(self, m, ping):
        self.m = m
        self.ping = ping
        self.rows = np.flatnonzero(ping.valid)
        self.d = ping.ranges[self.rows]
        self.w = 1.0 / ping.sigmas[self.rows] ** 2
        self.evals = 0

    def ranges(self, p):
        o = p[None, :] + self.ping.offsets[self.rows]
        dirs = self.ping.directions[self.rows]
        t = self.m.raycast_reference(o, dirs, max_range=REF_MAX_RANGE)
        self.evals += 1
        return t, o, dirs

    def loglik(self, p):
        t, _, _ = self.ranges(p)
        e = np.where(np.isfinite(t), self.d - t, 0.0)
        # a ray that does not hit costs as much as a 4-sigma residual
        e2w = np.where(np.isfinite(t), e * e * self.w, 16.0)
        return -0.5 * float(np.sum(e2w))

    def loglik_grad(self, p):
        t, o, dirs = self.ranges(p)
        hit = np.isfinite(t)
        pts = o + np.where(hit, t, 0.0)[:, None] * dirs
        g = self.m.gradient(pts[:, 0], pts[:, 1])  # (n, 2) slopes at the hits
        D = g[:, 0] * dirs[:, 0] + g[:, 1] * dirs[:, 1] - dirs[:, 2]
        jac = np.column_stack([-g[:, 0], -g[:, 1], np.ones_like(D)]) / D[:, None]
        use = hit & (D > 1e-6) & np.all(np.isfinite(jac), axis=1)
        e = np.where(use, self.d - t, 0.0)
        ll = -0.5 * float(np.sum(np.where(use, e * e * self.w, 16.0)))
        grad = ((self.w * e)[use, None] * jac[use]).sum(axis=0)
        return ll, grad

    def solve(self, p0, max_iter=60):
        p = np.asarray(p0, dtype=float).copy()
        ll, g = self.loglik_grad(p)
        dirn = g.copy()
        it = 0
        for it in range(1, max_iter + 1):
            nd = float(np.linalg.norm(dirn))
            if nd < 1e-12:
                break
            u = dirn / nd
            res = minimize_scalar(lambda a: -self.loglik(p + a * u), bounds=(0.0, 20.0),
                                  method="bounded", options={"xatol": 1e-4})
            q = p + res.x * u
            ll_q, g_q = self.loglik_grad(q)
            if ll_q < ll:
                break
            change = abs(ll_q - ll) / max(abs(ll), 1e-12)
            beta = max(0.0, float(g_q @ (g_q - g)) / max(float(g @ g), 1e-300))
            dirn = g_q + beta * dirn
            p, ll, g = q, ll_q, g_q
            if change < 1e-4:
                break
        return p, ll, it


def pct(a, q):
    return float(np.percentile(np.asarray(a) * 1e3, q))


CASES = ("closed", "local", "ins", "search141")
PRIORS = {"closed": 0.7, "local": None, "ins": 18.0, "search141": 75.0}


def make_cases(m, rng, truths):
    """Per case: the start of every ping and the prior covariance (or None)."""
    starts = {k: [] for k in CASES}
    for truth in truths:
        a = rng.uniform(0, 2 * np.pi)
        starts["local"].append(truth + np.array([3 * math.cos(a), 3 * math.sin(a),
                                                 rng.normal(0, 0.5)]))
        starts["closed"].append(truth + np.r_[rng.normal(0, 0.7, 2), rng.normal(0, 0.3)])
        starts["ins"].append(on_map(m, truth, truth + np.r_[rng.normal(0, 18.0, 2),
                                                            rng.normal(0, 1.0)]))
        b = rng.uniform(0, 2 * np.pi)
        starts["search141"].append(on_map(m, truth, truth + np.array(
            [141 * math.cos(b), 141 * math.sin(b), rng.normal(0, 1.0)])))
    covs = {"closed": np.diag([0.49, 0.49, 0.09]), "local": None,
            "ins": np.diag([18.0**2, 18.0**2, 4.0]), "search141": np.diag([75.0**2, 75.0**2,
                                                                            4.0])}
    return starts, covs


def on_map(m, truth, start):
    """``start``, or its mirror through the truth when it is off the map."""
    return start if m.contains(start[0], start[1]) else 2 * truth - start


def variants(ref, busy: bool):
    """name -> fix function (bmap, ping, start, cov) of every variant timed."""
    out = {"before@1": baseline_fixer(ref, 1), "new@1": current_fixer(1),
           "before@2": baseline_fixer(ref, 2), "new@2": current_fixer(2)}
    return {f"{k} busy": v for k, v in out.items()} if busy else out


def time_cases(m, pings, truths, starts, covs, fixers, counts):
    """{case: {variant: dict(times, good, fixes)}}, every ping of a case run by every
    variant in turn."""
    out = {}
    for case, n in counts.items():
        res = {v: dict(times=[], cpu=[], good=0, fixes=[]) for v in fixers}
        names = list(fixers)
        for k in range(n):
            # the order rotates from ping to ping: the first variant on a ping pays for
            # bringing its map cells into the caches
            for v in names[k % len(names):] + names[: k % len(names)]:
                fix = fixers[v]
                c0 = time.process_time()
                f = fix(m, pings[k], starts[case][k], covs[case])
                res[v]["cpu"].append(time.process_time() - c0)
                e = f.position - truths[k]
                res[v]["times"].append(f.elapsed)
                res[v]["good"] += int(f.ok and e @ np.linalg.solve(f.covariance, e) <= 16.27)
                res[v]["fixes"].append(f)
        out[case] = res
    return out


def summary(res, n):
    base = np.array(res[[k for k in res if k.startswith("before@1")][0]]["times"])
    rows = {}
    for v, r in res.items():
        t = np.array(r["times"])
        rows[v] = dict(n=n, p50_ms=pct(t, 50), p99_ms=pct(t, 99),
                       cpu_p50_ms=pct(r["cpu"], 50),
                       ratio_to_before1=float(np.median(t / base)),
                       success_share=r["good"] / max(n, 1))
    # fixes that differ between 1 and 2 threads (they must not)
    for tag in ("new", "before"):
        one = [k for k in res if k.startswith(f"{tag}@1")]
        two = [k for k in res if k.startswith(f"{tag}@2")]
        if one and two:
            a, b = res[one[0]]["fixes"], res[two[0]]["fixes"]
            rows[f"{tag}_differ_1_vs_2"] = sum(
                not (np.array_equal(x.position, y.position) and x.status == y.status)
                for x, y in zip(a, b))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pings", type=int, default=200,
                    help="pings of the closed-loop and local cases (200)")
    ap.add_argument("--search-pings", type=int, default=40,
                    help="pings of the ins and 141 m search cases (40)")
    ap.add_argument("--ref-pings", type=int, default=8, help="pings for the reference (8)")
    ap.add_argument("--baseline", default="", metavar="REV",
                    help="revision timed as 'before' (default: git merge-base HEAD main)")
    ap.add_argument("--no-busy", action="store_true", help="skip the busy-core pass")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "fix_speed.json")
    args = ap.parse_args(argv)

    ref = reference_estimator(args.baseline)
    m = demo_map()
    rng = np.random.default_rng(args.seed)
    xmin, xmax, ymin, ymax = DEMO_REGIONS["rough"].bounds
    n = max(args.pings, args.search_pings, args.ref_pings)
    truths = true_positions(m, rng, n, (xmin + 40, xmax - 40, ymin + 40, ymax - 40))
    pings = [make_ping(m, t, rng)[0] for t in truths]
    starts, covs = make_cases(m, rng, truths)
    counts = {"closed": args.pings, "local": args.pings, "ins": args.search_pings,
              "search141": args.search_pings}

    # warm-up: compile every kernel the fixes and the search use, both revisions
    for k in range(2):
        for fix in variants(ref, False).values():
            for case in CASES:
                fix(m, pings[k], starts[case][k], covs[case])
        m.raycast_reference(starts["local"][k][None, :] + pings[k].offsets[:2],
                            pings[k].directions[:2], max_range=REF_MAX_RANGE)

    load0 = os.getloadavg()
    timed = time_cases(m, pings, truths, starts, covs, variants(ref, False), counts)
    busy_timed = {}
    if not args.no_busy:
        spin = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            busy_counts = {"closed": args.pings // 2, "ins": args.search_pings // 2}
            busy_timed = time_cases(m, pings, truths, starts, covs, variants(ref, True),
                                    busy_counts)
        finally:
            spin.kill()
            spin.wait()
    load1 = os.getloadavg()

    ref_t, ref_rows = [], []
    local_new = timed["local"]["new@1"]
    for k in range(args.ref_pings):
        paper = Reference(m, pings[k])
        t0 = time.perf_counter()
        p, ll, it = paper.solve(starts["local"][k])
        ref_t.append(time.perf_counter() - t0)
        f = local_new["fixes"][k]
        d = p - f.position
        ref_rows.append(dict(ping=k, time_s=ref_t[-1], iterations=it, range_evals=paper.evals,
                             loglik_ref=ll, loglik_fast=f.loglik, status_fast=f.status,
                             diff_m=d.tolist(),
                             diff_sigma=float(math.sqrt(d @ np.linalg.solve(f.covariance, d)))))
        print(f"paper's route, ping {k}: {ref_t[-1]:.1f} s, {it} CG iterations, {paper.evals} "
              f"range sweeps; vs fast fix {np.linalg.norm(d):.3f} m "
              f"({ref_rows[-1]['diff_sigma']:.2f} sigma), L {ll:.2f} vs {f.loglik:.2f}",
              flush=True)

    res = dict(baseline=ref.REVISION, numba_threads=numba.config.NUMBA_NUM_THREADS,
               cpus=os.cpu_count(), loadavg_start=load0, loadavg_end=load1,
               cases={c: summary(timed[c], counts[c]) for c in timed},
               busy={c: summary(busy_timed[c], len(busy_timed[c]["new@1 busy"]["times"]))
                     for c in busy_timed})
    same = np.array(local_new["times"][: args.ref_pings])
    res["paper_route"] = dict(n=args.ref_pings, p50_ms=pct(ref_t, 50), max_range=REF_MAX_RANGE,
                              rows=ref_rows, local_same_pings_p50_ms=pct(same, 50))
    res["speedup_p50_same_pings"] = res["paper_route"]["p50_ms"] / pct(same, 50)

    print()
    print(f"paper configuration, demo_bay 'rough' region; before = {ref.REVISION[:10]}; "
          f"{res['cpus']} CPUs, numba pool {res['numba_threads']}; load average "
          f"{load0[0]:.2f} at start, {load1[0]:.2f} at end")
    hdr = (f"{'case':11s} {'variant':16s} {'n':>4s} {'p50 ms':>8s} {'p99 ms':>8s} "
           f"{'cpu p50':>8s} {'/before@1':>9s} {'success':>8s}")
    print(hdr)
    print("-" * len(hdr))
    for group in (res["cases"], res["busy"]):
        for case, rows in group.items():
            for v, r in rows.items():
                if isinstance(r, dict):
                    succ = f"{100 * r['success_share']:7.1f}%" if case != "local" else "       -"
                    print(f"{case:11s} {v:16s} {r['n']:4d} {r['p50_ms']:8.2f} "
                          f"{r['p99_ms']:8.2f} {r['cpu_p50_ms']:8.2f} "
                          f"{r['ratio_to_before1']:9.3f} {succ}")
            diffs = {k: v for k, v in rows.items() if k.endswith("_differ_1_vs_2")}
            print(f"{'':11s} fixes differing between 1 and 2 threads: {diffs}")
    print(f"paper's route p50 {res['paper_route']['p50_ms']:.0f} ms; local fix on its pings "
          f"{res['paper_route']['local_same_pings_p50_ms']:.2f} ms: speed-up "
          f"{res['speedup_p50_same_pings']:.0f}x")
    print()
    verdicts = []
    best = {c: min(r["p50_ms"] for k, r in res["cases"][c].items()
                   if isinstance(r, dict) and k.startswith("new"))
            for c in res["cases"]}
    for name, value, target, le in (
            ("closed loop p50 (ms), best of 1/2 threads", best["closed"],
             TARGETS["closed_p50_ms"], True),
            ("ins prior p50 (ms), best of 1/2 threads", best["ins"], TARGETS["ins_p50_ms"],
             True),
            ("search 141 m p50 (ms), best of 1/2 threads", best["search141"],
             TARGETS["search141_p50_ms"], True),
            ("local p50 (ms), best of 1/2 threads", best["local"], TARGETS["local_p50_ms"],
             True),
            ("speed-up vs the paper's route", res["speedup_p50_same_pings"], TARGETS["speedup"],
             False)):
        good = value <= target if le else value >= target
        verdicts.append(dict(check=name, value=value, target=target, met=bool(good)))
        print(f"  {'MET ' if good else 'MISS'} {name:44s} {value:10.2f} {'<=' if le else '>='} "
              f"{target}")
    res["targets"] = verdicts
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1))
    out = args.out.resolve()
    print(f"wrote {out.relative_to(REPO) if out.is_relative_to(REPO) else out.name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
