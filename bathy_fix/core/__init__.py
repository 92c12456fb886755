"""Pure numerical core of bathy_fix: no ROS imports (numpy, scipy, numba, pyproj, rasterio,
filterpy only).  Times are float seconds, frames are the map frame (ENU, metres)."""
