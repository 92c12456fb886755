"""Sensor-message dispatch to a :class:`~bathy_fix.core.pipeline.FixPipeline` (no ROS imports).

The one place that says how ``fix_node``'s inputs are read and fed to the pipeline, used by
the node (:mod:`bathy_fix.ros.fix_node`, live messages) and by offline replay
(:mod:`bathy_fix.replay`, rosbags-deserialized messages): each message is converted with
:mod:`bathy_fix.interfaces.messages`, checked against the frames of the fix node's parameters
(:class:`~bathy_fix.interfaces.params.fix_node.FixNodeParams`) and handed to the pipeline.

=====================  ================================================================
message                what :class:`SensorFeed` does
=====================  ================================================================
nav_msgs/Odometry      dropped unless ``header.frame_id == map_frame``; ``child_frame_id``
                       checked against ``base_frame_id``; ``add_ins`` (``ins_topic``), or
                       ``add_prior`` (``prior_topic``: its pose and covariance only)
sensor_msgs/Range      frame checked against ``dvl_frame_id``; dropped unless the range is
                       valid; ``add_dvl``
sensor_msgs/Imu        frame checked against ``base_frame_id``; dropped without an
                       orientation; ``add_imu``
LaserScan/PointCloud2  malformed: ``reject('bad_message')``; frame checked against
                       ``sonar_frame_id`` (``reject('wrong_frame')`` under strict_frames);
                       :meth:`SensorFeed.ping_gate`; ``process_scan`` / ``process_points``
=====================  ================================================================

A frame-id mismatch is a warning (the message is used) unless ``strict_frames`` (dropped).
What a caller counts or logs it supplies by overriding the hook methods (``on_*``,
``ping_gate``, ``now``); the defaults do nothing.  Conversion errors of INS / DVL / IMU
messages (:class:`~bathy_fix.interfaces.messages.MessageError`, a ValueError) propagate to
the caller.
"""

from __future__ import annotations

from typing import Any

from . import messages as msgs
from .messages import stamp_or_nan

__all__ = ["SensorFeed"]


class SensorFeed:
    """Feeds INS / DVL / IMU / sonar messages to a FixPipeline the way fix_node does.

    Parameters
    ----------
    pipeline : bathy_fix.core.pipeline.FixPipeline
    params : bathy_fix.interfaces.params.fix_node.FixNodeParams
        Frames (``map_frame``, ``base_frame_id``, ``dvl_frame_id``, ``sonar_frame_id``) and
        ``strict_frames``.

    Hooks (override; the defaults do nothing)
    -----------------------------------------
    now() : the clock (s) passed to the pipeline's stamp checks; None = no future check.
    received() : when the message being fed arrived (s, the clock of the pipeline's hold,
        ``ping_waits_for``'s ``now``); default ``now()``.  The DVL's timing is learnt from it.
    on_frame_mismatch(kind, got, expected) : a frame id differs from the expected one
        (``kind`` ``ins_child``, ``dvl``, ``imu`` or ``sonar``).
    on_dropped(key, text) : a message was dropped before the pipeline (``key``
        ``ins_wrong_frame``, ``prior_wrong_frame``, ``dvl_<status>``, ``imu_no_orientation``;
        ``text`` a log sentence or None).
    on_refused(key, text) : the pipeline refused an INS / DVL / IMU sample (``key`` is its
        reason).
    on_ping(converted) : a sonar message is handled (``converted`` None when malformed).
    ping_gate(kind, converted) : a PingOutcome to drop a well-formed ping that passed the
        frame check, else None.
    """

    def __init__(self, pipeline: Any, params: Any) -> None:
        self.pipeline = pipeline
        self.params = params

    # ------------------------------------------------------------------ hooks
    def now(self) -> float | None:
        """Clock for the pipeline's stamp checks (s); None: no check."""
        return None

    def received(self) -> float | None:
        """When the message being fed arrived (s); None: unknown."""
        return self.now()

    def on_frame_mismatch(self, kind: str, got: str, expected: str) -> None:
        """A message's frame id ``got`` is not ``expected``."""

    def on_dropped(self, key: str, text: str | None) -> None:
        """A message was dropped before reaching the pipeline."""

    def on_refused(self, key: str, text: str) -> None:
        """The pipeline refused a sample (``key``: its reason)."""

    def on_ping(self, converted: Any) -> None:
        """A sonar message is being handled (``converted`` None when malformed)."""

    def ping_gate(self, kind: str, converted: Any) -> Any:
        """A PingOutcome to drop this ping (after the frame check), or None to process it."""
        return None

    # ------------------------------------------------------------------ dispatch
    def check_frame(self, kind: str, got: str, expected: str) -> bool:
        """False when the message must be dropped (frame mismatch under strict_frames).

        An empty ``expected`` means no check.
        """
        if not expected or got == expected:
            return True
        self.on_frame_mismatch(kind, got, expected)
        return not self.params.strict_frames

    def _in_map_frame(self, msg: Any, role: str, label: str) -> msgs.OdomArrays | None:
        """An Odometry's arrays, or None (dropped, counted as ``<role>_wrong_frame``) when its
        pose is not in ``map_frame``."""
        od = msgs.odom_to_arrays(msg)
        if od.frame_id != self.params.map_frame:
            self.on_dropped(f"{role}_wrong_frame", f"{label} odometry in frame "
                            f"{od.frame_id!r}, expected map_frame "
                            f"{self.params.map_frame!r}: dropped")
            return None
        return od

    def _refused(self, why: str | None, label: str, t: float) -> None:
        if why is not None:
            self.on_refused(why, f"{label} sample at {t:.3f} s refused: {why}")

    def ins(self, msg: Any) -> msgs.OdomArrays | None:
        """Feed one nav_msgs/Odometry; its arrays, or None when dropped (wrong frame)."""
        od = self._in_map_frame(msg, "ins", "INS")
        if od is None:
            return None
        self.check_frame("ins_child", od.child_frame_id, self.params.base_frame_id)
        self._refused(self.pipeline.add_ins(od.t, od.position, od.orientation,
                                            od.pose_covariance, now=self.now()), "INS", od.t)
        return od

    def prior(self, msg: Any) -> msgs.OdomArrays | None:
        """Feed one nav_msgs/Odometry of ``prior_topic`` (its pose and covariance are the
        prior; its attitude is not used); its arrays, or None when dropped (wrong frame)."""
        od = self._in_map_frame(msg, "prior", "prior")
        if od is not None:
            self._refused(self.pipeline.add_prior(od.t, od.position, od.pose_covariance,
                                                  now=self.now()), "prior", od.t)
        return od

    def dvl(self, msg: Any) -> None:
        """Feed one sensor_msgs/Range (DVL altitude)."""
        rg = msgs.range_to_altitude(msg)
        if not self.check_frame("dvl", rg.frame_id, self.params.dvl_frame_id):
            return
        if rg.status != "ok":
            self.on_dropped(f"dvl_{rg.status}", None)
            return
        self._refused(self.pipeline.add_dvl(rg.t, rg.altitude, now=self.now(),
                                            received=self.received()), "DVL", rg.t)

    def imu(self, msg: Any) -> None:
        """Feed one sensor_msgs/Imu (attitude)."""
        im = msgs.imu_to_quat(msg)
        if not self.check_frame("imu", im.frame_id, self.params.base_frame_id):
            return
        if not im.has_orientation:
            self.on_dropped("imu_no_orientation", "IMU message has no orientation "
                            "(orientation_covariance[0] == -1)")
            return
        self._refused(self.pipeline.add_imu(im.t, im.orientation, im.orientation_covariance,
                                            now=self.now()), "IMU", im.t)

    @staticmethod
    def convert_sonar(msg: Any, kind: str) -> msgs.ScanArrays | msgs.CloudArrays:
        """A sonar message's arrays (``kind`` 'scan', 'points' or 'detections': a
        SonarDetections, as points); raises MessageError."""
        if kind == "scan":
            return msgs.scan_to_arrays(msg)
        if kind == "detections":
            return msgs.detections_to_points(msg)
        return msgs.pointcloud_to_points(msg)

    def sonar(self, msg: Any, kind: str, converted: Any = None) -> Any:
        """PingOutcome of one sonar message (``kind`` 'scan', 'points' or 'detections').

        ``converted``: :meth:`convert_sonar`'s result when the caller has it already.
        """
        if converted is None:
            try:
                converted = self.convert_sonar(msg, kind)
            except msgs.MessageError as exc:
                self.on_ping(None)
                return self.pipeline.reject(stamp_or_nan(msg), "bad_message", str(exc))
        self.on_ping(converted)
        t, frame = converted.t, converted.frame_id
        expected = self.params.sonar_frame_id
        if not self.check_frame("sonar", frame, expected):
            return self.pipeline.reject(t, "wrong_frame", f"sonar frame {frame!r} is not "
                                        f"{expected!r} (strict_frames)")
        out = self.ping_gate(kind, converted)
        if out is not None:
            return out
        if kind == "scan":
            return self.pipeline.process_scan(t, converted.ranges, converted.angles,
                                              now=self.now(),
                                              intensities=converted.intensities)
        return self.pipeline.process_points(t, converted.points, now=self.now())
