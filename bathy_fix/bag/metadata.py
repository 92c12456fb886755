"""The custom_data keys of the bags bathy_fix writes, and reading a bag's custom_data back.

``metadata.yaml`` of a rosbag2 carries a ``custom_data`` mapping (str -> str).
``bathy_fix simulate`` writes the simulator, its seed, map and settings there
(:func:`bathy_fix.bag.writer.write_simulation`); the replay marks its output bag as a replay
of its input (:data:`bathy_fix.replay.run.REPLAY_MARKER`).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["SCAN_INTENSITIES_KEY", "SIMULATOR_KEY", "custom_data", "declared_scan_intensities"]

#: custom_data key naming the simulator that wrote a bag.
SIMULATOR_KEY = "bathy_fix.simulator"
#: custom_data key declaring what the bag's LaserScan intensities are (fix_node's
#: ``scan_intensities``); bags of every bathy_fix version write the simulator key, only later
#: ones this one: a simulator bag without it has relative amplitudes too.
SCAN_INTENSITIES_KEY = "bathy_fix.scan_intensities"


def custom_data(bag: str | Path) -> dict[str, str]:
    """The ``custom_data`` of a bag directory's metadata.yaml ({} when it has none, or no
    readable metadata: a recording that was killed, a bare storage file)."""
    import yaml

    meta = Path(bag) / "metadata.yaml"
    try:
        doc = yaml.safe_load(meta.read_text())
        custom = doc["rosbag2_bagfile_information"].get("custom_data") or {}
    except (OSError, yaml.YAMLError, TypeError, KeyError, AttributeError):
        return {}
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


def declared_scan_intensities(bag: str | Path) -> str | None:
    """What ``bag``'s metadata declares its LaserScan intensities to be
    (:data:`SCAN_INTENSITIES_KEY`, or 'relative_amplitude' for any bag
    written by ``bathy_fix simulate``), None when it declares nothing (a recording, a bare
    storage file).  A replay's output bag carries its input's declaration (it copies the
    input's scans)."""
    custom = custom_data(bag)
    if SCAN_INTENSITIES_KEY in custom:
        return custom[SCAN_INTENSITIES_KEY]
    return "relative_amplitude" if custom.get(SIMULATOR_KEY) == "bathy_fix.core.sim" else None
