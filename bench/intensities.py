"""What weighting the beams by their scan intensities does, over several simulated missions.

The simulator's sonar has weak far beams (the paper's beams above 35: noise up to 1.6x, and
their outlier rate with it) and writes each beam's LaserScan intensity as 1 / that gain.
fix_node's ``scan_intensities`` 'auto' (the default) divides each beam's sigma by it for such
bags; 'ignore' models every beam at range_cv.  For ``--seeds`` missions of ``--duration`` s
over the demo map's rough region (10 Hz pings, the simulator's INS), each replayed open loop
(prior = the INS) and closed loop (prior = the EKF), with 'ignore' and with 'auto':
statuses, the ok fixes' mean NEES (3 when consistent), the share of ok fixes outside their
99.9 % gate, the median horizontal fix error and the EKF's.

Run: ``.venv/bin/python bench/intensities.py [--seeds 1 2 3 4] [--duration 60]``.
Not part of the test run.
"""

from __future__ import annotations

import argparse
import collections
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from replay_speed import CLOSED_LOOP_YAML, make_bag  # noqa: E402

from bathy_fix.interfaces.params import fix_node as fp  # noqa: E402
from bathy_fix.replay import ReplayOptions, replay  # noqa: E402
from bathy_fix.replay.summary import summarize  # noqa: E402
from bathy_fix.core import sim  # noqa: E402
from bathy_fix.core.bathymetry import BathymetryMap  # noqa: E402

def one(bag: Path, out: Path, bmap, closed: bool, mode: str) -> dict:
    params = fp.load_params([CLOSED_LOOP_YAML] if closed else [],
                            overrides={"scan_intensities": mode})
    data = replay(bag, out, ReplayOptions(params=params, bmap=bmap, progress=False,
                                          write_report=False, write_bag=False, jobs=1))
    status = collections.Counter(o.fix.status for o in data.outcomes if o.fix is not None)
    # the ok fixes' NEES and errors against the bag's truth, as summary.json has them
    s = summarize(data, bmap)
    fixes = s["fixes"]
    nees = fixes.get("nees") or {}
    n_ok = nees.get("n", 0)

    def val(v):
        return np.nan if v is None else v

    ekf = ((s.get("ekf") or {}).get("horizontal_error_m") or {}).get("median")
    return dict(status=status, n_ok=n_ok, nees=val(nees.get("mean")),
                outside=round(val(nees.get("fraction_outside_99_9")) * n_ok) if n_ok else 0,
                err=val((fixes.get("horizontal_error_m") or {}).get("median")), ekf=val(ekf))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--duration", type=float, default=60.0, help="mission seconds (60)")
    args = ap.parse_args(argv)
    bmap = BathymetryMap.from_file(ROOT / "maps" / "demo_bay.tif")
    tmp = Path(tempfile.mkdtemp())
    total = collections.defaultdict(lambda: collections.defaultdict(float))
    try:
        print(f"{'seed':>4} {'loop':<6} {'intensities':<11} {'ok':>5} {'bad_fit':>7} "
              f"{'ambig':>5} {'other':>5} {'NEES':>5} {'outside':>7} {'fix m':>6} {'ekf m':>6}",
              flush=True)
        for seed in args.seeds:
            bag = tmp / f"b{seed}"
            make_bag(bmap, bag, args.duration, 10.0, "rough", sim.InsModel(), seed)
            for closed in (False, True):
                for mode in ("ignore", "auto"):
                    r = one(bag, tmp / f"o{seed}{closed}{mode}", bmap, closed, mode)
                    st = r["status"]
                    other = sum(st.values()) - st["ok"] - st["bad_fit"] - st["ambiguous"]
                    loop = "closed" if closed else "open"
                    print(f"{seed:>4} {loop:<6} {mode:<11} {st['ok']:>5} {st['bad_fit']:>7} "
                          f"{st['ambiguous']:>5} {other:>5} {r['nees']:>5.2f} "
                          f"{r['outside']:>7} {r['err']:>6.2f} {r['ekf']:>6.2f}", flush=True)
                    t = total[(loop, mode)]
                    for k in ("ok", "bad_fit", "ambiguous"):
                        t[k] += st[k]
                    t["pings"] += sum(st.values())
                    t["outside"] += r["outside"]
                    t["nees_sum"] += r["nees"] * r["n_ok"]
                    t["ekf"] += r["ekf"] / len(args.seeds)
        print(f"\nover {len(args.seeds)} missions of {args.duration:g} s:")
        for (loop, mode), t in sorted(total.items()):
            print(f"  {loop:<6} {mode:<6}: ok {100 * t['ok'] / t['pings']:.1f} %, bad_fit "
                  f"{100 * t['bad_fit'] / t['pings']:.1f} %, ambiguous "
                  f"{100 * t['ambiguous'] / t['pings']:.1f} %; ok outside the gate "
                  f"{100 * t['outside'] / max(t['ok'], 1):.2f} %, mean NEES "
                  f"{t['nees_sum'] / max(t['ok'], 1):.2f}; mean EKF median {t['ekf']:.2f} m")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
