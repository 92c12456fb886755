"""Shared set-up of the estimator benches: the shipped map, true positions, and pings.

Pings come from :func:`bathy_fix.core.montecarlo.model_ping` (the paper's configuration,
:mod:`bathy_fix.core.sensors`, noise drawn from the estimator's own model), the generator the
estimator's tests use too.  The vehicle flies ``ALTITUDE`` m above the seafloor with a random
heading.
"""

from __future__ import annotations

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from bathy_fix.core.bathymetry import BathymetryMap  # noqa: E402
from bathy_fix.core.montecarlo import model_ping as make_ping  # noqa: E402

__all__ = ["ALTITUDE", "REPO", "demo_map", "make_ping", "true_positions"]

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
