"""bathy_fix: absolute position fixes for AUVs from multibeam ranges against a bathymetry map."""

__version__ = "0.1.0"
