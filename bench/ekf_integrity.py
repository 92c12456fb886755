"""The EKF on simulated missions with inputs it was not tuned on: depth, datum, faults.

Simulator (:mod:`bathy_fix.core.sim`: lawnmower over a region of maps/demo_bay.tif, 12 m
altitude so the vehicle climbs and dives with the relief) -> fixes from the per-ping pipeline
(:class:`bathy_fix.core.pipeline.FixPipeline`, INS prior, every ping) -> the EKF driven by
:class:`bathy_fix.core.ekf_runner.EkfRunner` at 10 Hz, as ekf_node and replay drive it, each
ok fix delivered ``--latency`` s after its stamp.

The fixes are computed once per seed and cached (``--cache``): the estimator takes the
vehicle's z from the DVL altitude and the map, not from the INS z, and the variants below only
change what the *EKF* receives (the INS stream, and for the clock step / false fixes the fix
stream):

========================  =======================================================================
variant                   what the EKF gets
========================  =======================================================================
``baseline``              the simulator's INS: twist with heave, pose z = depth (sigma 0.05 m)
``no_heave``              the twist's vertical component removed (level attitude while the
                          vehicle follows the relief: ``v' = R^T (u_x, u_y, 0)``)
``no_heave_datum2``       and the INS z 2 m above the map's datum (depth datum offset)
``no_heave_datum2_tide``  and a 0.5 m semi-diurnal tide on the INS z (at its steepest)
``z_unmeasured``          INS pose covariance all zeros (z "not measured"), heave-free twist
``start_50m``             INS position 50 m east for the whole mission, pose covariance 1 m^2
``dropout_5s``            no INS message for 5 s at mid-mission
``clock_step_100s``       every stamp (INS and fixes) 100 s later from mid-mission on
``false_tiny_fix``        two extra fixes 50 m off claiming 1e-12 m^2 (at 3 s and mid-mission)
========================  =======================================================================

Prints, per variant: ok fixes given, accepted (fully / x-y only), horizontal RMSE of the fixes
and of the EKF (all outputs, and after the first 60 s), their ratio, the EKF's median
horizontal error, vertical RMSE, mean 3-D NEES of the EKF outputs (all, after 60 s; with the
covariance as published), re-initialisations, clock steps, output share per health state.

``--region demo`` flies the demo mission instead (:func:`bathy_fix.core.sim.demo_config`,
the track of bags/demo, 20 m altitude); ``--seeds N`` repeats over seeds ``seed .. seed+N-1``
and prints the mean of each column; ``--ekf key=value`` sets an
:class:`~bathy_fix.core.ekf.EkfConfig` field (e.g. ``decouple_fix_vertical=false``).

Run (from the repository):  PYTHONPATH=. .venv/bin/python bench/ekf_integrity.py [--seed 0]
    [--duration 600] [--variants baseline,no_heave,...] [--region demo --seeds 8]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from bathy_fix.core import sim as S
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.core.ekf_runner import EkfRunner, FixSample, InsSample, RunnerConfig
from bathy_fix.core.frames import quat_to_matrix

VARIANTS = ("baseline", "no_heave", "no_heave_datum2", "no_heave_datum2_tide", "z_unmeasured",
            "start_50m", "dropout_5s", "clock_step_100s", "false_tiny_fix")


def mission(args):
    bmap = BathymetryMap.from_file(args.map)
    if args.region == "demo":
        return bmap, S.simulate(bmap, S.demo_config(args.duration), seed=args.seed)
    from bathy_fix.core.terrain import DEMO_REGIONS

    r = DEMO_REGIONS[args.region]
    margin, spacing = 50.0, 50.0
    leg = (r.ymax - r.ymin) - 2 * margin
    turn = math.pi * spacing / 2
    n = max(1, math.ceil((args.speed * args.duration + turn + 1.0) / (leg + turn)))
    path = S.lawnmower((r.xmin + margin, r.ymin + margin), 0.0, leg, spacing, n)
    cfg = S.SimConfig(path=path, duration=args.duration, speed=args.speed,
                      altitude=args.altitude)
    return bmap, S.simulate(bmap, cfg, seed=args.seed)


def fixes_of(bmap, sim, cache: Path):
    """(t, position (3,), covariance (3, 3)) of the ok fixes, computed once per mission."""
    if cache.exists():
        d = np.load(cache)
        return d["t"], d["p"], d["C"], int(d["n_pings"])
    from bathy_fix.core.pipeline import FixPipeline, PipelineConfig

    pipe = FixPipeline(bmap, PipelineConfig())
    ts, ps, cs, n = [], [], [], 0
    t0 = time.perf_counter()
    for ev in sim.events():
        if isinstance(ev, S.InsOdom):
            pipe.add_ins(ev.t, ev.position, ev.orientation, ev.pose_covariance)
        elif isinstance(ev, S.DvlAltitude):
            pipe.add_dvl(ev.t, ev.altitude)
        elif isinstance(ev, S.SonarScan):
            n += 1
            angles = ev.angle_min + ev.angle_increment * np.arange(len(ev.ranges))
            out = pipe.process_scan(ev.t, ev.ranges, angles)
            if out.ok:
                ts.append(out.stamp)
                ps.append(out.fix.position)
                cs.append(out.fix.covariance)
    print(f"# fixes: {len(ts)} ok of {n} pings in {time.perf_counter() - t0:.0f} s "
          f"(cached in {cache})")
    t, p, C = np.array(ts), np.array(ps).reshape(-1, 3), np.array(cs).reshape(-1, 3, 3)
    np.savez(cache, t=t, p=p, C=C, n_pings=n)
    return t, p, C, n


def ins_stream(sim, variant: str, t_mid: float):
    """The EKF's INS samples for a variant, with the stamp shift to apply (clock step)."""
    out = []
    amp, omega = 0.5, 2 * math.pi / (12.42 * 3600)
    for ev in sim.events():
        if not isinstance(ev, S.InsOdom):
            continue
        v, p, pc = ev.velocity.copy(), ev.position.copy(), ev.pose_covariance.copy()
        if variant.startswith("no_heave") or variant == "z_unmeasured":
            R = quat_to_matrix(ev.orientation)
            u = R @ v
            u[2] = 0.0
            v = R.T @ u
        if variant.startswith("no_heave_datum2"):
            p[2] += 2.0
        if variant == "no_heave_datum2_tide":
            p[2] -= amp * math.sin(omega * ev.t)        # a rising tide reads shallower
        if variant == "z_unmeasured":
            pc = np.zeros((6, 6))
        if variant == "start_50m":
            p[0] += 50.0
            pc[:3, :3] = np.eye(3)
        if variant == "dropout_5s" and t_mid <= ev.t < t_mid + 5.0:
            continue
        t = ev.t + (100.0 if variant == "clock_step_100s" and ev.t >= t_mid else 0.0)
        out.append(InsSample(t, v, ev.orientation, p, pc[:3, :3], pc[3:, 3:],
                             ev.angular_velocity, ev.twist_covariance))
    return out


def run_variant(sim, fixes, variant: str, args) -> dict:
    t_fix, p_fix, C_fix, _ = fixes
    t_mid = 0.5 * args.duration
    ins = ins_stream(sim, variant, t_mid)
    shift = (lambda t: t + 100.0 if t >= t_mid else t) if variant == "clock_step_100s" \
        else (lambda t: t)
    fx = [(shift(t) + args.latency, FixSample(shift(t), p, C))
          for t, p, C in zip(t_fix, p_fix, C_fix)]
    if variant == "false_tiny_fix":
        for tf in (3.0, t_mid):
            truth = sim.truth(np.array([tf])).position[0]
            fx.append((tf + args.latency, FixSample(tf, truth + [50.0, 0, 0], np.eye(3) * 1e-12)))
    fx.sort(key=lambda e: e[0])
    runner = EkfRunner(RunnerConfig(ekf=args.ekf_config, rate=10.0))
    outs, j = [], 0
    results = []
    for s in ins:
        while j < len(fx) and fx[j][0] <= s.t:
            results.append(runner.add_fix(fx[j][1]))
            j += 1
        outs += runner.add_ins(s)
    t = np.array([o.t for o in outs])
    t_true = np.where(t >= t_mid + 100.0, t - 100.0, t) if variant == "clock_step_100s" else t
    truth = sim.truth(t_true).position
    e = np.array([o.position for o in outs]) - truth
    nees = np.array([v @ np.linalg.solve(o.pose_covariance[:3, :3], v) for v, o in zip(e, outs)])
    eh = np.hypot(e[:, 0], e[:, 1])
    steady = t_true >= 60.0
    fe = p_fix - sim.truth(t_fix).position
    d = runner.diagnostics()
    health = [getattr(o, "health", "ok") for o in outs]

    def rms(a):
        return float(np.sqrt(np.mean(np.square(a)))) if len(a) else math.nan

    return dict(
        variant=variant, fixes=len(t_fix), accepted=d["fixes_accepted"],
        horizontal_only=d.get("fixes_horizontal_only", 0), rejected=d["fixes_rejected"],
        fix_rmse=rms(np.hypot(fe[:, 0], fe[:, 1])), ekf_rmse=rms(eh),
        ekf_rmse_steady=rms(eh[steady]), ekf_z_rmse=rms(e[:, 2]),
        ekf_median=float(np.median(eh)),
        nees=float(np.mean(nees)), nees_steady=float(np.mean(nees[steady])),
        reinit=d.get("reinitializations", 0), clock_steps=d.get("clock_steps", 0),
        health={h: health.count(h) / len(health) for h in ("ok", "degraded", "lost")},
        finite=bool(np.all(np.isfinite(e))), offset=d.get("vertical_offset"),
        by_reason=d["fix_rejected_by_reason"])


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--speed", type=float, default=1.5)
    ap.add_argument("--altitude", type=float, default=12.0)
    ap.add_argument("--latency", type=float, default=0.3, help="fix delivery delay, s")
    ap.add_argument("--map", default="maps/demo_bay.tif")
    ap.add_argument("--region", default="rough")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--cache",
                    default=str(Path(tempfile.gettempdir()) / "bathy_fix_ekf_integrity"),
                    help="folder for the cached fixes")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--ekf", action="append", default=[], metavar="KEY=VALUE",
                    help="an EkfConfig field for the EKF (repeatable)")
    args = ap.parse_args(argv)
    args.ekf_config = ekf_config(args.ekf)
    rows = []
    seed0 = args.seed
    for seed in range(seed0, seed0 + args.seeds):
        args.seed = seed
        rows += one_mission(args)
    if args.seeds > 1:
        print(f"# mean over seeds {seed0}..{seed0 + args.seeds - 1}")
        for v in args.variants.split(","):
            rs = [r for r in rows if r["variant"] == v]
            print(f"{v:22s} " + " ".join(f"{k} {np.mean([r[k] for r in rs]):.3f}" for k in (
                "accepted", "fix_rmse", "ekf_median", "ekf_rmse_steady", "ekf_z_rmse",
                "nees_steady")))
    return rows


def ekf_config(items):
    from dataclasses import fields

    from bathy_fix.core.ekf import EkfConfig

    kinds = {f.name: f.type for f in fields(EkfConfig)}
    kw = {}
    for item in items:
        key, _, value = item.partition("=")
        if key not in kinds:
            raise SystemExit(f"--ekf {item}: no EkfConfig field {key!r}")
        kw[key] = (value.lower() in ("1", "true", "yes")) if kinds[key] in ("bool", bool) \
            else (value if kinds[key] in ("str", str) else float(value))
    return EkfConfig(**kw)


def one_mission(args) -> list[dict]:
    bmap, sim = mission(args)
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    fixes = fixes_of(bmap, sim, cache / (f"fixes_{args.region}_{args.duration:g}_"
                                         f"{args.altitude:g}_{args.seed}.npz"))
    print(f"# {args.region}, {args.duration:g} s at {args.speed} m/s, altitude "
          f"{args.altitude:g} m, seed {args.seed}: {len(fixes[0])} ok fixes of {fixes[3]} pings")
    print(f"{'variant':22s} {'acc':>5s} {'xy':>4s} {'rej':>4s} {'fix':>6s} {'EKF':>6s} "
          f"{'EKF60':>6s} {'ratio':>5s} {'med':>5s} {'z':>6s} {'NEES':>7s} {'NEES60':>7s} "
          f"{'re':>3s} {'clk':>3s}  health ok/deg/lost   offset")
    rows = []
    for v in args.variants.split(","):
        r = run_variant(sim, fixes, v, args)
        rows.append(r)
        h = r["health"]
        off = "-" if r["offset"] is None else f"{r['offset']:+.2f}"
        print(f"{v:22s} {r['accepted']:5d} {r['horizontal_only']:4d} {r['rejected']:4d} "
              f"{r['fix_rmse']:6.2f} {r['ekf_rmse']:6.2f} {r['ekf_rmse_steady']:6.2f} "
              f"{r['ekf_rmse_steady'] / r['fix_rmse']:5.2f} {r['ekf_median']:5.2f} "
              f"{r['ekf_z_rmse']:6.2f} {r['nees']:7.1f} {r['nees_steady']:7.2f} "
              f"{r['reinit']:3d} {r['clock_steps']:3d}"
              f"  {h['ok']:.2f}/{h['degraded']:.2f}/{h['lost']:.2f}   {off}"
              + ("" if r["finite"] else "  NON-FINITE"))
    return rows


if __name__ == "__main__":
    main()
