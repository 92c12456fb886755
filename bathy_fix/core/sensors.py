"""The sensors of Sarma 2007's experiment, and the range noise models: one definition.

The paper (Sarma, Oceans 2007) flies a forward-looking multibeam sonar of 48 beams on a cone
at 15 deg depression, fanned over 120 deg at 2.5 deg spacing, with range noise of
coefficient of variation 0.05 (``sigma = 0.05 x range``) and a DVL altitude of sigma 0.1 m.
The simulator, the Monte Carlo pings, the fix-ability maps and the command line's defaults
all start from these values; this module is where they are written down.  It imports
numpy only when an array is asked for (:func:`paper_beams`, ...): the command line reads
the noise names and the paper's numbers to build its parser.

Conventions
-----------
Scan angles are ``sensor_msgs/LaserScan`` angles: rad, counter-clockwise about the sonar's
z axis (to port positive), listed in scan order from port to starboard.  Beam vectors are
unit vectors in ``sonar_link`` (FLU); the cone's beams come from
:func:`bathy_fix.core.frames.cone_beams` with ``depression = -PAPER_DEPRESSION_DEG`` and
``azimuth = -angle`` (its azimuth is positive to starboard).

Noise models
------------
``"gaussian"``: the log-likelihood is ``-sum (d - t)^2 / (2 sigma^2)`` (L2).
``"laplace"``: ``-sum |d - t| / b`` with ``b = sigma / sqrt(2)`` (the paper's L1; the same
variance as the Gaussian of that sigma).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

__all__ = [
    "JANUS_BEAM_ANGLE_DEG",
    "NOISE_MODELS",
    "PAPER_BEAM_SPACING_DEG",
    "PAPER_DEPRESSION_DEG",
    "PAPER_DVL_SIGMA",
    "PAPER_N_BEAMS",
    "PAPER_RANGE_CV",
    "PAPER_RANGE_SIGMA_MIN",
    "check_noise",
    "fan_angles",
    "janus_beams",
    "paper_beams",
    "paper_scan_angles",
]

#: Range noise models a fix, a bound or a simulation can assume.
NOISE_MODELS = ("gaussian", "laplace")

#: The paper's sonar: beams per ping, their depression (deg, downward positive) and the
#: angle between neighbouring beams (deg).
PAPER_N_BEAMS = 48
PAPER_DEPRESSION_DEG = 15.0
PAPER_BEAM_SPACING_DEG = 2.5

#: The paper's noise: sonar ``sigma = max(cv x range, sigma_min)`` and the DVL altitude's sigma.
PAPER_RANGE_CV = 0.05
PAPER_RANGE_SIGMA_MIN = 0.1  # m
PAPER_DVL_SIGMA = 0.1  # m


def check_noise(noise: str, name: str = "noise") -> str:
    """``noise`` if it is one of :data:`NOISE_MODELS`, else ``ValueError`` naming ``name``."""
    if noise not in NOISE_MODELS:
        raise ValueError(f"{name} must be one of {NOISE_MODELS}, got {noise!r}")
    return noise


def fan_angles(n_beams: int = PAPER_N_BEAMS,
               spacing_deg: float = PAPER_BEAM_SPACING_DEG) -> np.ndarray:
    """(n_beams,) LaserScan angles (rad) of a fan symmetric about the sonar's x axis.

    Scan order from port to starboard: ``(n_beams - 1) / 2 x spacing`` down to its negative
    (the paper's fan: +58.75 .. -58.75 deg).
    """
    import numpy as np

    if isinstance(n_beams, bool) or int(n_beams) != n_beams or n_beams < 1:
        raise ValueError(f"n_beams must be an integer >= 1, got {n_beams!r}")
    if not (math.isfinite(spacing_deg) and spacing_deg >= 0):
        raise ValueError(f"spacing_deg must be finite and >= 0, got {spacing_deg!r}")
    return np.radians((0.5 * (n_beams - 1) - np.arange(int(n_beams))) * spacing_deg)


@lru_cache(maxsize=1)
def paper_scan_angles() -> np.ndarray:
    """(48,) LaserScan angles (rad) of the paper's fan, scan order; read-only."""
    angles = fan_angles()
    angles.setflags(write=False)
    return angles


@lru_cache(maxsize=1)
def paper_beams() -> np.ndarray:
    """(48, 3) unit beam vectors of the paper's cone in ``sonar_link`` (FLU), scan order;
    read-only."""
    from .frames import cone_beams

    beams = cone_beams(-math.radians(PAPER_DEPRESSION_DEG), -paper_scan_angles())
    beams.setflags(write=False)
    return beams


#: Beam angle from vertical of a Janus DVL (deg): the common 30 deg four-beam head.
JANUS_BEAM_ANGLE_DEG = 30.0


def janus_beams(angle_deg: float = JANUS_BEAM_ANGLE_DEG) -> np.ndarray:
    """(4, 3) unit beam vectors of a 4-beam Janus DVL in its sensor frame (FLU, z up):
    ``angle_deg`` from straight down towards fore, aft, port and starboard, in that order.

    A DVL reporting its four bottom ranges as a 4-point PointCloud2 (points ``range * beam``)
    or on these explicit vectors (``sonar_geometry: vectors``) is a fix sensor like a
    multibeam; one ping of four rays fixes nothing, a window of them does (design §3.9).
    """
    import numpy as np

    a = float(angle_deg)
    if not (math.isfinite(a) and 0.0 < a < 90.0):
        raise ValueError(f"angle_deg must be in (0, 90), got {angle_deg!r}")
    s, c = math.sin(math.radians(a)), math.cos(math.radians(a))
    return np.array([[s, 0.0, -c], [-s, 0.0, -c], [0.0, s, -c], [0.0, -s, -c]])
