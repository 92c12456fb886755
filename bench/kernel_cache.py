"""What numba's disk cache saves: the kernels' warm-up in a fresh process, cold then cached.

Each run is a new interpreter with ``NUMBA_CACHE_DIR`` set to a new empty folder (so this
bench neither reads nor spoils the source tree's cache): the first run compiles every kernel
(:func:`bathy_fix.core.kernels.warm_up`), the next ones load them from that folder.  Prints
wall and CPU seconds of the warm-up per run and the cold / cached ratio, and the load average
(a shared machine stretches the wall time, not the CPU time).

    python bench/kernel_cache.py [--cached-runs 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

_CODE = """
import json, time
t0, c0 = time.perf_counter(), time.process_time()
from bathy_fix.core import kernels
cold = kernels.cold_kernels()
kernels.warm_up()
print(json.dumps({"cold": len(cold), "wall_s": time.perf_counter() - t0,
                  "cpu_s": time.process_time() - c0, "left": kernels.cold_kernels()}))
"""


def _run(cache: str) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache,
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-c", _CODE], capture_output=True, text=True, env=env,
                       check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cached-runs", type=int, default=2)
    args = ap.parse_args()
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as cache:
        runs = [_run(cache) for _ in range(1 + args.cached_runs)]
    for k, r in enumerate(runs):
        print(f"run {k} ({'cold' if k == 0 else 'cached'}): {r['cold']} kernels to compile, "
              f"warm-up {r['wall_s']:.2f} s wall, {r['cpu_s']:.2f} s CPU; not cached after: "
              f"{r['left'] or 'none'}")
    cached = min(r["wall_s"] for r in runs[1:])
    print(f"cold / cached wall: {runs[0]['wall_s'] / cached:.0f}x "
          f"({runs[0]['wall_s']:.1f} s -> {cached:.2f} s)")
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
