"""The ``sim_node`` parameter table: the bag player and live mission publisher (ROS-free).

:mod:`bathy_fix.ros.sim_node` declares exactly these parameters.  The table type and the
rules for unknown keys are :mod:`bathy_fix.interfaces.params.table`'s, the same for every
node; ``docs/parameters.md`` lists the table (``python -m bathy_fix.interfaces.params``).
"""

from __future__ import annotations

from typing import Any, Mapping

from .table import NODES, ParamSpec, ParamTable
from .table import ge as _ge
from .table import gt as _gt

__all__ = ["MISSIONS", "NODE_NAME", "PARAMS", "PARAM_NAMES", "TABLE", "SimNodeParams",
           "validate"]

NODE_NAME = "sim_node"

#: The live missions: a straight run across the demo map's rough region, the demo bag's
#: track, a lawnmower over the whole map.
MISSIONS = ("rough", "demo", "lawnmower")

_S = ParamSpec
PARAMS: tuple[ParamSpec, ...] = (
    _S("bag_path", "", "str",
       "rosbag2 directory (or .mcap / .db3 file) to play; '' = live simulation."),
    _S("rate", 1.0, "float", "Playback speed as a multiple of real time.", _gt(0.0)),
    _S("loop", False, "bool", "Bag mode: start again at the end."),
    _S("topics", "", "str",
       "Comma-separated topics to publish; '' = all (bag) / every simulated one."),
    _S("restamp", False, "bool",
       "Bag mode: shift every header stamp (and /clock) so the bag starts now."),
    _S("publish_clock", False, "bool",
       "Publish /clock (rosgraph_msgs/Clock) with the stream's time."),
    _S("clock_hz", 50.0, "float", "/clock rate (Hz) while publish_clock is true.", _gt(0.0)),
    _S("start_delay_sec", 0.5, "float", "Wait this long (s) before the first message.",
       _ge(0.0)),
    _S("wait_for_topic", "", "str",
       "Start once this topic has a subscriber ('' = do not wait)."),
    _S("wait_timeout_sec", 30.0, "float", "Longest wait (s) for wait_for_topic.", _ge(0.0)),
    _S("exit_when_done", True, "bool", "main(): exit when playback ends (no loop)."),
    # live simulation
    _S("map_path", "maps/demo_bay.tif", "str",
       "Live mode: bathymetry map (resolved like fix_node's map_path)."),
    _S("mission", "rough", "str",
       "Live mode: 'rough' (straight run across the demo map's rough region), 'demo' (the "
       "demo bag's track) or 'lawnmower' (over the whole map).", None, MISSIONS),
    _S("duration_sec", 60.0, "float", "Live mode: mission length (s).", _gt(0.0)),
    _S("seed", 0, "int", "Live mode: random seed."),
    _S("ping_rate_hz", 2.0, "float", "Live mode: sonar ping rate (Hz).", _gt(0.0)),
    _S("altitude", 20.0, "float", "Live mode: altitude above the seafloor (m).", _gt(0.0)),
    _S("ins_initial_offset", 15.0, "float", "Live mode: initial INS horizontal error (m).",
       _ge(0.0)),
    _S("ins_initial_sigma", 10.0, "float",
       "Live mode: initial INS horizontal 1-sigma reported (m).", _gt(0.0)),
    _S("fix_params_file", "", "str",
       "Live mode: fix_node YAML whose sonar / DVL geometry and noise (sonar_geometry, "
       "sonar_depression_deg, mounts, range_cv, dvl_sigma) the simulated sensors use."),
)
del _S

PARAM_NAMES: tuple[str, ...] = tuple(p.name for p in PARAMS)

TABLE = ParamTable(NODE_NAME, PARAMS, family=NODES,
                   groups={"bag_path": "Playback", "map_path": "Live simulation"})

SimNodeParams = TABLE.value_class(
    "SimNodeParams", __name__,
    doc="Validated ``sim_node`` parameters: one attribute per entry of :data:`PARAMS`.")


def validate(values: Mapping[str, Any] | None = None, *, ignore_unknown: bool = False,
             source: str = "") -> SimNodeParams:
    """Check parameter values and return a :class:`SimNodeParams` (defaults for the rest;
    :meth:`ParamTable.validate`)."""
    return TABLE.validate(values, ignore_unknown=ignore_unknown, source=source)
