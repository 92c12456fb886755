"""The fix_node table's former path, kept for ``bathy_fix/cli/infomap.py`` alone.

Everything here is :mod:`bathy_fix.interfaces.params.fix_node`; import it from there.  This
module goes when ``cli/infomap.py`` (being changed in another branch) imports
``load_params``, ``resolve_map_path`` and ``sensor_from_params`` from the new path.
"""

from __future__ import annotations

from .interfaces.params.fix_node import load_params, resolve_map_path

__all__ = ["load_params", "resolve_map_path"]
