"""The nodes' parameter tables and the files made from them.

One :class:`~bathy_fix.interfaces.params.table.ParamTable` per node, declared once:

=============================================  ==============================================
module                                         table
=============================================  ==============================================
:mod:`~bathy_fix.interfaces.params.fix_node`   ``fix_node`` (and ``bathy_fix replay`` /
                                               ``infomap --params``), ``config/fix_node.yaml``
:mod:`~bathy_fix.interfaces.params.ekf_node`   ``ekf_node`` (and the replay's inline EKF),
                                               ``config/ekf_node.yaml``
:mod:`~bathy_fix.interfaces.params.sim_node`   ``sim_node``
=============================================  ==============================================

Every table module has the same API (its ``TABLE``'s methods)::

    from bathy_fix.interfaces.params import fix_node as fp

    p = fp.load_params("config/fix_node.yaml")          # -> FixNodeParams (validated)
    p = fp.load_params(["a.yaml", "b.yaml"], overrides={"range_cv": 0.03})  # layered
    raw = fp.load_params_yaml("config/fix_node.yaml")   # -> dict of the overrides in the file
    p = fp.validate({"range_cv": 0.03})                 # defaults for every other key
    p.replace(range_cv=0.04)                            # a validated copy
    fp.defaults(), fp.render_yaml(), fp.PARAMS, fp.PARAM_NAMES, fp.NODE_NAME

The generic table type, the checks and the parameter-file reader are
:mod:`~bathy_fix.interfaces.params.table`; where a ``map_path`` finds its file is
:mod:`~bathy_fix.interfaces.params.map_path`.  Importing this package imports every table,
so the family of nodes that share parameter files (:data:`table.NODES`) is complete.

``python -m bathy_fix.interfaces.params [DIR]`` writes the generated files into the
repository ``DIR`` (default: the current directory): :data:`GENERATED`.
"""

from __future__ import annotations

from . import fix_node, ekf_node, sim_node  # in the order docs/parameters.md lists them
from .table import NODES, ParamSpec, ParamTable

__all__ = ["GENERATED", "NODES", "ParamSpec", "ParamTable", "ekf_node", "fix_node",
           "render_parameters_md", "sim_node"]

_MD_HEAD = """\
# Parameters

Every parameter of the three nodes, generated from their tables
(`bathy_fix/interfaces/params/`): regenerate this page and `config/fix_node.yaml`,
`config/ekf_node.yaml` with `python -m bathy_fix.interfaces.params` from the repository
root. A test fails when any of them is stale.

Types: `str`, `float` (an integer is accepted), `int`, `bool`, `float3` (a list of three
numbers), `floats` (a non-empty list of numbers). A bad value, or a key that is not the
node's, stops the node at start-up with a message naming the key (and the closest known
name). ROS's own parameters (`use_sim_time`, `qos_overrides.*`) are accepted. A `/**:`
section of a parameter file applies to every node: there the keys of the other bathy_fix
nodes are skipped, any other key is checked as the node's own section's are. Several files
layer in order, later keys overriding earlier ones.
"""

_INTROS = {
    "fix_node": "Bathymetric fixes from sonar pings, DVL altitude and the INS prior; also "
                "what `bathy_fix replay --params` and `bathy_fix infomap --params` read.",
    "ekf_node": "Fuses the fixes with the INS dead reckoning; also the EKF that `bathy_fix "
                "replay` runs offline.",
    "sim_node": "Plays a rosbag2, or simulates a mission live, for tests and demos.",
}


def render_parameters_md() -> str:
    """``docs/parameters.md``: the rules, then every node's table."""
    parts = [_MD_HEAD]
    for table in NODES.tables:
        parts.append(table.render_markdown(intro=_INTROS.get(table.node_name, "")))
    return "\n".join(parts)


#: Files generated from the tables: path in the repository -> function giving its text.
GENERATED = {
    "config/fix_node.yaml": fix_node.render_yaml,
    "config/ekf_node.yaml": ekf_node.render_yaml,
    "docs/parameters.md": render_parameters_md,
}
