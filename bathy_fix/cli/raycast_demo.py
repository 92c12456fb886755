"""``bathy_fix raycast-demo``: the paper's sonar cast at a synthetic seafloor.

Prints the range and its derivatives of every beam of the paper's 48-beam cone
(:mod:`bathy_fix.core.sensors`) from a vehicle heading east above a smooth synthetic
seafloor; ``make demo`` runs it when the shipped bag ``bags/demo`` is missing.
"""

from __future__ import annotations

import argparse

__all__ = ['ARGUMENTS', 'HELP', 'run']

HELP = 'cast a 48-beam 15-degree sonar cone at a synthetic seafloor'

ARGUMENTS = [
    (('--altitude',), {'type': float, 'default': 20.0,
                       'help': 'vehicle height above the seafloor (m), %(default)s'}),
]


def run(args: argparse.Namespace) -> int:
    """The ``raycast-demo`` command; returns the exit code."""
    import math

    import numpy as np

    from bathy_fix.core.bathymetry import BathymetryMap
    from bathy_fix.core.frames import cone_beams
    from bathy_fix.core.sensors import PAPER_DEPRESSION_DEG, paper_scan_angles

    if not args.altitude > 0:
        raise ValueError(f'--altitude must be positive, got {args.altitude}')
    x = np.arange(0.0, 505.0, 5.0)
    y = np.arange(0.0, 505.0, 5.0)
    xx, yy = np.meshgrid(x, y)
    z = -100.0 + 0.05 * xx + 4.0 * np.sin(xx / 40.0) * np.cos(yy / 55.0)
    m = BathymetryMap.from_grid(x, y, z, crs='EPSG:32619')
    pos = np.array([250.0, 250.0, float(m.elevation(250.0, 250.0)) + args.altitude])
    # Vehicle heading east (map +x), level: its FLU frame is the map frame.  Azimuths are
    # positive to starboard (map -y), the negated LaserScan angles.
    az = -paper_scan_angles()
    dirs = cone_beams(-math.radians(PAPER_DEPRESSION_DEG), az)
    hits = m.raycast(np.repeat(pos[None, :], len(az), axis=0), dirs)
    print(f'map {m.shape} nodes, 5 m spacing; vehicle at {np.round(pos, 2).tolist()} '
          f'({args.altitude:g} m above the seafloor), heading east')
    print(' azimuth_deg  range_m   dt/dx   dt/dy   dt/dz')
    for a, t, j in zip(np.degrees(az), hits.t, hits.jacobian):
        print(f'{a:11.2f} {t:8.2f} {j[0]:7.3f} {j[1]:7.3f} {j[2]:7.3f}')
    n_hit = int(np.count_nonzero(np.isfinite(hits.t)))
    print(f'{n_hit}/{len(az)} beams hit the seafloor')
    return 0
