"""Shared set-up of the estimator benches: the shipped map, true positions, and pings.

Pings come from :func:`bathy_fix.core.montecarlo.model_ping` (the paper's configuration,
:mod:`bathy_fix.core.sensors`, noise drawn from the estimator's own model), the generator the
estimator's tests use too.  The vehicle flies ``ALTITUDE`` m above the seafloor with a random
heading.
"""

from __future__ import annotations

import importlib
import io
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from bathy_fix.core.bathymetry import BathymetryMap  # noqa: E402
from bathy_fix.core.montecarlo import model_ping as make_ping  # noqa: E402

__all__ = ["ALTITUDE", "REPO", "baseline_fixer", "current_fixer", "demo_map", "make_ping",
           "reference_estimator", "true_positions"]

ALTITUDE = 20.0


def demo_map() -> BathymetryMap:
    """The shipped map, maps/demo_bay.tif."""
    return BathymetryMap.from_file(REPO / "maps" / "demo_bay.tif")


def true_positions(bmap: BathymetryMap, rng: np.random.Generator, n: int, bounds,
                   altitude: float = ALTITUDE, margin: float = 0.0) -> np.ndarray:
    """(n, 3) positions uniform in ``bounds`` = (xmin, xmax, ymin, ymax), ``altitude`` m above
    the seafloor.  ``margin`` (m) shrinks the box on every side."""
    xmin, xmax, ymin, ymax = bounds
    x = rng.uniform(xmin + margin, xmax - margin, n)
    y = rng.uniform(ymin + margin, ymax - margin, n)
    z = bmap.elevation(x, y) + altitude
    return np.column_stack([x, y, z])


def reference_estimator(rev: str):
    """The estimator package (``bathy_fix.core.estimator``) as it was at git revision ``rev``
    (empty: the merge base of HEAD and main), imported beside the working tree's: for
    before/after timings and results in one run on one (shared, noisy) machine.

    ``bathy_fix/core`` and ``bathy_fix/errors.py`` of ``rev`` are unpacked into a temporary
    folder as the package ``bathy_fix_<rev>`` (core's imports are relative); its numba
    kernels compile there on first use.
    Returns the module; ``module.REVISION`` is the full commit hash.
    """
    if not rev:
        rev = subprocess.run(["git", "-C", str(REPO), "merge-base", "HEAD", "main"],
                             capture_output=True, text=True, check=True).stdout.strip()
    commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", rev], capture_output=True,
                            text=True, check=True).stdout.strip()
    name = f"bathy_fix_{commit[:10]}"
    if name + ".core.estimator" in sys.modules:
        return sys.modules[name + ".core.estimator"]
    blob = subprocess.run(["git", "-C", str(REPO), "archive", commit, "bathy_fix/core",
                           "bathy_fix/errors.py"], capture_output=True, check=True).stdout
    root = Path(tempfile.mkdtemp(prefix="bathy_fix_ref_"))
    with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
        tar.extractall(root, filter="data")
    (root / "bathy_fix").rename(root / name)
    (root / name / "__init__.py").write_text("")
    sys.path.insert(0, str(root))
    try:
        module = importlib.import_module(name + ".core.estimator")
    finally:
        sys.path.remove(str(root))
    module.REVISION = commit
    return module


def current_fixer(threads: int):
    """The working tree's fix (bmap, ping, start, cov) -> Fix on ``threads`` threads."""
    from bathy_fix.core.estimator import FixConfig, estimate_fix

    cfg = FixConfig(threads=threads)
    return lambda m, p, s, c: estimate_fix(m, p, s, c, config=cfg)


def baseline_fixer(ref, threads: int):
    """The fix of ``ref`` (:func:`reference_estimator`) on ``threads`` threads.

    A baseline with ``FixConfig.threads`` sets its own numba threads from it (its default,
    1, would undo ``set_num_threads``); an older one runs on the caller's, set here for the
    call and restored after it."""
    import numba

    threaded = "threads" in getattr(ref.FixConfig, "__dataclass_fields__", {})
    kw = {"config": ref.FixConfig(threads=threads)} if threaded else {}

    def fix(m, p, s, c):
        numba.set_num_threads(threads)
        try:
            return ref.estimate_fix(m, p, s, c, **kw)
        finally:
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return fix
