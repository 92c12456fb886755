"""Where a ``map_path`` parameter (fix_node, sim_node) finds its file.

Rule: ``~`` and ``$VARS`` are expanded; an absolute path is used as is; a relative path is
looked up in the current working directory, then in the package share directory
(``<prefix>/share/bathy_fix``, found through ``AMENT_PREFIX_PATH``), then in the source
checkout.  So ``maps/demo_bay.tif`` works from the repository root and from an installed
package alike.
"""

from __future__ import annotations

import os
from pathlib import Path

from ...errors import MapError

__all__ = ["map_search_dirs", "resolve_map_path"]

#: The source checkout: the directory holding the ``bathy_fix`` package.
_CHECKOUT = Path(__file__).resolve().parents[3]


def map_search_dirs() -> list[Path]:
    """Directories a relative ``map_path`` is looked up in, in order (after the CWD).

    1. the package share directory ``<prefix>/share/bathy_fix`` (ament index, when
       ``AMENT_PREFIX_PATH`` finds the package);
    2. the source checkout (the directory holding the ``bathy_fix`` package), so that a
       run from a clone finds ``maps/demo_bay.tif`` too.
    """
    dirs: list[Path] = []
    try:
        from ament_index_python.packages import (PackageNotFoundError,
                                                 get_package_share_directory)

        try:
            dirs.append(Path(get_package_share_directory("bathy_fix")))
        except (PackageNotFoundError, KeyError, ValueError, LookupError, OSError):
            pass
    except ImportError:
        pass
    dirs.append(_CHECKOUT)
    return dirs


def resolve_map_path(map_path: str | os.PathLike,
                     search_dirs: list[str | os.PathLike] | None = None) -> Path:
    """The file ``map_path`` names (module docstring; ``search_dirs`` default
    :func:`map_search_dirs`).

    Raises
    ------
    MapError
        Naming the path and every location tried, when none exists.
    """
    raw = os.path.expandvars(os.path.expanduser(os.fspath(map_path)))
    if not raw.strip():
        raise MapError("map_path is empty: set the fix_node parameter 'map_path'")
    p = Path(raw)
    if p.is_absolute():
        if p.exists():
            return p
        raise MapError(f"map_path {os.fspath(map_path)!r} does not exist")
    tried = [Path.cwd() / p]
    dirs = map_search_dirs() if search_dirs is None else [Path(d) for d in search_dirs]
    tried += [Path(d) / p for d in dirs]
    for cand in tried:
        if cand.exists():
            return cand
    raise MapError(f"map_path {os.fspath(map_path)!r} not found; tried "
                   f"{', '.join(str(c) for c in tried)}")
