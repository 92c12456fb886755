"""Shared ping generation for the estimator benches (and mirrored by its tests).

The paper's configuration (DESIGN.md 4): a forward-looking 48-beam cone at 15 deg depression,
120 deg fan at 2.5 deg spacing, range noise sigma = 0.05 * range, DVL altitude sigma = 0.1 m,
5 m map.  The vehicle flies ``ALTITUDE`` m above the seafloor with a random heading.

Noise is drawn from the model the estimator assumes: Gaussian with sigma_i = cv * t_i (true
range), or Laplace with b_i = sigma_i / sqrt(2) (same variance).  The sigmas handed to the
estimator come from the MEASURED ranges (:func:`range_sigmas`), as a real system must.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from bathy_fix.core import frames  # noqa: E402
from bathy_fix.core.bathymetry import BathymetryMap  # noqa: E402
from bathy_fix.core.estimator import Ping, ping_from_beams, range_sigmas  # noqa: E402

__all__ = [
    "ALTITUDE",
    "CV",
    "DVL_SIGMA",
    "N_BEAMS",
    "PAPER_BEAMS",
    "demo_map",
    "make_ping",
    "ping_geometry",
    "true_positions",
]

N_BEAMS = 48
DEPRESSION = np.radians(-15.0)
AZIMUTHS = np.radians(np.arange(N_BEAMS) * 2.5 - 58.75)
#: (48, 3) sonar-frame (FLU) beam vectors of the paper's cone.
PAPER_BEAMS = frames.cone_beams(DEPRESSION, AZIMUTHS)
CV = 0.05
DVL_SIGMA = 0.1
ALTITUDE = 20.0


def demo_map() -> BathymetryMap:
    """The shipped map, maps/demo_bay.tif."""
    return BathymetryMap.from_file(REPO / "maps" / "demo_bay.tif")


def ping_geometry(heading: float, pitch: float = 0.0, roll: float = 0.0) -> Ping:
    """A template Ping (48 sonar rays + the DVL ray) for an attitude; ranges are dummies."""
    q = frames.quat_from_hpr(heading, pitch, roll)
    return ping_from_beams(PAPER_BEAMS, np.ones(N_BEAMS), mount_xyz=[0.0, 0.0, 0.0],
                           mount_rotation=np.eye(3), attitude_q=q, altitude=1.0)


def true_positions(bmap: BathymetryMap, rng: np.random.Generator, n: int, bounds,
                   altitude: float = ALTITUDE, margin: float = 0.0) -> np.ndarray:
    """(n, 3) positions uniform in ``bounds`` = (xmin, xmax, ymin, ymax), ``altitude`` m above
    the seafloor.  ``margin`` (m) shrinks the box on every side."""
    xmin, xmax, ymin, ymax = bounds
    x = rng.uniform(xmin + margin, xmax - margin, n)
    y = rng.uniform(ymin + margin, ymax - margin, n)
    z = bmap.elevation(x, y) + altitude
    return np.column_stack([x, y, z])


def make_ping(bmap: BathymetryMap, truth, rng: np.random.Generator, noise: str = "gaussian",
              heading: float | None = None, pitch: float = 0.0, roll: float = 0.0,
              cv: float = CV, dvl_sigma: float = DVL_SIGMA, noise_free: bool = False):
    """One ping at ``truth`` with noise drawn from ``noise`` ("gaussian" | "laplace").

    Returns (ping, true_ranges).  Rays that miss the map get NaN (no detection).
    """
    if heading is None:
        heading = rng.uniform(0.0, 2.0 * np.pi)
    g = ping_geometry(heading, pitch, roll)
    truth = np.asarray(truth, dtype=float)
    t = bmap.raycast(truth[None, :] + g.offsets, g.directions).t
    sig_true = np.append(cv * t[:N_BEAMS], dvl_sigma)
    if noise_free:
        d = t.copy()
    elif noise == "gaussian":
        d = t + sig_true * rng.standard_normal(t.size)
    elif noise == "laplace":
        d = t + rng.laplace(0.0, sig_true / np.sqrt(2.0))
    else:
        raise ValueError(f"noise must be 'gaussian' or 'laplace', got {noise!r}")
    sig = np.append(range_sigmas(d[:N_BEAMS], cv), dvl_sigma)
    # the template's noise model (range_cv, range_sigma_min) comes along, as from
    # ping_from_beams: the estimator's final refinement takes the sigmas at predicted ranges
    return replace(g, ranges=d, sigmas=sig), t
