"""The ``fix_node`` parameter table, its value object and conversions to the core's configs.

ROS-free: used by the node (:mod:`bathy_fix.ros.fix_node` declares exactly these parameters),
by ``bathy_fix replay --params`` and by ``bathy_fix infomap --params``, so that one
ROS-style YAML file configures them all.  The table type, the file layout and the rules for
unknown keys are :mod:`bathy_fix.interfaces.params.table`'s, the same for every node.

Beyond the module API every table has (:mod:`bathy_fix.interfaces.params`): the value
object's conversions (``fix_config()``, ``pipeline_config()``, ``load_map()``), the closed-loop
check, the scan-intensity declaration, the map path rule (:mod:`.map_path`) and the core's
sensor model of the parameters (:func:`sensor_from_params`).

``config/fix_node.yaml`` is :func:`render_yaml`'s output and ``docs/parameters.md`` lists the
table (regenerate both with ``python -m bathy_fix.interfaces.params``; tests fail when
either is stale).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, Mapping

from ...core.estimator import FixConfig
from ...core.pipeline import FIX_MODES, SYNC_RULES, PipelineConfig
from ...core.sensors import janus_beams
from ...errors import ConfigError, MapError
from .map_path import map_search_dirs, resolve_map_path
from .table import NODES, ROS_BUILTIN_PARAMS, ParamsBase, ParamSpec, ParamTable
from .table import frame_id as _frame_id
from .table import ge as _ge
from .table import gt as _gt
from .table import nonempty as _nonempty
from .table import topic as _topic
from .table import within as _within

__all__ = [
    "CLOSED_LOOP_MIN_EXTRAPOLATION",
    "EKF_ODOM_TOPIC",
    "INTENSITY_KINDS",
    "NODE_NAME",
    "PARAMS",
    "PARAM_NAMES",
    "RUNTIME",
    "ROS_BUILTIN_PARAMS",
    "SONAR_TOPIC_KEYS",
    "TABLE",
    "FixNodeParams",
    "ParamSpec",
    "check_closed_loop",
    "defaults",
    "load_params",
    "load_params_yaml",
    "map_search_dirs",
    "render_yaml",
    "resolve_map_path",
    "resolve_scan_intensities",
    "sensor_from_params",
    "validate",
]

NODE_NAME = "fix_node"

_frame = _frame_id(allow_empty=True)  # '' = no check


# ----------------------------------------------------------------------------- the table
#: Estimator knobs default to FixConfig's own defaults (one source of truth).
_FC = FixConfig()
#: The window settings default to PipelineConfig's (its dataclass fields' defaults).
_PC = PipelineConfig
#: beam_vectors' default: a 4-beam Janus DVL at 30 deg (fore, aft, port, starboard)
_JANUS = [round(float(a), 6) for a in janus_beams().ravel()]


def _triples(v: tuple[float, ...]) -> str | None:
    """beam_vectors: whole (x, y, z) triples, none of them zero."""
    if len(v) % 3:
        return f"must hold 3 numbers per beam ({len(v)} given)"
    if any(math.hypot(*v[i:i + 3]) < 1e-9 for i in range(0, len(v), 3)):
        return "must not hold a zero vector"
    return None

_S = ParamSpec
PARAMS: tuple[ParamSpec, ...] = (
    # --- map and frames
    _S("map_path", "maps/demo_bay.tif", "str",
       "Bathymetry map (GeoTIFF, BAG, netCDF/GMT grd, ESRI ASCII, XYZ or .npz), loaded once at "
       "start-up. A relative path is looked up in the current directory, then in the package "
       "share directory (share/bathy_fix), then in the source checkout.", _nonempty),
    _S("map_crs", "", "str",
       "CRS of the map when the file has none (e.g. 'EPSG:32619'); '' = take it from the file "
       "(a map without CRS is a local frame: grid convergence 0).", None),
    _S("map_depth_positive", False, "bool",
       "The map stores depth (positive down) rather than elevation (positive up).", None),
    _S("map_uncertainty_path", "", "str",
       "Per-cell vertical uncertainty of the map: 'band:N' for band N of the map file (a "
       "BAG's is band:2, its metadata's kind converted to a 1-sigma), or a raster on the "
       "map's grid or in its CRS (resampled onto the nodes; another CRS is refused); sigma in "
       "metres unless its metadata says otherwise. Each ray's sigma takes it at its hit, "
       "floored at map_sigma; NaN or negative cells are holes. '' = map_sigma everywhere.",
       None),
    _S("map_frame", "map", "str",
       "Frame id of the map (the map's projected CRS, ENU). /ins/odom must be in this frame "
       "(INS messages in another frame are rejected); fixes are published in it.", _nonempty),
    _S("base_frame_id", "base_link", "str",
       "Expected child_frame_id of the INS odometry (warn-level check; '' = no check).", _frame),
    _S("sonar_frame_id", "sonar_link", "str",
       "Expected header.frame_id of sonar messages (warn-level check; '' = no check). The "
       "sonar pose in base_link comes from sonar_mount_xyz / sonar_mount_rpy_deg, not tf.",
       _frame),
    _S("dvl_frame_id", "dvl_link", "str",
       "Expected header.frame_id of the DVL Range messages (warn-level check; '' = no check).",
       _frame),
    _S("frame_prefix", "", "str",
       "Prefix of the frame ids above (map_frame, base_frame_id, sonar_frame_id, "
       "dvl_frame_id; '' ones stay unchecked), as robot_state_publisher's frame_prefix: with "
       "'auv1/' the node expects and publishes auv1/map and so on, so that several vehicles "
       "share one /tf. Node only (replay uses the frames recorded in the bag).",
       _frame),
    _S("strict_frames", False, "bool",
       "Drop sonar / DVL / IMU messages whose frame id differs from the expected one (default: "
       "warn, count and use them).", None),
    # --- sonar
    _S("sonar_input", "scan", "str",
       "Sonar input: 'scan' (sensor_msgs/LaserScan on scan_topic), 'points' "
       "(sensor_msgs/PointCloud2 x, y, z detections in the sonar frame on points_topic) or "
       "'detections' (marine_acoustic_msgs/SonarDetections on detections_topic: range = "
       "two-way travel time x ping_info.sound_speed / 2, beams from tx/rx angles of a "
       "down-looking multibeam, zero angles along the sonar frame's -z; fix_node needs the "
       "marine_acoustic_msgs package, replay reads it without).",
       None, ("scan", "points", "detections")),
    _S("sonar_geometry", "cone", "str",
       "Beam geometry of a LaserScan: 'cone' (every beam at sonar_depression_deg, LaserScan "
       "angle = azimuth, CCW; the paper's sonar) or 'plane' (beams in the sonar_link x-y plane, "
       "tilted only by sonar_mount_rpy_deg; sonar_depression_deg unused) or 'vectors' (the "
       "beams are beam_vectors, one per range in scan order; angles unused). Ignored for "
       "points.",
       None, ("cone", "plane", "vectors")),
    _S("beam_vectors", _JANUS, "floats",
       "Beam directions for sonar_geometry 'vectors': 3 numbers (x, y, z) per beam in "
       "sonar_link (FLU), normalised, in the order of the scan's ranges. Default: a Janus DVL, "
       "4 beams 30 deg from straight down towards fore, aft, port and starboard.",
       _triples),
    _S("sonar_depression_deg", 15.0, "float",
       "Depression of the cone beams below the sonar x-y plane (deg, downward positive).",
       _within(-90.0, 90.0, True, True)),
    _S("sonar_mount_xyz", [0.0, 0.0, 0.0], "float3",
       "Sonar phase centre in base_link (FLU, m).", None),
    _S("sonar_mount_rpy_deg", [0.0, 0.0, 0.0], "float3",
       "Orientation of sonar_link in base_link: roll, pitch, yaw (deg, fixed axes X-Y-Z as "
       "URDF). Positive pitch tilts the sonar x axis down.", None),
    _S("range_cv", 0.05, "float",
       "Sonar range noise coefficient of variation: sigma = max(range_cv * range, "
       "range_sigma_min).", _within(0.0, 1.0, False, True)),
    _S("range_sigma_min", 0.1, "float", "Floor of the sonar range sigma (m).", _gt(0.0)),
    _S("scan_intensities", "auto", "str",
       "What the LaserScan intensities are. 'relative_amplitude': each beam's amplitude "
       "relative to a nominal beam (1 = the beam range_cv describes; lower = weaker, noisier), "
       "and each beam's sigma is divided by it, clipped to [intensity_min, 1] (a non-finite one "
       "counts as intensity_min; a scan without one per beam stays nominal, counted as "
       "'scan_intensities_missing'). 'ignore': every beam nominal. 'auto': relative_amplitude "
       "where the source declares its intensities so, which a bag from bathy_fix simulate does "
       "in its metadata, else ignore (a live topic declares nothing). A driver's raw "
       "backscatter is not a relative amplitude. Point clouds: not used.",
       None, ("auto", "relative_amplitude", "ignore")),
    _S("intensity_min", 0.2, "float",
       "Lowest relative intensity scan_intensities 'relative_amplitude' uses (a beam's sigma "
       "grows at most 1 / intensity_min times).", _within(0.0, 1.0, True, False)),
    _S("max_range", _FC.max_range, "float",
       "Longest usable sonar range and ray-cast distance (m); longer ranges count as no "
       "detection.", _gt(0.0)),
    _S("min_beams", _FC.min_beams, "int",
       "Fewer usable rays than this gives status 'too_few_beams'.", _ge(1)),
    # --- DVL
    _S("dvl_mount_xyz", [0.0, 0.0, 0.0], "float3",
       "DVL position in base_link (FLU, m); its altitude is a ray straight down from there.",
       None),
    _S("dvl_sigma", 0.1, "float", "DVL altitude standard deviation (m).", _gt(0.0)),
    _S("require_dvl", True, "bool",
       "No DVL altitude within dvl_max_age of the ping: true = skip the ping (reason "
       "'no_dvl' / 'dvl_stale'); false = fix from the sonar alone (reason 'ok_no_dvl').", None),
    _S("dvl_max_age", 0.5, "float",
       "Largest |DVL stamp - ping stamp| (s) of a DVL altitude used: samples on both sides of "
       "the ping within it are interpolated; a single one is cast from where the DVL was at "
       "its own stamp (the INS's motion between the stamps), so a DVL at any rate and phase "
       "is used. It bounds the time between the stamps, not the order the messages arrive in.",
       _gt(0.0)),
    # --- INS / attitude / time
    _S("heading_reference", "true_north", "str",
       "INS heading reference: 'true_north' (apply the grid convergence of the map CRS at the "
       "vehicle) or 'grid' (heading already grid-referenced: no convergence).", None,
       ("true_north", "grid")),
    _S("ins_max_extrapolation", 0.1, "float",
       "A ping may lie at most this far (s) beyond the INS buffer (newest or oldest sample); "
       "the pose is then extrapolated linearly. Further: skipped ('ins_extrapolation'). With "
       "sync_rule 'expected' a ping within it after the newest sample is not held for the "
       "next one.",
       _ge(0.0)),
    _S("ins_max_gap", 1.0, "float",
       "Two INS samples further apart than this (s) are not interpolated between "
       "('ins_gap').", _gt(0.0)),
    _S("buffer_sec", 10.0, "float",
       "Length (s) of the INS / IMU / DVL buffers, counted back from the newest sample.",
       _gt(0.0)),
    _S("max_future_sec", 0.5, "float",
       "Messages stamped more than this (s) ahead of the node clock are rejected "
       "('stamp_future'). Checked only while the clock runs (not before /clock arrives).",
       _ge(0.0)),
    _S("max_ping_age_sec", 0.5, "float",
       "A ping older than this (s, node clock minus stamp, not counting its sync_timeout "
       "hold) when its turn comes is dropped ('stale_ping') so that a backlog never builds "
       "up; 0 = never drop. The node clock is the wall clock, or /clock under use_sim_time "
       "(a bag played at rate r ages r s per second of processing); a node whose every ping "
       "is stale says why once. Node only.", _ge(0.0)),
    _S("sync_rule", _PC.sync_rule, "str",
       "How long a ping is held for the samples after its stamp (fix_node and replay alike; "
       "every hold ends sync_timeout after the ping arrived). 'expected': only while waiting "
       "can still change its match. The INS / IMU is not waited for when the ping lies within "
       "ins_max_extrapolation after its newest sample (extrapolated, millimetres for a "
       "vehicle's motion over 0.1 s), the prior (a filter's posterior) until a state at or "
       "after the stamp. The DVL's period and arrival lag are learnt from its arrivals: its "
       "next sample is waited for when it is expected within dvl_max_age of the stamp and "
       "before the hold ends, and is the ping's own (stamped at the ping within 10 ms: a DVL "
       "sampled with the ping and written after the scan) or the newest sample is older "
       "than dvl_max_age; otherwise the newest is used from its own stamp, as accurate. "
       "'stamp': "
       "the earlier rule, every stream until a sample at or after the stamp (a 10 Hz INS then "
       "holds a ping up to 0.1 s, most of the latency at 20 Hz: docs/performance.md).", None,
       SYNC_RULES),
    _S("sync_timeout", _PC.sync_timeout, "float",
       "Longest hold (s, after the ping arrived: node clock, or the ping's log time in "
       "replay) of a ping for the samples after its stamp (sync_rule); then it is matched "
       "with what there is. 0.25 s covers a DVL altitude written just after its scan and in "
       "closed loop the filtered pose, which lags a ping by up to two ekf_node periods (0.2 s "
       "at 10 Hz). 0 = no hold.", _ge(0.0)),
    _S("attitude_sigma_default_deg", 1.0, "float",
       "Attitude 1-sigma (deg) put in the fix's rotation covariance when the INS / IMU "
       "reports none (all zeros, -1 or non-finite).", _gt(0.0)),
    # --- prior and search
    _S("search_sigmas", _FC.search_sigmas, "float",
       "The search covers the prior's uncertainty ellipse out to this many sigmas.", _gt(0.0)),
    _S("min_prior_sigma", 0.5, "float",
       "Floor (m) of the prior's horizontal 1-sigma (INS pose covariance x, y, by eigenvalue).",
       _gt(0.0)),
    _S("max_prior_sigma", 50.0, "float",
       "Cap (m) of the prior's horizontal 1-sigma: bounds the search region and its cost.",
       _gt(0.0)),
    _S("default_prior_sigma", 5.0, "float",
       "Prior horizontal 1-sigma (m) used when the INS reports no pose covariance (all "
       "zeros, -1 or non-finite).", _gt(0.0)),
    # --- window fixes
    _S("fix_mode", _PC.fix_mode, "str",
       "What a fix is made from: 'ping' (each ping alone), 'window' (every fix from the rays "
       "of the pings of the last window_sec, placed along the track by the INS motion; a "
       "measurement at the last ping) or 'auto' (the ping's fix, and a window fix where the "
       "ping's is unobservable, ambiguous, has too few beams, or is weaker than "
       "window_auto_sigma).", None, FIX_MODES),
    _S("window_sec", _PC.window_sec, "float",
       "Longest window (s); where window_max_pings holds less, clamped to what it holds (the "
       "fix message says so). The window is cut at an INS gap (ins_max_gap) or a time jump; "
       "pings without a valid beam are left out.", _gt(0.0)),
    _S("window_max_drift", _PC.window_max_drift, "float",
       "A window reaches back only to pings whose INS displacement to the last ping has a "
       "horizontal 1-sigma (window_drift_fraction, window_random_walk) within this (m).",
       _gt(0.0)),
    _S("window_max_pings", _PC.window_max_pings, "int",
       "Pings the window buffer holds at most.", _ge(1)),
    _S("window_max_rays", _PC.window_max_rays, "int",
       "A window whose pings hold more rays with a range than this uses every k-th ping "
       "(counted back from the last; k the smallest that brings it within): a fix's cost "
       "grows with its rays, and successive multibeam pings see nearly the same patch.",
       _ge(1)),
    _S("window_drift_fraction", _PC.window_drift_fraction, "float",
       "INS relative-motion error over a window: 1-sigma of its velocity scale error and of "
       "its yaw misalignment (fraction, rad), i.e. drift per distance travelled, constant "
       "over a window.", _ge(0.0)),
    _S("window_random_walk", _PC.window_random_walk, "float",
       "INS relative-motion error over a window: horizontal position random walk "
       "(m/sqrt(s)).", _ge(0.0)),
    _S("window_z_sigma", _PC.window_z_sigma, "float",
       "INS relative-motion error over a window: 1-sigma of one INS z sample (m).", _ge(0.0)),
    _S("window_auto_sigma", _PC.window_auto_sigma, "float",
       "fix_mode 'auto': also a window fix where the ping's ok fix has a horizontal 1-sigma "
       "above this (m); 0 = only where the ping's fix is not ok.", _ge(0.0)),
    _S("skip_if_predicted_sigma_above", 0.0, "float",
       "Before matching, evaluate the CRLB at the INS prior; if its horizontal 1-sigma "
       "sqrt(Cxx + Cyy) exceeds this (m) skip the ping ('predicted_bound'). 0 = never skip.",
       _ge(0.0)),
    _S("estimator_method", _FC.method, "str",
       "Refinement: 'lm' (Levenberg-Marquardt) or 'cg' (the paper's Polak-Ribiere conjugate "
       "gradient).", None, ("lm", "cg")),
    _S("noise_model", _FC.noise, "str",
       "Range likelihood: 'gaussian' (L2) or 'laplace' (the paper's L1, robust).", None,
       ("gaussian", "laplace")),
    _S("max_iterations", _FC.max_iterations, "int", "Refinement iterations per start.", _ge(1)),
    _S("search_max_candidates", _FC.search_max_candidates, "int",
       "The search lattice is coarsened to stay below this many candidates (bounds the cost "
       "of a ping), down to search_max_step.", _ge(1)),
    _S("search_max_step", _FC.search_max_step, "float",
       "Coarsest search lattice spacing (m): a wider prior region gets more candidates "
       "instead, so a search's cost grows with its area, up to 16 x search_max_candidates; "
       "wider regions coarsen again.",
       _ge(_FC.search_min_step)),
    _S("search_beams", _FC.search_beams, "int",
       "At most this many sonar beams (evenly chosen) score the search lattice.", _ge(1)),
    _S("search_screen", _FC.search_screen, "bool",
       "Score the search lattice first by the sounding screen (the seafloor's height where "
       "each measured range puts the beam's end: no ray cast, a sixth of a cast's cost) and "
       "cast only its best quarter exactly; false: cast every candidate's coarse beams "
       "exactly (searches 2-3 times slower; docs/performance.md compares the two)."),
    _S("refine_top", _FC.refine_top, "int",
       "Number of best, well-separated lattice candidates refined (more, in proportion, when "
       "search_max_step makes the lattice larger than search_max_candidates).", _ge(1)),
    _S("polish_radius", _FC.polish_radius, "float",
       "After refinement the best maxima are probed on a lattice of this radius (m, step "
       "1.5 m) to escape occlusion-made local maxima, and climbed from outside the fix's "
       "99.9 % gate to find nearby rivals; Gaussian fits widen radius and step in proportion "
       "to reach 5 bound sigmas when the bound is broader than radius / 5; 0 = off.",
       _ge(0.0)),
    _S("threads", _FC.threads, "int",
       "Threads the estimator uses for its batches (the search lattice, the polish's probes) "
       "and its independent climbs; fixes are bit-identical for every value. 1 = serial, "
       "0 = every core of numba's pool. Serial by default: two threads pay only where a core "
       "is free (with the second core idle, 2 made a closed-loop fix 1.2x and a search "
       "1.7-1.8x faster; on a loaded machine a search 1.2x slower: docs/performance.md). A "
       "replay with --jobs N shares the cores among its workers.",
       _ge(0)),
    _S("map_sigma", _FC.map_sigma, "float",
       "Vertical uncertainty of the map itself (m), added in quadrature to every ray's sigma "
       "(sonar and DVL) in the likelihood and the bound; with map_uncertainty_path the floor "
       "of the per-cell sigma and its fallback. Raise it where the seafloor is rougher than the "
       "map resolves (a 5 m map of rough relief wants about 0.3 m; docs/performance.md, "
       "'Field errors').", _ge(0.0)),
    _S("estimate_range_scale", _FC.estimate_range_scale, "bool",
       "Estimate a fourth unknown, the scale of every sonar range that a sound-speed error "
       "makes (assumed / true sound speed); the fix's covariance then includes what not "
       "knowing it costs. The DVL altitude is not scaled.", None),
    _S("max_horizontal_sigma", _FC.max_horizontal_sigma, "float",
       "CRLB horizontal 1-sigma above this (m) makes a fix 'unobservable' (not published).",
       _gt(0.0)),
    _S("outlier_sigma", _FC.outlier_sigma, "float",
       "Rays with |residual| above this many sigmas are dropped and the fit repeated "
       "(0 = off).", _ge(0.0)),
    _S("ambiguity_loglik", _FC.ambiguity_loglik, "float",
       "A distinct maximum (another of the search's, or a nearby one outside the fix's "
       "99.9 % gate) whose log posterior (log-likelihood plus the prior's log density) is "
       "within this of the fix's makes it 'ambiguous' (not published).", _ge(0.0)),
    _S("fit_alpha", _FC.fit_alpha, "float",
       "Significance of the residual goodness-of-fit test ('bad_fit' below it).",
       _within(0.0, 1.0, True, True)),
    # --- topics and publishing
    _S("scan_topic", "sonar/scan", "str", "sensor_msgs/LaserScan input (sonar_input scan).",
       _topic()),
    _S("points_topic", "sonar/points", "str",
       "sensor_msgs/PointCloud2 input (sonar_input points).", _topic()),
    _S("detections_topic", "sonar/detections", "str",
       "marine_acoustic_msgs/SonarDetections input (sonar_input detections).", _topic()),
    _S("dvl_topic", "dvl/altitude", "str", "sensor_msgs/Range DVL altitude input.", _topic()),
    _S("ins_topic", "ins/odom", "str",
       "nav_msgs/Odometry INS input: dead-reckoned pose in map_frame, attitude, pose "
       "covariance. It gives the attitude (unless imu_topic), the vehicle's motion between "
       "stamps, and the prior (unless prior_topic). The older closed-loop form, "
       "'/odometry/filtered' here, needs imu_topic for the attitude.", _topic()),
    _S("imu_topic", "", "str",
       "sensor_msgs/Imu attitude input; '' = unused (attitude from ins_topic). When set, the "
       "attitude comes from the IMU (slerp to the ping stamp).", _topic(allow_empty=True)),
    _S("prior_topic", "", "str",
       "nav_msgs/Odometry whose pose and covariance are the fixes' prior; '' = the prior is "
       "ins_topic's. '/odometry/filtered' (ekf_node's output) closes the loop: the filter's "
       "posterior becomes the prior, so a converged filter makes every fix a local "
       "refinement, while the attitude (true north; fix_node applies the grid convergence) "
       "and the motion between stamps stay the INS's: never the filtered attitude, whose "
       "heading-bias estimate absorbs the convergence. ins_max_extrapolation must then be >= "
       "0.2 s (the filtered pose lags a ping).", _topic(allow_empty=True)),
    _S("fix_topic", "bathy_fix/fix", "str",
       "geometry_msgs/PoseWithCovarianceStamped output (ok fixes only).", _topic()),
    _S("fix_info_topic", "bathy_fix/fix_info", "str",
       "diagnostic_msgs/DiagnosticArray sent with every fix, with its stamp: what the fix is "
       "made of (values kind = ping | window, pings, first_stamp, span_sec, sigma_h, status; "
       "README 'Window fixes').", _topic()),
    _S("predicted_topic", "bathy_fix/predicted_scan", "str",
       "sensor_msgs/LaserScan of the ranges predicted at the fix (visualisation).", _topic()),
    _S("publish_predicted_scan", True, "bool",
       "Publish predicted_topic for every ping the estimator ran on (LaserScan input only).",
       None),
    _S("markers_topic", "~/markers", "str",
       "visualization_msgs/MarkerArray output for RViz: the last markers_history pings that "
       "had an estimate, each a sphere at the fix and its 2-sigma CRLB ellipse (horizontal), "
       "coloured by status (ok green, ambiguous orange, bad_fit red, unobservable yellow, "
       "others grey); '' = not published.", _topic(allow_empty=True)),
    _S("markers_history", 50, "int", "Pings shown in markers_topic.", _ge(1)),
    _S("managed", False, "bool",
       "Start as a managed (lifecycle) node: unconfigured until a lifecycle manager "
       "configures it (parameters checked, map loaded, publishers made), then activates it "
       "(subscriptions live, pings matched). false: configure and activate at start-up.",
       None),
    _S("enabled", True, "bool",
       "Match pings (false: pings are counted as 'disabled' and dropped, the INS / DVL "
       "buffers stay filled; the ~/enable service sets it too). Reported in diagnostics.",
       None),
    _S("sensor_qos_depth", 10, "int",
       "History depth of the sensor-data QoS (best effort, volatile) of the INS, DVL and IMU "
       "subscriptions.", _ge(1)),
    _S("sonar_qos_depth", 1, "int",
       "Pings that may wait for the estimator once their hold is over (the node's queue, "
       "oldest first; pings still waiting for a sample within their sync_timeout hold are "
       "not a backlog; the sonar subscription's DDS history holds at least 10). When it is "
       "full the oldest waiting ping is replaced by the next one ('stale_ping', counted) "
       "instead of building up latency. 1 = the worker always takes the newest ping when it "
       "is free: at 20 Hz on a loaded machine p99 latency 106-137 ms against 143-172 ms with "
       "2, the same share of fixes (docs/performance.md); 2 absorbs one slow ping (a search) "
       "without a drop, at the price of a ping period of latency whenever the worker falls "
       "behind.",
       _ge(1)),
    _S("diagnostics_period_sec", 1.0, "float", "Period (s) of /diagnostics.", _gt(0.0)),
    _S("log_throttle_sec", 5.0, "float",
       "Repeated warnings of one kind are logged at most once per this many seconds.",
       _ge(0.0)),
)
del _S

#: The parameters fix_node applies while it runs (``ros2 param set``, validated as at
#: start-up): matching on / off, the noise model, the gates and thresholds of the estimator
#: and the pipeline, the ping age limit and the log throttle.  The rest (map, frames, mounts,
#: topics, QoS, search and refinement sizes) are read-only.
RUNTIME = frozenset({
    "enabled", "range_cv", "range_sigma_min", "intensity_min", "dvl_sigma", "require_dvl",
    "dvl_max_age", "min_beams", "noise_model", "map_sigma", "search_sigmas",
    "min_prior_sigma", "max_prior_sigma", "default_prior_sigma",
    "skip_if_predicted_sigma_above", "max_horizontal_sigma", "outlier_sigma",
    "ambiguity_loglik", "fit_alpha", "max_ping_age_sec", "log_throttle_sec"})
PARAMS = tuple(replace(s, runtime=s.name in RUNTIME) for s in PARAMS)

PARAM_NAMES: tuple[str, ...] = tuple(p.name for p in PARAMS)

#: ekf_node's output topic by default (ekf_node's ``odom_topic``): fix_node's ``prior_topic``
#: (or, in the older form, ``ins_topic``) pointed at it closes the loop (the filter's
#: posterior is the fixes' prior).
EKF_ODOM_TOPIC = "odometry/filtered"

#: smallest ins_max_extrapolation (s) of a closed loop (two ekf_node periods at 10 Hz)
CLOSED_LOOP_MIN_EXTRAPOLATION = 0.2

#: What a source may declare its LaserScan intensities to be (see ``scan_intensities``).
INTENSITY_KINDS = ("relative_amplitude",)


# ----------------------------------------------------------------------------- value object
class _Methods(ParamsBase):
    """The conversions of :class:`FixNodeParams` (its fields come from :data:`PARAMS`)."""

    def fix_config(self) -> FixConfig:
        """The estimator settings: :class:`bathy_fix.core.estimator.FixConfig`."""
        return FixConfig(
            noise=self.noise_model,
            method=self.estimator_method,
            max_iterations=self.max_iterations,
            search_sigmas=self.search_sigmas,
            search_max_candidates=self.search_max_candidates,
            search_max_step=self.search_max_step,
            search_beams=self.search_beams,
            search_screen=self.search_screen,
            refine_top=self.refine_top,
            polish_radius=self.polish_radius,
            map_sigma=self.map_sigma,
            estimate_range_scale=self.estimate_range_scale,
            outlier_sigma=self.outlier_sigma,
            min_beams=self.min_beams,
            fit_alpha=self.fit_alpha,
            max_horizontal_sigma=self.max_horizontal_sigma,
            ambiguity_loglik=self.ambiguity_loglik,
            max_range=self.max_range,
            threads=self.threads,
        )

    def pipeline_config(self):
        """The per-ping pipeline settings: :class:`bathy_fix.core.pipeline.PipelineConfig`.

        ``scan_intensities`` 'auto' counts as 'ignore' here: a source that declares its
        intensities (a simulator bag) resolves it first (:func:`resolve_scan_intensities`)."""
        from ...core.pipeline import PipelineConfig

        return PipelineConfig(
            sonar_geometry=self.sonar_geometry,
            sonar_depression_deg=self.sonar_depression_deg,
            sonar_mount_xyz=self.sonar_mount_xyz,
            sonar_mount_rpy_deg=self.sonar_mount_rpy_deg,
            dvl_mount_xyz=self.dvl_mount_xyz,
            range_cv=self.range_cv,
            range_sigma_min=self.range_sigma_min,
            range_sigma_from_intensity=self.scan_intensities == "relative_amplitude",
            intensity_min=self.intensity_min,
            dvl_sigma=self.dvl_sigma,
            heading_reference=self.heading_reference,
            attitude_source="imu" if self.imu_topic else "ins",
            prior_source="prior" if self.prior_topic else "ins",
            require_dvl=self.require_dvl,
            dvl_max_age=self.dvl_max_age,
            ins_max_extrapolation=self.ins_max_extrapolation,
            sync_rule=self.sync_rule,
            sync_timeout=self.sync_timeout,
            ins_max_gap=self.ins_max_gap,
            buffer_sec=self.buffer_sec,
            max_future=self.max_future_sec,
            min_prior_sigma=self.min_prior_sigma,
            max_prior_sigma=self.max_prior_sigma,
            default_prior_sigma=self.default_prior_sigma,
            attitude_sigma_default_deg=self.attitude_sigma_default_deg,
            skip_if_predicted_sigma_above=self.skip_if_predicted_sigma_above,
            beam_vectors=self.beam_vectors,
            fix_mode=self.fix_mode,
            window_sec=self.window_sec,
            window_max_drift=self.window_max_drift,
            window_max_pings=self.window_max_pings,
            window_max_rays=self.window_max_rays,
            window_drift_fraction=self.window_drift_fraction,
            window_random_walk=self.window_random_walk,
            window_z_sigma=self.window_z_sigma,
            window_auto_sigma=self.window_auto_sigma,
            fix=self.fix_config(),
        )

    def load_map(self, search_dirs=None):
        """Load :attr:`map_path` (resolved by :func:`resolve_map_path`) as a BathymetryMap.

        Raises MapError naming the path (and the directories tried) when it does not load.
        """
        from ...core.bathymetry import BathymetryMap

        path = resolve_map_path(self.map_path, search_dirs)
        try:
            bmap = BathymetryMap.from_file(path, crs=self.map_crs or None,
                                           depth_positive=self.map_depth_positive)
        except MapError as exc:
            raise MapError(f"map_path {self.map_path!r} ({path}) does not load: {exc}") from exc
        except (OSError, ValueError) as exc:
            raise MapError(f"map_path {self.map_path!r} ({path}) does not load: "
                           f"{type(exc).__name__}: {exc}") from exc
        if not self.map_uncertainty_path:
            return bmap
        return self.with_map_uncertainty(bmap, path, search_dirs)

    def with_map_uncertainty(self, bmap, path, search_dirs=None):
        """``bmap`` (loaded from the file ``path``) with the per-cell uncertainty
        :attr:`map_uncertainty_path` names; ``bmap`` itself when that is empty.

        Raises MapError naming both files when the uncertainty does not load.
        """
        if not self.map_uncertainty_path:
            return bmap
        from ...core.uncertainty import read_uncertainty

        spec = self.map_uncertainty_path
        try:
            if not spec.startswith("band:"):
                spec = str(resolve_map_path(spec, search_dirs))
            u = read_uncertainty(spec, str(path), bmap.x, bmap.y, bmap.crs)
            return bmap.with_uncertainty(u.sigma, u.source)
        except (MapError, OSError, ValueError) as exc:
            raise MapError(f"map_uncertainty_path {self.map_uncertainty_path!r} does not load "
                           f"for map {str(path)!r}: {exc}") from exc


# ----------------------------------------------------------------------------- cross checks
def check_closed_loop(p: Any, where: str = "") -> None:
    """Raise ConfigError when a closed-loop configuration cannot point the beams right.

    Two forms: ``prior_topic`` = the EKF's output (the prior from the filter; the attitude
    and the motion between stamps from ``ins_topic``, the INS), or the older ``ins_topic`` =
    the EKF's output.  In the older form the pose, its covariance *and the attitude* would
    come from the EKF.  The EKF's published attitude is the INS attitude rotated by the
    estimated heading bias, and that bias absorbs everything that turns the dead-reckoned
    track (grid convergence, DVL yaw misalignment), not only the INS heading error: beams
    pointed with it are off by about 2 deg on the demo map, which roughly doubles the fix
    error.  The attitude must then come from the INS itself: ``imu_topic``.

    ekf_node publishes on a grid of INS time (every 0.1 s at its default 10 Hz), each state
    once the INS sample at or after it has arrived, so the newest filtered pose is up to two
    periods older than a ping: ``ins_max_extrapolation`` must cover that
    (:data:`CLOSED_LOOP_MIN_EXTRAPOLATION`) for the pings matched before it arrives
    (``sync_timeout`` 0, or a late filter).
    """
    topic = "prior_topic" if p.prior_topic else "ins_topic"
    if p.ins_max_extrapolation < CLOSED_LOOP_MIN_EXTRAPOLATION:
        raise ConfigError(
            f"{NODE_NAME} parameter 'ins_max_extrapolation' ({p.ins_max_extrapolation} s) must "
            f"be >= {CLOSED_LOOP_MIN_EXTRAPOLATION} s when {topic} "
            f"({getattr(p, topic)!r}) is the EKF's output (closed loop): the filtered pose "
            f"lags a ping by up to two output periods of ekf_node (0.1 s each at 10 Hz){where}")
    if not p.prior_topic and not p.imu_topic:
        raise ConfigError(
            f"{NODE_NAME} parameter 'imu_topic' must be set (e.g. '/ins/imu') when ins_topic "
            f"({p.ins_topic!r}) is the EKF's output (closed loop): the EKF's attitude has its "
            "heading-bias estimate removed, which also absorbs grid convergence and the DVL "
            "misalignment, so the sonar beams need the INS attitude. Or keep ins_topic the "
            f"INS and set prior_topic to the EKF's output instead{where}")


#: sonar_input -> the parameter naming its topic
SONAR_TOPIC_KEYS = {"scan": "scan_topic", "points": "points_topic",
                    "detections": "detections_topic"}


def _n(topic: str) -> str:
    """A topic name as the root namespace resolves it, without its leading '/' (so that
    'odometry/filtered' and '/odometry/filtered' compare equal)."""
    return topic.lstrip("/")


def _input_topics(p: Any) -> dict[str, str]:
    """The topics fix_node subscribes to (as :func:`_n` writes them), keyed by their
    parameter's name."""
    sonar = SONAR_TOPIC_KEYS[p.sonar_input]
    inputs = {sonar: getattr(p, sonar), "dvl_topic": p.dvl_topic, "ins_topic": p.ins_topic}
    for key in ("imu_topic", "prior_topic"):
        if getattr(p, key):
            inputs[key] = getattr(p, key)
    return {k: _n(v) for k, v in inputs.items()}


def _cross_check(p: Any, where: str) -> None:
    def bad(key: str, text: str) -> ConfigError:
        return ConfigError(f"{NODE_NAME} parameter {key!r} {text}{where}")

    if p.min_prior_sigma > p.max_prior_sigma:
        raise bad("min_prior_sigma", f"({p.min_prior_sigma}) must be <= max_prior_sigma "
                                     f"({p.max_prior_sigma})")
    if not p.min_prior_sigma <= p.default_prior_sigma <= p.max_prior_sigma:
        raise bad("default_prior_sigma", f"({p.default_prior_sigma}) must lie in "
                  f"[min_prior_sigma, max_prior_sigma] = [{p.min_prior_sigma}, "
                  f"{p.max_prior_sigma}]")
    if p.publish_predicted_scan and _n(p.predicted_topic) in (_n(p.fix_topic),
                                                              _n(p.scan_topic)):
        raise bad("predicted_topic", f"({p.predicted_topic!r}) must differ from fix_topic and "
                  "scan_topic")
    if p.prior_topic and _n(p.ins_topic) == EKF_ODOM_TOPIC:
        raise bad("ins_topic", f"({p.ins_topic!r}) is the EKF's output while prior_topic "
                  f"({p.prior_topic!r}) gives the prior: ins_topic must then be the INS, "
                  "whose attitude and motion the pings use")
    if EKF_ODOM_TOPIC in (_n(p.ins_topic), _n(p.prior_topic)):  # closed loop, ekf's default
        check_closed_loop(p, where)
    seen: dict[str, str] = {}
    for key, topic in _input_topics(p).items():
        if topic in seen:
            raise bad(key, f"({topic!r}) is the same topic as {seen[topic]}")
        if _n(topic) == _n(p.fix_topic):
            raise bad(key, f"({topic!r}) is the same topic as fix_topic")
        seen[topic] = key


# ----------------------------------------------------------------------------- the table
_YAML_HEAD = """\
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
"""

TABLE = ParamTable(
    NODE_NAME, PARAMS, cross_check=_cross_check, yaml_head=_YAML_HEAD, family=NODES,
    groups={"map_path": "map and frames", "sonar_input": "sonar", "dvl_mount_xyz": "DVL",
            "heading_reference": "INS, attitude and time",
            "search_sigmas": "prior, search and estimator",
            "scan_topic": "topics and output"})

FixNodeParams = TABLE.value_class(
    "FixNodeParams", __name__, _Methods,
    "Validated ``fix_node`` parameters: one attribute per entry of :data:`PARAMS` "
    "(``float3`` as tuples of three floats).  Build with :func:`validate`, "
    ":func:`load_params` or ``FixNodeParams()`` (defaults).")


# ----------------------------------------------------------------------------- module API
#: The table's methods under the names every node's table module has (module docstring):
#: ``defaults()``, ``validate(values, *, ignore_unknown, source)``, ``load_params(path,
#: node_name, overrides, missing_ok)``, ``load_params_yaml(path, node_name)``,
#: ``render_yaml(params, node_name)``.
defaults = TABLE.defaults
validate = TABLE.validate
load_params = TABLE.load
load_params_yaml = TABLE.load_yaml
render_yaml = TABLE.render_yaml


def resolve_scan_intensities(params: FixNodeParams, declared: str | None) -> FixNodeParams:
    """``params`` with ``scan_intensities`` 'auto' made what the source ``declared`` (one of
    :data:`INTENSITY_KINDS`) or 'ignore' (None, or a kind this version does not know);
    explicit settings are kept."""
    if params.scan_intensities != "auto":
        return params
    return replace(params, scan_intensities=declared if declared in INTENSITY_KINDS
                   else "ignore")


# ----------------------------------------------------------------------------- sensor model
def _get(params: Any, key: str, default: Any) -> Any:
    if isinstance(params, Mapping):
        return params.get(key, default)
    return getattr(params, key, default)


def sensor_from_params(params: Any, scan_angles=None):
    """The core :class:`~bathy_fix.core.infomap.SensorModel` of the fix node's parameters.

    Parameters
    ----------
    params : :class:`FixNodeParams`, or any mapping / object with its attribute names;
        missing keys take the paper's defaults (``default_sensor``).  Used:
        ``sonar_geometry`` (cone | plane | vectors: ``beam_vectors``), ``sonar_depression_deg``
        (downward positive),
        ``sonar_mount_xyz``, ``sonar_mount_rpy_deg``, ``dvl_mount_xyz``, ``range_cv``,
        ``range_sigma_min``, ``dvl_sigma``, ``map_sigma``, ``noise_model``,
        ``heading_reference``, ``max_range``, ``min_beams``, ``max_horizontal_sigma``.
    scan_angles : (B,) array, rad, the sonar's LaserScan angles (counter-clockwise, to port
        positive).  The node takes them from each message; before the mission they must be
        given.  Default: the paper's fan (48 beams over 117.5 deg).

    Returns
    -------
    SensorModel, with the beams built as the fix node builds them
    (:mod:`bathy_fix.core.pipeline`): cone -> ``cone_beams(-depression, -angles)``, plane ->
    ``plane_beams(angles)`` tilted only by the mount rotation.
    """
    import numpy as np

    from ...core.frames import cone_beams, plane_beams, rotation_rpy_deg
    from ...core.infomap import SensorModel, default_sensor
    from ...core.sensors import PAPER_DEPRESSION_DEG, paper_scan_angles

    d = default_sensor()
    angles = paper_scan_angles() if scan_angles is None else scan_angles
    angles = np.atleast_1d(np.asarray(angles, dtype=float))
    if angles.ndim != 1 or angles.size < 1 or not np.all(np.isfinite(angles)):
        raise ValueError(f"scan_angles must be a finite 1-D array (rad), got {scan_angles!r}")
    geometry = str(_get(params, "sonar_geometry", "cone"))
    dep = float(_get(params, "sonar_depression_deg", PAPER_DEPRESSION_DEG))
    if geometry == "cone":
        beams = cone_beams(-math.radians(dep), -angles)
    elif geometry == "plane":
        beams = plane_beams(angles)
    elif geometry == "vectors":
        v = np.asarray(_get(params, "beam_vectors", _JANUS), dtype=float).reshape(-1, 3)
        beams = v / np.linalg.norm(v, axis=1, keepdims=True)
    else:
        raise ValueError(f"sonar_geometry must be 'cone', 'plane' or 'vectors', got "
                         f"{geometry!r}")
    return SensorModel(
        beams=beams,
        sonar_mount_xyz=np.asarray(_get(params, "sonar_mount_xyz", (0.0, 0.0, 0.0)), float),
        sonar_mount_rotation=rotation_rpy_deg(_get(params, "sonar_mount_rpy_deg",
                                                   (0.0, 0.0, 0.0))),
        dvl=True,
        dvl_mount_xyz=np.asarray(_get(params, "dvl_mount_xyz", (0.0, 0.0, 0.0)), float),
        range_cv=float(_get(params, "range_cv", d.range_cv)),
        range_sigma_min=float(_get(params, "range_sigma_min", d.range_sigma_min)),
        dvl_sigma=float(_get(params, "dvl_sigma", d.dvl_sigma)),
        map_sigma=float(_get(params, "map_sigma", d.map_sigma)),
        noise=str(_get(params, "noise_model", d.noise)),
        heading_reference=str(_get(params, "heading_reference", d.heading_reference)),
        min_cos_incidence=float(FixConfig().min_cos_incidence),
        max_range=float(_get(params, "max_range", d.max_range)),
        min_rays=int(_get(params, "min_beams", d.min_rays)),
        max_horizontal_sigma=float(_get(params, "max_horizontal_sigma",
                                        d.max_horizontal_sigma)),
    )
