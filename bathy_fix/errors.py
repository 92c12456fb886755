"""Domain exceptions raised by bathy_fix.  The library raises; applications log."""

from __future__ import annotations

__all__ = ["BathyFixError", "MapError", "BagError", "ConfigError", "OutputError"]


class BathyFixError(Exception):
    """Base class of every bathy_fix error."""


class MapError(BathyFixError, ValueError):
    """A bathymetry map could not be read or is unusable (names the file or argument)."""


class BagError(BathyFixError, ValueError):
    """A rosbag2 could not be read, or lacks what replay needs."""


class ConfigError(BathyFixError, ValueError):
    """A configuration / parameter value is invalid (names the key)."""


class OutputError(BathyFixError, ValueError):
    """An output path cannot be written (names the option, the path and the reason)."""
