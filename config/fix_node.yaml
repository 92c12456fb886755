# fix_node parameters (bathy_fix). Every key is listed with its default value.
#
# Used by `ros2 run bathy_fix fix_node --ros-args --params-file config/fix_node.yaml`, by
# `bathy_fix replay BAG --params config/fix_node.yaml` and by `bathy_fix infomap --params`.
# Types: strings, true/false, numbers (an integer is accepted where a number is expected),
# lists of three numbers. An unknown key or a bad value stops start-up with a message that
# names the key. Keys under a `/**:` section apply to every node; `fix_node:` overrides them.
#
# map_path rule: an absolute path is used as is; a relative path is looked up in the current
# working directory, then in the package share directory (<prefix>/share/bathy_fix, found
# through AMENT_PREFIX_PATH), then in the source checkout. So `maps/demo_bay.tif` works from
# the repository root and from an installed package alike.
#
# Regenerate with: python -m bathy_fix.interfaces.params
fix_node:
  ros__parameters:

    # ---- map and frames
    # Bathymetry map (GeoTIFF, BAG, netCDF/GMT grd, ESRI ASCII, XYZ or .npz), loaded once at
    # start-up. A relative path is looked up in the current directory, then in the package share
    # directory (share/bathy_fix), then in the source checkout.
    map_path: "maps/demo_bay.tif"
    # CRS of the map when the file has none (e.g. 'EPSG:32619'); '' = take it from the file (a
    # map without CRS is a local frame: grid convergence 0).
    map_crs: ""
    # The map stores depth (positive down) rather than elevation (positive up).
    map_depth_positive: false
    # Per-cell vertical uncertainty of the map: 'band:N' for band N of the map file (a BAG's is
    # band:2, its metadata's kind converted to a 1-sigma), or a raster on the map's grid or in
    # its CRS (resampled onto the nodes; another CRS is refused); sigma in metres unless its
    # metadata says otherwise. Each ray's sigma takes it at its hit, floored at map_sigma; NaN or
    # negative cells are holes. '' = map_sigma everywhere.
    map_uncertainty_path: ""
    # Frame id of the map (the map's projected CRS, ENU). /ins/odom must be in this frame (INS
    # messages in another frame are rejected); fixes are published in it.
    map_frame: "map"
    # Expected child_frame_id of the INS odometry (warn-level check; '' = no check).
    base_frame_id: "base_link"
    # Expected header.frame_id of sonar messages (warn-level check; '' = no check). The sonar
    # pose in base_link comes from sonar_mount_xyz / sonar_mount_rpy_deg, not tf.
    sonar_frame_id: "sonar_link"
    # Expected header.frame_id of the DVL Range messages (warn-level check; '' = no check).
    dvl_frame_id: "dvl_link"
    # Prefix of the frame ids above (map_frame, base_frame_id, sonar_frame_id, dvl_frame_id; ''
    # ones stay unchecked), as robot_state_publisher's frame_prefix: with 'auv1/' the node
    # expects and publishes auv1/map and so on, so that several vehicles share one /tf. Node only
    # (replay uses the frames recorded in the bag).
    frame_prefix: ""
    # Drop sonar / DVL / IMU messages whose frame id differs from the expected one (default:
    # warn, count and use them).
    strict_frames: false

    # ---- sonar
    # Sonar input: 'scan' (sensor_msgs/LaserScan on scan_topic), 'points'
    # (sensor_msgs/PointCloud2 x, y, z detections in the sonar frame on points_topic) or
    # 'detections' (marine_acoustic_msgs/SonarDetections on detections_topic: range = two-way
    # travel time x ping_info.sound_speed / 2, beams from tx/rx angles of a down-looking
    # multibeam, zero angles along the sonar frame's -z; fix_node needs the marine_acoustic_msgs
    # package, replay reads it without). One of: scan, points, detections.
    sonar_input: "scan"
    # Beam geometry of a LaserScan: 'cone' (every beam at sonar_depression_deg, LaserScan angle =
    # azimuth, CCW; the paper's sonar) or 'plane' (beams in the sonar_link x-y plane, tilted only
    # by sonar_mount_rpy_deg; sonar_depression_deg unused) or 'vectors' (the beams are
    # beam_vectors, one per range in scan order; angles unused). Ignored for points. One of:
    # cone, plane, vectors.
    sonar_geometry: "cone"
    # Beam directions for sonar_geometry 'vectors': 3 numbers (x, y, z) per beam in sonar_link
    # (FLU), normalised, in the order of the scan's ranges. Default: a Janus DVL, 4 beams 30 deg
    # from straight down towards fore, aft, port and starboard.
    beam_vectors: [0.5, 0.0, -0.866025, -0.5, 0.0, -0.866025, 0.0, 0.5, -0.866025, 0.0, -0.5, -0.866025]
    # Depression of the cone beams below the sonar x-y plane (deg, downward positive).
    sonar_depression_deg: 15.0
    # Sonar phase centre in base_link (FLU, m).
    sonar_mount_xyz: [0.0, 0.0, 0.0]
    # Orientation of sonar_link in base_link: roll, pitch, yaw (deg, fixed axes X-Y-Z as URDF).
    # Positive pitch tilts the sonar x axis down.
    sonar_mount_rpy_deg: [0.0, 0.0, 0.0]
    # Sonar range noise coefficient of variation: sigma = max(range_cv * range, range_sigma_min).
    # Settable at run time.
    range_cv: 0.05
    # Floor of the sonar range sigma (m). Settable at run time.
    range_sigma_min: 0.1
    # What the LaserScan intensities are. 'relative_amplitude': each beam's amplitude relative to
    # a nominal beam (1 = the beam range_cv describes; lower = weaker, noisier), and each beam's
    # sigma is divided by it, clipped to [intensity_min, 1] (a non-finite one counts as
    # intensity_min; a scan without one per beam stays nominal, counted as
    # 'scan_intensities_missing'). 'ignore': every beam nominal. 'auto': relative_amplitude where
    # the source declares its intensities so, which a bag from bathy_fix simulate does in its
    # metadata, else ignore (a live topic declares nothing). A driver's raw backscatter is not a
    # relative amplitude. Point clouds: not used. One of: auto, relative_amplitude, ignore.
    scan_intensities: "auto"
    # Lowest relative intensity scan_intensities 'relative_amplitude' uses (a beam's sigma grows
    # at most 1 / intensity_min times). Settable at run time.
    intensity_min: 0.2
    # Longest usable sonar range and ray-cast distance (m); longer ranges count as no detection.
    max_range: 500.0
    # Fewer usable rays than this gives status 'too_few_beams'. Settable at run time.
    min_beams: 8

    # ---- DVL
    # DVL position in base_link (FLU, m); its altitude is a ray straight down from there.
    dvl_mount_xyz: [0.0, 0.0, 0.0]
    # DVL altitude standard deviation (m). Settable at run time.
    dvl_sigma: 0.1
    # No DVL altitude within dvl_max_age of the ping: true = skip the ping (reason 'no_dvl' /
    # 'dvl_stale'); false = fix from the sonar alone (reason 'ok_no_dvl'). Settable at run time.
    require_dvl: true
    # Largest |DVL stamp - ping stamp| (s) of a DVL altitude used: samples on both sides of the
    # ping within it are interpolated; a single one is cast from where the DVL was at its own
    # stamp (the INS's motion between the stamps), so a DVL at any rate and phase is used. It
    # bounds the time between the stamps, not the order the messages arrive in. Settable at run
    # time.
    dvl_max_age: 0.5

    # ---- INS, attitude and time
    # INS heading reference: 'true_north' (apply the grid convergence of the map CRS at the
    # vehicle) or 'grid' (heading already grid-referenced: no convergence). One of: true_north,
    # grid.
    heading_reference: "true_north"
    # A ping may lie at most this far (s) beyond the INS buffer (newest or oldest sample); the
    # pose is then extrapolated linearly. Further: skipped ('ins_extrapolation'). With sync_rule
    # 'expected' a ping within it after the newest sample is not held for the next one.
    ins_max_extrapolation: 0.1
    # Two INS samples further apart than this (s) are not interpolated between ('ins_gap').
    ins_max_gap: 1.0
    # Length (s) of the INS / IMU / DVL buffers, counted back from the newest sample.
    buffer_sec: 10.0
    # Messages stamped more than this (s) ahead of the node clock are rejected ('stamp_future').
    # Checked only while the clock runs (not before /clock arrives).
    max_future_sec: 0.5
    # A ping older than this (s, node clock minus stamp, not counting its sync_timeout hold) when
    # its turn comes is dropped ('stale_ping') so that a backlog never builds up; 0 = never drop.
    # The node clock is the wall clock, or /clock under use_sim_time (a bag played at rate r ages
    # r s per second of processing); a node whose every ping is stale says why once. Node only.
    # Settable at run time.
    max_ping_age_sec: 0.5
    # How long a ping is held for the samples after its stamp (fix_node and replay alike; every
    # hold ends sync_timeout after the ping arrived). 'expected': only while waiting can still
    # change its match. The INS / IMU is not waited for when the ping lies within
    # ins_max_extrapolation after its newest sample (extrapolated, millimetres for a vehicle's
    # motion over 0.1 s), the prior (a filter's posterior) until a state at or after the stamp.
    # The DVL's period and arrival lag are learnt from its arrivals: its next sample is waited
    # for when it is expected within dvl_max_age of the stamp and before the hold ends, and is
    # the ping's own (stamped at the ping within 10 ms: a DVL sampled with the ping and written
    # after the scan) or the newest sample is older than dvl_max_age; otherwise the newest is
    # used from its own stamp, as accurate. 'stamp': the earlier rule, every stream until a
    # sample at or after the stamp (a 10 Hz INS then holds a ping up to 0.1 s, most of the
    # latency at 20 Hz: docs/performance.md). One of: expected, stamp.
    sync_rule: "expected"
    # Longest hold (s, after the ping arrived: node clock, or the ping's log time in replay) of a
    # ping for the samples after its stamp (sync_rule); then it is matched with what there is.
    # 0.25 s covers a DVL altitude written just after its scan and in closed loop the filtered
    # pose, which lags a ping by up to two ekf_node periods (0.2 s at 10 Hz). 0 = no hold.
    sync_timeout: 0.25
    # Attitude 1-sigma (deg) put in the fix's rotation covariance when the INS / IMU reports none
    # (all zeros, -1 or non-finite).
    attitude_sigma_default_deg: 1.0

    # ---- prior, search and estimator
    # The search covers the prior's uncertainty ellipse out to this many sigmas. Settable at run
    # time.
    search_sigmas: 3.0
    # Floor (m) of the prior's horizontal 1-sigma (INS pose covariance x, y, by eigenvalue).
    # Settable at run time.
    min_prior_sigma: 0.5
    # Cap (m) of the prior's horizontal 1-sigma: bounds the search region and its cost. Settable
    # at run time.
    max_prior_sigma: 50.0
    # Prior horizontal 1-sigma (m) used when the INS reports no pose covariance (all zeros, -1 or
    # non-finite). Settable at run time.
    default_prior_sigma: 5.0
    # What a fix is made from: 'ping' (each ping alone), 'window' (every fix from the rays of the
    # pings of the last window_sec, placed along the track by the INS motion; a measurement at
    # the last ping) or 'auto' (the ping's fix, and a window fix where the ping's is
    # unobservable, ambiguous, has too few beams, or is weaker than window_auto_sigma). One of:
    # ping, window, auto.
    fix_mode: "ping"
    # Longest window (s); where window_max_pings holds less, clamped to what it holds (the fix
    # message says so). The window is cut at an INS gap (ins_max_gap) or a time jump; pings
    # without a valid beam are left out.
    window_sec: 60.0
    # A window reaches back only to pings whose INS displacement to the last ping has a
    # horizontal 1-sigma (window_drift_fraction, window_random_walk) within this (m).
    window_max_drift: 2.0
    # Pings the window buffer holds at most.
    window_max_pings: 240
    # A window whose pings hold more rays with a range than this uses every k-th ping (counted
    # back from the last; k the smallest that brings it within): a fix's cost grows with its
    # rays, and successive multibeam pings see nearly the same patch.
    window_max_rays: 400
    # INS relative-motion error over a window: 1-sigma of its velocity scale error and of its yaw
    # misalignment (fraction, rad), i.e. drift per distance travelled, constant over a window.
    window_drift_fraction: 0.01
    # INS relative-motion error over a window: horizontal position random walk (m/sqrt(s)).
    window_random_walk: 0.01
    # INS relative-motion error over a window: 1-sigma of one INS z sample (m).
    window_z_sigma: 0.05
    # fix_mode 'auto': also a window fix where the ping's ok fix has a horizontal 1-sigma above
    # this (m); 0 = only where the ping's fix is not ok.
    window_auto_sigma: 0.0
    # Before matching, evaluate the CRLB at the INS prior; if its horizontal 1-sigma sqrt(Cxx +
    # Cyy) exceeds this (m) skip the ping ('predicted_bound'). 0 = never skip. Settable at run
    # time.
    skip_if_predicted_sigma_above: 0.0
    # Refinement: 'lm' (Levenberg-Marquardt) or 'cg' (the paper's Polak-Ribiere conjugate
    # gradient). One of: lm, cg.
    estimator_method: "lm"
    # Range likelihood: 'gaussian' (L2) or 'laplace' (the paper's L1, robust). One of: gaussian,
    # laplace. Settable at run time.
    noise_model: "gaussian"
    # Refinement iterations per start.
    max_iterations: 40
    # The search lattice is coarsened to stay below this many candidates (bounds the cost of a
    # ping), down to search_max_step.
    search_max_candidates: 6000
    # Coarsest search lattice spacing (m): a wider prior region gets more candidates instead, so
    # a search's cost grows with its area, up to 16 x search_max_candidates; wider regions
    # coarsen again.
    search_max_step: 3.5
    # At most this many sonar beams (evenly chosen) score the search lattice.
    search_beams: 24
    # Score the search lattice first by the sounding screen (the seafloor's height where each
    # measured range puts the beam's end: no ray cast, a sixth of a cast's cost) and cast only
    # its best quarter exactly; false: cast every candidate's coarse beams exactly (searches 2-3
    # times slower; docs/performance.md compares the two).
    search_screen: true
    # Number of best, well-separated lattice candidates refined (more, in proportion, when
    # search_max_step makes the lattice larger than search_max_candidates).
    refine_top: 12
    # After refinement the best maxima are probed on a lattice of this radius (m, step 1.5 m) to
    # escape occlusion-made local maxima, and climbed from outside the fix's 99.9 % gate to find
    # nearby rivals; Gaussian fits widen radius and step in proportion to reach 5 bound sigmas
    # when the bound is broader than radius / 5; 0 = off.
    polish_radius: 4.5
    # Threads the estimator uses for its batches (the search lattice, the polish's probes) and
    # its independent climbs; fixes are bit-identical for every value. 1 = serial, 0 = every core
    # of numba's pool. Serial by default: two threads pay only where a core is free (with the
    # second core idle, 2 made a closed-loop fix 1.2x and a search 1.7-1.8x faster; on a loaded
    # machine a search 1.2x slower: docs/performance.md). A replay with --jobs N shares the cores
    # among its workers.
    threads: 1
    # Vertical uncertainty of the map itself (m), added in quadrature to every ray's sigma (sonar
    # and DVL) in the likelihood and the bound; with map_uncertainty_path the floor of the per-
    # cell sigma and its fallback. Raise it where the seafloor is rougher than the map resolves
    # (a 5 m map of rough relief wants about 0.3 m; docs/performance.md, 'Field errors').
    # Settable at run time.
    map_sigma: 0.2
    # Estimate a fourth unknown, the scale of every sonar range that a sound-speed error makes
    # (assumed / true sound speed); the fix's covariance then includes what not knowing it costs.
    # The DVL altitude is not scaled.
    estimate_range_scale: false
    # CRLB horizontal 1-sigma above this (m) makes a fix 'unobservable' (not published). Settable
    # at run time.
    max_horizontal_sigma: 2.0
    # Rays with |residual| above this many sigmas are dropped and the fit repeated (0 = off).
    # Settable at run time.
    outlier_sigma: 4.0
    # A distinct maximum (another of the search's, or a nearby one outside the fix's 99.9 % gate)
    # whose log posterior (log-likelihood plus the prior's log density) is within this of the
    # fix's makes it 'ambiguous' (not published). Settable at run time.
    ambiguity_loglik: 5.0
    # Significance of the residual goodness-of-fit test ('bad_fit' below it). Settable at run
    # time.
    fit_alpha: 0.001

    # ---- topics and output
    # sensor_msgs/LaserScan input (sonar_input scan).
    scan_topic: "sonar/scan"
    # sensor_msgs/PointCloud2 input (sonar_input points).
    points_topic: "sonar/points"
    # marine_acoustic_msgs/SonarDetections input (sonar_input detections).
    detections_topic: "sonar/detections"
    # sensor_msgs/Range DVL altitude input.
    dvl_topic: "dvl/altitude"
    # nav_msgs/Odometry INS input: dead-reckoned pose in map_frame, attitude, pose covariance. It
    # gives the attitude (unless imu_topic), the vehicle's motion between stamps, and the prior
    # (unless prior_topic). The older closed-loop form, '/odometry/filtered' here, needs
    # imu_topic for the attitude.
    ins_topic: "ins/odom"
    # sensor_msgs/Imu attitude input; '' = unused (attitude from ins_topic). When set, the
    # attitude comes from the IMU (slerp to the ping stamp).
    imu_topic: ""
    # nav_msgs/Odometry whose pose and covariance are the fixes' prior; '' = the prior is
    # ins_topic's. '/odometry/filtered' (ekf_node's output) closes the loop: the filter's
    # posterior becomes the prior, so a converged filter makes every fix a local refinement,
    # while the attitude (true north; fix_node applies the grid convergence) and the motion
    # between stamps stay the INS's: never the filtered attitude, whose heading-bias estimate
    # absorbs the convergence. ins_max_extrapolation must then be >= 0.2 s (the filtered pose
    # lags a ping).
    prior_topic: ""
    # geometry_msgs/PoseWithCovarianceStamped output (ok fixes only).
    fix_topic: "bathy_fix/fix"
    # diagnostic_msgs/DiagnosticArray sent with every fix, with its stamp: what the fix is made
    # of (values kind = ping | window, pings, first_stamp, span_sec, sigma_h, status; README
    # 'Window fixes').
    fix_info_topic: "bathy_fix/fix_info"
    # sensor_msgs/LaserScan of the ranges predicted at the fix (visualisation).
    predicted_topic: "bathy_fix/predicted_scan"
    # Publish predicted_topic for every ping the estimator ran on (LaserScan input only).
    publish_predicted_scan: true
    # visualization_msgs/MarkerArray output for RViz: the last markers_history pings that had an
    # estimate, each a sphere at the fix and its 2-sigma CRLB ellipse (horizontal), coloured by
    # status (ok green, ambiguous orange, bad_fit red, unobservable yellow, others grey); '' =
    # not published.
    markers_topic: "~/markers"
    # Pings shown in markers_topic.
    markers_history: 50
    # Start as a managed (lifecycle) node: unconfigured until a lifecycle manager configures it
    # (parameters checked, map loaded, publishers made), then activates it (subscriptions live,
    # pings matched). false: configure and activate at start-up.
    managed: false
    # Match pings (false: pings are counted as 'disabled' and dropped, the INS / DVL buffers stay
    # filled; the ~/enable service sets it too). Reported in diagnostics. Settable at run time.
    enabled: true
    # History depth of the sensor-data QoS (best effort, volatile) of the INS, DVL and IMU
    # subscriptions.
    sensor_qos_depth: 10
    # Pings that may wait for the estimator once their hold is over (the node's queue, oldest
    # first; pings still waiting for a sample within their sync_timeout hold are not a backlog;
    # the sonar subscription's DDS history holds at least 10). When it is full the oldest waiting
    # ping is replaced by the next one ('stale_ping', counted) instead of building up latency. 1
    # = the worker always takes the newest ping when it is free: at 20 Hz on a loaded machine p99
    # latency 106-137 ms against 143-172 ms with 2, the same share of fixes
    # (docs/performance.md); 2 absorbs one slow ping (a search) without a drop, at the price of a
    # ping period of latency whenever the worker falls behind.
    sonar_qos_depth: 1
    # Period (s) of /diagnostics.
    diagnostics_period_sec: 1.0
    # Repeated warnings of one kind are logged at most once per this many seconds. Settable at
    # run time.
    log_throttle_sec: 5.0
