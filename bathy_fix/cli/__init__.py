"""The ``bathy_fix`` command line (console script and ``python -m bathy_fix``).

One module per subcommand, each with its ``ARGUMENTS`` (argparse flags and keyword
arguments) and ``run(args) -> exit code``; :data:`COMMANDS` lists them, in the order of
``bathy_fix --help``.  The command modules import the library (``bathy_fix.core``,
``bathy_fix.bag``, ``bathy_fix.plots``, the parameter tables) inside ``run``, so that
``bathy_fix --help`` stays fast; nothing in the library imports this package.

Domain errors (``ValueError`` subclasses from ``bathy_fix.errors``) are reported on stderr
with exit code 2, errors of the system (``OSError``: a full disk, a permission) with exit
code 1, an uncaught Ctrl-C with exit code 130, never as tracebacks (``replay`` itself stops
cleanly on SIGINT / SIGTERM: :mod:`bathy_fix.replay.stop`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from . import infomap, raycast_demo, replay, simulate

__all__ = ['COMMANDS', 'Command', 'build_parser', 'main']

Handler = Callable[[argparse.Namespace], int]


@dataclass(frozen=True)
class Command:
    """A subcommand: its name, help line, argparse arguments and handler."""

    name: str
    help: str
    handler: Handler
    arguments: Sequence[tuple[tuple[str, ...], dict[str, Any]]] = field(default_factory=list)


#: The subcommands, in the order ``bathy_fix --help`` lists them.
COMMANDS: tuple[Command, ...] = (
    Command('raycast-demo', raycast_demo.HELP, raycast_demo.run, raycast_demo.ARGUMENTS),
    Command('infomap', infomap.HELP, infomap.run, infomap.ARGUMENTS),
    Command('simulate', simulate.HELP, simulate.run, simulate.ARGUMENTS),
    Command('replay', replay.HELP, replay.run, replay.ARGUMENTS),
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of :data:`COMMANDS`; each subparser's ``_handler`` is its run."""
    from bathy_fix import __version__

    parser = argparse.ArgumentParser(
        prog='bathy_fix',
        description='Bathymetric position fixes for AUVs: '
                    + ', '.join(cmd.name for cmd in COMMANDS) + '.',
    )
    parser.add_argument('--version', action='version', version=f'bathy_fix {__version__}')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    for cmd in COMMANDS:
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
    from ..core.kernels import compile_notice  # every command runs the kernels

    notice = compile_notice(f'bathy_fix {args.command}')
    if notice:
        print(notice, file=sys.stderr, flush=True)
    try:
        return int(handler(args) or 0)
    except ValueError as exc:  # domain errors (MapError, BagError, ...) and bad arguments
        print(f'bathy_fix {args.command}: error: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:  # the system refused: a full disk, a lost mount, a permission
        print(f'bathy_fix {args.command}: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # Ctrl-C where a command does not stop cleanly by itself
        print(f'bathy_fix {args.command}: interrupted', file=sys.stderr)
        return 130
