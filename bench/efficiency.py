"""Monte Carlo efficiency study of the single-ping ML fix at the paper's configuration.

Issue 3, "Shown by": on the shipped map (maps/demo_bay.tif, positions over the whole map) and
on rough relief (its 'rough' region), for Gaussian and Laplace data drawn from the model
(48-beam 15 deg cone, sigma = 0.05 range, DVL sigma 0.1 m, 20 m altitude):

* local fixes, started 3 m off horizontally (z off by N(0, 0.5) m), without a prior covariance
  (pure local refinement) and with a small one (sigma 3 m, so the search runs):
  empirical error second moment E[e e^T] of the ok fixes against the mean CRLB (trace ratio
  and per axis), mean / median NEES, bias, share declined (by status), share of false fixes
  (called ok but outside the 99.9 % chi^2(3) gate of the fix's own covariance);
* the search from 141 m and from 300 m off (random bearing; prior sigma = distance / 2.83 so
  that its 3-sigma ellipse covers the start), on the demo map's 'rough' region and on a
  synthetic relief twice as strong (:func:`relief_map`, RMS 4 m): success (ok and inside the
  gate), ok-but-wrong, declined.  Each far ping is also refined from the
  truth itself without a prior: the share of those fixes ok and inside the gate is the
  terrain's ceiling for the search (a ping whose own likelihood has a second maximum as good
  as the truth's is ambiguous wherever the search starts), and the likelier of the two
  maxima (the search's, the truth's) lying outside its gate shows pings on which the
  likelihood itself prefers a wrong place.  The far cases are also re-judged at lower
  ``ambiguity_loglik`` (the answers as they are; only the verdict of the last test changes).

* the top of the demo map's east channel wall and its edge onto the rough shelf with an
  INS-like prior (sigma 10 m, the start drawn from it: a search every ping) and gross outliers
  (1 % of beams, as the simulator draws them): the README's example mission had an ok fix
  16.8 m off there (issue 22, item 14).  Its figure is the false fixes (ok outside the gate).

``--baseline REV`` runs the estimator of a past revision on the same pings and starts too
(``_pings.reference_estimator``) and prints before -> after per case: the machine is shared,
so a before measured in another run is not comparable.

Targets (issue 3): trace ratio <= 1.15 on ok fixes; false fixes <= 0.5 % (shipped map),
<= 2 % (rough relief); success >= 99 % from 141 m and >= 95 % from 300 m on informative terrain.

Run: ``.venv/bin/python bench/efficiency.py [--pings 500] [--shipped-pings 6000]
[--far-pings 500] [--wall-pings 500] [--quick] [--baseline REV] [--only CASE]``.  The
shipped map gets more pings: ~88 % of them are over flat or weakly sloping floor
(``unobservable``): 6000 pings give ~750 ok fixes.  Writes bench/results/efficiency.json
(~20 min here; twice that with ``--baseline``).  Not part of the test run.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

from _pings import REPO, demo_map, make_ping, reference_estimator, true_positions  # noqa: E402
from bathy_fix.core.estimator import STATUSES, FixConfig, estimate_fix  # noqa: E402
from bathy_fix.core.estimator import range_sigmas  # noqa: E402
from bathy_fix.core.terrain import DEMO_ORIGIN, DEMO_REGIONS  # noqa: E402

GATE = float(stats.chi2.ppf(0.999, 3))
AMBIGUITY_SWEEP = (5.0, 3.0, 1.0, 0.0)  # ambiguity_loglik values the far cases are re-judged at
TARGETS = {"trace_ratio": 1.15, "false_shipped": 0.005, "false_rough": 0.02,
           "success_141": 0.99, "success_300": 0.95}


RELIEF_KEY = "relief4m"
# The top of the demo map's east channel wall and its edge onto the rough shelf (site
# u = x - x0 from 1700 to 2000 m; the wall proper, 1590-1760 m at 2-6 deg, gives 87 % of
# pings "unobservable" at 20 m altitude), where the README's example mission had an ok fix
# 16.8 m off (u = 1895 m): an INS-like prior (sigma 10 m, the start drawn from it, a search
# every ping) and gross outliers as the simulator makes them
WALL_BANDS = ((1700.0, 2000.0),)
WALL_PRIOR_SIGMA = 10.0
WALL_OUTLIER_FRACTION = 0.01  # per beam, range x U(0.3, 1.3) (core/sim.py's default model)


def relief_map():
    """Strongly informative terrain for the far cases: fractal relief of RMS 4 m (the rest
    :func:`bathy_fix.core.terrain.rough`'s defaults: seed 0, corner wavelength 60 m, 5 m
    grid) over 1400 x 1400 m, about twice the demo 'rough' region's relief.  Returns (map,
    bounds of the truths: the central 600 x 600 m, so that a start 300 m off is on the map)."""
    from bathy_fix.core.bathymetry import BathymetryMap
    from bathy_fix.core.terrain import rough

    t = rough(relief_m=4.0, extent=(1400.0, 1400.0))
    return (BathymetryMap.from_grid(t.x, t.y, t.z, crs="EPSG:32619"),
            (400.0, 1000.0, 400.0, 1000.0))


def wall_positions(m, rng, n):
    """(n, 3) positions in the bands :data:`WALL_BANDS` (site u; the middle 1200 m of the
    channel's length), ``ALTITUDE`` m above the seafloor."""
    x0, y0 = DEMO_ORIGIN
    bands = np.array(WALL_BANDS)
    width = bands[:, 1] - bands[:, 0]
    k = rng.choice(len(bands), n, p=width / width.sum())
    x = x0 + rng.uniform(bands[k, 0], bands[k, 1])
    y = y0 + rng.uniform(400.0, 1600.0, n)
    from _pings import ALTITUDE

    return np.column_stack([x, y, m.elevation(x, y) + ALTITUDE])


def inset(bounds, d):
    xmin, xmax, ymin, ymax = bounds
    return (xmin + d, xmax - d, ymin + d, ymax - d)


def with_outliers(ping, rng, fraction):
    """The ping with each sonar range a gross outlier (x U(0.3, 1.3), as core/sim.py draws
    them) with probability ``fraction``, its sigma taken at the new range."""
    if fraction <= 0:
        return ping
    from dataclasses import replace

    d = ping.ranges.copy()
    sonar = np.flatnonzero((ping.kinds == 0) & np.isfinite(d))
    out = sonar[rng.random(sonar.size) < fraction]
    d[out] *= rng.uniform(0.3, 1.3, out.size)
    sig = ping.sigmas.copy()
    sig[out] = range_sigmas(d[out], float(ping.range_cv[out[0]])) if out.size else sig[out]
    return replace(ping, ranges=d, sigmas=sig)


def run(m, truths, noise, rng, *, local_offset=None, far=None, prior_sigma=None,
        overrides=None, drawn=False, outliers=0.0, estimators=None):
    """One fix per truth.  Returns per-ping records (errors, covariances, statuses, times),
    one per estimator of ``estimators`` (name -> (estimate_fix, FixConfig class); default the
    working tree's), all on the same pings and starts.  ``overrides``: FixConfig fields to
    change from the defaults (``--set``).  ``drawn``: the start is drawn from the prior
    (truth + N(0, prior_sigma^2) horizontally) instead of ``local_offset`` / ``far`` off;
    ``outliers``: per-beam share of gross outliers (:func:`with_outliers`)."""
    estimators = estimators or {"new": (estimate_fix, FixConfig)}
    # the overrides are the working tree's (a past revision may lack the fields)
    cfgs = {k: fc(noise=noise, **((overrides or {}) if k == "new" else {}))
            for k, (_, fc) in estimators.items()}
    recs = {k: dict(errs=[], covs=[], status=[], times=[], info=[], ceiling=[], ml_wrong=[])
            for k in estimators}
    for truth in truths:
        ping, _ = make_ping(m, truth, rng, noise=noise)
        ping = with_outliers(ping, rng, outliers)
        a = rng.uniform(0.0, 2.0 * np.pi)
        dist = local_offset if far is None else far
        dz = rng.normal(0.0, 0.5) if far is None else rng.normal(0.0, 1.0)
        if drawn:
            dist = prior_sigma * math.sqrt(-2.0 * math.log(1.0 - rng.uniform()))  # Rayleigh
        # keep the start on the map (a prior off the map is bad input, status "off_map"):
        # the opposite bearing, then up to 8 bearings a quarter turn apart
        for b in a + np.array([0.0, np.pi, 0.5 * np.pi, 1.5 * np.pi, 0.25 * np.pi,
                               0.75 * np.pi, 1.25 * np.pi, 1.75 * np.pi]):
            start = truth + np.array([dist * math.cos(b), dist * math.sin(b), dz])
            if m.contains(start[0], start[1]):
                break
        cov = None if prior_sigma is None else np.diag([prior_sigma**2, prior_sigma**2,
                                                        max(1.0, dz * dz * 4)])
        for key, (fix_fn, _) in estimators.items():
            _one(recs[key], m, ping, truth, start, cov, cfgs[key], fix_fn, far is not None)
    return {k: dict(err=np.array(r["errs"]), cov=np.array(r["covs"]),
                    status=np.array(r["status"]), time=np.array(r["times"]), info=r["info"],
                    ceiling=np.array(r["ceiling"], dtype=bool),
                    ml_wrong=np.array(r["ml_wrong"], dtype=bool)) for k, r in recs.items()}


def _one(rec, m, ping, truth, start, cov, cfg, fix_fn, far):
    """One fix of ``ping`` from ``start`` (prior covariance ``cov``) into the record ``rec``."""
    f = fix_fn(m, ping, start, cov, config=cfg)
    if far:
        # the same ping refined from the truth itself, without a prior: what the terrain
        # allows this ping, whatever the search does (a ceiling of the far case's success)
        g = fix_fn(m, ping, truth, None, config=cfg)
        eg = g.position - truth
        rec["ceiling"].append(g.ok and float(eg @ np.linalg.solve(g.covariance, eg)) <= GATE)
        # the likelier of the two maxima (the search's answer, the truth's): outside its
        # gate, the likelihood itself points elsewhere, whatever finds or judges it
        h = f if f.loglik >= g.loglik else g
        eh = h.position - truth
        rec["ml_wrong"].append(float(eh @ np.linalg.solve(h.covariance, eh)) > GATE)
    rec["errs"].append(f.position - truth)
    rec["covs"].append(f.covariance)
    rec["status"].append(f.status)
    rec["times"].append(f.elapsed)
    rec["info"].append(dict(truth=truth.tolist(), start=start.tolist(), message=f.message,
                            runner_up_delta=f.runner_up_delta, fit_pvalue=f.fit_pvalue,
                            n_outliers=f.n_outliers, n_used=f.n_used))


def summarise(rec):
    n = len(rec["status"])
    ok = rec["status"] == "ok"
    e, c = rec["err"][ok], rec["cov"][ok]
    # every fix's NEES against its own covariance (the far cases' re-judgement needs the
    # declined ones too); the ok fixes' are the statistics below
    nees_all = np.array([x @ np.linalg.solve(cc, x) for x, cc in zip(rec["err"], rec["cov"])])
    nees = nees_all[ok]
    inside = nees <= GATE
    out = dict(n=n, n_ok=int(ok.sum()), share_ok=float(ok.mean()),
               declined={s: int(np.sum(rec["status"] == s)) for s in STATUSES
                         if s != "ok" and np.any(rec["status"] == s)},
               time_ms_p50=float(np.median(rec["time"]) * 1e3),
               time_ms_p99=float(np.percentile(rec["time"], 99) * 1e3))
    out["false"] = int(np.sum(~inside))
    idx_ok = np.flatnonzero(ok)
    worst = idx_ok[~inside][np.argsort(-nees[~inside])][:12]
    out["false_fixes"] = [dict(index=int(i), nees=float(nees[np.searchsorted(idx_ok, i)]),
                               error=rec["err"][i].tolist(),
                               sigmas=np.sqrt(np.diag(rec["cov"][i])).tolist(),
                               **rec["info"][i]) for i in worst]
    out["false_share_of_ok"] = float(np.mean(~inside)) if ok.any() else float("nan")
    out["false_share_of_all"] = float(np.sum(~inside) / n)
    out["false_gross_10m"] = int(np.sum(np.hypot(e[:, 0], e[:, 1]) > 10.0)) if ok.any() else 0
    # by the fix's own CRLB horizontal 1-sigma: where are the false fixes?
    sig_h = np.sqrt([np.linalg.eigvalsh(cc[:2, :2]).max() for cc in c]) if ok.any() else []
    sig_h = np.asarray(sig_h)
    out["by_sigma_h"] = {}
    for lo, hi in ((0.0, 1.0), (1.0, 2.0), (2.0, 5.0), (5.0, np.inf)):
        sel = (sig_h >= lo) & (sig_h < hi)
        if sel.any():
            out["by_sigma_h"][f"{lo:g}-{hi:g}"] = dict(
                n=int(sel.sum()), nees_mean=float(nees[sel].mean()),
                false_share=float(np.mean(~inside[sel])))
    out["success"] = float(np.sum(inside) / n)
    if rec["ceiling"].size:
        good = np.zeros(n, dtype=bool)
        good[idx_ok[inside]] = True
        out["ceiling"] = float(rec["ceiling"].mean())
        out["success_where_ceiling"] = float(good[rec["ceiling"]].mean())
        out["ml_wrong"] = float(rec["ml_wrong"].mean())
        # ambiguity_loglik is the estimator's last test: a fix declined `ambiguous` passed all
        # the others, so a lower threshold would have made it ok (its position unchanged; the
        # rival search, which also reads the threshold, is not re-run)
        delta = np.array([i["runner_up_delta"] if i["runner_up_delta"] is not None else np.inf
                          for i in rec["info"]], dtype=float)
        out["by_ambiguity_loglik"] = {}
        for thr in AMBIGUITY_SWEEP:
            called = ok | ((rec["status"] == "ambiguous") & (delta >= thr))
            good_t = called & (nees_all <= GATE)
            out["by_ambiguity_loglik"][f"{thr:g}"] = dict(
                success=float(good_t.mean()),
                false_share_of_ok=float((called & ~good_t).sum() / max(called.sum(), 1)))
    if ok.sum() >= 3:
        mse = e.T @ e / len(e)
        crl = c.mean(axis=0)
        out["trace_ratio"] = float(np.trace(mse) / np.trace(crl))
        out["axis_ratio"] = (np.diag(mse) / np.diag(crl)).tolist()
        ei, ci = e[inside], c[inside]
        if len(ei) >= 3:
            out["trace_ratio_inside_gate"] = float(np.trace(ei.T @ ei / len(ei))
                                                   / np.trace(ci.mean(axis=0)))
        out["crlb_sigma_mean"] = np.sqrt(np.diag(crl)).tolist()
        out["rms_error"] = np.sqrt(np.diag(mse)).tolist()
        out["nees_mean"] = float(nees.mean())
        out["nees_median"] = float(np.median(nees))
        out["nees_mean_inside_gate"] = float(nees[inside].mean()) if inside.any() else None
        out["bias"] = e.mean(axis=0).tolist()
        out["bias_se"] = (e.std(axis=0) / math.sqrt(len(e))).tolist()
    return out


def fmt_declined(d):
    return ",".join(f"{k}:{v}" for k, v in d.items()) or "-"


def parse_overrides(items) -> dict:
    """``["field=value", ...]`` -> FixConfig keyword arguments, typed like the defaults."""
    import dataclasses

    fields = {f.name: f for f in dataclasses.fields(FixConfig)}
    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or name not in fields:
            raise SystemExit(f"--set {item!r}: expected FIELD=VALUE with FIELD one of "
                             f"{sorted(fields)}")
        default = getattr(FixConfig(), name)
        if isinstance(default, str):
            out[name] = text
        elif isinstance(default, bool):
            out[name] = text.lower() in ("1", "true", "yes")
        elif isinstance(default, int):
            out[name] = int(text)
        else:  # float, or None (search_step)
            out[name] = float(text)
    FixConfig(**out)  # validate now, not after the first cases
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pings", type=int, default=500,
                    help="pings per local case on rough relief (500)")
    ap.add_argument("--shipped-pings", type=int, default=6000,
                    help="pings per local case on the shipped map (6000: only ~12 %% of them "
                         "give an ok fix, and 0.5 %% false needs several hundred ok fixes: "
                         "2000 pings had shown 2 false of 240 ok where 6000 showed 9 of 755)")
    ap.add_argument("--far-pings", type=int, default=500,
                    help="pings per 141 m / 300 m search case (500, as issue 3 asks of every "
                         "case, on the demo region and the synthetic relief)")
    ap.add_argument("--wall-pings", type=int, default=500,
                    help="pings of the channel-wall case (INS-like prior, outliers; 500)")
    ap.add_argument("--quick", action="store_true",
                    help="60 local / 30 far / 60 wall pings per case")
    ap.add_argument("--seed", type=int, default=2007)
    ap.add_argument("--only", default="", help="run only the cases whose name contains this")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a FixConfig default for an A/B run (repeatable), e.g. "
                         "--set search_beams=24")
    ap.add_argument("--baseline", default="", metavar="REV",
                    help="also run the estimator of git revision REV on the same pings and "
                         "starts (before/after in one run), e.g. --baseline main")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "efficiency.json")
    args = ap.parse_args(argv)
    overrides = parse_overrides(args.set)
    n_local, n_far = (60, 30) if args.quick else (args.pings, args.far_pings)
    n_walls = 60 if args.quick else args.wall_pings
    n_shipped = 240 if args.quick else args.shipped_pings
    estimators = {"new": (estimate_fix, FixConfig)}
    baseline_rev = ""
    if args.baseline:
        ref = reference_estimator(args.baseline)
        estimators["before"] = (ref.estimate_fix, ref.FixConfig)
        baseline_rev = ref.REVISION
        print(f"baseline: the estimator at {ref.REVISION[:10]} ({args.baseline}), same pings",
              flush=True)

    m = demo_map()
    xmin, ymin, xmax, ymax = m.bounds
    terrains = {
        "shipped": (xmin, xmax, ymin, ymax),  # the whole demo map (all its regions)
        "rough": DEMO_REGIONS["rough"].bounds,
    }
    # keep the 75 m-long beams mostly on the map
    terrains = {k: inset(b, 100.0 if k == "shipped" else 40.0) for k, b in terrains.items()}

    t_all = time.perf_counter()
    results = {}
    rows = []
    case_id = 0
    t_case = [time.perf_counter()]

    def record(key, recs):
        s = summarise(recs["new"])
        s["wall_s"] = time.perf_counter() - t_case[0]
        if "before" in recs:
            s["before"] = summarise(recs["before"])
        results[key] = s
        rows.append((key, s))
        if "before" in recs:
            rows.append((key + " [before]", s["before"]))
        print(f"done {key:34s} {s['wall_s']:.0f} s", flush=True)
        t_case[0] = time.perf_counter()
    for tname, bounds in terrains.items():
        for noise in ("gaussian", "laplace"):
            for mode, kw in (("local", dict(local_offset=3.0)),
                             ("local+prior3m", dict(local_offset=3.0, prior_sigma=3.0))):
                case_id += 1
                key = f"{tname}/{noise}/{mode}"
                if args.only not in key:
                    continue
                rng = np.random.default_rng([args.seed, case_id])
                truths = true_positions(m, rng, n_shipped if tname == "shipped" else n_local,
                                        bounds)
                record(key, run(m, truths, noise, rng, overrides=overrides,
                                estimators=estimators, **kw))
    far_maps = {"rough": (m, terrains["rough"])}
    if any(args.only in f"{RELIEF_KEY}/{n}/search{d}m" for n in ("gaussian", "laplace")
           for d in (141, 300)):
        far_maps[RELIEF_KEY] = relief_map()
    # the demo region's cases first: their seeds (case_id) as before the relief cases came
    for tname, noise, dist in [(t, n, d) for t in far_maps for n in ("gaussian", "laplace")
                               for d in (141.0, 300.0)]:
        case_id += 1
        key = f"{tname}/{noise}/search{int(dist)}m"
        if args.only not in key:
            continue
        fm, fb = far_maps[tname]
        rng = np.random.default_rng([args.seed, case_id])
        truths = true_positions(fm, rng, n_far, fb)
        record(key, run(fm, truths, noise, rng, far=dist, prior_sigma=dist / 2.83,
                        overrides=overrides, estimators=estimators))
    # the channel walls with an INS-like prior and gross outliers (the README mission's case)
    case_id += 1
    key = f"walls/gaussian/ins{WALL_PRIOR_SIGMA:g}m+outliers"
    if args.only in key:
        rng = np.random.default_rng([args.seed, case_id])
        truths = wall_positions(m, rng, n_walls)
        record(key, run(m, truths, "gaussian", rng, far=0.0, prior_sigma=WALL_PRIOR_SIGMA,
                        drawn=True, outliers=WALL_OUTLIER_FRACTION, overrides=overrides,
                        estimators=estimators))

    # ---- table
    print()
    print(f"paper configuration on maps/demo_bay.tif ({RELIEF_KEY}: synthetic relief of RMS "
          f"4 m, relief_map()); local: {n_shipped} (shipped) / {n_local} (rough) pings/case, "
          f"far: {n_far} pings/case; seed {args.seed}"
          + (f"; FixConfig overrides {overrides}" if overrides else ""))
    hdr = (f"{'case':34s} {'n':>4s} {'ok%':>6s} {'tr.ratio':>8s} {'x/y/z ratio':>17s} "
           f"{'NEES':>6s} {'med':>5s} {'false%ok':>8s} {'succ%':>6s} {'bias x,y,z (m)':>22s} "
           f"{'p50ms':>6s}  declined")
    print(hdr)
    print("-" * len(hdr))
    for key, s in rows:
        ar = s.get("axis_ratio")
        ars = "/".join(f"{v:.2f}" for v in ar) if ar else "-"
        b = s.get("bias")
        bs = ",".join(f"{v:+.3f}" for v in b) if b else "-"
        print(f"{key:34s} {s['n']:4d} {100 * s['share_ok']:6.1f} "
              f"{s.get('trace_ratio', float('nan')):8.3f} {ars:>17s} "
              f"{s.get('nees_mean', float('nan')):6.2f} {s.get('nees_median', float('nan')):5.2f} "
              f"{100 * s['false_share_of_ok']:8.2f} {100 * s['success']:6.1f} {bs:>22s} "
              f"{s['time_ms_p50']:6.1f}  {fmt_declined(s['declined'])}")

    # ---- against the targets
    print()
    print("targets (issue 3):")
    verdicts = []

    def check(name, value, target, le=True):
        good = value <= target if le else value >= target
        verdicts.append(dict(check=name, value=value, target=target,
                             relation="<=" if le else ">=", met=bool(good)))
        print(f"  {'MET ' if good else 'MISS'} {name:52s} {value:8.4f} "
              f"{'<=' if le else '>='} {target}")

    new_rows = [(k, v) for k, v in rows if not k.endswith("[before]")]
    for key, s in new_rows:
        if "search" in key or key.startswith("walls"):
            continue
        if "trace_ratio" in s:
            check(f"trace ratio {key}", s["trace_ratio"], TARGETS["trace_ratio"])
    for key, s in new_rows:
        if "search" in key:
            continue
        t = TARGETS["false_shipped"] if key.startswith("shipped") else TARGETS["false_rough"]
        check(f"false fixes (share of ok) {key}", s["false_share_of_ok"], t)
    for key, s in new_rows:
        if "search141" in key:
            check(f"success {key}", s["success"], TARGETS["success_141"], le=False)
        if "search300" in key:
            check(f"success {key}", s["success"], TARGETS["success_300"], le=False)
        if "ceiling" in s:
            print("       the same pings refined from the truth (no prior): "
                  f"{100 * s['ceiling']:.1f} % ok and inside the gate; the search succeeds on "
                  f"{100 * s['success_where_ceiling']:.1f} % of those; the likelier of the "
                  f"two maxima lies outside its gate on {100 * s['ml_wrong']:.1f} % of the pings")
            sweep = s["by_ambiguity_loglik"]
            print("       judged at ambiguity_loglik " + " / ".join(sweep) + ": success "
                  + " / ".join(f"{100 * v['success']:.1f}" for v in sweep.values())
                  + " %, false " + " / ".join(f"{100 * v['false_share_of_ok']:.2f}"
                                               for v in sweep.values()) + " % of ok")
    # No target, but a systematic error the bound cannot show and an EKF fusing many fixes
    # amplifies (the measured-range sigmas once put every Gaussian case 6-11 standard errors low)
    if any("before" in s for _, s in new_rows):
        print(f"\nbefore ({args.baseline}) -> after, same pings: ok / false (ok outside the "
              "99.9 % gate) / success % / p50 ms")
        for key, s in new_rows:
            b = s["before"]
            print(f"  {key:34s} ok {b['n_ok']:4d} -> {s['n_ok']:4d}   false {b['false']:3d} -> "
                  f"{s['false']:3d}   success {100 * b['success']:5.1f} -> "
                  f"{100 * s['success']:5.1f}   p50 {b['time_ms_p50']:7.1f} -> "
                  f"{s['time_ms_p50']:7.1f} ms")
    print("\nbias of the ok fixes in standard errors of the mean, x / y / z (beyond 3 marked *):")
    for key, s in rows:
        if "bias" in s:
            cells = [f"{b / se:+5.1f}{'*' if abs(b) > 3.0 * se else ' '}"
                     for b, se in zip(s["bias"], s["bias_se"])]
            print(f"  {key:34s} " + " ".join(cells))
    print("\nok fixes by their CRLB horizontal 1-sigma (m): n / mean NEES / false %")
    for key, s in rows:
        cells = [f"{b}: {v['n']}/{v['nees_mean']:.1f}/{100 * v['false_share']:.1f}"
                 for b, v in s.get("by_sigma_h", {}).items()]
        print(f"  {key:34s} " + "   ".join(cells) + f"   (gross > 10 m: {s['false_gross_10m']})")
    total = time.perf_counter() - t_all
    print(f"\ntotal wall time {total:.0f} s")

    try:
        commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"],
                                capture_output=True, text=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "-C", str(REPO), "status", "--porcelain",
                                     "bathy_fix/core"], capture_output=True,
                                    text=True).stdout.strip())
    except OSError:
        commit, dirty = "", None
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(dict(
        config=dict(pings=n_local, shipped_pings=n_shipped, far_pings=n_far,
                    wall_pings=n_walls, seed=args.seed,
                    baseline=baseline_rev,
                    quick=args.quick, overrides=overrides,
                    gate_chi2_3_999=GATE, local_start="3 m horizontal, z N(0, 0.5) m",
                    far_prior_sigma="distance / 2.83 (3 sigma covers the start)",
                    regions={k: list(v) for k, v in terrains.items()},
                    relief_terrain=("terrain.rough(relief_m=4.0, extent=(1400, 1400)), truths "
                                    "in x, y 400-1000 m"),
                    git_commit=commit, core_dirty=dirty),
        cases=results, targets=verdicts, wall_s=total), indent=1))
    out = args.out.resolve()
    print(f"wrote {out.relative_to(REPO) if out.is_relative_to(REPO) else out.name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
