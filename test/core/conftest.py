"""Maps shared by the core tests."""

from __future__ import annotations

import numpy as np
import pytest

from bathy_fix.core import terrain
from bathy_fix.core.bathymetry import BathymetryMap


@pytest.fixture(scope="module")
def hills_map():
    """A smooth, non-periodic hill field (several metres of relief over ~100 m)."""
    x, y = terrain.grid_axes((500.0, 500.0), 5.0)
    X, Y = np.meshgrid(x, y)
    z = (-20.0 + 4.0 * np.sin(2 * np.pi * X / 170 + 0.3) * np.sin(2 * np.pi * Y / 130 + 1.1)
         + 3.0 * np.sin(2 * np.pi * (X + 0.6 * Y) / 110)
         + 2.0 * np.cos(2 * np.pi * (0.7 * X - Y) / 90 + 0.5))
    return BathymetryMap.from_grid(x, y, z)
