"""The ``ekf_node`` parameter table, its value object and conversions to the core's configs.

ROS-free: used by the node (:mod:`bathy_fix.ros.ekf_node` declares exactly these parameters)
and by ``bathy_fix replay`` (which runs the same :class:`~bathy_fix.core.ekf_runner.EkfRunner`
offline), so that one ROS-style YAML file (``config/ekf_node.yaml``) configures both.  The
table type, the file layout and the rules for unknown keys are
:mod:`bathy_fix.interfaces.params.table`'s, the same for every node.

Beyond the module API every table has (:mod:`bathy_fix.interfaces.params`): the value
object's conversions (``ekf_config()``, ``runner_config()``, ``depth_inputs()``).
``float`` parameters must be finite except the gates (``fix_gate_sigmas``,
``confirm_gate_sigmas``, ``depth_gate_sigmas``: ``.inf`` disables a gate).
``config/ekf_node.yaml`` is :func:`render_yaml`'s output and ``docs/parameters.md`` lists the
table (regenerate both with ``python -m bathy_fix.interfaces.params``; tests fail when
either is stale).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

from ...errors import ConfigError
from .table import NODES, ROS_BUILTIN_PARAMS, ParamsBase, ParamSpec, ParamTable
from .table import all_gt as _all_gt
from .table import frame_id as _frame_id
from .table import ge as _ge
from .table import gt as _gt
from .table import topic as _topic
from .table import within as _within

__all__ = [
    "NODE_NAME",
    "PARAMS",
    "RUNTIME",
    "PARAM_NAMES",
    "ROS_BUILTIN_PARAMS",
    "TABLE",
    "EkfNodeParams",
    "ParamSpec",
    "defaults",
    "load_params",
    "load_params_yaml",
    "render_yaml",
    "validate",
]

NODE_NAME = "ekf_node"

_frame = _frame_id(allow_empty=False)


# ----------------------------------------------------------------------------- the table
_S = ParamSpec
PARAMS: tuple[ParamSpec, ...] = (
    # --- topics
    _S("ins_topic", "ins/odom", "str",
       "nav_msgs/Odometry INS input: dead-reckoned pose in map_frame (initialisation, "
       "map -> odom), attitude, twist (velocity) in base_frame_id: the propagation input.",
       _topic()),
    _S("fix_topic", "bathy_fix/fix", "str",
       "geometry_msgs/PoseWithCovarianceStamped fixes in map_frame (position and its 3x3 "
       "covariance are used; orientation ignored).", _topic()),
    _S("depth_topic", "", "str",
       "geometry_msgs/PoseWithCovarianceStamped depth input in map_frame: pose.position.z is "
       "the z of base_link in the depth sensor's datum (m, up; lever arm applied; the filter "
       "estimates that datum's offset from the map's), covariance[14] its variance; '' = "
       "unused.", _topic(allow_empty=True)),
    _S("set_pose_topic", "set_pose", "str",
       "geometry_msgs/PoseWithCovarianceStamped re-initialisation (as robot_localization's "
       "set_pose topic): position, its covariance, and the yaw of the orientation (sets the "
       "heading bias; an all-zero quaternion keeps bias 0). A zero stamp means 'now'.",
       _topic()),
    _S("odom_topic", "odometry/filtered", "str",
       "nav_msgs/Odometry output: pose of base_frame_id in map_frame with 6x6 covariance, "
       "twist in base_frame_id.", _topic()),
    _S("map_to_odom_topic", "bathy_fix/map_to_odom", "str",
       "geometry_msgs/PoseWithCovarianceStamped output: the pose of the INS frame odom in "
       "map_frame, i.e. the transform mapping the INS dead-reckoned pose onto the filtered "
       "pose; '' = not published.", _topic(allow_empty=True)),
    _S("health_topic", "~/health", "str",
       "diagnostic_msgs/DiagnosticStatus output, latched (reliable, transient-local, depth "
       "1): the filter's health as in /diagnostics, published every diagnostics_period_sec "
       "and when the health changes; '' = not published.", _topic(allow_empty=True)),
    _S("markers_topic", "~/markers", "str",
       "visualization_msgs/MarkerArray output for RViz: the filtered track (the last "
       "track_length states) and the current 2-sigma horizontal ellipse, coloured by health "
       "(ok green, degraded yellow, lost red); '' = not published.", _topic(allow_empty=True)),
    _S("track_length", 600, "int",
       "States of the track in markers_topic (one every 1 / frequency s; 600 = 1 min at "
       "10 Hz).", _ge(2)),
    # --- frames
    _S("map_frame", "map", "str",
       "Frame id of the map (ENU, the map's projected CRS). INS, fix, depth and set_pose "
       "messages in another frame are rejected and counted.", _frame),
    _S("base_frame_id", "base_link", "str",
       "child_frame_id of the output; the INS odometry's child_frame_id is checked against "
       "it (warn and count, still used).", _frame),
    _S("odom_frame_id", "odom", "str",
       "The INS frame (REP-105 odom: the dead-reckoned pose is base_link in it). /tf carries "
       "map_frame -> odom_frame_id (the correction of the dead reckoning); '' = the vehicle "
       "has no odom frame: /tf then carries map_frame -> base_frame_id (the filtered pose).",
       _frame_id(allow_empty=True)),
    _S("frame_prefix", "", "str",
       "Prefix of every frame id above (map_frame, odom_frame_id, base_frame_id), as "
       "robot_state_publisher's frame_prefix: with 'auv1/' the node expects and publishes "
       "auv1/map, auv1/odom, auv1/base_link, so several vehicles share one /tf. Node only "
       "(replay uses the frames recorded in the bag).", _frame_id(allow_empty=True)),
    _S("publish_tf", True, "bool",
       "Publish map_frame -> odom_frame_id (or -> base_frame_id) on /tf with every output "
       "state (robot_localization's publish_tf). Needs the tf2_msgs message package "
       "(make venv generates it); without it the node says so and publishes the pose topics "
       "only.", None),
    _S("transform_tolerance", 0.1, "float",
       "The /tf transform is stamped this long (s) after its state, so that lookups at the "
       "current time succeed until the next one arrives (AMCL's and Nav2's "
       "transform_tolerance).", _ge(0.0)),
    # --- output
    _S("frequency", 10.0, "float",
       "Output rate of odom_topic and map_to_odom_topic, Hz (robot_localization's name). "
       "Stamps lie on the grid k / frequency of INS data time. At most 200 Hz, above any "
       "INS rate: each output is a propagation and a message (100,000 Hz saturated a core).",
       _within(0.0, 200.0, lo_open=True)),
    _S("max_output_lag", 1.0, "float",
       "After an INS gap, output grid times older than this (s) before the new sample are "
       "skipped rather than published in a burst.", _ge(0.0)),
    _S("diagnostics_period_sec", 1.0, "float", "Period (s, node clock) of /diagnostics.",
       _gt(0.0)),
    _S("fix_timeout_sec", 60.0, "float",
       "Diagnostics WARN when no fix was accepted for this long (s of data time).", _gt(0.0)),
    _S("ins_timeout_sec", 2.0, "float",
       "Diagnostics ERROR when no INS message arrived for this long (s, node clock).",
       _gt(0.0)),
    _S("max_consecutive_rejections", 5, "int",
       "Diagnostics WARN when this many fixes in a row were rejected (a filter locked out by "
       "its own gate looks like this).", _ge(1)),
    _S("log_throttle_sec", 5.0, "float",
       "Repeated warnings of one kind are logged at most once per this many seconds.",
       _ge(0.0)),
    _S("managed", False, "bool",
       "Start as a managed (lifecycle) node: unconfigured until a lifecycle manager "
       "configures it (parameters checked, publishers made), then activates it "
       "(subscriptions live). false: configure and activate at start-up.", None),
    _S("enabled", True, "bool",
       "Fuse fixes and depth (false: dead reckoning on the INS only; the ~/enable service "
       "sets it too). Reported in diagnostics.", None),
    _S("qos_depth", 50, "int",
       "History depth of the subscriptions (best effort, volatile: matches reliable and "
       "best-effort publishers).", _ge(1)),
    # --- depth
    _S("depth_source", "auto", "str",
       "Where the vertical position comes from: 'ins_pose' = the INS pose z when its variance "
       "(pose covariance[14]) is finite and > 0 (an all-zero covariance means not measured); "
       "'depth_topic' = depth_topic (must be set); 'auto' = depth_topic when set, else the "
       "INS pose z; 'none' = no depth (z from the twist and the fixes).", None,
       ("auto", "ins_pose", "depth_topic", "none")),
    _S("depth_period", 1.0, "float",
       "At most one depth update per this many seconds of data time (0 = every sample). An "
       "INS reports a smoothed depth at 10-50 Hz whose consecutive errors are shared; one "
       "value per correlation time (about 1 s) is the information there is.", _ge(0.0)),
    # --- integrity: re-initialisation, health, clock steps
    _S("reinit_min_fixes", 5, "int",
       "This many consecutive fixes outside the gate that agree with each other (after the "
       "INS-relative motion between their stamps) re-initialise the filter to them; >= 2, so "
       "a single outlier never does.", _ge(2)),
    _S("reinit_max_span", 60.0, "float",
       "Those fixes lie within this many seconds; also the longest a fix in the confirmation "
       "band waits for the next one (s).", _gt(0.0)),
    _S("health_window", 20, "int",
       "Fixes in the health monitor's window (the last ones that reached the gate).", _ge(1)),
    _S("lost_after_rejections", 5, "int",
       "Health 'lost' after this many consecutive fixes outside the gate.", _ge(1)),
    _S("degraded_rejected_fraction", 0.25, "float",
       "Health 'degraded' when more than this fraction of the window's fixes failed the 3-D "
       "gate (outside it, or fused in x, y only).", _within(0.0, 1.0, lo_open=True)),
    _S("degraded_nis_per_dim", 3.0, "float",
       "Health 'degraded' when the window's median NIS per dimension exceeds this (1 is "
       "consistent; 3 means a covariance about 2x too small in sigma).", _gt(0.0)),
    _S("lost_position_sigma", 20.0, "float",
       "While health is 'lost' the published horizontal 1-sigma is at least this (m): the "
       "prior a closed-loop fix_node searches over, widened so that it reaches the vehicle.",
       _gt(0.0)),
    _S("clock_step_min_distance", 2.0, "float",
       "An INS gap longer than input_timeout is a clock step (not propagated) when the held "
       "velocity predicts at least this displacement across it (m) and the INS position "
       "moved less than half of it.", _gt(0.0)),
    # --- initialisation and fallbacks
    _S("init_from_ins_covariance", True, "bool",
       "Initialise the position covariance from the first INS pose covariance (its diagonal "
       "floored at initial_position_sigma^2); false = use initial_position_sigma.", None),
    _S("initial_position_sigma", [5.0, 5.0, 1.0], "float3",
       "Initial position 1-sigma x, y, z (m): used when the INS covariance is not used or "
       "unusable (all zero, non-finite, not PSD), and as the floor of the INS's.",
       _all_gt(0.0)),
    _S("attitude_sigma_default_deg", [0.1, 0.1, 0.5], "float3",
       "Attitude 1-sigma roll, pitch, yaw (deg) when the INS pose covariance has no usable "
       "attitude block; the heading-bias variance is added to yaw.", _all_gt(0.0)),
    _S("velocity_sigma_default", 0.05, "float",
       "Linear velocity 1-sigma (m/s) when the INS twist covariance is unusable.", _gt(0.0)),
    _S("angular_velocity_sigma_default", 0.01, "float",
       "Angular velocity 1-sigma (rad/s) when the INS twist covariance is unusable.",
       _gt(0.0)),
    _S("depth_sigma_default", 0.1, "float",
       "Depth 1-sigma (m) when a depth message's variance (covariance[14]) is unusable.",
       _gt(0.0)),
    # --- the filter (bathy_fix.core.ekf.EkfConfig, same names and units)
    _S("velocity_noise_density", 0.02, "float",
       "Horizontal velocity white-noise density (m/sqrt(s)); per-sample velocity sigma times "
       "sqrt(INS period).", _ge(0.0)),
    _S("vertical_velocity_noise_density", 0.02, "float",
       "Vertical velocity white-noise density (m/sqrt(s)).", _ge(0.0)),
    _S("heading_bias_rw", 2e-5, "float", "Heading-bias random walk (rad/sqrt(s)).", _ge(0.0)),
    _S("velocity_scale_rw", 1e-5, "float", "Velocity scale-error random walk (1/sqrt(s)).",
       _ge(0.0)),
    _S("initial_heading_bias_sigma", 0.02, "float",
       "1-sigma of the INS heading bias at initialisation (rad). With a true-north INS the "
       "bias also absorbs the grid convergence of the map CRS.", _ge(0.0)),
    _S("initial_velocity_scale_sigma", 0.02, "float",
       "1-sigma of the velocity scale error at initialisation.", _ge(0.0)),
    _S("heave_sigma", 0.2, "float",
       "Steady-state 1-sigma of the vertical velocity missing from the INS twist (m/s; "
       "first-order Gauss-Markov, estimated from depth and fixes). A twist computed with a "
       "level attitude while the vehicle follows the relief has none; 0 trusts the twist.",
       _ge(0.0)),
    _S("heave_time_constant", 10.0, "float",
       "Correlation time of that missing heave (s).", _gt(0.0)),
    _S("initial_vertical_offset_sigma", 3.0, "float",
       "Initial 1-sigma of the offset between the depth datum (INS z, depth_topic) and the "
       "map's vertical datum (m): chart datum vs mean sea level, tide, sound speed.",
       _ge(0.0)),
    _S("vertical_offset_rw", 0.005, "float",
       "Random walk of that offset (m/sqrt(s)): covers a 0.5 m semi-diurnal tide.", _ge(0.0)),
    _S("fix_gate_sigmas", 5.0, "float",
       "Gate of fixes in sigmas (robot_localization's *_rejection_threshold); .inf disables "
       "it.", _gt(0.0), allow_inf=True),
    _S("confirm_gate_sigmas", 3.0, "float",
       "Fixes between this gate and fix_gate_sigmas are fused only once the next fix agrees "
       "with them (a single fix far in the prior's tail must not decide the state); .inf or "
       ">= fix_gate_sigmas disables the band.", _gt(0.0), allow_inf=True),
    _S("decouple_fix_vertical", True, "bool",
       "Fuse a fix's x-y and z as two measurements with the block-diagonal bound "
       "diag(C_xy / (1 - w), C_zz / w), which covers the fix covariance C whatever its x-z "
       "cross-covariance (the CRLB's is a linearisation the relief does not honour); false = "
       "the full 3x3.", None),
    _S("fix_vertical_share", 0.1, "float",
       "w of that bound: the share of a fix's information given to z (fixes are needed "
       "vertically only for the depth datum's offset).", _within(0.0, 1.0, True, True)),
    _S("horizontal_gate", True, "bool",
       "When a fix fails the 3-D gate but its x, y pass the 2-D gate, fuse x, y alone (a "
       "vertical disagreement - datum, tide, sound speed - says nothing against them).",
       None),
    _S("depth_gate_sigmas", 5.0, "float", "The same for depth; .inf disables it.", _gt(0.0),
       allow_inf=True),
    _S("gate_mode", "chi2", "str",
       "'chi2': NIS against the chi-square quantile with the tail of an n-sigma 1-D test; "
       "'mahalanobis': sqrt(NIS) > n as robot_localization (stricter in 3-D).", None,
       ("chi2", "mahalanobis")),
    _S("min_fix_variance", 1e-3, "float",
       "Floor of the fix covariance eigenvalues (m^2), applied before the gate: no single-ping "
       "fix of the paper's configuration can beat 3.2 cm (its bound is about 3.4 cm "
       "vertically at 5 m altitude, 14 cm horizontally).", _gt(0.0)),
    _S("max_fix_variance", 1e8, "float", "Ceiling of the fix covariance eigenvalues (m^2).",
       _gt(0.0)),
    _S("min_depth_sigma", 0.01, "float", "Floor of the depth 1-sigma (m).", _gt(0.0)),
    _S("psd_tolerance", 1e-9, "float",
       "A fix covariance with an eigenvalue below -psd_tolerance * largest is non-PSD "
       "(rejected).", _ge(0.0)),
    _S("history_duration", 2.0, "float",
       "Span of the history for delayed fixes (s): older fixes are rejected ('too_old').",
       _ge(0.0)),
    _S("max_extrapolation", 1.0, "float",
       "A measurement stamped later than the last INS sample by more than this (s) is "
       "rejected ('future').", _ge(0.0)),
    _S("max_dt", 0.5, "float", "Longest propagation sub-step (s).", _gt(0.0)),
    _S("time_jump_tolerance", 1.0, "float",
       "An INS stamp older than the previous by more than this (s) is a clock jump (history "
       "reset, state kept); less is out of order (ignored).", _gt(0.0)),
    _S("input_timeout", 1.0, "float", "An INS gap longer than this (s) is counted.", _gt(0.0)),
    _S("max_speed", 20.0, "float", "INS speeds above this (m/s) are ignored as invalid.",
       _gt(0.0)),
)
del _S

#: The parameters ekf_node applies while it runs (``ros2 param set``): fusion on / off, the
#: gates, the process and measurement noise, the diagnostics thresholds and the /tf settings.
RUNTIME = frozenset({
    "enabled", "publish_tf", "transform_tolerance", "fix_timeout_sec", "ins_timeout_sec",
    "max_consecutive_rejections", "log_throttle_sec", "velocity_noise_density",
    "vertical_velocity_noise_density", "heading_bias_rw", "velocity_scale_rw",
    "fix_gate_sigmas", "confirm_gate_sigmas", "depth_gate_sigmas", "min_fix_variance",
    "max_fix_variance"})
PARAMS = tuple(replace(s, runtime=s.name in RUNTIME) for s in PARAMS)

PARAM_NAMES: tuple[str, ...] = tuple(p.name for p in PARAMS)
_EKF_KEYS = ("velocity_noise_density", "vertical_velocity_noise_density", "heading_bias_rw",
             "velocity_scale_rw", "initial_heading_bias_sigma", "initial_velocity_scale_sigma",
             "heave_sigma", "heave_time_constant", "initial_vertical_offset_sigma",
             "vertical_offset_rw", "fix_gate_sigmas", "confirm_gate_sigmas",
             "horizontal_gate", "decouple_fix_vertical", "fix_vertical_share",
             "depth_gate_sigmas", "gate_mode", "min_fix_variance",
             "max_fix_variance", "min_depth_sigma", "psd_tolerance", "history_duration",
             "max_extrapolation", "max_dt", "time_jump_tolerance", "input_timeout",
             "max_speed")
_RUNNER_KEYS = ("depth_period", "reinit_min_fixes", "reinit_max_span", "health_window",
                "lost_after_rejections", "degraded_rejected_fraction", "degraded_nis_per_dim",
                "lost_position_sigma", "clock_step_min_distance")


# ----------------------------------------------------------------------------- value object
class _Methods(ParamsBase):
    """The conversions of :class:`EkfNodeParams` (its fields come from :data:`PARAMS`)."""

    def ekf_config(self):
        """The filter settings: :class:`bathy_fix.core.ekf.EkfConfig`."""
        from ...core.ekf import EkfConfig

        return EkfConfig(**{k: getattr(self, k) for k in _EKF_KEYS})

    def depth_inputs(self) -> tuple[bool, bool]:
        """``(ins_pose, depth_topic)``: which depth sources ``depth_source`` selects."""
        src = self.depth_source
        if src == "auto":
            src = "depth_topic" if self.depth_topic else "ins_pose"
        return src == "ins_pose", src == "depth_topic"

    def runner_config(self):
        """The runner settings: :class:`bathy_fix.core.ekf_runner.RunnerConfig`."""
        from ...core.ekf_runner import RunnerConfig

        ins_depth, depth_messages = self.depth_inputs()
        return RunnerConfig(
            ins_depth=ins_depth,
            depth_messages=depth_messages,
            **{k: getattr(self, k) for k in _RUNNER_KEYS},
            ekf=self.ekf_config(),
            rate=self.frequency,
            max_output_lag=self.max_output_lag,
            init_from_ins_covariance=self.init_from_ins_covariance,
            initial_position_sigma=self.initial_position_sigma,
            default_attitude_sigma=tuple(math.radians(v)
                                         for v in self.attitude_sigma_default_deg),
            default_velocity_sigma=self.velocity_sigma_default,
            default_angular_velocity_sigma=self.angular_velocity_sigma_default,
        )


def _cross_check(p: Any, where: str) -> None:
    def bad(key: str, text: str) -> ConfigError:
        return ConfigError(f"{NODE_NAME} parameter {key!r} {text}{where}")

    if p.max_fix_variance <= p.min_fix_variance:
        raise bad("max_fix_variance", f"({p.max_fix_variance:g}) must exceed "
                                      f"min_fix_variance ({p.min_fix_variance:g})")
    if p.depth_source == "depth_topic" and not p.depth_topic:
        raise bad("depth_source", "is 'depth_topic' but depth_topic is '' (set the topic, or "
                                  "use 'auto' / 'ins_pose')")
    topics = [("ins_topic", p.ins_topic), ("fix_topic", p.fix_topic),
              ("depth_topic", p.depth_topic), ("set_pose_topic", p.set_pose_topic),
              ("odom_topic", p.odom_topic), ("map_to_odom_topic", p.map_to_odom_topic)]
    seen: dict[str, str] = {}
    for key, topic in topics:
        if not topic:
            continue
        norm = topic.lstrip("/")
        if norm in seen:
            raise bad(key, f"({topic!r}) is the same topic as {seen[norm]}")
        seen[norm] = key


# ----------------------------------------------------------------------------- the table
_YAML_HEAD = """\
# ekf_node parameters (bathy_fix: the one table; defaults shown).
# Fuses terrain fixes (/bathy_fix/fix) with INS dead reckoning (/ins/odom) and depth, and
# publishes /odometry/filtered (map -> base_link), /bathy_fix/map_to_odom and /diagnostics.
# Used by `ros2 run bathy_fix ekf_node --ros-args --params-file config/ekf_node.yaml`
# and by `bathy_fix replay` (same EkfRunner offline). Units: m, s, rad unless named.
# Floats need a '.' (YAML 1.1): write 2.0e-5, not 2e-5.
# Regenerate with: python -m bathy_fix.interfaces.params"""

TABLE = ParamTable(
    NODE_NAME, PARAMS, cross_check=_cross_check, yaml_head=_YAML_HEAD, family=NODES,
    groups={"ins_topic": "Topics", "map_frame": "Frames (REP-103 / REP-105)",
            "frequency": "Output and diagnostics",
            "depth_source": "Depth (the vertical position)",
            "reinit_min_fixes": "Integrity: re-initialisation, health, clock steps",
            "init_from_ins_covariance": "Initialisation and fallback covariances",
            "velocity_noise_density":
                "The filter (bathy_fix.core.ekf.EkfConfig: same names and units)"})

EkfNodeParams = TABLE.value_class(
    "EkfNodeParams", __name__, _Methods,
    "Validated ``ekf_node`` parameters: one attribute per entry of :data:`PARAMS` "
    "(``float3`` as tuples).  Build with :func:`validate`, :func:`load_params` or "
    "``EkfNodeParams()`` (defaults).")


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
