"""bathy_fix: absolute position fixes for AUVs from multibeam ranges against a bathymetry map."""

import os as _os

__version__ = "0.1.0"

# numba's parallel kernels (FixConfig.threads > 1) run on OpenMP, whose idle threads spin
# between parallel regions by default: on a loaded 2-core machine two threads then took 2.8
# times the one-thread time of a closed-loop fix, against 1.0 with passive waiting
# (docs/performance.md, "Threads and OpenMP's idle threads").  A vehicle computer shares its
# cores with other processes, so bathy_fix waits passively unless the environment says
# otherwise.  OpenMP reads the setting when numba first starts its threads, after this import.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
