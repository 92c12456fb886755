"""The node parameters of a replay command line: ``--params`` layered, ``--ekf-params``.

Shared by ``bathy_fix replay`` for one bag and for a batch (:mod:`bathy_fix.cli.replay`,
:mod:`bathy_fix.cli.replay_fleet`).
"""

from __future__ import annotations

import argparse

__all__ = ["load_node_params"]


def load_node_params(args: argparse.Namespace):
    """``(paths, fix_node params, ekf_node params)`` of ``--params`` (layered in order) and
    ``--ekf-params`` (else the same files); ConfigError for a file with neither node's
    section, as for a misspelt parameter."""
    from ..errors import ConfigError
    from ..interfaces.params import ekf_node as ep
    from ..interfaces.params import fix_node as fp
    from ..interfaces.params.table import has_section

    paths = list(args.params or [])
    for p in paths:
        if not (has_section(p, fp.NODE_NAME) or has_section(p, ep.NODE_NAME)):
            raise ConfigError(f"parameter file {p!r} has no '{fp.NODE_NAME}:', "
                              f"'{ep.NODE_NAME}:' or '/**:' section")
    params = fp.load_params(paths, missing_ok=True)
    ekf = (ep.load_params(args.ekf_params) if args.ekf_params
           else ep.load_params(paths, missing_ok=True))
    return paths, params, ekf
