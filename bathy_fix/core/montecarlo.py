"""Pings drawn from the estimator's own measurement model, for Monte Carlo studies.

The paper's configuration (:mod:`bathy_fix.core.sensors`): a forward-looking 48-beam cone at
15 deg depression, 120 deg fan at 2.5 deg spacing, range noise sigma = 0.05 x range, DVL
altitude sigma = 0.1 m; sonar and DVL at base_link (no lever arms).  Noise is drawn from the model
:func:`bathy_fix.core.estimator.estimate_fix` assumes: Gaussian with sigma_i = cv * t_i
(the TRUE range t_i), or Laplace with b_i = sigma_i / sqrt(2) (the same variance); the
sigmas handed to the estimator come from the MEASURED ranges (``range_sigmas``), as a real
system's must.  No gross outliers, dropouts or weak beams: :mod:`bathy_fix.core.sim` has
those.

Used by ``bench/efficiency.py``, ``bench/fix_speed.py`` and the estimator's tests, so that
they draw the same pings from the same seeds.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from . import frames
from .bathymetry import BathymetryMap
from .estimator import Ping, ping_from_beams, range_sigmas
from .sensors import PAPER_DVL_SIGMA, PAPER_N_BEAMS, PAPER_RANGE_CV, check_noise, paper_beams

__all__ = ["CV", "DVL_SIGMA", "N_BEAMS", "PAPER_BEAMS", "model_ping", "ping_template"]

#: The paper's sonar (:mod:`bathy_fix.core.sensors`): beams per ping, and (``PAPER_BEAMS``)
#: their (48, 3) sonar-frame (FLU) unit vectors on the cone in scan order, the order of the
#: first 48 ranges of every ping here.
N_BEAMS = PAPER_N_BEAMS
PAPER_BEAMS = paper_beams()
#: The paper's noise: sonar range coefficient of variation, DVL altitude sigma (m).
CV = PAPER_RANGE_CV
DVL_SIGMA = PAPER_DVL_SIGMA


def ping_template(heading: float, pitch: float = 0.0, roll: float = 0.0) -> Ping:
    """The 48 sonar rays plus the DVL ray for an attitude (rad); ranges are dummies (1 m)."""
    q = frames.quat_from_hpr(heading, pitch, roll)
    return ping_from_beams(PAPER_BEAMS, np.ones(N_BEAMS), mount_xyz=[0.0, 0.0, 0.0],
                           mount_rotation=np.eye(3), attitude_q=q, altitude=1.0)


def model_ping(bmap: BathymetryMap, truth, rng: np.random.Generator | None,
               noise: str = "gaussian", heading: float | None = None, pitch: float = 0.0,
               roll: float = 0.0, cv: float = CV, dvl_sigma: float = DVL_SIGMA,
               noise_free: bool = False) -> tuple[Ping, np.ndarray]:
    """One ping at ``truth`` ((3,) map frame, m) with noise drawn from ``noise``
    ("gaussian" | "laplace"); heading uniform in [0, 2 pi) unless given (rad).

    Returns (ping, true ranges (49,)).  Rays that miss the map get NaN (no detection).  The
    ping carries the template's noise model (``range_cv``, ``range_sigma_min``), as from
    ``ping_from_beams``.  ``rng`` may be None with ``noise_free`` and a ``heading``.
    """
    check_noise(noise)
    if heading is None:
        heading = rng.uniform(0.0, 2.0 * np.pi)
    g = ping_template(heading, pitch, roll)
    truth = np.asarray(truth, dtype=float)
    t = bmap.raycast(truth[None, :] + g.offsets, g.directions).t
    sig_true = np.append(cv * t[:N_BEAMS], dvl_sigma)
    if noise_free:
        d = t.copy()
    elif noise == "gaussian":
        d = t + sig_true * rng.standard_normal(t.size)
    else:
        d = t + rng.laplace(0.0, sig_true / np.sqrt(2.0))
    sig = np.append(range_sigmas(d[:N_BEAMS], cv), dvl_sigma)
    return replace(g, ranges=d, sigmas=sig), t
