"""Tests of bathy_fix.core.sensors: the paper's cone and fan, the noise model names."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bathy_fix.core import frames, infomap, montecarlo
from bathy_fix.core import sensors as S


def test_paper_beams_are_the_papers_cone():
    b = S.paper_beams()
    assert b.shape == (S.PAPER_N_BEAMS, 3) == (48, 3)
    np.testing.assert_allclose(np.linalg.norm(b, axis=1), 1.0, atol=1e-15)
    # every beam 15 deg below the sonar's x-y plane: a cone, not a plane
    np.testing.assert_allclose(b[:, 2], -math.sin(math.radians(15.0)), atol=1e-15)
    # azimuths (to port positive, as LaserScan angles) from +58.75 to -58.75 deg, 2.5 apart
    az = np.degrees(np.arctan2(b[:, 1], b[:, 0]))
    np.testing.assert_allclose(az, 58.75 - 2.5 * np.arange(48), atol=1e-12)
    np.testing.assert_allclose(np.degrees(S.paper_scan_angles()), az, atol=1e-12)
    assert S.paper_beams() is b and not b.flags.writeable
    with pytest.raises(ValueError):
        b[0, 0] = 1.0


def test_users_share_the_definition():
    np.testing.assert_array_equal(montecarlo.PAPER_BEAMS, S.paper_beams())
    np.testing.assert_array_equal(infomap.DEFAULT_SCAN_ANGLES, S.paper_scan_angles())
    np.testing.assert_allclose(infomap.default_sensor().beams, S.paper_beams(), atol=1e-15)
    # the fix node's construction from LaserScan angles (core.pipeline, cone geometry)
    np.testing.assert_allclose(frames.cone_beams(-math.radians(S.PAPER_DEPRESSION_DEG),
                                                 -S.paper_scan_angles()), S.paper_beams())


def test_fan_angles():
    np.testing.assert_allclose(np.degrees(S.fan_angles(4, 10.0)), [15.0, 5.0, -5.0, -15.0])
    assert S.fan_angles(1, 3.0).tolist() == [0.0]
    for n, spacing, name in ((0, 2.5, "n_beams"), (2.5, 2.5, "n_beams"), (True, 2.5, "n_beams"),
                             (4, -1.0, "spacing_deg"), (4, math.nan, "spacing_deg")):
        with pytest.raises(ValueError, match=name):
            S.fan_angles(n, spacing)


def test_check_noise_names_the_argument():
    assert S.NOISE_MODELS == ("gaussian", "laplace")
    for noise in S.NOISE_MODELS:
        assert S.check_noise(noise) == noise
    with pytest.raises(ValueError, match=r"SensorModel\.noise must be one of .*'cauchy'"):
        S.check_noise("cauchy", "SensorModel.noise")
