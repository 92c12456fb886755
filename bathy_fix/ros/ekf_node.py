"""``ekf_node``: fuse terrain fixes with INS dead reckoning; publish ``/odometry/filtered``.

A thin rclpy shell around :class:`bathy_fix.core.ekf_runner.EkfRunner` (the same driver the
offline replay uses): parameters (:mod:`bathy_fix.interfaces.params.ekf_node`, documented in
``config/ekf_node.yaml`` and ``docs/parameters.md``), topics, message conversion
(:mod:`bathy_fix.interfaces.messages`: the inputs read and the outputs described as the
replay's are), throttled logging and diagnostics.

Topics (defaults, relative: ``-r __ns:=/auv1`` moves them; names are parameters)
---------------------------------------------------------------------------------
Subscribed (best effort, depth ``qos_depth``: matches reliable and best-effort publishers):

- ``ins/odom`` (nav_msgs/Odometry): INS pose in ``map``, twist in ``base_link``.  The first
  message initialises the filter (its pose covariance, floored).  Every message propagates.
- ``bathy_fix/fix`` (geometry_msgs/PoseWithCovarianceStamped, ``map``): fixes, applied at
  their stamp (late fixes are replayed into the history).
- ``depth_topic`` (PoseWithCovarianceStamped, ``map``; off by default): z and its variance.
  By default (``depth_source: auto``) the vertical position comes from the INS pose z when
  its covariance says it is measured, or from ``depth_topic`` when that is set.
- ``set_pose`` (PoseWithCovarianceStamped, ``map``): re-initialise (robot_localization).

Published:

- ``odometry/filtered`` (nav_msgs/Odometry, reliable): header.frame_id ``map``,
  child_frame_id ``base_link``; pose covariance 6x6 row-major (x, y, z, rot x, rot y, rot z)
  with the INS attitude covariance and yaw inflated by the heading-bias variance; twist =
  scale-corrected velocity in ``base_link`` with covariance.  At ``frequency`` Hz of INS
  data time (stamps k / frequency), never non-finite.
- ``bathy_fix/map_to_odom`` (PoseWithCovarianceStamped, ``map``): the pose of the INS
  frame ``odom`` in ``map`` (REP-105), i.e. the transform mapping the INS dead-reckoned pose
  onto the filtered one; same stamps.
- ``/diagnostics`` (diagnostic_msgs/DiagnosticArray) every ``diagnostics_period_sec``: the
  filter's health (:mod:`bathy_fix.core.ekf_integrity`) sets the level -- ``ok`` OK,
  ``degraded`` WARN, ``lost`` ERROR (a lost filter publishes a widened horizontal
  covariance) -- with its reason in the message and key-values ``health``,
  ``health_reason``, ``reinitializations``, ``clock_steps``, ...; a stale INS or a long
  dead reckoning also raise the level as before.

- ``/tf`` (tf2_msgs/TFMessage, :mod:`bathy_fix.ros.transforms`; ``publish_tf``):
  ``map_frame`` -> ``odom_frame_id`` (the same transform as map_to_odom), or ->
  ``base_frame_id`` (the filtered pose) when ``odom_frame_id`` is '', with every output
  state, stamped ``transform_tolerance`` after it.  Frames carry ``frame_prefix``.
- ``~/health`` (DiagnosticStatus, latched: reliable, transient-local, depth 1): the status
  of /diagnostics, every period and when the health changes.
- ``~/markers`` (MarkerArray, :mod:`bathy_fix.ros.markers`): the track and the current
  2-sigma ellipse, every diagnostics period.

QoS overrides (``qos_overrides.<topic>.*``) apply to every publisher and subscription.
Services ``~/enable`` (SetBool: fuse fixes and depth or not; the INS still propagates) and
``~/reset`` (Trigger: the filter back to its initial state), the opt-in managed lifecycle and
the run-time parameters (the gates and noise applied at once, the state kept) are
:mod:`bathy_fix.ros.managed`'s.

Run: ``ekf_node --ros-args --params-file config/ekf_node.yaml`` (or ``ros2 run bathy_fix
ekf_node ...``).
"""

from __future__ import annotations

import math
import sys
import time
import traceback
from collections import Counter, deque
from typing import Any, Callable

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import MarkerArray

from ..core.ekf_runner import EkfRunner, FilteredState
from ..errors import ConfigError
from ..interfaces.messages import (MessageError, depth_from_pose, fix_from_pose, ins_from_odom,
                                   outgoing, set_pose_from_pose)
from ..interfaces.messages.fields import ns_of_sec
from ..interfaces.params import ekf_node as ep
from ..interfaces.params.ekf_node import NODE_NAME, EkfNodeParams
from .convert import to_message
from .parameters import help_text
from .managed import ACTIVE, ManagedNode, latched_qos, qos_options
from .markers import track_markers
from .run import run_node
from .transforms import TF2_MSGS, TF_TOPIC, TFMessage, tf_message, transform_stamped

__all__ = ["EkfNode", "main"]

_OK, _WARN, _ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
#: Diagnostic level of each filter health state.
_HEALTH_LEVEL = {"ok": _OK, "degraded": _WARN, "lost": _ERROR}


def _fmt(v: Any) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return "n/a" if not math.isfinite(v) else f"{v:.6g}"
    return str(v)


def _why(reason: str, msg: Any, map_frame: str) -> str:
    """The sentence of a message refused by :mod:`bathy_fix.interfaces.messages.filter`
    (``reason`` 'frame', 'stamp' or 'implausible'): only what is wrong in it."""
    if reason == "frame":
        return f"frame_id {msg.header.frame_id!r} is not map_frame {map_frame!r}"
    if reason == "stamp":
        return "header.stamp is zero (not set by the sender)"
    if reason == "implausible":
        return ("position or speed beyond any vehicle's (a corrupted message?), stamp "
                f"{msg.header.stamp.sec}.{msg.header.stamp.nanosec:09d}")
    return reason


class EkfNode(ManagedNode):
    """The EKF node, a lifecycle node (:mod:`bathy_fix.ros.managed`: unmanaged by default,
    configured and activated by the constructor; see the module docstring).  ``**kwargs``
    go to :class:`rclpy.node.Node` (tests pass ``context=`` and ``parameter_overrides=``).

    Raises
    ------
    ConfigError
        A parameter is invalid (the message names the key).
    """

    def __init__(self, **kwargs: Any) -> None:
        self.runner: EkfRunner | None = None
        self.node_counts: Counter[str] = Counter()
        self._last_log: dict[str, float] = {}
        self._last_ins_wall: float | None = None   # node clock (s) of the last INS message
        self._last_state: FilteredState | None = None
        self._last_health: str | None = None
        self._track: deque[np.ndarray] = deque(maxlen=2)
        self._subs: list[Any] = []
        self._pubs: list[Any] = []
        self._timer = None
        self.odom_pub = self.map_to_odom_pub = self.diag_pub = None
        self.health_pub = self.markers_pub = self.tf_pub = None
        super().__init__(NODE_NAME, ep.TABLE, **kwargs)
        self.start()

    # ---------------------------------------------------------------- lifecycle

    def _configure(self) -> None:
        """The runner, the publishers and the diagnostics timer."""
        p = self.params
        self.runner = EkfRunner(p.runner_config())
        self._track = deque(maxlen=p.track_length)
        opts = qos_options()

        def pub(msg_type: Any, topic: str, qos: Any) -> Any:
            made = self.create_publisher(msg_type, topic, qos, qos_overriding_options=opts)
            self._pubs.append(made)
            return made

        self.odom_pub = pub(Odometry, p.odom_topic, 10)
        self.map_to_odom_pub = (pub(PoseWithCovarianceStamped, p.map_to_odom_topic, 10)
                                if p.map_to_odom_topic else None)
        self.diag_pub = pub(DiagnosticArray, "/diagnostics", 10)
        self.health_pub = pub(DiagnosticStatus, p.health_topic, latched_qos()) \
            if p.health_topic else None
        self.markers_pub = pub(MarkerArray, p.markers_topic, 1) if p.markers_topic else None
        self.tf_pub = pub(TFMessage, TF_TOPIC, 100) if TF2_MSGS else None
        if p.publish_tf and not TF2_MSGS:
            self.get_logger().warning(
                "publish_tf is true but tf2_msgs is not installed: no /tf (make venv generates "
                f"it); the pose topics {p.odom_topic} and {p.map_to_odom_topic} still carry "
                "the transform")
        self._timer = self.create_timer(p.diagnostics_period_sec,
                                        self._guard("diagnostics", self.publish_diagnostics))
        tf = (f"{p.map_frame} -> {p.odom_frame_id or p.base_frame_id} on {TF_TOPIC}"
              if p.publish_tf and TF2_MSGS else "no /tf")
        self.get_logger().info(
            f"ekf_node: {self.resolve_topic_name(p.ins_topic)} + "
            f"{self.resolve_topic_name(p.fix_topic)} -> {self.resolve_topic_name(p.odom_topic)}"
            f" at {p.frequency:g} Hz ({p.map_frame} -> {p.base_frame_id}; {tf}), gate "
            f"{p.fix_gate_sigmas:g} sigma")

    def _activate(self) -> None:
        """Subscribe to the INS, the fixes, depth and set_pose."""
        p = self.params
        opts = qos_options()
        sub_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=p.qos_depth,
                             reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
        inputs = [(Odometry, p.ins_topic, "ins", self._on_ins),
                  (PoseWithCovarianceStamped, p.fix_topic, "fix", self._on_fix),
                  (PoseWithCovarianceStamped, p.set_pose_topic, "set_pose", self._on_set_pose)]
        if p.depth_topic:
            inputs.append((PoseWithCovarianceStamped, p.depth_topic, "depth", self._on_depth))
        for msg_type, topic, kind, cb in inputs:
            self._subs.append(self.create_subscription(msg_type, topic, self._guard(kind, cb),
                                                       sub_qos, qos_overriding_options=opts))

    def _deactivate(self) -> None:
        for s in self._subs:
            self.destroy_subscription(s)
        self._subs.clear()

    def _cleanup(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        for made in self._pubs:
            self.destroy_publisher(made)
        self._pubs.clear()
        self.odom_pub = self.map_to_odom_pub = self.diag_pub = None
        self.health_pub = self.markers_pub = self.tf_pub = None
        self.runner = None

    def _apply(self, params: EkfNodeParams) -> None:
        """A validated run-time change: the gates and noise now, the filter state kept."""
        self.runner.config = params.runner_config()
        self.runner.ekf.config = self.runner.config.ekf

    def _reset(self) -> str:
        """``~/reset``: the filter back to its initial state (the next INS initialises it)."""
        self.runner = EkfRunner(self.params.runner_config())
        self._last_state = None
        self._last_ins_wall = None
        self._last_health = None
        self._track.clear()
        return "filter reset: it initialises again from the next INS message"

    # ---------------------------------------------------------------- helpers

    def _warn(self, kind: str, msg: str, level: str = "warning") -> None:
        """Log at most once per ``log_throttle_sec`` per kind (the counters keep the tally)."""
        now = time.monotonic()
        last = self._last_log.get(kind)
        throttle = self.params.log_throttle_sec if self.params is not None else 5.0
        if last is not None and now - last < throttle:
            return
        self._last_log[kind] = now
        getattr(self.get_logger(), level)(msg)

    def _guard(self, kind: str, fn: Callable[[Any], None] | Callable[[], None]):
        """Callback wrapper: a malformed message or a bug never stops the node."""
        def cb(*args):
            try:
                fn(*args)
            except MessageError as exc:
                self.node_counts[f"{kind}_malformed"] += 1
                self._warn(f"{kind}_malformed", f"{kind}: malformed message ignored: {exc}")
            except Exception as exc:  # noqa: BLE001 - the callback boundary
                self.node_counts[f"{kind}_error"] += 1
                self._warn(f"{kind}_error", f"{kind}: {type(exc).__name__}: {exc}\n"
                           f"{traceback.format_exc()}", "error")
        return cb

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # ---------------------------------------------------------------- callbacks

    def _on_ins(self, msg: Odometry) -> None:
        p = self.params
        s = ins_from_odom(msg, p.map_frame)
        if isinstance(s, str):
            self.node_counts[f"ins_rejected_{s}"] += 1
            self._warn(f"ins_{s}", f"INS odometry rejected: {_why(s, msg, p.map_frame)}")
            return
        if msg.child_frame_id != p.base_frame_id:
            self.node_counts["ins_child_frame"] += 1
            self._warn("ins_child", f"INS odometry child_frame_id {msg.child_frame_id!r} is not "
                       f"{p.base_frame_id!r}: its twist is used as base_link's")
        self._last_ins_wall = self._now()
        before = self.runner.counts
        states = self.runner.add_ins(s)
        after = self.runner.counts
        for key in ("ins_out_of_order", "ins_invalid", "time_jumps", "ins_gaps",
                    "outputs_skipped"):
            if after.get(key, 0) > before.get(key, 0):
                self._warn(key, f"INS: {key.replace('_', ' ')} (total {after[key]})")
        if after.get("clock_steps", 0) > before.get("clock_steps", 0):
            self.get_logger().warning(f"INS: {self.runner.diagnostics()['last_clock_step']}")
        if not before.get("init_from_ins") and after.get("init_from_ins"):
            self.get_logger().info(
                f"initialised from INS at t={s.t:.3f}: position {np.round(s.position, 2)}, "
                f"sigma {np.round(np.sqrt(np.diag(self.runner.ekf.position_covariance)), 2)}; "
                f"vertical: {self.runner.depth_status()}")
        for st in states:
            self.publish_state(st)

    def _on_fix(self, msg: PoseWithCovarianceStamped) -> None:
        if not self.params.enabled:  # ~/enable false: dead reckoning only
            self.node_counts["fix_disabled"] += 1
            return
        f = fix_from_pose(msg, self.params.map_frame)
        if isinstance(f, str):
            self.node_counts[f"fix_rejected_{f}"] += 1
            self._warn(f"fix_{f}", f"fix rejected: {_why(f, msg, self.params.map_frame)}")
            return
        n_reinit = self.runner.counts.get("reinitializations", 0)
        res = self.runner.add_fix(f)
        if self.runner.counts.get("reinitializations", 0) > n_reinit:
            self.get_logger().warning(self.runner.diagnostics()["last_reinitialization"])
        if not res.accepted:
            extra = (f", Mahalanobis {res.mahalanobis:.1f} (NIS {res.nis:.1f} > "
                     f"{res.threshold:.1f})" if res.reason == "gate" else "")
            self._warn(f"fix_{res.reason}", f"fix at t={f.t:.3f} rejected: {res.reason}{extra}; "
                       f"{self.runner.diagnostics()['fixes_rejected']} rejected so far",
                       "info" if res.reason == "not_initialized" else "warning")

    def _on_depth(self, msg: PoseWithCovarianceStamped) -> None:
        if not self.params.enabled:
            self.node_counts["depth_disabled"] += 1
            return
        d = depth_from_pose(msg, self.params.map_frame, self.params.depth_sigma_default)
        if isinstance(d, str):
            self.node_counts[f"depth_rejected_{d}"] += 1
            self._warn(f"depth_{d}", f"depth rejected ({d})")
            return
        res = self.runner.add_depth(d)
        if not res.accepted:
            self._warn(f"depth_{res.reason}", f"depth at t={d.t:.3f} rejected: {res.reason}")

    def _on_set_pose(self, msg: PoseWithCovarianceStamped) -> None:
        r = set_pose_from_pose(msg, self.params.map_frame)
        if isinstance(r, str):
            self.node_counts[f"set_pose_rejected_{r}"] += 1
            self.get_logger().warning(f"set_pose rejected ({r}): frame_id "
                                      f"{msg.header.frame_id!r}")
            return
        if self.runner.set_pose(r):
            self.get_logger().info(f"set_pose: re-initialised at {np.round(r.position, 2)}, "
                                   f"heading bias "
                                   f"{math.degrees(self.runner.ekf.heading_bias):.3f} deg")
        else:
            self.get_logger().warning("set_pose rejected: position / covariance unusable "
                                      "(or no stamp and no INS yet)")

    # ---------------------------------------------------------------- outputs

    def publish_state(self, st: FilteredState) -> None:
        """Publish one state on odom_topic (and map_to_odom_topic, /tf, the health topic when
        the health changed); nothing unless active."""
        p = self.params
        if self.lifecycle_state != ACTIVE:
            return
        arrays = (st.position, st.orientation, st.pose_covariance, st.velocity_body,
                  st.angular_velocity_body, st.twist_covariance)
        if not all(np.all(np.isfinite(a)) for a in arrays):   # the runner guarantees it
            self.node_counts["output_nonfinite"] += 1
            return
        self.odom_pub.publish(to_message(outgoing.filtered_odometry(st, p.map_frame,
                                                                    p.base_frame_id)))
        self._last_state = st
        if self.map_to_odom_pub is not None:
            m2o = outgoing.map_to_odom(st, p.map_frame)
            if m2o is not None:
                self.map_to_odom_pub.publish(to_message(m2o))
        self._track.append(np.asarray(st.position, dtype=float))
        if p.publish_tf and self.tf_pub is not None:
            self.publish_tf(st)
        if st.health != self._last_health:
            self._last_health = st.health
            self.publish_health()

    def publish_tf(self, st: FilteredState) -> None:
        """map -> odom (the state's map_to_odom) or, without an odom frame, map -> base_link
        (the filtered pose) on /tf, stamped transform_tolerance after the state."""
        p = self.params
        ns = ns_of_sec(st.t + p.transform_tolerance)
        if p.odom_frame_id:
            c = st.map_to_odom
            if c is None:
                self.node_counts["tf_no_map_to_odom"] += 1
                return
            tf = transform_stamped(ns, p.map_frame, p.odom_frame_id, c.translation, c.rotation)
        else:
            tf = transform_stamped(ns, p.map_frame, p.base_frame_id, st.position,
                                   st.orientation)
        if tf is None:
            self.node_counts["tf_nonfinite"] += 1
            return
        self.tf_pub.publish(tf_message([tf]))

    def publish_health(self) -> None:
        """The filter's health (the diagnostics status) on the latched health topic."""
        if self.health_pub is not None:
            self.health_pub.publish(self.diagnostic_status())

    def diagnostic_status(self) -> DiagnosticStatus:
        """The node's DiagnosticStatus now (level, message, key/values)."""
        p = self.params
        d = self.runner.diagnostics()
        now = self._now()
        level, msgs = _OK, []
        if self.lifecycle_state != ACTIVE:
            level = _WARN
            msgs.append(f"{self.lifecycle_state} (lifecycle): not subscribed")
        if not p.enabled:
            level = _WARN
            msgs.append("fusion disabled (enabled false, ~/enable): dead reckoning only")
        if self._last_ins_wall is None:
            level = _WARN
            msgs.append("waiting for INS odometry")
        elif now > 0 and now - self._last_ins_wall > p.ins_timeout_sec:
            level = _ERROR
            msgs.append(f"no INS for {now - self._last_ins_wall:.1f} s")
        if d["initialized"]:
            if d["health"] != "ok":
                level = max(level, _HEALTH_LEVEL[d["health"]])
                msgs.append(f"filter {d['health']}: {d['health_reason']}")
            since = d["time_since_last_accepted_fix"]
            if since is None:
                msgs.append("no fix accepted yet")
            elif since > p.fix_timeout_sec:
                level = max(level, _WARN)
                msgs.append(f"no fix accepted for {since:.0f} s (dead reckoning)")
            if d["consecutive_fix_rejections"] >= p.max_consecutive_rejections:
                level = max(level, _WARN)
                msgs.append(f"{d['consecutive_fix_rejections']} fixes rejected in a row")
        elif self._last_ins_wall is not None:
            level = max(level, _WARN)
            msgs.append("not initialised (INS without a usable pose)")
        values = {
            "enabled": p.enabled,
            "lifecycle_state": self.lifecycle_state,
            "tf": (f"{p.map_frame} -> {p.odom_frame_id or p.base_frame_id}"
                   if p.publish_tf and self.tf_pub is not None
                   else "off" if not p.publish_tf else "tf2_msgs not installed"),
            "initialized": d["initialized"],
            "health": d["health"],
            "health_reason": d["health_reason"],
            "health_window_fixes": d["health_window_n"],
            "health_window_rejected_fraction": d["health_window_rejected_fraction"],
            "health_window_nis_per_dim_median": d["health_window_nis_per_dim_median"],
            "reinitializations": d["reinitializations"],
            "last_reinitialization": d["last_reinitialization"],
            "clock_steps": d["clock_steps"],
            "last_clock_step": d["last_clock_step"],
            **{f"outputs_{h}": n for h, n in d["outputs_by_health"].items()},
            "fixes_accepted": d["fixes_accepted"],
            "fixes_horizontal_only": d["fixes_horizontal_only"],
            "fixes_rejected": d["fixes_rejected"],
            **{f"fixes_rejected_{k}": v for k, v in sorted(d["fix_rejected_by_reason"].items())},
            "last_fix_reason": d["last_fix_reason"],
            "last_fix_nis": d["last_fix_nis"],
            "last_fix_mahalanobis": d["last_fix_mahalanobis"],
            "consecutive_fix_rejections": d["consecutive_fix_rejections"],
            "time_since_last_accepted_fix_sec": d["time_since_last_accepted_fix"],
            "heading_bias_deg": d["heading_bias_deg"],
            "velocity_scale": d["velocity_scale"],
            "depth_status": d["depth_status"],
            "heave_mps": d["heave"],
            "vertical_offset_m": d["vertical_offset"],
            "vertical_offset_sigma_m": d["vertical_offset_sigma"],
            "position_sigma_horizontal_m": d["position_sigma_horizontal"],
            "depth_accepted": d["depth_accepted"],
            "depth_rejected": d["depth_rejected"],
            "filter_time": d["time"],
        }
        values.update({f"count_{k}": v for k, v in sorted(d["counts"].items())})
        values.update({f"node_{k}": v for k, v in sorted(self.node_counts.items()) if v})
        st = DiagnosticStatus()
        st.level = level
        st.name = f"{self.get_name()}: terrain-relative EKF"
        st.hardware_id = "bathy_fix"
        st.message = "; ".join(msgs) if msgs else "ok"
        st.values = [KeyValue(key=k, value=_fmt(v)) for k, v in values.items()]
        return st

    def publish_diagnostics(self) -> None:
        """Publish /diagnostics once (and the health topic, and the track markers when
        active)."""
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        st = self.diagnostic_status()
        arr.status = [st]
        self.diag_pub.publish(arr)
        if self.health_pub is not None:
            self.health_pub.publish(st)
        last = self._last_state
        if self.markers_pub is not None and last is not None and self.lifecycle_state == ACTIVE:
            self.markers_pub.publish(track_markers(
                self.params.map_frame, ns_of_sec(last.t), list(self._track), last.position,
                last.pose_covariance, last.health))


#: The first line of ``--help``.
_SUMMARY = "fuses the bathymetric fixes with INS dead reckoning; publishes /odometry/filtered."


def main(args: list[str] | None = None) -> int:
    """Console script ``ekf_node``: build the node and an executor, spin until Ctrl-C.

    Returns 0 on Ctrl-C / external shutdown, 2 when a parameter is invalid.
    """
    return run_node("ekf_node", EkfNode, (ConfigError,), args, shutdown_timeout=None,
                    help_text=lambda: help_text(ep.TABLE, _SUMMARY))


if __name__ == "__main__":
    sys.exit(main())
