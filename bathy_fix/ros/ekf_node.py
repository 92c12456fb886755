"""``ekf_node``: fuse terrain fixes with INS dead reckoning; publish ``/odometry/filtered``.

A thin rclpy shell around :class:`bathy_fix.core.ekf_runner.EkfRunner` (the same driver the
offline replay uses): parameters (:mod:`bathy_fix.interfaces.params.ekf_node`, documented in
``config/ekf_node.yaml`` and ``docs/parameters.md``), topics, message conversion
(:mod:`bathy_fix.interfaces.messages`: the inputs read and the outputs described as the
replay's are), throttled logging and diagnostics.

Topics (defaults; names are parameters)
---------------------------------------
Subscribed (best effort, depth ``qos_depth``: matches reliable and best-effort publishers):

- ``/ins/odom`` (nav_msgs/Odometry): INS pose in ``map``, twist in ``base_link``.  The first
  message initialises the filter (its pose covariance, floored).  Every message propagates.
- ``/bathy_fix/fix`` (geometry_msgs/PoseWithCovarianceStamped, ``map``): fixes, applied at
  their stamp (late fixes are replayed into the history).
- ``depth_topic`` (PoseWithCovarianceStamped, ``map``; off by default): z and its variance.
  By default (``depth_source: auto``) the vertical position comes from the INS pose z when
  its covariance says it is measured, or from ``depth_topic`` when that is set.
- ``set_pose`` (PoseWithCovarianceStamped, ``map``): re-initialise (robot_localization).

Published:

- ``/odometry/filtered`` (nav_msgs/Odometry, reliable): header.frame_id ``map``,
  child_frame_id ``base_link``; pose covariance 6x6 row-major (x, y, z, rot x, rot y, rot z)
  with the INS attitude covariance and yaw inflated by the heading-bias variance; twist =
  scale-corrected velocity in ``base_link`` with covariance.  At ``frequency`` Hz of INS
  data time (stamps k / frequency), never non-finite.
- ``/bathy_fix/map_to_odom`` (PoseWithCovarianceStamped, ``map``): the pose of the INS
  frame ``odom`` in ``map`` (REP-105), i.e. the transform mapping the INS dead-reckoned pose
  onto the filtered one; same stamps.
- ``/diagnostics`` (diagnostic_msgs/DiagnosticArray) every ``diagnostics_period_sec``: the
  filter's health (:mod:`bathy_fix.core.ekf_integrity`) sets the level -- ``ok`` OK,
  ``degraded`` WARN, ``lost`` ERROR (a lost filter publishes a widened horizontal
  covariance) -- with its reason in the message and key-values ``health``,
  ``health_reason``, ``reinitializations``, ``clock_steps``, ...; a stale INS or a long
  dead reckoning also raise the level as before.

Run: ``ekf_node --ros-args --params-file config/ekf_node.yaml`` (or ``ros2 run bathy_fix
ekf_node ...``).
"""

from __future__ import annotations

import math
import sys
import time
import traceback
from collections import Counter
from typing import Any, Callable

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.ekf_runner import EkfRunner, FilteredState
from ..errors import ConfigError
from ..interfaces.messages import (MessageError, depth_from_pose, fix_from_pose, ins_from_odom,
                                   outgoing, set_pose_from_pose)
from ..interfaces.params import ekf_node as ep
from ..interfaces.params.ekf_node import NODE_NAME, EkfNodeParams
from .convert import to_message
from .parameters import declare_table, help_text
from .run import run_node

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


class EkfNode(Node):
    """The EKF node (see the module docstring).  ``**kwargs`` go to :class:`rclpy.node.Node`
    (tests pass ``context=`` and ``parameter_overrides=``).

    Raises
    ------
    ConfigError
        A parameter is invalid (the message names the key).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.params: EkfNodeParams = declare_table(self, ep.TABLE)
        p = self.params
        self.runner = EkfRunner(p.runner_config())
        self.node_counts: Counter[str] = Counter()
        self._last_log: dict[str, float] = {}
        self._last_ins_wall: float | None = None   # node clock (s) of the last INS message
        self._last_state: FilteredState | None = None

        sub_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=p.qos_depth,
                             reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
        self.odom_pub = self.create_publisher(Odometry, p.odom_topic, 10)
        self.map_to_odom_pub = (self.create_publisher(PoseWithCovarianceStamped,
                                                      p.map_to_odom_topic, 10)
                                if p.map_to_odom_topic else None)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(Odometry, p.ins_topic, self._guard("ins", self._on_ins),
                                 sub_qos)
        self.create_subscription(PoseWithCovarianceStamped, p.fix_topic,
                                 self._guard("fix", self._on_fix), sub_qos)
        if p.depth_topic:
            self.create_subscription(PoseWithCovarianceStamped, p.depth_topic,
                                     self._guard("depth", self._on_depth), sub_qos)
        self.create_subscription(PoseWithCovarianceStamped, p.set_pose_topic,
                                 self._guard("set_pose", self._on_set_pose), sub_qos)
        self.create_timer(p.diagnostics_period_sec, self._guard("diagnostics",
                                                                self.publish_diagnostics))
        self.get_logger().info(
            f"ekf_node: {p.ins_topic} + {p.fix_topic} -> {p.odom_topic} at {p.frequency:g} Hz "
            f"({p.map_frame} -> {p.base_frame_id}), gate {p.fix_gate_sigmas:g} sigma")

    # ---------------------------------------------------------------- helpers

    def _warn(self, kind: str, msg: str, level: str = "warning") -> None:
        """Log at most once per ``log_throttle_sec`` per kind (the counters keep the tally)."""
        now = time.monotonic()
        last = self._last_log.get(kind)
        if last is not None and now - last < self.params.log_throttle_sec:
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
        """Publish one state on odom_topic (and map_to_odom_topic)."""
        p = self.params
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

    def diagnostic_status(self) -> DiagnosticStatus:
        """The node's DiagnosticStatus now (level, message, key/values)."""
        p = self.params
        d = self.runner.diagnostics()
        now = self._now()
        level, msgs = _OK, []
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
        """Publish /diagnostics once."""
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [self.diagnostic_status()]
        self.diag_pub.publish(arr)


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
