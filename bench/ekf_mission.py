"""1-hour simulated mission: TrnEkf (terrain fixes + INS) against INS dead reckoning alone.

A self-contained kinematic simulation (no map, no ray casting: the fixes are drawn from their
claimed CRLB-like covariance) so that the filter can be judged on its own:

- lawnmower at 1.5 m/s (legs ``--leg`` m, spacing ``--spacing`` m), INS at 10 Hz;
- INS error: heading bias (1.5 deg) and DVL scale error (2.5 %) plus random walks of both and
  velocity white noise; roughly 1 % of the distance travelled over the hour;
- fixes every ``--fix-period`` s with a CRLB-like covariance (horizontal ellipse 0.55-1.1 m
  1-sigma, median near 0.8 m; vertical 0.3 m), delivered ``--latency`` s late (the estimator
  takes time) and stamped with the ping time; ``--false-rate`` of them displaced by 50 m while
  claiming the same small covariance;
- depth sensor at 1 Hz, sigma 0.1 m.

Prints horizontal RMSE of the EKF and of the INS alone, the final INS error, mean NEES
(position, dim 3, and full state, dim 5, sampled at 1 Hz), fixes accepted / rejected, run time.

``--real-fixes``: instead, the whole chain on a map (default maps/demo_bay.tif): the mission
simulator (:mod:`bathy_fix.core.sim`: lawnmower over the map, its INS / DVL / multibeam
models), real fixes from the per-ping pipeline (:class:`bathy_fix.core.pipeline.FixPipeline`,
i.e. :func:`bathy_fix.core.estimator.estimate_fix`) on one ping every ``--fix-period`` s, and
the filter driven by :class:`bathy_fix.core.ekf_runner.EkfRunner` exactly as ekf_node and
replay drive it (1 Hz output).  Slow (about 0.1 s per fix): use ``--fix-period 2`` or more.
Also prints the statuses of the pings, the mean error of the ok fixes (a bias the filter
cannot remove) and the EKF error per 10 % of the mission.

Run from the repository root::

    .venv/bin/python bench/ekf_mission.py [--seed 0] [--duration 3600]
    .venv/bin/python bench/ekf_mission.py --real-fixes --duration 900 --fix-period 2
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from bathy_fix.core.ekf import DIM_X, EkfConfig, State, TrnEkf


def lawnmower_yaw(t: np.ndarray, speed: float, leg: float, spacing: float) -> np.ndarray:
    """ENU yaw: east leg, left U-turn, west leg, right U-turn, ... (rad)."""
    t_leg, t_turn = leg / speed, math.pi * spacing / 2 / speed
    tau = np.mod(t, 2 * (t_leg + t_turn))
    return np.select(
        [tau < t_leg, tau < t_leg + t_turn, tau < 2 * t_leg + t_turn],
        [np.zeros_like(t), math.pi * (tau - t_leg) / t_turn, np.full_like(t, math.pi)],
        math.pi - math.pi * (tau - 2 * t_leg - t_turn) / t_turn)


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def fix_covariance(rng) -> np.ndarray:
    a, c = rng.uniform(0.7, 1.1), rng.uniform(0.55, 0.85)
    th = rng.uniform(0, math.pi)
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    C = np.zeros((3, 3))
    C[:2, :2] = R @ np.diag([a * a, c * c]) @ R.T
    C[2, 2] = 0.09
    return C


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--speed", type=float, default=1.5)
    ap.add_argument("--leg", type=float, default=1500.0)
    ap.add_argument("--spacing", type=float, default=150.0)
    ap.add_argument("--fix-period", type=float, default=10.0)
    ap.add_argument("--false-rate", type=float, default=0.1)
    ap.add_argument("--latency", type=float, default=0.6, help="fix delivery delay, s")
    ap.add_argument("--bias-deg", type=float, default=1.5)
    ap.add_argument("--scale", type=float, default=0.025)
    ap.add_argument("--real-fixes", action="store_true",
                    help="simulated sonar on a map, fixes from the estimator (slow)")
    ap.add_argument("--map", default="maps/demo_bay.tif", help="map for --real-fixes")
    ap.add_argument("--region", default="rough",
                    help="--real-fixes: lawnmower inside this DEMO_REGIONS box of the demo map "
                         "(rough, sand_waves, sloping, flat, ...) or 'map' (whole map)")
    args = ap.parse_args(argv)
    if args.real_fixes:
        return real_fix_mission(args)

    rng = np.random.default_rng(args.seed)
    dt = 0.1
    cfg = EkfConfig(velocity_noise_density=0.03, vertical_velocity_noise_density=0.01,
                    heading_bias_rw=5e-5, velocity_scale_rw=2e-5,
                    initial_heading_bias_sigma=math.radians(2.0),
                    initial_velocity_scale_sigma=0.03)

    # ---------------------------------------------------------------- truth and INS
    t = np.arange(0.0, args.duration + 1e-9, dt)
    k = len(t)
    yaw = lawnmower_yaw(t, args.speed, args.leg, args.spacing)

    def rw(q):
        return np.concatenate([[0.0], np.cumsum(rng.normal(0, q * math.sqrt(dt), k - 1))])

    b = math.radians(args.bias_deg) + rw(cfg.heading_bias_rw)
    s = args.scale + rw(cfg.velocity_scale_rw)
    v_body = np.array([args.speed, 0.0, 0.0])
    sig = np.array([cfg.velocity_noise_density] * 2 + [cfg.vertical_velocity_noise_density])
    v_meas = (1 + s)[:, None] * v_body + rng.normal(0, 1, (k, 3)) * sig / math.sqrt(dt)
    q_ins = np.array([yaw_quat(a) for a in yaw + b])
    vel = np.column_stack([args.speed * np.cos(yaw), args.speed * np.sin(yaw), np.zeros(k)])
    p = np.zeros((k, 3))
    p[0] = [0.0, 0.0, -40.0]
    p[1:] = p[0] + np.cumsum(vel[:-1] * dt, axis=0)

    def truth(tf: float) -> np.ndarray:
        j = int(np.searchsorted(t, tf, side="right") - 1)
        x = np.zeros(DIM_X)
        x[:3] = p[j] + (tf - t[j]) * vel[j]
        x[State.HEADING_BIAS], x[State.VEL_SCALE] = b[j], s[j]
        return x

    # measurements, delivered late: (arrival time, stamp, kind, payload, is_false)
    queue = []
    for tf in np.arange(args.fix_period, args.duration - 1.0, args.fix_period):
        tf = tf + rng.uniform(0, dt)              # ping times are not INS-aligned
        C = fix_covariance(rng)
        z = rng.multivariate_normal(truth(tf)[:3], C)
        false = bool(rng.random() < args.false_rate)
        if false:
            a = rng.uniform(0, 2 * math.pi)
            z = z + 50.0 * np.array([math.cos(a), math.sin(a), 0.0])
        queue.append((tf + args.latency * rng.uniform(0.5, 1.5), tf, "fix", (z, C), false))
    for td in np.arange(0.55, args.duration - 1.0, 1.0):
        queue.append((td + 0.05, td, "depth", (truth(td)[2] + rng.normal(0, 0.1), 0.1), False))
    queue.sort(key=lambda e: e[0])

    # ---------------------------------------------------------------- run
    p0_err = np.array([4.0, -3.0, 0.5])
    ekf = TrnEkf(cfg)
    ekf.initialize(0.0, p[0] + p0_err, np.diag([25.0, 25.0, 1.0]))
    ins = p[0] + p0_err
    ins_track = np.zeros((k, 3))
    ekf_err, ins_err, nees3, nees5 = [], [], [], []
    res_false, res_true = [], []
    qi = 0
    t0 = time.perf_counter()
    for j in range(k):
        if j:
            ins = ins + dt * (q_rot(q_ins[j - 1]) @ v_meas[j - 1])   # raw dead reckoning
        ins_track[j] = ins
        ekf.predict(t[j], v_meas[j], q_ins[j])
        while qi < len(queue) and queue[qi][0] <= t[j]:
            _, ts, kind, data, false = queue[qi]
            qi += 1
            if kind == "fix":
                r = ekf.update_fix(ts, *data)
                (res_false if false else res_true).append(r)
            else:
                ekf.update_depth(ts, *data)
        if j % 10 == 0:                           # 1 Hz evaluation
            xt = truth(t[j])
            e = ekf.x - xt
            P = ekf.P
            ekf_err.append(e[:2])
            ins_err.append(ins[:2] - xt[:2])
            nees3.append(e[:3] @ np.linalg.solve(P[:3, :3], e[:3]))
            nees5.append(e @ np.linalg.solve(P, e))
    run_s = time.perf_counter() - t0

    ekf_err, ins_err = np.array(ekf_err), np.array(ins_err)

    def rmse(e):
        return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))

    dist = args.speed * args.duration
    ins_final = float(np.linalg.norm(ins_err[-1]))
    steady = ekf_err[len(ekf_err) // 10:]
    out = dict(
        ekf_rmse=rmse(ekf_err), ekf_rmse_after_first_10pct=rmse(steady),
        ekf_max=float(np.max(np.linalg.norm(ekf_err, axis=1))),
        ins_rmse=rmse(ins_err), ins_final=ins_final,
        nees3=float(np.mean(nees3)), nees5=float(np.mean(nees5)),
        true_accepted=sum(r.accepted for r in res_true), true_total=len(res_true),
        false_rejected=sum(not r.accepted for r in res_false), false_total=len(res_false),
    )
    c = ekf.counts
    print(f"mission: {args.duration:.0f} s lawnmower at {args.speed} m/s, {dist:.0f} m, "
          f"seed {args.seed}; fixes every {args.fix_period:.0f} s, {args.false_rate:.0%} "
          f"false (50 m), latency ~{args.latency} s")
    print(f"INS alone   horizontal RMSE {out['ins_rmse']:7.2f} m   final error "
          f"{ins_final:6.2f} m ({100 * ins_final / dist:.2f} % of distance)")
    print(f"EKF         horizontal RMSE {out['ekf_rmse']:7.2f} m   (after first 10 %: "
          f"{out['ekf_rmse_after_first_10pct']:.2f} m, max {out['ekf_max']:.2f} m)")
    print(f"NEES mean   position {out['nees3']:.2f} (expect 3), full state {out['nees5']:.2f} "
          f"(expect 5)")
    print(f"fixes       true accepted {out['true_accepted']}/{out['true_total']}, "
          f"false rejected {out['false_rejected']}/{out['false_total']}; counts {c}")
    print(f"estimates   heading bias {math.degrees(ekf.heading_bias):.3f} deg (true "
          f"{math.degrees(b[-1]):.3f}), scale {ekf.velocity_scale:.4f} (true {s[-1]:.4f})")
    print(f"run time    {run_s:.1f} s for {k} INS samples ({1e6 * run_s / k:.0f} us/sample)")
    ok = out["ekf_rmse"] <= 3.0 and ins_final >= 30.0
    print(f"target (EKF RMSE <= 3 m, INS final >= 30 m): {'MET' if ok else 'NOT MET'}")
    return out


def real_fix_mission(args) -> dict:
    """The chain simulator -> FixPipeline -> EkfRunner on a map (see the module docstring)."""
    from collections import Counter

    from bathy_fix.core import sim as S
    from bathy_fix.core.bathymetry import BathymetryMap
    from bathy_fix.core.ekf_runner import EkfRunner, FixSample, InsSample, RunnerConfig
    from bathy_fix.core.frames import quat_to_matrix
    from bathy_fix.core.pipeline import FixPipeline, PipelineConfig

    rng = np.random.default_rng(args.seed)
    bmap = BathymetryMap.from_file(args.map)
    if args.region == "map":
        path = S.map_lawnmower(bmap, args.duration, speed=args.speed)
    else:
        from bathy_fix.core.terrain import DEMO_REGIONS

        r = DEMO_REGIONS[args.region]
        margin, spacing = 50.0, 50.0
        leg = (r.ymax - r.ymin) - 2 * margin              # north-south legs
        turn = math.pi * spacing / 2                      # n legs, n - 1 turns
        n = max(1, math.ceil((args.speed * args.duration + turn + 1.0) / (leg + turn)))
        path = S.lawnmower((r.xmin + margin, r.ymin + margin), 0.0, leg, spacing, n)
    sim = S.simulate(bmap, S.SimConfig(path=path, duration=args.duration, speed=args.speed),
                     seed=args.seed)
    pipe = FixPipeline(bmap, PipelineConfig())
    runner = EkfRunner(RunnerConfig(rate=1.0))
    statuses: Counter[str] = Counter()
    pending = []                      # (arrival, FixSample, is_false)
    results_true, results_false, fix_err, outs = [], [], [], []
    next_ping, fix_time = 0.0, 0.0
    t0 = time.perf_counter()
    for ev in sim.events():
        if isinstance(ev, S.InsOdom):
            pipe.add_ins(ev.t, ev.position, ev.orientation, ev.pose_covariance)
            while pending and pending[0][0] <= ev.t:
                _, fix, false = pending.pop(0)
                (results_false if false else results_true).append(runner.add_fix(fix))
            pc = ev.pose_covariance
            new = runner.add_ins(InsSample(ev.t, ev.velocity, ev.orientation, ev.position,
                                           pc[:3, :3], pc[3:, 3:], ev.angular_velocity,
                                           ev.twist_covariance))
            outs += new
        elif isinstance(ev, S.DvlAltitude):
            pipe.add_dvl(ev.t, ev.altitude)
        elif isinstance(ev, S.SonarScan) and ev.t >= next_ping:
            next_ping = ev.t + args.fix_period
            angles = ev.angle_min + ev.angle_increment * np.arange(len(ev.ranges))
            a = time.perf_counter()
            out = pipe.process_scan(ev.t, ev.ranges, angles)
            fix_time += time.perf_counter() - a
            statuses[out.status] += 1
            if not out.ok:
                continue
            z = np.array(out.fix.position, dtype=float)
            fix_err.append(z - sim.truth(np.array([out.stamp])).position[0])
            false = bool(rng.random() < args.false_rate)
            if false:
                ang = rng.uniform(0, 2 * math.pi)
                z = z + 50.0 * np.array([math.cos(ang), math.sin(ang), 0.0])
            arrival = out.stamp + args.latency * rng.uniform(0.5, 1.5)
            pending.append((arrival, FixSample(out.stamp, z, out.fix.covariance), false))
            pending.sort(key=lambda e: e[0])
    run_s = time.perf_counter() - t0

    t = np.array([o.t for o in outs])
    truth = sim.truth(t).position
    e = np.array([o.position for o in outs]) - truth
    # the INS dead-reckoned pose at each output time, from T_map_odom * T_ins = T_filtered
    p_ins = np.array([quat_to_matrix(o.map_to_odom.rotation).T
                      @ (o.position - o.map_to_odom.translation) for o in outs])
    e_ins = p_ins - truth
    eh, eh_ins = np.linalg.norm(e[:, :2], axis=1), np.linalg.norm(e_ins[:, :2], axis=1)
    nees3 = np.array([v @ np.linalg.solve(o.P[:3, :3], v) for v, o in zip(e, outs)])

    def rms(v):
        return float(np.sqrt(np.mean(v ** 2)))

    fe = np.array(fix_err) if fix_err else np.zeros((0, 3))
    d = runner.diagnostics()
    out = dict(
        ekf_rmse=rms(eh), ekf_median=float(np.median(eh)), ekf_p90=float(np.percentile(eh, 90)),
        ins_rmse=rms(eh_ins), ins_final=float(eh_ins[-1]), nees3=float(np.mean(nees3)),
        nees3_median=float(np.median(nees3)),
        true_accepted=sum(r.accepted for r in results_true), true_total=len(results_true),
        false_rejected=sum(not r.accepted for r in results_false),
        false_total=len(results_false), fix_bias=fe.mean(axis=0).tolist() if len(fe) else None,
        statuses=dict(statuses), run_s=run_s, fix_s=fix_time,
    )
    dist = args.speed * args.duration
    print(f"real fixes: {args.map} ({args.region}), lawnmower {args.duration:.0f} s at "
          f"{args.speed} m/s "
          f"({dist:.0f} m), seed {args.seed}; one ping every {args.fix_period:g} s, "
          f"{args.false_rate:.0%} false (50 m), latency ~{args.latency} s")
    print(f"sim INS     heading bias {math.degrees(sim.heading_bias):.2f} deg, scale "
          f"{sim.velocity_scale:.4f}, initial offset {np.round(sim.initial_offset[:2], 1)} m")
    print(f"pings       {dict(statuses)}; {1e3 * fix_time / max(1, sum(statuses.values())):.0f}"
          f" ms per ping")
    if len(fe):
        print(f"ok fixes    mean error {np.round(fe.mean(axis=0), 3)} m (+/- "
              f"{np.round(fe.std(axis=0) / math.sqrt(len(fe)), 3)}), median horizontal "
              f"{np.median(np.linalg.norm(fe[:, :2], axis=1)):.2f} m")
    print(f"INS alone   horizontal RMSE {out['ins_rmse']:7.2f} m   final error "
          f"{out['ins_final']:6.2f} m")
    print(f"EKF         horizontal RMSE {out['ekf_rmse']:7.2f} m   median {out['ekf_median']:.2f}"
          f" m, p90 {out['ekf_p90']:.2f} m")
    print(f"NEES        position mean {out['nees3']:.1f}, median {out['nees3_median']:.1f} "
          f"(expect 3)")
    print(f"fixes       true accepted {out['true_accepted']}/{out['true_total']}, false "
          f"rejected {out['false_rejected']}/{out['false_total']}; rejected by reason "
          f"{d['fix_rejected_by_reason']}")
    print(f"estimates   heading bias {d['heading_bias_deg']:.3f} deg (INS bias + grid "
          f"convergence), scale {d['velocity_scale']:.4f}")
    tenth = np.array_split(np.arange(len(t)), 10)
    print("EKF error per 10 % of the mission (RMSE m): "
          + " ".join(f"{rms(eh[i]):.2f}" for i in tenth if len(i)))
    print(f"run time    {run_s:.0f} s ({fix_time:.0f} s in the fix pipeline)")
    return out


def q_rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a yaw-only quaternion (x, y, z, w)."""
    yaw = 2 * math.atan2(q[2], q[3])
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


if __name__ == "__main__":
    main()
