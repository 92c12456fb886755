# ekf_node parameters (bathy_fix: the one table; defaults shown).
# Fuses terrain fixes (/bathy_fix/fix) with INS dead reckoning (/ins/odom) and depth, and
# publishes /odometry/filtered (map -> base_link), /bathy_fix/map_to_odom and /diagnostics.
# Used by `ros2 run bathy_fix ekf_node --ros-args --params-file config/ekf_node.yaml`
# and by `bathy_fix replay` (same EkfRunner offline). Units: m, s, rad unless named.
# Floats need a '.' (YAML 1.1): write 2.0e-5, not 2e-5.
# Regenerate with: python -m bathy_fix.interfaces.params
ekf_node:
  ros__parameters:

    # ---- Topics
    # nav_msgs/Odometry INS input: dead-reckoned pose in map_frame (initialisation, map -> odom),
    # attitude, twist (velocity) in base_frame_id: the propagation input.
    ins_topic: "ins/odom"
    # geometry_msgs/PoseWithCovarianceStamped fixes in map_frame (position and its 3x3 covariance
    # are used; orientation ignored).
    fix_topic: "bathy_fix/fix"
    # geometry_msgs/PoseWithCovarianceStamped depth input in map_frame: pose.position.z is the z
    # of base_link in the depth sensor's datum (m, up; lever arm applied; the filter estimates
    # that datum's offset from the map's), covariance[14] its variance; '' = unused.
    depth_topic: ""
    # geometry_msgs/PoseWithCovarianceStamped re-initialisation (as robot_localization's set_pose
    # topic): position, its covariance, and the yaw of the orientation (sets the heading bias; an
    # all-zero quaternion keeps bias 0). A zero stamp means 'now'.
    set_pose_topic: "set_pose"
    # nav_msgs/Odometry output: pose of base_frame_id in map_frame with 6x6 covariance, twist in
    # base_frame_id.
    odom_topic: "odometry/filtered"
    # geometry_msgs/PoseWithCovarianceStamped output: the pose of the INS frame odom in
    # map_frame, i.e. the transform mapping the INS dead-reckoned pose onto the filtered pose; ''
    # = not published.
    map_to_odom_topic: "bathy_fix/map_to_odom"
    # diagnostic_msgs/DiagnosticStatus output, latched (reliable, transient-local, depth 1): the
    # filter's health as in /diagnostics, published every diagnostics_period_sec and when the
    # health changes; '' = not published.
    health_topic: "~/health"
    # visualization_msgs/MarkerArray output for RViz: the filtered track (the last track_length
    # states) and the current 2-sigma horizontal ellipse, coloured by health (ok green, degraded
    # yellow, lost red); '' = not published.
    markers_topic: "~/markers"
    # States of the track in markers_topic (one every 1 / frequency s; 600 = 1 min at 10 Hz).
    track_length: 600

    # ---- Frames (REP-103 / REP-105)
    # Frame id of the map (ENU, the map's projected CRS). INS, fix, depth and set_pose messages
    # in another frame are rejected and counted.
    map_frame: "map"
    # child_frame_id of the output; the INS odometry's child_frame_id is checked against it (warn
    # and count, still used).
    base_frame_id: "base_link"
    # The INS frame (REP-105 odom: the dead-reckoned pose is base_link in it). /tf carries
    # map_frame -> odom_frame_id (the correction of the dead reckoning); '' = the vehicle has no
    # odom frame: /tf then carries map_frame -> base_frame_id (the filtered pose).
    odom_frame_id: "odom"
    # Prefix of every frame id above (map_frame, odom_frame_id, base_frame_id), as
    # robot_state_publisher's frame_prefix: with 'auv1/' the node expects and publishes auv1/map,
    # auv1/odom, auv1/base_link, so several vehicles share one /tf. Node only (replay uses the
    # frames recorded in the bag).
    frame_prefix: ""
    # Publish map_frame -> odom_frame_id (or -> base_frame_id) on /tf with every output state
    # (robot_localization's publish_tf). Needs the tf2_msgs message package (make venv generates
    # it); without it the node says so and publishes the pose topics only. Settable at run time.
    publish_tf: true
    # The /tf transform is stamped this long (s) after its state, so that lookups at the current
    # time succeed until the next one arrives (AMCL's and Nav2's transform_tolerance). Settable
    # at run time.
    transform_tolerance: 0.1

    # ---- Output and diagnostics
    # Output rate of odom_topic and map_to_odom_topic, Hz (robot_localization's name). Stamps lie
    # on the grid k / frequency of INS data time. At most 200 Hz, above any INS rate: each output
    # is a propagation and a message (100,000 Hz saturated a core).
    frequency: 10.0
    # After an INS gap, output grid times older than this (s) before the new sample are skipped
    # rather than published in a burst.
    max_output_lag: 1.0
    # Period (s, node clock) of /diagnostics.
    diagnostics_period_sec: 1.0
    # Diagnostics WARN when no fix was accepted for this long (s of data time). Settable at run
    # time.
    fix_timeout_sec: 60.0
    # Diagnostics ERROR when no INS message arrived for this long (s, node clock). Settable at
    # run time.
    ins_timeout_sec: 2.0
    # Diagnostics WARN when this many fixes in a row were rejected (a filter locked out by its
    # own gate looks like this). Settable at run time.
    max_consecutive_rejections: 5
    # Repeated warnings of one kind are logged at most once per this many seconds. Settable at
    # run time.
    log_throttle_sec: 5.0
    # Start as a managed (lifecycle) node: unconfigured until a lifecycle manager configures it
    # (parameters checked, publishers made), then activates it (subscriptions live). false:
    # configure and activate at start-up.
    managed: false
    # Fuse fixes and depth (false: dead reckoning on the INS only; the ~/enable service sets it
    # too). Reported in diagnostics. Settable at run time.
    enabled: true
    # History depth of the subscriptions (best effort, volatile: matches reliable and best-effort
    # publishers).
    qos_depth: 50

    # ---- Depth (the vertical position)
    # Where the vertical position comes from: 'ins_pose' = the INS pose z when its variance (pose
    # covariance[14]) is finite and > 0 (an all-zero covariance means not measured);
    # 'depth_topic' = depth_topic (must be set); 'auto' = depth_topic when set, else the INS pose
    # z; 'none' = no depth (z from the twist and the fixes). One of: auto, ins_pose, depth_topic,
    # none.
    depth_source: "auto"
    # At most one depth update per this many seconds of data time (0 = every sample). An INS
    # reports a smoothed depth at 10-50 Hz whose consecutive errors are shared; one value per
    # correlation time (about 1 s) is the information there is.
    depth_period: 1.0

    # ---- Integrity: re-initialisation, health, clock steps
    # This many consecutive fixes outside the gate that agree with each other (after the INS-
    # relative motion between their stamps) re-initialise the filter to them; >= 2, so a single
    # outlier never does.
    reinit_min_fixes: 5
    # Those fixes lie within this many seconds; also the longest a fix in the confirmation band
    # waits for the next one (s).
    reinit_max_span: 60.0
    # Fixes in the health monitor's window (the last ones that reached the gate).
    health_window: 20
    # Health 'lost' after this many consecutive fixes outside the gate.
    lost_after_rejections: 5
    # Health 'degraded' when more than this fraction of the window's fixes failed the 3-D gate
    # (outside it, or fused in x, y only).
    degraded_rejected_fraction: 0.25
    # Health 'degraded' when the window's median NIS per dimension exceeds this (1 is consistent;
    # 3 means a covariance about 2x too small in sigma).
    degraded_nis_per_dim: 3.0
    # While health is 'lost' the published horizontal 1-sigma is at least this (m): the prior a
    # closed-loop fix_node searches over, widened so that it reaches the vehicle.
    lost_position_sigma: 20.0
    # An INS gap longer than input_timeout is a clock step (not propagated) when the held
    # velocity predicts at least this displacement across it (m) and the INS position moved less
    # than half of it.
    clock_step_min_distance: 2.0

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
    # Horizontal velocity white-noise density (m/sqrt(s)); per-sample velocity sigma times
    # sqrt(INS period). Settable at run time.
    velocity_noise_density: 0.02
    # Vertical velocity white-noise density (m/sqrt(s)). Settable at run time.
    vertical_velocity_noise_density: 0.02
    # Heading-bias random walk (rad/sqrt(s)). Settable at run time.
    heading_bias_rw: 2.0e-5
    # Velocity scale-error random walk (1/sqrt(s)). Settable at run time.
    velocity_scale_rw: 1.0e-5
    # 1-sigma of the INS heading bias at initialisation (rad). With a true-north INS the bias
    # also absorbs the grid convergence of the map CRS.
    initial_heading_bias_sigma: 0.02
    # 1-sigma of the velocity scale error at initialisation.
    initial_velocity_scale_sigma: 0.02
    # Steady-state 1-sigma of the vertical velocity missing from the INS twist (m/s; first-order
    # Gauss-Markov, estimated from depth and fixes). A twist computed with a level attitude while
    # the vehicle follows the relief has none; 0 trusts the twist.
    heave_sigma: 0.2
    # Correlation time of that missing heave (s).
    heave_time_constant: 10.0
    # Initial 1-sigma of the offset between the depth datum (INS z, depth_topic) and the map's
    # vertical datum (m): chart datum vs mean sea level, tide, sound speed.
    initial_vertical_offset_sigma: 3.0
    # Random walk of that offset (m/sqrt(s)): covers a 0.5 m semi-diurnal tide.
    vertical_offset_rw: 0.005
    # Gate of fixes in sigmas (robot_localization's *_rejection_threshold); .inf disables it.
    # Settable at run time.
    fix_gate_sigmas: 5.0
    # Fixes between this gate and fix_gate_sigmas are fused only once the next fix agrees with
    # them (a single fix far in the prior's tail must not decide the state); .inf or >=
    # fix_gate_sigmas disables the band. Settable at run time.
    confirm_gate_sigmas: 3.0
    # Fuse a fix's x-y and z as two measurements with the block-diagonal bound diag(C_xy / (1 -
    # w), C_zz / w), which covers the fix covariance C whatever its x-z cross-covariance (the
    # CRLB's is a linearisation the relief does not honour); false = the full 3x3.
    decouple_fix_vertical: true
    # w of that bound: the share of a fix's information given to z (fixes are needed vertically
    # only for the depth datum's offset).
    fix_vertical_share: 0.1
    # When a fix fails the 3-D gate but its x, y pass the 2-D gate, fuse x, y alone (a vertical
    # disagreement - datum, tide, sound speed - says nothing against them).
    horizontal_gate: true
    # The same for depth; .inf disables it. Settable at run time.
    depth_gate_sigmas: 5.0
    # 'chi2': NIS against the chi-square quantile with the tail of an n-sigma 1-D test;
    # 'mahalanobis': sqrt(NIS) > n as robot_localization (stricter in 3-D). One of: chi2,
    # mahalanobis.
    gate_mode: "chi2"
    # Floor of the fix covariance eigenvalues (m^2), applied before the gate: no single-ping fix
    # of the paper's configuration can beat 3.2 cm (its bound is about 3.4 cm vertically at 5 m
    # altitude, 14 cm horizontally). Settable at run time.
    min_fix_variance: 0.001
    # Ceiling of the fix covariance eigenvalues (m^2). Settable at run time.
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
