# fix_node overrides for DVL-only terrain navigation: no multibeam; the four beams of a Janus
# DVL (30 deg from vertical: fore, aft, port, starboard), their bottom ranges published as a
# 4-point sensor_msgs/PointCloud2 (x, y, z of each detection in the DVL's frame) on
# points_topic. One ping of four rays fixes nothing; a window of them does (README "Window
# fixes", design §3.9). Layer it on config/fix_node.yaml:
#   fix_node --ros-args --params-file config/fix_node.yaml --params-file config/dvl_only.yaml
#   bathy_fix replay BAG --out OUT --params config/dvl_only.yaml
#   bathy_fix simulate --map MAP --duration 300 --geometry janus --ping-rate 2 --out BAG
# Inputs: /ins/odom and /sonar/points (/dvl/altitude when there is one: not required).
fix_node:
  ros__parameters:
    # The beams come as detections: their directions are the points'.
    sonar_input: "points"
    # The DVL's ranges are the measurement; no separate altitude is required.
    require_dvl: false
    # DVL beam ranges are good to about 1 %.
    range_cv: 0.01
    # Four rays per ping: a ping is never enough alone.
    min_beams: 4
    # Every fix from the pings of the last 30 s (at 2 Hz: 240 rays), placed by the INS motion.
    fix_mode: "window"
    window_sec: 30.0
    # The drift the window may span: 1 % of 45 m of track, with margin.
    window_max_drift: 2.0
