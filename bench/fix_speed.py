"""Per-fix time of the ML fix, against the paper-style reference on the same pings, same run.

Issue 3 targets: local refinement p50 <= 5 ms, search from 141 m p50 <= 100 ms, local >= 100x
faster than the reference.

* local: ``estimate_fix`` without a prior covariance, started 3 m off (horizontal, random
  bearing; z off by N(0, 0.5) m);
* search: with a prior covariance of sigma 50 m (3 sigma = 150 m) started 141 m off;
* reference (the paper's route, implemented here): ranges by marching + Brent on scipy's
  ``RectBivariateSpline`` (``BathymetryMap.raycast_reference``), derivatives of each range by
  implicit differentiation at the Brent hit (slopes from the spline, DESIGN.md 3.4), and
  Polak-Ribière conjugate gradient on the Gaussian log-likelihood with a Brent line search,
  stopping when L changes by < 0.01 % (the paper's rule).  It starts from the same 3 m-off
  point as the local fix; it is slow, so it runs on the first ``--ref-pings`` pings only.

Pings: the paper's configuration (DESIGN.md 4) in the 'rough' region of maps/demo_bay.tif,
20 m above the seafloor, Gaussian range noise.  Times are wall-clock per call
(``time.perf_counter``) after a warm-up that compiles the numba kernels; the process CPU
time per call (``time.process_time``, all threads) is reported beside it, and the load average,
because wall times on a shared machine include other processes' time slices.

Run: ``.venv/bin/python bench/fix_speed.py [--pings 200] [--search-pings 60] [--ref-pings 8]``.
Writes bench/results/fix_speed.json.  Not part of the test run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numba  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import minimize_scalar  # noqa: E402

from _pings import REPO, demo_map, make_ping, true_positions  # noqa: E402
from bathy_fix.core.estimator import FixConfig, estimate_fix  # noqa: E402
from bathy_fix.core.terrain import DEMO_REGIONS  # noqa: E402

TARGETS = {"local_p50_ms": 5.0, "search_p50_ms": 100.0, "speedup": 100.0}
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pings", type=int, default=200, help="pings for the local fix (200)")
    ap.add_argument("--search-pings", type=int, default=60, help="pings for the search (60)")
    ap.add_argument("--ref-pings", type=int, default=8, help="pings for the reference (8)")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "fix_speed.json")
    args = ap.parse_args(argv)

    m = demo_map()
    rng = np.random.default_rng(args.seed)
    xmin, xmax, ymin, ymax = DEMO_REGIONS["rough"].bounds
    n = max(args.pings, args.search_pings, args.ref_pings)
    truths = true_positions(m, rng, n, (xmin + 40, xmax - 40, ymin + 40, ymax - 40))
    pings, starts, far_starts = [], [], []
    for truth in truths:
        ping, _ = make_ping(m, truth, rng)
        a = rng.uniform(0, 2 * np.pi)
        pings.append(ping)
        starts.append(truth + np.array([3 * math.cos(a), 3 * math.sin(a), rng.normal(0, 0.5)]))
        b = rng.uniform(0, 2 * np.pi)
        fs = truth + np.array([141 * math.cos(b), 141 * math.sin(b), rng.normal(0, 1.0)])
        if not m.contains(fs[0], fs[1]):
            fs = truth - np.array([141 * math.cos(b), 141 * math.sin(b), 0.0])
        far_starts.append(fs)
    cfg = FixConfig()
    prior = np.diag([50.0**2, 50.0**2, 4.0])

    # warm-up: compile every kernel the fix and the search use
    for k in range(3):
        estimate_fix(m, pings[k], starts[k], config=cfg)
        estimate_fix(m, pings[k], far_starts[k], prior, config=cfg)
        m.raycast_reference(starts[k][None, :] + pings[k].offsets[:2],
                            pings[k].directions[:2], max_range=REF_MAX_RANGE)

    load0 = os.getloadavg()
    local_t, local_c, local_fix = [], [], []
    for k in range(args.pings):
        c0, t0 = time.process_time(), time.perf_counter()
        f = estimate_fix(m, pings[k], starts[k], config=cfg)
        local_t.append(time.perf_counter() - t0)
        local_c.append(time.process_time() - c0)
        local_fix.append(f)
    search_t, search_c, search_ok = [], [], 0
    for k in range(args.search_pings):
        c0, t0 = time.process_time(), time.perf_counter()
        f = estimate_fix(m, pings[k], far_starts[k], prior, config=cfg)
        search_t.append(time.perf_counter() - t0)
        search_c.append(time.process_time() - c0)
        e = f.position - truths[k]
        search_ok += int(f.ok and e @ np.linalg.solve(f.covariance, e) <= 16.27)
    ref_t, ref_c, ref_rows = [], [], []
    for k in range(args.ref_pings):
        ref = Reference(m, pings[k])
        c0, t0 = time.process_time(), time.perf_counter()
        p, ll, it = ref.solve(starts[k])
        ref_t.append(time.perf_counter() - t0)
        ref_c.append(time.process_time() - c0)
        f = local_fix[k]
        d = p - f.position
        ref_rows.append(dict(ping=k, time_s=ref_t[-1], iterations=it, range_evals=ref.evals,
                             loglik_ref=ll, loglik_fast=f.loglik, status_fast=f.status,
                             diff_m=d.tolist(),
                             diff_sigma=float(math.sqrt(d @ np.linalg.solve(f.covariance, d)))))
        print(f"reference ping {k}: {ref_t[-1]:.1f} s, {it} CG iterations, {ref.evals} range "
              f"sweeps; vs fast fix {np.linalg.norm(d):.3f} m "
              f"({ref_rows[-1]['diff_sigma']:.2f} sigma), L {ll:.2f} vs {f.loglik:.2f}",
              flush=True)

    same = np.array(local_t[: args.ref_pings])
    same_c = np.array(local_c[: args.ref_pings])
    res = dict(
        numba_threads=numba.get_num_threads(), cpus=os.cpu_count(),
        loadavg_start=load0, loadavg_end=os.getloadavg(),
        local=dict(n=args.pings, p50_ms=pct(local_t, 50), p99_ms=pct(local_t, 99),
                   mean_ms=float(np.mean(local_t) * 1e3), cpu_p50_ms=pct(local_c, 50),
                   cpu_p99_ms=pct(local_c, 99),
                   ok_share=float(np.mean([f.ok for f in local_fix]))),
        search141=dict(n=args.search_pings, p50_ms=pct(search_t, 50), p99_ms=pct(search_t, 99),
                       mean_ms=float(np.mean(search_t) * 1e3), cpu_p50_ms=pct(search_c, 50),
                       cpu_p99_ms=pct(search_c, 99),
                       success_share=search_ok / max(args.search_pings, 1)),
        reference=dict(n=args.ref_pings, p50_ms=pct(ref_t, 50), p99_ms=pct(ref_t, 99),
                       cpu_p50_ms=pct(ref_c, 50), cpu_p99_ms=pct(ref_c, 99),
                       max_range=REF_MAX_RANGE, rows=ref_rows),
        local_same_pings_p50_ms=pct(same, 50),
        local_same_pings_cpu_p50_ms=pct(same_c, 50),
    )
    res["speedup_p50_same_pings"] = res["reference"]["p50_ms"] / res["local_same_pings_p50_ms"]
    res["speedup_cpu_p50_same_pings"] = (res["reference"]["cpu_p50_ms"]
                                         / res["local_same_pings_cpu_p50_ms"])
    res["speedup_p50_all_local"] = res["reference"]["p50_ms"] / res["local"]["p50_ms"]

    print()
    print(f"paper configuration, demo_bay 'rough' region, numba threads {res['numba_threads']}, "
          f"{res['cpus']} CPUs, load average {load0[0]:.2f} at start, "
          f"{res['loadavg_end'][0]:.2f} at end")
    print(f"{'estimator':34s} {'n':>5s} {'p50 ms':>10s} {'p99 ms':>10s} {'cpu p50':>10s} "
          f"{'cpu p99':>10s}")
    for name, r in (("local refinement (3 m off)", res["local"]),
                    ("search from 141 m (sigma 50 m)", res["search141"]),
                    ("reference: Brent ranges + PR-CG", res["reference"])):
        print(f"{name:34s} {r['n']:5d} {r['p50_ms']:10.2f} {r['p99_ms']:10.2f} "
              f"{r['cpu_p50_ms']:10.2f} {r['cpu_p99_ms']:10.2f}")
    print(f"local on the reference's pings: p50 {res['local_same_pings_p50_ms']:.2f} ms "
          f"(cpu {res['local_same_pings_cpu_p50_ms']:.2f}); speed-up (p50/p50) "
          f"{res['speedup_p50_same_pings']:.0f}x wall, {res['speedup_cpu_p50_same_pings']:.0f}x cpu")
    print(f"search success (ok and inside the 99.9 % gate): {100 * res['search141']['success_share']:.1f} %")
    print()
    verdicts = []
    for name, value, target, le in (
            ("local p50 (ms)", res["local"]["p50_ms"], TARGETS["local_p50_ms"], True),
            ("search p50 (ms)", res["search141"]["p50_ms"], TARGETS["search_p50_ms"], True),
            ("speed-up vs reference", res["speedup_p50_same_pings"], TARGETS["speedup"], False)):
        good = value <= target if le else value >= target
        verdicts.append(dict(check=name, value=value, target=target, met=bool(good)))
        print(f"  {'MET ' if good else 'MISS'} {name:26s} {value:10.2f} {'<=' if le else '>='} "
              f"{target}")
    res["targets"] = verdicts
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
