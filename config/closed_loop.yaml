# fix_node overrides for the closed loop: the prior of every fix is ekf_node's posterior.
# Layer it on config/fix_node.yaml:
#   fix_node --ros-args --params-file config/fix_node.yaml --params-file config/closed_loop.yaml
#   bathy_fix replay BAG --out OUT --params config/closed_loop.yaml   (its own inline EKF)
# Once the filter has converged (sigma well under a metre) a fix is a local refinement instead
# of a search over the INS's growing 3-sigma region. See README "Closed loop".
fix_node:
  ros__parameters:
    # ekf_node's output (its odom_topic) instead of the INS.
    ins_topic: "/odometry/filtered"
    # The beams need the INS attitude: the filter's published attitude has its heading-bias
    # estimate removed, which also absorbs grid convergence and the DVL misalignment.
    imu_topic: "/ins/imu"
    # The filtered pose lags a ping by up to two ekf_node output periods (0.1 s at 10 Hz).
    ins_max_extrapolation: 0.25
