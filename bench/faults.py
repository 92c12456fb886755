"""Issue 23's fault list, run end to end: for each fault, what happens now and what is kept.

Each fault runs the real command (``python -m bathy_fix ...`` in a subprocess, signals
included) on a short simulated mission over the demo map, or, for the filter's faults, the
EkfRunner that ekf_node and replay share.  Prints one block per fault: the outcome (exit
code, the line the user sees) and what was kept (files, counts, errors).

    python bench/faults.py [--duration 30] [--keep DIR]

Figures depend on the machine's load (timings) but not the outcomes; the log of a run is
bench/results/faults.log (docs/performance.md, "Faults and hostile input").
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "maps" / "demo_bay.tif"
PY = sys.executable


def cli(*argv, check: bool = False, preexec=None, timeout: float = 600.0):
    """Run ``python -m bathy_fix ARGV``; (exit code, stdout, stderr, seconds)."""
    t0 = time.perf_counter()
    p = subprocess.run([PY, "-m", "bathy_fix", *map(str, argv)], cwd=ROOT, capture_output=True,
                       text=True, preexec_fn=preexec, timeout=timeout)
    if check and p.returncode != 0:
        raise RuntimeError(f"bathy_fix {argv[0]} failed ({p.returncode}): {p.stderr[-2000:]}")
    return p.returncode, p.stdout, p.stderr, time.perf_counter() - t0


def error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if "error:" in ln or "warning:" in ln]
    return lines[-1] if lines else (err.strip().splitlines() or [""])[-1]


def bag_counts(bag: Path) -> dict[str, int]:
    from rosbags.rosbag2 import Reader

    with Reader(bag) as r:
        return {c.topic: c.msgcount for c in r.connections}


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


#: the work folder, shown as WORK (the log names no machine path)
WORK: list[str] = []


def report(n: str, title: str, outcome: str, kept: str) -> None:
    text = f"{n}. {title}\n   outcome: {outcome}\n   kept:    {kept}"
    for path, name in ((WORK[0] if WORK else None, "WORK"), (str(ROOT), ".")):
        if path:
            text = text.replace(path, name)
    print(text, flush=True)


# ----------------------------------------------------------------------------- faults
def fault_1(w: Path, bag: Path) -> None:
    out = w / "f1"
    cli("replay", bag, "--out", out, "--quiet", "--no-report", "-j", "1", check=True)
    before = bag_counts(out / "bag")
    rc, _, err, _ = cli("replay", out / "bag", "--out", out, "--force", "--quiet")
    after = bag_counts(out / "bag")
    report("1", "replay X/bag --out X --force (its own input)", f"exit {rc}: "
           f"{error_line(err)}", f"X/bag intact: {after == before} ({sum(after.values())} "
           "messages)")


def fault_2(w: Path, bag: Path) -> None:
    first = w / "f2a"
    cli("replay", bag, "--out", first, "--quiet", "--no-report", "-j", "1", check=True)
    rc, out, _, _ = cli("replay", first / "bag", "--out", w / "f2b", "--quiet", "--no-report",
                        "-j", "1")
    a, b = bag_counts(first / "bag"), bag_counts(w / "f2b" / "bag")
    note = next((ln for ln in out.splitlines() if "earlier replay" in ln), "")
    report("2", "replay of a replay's output", f"exit {rc}: {note.strip()}",
           f"/bathy_fix/fix {a['/bathy_fix/fix']} -> {b['/bathy_fix/fix']}, "
           f"/odometry/filtered {a['/odometry/filtered']} -> {b['/odometry/filtered']}")


def _progress(proc, n: int) -> None:
    buf, fd, end = b"", proc.stderr.fileno(), time.monotonic() + 120
    while time.monotonic() < end:
        chunk = os.read(fd, 4096)
        if not chunk:
            return
        buf += chunk
        done = [int(m) for m in re.findall(rb"\| *(\d+)/\d+ \[", buf)]
        if done and done[-1] >= n:
            return


def fault_3(w: Path, bag: Path, n_pings: int) -> None:
    for jobs, sig in ((1, signal.SIGINT), (1, signal.SIGTERM), (2, signal.SIGINT),
                      (2, signal.SIGTERM), (1, signal.SIGKILL)):
        out = w / f"f3_{jobs}_{sig.name}"
        if sig == signal.SIGKILL:  # over an earlier replay: it must survive
            cli("replay", bag, "--out", out, "--quiet", "--no-report", "-j", "1", check=True)
        t0 = time.perf_counter()
        proc = subprocess.Popen([PY, "-m", "bathy_fix", "replay", str(bag), "--out", str(out),
                                 "--no-report", "--jobs", str(jobs)], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        _progress(proc, n_pings // 2)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        took = time.perf_counter() - t0
        tb = "Traceback" in err.decode(errors="replace")
        if sig == signal.SIGKILL:
            kept = (f"previous OUT/bag readable: {bag_counts(out / 'bag')['/sonar/scan']} "
                    f"pings; OUT/bag.partial left: {(out / 'bag.partial').is_dir()}")
        else:
            s = summary(out)
            c = bag_counts(out / "bag")
            kept = (f"summary status {s['status']} ({s['interrupted']}), "
                    f"{s['pings']['total']} of {n_pings} pings, bag readable "
                    f"({c['/sonar/scan']} scans, {c['/bathy_fix/fix']} fixes)")
        report("3", f"{sig.name} half way, --jobs {jobs}",
               f"exit {proc.returncode} after {took:.1f} s, traceback: {tb}", kept)


def fault_4(w: Path, bag: Path) -> None:
    step_ns = 100 * 10**9
    t_cut = None

    def step(topic, k, msg):
        nonlocal t_cut
        ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        if t_cut is None:
            t_cut = ns + 10 * 10**9
        if ns >= t_cut:  # every topic, the truth too: errors compare like with like
            ns += step_ns
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 10**9)
        return msg

    stepped = w / "f4_bag"
    from bathy_fix.bag.writer import rewrite_bag

    rewrite_bag(bag, stepped, step)
    from bathy_fix.core.bathymetry import BathymetryMap
    from bathy_fix.replay import ReplayOptions, replay
    from bathy_fix.replay.summary import interp_truth, summarize

    d = replay(stepped, w / "f4", ReplayOptions(bmap=BathymetryMap.from_file(DEMO), jobs=1,
                                                progress=False, write_report=False))
    s = summarize(d)
    h = s["ekf"]["health"]
    after = d.ekf[:, 0] >= t_cut * 1e-9 + 100.0   # the outputs after the step
    e = d.ekf[after, 1:3] - interp_truth(d.truth, d.ekf[after, 0])[:, :2]
    eh = np.hypot(e[:, 0], e[:, 1])
    report("4", "every stamp +100 s from 10 s on (a time-sync correction)",
           f"EKF clock steps {h['clock_steps']} ({h['last_clock_step']}), "
           f"re-initialisations {h['reinitializations']}, final health {h['final']}",
           f"fixes accepted {s['ekf']['fixes_accepted']} of {s['pings']['ok']} ok, rejected "
           f"{s['ekf']['rejected_by_reason']}; EKF error after the step: max "
           f"{np.nanmax(eh):.2f} m, final {eh[-1]:.2f} m at sigma_h "
           f"{s['ekf']['final_sigma_h_m']:.2f} m")


def fault_5(w: Path, bag: Path) -> None:
    def huge(topic, k, msg):
        if topic == "/sonar/scan" and k == 20:
            n = 96_000
            msg.ranges = np.full(n, 30.0, dtype=np.float32)
            msg.intensities = np.ones(n, dtype=np.float32)
            msg.angle_increment = float((msg.angle_max - msg.angle_min) / (n - 1))
        return msg

    hb = w / "f5_bag"
    from bathy_fix.bag.writer import rewrite_bag

    rewrite_bag(bag, hb, huge)
    from bathy_fix.core.bathymetry import BathymetryMap
    from bathy_fix.replay import ReplayOptions, replay

    t0 = time.perf_counter()
    d = replay(hb, w / "f5", ReplayOptions(bmap=BathymetryMap.from_file(DEMO), jobs=1,
                                            progress=False, write_report=False))
    took = time.perf_counter() - t0
    o = d.outcomes[20]
    report("5", "one 96,000-beam LaserScan in replay",
           f"{o.reason} in {1e3 * o.latency:.2f} ms ({o.message})",
           f"{sum(x.ok for x in d.outcomes)} of {len(d.outcomes)} pings ok, replay "
           f"{took:.1f} s (live: test/ros/test_fix_node_huge_scan.py)")
    per = {n: _fix_seconds(n) for n in (48, 480, 2048)}
    report("5", "cost of a fix by beams (the cap's reason; search over a 5 m prior, refinement)",
           ", ".join(f"{n} beams {1e3 * t:.0f} ms" for n, t in per.items()),
           f"{per[480] / per[48]:.1f}x and {per[2048] / per[48]:.1f}x the 48-beam fix; "
           f"{1e3 * (per[2048] - per[480]) / (2048 - 480):.2f} ms a beam above 480")


def _fix_seconds(n: int, repeat: int = 3) -> float:
    """Median wall time of estimate_fix on an n-beam ping of the paper's 15 deg cone (120 deg
    fan) over the demo map, started 3 m off with a 5 m prior (the search included)."""
    from bathy_fix.core import frames
    from bathy_fix.core.bathymetry import BathymetryMap
    from bathy_fix.core.estimator import estimate_fix, ping_from_beams

    m = BathymetryMap.from_file(DEMO)
    x, y = 300540.0, 4597600.0
    truth = np.array([x, y, float(m.elevation(x, y)) + 20.0])
    beams = frames.cone_beams(-np.radians(15.0), np.radians(np.linspace(-60, 60, n)))
    mount = dict(mount_xyz=[0.0, 0.0, 0.0], mount_rotation=np.eye(3),
                 attitude_q=frames.quat_from_hpr(np.radians(270.0), 0.0, 0.0),
                 eta=float(frames.grid_convergence(m.crs, x, y)))
    rays = ping_from_beams(beams, np.ones(n), **mount)
    r = m.raycast(truth + rays.offsets, rays.directions).t
    r = r * (1.0 + 0.05 * np.random.default_rng(1).standard_normal(n))
    ping = ping_from_beams(beams, r, altitude=20.0, **mount)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        estimate_fix(m, ping, truth + [3.0, -2.0, 0.0], np.diag([5.0, 5.0]) ** 2)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def fault_6(w: Path, bag: Path) -> None:
    (w / "file").write_text("x")
    for out in (w / "file", "/proc/bathy_fix", "/proc"):
        for cmd in (["replay", bag, "--out", out, "--quiet"],
                    ["simulate", "--map", DEMO, "--duration", 5, "--out", Path(out) / "b",
                     "--quiet"],
                    ["infomap", DEMO, "--altitude", 20, "--step", 8, "--out", out,
                     "--quiet"]):
            rc, _, err, _ = cli(*cmd)
            report("6", f"{cmd[0]} --out {cmd[cmd.index('--out') + 1]}",
                   f"exit {rc}: {error_line(err)}", f"traceback: {'Traceback' in err}")
    out = w / "f6_full"

    def full():  # a disk that takes 300 kB a file: the bag fits, report.png does not
        resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, 300_000))

    rc, stdout, err, _ = cli("replay", bag, "--out", out, "--quiet", "-j", "1", preexec=full)
    wrote = next((ln for ln in stdout.splitlines() if ln.startswith("wrote ")), "")
    report("6", "replay on a full disk (files over 300 kB fail)",
           f"exit {rc}: {error_line(err)}; {wrote}",
           f"files: {sorted(p.name for p in out.iterdir())}")


def fault_7(w: Path, bag: Path) -> None:
    rc, out, _, took = cli("replay", bag, "--out", w / "f7", "--quiet", "--no-report",
                           "--jobs", 1000)
    note = next((ln for ln in out.splitlines() if "capped" in ln), "")
    report("7", "--jobs 1000", f"exit {rc} in {took:.1f} s: {note.strip()}",
           f"jobs used {summary(w / 'f7')['timing']['jobs']}")


def _sparse_tif(path: Path, n: int) -> None:
    """An n x n GeoTIFF with no block written: tiny on disk, n^2 nodes to a reader."""
    import rasterio
    from affine import Affine

    with rasterio.open(path, "w", driver="GTiff", width=n, height=n, count=1,
                       dtype="float32", crs="EPSG:32619", nodata=np.nan, tiled=True,
                       blockxsize=512, blockysize=512, sparse_ok=True, bigtiff="yes",
                       compress="deflate",
                       transform=Affine(5.0, 0, 300000.0, 0, -5.0, 4600000.0)):
        pass


def fault_8(w: Path) -> None:
    from bathy_fix.core import mapio

    for n, limit in ((20_000, 8_000_000_000), (40_000, None)):
        big = w / f"huge{n}.tif"
        _sparse_tif(big, n)
        t0 = time.perf_counter()
        try:
            mapio.read_grid(big, max_bytes=limit)
            why = "loaded"
        except ValueError as exc:
            why = str(exc)
        took = time.perf_counter() - t0
        what = "limit 8 GB" if limit else "the default limit: 80 % of the memory available"
        report("8", f"a {n:,}^2 map ({what})", f"refused in {took:.2f} s: {why}",
               f"nothing read; estimate {mapio.map_memory_estimate(n, n) / 1e9:.1f} GB")
    rc, _, err, took = cli("replay", w / "mission", "--map", w / "huge40000.tif", "--out",
                           w / "f8", "--quiet")
    report("8", "replay --map of the 40,000^2 map", f"exit {rc} in {took:.1f} s: "
           f"{error_line(err)}", f"traceback: {'Traceback' in err}")


def fault_9(w: Path, bag: Path) -> None:
    from bathy_fix.bag.writer import write_simulation
    from bathy_fix.core import sim
    from bathy_fix.core.bathymetry import BathymetryMap

    demo = BathymetryMap.from_file(DEMO)
    path = sim.straight_run((300480.0, 4597600.0), (300700.0, 4597600.0))
    simulation = sim.simulate(demo, sim.SimConfig(path=path, duration=20.0), seed=4)
    odom = w / "f9_odom_bag"
    write_simulation(simulation, odom, frames={"map": "odom"})
    rc, out, _, _ = cli("replay", odom, "--out", w / "f9a", "--quiet", "--no-report", "-j", 1,
                        "--map", DEMO)
    pings = next(ln for ln in out.splitlines() if ln.startswith("pings"))
    why = next((ln for ln in out.splitlines() if "ins_wrong_frame" in ln), "(no reason)")
    report("9", "INS in frame 'odom'", f"exit {rc}; {pings}", why.strip())
    route = w / "far.csv"
    route.write_text("x,y\n0,0\n500,0\n")
    rc, _, err, _ = cli("infomap", DEMO, "--route", route, "--altitude", 20, "--out",
                        w / "f9b", "--quiet")
    report("9", "route entirely off the map", f"exit {rc}: {error_line(err)}",
           f"route.json written: {(w / 'f9b' / 'route.json').exists()}")

    def garbage(topic, k, msg):
        if topic in ("/ins/odom", "/ground_truth/odom") and k % 17 == 5:
            msg.pose.pose.position.x = 6.8e91
        return msg

    cb = w / "f9c_bag"
    from bathy_fix.bag.writer import rewrite_bag

    rewrite_bag(bag, cb, garbage)
    rc, _, _, _ = cli("replay", cb, "--out", w / "f9c", "--quiet", "--no-report", "-j", 1)
    s = summary(w / "f9c")
    report("9", "corrupted INS positions (6.8e91 m)",
           f"exit {rc}; INS RMSE {s['ins']['horizontal_error_m']['rmse']:.2f} m, EKF RMSE "
           f"{s['ekf']['horizontal_error_m']['rmse']:.2f} m",
           f"dropped: {s['bad_messages']}")
    _geographic(w, bag, demo)


def _geographic(w: Path, bag: Path, demo) -> None:
    import rasterio
    import rasterio.warp
    from affine import Affine

    from bathy_fix.core.bathymetry import BathymetryMap
    from bathy_fix.replay import ReplayOptions, replay
    from bathy_fix.replay.summary import summarize

    with rasterio.open(DEMO) as ds:
        z, t, crs = ds.read(1).astype(float), ds.transform, ds.crs
        b = rasterio.warp.transform_bounds(crs, "EPSG:4326", *ds.bounds)
    d = 5e-5
    wd, ht = int((b[2] - b[0]) / d), int((b[3] - b[1]) / d)
    gt = Affine(d, 0.0, b[0], 0.0, -d, b[3])
    geo = np.full((ht, wd), np.nan)
    rasterio.warp.reproject(z, geo, src_transform=t, src_crs=crs, dst_transform=gt,
                            dst_crs="EPSG:4326", resampling=rasterio.warp.Resampling.cubic,
                            src_nodata=np.nan, dst_nodata=np.nan)
    path = w / "geo.tif"
    with rasterio.open(path, "w", driver="GTiff", width=wd, height=ht, count=1,
                       dtype="float32", crs="EPSG:4326", transform=gt, nodata=np.nan) as o:
        o.write(geo.astype(np.float32), 1)
    rows = []
    for name, m in (("projected map", demo), ("geographic, resampling counted",
                                              BathymetryMap.from_file(path)),
                    ("geographic, not counted", BathymetryMap.from_file(path))):
        if name.endswith("not counted"):
            m.resampling_sigma = 0.0
        data = replay(bag, w / f"f9d_{len(rows)}", ReplayOptions(
            bmap=m, jobs=1, progress=False, write_report=False, ekf=False, write_bag=False))
        f = summarize(data)["fixes"]
        rows.append(f"{name}: NEES {f['nees']['mean']:.2f}, median error "
                    f"{f['horizontal_error_m']['median']:.2f} m, {f['n']} ok")
        if name.startswith("geographic, res"):
            note = next(x for x in data.warnings if "is geographic" in x)
    report("9", "geographic (EPSG:4326) map", note, "; ".join(rows))


def fault_10() -> None:
    from bathy_fix.core.ekf import EkfConfig, TrnEkf
    from bathy_fix.core.ekf_runner import EkfRunner, FixSample, InsSample

    t0, p0 = 100.0, np.array([1000.0, 2000.0, -30.0])
    runner = EkfRunner()
    results = []
    for k in range(600):                      # 60 s at 10 Hz, 1 m/s east, INS claims 10 m
        t = t0 + 0.1 * k
        runner.add_ins(InsSample(t, np.array([1.0, 0, 0]), np.array([0, 0, 0, 1.0]),
                                 position=p0 + [0.1 * k, 0, 0],
                                 position_covariance=np.diag([100.0, 100.0, 0.01])))
        if k == 20:
            results.append(runner.add_fix(FixSample(t, p0 + [0.1 * k + 50.0, 0, 0],
                                                    np.eye(3) * 1e-12)))
        elif k > 20 and k % 10 == 5:
            results.append(runner.add_fix(FixSample(t, p0 + [0.1 * k, 0, 0],
                                                    np.eye(3) * 0.25)))
    err = runner.ekf.position[0] - (p0[0] + 59.9)
    bare = TrnEkf(EkfConfig(confirm_gate_sigmas=float("inf")))
    bare.initialize(t0, p0, np.diag([100.0, 100.0, 1.0]))
    bare.predict(t0, [0.0, 0, 0], [0, 0, 0, 1])
    r = bare.update_fix(t0, p0 + [50.0, 0, 0], np.eye(3) * 1e-12)
    report("10", "a fix 50 m off claiming 1e-12 m^2, filter at 10 m",
           f"{results[0].reason} (floored at {EkfConfig().min_fix_variance:g} m^2 and held: "
           f"dropped unconfirmed {runner.counts.get('unconfirmed_dropped', 0)}, the true "
           f"fixes accepted {sum(r.accepted for r in results[1:])} of {len(results) - 1})",
           f"final error {err:+.2f} m, sigma {np.sqrt(runner.ekf.P[0, 0]):.2f} m; without "
           f"the confirmation band: accepted {r.accepted}, sigma "
           f"{np.sqrt(bare.P[0, 0]):.3f} m")


def fault_11(w: Path) -> None:
    import rasterio
    from affine import Affine

    one = w / "one.tif"
    with rasterio.open(one, "w", driver="GTiff", width=1, height=1, count=1, dtype="float32",
                       crs="EPSG:32619", transform=Affine(5.0, 0, 3e5, 0, -5.0, 4.59e6)) as ds:
        ds.write(np.full((1, 1, 1), -50.0, np.float32))
    for argv in (["simulate", "--map", one, "--duration", 5, "--out", w / "s1"],
                 ["simulate", "--map", DEMO, "--duration", 5, "--seed", -1, "--out", w / "s2"],
                 ["simulate", "--map", DEMO, "--duration", "1e300", "--out", w / "s3"]):
        rc, _, err, _ = cli(*argv)
        report("11", " ".join(map(str, argv[1:])).replace(str(w) + "/", ""),
               f"exit {rc}: {error_line(err)}", "-")
    from bathy_fix.interfaces.params import ekf_node as ep

    try:
        ep.validate({"frequency": 100000.0})
        why = "accepted"
    except ValueError as exc:
        why = str(exc)
    report("11", "ekf_node frequency: 100000", why, "-")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="mission seconds (30)")
    ap.add_argument("--keep", help="work in this folder and keep it")
    args = ap.parse_args(argv)
    w = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bathy_fix_faults_"))
    w.mkdir(parents=True, exist_ok=True)
    WORK.append(str(w.resolve()))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                            capture_output=True, text=True).stdout.strip()
    print(f"bench/faults.py --duration {args.duration:g} at commit {commit}; "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    bag = w / "mission"
    cli("simulate", "--map", DEMO, "--duration", args.duration, "--seed", 2, "--out", bag,
        "--quiet", check=True)
    n_pings = bag_counts(bag)["/sonar/scan"]
    t0 = time.perf_counter()
    try:
        fault_1(w, bag)
        fault_2(w, bag)
        fault_3(w, bag, n_pings)
        fault_4(w, bag)
        fault_5(w, bag)
        fault_6(w, bag)
        fault_7(w, bag)
        fault_8(w)
        fault_9(w, bag)
        fault_10()
        fault_11(w)
    finally:
        if not args.keep:
            shutil.rmtree(w, ignore_errors=True)
    print(f"all faults in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
