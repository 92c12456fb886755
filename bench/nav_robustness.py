"""Navigation on missions that look foreign: sensor timing, heave-free twist, tide, drop-outs.

Every variant is one simulated mission (:mod:`bathy_fix.core.sim`) written as a rosbag2 and
replayed in process by :func:`bathy_fix.replay.replay` with the shipped parameters, open
loop (the fixes' prior is the INS) and closed loop (config/closed_loop.yaml: the prior is the
EKF's output).

Terrain (``--terrain``): ``relief`` (default), fractal relief from
:func:`bathy_fix.core.terrain.rough` with an RMS of 4 m (corner wavelength 60 m, seed 0,
5 m grid, 1400 m square at the demo site's origin and CRS, mean depth 40 m), about twice the
demo map's rough region; or ``demo``, the rough region of maps/demo_bay.tif (rocky outcrops
and boulders, slopes 5-24 deg).  The synthetic relief is the default because a vehicle that
follows the terrain over it moves vertically as over rocky field relief (vertical speed
0.15 m/s RMS, 9 m of depth change in 240 s), which is what exposes a filter integrating a
twist without heave in a mission of minutes; over the demo region the same run climbs 3 m
at 0.06 m/s RMS, a drift that takes far longer than these missions to build.  Both are
informative nearly everywhere (the bound of almost every ping is under 1 m).

The mission: a straight run north at 1.5 m/s, 12 m above the seafloor (terrain following),
48-beam 15-deg cone; INS 15 m off at the start, drifting about 1 % of the distance, pose z =
pressure depth with sigma 0.1 m in its covariance; every stream logged when it would arrive
(INS and IMU 5 ms after their stamps, scans 0.1 s, a DVL on its own clock 0.03 s).  The
variants change one thing each (the last all of them at once):

* ``p2_dvl5``: 2 Hz pings, DVL 5 Hz on its own clock (the control); ``p1_dvl2``: 1 Hz
  pings, DVL 2 Hz;
* ``p1_dvl_after``, ``p2_dvl_after``, ``p10_dvl_after``: 1 / 2 / 10 Hz pings, the DVL
  sampled with each ping, stamped with its time and written 0.05 s after the scan;
* ``p2_dvl1.3``, ``p10_dvl8``: DVL at 1.3 / 8 Hz on its own clock;
* ``p2_scan_live``, ``p10_dvl_after_live``: the scans written 1 ms after their stamp, as a
  live driver does (before the INS sample after the stamp): 2 Hz with the 5 Hz DVL, and
  10 Hz with the DVL sampled with the ping and written 0.05 s after the scan;
* ``p2_no_heave``: the INS twist has no vertical component in the map frame;
* ``p2_tide``: the sea surface 0.5 m above the map datum (high water of a 0.5 m tide): the
  INS and depth z are 0.5 m off the map's;
* ``p2_dropouts``: 5 s drop-outs of the DVL, then of the INS (odometry and IMU), then of the
  sonar;
* ``field``: 2 Hz, DVL with the ping after the scan, no heave, the tide and the drop-outs.

Figures per variant and loop (from the replay's summary.json, :mod:`bathy_fix.replay.summary`,
where it has them):

* **used %**: ok fixes among the *informative* pings, those whose Cramér-Rao bound at the
  true pose (noise-free ranges, 5 % range sigma, the DVL altitude at 0.1 m) has a horizontal
  1-sigma (major axis) <= 1 m and whose stamp lies outside any INS or DVL drop-out (the bench
  computes this from the simulation);
* **fix RMSE**: horizontal error of the ok fixes (summary);
* **EKF RMSE**: horizontal error of /odometry/filtered after the filter *converged*: from
  5 s after its first output whose horizontal 1-sigma (major axis) is <= 1 m to the end (the
  bench computes it from the replay's outputs and truth; the summary's figure over the whole
  mission, initial 15 m included, is printed beside it);
* **NEES**: the EKF's mean 3-D NEES over the whole mission (summary; 3 when consistent);
* **rejected**: ok fixes the EKF rejected (summary), and of them the *good* fixes rejected
  after convergence (good = the fix's own 3-D NEES against the truth <= 16.27, inside its
  99.9 % gate: a consistent filter has no reason to reject it; over the whole mission when
  the filter never converged).  The bench records each fix's update result by wrapping
  ``EkfRunner.add_fix`` during the replay;
* **reinit**: re-initialisations of the filter (summary key with "reinit" in its name when
  the EKF reports one; 0 otherwise).

Targets (PASS / MISS): used >= 90 %; EKF RMSE <= 0.6 x fix RMSE and <= 0.5 m; NEES in
[1, 6]; no good fix rejected after convergence.

Run:  .venv/bin/python bench/nav_robustness.py [--quick] [--only p2_dvl5,field] [--seed 1]
      [--duration 240] [--terrain relief|demo] [--no-closed] [--json OUT.json]
A full run of the 11 variants before the two ``*_live`` ones (240 s, open and closed loop)
took 10 minutes of CPU: 20 minutes of wall time on 2 cores shared at a load of 5.
``--quick`` (45 s missions): 1.4 minutes of CPU, under 2 minutes of wall time at a load of
4 (both measured before the ``*_live`` variants).  Progress goes to stderr, the tables to
stdout.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bathy_fix.interfaces.params import ekf_node as ep  # noqa: E402
from bathy_fix.interfaces.params import fix_node as fp  # noqa: E402
from bathy_fix.replay import ReplayOptions, replay  # noqa: E402
from bathy_fix.replay.summary import GATE_999, fix_table, interp_truth  # noqa: E402
from bathy_fix.bag.writer import write_simulation  # noqa: E402
from bathy_fix.core import frames, sim, terrain  # noqa: E402
from bathy_fix.core.bathymetry import BathymetryMap  # noqa: E402

CLOSED_LOOP_YAML = ROOT / "config" / "closed_loop.yaml"
SPEED = 1.5
ALTITUDE = 12.0
#: s of transport delay by stream (the DVL's when on its own clock)
DELAY = {"ins": 0.005, "imu": 0.005, "scan": 0.1, "dvl": 0.03}
#: with the ping, the DVL is written this long after the scan
DVL_AFTER = 0.05
#: the scan's delay in the *_live variants: written as a live driver does, before the INS
#: sample after its stamp (so that the hold's INS extrapolation is exercised)
SCAN_LIVE = 0.001
DROPOUT_S = 5.0
TIDE_M = 0.5
#: horizontal 1-sigma (m, major axis) under which a ping is informative / the EKF converged
INFORMATIVE_SIGMA = 1.0
CONVERGED_SIGMA = 1.0
SETTLE_S = 5.0
GOOD_NEES = GATE_999[3]


@dataclass(frozen=True)
class Variant:
    """One mission's departures from the control (see the module docstring)."""

    name: str
    text: str
    ping_rate: float = 2.0
    dvl_rate: float = 5.0
    dvl_with_ping: bool = False
    heave: bool = True
    tide: bool = False
    dropouts: bool = False
    scan_delay: float | None = None  # s; None = DELAY["scan"]


VARIANTS = [
    Variant("p2_dvl5", "control: 2 Hz pings, DVL 5 Hz own clock"),
    Variant("p1_dvl2", "1 Hz pings, DVL 2 Hz own clock", ping_rate=1.0, dvl_rate=2.0),
    Variant("p1_dvl_after", "1 Hz pings, DVL with the ping, written after the scan",
            ping_rate=1.0, dvl_with_ping=True),
    Variant("p2_dvl_after", "2 Hz pings, DVL with the ping, written after the scan",
            dvl_with_ping=True),
    Variant("p10_dvl_after", "10 Hz pings, DVL with the ping, written after the scan",
            ping_rate=10.0, dvl_with_ping=True),
    Variant("p2_dvl1.3", "2 Hz pings, DVL 1.3 Hz own clock", dvl_rate=1.3),
    Variant("p2_scan_live", "2 Hz pings written 1 ms after their stamp (before the INS "
            "sample after it), DVL 5 Hz own clock", scan_delay=SCAN_LIVE),
    Variant("p10_dvl_after_live", "10 Hz pings written 1 ms after their stamp, the DVL "
            "with the ping written after the scan", ping_rate=10.0, dvl_with_ping=True,
            scan_delay=SCAN_LIVE),
    Variant("p10_dvl8", "10 Hz pings, DVL 8 Hz own clock", ping_rate=10.0, dvl_rate=8.0),
    Variant("p2_no_heave", "2 Hz pings, INS twist without heave", heave=False),
    Variant("p2_tide", f"2 Hz pings, sea surface {TIDE_M} m above the map datum", tide=True),
    Variant("p2_dropouts", f"2 Hz pings, {DROPOUT_S:g} s drop-outs of DVL, INS, sonar",
            dropouts=True),
    Variant("field", "2 Hz, DVL with the ping after the scan, no heave, tide, drop-outs",
            dvl_with_ping=True, heave=False, tide=True, dropouts=True),
]


# ----------------------------------------------------------------------------- missions
def terrain_map(kind: str) -> tuple[BathymetryMap, tuple[float, float], str]:
    """(map, start of the northward run (x, y) m, description) of ``--terrain``."""
    if kind == "demo":
        # x = 300700: the middle of the rough region; 600 m of it northwards from y = 4597200
        return (BathymetryMap.from_file(ROOT / "maps" / "demo_bay.tif"), (300700.0, 4597200.0),
                "the rough region of maps/demo_bay.tif")
    x0, y0 = terrain.DEMO_ORIGIN
    t = terrain.rough(seed=0, extent=(1400.0, 1400.0), relief_m=4.0, elevation=-40.0,
                      origin=(x0, y0))
    return (BathymetryMap.from_grid(t.x, t.y, t.z, crs=terrain.DEMO_CRS), (x0 + 700.0, y0 + 400.0),
            "terrain.rough relief of RMS 4 m (seed 0, 1400 m square, mean depth 40 m)")


def dropout_windows(v: Variant, duration: float) -> list[tuple[tuple[str, ...], float]]:
    """(streams, start s) of the variant's drop-outs: DVL at 30 %, INS at 50 %, sonar at 70 %
    of the mission."""
    if not v.dropouts:
        return []
    return [(("dvl",), 0.3 * duration), (("ins", "imu"), 0.5 * duration),
            (("scan",), 0.7 * duration)]


def sim_config(v: Variant, duration: float, start: tuple[float, float]) -> sim.SimConfig:
    path = sim.straight_run(start, (start[0], start[1] + SPEED * duration + 1.0))
    dvl = (sim.DvlModel(clock="ping") if v.dvl_with_ping else sim.DvlModel(rate=v.dvl_rate))
    scan = DELAY["scan"] if v.scan_delay is None else v.scan_delay
    delay = dict(DELAY, scan=scan, dvl=scan + DVL_AFTER if v.dvl_with_ping else DELAY["dvl"])
    pert: list[Any] = [sim.Delay(k, s) for k, s in delay.items()]
    pert += [sim.Dropout(streams, t0, DROPOUT_S) for streams, t0 in dropout_windows(v, duration)]
    sea = (sim.SeaSurface(tide_amplitude=TIDE_M, tide_phase_deg=90.0) if v.tide
           else sim.SeaSurface())
    return sim.SimConfig(path=path, duration=duration, speed=SPEED, altitude=ALTITUDE,
                         sonar=sim.SonarModel(ping_rate=v.ping_rate), dvl=dvl,
                         ins=sim.InsModel(depth_sigma=0.1, twist_heave=v.heave),
                         sea_surface=sea, perturbations=tuple(pert))


def informative(s: sim.Simulation, t: np.ndarray) -> np.ndarray:
    """(N,) bool: the horizontal CRLB 1-sigma (major axis) at the true pose at times t is
    <= INFORMATIVE_SIGMA (noise-free ranges, sigma = range_cv * range, DVL altitude)."""
    son, dvl = s.config.sonar, s.config.dvl
    out = np.zeros(t.size, dtype=bool)
    if t.size == 0:
        return out
    tr = s.truth(t)
    beams = son.beams_sensor()
    for k in range(t.size):
        off, d = frames.beams_to_map(beams, son.mount_xyz, son.mount_rotation(),
                                     tr.orientation[k], tr.eta[k])
        h = s.map.raycast(tr.position[k] + off, d, max_range=son.max_range)
        ok = np.isfinite(h.t) & np.all(np.isfinite(h.jacobian), axis=1)
        sig = son.range_cv * h.t[ok]
        J = (h.jacobian[ok] / sig[:, None] ** 2).T @ h.jacobian[ok]
        down = s.map.raycast(tr.position[k], np.array([0.0, 0.0, -1.0]))
        if np.all(np.isfinite(down.jacobian)):
            J += np.outer(down.jacobian[0], down.jacobian[0]) / max(dvl.sigma, 1e-3) ** 2
        try:
            C = np.linalg.inv(J)
        except np.linalg.LinAlgError:
            continue
        w = np.linalg.eigvalsh(0.5 * (C[:2, :2] + C[:2, :2].T))
        out[k] = bool(np.all(np.isfinite(w)) and w.max() > 0
                      and math.sqrt(w.max()) <= INFORMATIVE_SIGMA)
    return out


# ----------------------------------------------------------------------------- replay
@contextlib.contextmanager
def fix_decisions() -> Iterator[list]:
    """Record (stamp, accepted or None, reason) of every fix the EKF is given, by wrapping
    ``EkfRunner.add_fix`` (the replay's own filter) for the duration."""
    from bathy_fix.core import ekf_runner

    original = ekf_runner.EkfRunner.add_fix
    log: list = []

    def add_fix(self, fix, *args, **kwargs):
        r = original(self, fix, *args, **kwargs)
        acc = getattr(r, "accepted", None)
        log.append((float(fix.t), None if acc is None else bool(acc),
                    str(getattr(r, "reason", ""))))
        return r

    ekf_runner.EkfRunner.add_fix = add_fix
    try:
        yield log
    finally:
        ekf_runner.EkfRunner.add_fix = original


def _get(d: Any, *keys: str) -> Any:
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def _reinits(ekf: dict) -> int:
    for k, v in (ekf or {}).items():
        if "reinit" in k.lower() and isinstance(v, (int, float)) and not isinstance(v, bool):
            return int(v)
    return 0


def convergence(data, epoch: float) -> float | None:
    """Mission time (s) from which the EKF counts as converged, or None (see the module
    docstring); ``epoch`` = the bag's t = 0 (s)."""
    e = data.ekf
    if e.shape[0] == 0:
        return None
    c = e[:, 4:].reshape(-1, 3, 3)[:, :2, :2]
    w = np.linalg.eigvalsh(0.5 * (c + np.swapaxes(c, 1, 2)))[:, -1]
    hit = np.flatnonzero(np.sqrt(np.maximum(w, 0)) <= CONVERGED_SIGMA)
    return float(e[hit[0], 0] - epoch + SETTLE_S) if hit.size else None


def figures(s: sim.Simulation, v: Variant, data, summ: dict, decisions: list) -> dict:
    """The figures of one replay (see the module docstring)."""
    epoch = s.config.epoch_ns * 1e-9
    stamps = np.array([o.stamp for o in data.outcomes], dtype=float) - epoch
    ok = np.array([o.ok for o in data.outcomes], dtype=bool)
    inform = informative(s, np.where(np.isfinite(stamps), stamps, 0.0))
    for streams, t0 in dropout_windows(v, s.duration):
        if "scan" not in streams:
            inform &= ~((stamps >= t0) & (stamps < t0 + DROPOUT_S))
    n_inf = int(inform.sum())
    ek = summ.get("ekf") or {}
    t_conv = convergence(data, epoch)
    rmse_conv = None
    if t_conv is not None:
        rows = data.ekf[data.ekf[:, 0] >= t_conv + epoch]
        if rows.shape[0]:
            err = rows[:, 1:3] - interp_truth(data.truth, rows[:, 0])[:, :2]
            eh2 = np.sum(err ** 2, axis=1)
            eh2 = eh2[np.isfinite(eh2)]
            rmse_conv = float(np.sqrt(eh2.mean())) if eh2.size else None
    # good fixes, and those the filter rejected after convergence
    ft = fix_table(data)
    e = ft["position"] - ft["truth"]
    nees = np.array([ek_ @ np.linalg.solve(c, ek_) if np.all(np.isfinite(ek_)) else np.nan
                     for ek_, c in zip(e, ft["covariance"])])
    good = {float(t) for t, n in zip(ft["t"], nees) if n <= GOOD_NEES}
    known = all(d[1] is not None for d in decisions)
    good_rej = None
    if known and t_conv is not None:
        good_rej = sum(1 for t, acc, _ in decisions
                       if not acc and t in good and t - epoch >= t_conv)
    elif known:
        good_rej = sum(1 for t, acc, _ in decisions if not acc and t in good)
    reasons = {k: n for k, n in summ["pings"]["by_reason"].items() if k != "ok"}
    return dict(
        pings=len(data.outcomes), informative=n_inf, used=int((ok & inform).sum()),
        used_pct=float(100.0 * (ok & inform).sum() / n_inf) if n_inf else None,
        skipped=dict(sorted(reasons.items(), key=lambda kv: -kv[1])[:3]),
        fix_rmse=_get(summ, "fixes", "horizontal_error_m", "rmse"),
        ekf_rmse=rmse_conv, ekf_rmse_all=_get(ek, "horizontal_error_m", "rmse"),
        ekf_dz_median=_get(ek, "vertical_error_m", "median"),
        nees=_get(ek, "nees", "mean"), converged_s=t_conv,
        fixes_ok=int(ok.sum()), rejected=ek.get("fixes_rejected"),
        rejected_by_reason=ek.get("rejected_by_reason"), good=len(good),
        good_rejected_after_conv=good_rej, reinit=_reinits(ek))


def targets(f: dict) -> dict[str, bool]:
    fr, er = f["fix_rmse"], f["ekf_rmse"]
    return {
        "used>=90%": bool(f["used_pct"] is not None and f["used_pct"] >= 90.0),
        "ekf<=0.6fix,0.5m": bool(fr is not None and er is not None and er <= 0.6 * fr
                                 and er <= 0.5),
        "nees 1-6": bool(f["nees"] is not None and 1.0 <= f["nees"] <= 6.0),
        "no good rejected": bool(f["good_rejected_after_conv"] == 0),
    }


def run_variant(v: Variant, duration: float, seed: int, bmap, start, tmp: Path, closed: bool,
                say) -> dict:
    t0 = time.perf_counter()
    s = sim.simulate(bmap, sim_config(v, duration, start), seed=seed)
    bag = tmp / v.name
    write_simulation(s, bag)
    out: dict[str, Any] = {"variant": v.name, "text": v.text, "duration_s": duration,
                           "simulate_s": time.perf_counter() - t0}
    say(f"  simulated and written in {out['simulate_s']:.1f} s ({len(s)} messages)")
    loops = [("open", [])] + ([("closed", [CLOSED_LOOP_YAML])] if closed else [])
    for loop, files in loops:
        t1 = time.perf_counter()
        opts = ReplayOptions(params=fp.load_params(files), ekf_params=ep.validate({}),
                             bmap=bmap, progress=False, write_bag=False, write_report=False,
                             jobs=1)
        with fix_decisions() as dec:
            data = replay(bag, tmp / f"{v.name}_{loop}", opts)
        summ = json.loads((tmp / f"{v.name}_{loop}" / "summary.json").read_text())
        f = figures(s, v, data, summ, dec)
        fed = (summ.get("ekf") or {}).get("fixes_accepted", 0) + (f["rejected"] or 0)
        if len(dec) != fed:
            say(f"  warning: {len(dec)} EKF fix updates recorded, the summary counts {fed}")
        f["replay_s"] = time.perf_counter() - t1
        f["targets"] = targets(f)
        out[loop] = f
        say(f"  {loop} loop: {f['pings']} pings replayed in {f['replay_s']:.1f} s; "
            f"{'/'.join('P' if ok else 'M' for ok in f['targets'].values())}")
    shutil.rmtree(bag, ignore_errors=True)
    return out


# ----------------------------------------------------------------------------- output
def _n(v: Any, fmt: str = "{:.2f}") -> str:
    return "-" if v is None else fmt.format(v)


def table(results: list[dict], loop: str) -> str:
    head = (f"{'variant':<14} {'pings':>5} {'inf':>5} {'used%':>6} {'fix':>5} {'ekf':>5} "
            f"{'(all)':>6} {'|dz|':>5} {'NEES':>8} {'conv':>5} {'ok':>5} {'rej':>5} "
            f"{'goodrej':>7} {'reinit':>6}  targets")
    lines = [head]
    for r in results:
        f = r.get(loop)
        if f is None:
            continue
        tg = "  ".join(f"{k} {'PASS' if ok else 'MISS'}" for k, ok in f["targets"].items())
        lines.append(
            f"{r['variant']:<14} {f['pings']:>5} {f['informative']:>5} "
            f"{_n(f['used_pct'], '{:.1f}'):>6} {_n(f['fix_rmse']):>5} {_n(f['ekf_rmse']):>5} "
            f"{_n(f['ekf_rmse_all']):>6} {_n(f['ekf_dz_median']):>5} "
            f"{_n(f['nees'], '{:.3g}'):>8} {_n(f['converged_s'], '{:.0f}'):>5} "
            f"{f['fixes_ok']:>5} {_n(f['rejected'], '{}'):>5} "
            f"{_n(f['good_rejected_after_conv'], '{}'):>7} {f['reinit']:>6}  {tg}")
    return "\n".join(lines)


def details(results: list[dict], loop: str) -> str:
    lines = []
    for r in results:
        f = r.get(loop)
        if f is None:
            continue
        sk = ", ".join(f"{k} {n}" for k, n in f["skipped"].items()) or "none"
        rj = ", ".join(f"{k} {n}" for k, n in (f["rejected_by_reason"] or {}).items()) or "none"
        lines.append(f"  {r['variant']:<14} skipped: {sk}; EKF rejections: {rj}")
    return "\n".join(lines)


def _header(args, n: int) -> str:
    try:
        rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               check=True).stdout.strip()
        rev += "+changes" if dirty else ""
    except (OSError, subprocess.CalledProcessError):
        rev = "unknown"
    when = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    return (f"# bench/nav_robustness.py at {rev} ({when}); {n} variants of {args.duration:g} s, "
            f"seed {args.seed}; {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f} before")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="45 s missions (development)")
    ap.add_argument("--duration", type=float, default=None,
                    help="mission seconds (240; 45 with --quick); 10-300")
    ap.add_argument("--only", default="", help="comma-separated variant names")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--terrain", choices=("relief", "demo"), default="relief",
                    help="synthetic relief of RMS 4 m (default) or the demo map's rough region")
    ap.add_argument("--no-closed", action="store_true", help="open loop only")
    ap.add_argument("--json", type=Path, default=None, help="write the figures as JSON here")
    args = ap.parse_args(argv)
    if args.duration is None:
        args.duration = 45.0 if args.quick else 240.0
    if not 10.0 <= args.duration <= 300.0:
        ap.error(f"--duration must be in [10, 300] s, got {args.duration:g}")
    names = [n.strip() for n in args.only.split(",") if n.strip()]
    known = {v.name: v for v in VARIANTS}
    bad = [n for n in names if n not in known]
    if bad:
        ap.error(f"--only: unknown variant(s) {', '.join(bad)}; known: {', '.join(known)}")
    chosen = [known[n] for n in names] if names else VARIANTS
    t_all = time.perf_counter()

    def say(msg: str) -> None:
        print(f"[{time.perf_counter() - t_all:6.0f} s] {msg}", file=sys.stderr, flush=True)

    print(_header(args, len(chosen)), flush=True)
    bmap, start, where = terrain_map(args.terrain)
    print(f"# terrain: {where}; run north from ({start[0]:.0f}, {start[1]:.0f}) at {SPEED} m/s, "
          f"{ALTITUDE:g} m altitude", flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="nav_robustness_"))
    results = []
    try:
        warm = sim.simulate(bmap, sim_config(VARIANTS[0], 10.0, start), seed=args.seed)
        write_simulation(warm, tmp / "warm")
        replay(tmp / "warm", tmp / "warm_out", ReplayOptions(bmap=bmap, progress=False,
                                                             write_bag=False,
                                                             write_report=False))
        say("JIT caches warm")
        for i, v in enumerate(chosen):
            say(f"[{i + 1}/{len(chosen)}] {v.name}: {v.text}")
            results.append(run_variant(v, args.duration, args.seed, bmap, start, tmp,
                                       not args.no_closed, say))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    for v in chosen:
        print(f"  {v.name:<14} {v.text}")
    for loop in ("open", "closed"):
        if any(loop in r for r in results):
            prior = ("prior = INS" if loop == "open"
                     else "prior = EKF, config/closed_loop.yaml")
            print(f"\n{loop} loop ({prior}); fix / ekf = horizontal RMSE (m; ekf after "
                  "convergence, (all) the whole mission), |dz| = EKF median vertical error "
                  "(m), conv = s when converged, rej = ok fixes rejected by the EKF, goodrej = "
                  "good fixes rejected after convergence")
            print(table(results, loop))
            print(details(results, loop))
    n_pass = sum(all(r[lp]["targets"].values()) for r in results for lp in ("open", "closed")
                 if lp in r)
    n_all = sum(1 for r in results for lp in ("open", "closed") if lp in r)
    wall = time.perf_counter() - t_all
    print(f"\n{n_pass} of {n_all} variant runs meet every target; wall time {wall:.0f} s "
          f"({os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f} after)")
    if args.json:
        args.json.write_text(json.dumps({"terrain": where,
                                         "args": {k: (str(v) if isinstance(v, Path) else v)
                                                  for k, v in vars(args).items()
                                                  if k != "json"},
                                         "results": results}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
