# fix_node overrides for the closed loop: the prior of every fix is ekf_node's posterior.
# Layer it on config/fix_node.yaml:
#   fix_node --ros-args --params-file config/fix_node.yaml --params-file config/closed_loop.yaml
#   bathy_fix replay BAG --out OUT --params config/closed_loop.yaml   (its own inline EKF)
# Once the filter has converged (sigma well under a metre) a fix is a local refinement instead
# of a search over the INS's growing 3-sigma region. See README "Closed loop".
# Inputs: /ins/odom, /sonar/scan, /dvl/altitude (and /odometry/filtered from ekf_node). A
# parameter file that adds imu_topic (e.g. /ins/imu) takes the attitude from the IMU instead.
fix_node:
  ros__parameters:
    # ekf_node's output (its odom_topic) is the prior. ins_topic stays the INS: the beams
    # need its attitude (the filter's has its heading-bias estimate removed, which also
    # absorbs grid convergence and the DVL misalignment), and its motion between stamps.
    prior_topic: "odometry/filtered"
    # The filtered pose lags a ping by up to two ekf_node output periods (0.1 s at 10 Hz).
    ins_max_extrapolation: 0.25
