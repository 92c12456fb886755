# ekf_node parameters (bathy_fix.ekf_params: the one table; defaults shown).
# Fuses terrain fixes (/bathy_fix/fix) with INS dead reckoning (/ins/odom) and publishes
# /odometry/filtered (map -> base_link), /bathy_fix/map_to_odom and /diagnostics.
# Used by `ros2 run bathy_fix ekf_node --ros-args --params-file config/ekf_node.yaml`
# and by `bathy_fix replay` (same EkfRunner offline). Units: m, s, rad unless named.
# Floats need a '.' (YAML 1.1): write 2.0e-5, not 2e-5.
ekf_node:
  ros__parameters:

    # ---- Topics
    # nav_msgs/Odometry INS input: dead-reckoned pose in map_frame (initialisation, map -> odom),
    # attitude, twist (velocity) in base_frame_id: the propagation input.
    ins_topic: "/ins/odom"
    # geometry_msgs/PoseWithCovarianceStamped fixes in map_frame (position and its 3x3 covariance
    # are used; orientation ignored).
    fix_topic: "/bathy_fix/fix"
    # geometry_msgs/PoseWithCovarianceStamped depth input in map_frame: pose.position.z is the
    # map-frame z of base_link (m, up; lever arm applied), covariance[14] its variance; '' =
    # unused.
    depth_topic: ""
    # geometry_msgs/PoseWithCovarianceStamped re-initialisation (as robot_localization's set_pose
    # topic): position, its covariance, and the yaw of the orientation (sets the heading bias; an
    # all-zero quaternion keeps bias 0). A zero stamp means 'now'.
    set_pose_topic: "set_pose"
    # nav_msgs/Odometry output: pose of base_frame_id in map_frame with 6x6 covariance, twist in
    # base_frame_id.
    odom_topic: "/odometry/filtered"
    # geometry_msgs/PoseWithCovarianceStamped output: the pose of the INS frame odom in map_frame,
    # i.e. the transform mapping the INS dead-reckoned pose onto the filtered pose; '' = not
    # published.
    map_to_odom_topic: "/bathy_fix/map_to_odom"

    # ---- Frames (REP-103 / REP-105)
    # Frame id of the map (ENU, the map's projected CRS). INS, fix, depth and set_pose messages in
    # another frame are rejected and counted.
    map_frame: "map"
    # child_frame_id of the output; the INS odometry's child_frame_id is checked against it (warn
    # and count, still used).
    base_frame_id: "base_link"

    # ---- Output and diagnostics
    # Output rate of odom_topic and map_to_odom_topic, Hz (robot_localization's name). Stamps lie
    # on the grid k / frequency of INS data time.
    frequency: 10.0
    # After an INS gap, output grid times older than this (s) before the new sample are skipped
    # rather than published in a burst.
    max_output_lag: 1.0
    # Period (s, node clock) of /diagnostics.
    diagnostics_period_sec: 1.0
    # Diagnostics WARN when no fix was accepted for this long (s of data time).
    fix_timeout_sec: 60.0
    # Diagnostics ERROR when no INS message arrived for this long (s, node clock).
    ins_timeout_sec: 2.0
    # Diagnostics WARN when this many fixes in a row were rejected (a filter locked out by its own
    # gate looks like this).
    max_consecutive_rejections: 5
    # Repeated warnings of one kind are logged at most once per this many seconds.
    log_throttle_sec: 5.0
    # History depth of the subscriptions (best effort, volatile: matches reliable and best-effort
    # publishers).
    qos_depth: 50

    # ---- Initialisation and fallback covariances
    # Initialise the position covariance from the first INS pose covariance (its diagonal floored
    # at initial_position_sigma^2); false = use initial_position_sigma.
    init_from_ins_covariance: true
    # Initial position 1-sigma x, y, z (m): used when the INS covariance is not used or unusable
    # (all zero, non-finite, not PSD), and as the floor of the INS's.
    initial_position_sigma: [5.0, 5.0, 1.0]
    # Attitude 1-sigma roll, pitch, yaw (deg) when the INS pose covariance has no usable attitude
    # block; the heading-bias variance is added to yaw.
    attitude_sigma_default_deg: [0.1, 0.1, 0.5]
    # Linear velocity 1-sigma (m/s) when the INS twist covariance is unusable.
    velocity_sigma_default: 0.05
    # Angular velocity 1-sigma (rad/s) when the INS twist covariance is unusable.
    angular_velocity_sigma_default: 0.01
    # Depth 1-sigma (m) when a depth message's variance (covariance[14]) is unusable.
    depth_sigma_default: 0.1

    # ---- The filter (bathy_fix.core.ekf.EkfConfig: same names and units)
    # Horizontal velocity white-noise density (m/sqrt(s)); per-sample velocity sigma times sqrt(INS
    # period).
    velocity_noise_density: 0.02
    # Vertical velocity white-noise density (m/sqrt(s)).
    vertical_velocity_noise_density: 0.02
    # Heading-bias random walk (rad/sqrt(s)).
    heading_bias_rw: 2.0e-5
    # Velocity scale-error random walk (1/sqrt(s)).
    velocity_scale_rw: 1.0e-5
    # 1-sigma of the INS heading bias at initialisation (rad). With a true-north INS the bias also
    # absorbs the grid convergence of the map CRS.
    initial_heading_bias_sigma: 0.02
    # 1-sigma of the velocity scale error at initialisation.
    initial_velocity_scale_sigma: 0.02
    # Mahalanobis gate of fixes in sigmas (robot_localization's *_rejection_threshold); .inf
    # disables it.
    fix_gate_sigmas: 5.0
    # The same for depth; .inf disables it.
    depth_gate_sigmas: 5.0
    # 'chi2': NIS against the chi-square quantile with the tail of an n-sigma 1-D test;
    # 'mahalanobis': sqrt(NIS) > n as robot_localization (stricter in 3-D). One of: chi2,
    # mahalanobis.
    gate_mode: "chi2"
    # Floor of the fix covariance eigenvalues (m^2).
    min_fix_variance: 1.0e-4
    # Ceiling of the fix covariance eigenvalues (m^2).
    max_fix_variance: 1.0e+8
    # Floor of the depth 1-sigma (m).
    min_depth_sigma: 0.01
    # A fix covariance with an eigenvalue below -psd_tolerance * largest is non-PSD (rejected).
    psd_tolerance: 1.0e-9
    # Span of the history for delayed fixes (s): older fixes are rejected ('too_old').
    history_duration: 2.0
    # A measurement stamped later than the last INS sample by more than this (s) is rejected
    # ('future').
    max_extrapolation: 1.0
    # Longest propagation sub-step (s).
    max_dt: 0.5
    # An INS stamp older than the previous by more than this (s) is a clock jump (history reset,
    # state kept); less is out of order (ignored).
    time_jump_tolerance: 1.0
    # An INS gap longer than this (s) is counted.
    input_timeout: 1.0
    # INS speeds above this (m/s) are ignored as invalid.
    max_speed: 20.0
