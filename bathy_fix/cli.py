"""The ``bathy_fix`` command line (console script and ``python -m bathy_fix``).

Minimal scaffold with a subcommand registry; the lead extends it.  Add a command with::

    @command('name', help='one line', arguments=[(('--flag',), {'type': int})])
    def _name(args: argparse.Namespace) -> int:
        ...
        return 0

Commands return a process exit code.  Domain errors (``ValueError`` subclasses from
``bathy_fix.errors``) are reported on stderr with exit code 2, never as tracebacks.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
import sys
from typing import Any, Callable, Sequence

__all__ = ['COMMANDS', 'command', 'build_parser', 'main']

Handler = Callable[[argparse.Namespace], int]


@dataclass(frozen=True)
class Command:
    """A registered subcommand: its help line, argparse arguments and handler."""

    name: str
    help: str
    handler: Handler
    arguments: list[tuple[tuple[str, ...], dict[str, Any]]] = field(default_factory=list)


COMMANDS: dict[str, Command] = {}


def command(name: str, help: str, arguments: Sequence[tuple[tuple[str, ...], dict]] = ()):
    """Register the decorated function as subcommand ``name``."""
    def register(fn: Handler) -> Handler:
        if name in COMMANDS:
            raise ValueError(f'command {name!r} is already registered')
        COMMANDS[name] = Command(name, help, fn, list(arguments))
        return fn
    return register


def build_parser() -> argparse.ArgumentParser:
    from bathy_fix import __version__

    parser = argparse.ArgumentParser(
        prog='bathy_fix',
        description='Bathymetric position fixes for AUVs: simulate, replay, demo.',
    )
    parser.add_argument('--version', action='version', version=f'bathy_fix {__version__}')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    for cmd in COMMANDS.values():
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.help)
        for flags, kwargs in cmd.arguments:
            p.add_argument(*flags, **kwargs)
        p.set_defaults(_handler=cmd.handler)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, '_handler', None)
    if handler is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(handler(args) or 0)
    except ValueError as exc:  # domain errors (MapError, BagError, ...) and bad arguments
        print(f'bathy_fix {args.command}: error: {exc}', file=sys.stderr)
        return 2


@command('raycast-demo', help='cast a 48-beam 15-degree sonar cone at a synthetic seafloor',
         arguments=[(('--altitude',), {'type': float, 'default': 20.0,
                                       'help': 'vehicle height above the seafloor (m)'})])
def _raycast_demo(args: argparse.Namespace) -> int:
    """Placeholder demo until `make demo` replays bags/demo: ranges of the paper's sonar."""
    import numpy as np

    from bathy_fix.core.bathymetry import BathymetryMap

    if not args.altitude > 0:
        raise ValueError(f'--altitude must be positive, got {args.altitude}')
    x = np.arange(0.0, 505.0, 5.0)
    y = np.arange(0.0, 505.0, 5.0)
    xx, yy = np.meshgrid(x, y)
    z = -100.0 + 0.05 * xx + 4.0 * np.sin(xx / 40.0) * np.cos(yy / 55.0)
    m = BathymetryMap.from_grid(x, y, z, crs='EPSG:32619')
    pos = np.array([250.0, 250.0, float(m.elevation(250.0, 250.0)) + args.altitude])
    dep = np.radians(15.0)
    az = np.radians(np.arange(48) * 2.5 - 58.75)  # 120 degree fan, 2.5 degree spacing
    # Vehicle heading east (map +x); azimuth positive to starboard (map -y), beams depressed.
    dirs = np.column_stack([np.cos(dep) * np.cos(az), -np.cos(dep) * np.sin(az),
                            -np.full_like(az, np.sin(dep))])
    hits = m.raycast(np.repeat(pos[None, :], len(az), axis=0), dirs)
    print(f'map {m.shape} nodes, 5 m spacing; vehicle at {np.round(pos, 2).tolist()} '
          f'({args.altitude:g} m above the seafloor), heading east')
    print(' azimuth_deg  range_m   dt/dx   dt/dy   dt/dz')
    for a, t, j in zip(np.degrees(az), hits.t, hits.jacobian):
        print(f'{a:11.2f} {t:8.2f} {j[0]:7.3f} {j[1]:7.3f} {j[2]:7.3f}')
    n_hit = int(np.count_nonzero(np.isfinite(hits.t)))
    print(f'{n_hit}/{len(az)} beams hit the seafloor')
    return 0


# Subcommands defined in other modules register themselves when imported.
from bathy_fix import infomap_cli  # noqa: E402,F401  (bathy_fix infomap)
from bathy_fix.bag import commands as _bag_commands  # noqa: E402,F401  (simulate, replay)
