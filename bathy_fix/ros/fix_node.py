"""``fix_node``: bathymetric position fixes from sonar pings, DVL altitude and the INS prior.

Thin ROS shell around :class:`bathy_fix.core.pipeline.FixPipeline` (the code replay runs):
parameters (:mod:`bathy_fix.interfaces.params.fix_node`, declared by
:func:`bathy_fix.ros.parameters.declare_table`), message dispatch
(:class:`bathy_fix.interfaces.feed.SensorFeed`, shared with replay), the messages it sends
(:mod:`bathy_fix.interfaces.messages.outgoing`, shared with replay), publishing and logging.

Topics (defaults, relative: ``-r __ns:=/auv1`` moves them; every name is a parameter)
------------------------------------------------------------------------------------
in   sonar/scan (LaserScan), sonar/points (PointCloud2) or sonar/detections
     (marine_acoustic_msgs/SonarDetections, when that package imports), dvl/altitude (Range),
     ins/odom (Odometry, pose in ``map_frame``), optional IMU (Imu), optional prior
     (Odometry on ``prior_topic``, e.g. ekf_node's odometry/filtered): sensor-data QoS
out  bathy_fix/fix (PoseWithCovarianceStamped, frame ``map_frame``, stamp = ping stamp,
     position = ML fix, orientation = INS attitude at the ping, covariance = CRLB in x, y, z
     and the INS attitude covariance in rotation): ok fixes only, never NaN / inf; latched
     (reliable, transient-local, depth 1);
     bathy_fix/predicted_scan (LaserScan, ranges predicted at the fix, the input scan's frame
     and angles; no prediction -> ``range_max + 1`` so that the message stays finite);
     ~/markers (MarkerArray, :mod:`bathy_fix.ros.markers`: the recent estimates and their
     2-sigma CRLB ellipses, coloured by status);
     /diagnostics (DiagnosticArray, global) every ``diagnostics_period_sec``.
QoS overrides (``qos_overrides.<topic>.*``) apply to all of them.

Services, lifecycle, run-time parameters
----------------------------------------
:mod:`bathy_fix.ros.managed`: ``~/enable`` (SetBool), ``~/reset`` (Trigger: empty the
buffers and the ping queue) and ``~/reload_map`` (Trigger: load ``map_path`` again; a map
that does not load is refused and the old one kept; the buffers are cleared), an opt-in
managed lifecycle (``managed: true``), and the table's run-time parameters (applied to the
pipeline's settings at once, its buffers kept).

Threading
---------
The estimator takes ~5-150 ms per ping, so it does not run in an executor callback (its
numba kernels release the GIL, ``nogil``, but the Python between them does not).  The sonar
callback only stamps the message and appends it to a queue of pending pings; one worker
thread (``fix_node_worker``, started by the constructor, joined by ``destroy_node``) takes
them oldest first, holds each while a sample that can change its match is still expected
("Hold" below), converts, matches and publishes (``publish`` is thread-safe).  INS / DVL /
IMU / prior callbacks and the diagnostics timer therefore never wait for a ping to be
matched, and ``main()`` spins a
``SingleThreadedExecutor``.  They wait for the GIL only while the worker runs Python
(docs/performance.md has the measured latencies).
``pending()`` and ``wait_idle()`` tell tests and tools whether the worker has caught up.

Hold: a ping is matched with the sensor state at its own stamp
(:mod:`bathy_fix.core.pipeline`, "Time alignment"), so the worker holds the oldest ping
until :meth:`FixPipeline.ping_waits_for` names no stream (``since`` = the node clock at its
callback; with ``sync_rule`` "expected": no stream whose next sample could still change the
match -- the INS is extrapolated over ``ins_max_extrapolation`` rather than waited for, the
DVL waited for only when its sample for the ping is in transit or the newest is too old),
or until ``sync_timeout`` (node clock: sim time under ``use_sim_time``) after the ping
arrived; then it is matched with what there is, and every stream still missing is counted
(``event.sync_timeout_<stream>``).
The worker waits on a condition that each INS / DVL / IMU / prior sample signals, with the
time left as its timeout: it never polls.  Later pings need later samples, so holding the
oldest holds nothing back that could be matched.

Pings are dropped in two places only, each counted and reported as ``stale_ping`` (status
``skipped``): a ping older than ``max_ping_age_sec`` (not counting its hold) when its turn
comes, and the oldest pending ping when a new one arrives with ``sonar_qos_depth`` pings
already waiting whose hold is over (pings younger than ``sync_timeout`` that still wait for
a sample are not a backlog; a ping the pipeline is ready for is; 1 = keep only the
newest).  The DDS history of the sonar subscription is at least
:data:`MIN_SONAR_DDS_DEPTH` deep, so that no ping is lost unseen while the callback waits for
the GIL.  Diagnostics report the time of each stage (``receive_delay``: stamp to callback,
i.e. publisher lag + DDS + executor; ``queue_wait``: callback to the worker's turn;
``hold``: waiting for the samples after the stamp; ``processing``: the pipeline;
``latency``: stamp to publication of the fix), p50 and p99 of the last 1200 pings.

Errors
------
Start-up: an invalid parameter raises :class:`bathy_fix.errors.ConfigError` naming the key,
a map that does not load raises :class:`bathy_fix.errors.MapError` naming the path; ``main``
prints it and exits with status 2.  Running: bad messages are counted, reported in
diagnostics and logged (throttled per kind, ``log_throttle_sec``); the node keeps running.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import Counter, deque
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
from sensor_msgs.msg import Imu, LaserScan, PointCloud2, Range
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ..core.estimator import error_ellipse
from ..core.pipeline import FixPipeline, PingOutcome
from ..errors import BathyFixError, ConfigError, MapError
from ..interfaces.feed import SensorFeed
from ..interfaces.messages import outgoing, stamp_ns, stamp_or_nan
from ..interfaces.params import fix_node as fp
from ..interfaces.params.fix_node import NODE_NAME, FixNodeParams
from .convert import to_message
from .parameters import help_text
from .managed import ACTIVE, INACTIVE, ManagedNode, latched_qos, qos_options
from .markers import FixMarkers
from .run import run_node

__all__ = ["MIN_SONAR_DDS_DEPTH", "FixNode", "main", "sensor_qos"]

#: Smallest DDS history depth of the sonar subscription (``sonar_qos_depth`` applies to the
#: node's own queue, where every dropped ping is counted).
MIN_SONAR_DDS_DEPTH = 10

_STAGE_WINDOW = 1200  # pings whose stage times the diagnostics percentiles cover


def sensor_qos(depth: int) -> QoSProfile:
    """Sensor-data QoS (best effort, volatile, keep last ``depth``)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def _fmt(v: float, digits: int = 3) -> str:
    return f"{v:.{digits}f}" if math.isfinite(v) else "n/a"


class _NodeFeed(SensorFeed):
    """fix_node's counters, throttled warnings, clock and ping-age gate around the shared
    dispatch of :class:`bathy_fix.interfaces.feed.SensorFeed` (the node's pipeline and
    parameters)."""

    def __init__(self, node: "FixNode") -> None:  # no super().__init__: properties below
        self._node = node
        self._fresh_seen = False  # a ping younger than max_ping_age_sec has come
        self._stale_run = 0       # stale pings since start-up while none was fresh

    @property
    def pipeline(self) -> FixPipeline:
        return self._node.pipeline

    @property
    def params(self) -> FixNodeParams:
        return self._node.params

    def now(self) -> float | None:
        return self._node._now()

    def on_frame_mismatch(self, kind: str, got: str, expected: str) -> None:
        self._node._count(f"{kind}_frame_mismatch")
        self._node._warn(f"frame_{kind}", f"{kind} message in frame {got!r}, expected "
                         f"{expected!r}"
                         f"{' (dropped: strict_frames)' if self.params.strict_frames else ''}")

    #: throttle keys of the drop warnings that differ from their event key
    _WARN_KEYS = {"ins_wrong_frame": "ins_frame"}

    def on_dropped(self, key: str, text: str | None) -> None:
        self._node._count(key)
        if text is not None:
            self._node._warn(self._WARN_KEYS.get(key, key), text)

    def on_refused(self, key: str, text: str) -> None:
        self._node._warn(key, text)

    def ping_gate(self, kind: str, converted: Any) -> PingOutcome | None:
        """Drop a ping older than max_ping_age_sec; warn on invalid beams of a scan."""
        t = converted.t
        now = self.now()
        age_max = self.params.max_ping_age_sec
        held = self._node._held
        if (age_max > 0 and now is not None and math.isfinite(t)
                and now - t - held > age_max):
            self._stale_alarm(now - t, age_max)
            return self.pipeline.reject(t, "stale_ping", f"ping is {now - t:.3f} s old when "
                                        f"its turn came, {held:.3f} s of it held for the "
                                        f"samples after its stamp (max_ping_age_sec "
                                        f"{age_max}, not counting the hold)")
        self._fresh_seen = True
        if kind == "scan":
            # REP-117: NaN / +inf = no detection, -inf = too close: data, counted, not
            # warned about; a finite range outside [range_min, range_max] is the driver's
            # error (or the message's limits'), warned about
            scan = converted
            if scan.n_error + scan.n_no_return:
                self._node._count("beams_no_detection")
            if scan.n_too_close:
                self._node._count("beams_too_close")
            if scan.n_out_of_range:
                self._node._count("beams_invalid")
                self._node._warn("beams_invalid", f"scan at {scan.t:.3f} s: "
                                 f"{scan.n_out_of_range} of {scan.ranges.size} ranges are "
                                 "finite but outside [range_min, range_max] (not used)")
        return None

    #: Stale pings in a row from start-up, none fresh, after which the node says why once.
    STALE_ALARM_PINGS = 5

    def _stale_alarm(self, age: float, age_max: float) -> None:
        """Log once, as an error, when every ping since start-up has been stale, with the
        likely cause: the node's clock and the stamps' are not the same clock."""
        if self._fresh_seen:
            return
        self._stale_run += 1
        if self._stale_run != self.STALE_ALARM_PINGS:
            return
        sim = bool(self._node.get_parameter("use_sim_time").value)
        clock = "sim time (/clock)" if sim else "the wall clock"
        if age > 3600.0 and sim:
            cause = ("/clock is not the clock the pings were stamped with: play the bag with "
                     "its recorded stamps and /clock (sim_node -p publish_clock:=true without "
                     "restamp, or ros2 bag play --clock)")
        elif age > 3600.0:
            cause = ("a recorded bag played with its recorded stamps: start the nodes with "
                     "-p use_sim_time:=true and play it with /clock (sim_node -p "
                     "publish_clock:=true, or ros2 bag play --clock), or restamp it to the "
                     "wall clock (sim_node -p restamp:=true)")
        else:
            cause = ("the pings arrive late or the node falls behind: check the sensor's "
                     "clock and the transport, or raise max_ping_age_sec (0 = no limit)")
        self._node.get_logger().error(
            f"every ping so far ({self._stale_run}) is stale, {age:.3f} s old on {clock} "
            f"(max_ping_age_sec {age_max:g}): no fix will be published. Likely cause: {cause}")


def sonar_detections_type():
    """marine_acoustic_msgs' SonarDetections class; ConfigError when the package is missing
    (``sonar_input: detections`` needs it in the node; replay reads such bags without it)."""
    try:
        from marine_acoustic_msgs.msg import SonarDetections
    except ImportError as exc:
        raise ConfigError(f"{NODE_NAME} parameter 'sonar_input' is 'detections' but the "
                          f"marine_acoustic_msgs package is not importable ({exc}): install "
                          "it, or use sonar_input 'scan' or 'points'") from None
    return SonarDetections


class FixNode(ManagedNode):
    """The fix node, a lifecycle node (:mod:`bathy_fix.ros.managed`: unmanaged by default,
    configured and activated by the constructor).  ``**kwargs`` go to ``rclpy.node.Node``
    (``context=``, ``parameter_overrides=``, ``cli_args=``, ...).

    Parameters
    ----------
    node_name : str, default "fix_node"
    bmap : BathymetryMap, optional; given, it is used instead of loading ``map_path``
        (tests, benchmarks; ``~/reload_map`` loads ``map_path`` all the same)

    Raises
    ------
    ConfigError : an invalid or unknown parameter (the message names the key)
    MapError : the map does not load (the message names the path)
    """

    user_errors = (ConfigError, MapError)

    def __init__(self, node_name: str = NODE_NAME, *, bmap=None, **kwargs: Any) -> None:
        self._given_map = bmap
        self.bmap = None
        self.pipeline: FixPipeline | None = None
        self._worker: threading.Thread | None = None
        self._subs: list[Any] = []
        self._pubs_made: list[Any] = []
        self._diag_timer = None
        self.fix_pub = self.predicted_pub = self.diag_pub = self.markers_pub = None
        self.markers: FixMarkers | None = None
        self._log_last: dict[str, float] = {}
        self._events: Counter[str] = Counter()
        #: messages received per input ("sonar", "ins", "dvl", "imu", "prior"), bad ones
        #: included
        self.received: Counter[str] = Counter()
        #: per-stage times (s) of the last 1200 pings (1 min at 20 Hz): stamp -> callback,
        #: callback -> the worker's turn, hold for the samples after the stamp, pipeline,
        #: stamp -> fix publication
        self._receive_delay: deque[float] = deque(maxlen=_STAGE_WINDOW)
        self._queue_wait: deque[float] = deque(maxlen=_STAGE_WINDOW)
        self._holds: deque[float] = deque(maxlen=_STAGE_WINDOW)
        self._processing: deque[float] = deque(maxlen=_STAGE_WINDOW)
        self._latencies: deque[float] = deque(maxlen=_STAGE_WINDOW)
        self._stats_lock = threading.Lock()
        self._pings_received = 0
        self._fixes_published = 0
        self._last_ping_wall: float | None = None
        self._last_latency = math.nan
        # pings waiting for the worker: (message, kind, monotonic time and node clock time of
        # the callback), and pings replaced in the full queue, whose stale_ping outcome the
        # worker records (the callback never waits for the pipeline's lock)
        self._pending: deque[tuple[Any, str, float, float | None]] = deque()
        self._replaced: deque[Any] = deque()
        self._pending_cv = threading.Condition()
        self._stopping = False
        self._busy = False
        self._holding = False  # the worker holds a ping: sensor samples wake it
        self._held = 0.0       # the hold of the ping being matched (s)
        super().__init__(node_name, fp.TABLE, **kwargs)
        self.create_service(Trigger, "~/reload_map", self._srv_reload_map)
        self.start()

    # ------------------------------------------------------------------ lifecycle
    def _configure(self) -> None:
        """Load the map, make the pipeline, the publishers, the diagnostics timer and the
        worker (module docstring of :mod:`bathy_fix.ros.managed`)."""
        p = self.params
        # the message type of a SonarDetections input (ConfigError without its package)
        self._detections_type = (sonar_detections_type() if p.sonar_input == "detections"
                                 else None)
        self.bmap = self._given_map if self._given_map is not None else p.load_map()
        self.pipeline = FixPipeline(self.bmap, p)
        self._feed = _NodeFeed(self)
        self._warm_up()
        opts = qos_options()
        pub = self._make_publisher
        self.fix_pub = pub(PoseWithCovarianceStamped, p.fix_topic, latched_qos(), opts)
        self.fix_info_pub = pub(DiagnosticArray, p.fix_info_topic, latched_qos(), opts)
        self.predicted_pub = None
        if p.publish_predicted_scan and p.sonar_input == "scan":
            self.predicted_pub = pub(LaserScan, p.predicted_topic, 10, opts)
        self.diag_pub = pub(DiagnosticArray, "/diagnostics", 10, opts)
        self.markers_pub = None
        self.markers = FixMarkers(p.map_frame, p.markers_history)
        if p.markers_topic:
            self.markers_pub = pub(MarkerArray, p.markers_topic, 10, opts)
        self._diag_timer = self.create_timer(p.diagnostics_period_sec, self.publish_diagnostics)
        b = self.bmap.bounds
        sonar = getattr(p, fp.SONAR_TOPIC_KEYS[p.sonar_input])
        self.get_logger().info(
            f"map {self.bmap.source} ({self.bmap.shape[1]} x {self.bmap.shape[0]} nodes, "
            f"x {b[0]:.0f}..{b[2]:.0f}, y {b[1]:.0f}..{b[3]:.0f}, crs "
            f"{self.bmap.crs.to_string() if self.bmap.crs is not None else 'none'}); sonar "
            f"{p.sonar_input} {p.sonar_geometry} on "
            f"{self.resolve_topic_name(sonar)}; fixes on {self.resolve_topic_name(p.fix_topic)}")
        self._stopping = False
        self._worker = threading.Thread(target=self._work, name="fix_node_worker", daemon=True)
        self._worker.start()

    def _make_publisher(self, msg_type: Any, topic: str, qos: Any, opts: Any) -> Any:
        pub = self.create_publisher(msg_type, topic, qos, qos_overriding_options=opts)
        self._pubs_made.append(pub)
        return pub

    def _activate(self) -> None:
        """Subscribe to the sonar, INS, DVL (and IMU, prior): pings flow."""
        p = self.params
        opts = qos_options()
        qos = sensor_qos(p.sensor_qos_depth)
        sonar_qos = sensor_qos(max(p.sonar_qos_depth, MIN_SONAR_DDS_DEPTH))

        def sub(msg_type: Any, topic: str, cb: Any, profile: Any) -> Any:
            s = self.create_subscription(msg_type, topic, cb, profile,
                                         qos_overriding_options=opts)
            self._subs.append(s)
            return s

        if p.sonar_input == "scan":
            self._sonar_sub = sub(LaserScan, p.scan_topic, self._on_scan, sonar_qos)
        elif p.sonar_input == "detections":
            self._sonar_sub = sub(self._detections_type, p.detections_topic,
                                  lambda msg: self._on_sonar(msg, "detections"), sonar_qos)
        else:
            self._sonar_sub = sub(PointCloud2, p.points_topic, self._on_points, sonar_qos)
        self._ins_sub = sub(Odometry, p.ins_topic, self._on_ins, qos)
        self._dvl_sub = sub(Range, p.dvl_topic, self._on_dvl, qos)
        self._imu_sub = sub(Imu, p.imu_topic, self._on_imu, qos) if p.imu_topic else None
        self._prior_sub = (sub(Odometry, p.prior_topic, self._on_prior, qos)
                           if p.prior_topic else None)

    def _deactivate(self) -> None:
        """Unsubscribe; pings still queued are dropped unmatched."""
        for s in self._subs:
            self.destroy_subscription(s)
        self._subs.clear()
        with self._pending_cv:
            self._pending.clear()
            self._replaced.clear()
            self._pending_cv.notify_all()

    def _cleanup(self) -> None:
        """Stop the worker, destroy the publishers and the timer, drop the map."""
        self._stop_worker()
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = None
        for pub in self._pubs_made:
            self.destroy_publisher(pub)
        self._pubs_made.clear()
        self.fix_pub = self.predicted_pub = self.diag_pub = self.markers_pub = None
        self.pipeline = None
        self.bmap = None

    def _apply(self, params: FixNodeParams) -> None:
        """A validated run-time change: the pipeline's settings now, its buffers kept."""
        self.pipeline.config = params.pipeline_config()

    def _idle_swap(self, pipeline: FixPipeline, bmap: Any = None) -> None:
        """Drop the queued pings, wait for the ping in progress, then put ``pipeline`` (and
        ``bmap``) in place: no ping is matched half with the old one."""
        with self._pending_cv:
            self._pending.clear()
            self._replaced.clear()
            self._pending_cv.wait_for(lambda: not self._busy, timeout=10.0)
            if bmap is not None:
                self.bmap = bmap
            self.pipeline = pipeline
        if self.markers is not None:
            cleared = self.markers.clear()
            if self.markers_pub is not None:
                self.markers_pub.publish(cleared)

    def _reset(self) -> str:
        """``~/reset``: empty the INS / IMU / DVL / prior buffers and the ping queue."""
        self._idle_swap(FixPipeline(self.bmap, self.params))
        return "buffers and ping queue cleared"

    def _srv_reload_map(self, request: Trigger.Request, response: Trigger.Response):
        """``~/reload_map``: load ``map_path`` again; a map that does not load is refused and
        the old one kept.  Configured nodes only."""
        why = self.refusal("reload_map", (INACTIVE, ACTIVE))
        if why is not None:
            response.success, response.message = False, why
            return response
        try:
            bmap = self.params.load_map()
            pipeline = FixPipeline(bmap, self.params)
        except (MapError, ConfigError, ValueError) as exc:
            response.success = False
            response.message = f"map not reloaded, the old one is kept: {exc}"
            self.get_logger().error(response.message)
            return response
        self._idle_swap(pipeline, bmap)
        b = bmap.bounds
        response.success = True
        response.message = (f"map {bmap.source} loaded ({bmap.shape[1]} x {bmap.shape[0]} "
                            f"nodes, x {b[0]:.0f}..{b[2]:.0f}, y {b[1]:.0f}..{b[3]:.0f}); "
                            "buffers cleared")
        self.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------------ parameters
    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) every kernel a ping uses now, not on the first
        ping: ray casts, then one synthetic ping through a throwaway pipeline (search and
        refinement; this node's counters are not touched).  Never fails start-up."""
        x0, y0, x1, y1 = self.bmap.bounds
        o = np.array([[0.5 * (x0 + x1), 0.5 * (y0 + y1), 1e4]])
        d = np.array([[0.0, 0.0, -1.0]])
        try:
            hit = self.bmap.raycast(o, d, max_range=2e4)
            self.bmap.raycast_unchecked(np.repeat(o, 64, 0), np.repeat(d, 64, 0), 2e4)
        except (ValueError, AttributeError):
            return
        z = o[0, 2] - float(hit.t[0])
        if not math.isfinite(z):
            return  # no data at the map centre: the first ping pays for the rest
        p = self.params
        alt = 20.0
        pos = np.array([o[0, 0], o[0, 1], z + alt])
        q = np.array([0.0, 0.0, 0.0, 1.0])
        cov6 = np.diag([100.0, 100.0, 1.0, 1e-4, 1e-4, 1e-4])  # 10 m: a search
        angles = np.radians(np.linspace(-60.0, 60.0, 49))
        ranges = np.full(angles.size, alt / math.sin(math.radians(max(p.sonar_depression_deg,
                                                                          5.0))))
        try:
            pipe = FixPipeline(self.bmap, p)
            for t in (0.9, 1.0, 1.1):
                pipe.add_ins(t, pos, q, cov6)
                pipe.add_imu(t, q)
                pipe.add_prior(t, pos, cov6)
            pipe.add_dvl(1.0, alt)
            pipe.process_scan(1.0, ranges, angles)
        except Exception:  # noqa: BLE001 - a warm-up must never stop start-up
            pass

    # ------------------------------------------------------------------ helpers
    def _now(self) -> float | None:
        ns = self.get_clock().now().nanoseconds
        return ns * 1e-9 if ns > 0 else None  # sim time before the first /clock: no check

    def _since(self, mono: float, clock: float | None) -> float:
        """Seconds since the moment (monotonic ``mono``, node clock ``clock``): on the node
        clock (sim time under use_sim_time) when it ran then and runs now, else monotonic."""
        now = self._now()
        if clock is not None and now is not None:
            return now - clock
        return time.monotonic() - mono

    def _warn(self, key: str, text: str) -> None:
        """Log a warning, at most once per ``log_throttle_sec`` per kind ``key``."""
        now = time.monotonic()
        last = self._log_last.get(key)
        throttle = self.params.log_throttle_sec if self.params is not None else 5.0
        if last is None or now - last >= throttle:
            self._log_last[key] = now
            self.get_logger().warning(text)

    def _count(self, key: str) -> None:
        with self._stats_lock:
            self._events[key] += 1

    # ------------------------------------------------------------------ sensor callbacks
    def _on_sensor(self, kind: str, feed: Any, msg: Any) -> None:
        """Feed one INS / DVL / IMU / prior message; errors counted and logged; then wake a
        worker that holds a ping for the samples after its stamp."""
        self.received[kind] += 1
        try:
            feed(msg)
        except (BathyFixError, ValueError) as exc:
            self._count(f"{kind}_bad_message")
            self._warn(f"{kind}_bad_message", f"bad {kind.upper()} message: {exc}")
        except Exception as exc:  # keep running; a bug must not stop the vehicle's node
            self._count(f"{kind}_internal_error")
            self._warn(f"{kind}_internal_error",
                       f"{kind.upper()} callback failed: {type(exc).__name__}: {exc}")
        if self._holding:  # read without the lock: the worker sets it before it checks
            with self._pending_cv:
                self._pending_cv.notify_all()

    def _on_ins(self, msg: Odometry) -> None:
        self._on_sensor("ins", self._feed.ins, msg)

    def _on_dvl(self, msg: Range) -> None:
        self._on_sensor("dvl", self._feed.dvl, msg)

    def _on_imu(self, msg: Imu) -> None:
        self._on_sensor("imu", self._feed.imu, msg)

    def _on_prior(self, msg: Odometry) -> None:
        self._on_sensor("prior", self._feed.prior, msg)

    # ------------------------------------------------------------------ sonar callbacks
    def _on_scan(self, msg: LaserScan) -> None:
        self._on_sonar(msg, "scan")

    def _on_points(self, msg: PointCloud2) -> None:
        self._on_sonar(msg, "points")

    def _on_sonar(self, msg: Any, kind: str) -> None:
        """Queue the ping for the worker; never blocks on the estimator.  Disabled
        (``enabled`` false, ``~/enable``): counted as 'ping_disabled' and dropped."""
        self.received["sonar"] += 1
        if not self.params.enabled:
            self._count("ping_disabled")
            return
        try:
            now = self._now()
            t = stamp_or_nan(msg)
            with self._stats_lock:
                self._pings_received += 1
                # a ping arrived (whatever the worker is doing): the diagnostics' staleness
                self._last_ping_wall = time.monotonic()
                if now is not None and math.isfinite(t):
                    self._receive_delay.append(now - t)
            full = False
            with self._pending_cv:
                self._pending.append((msg, kind, time.monotonic(), now))
                if self._due() > self.params.sonar_qos_depth:
                    self._replaced.append(self._pending.popleft()[0])
                    full = True
                self._pending_cv.notify_all()
            if full:
                self._count("ping_queue_full")
        except Exception as exc:
            self._count("sonar_internal_error")
            self._warn("sonar_internal_error",
                       f"sonar callback failed: {type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ worker
    def _due(self) -> int:
        """Pending pings whose hold is over: sync_timeout has passed since they arrived, or
        the pipeline needs nothing more for them (the oldest ones; a clock that went back
        ends every hold); hold _pending_cv."""
        timeout = self.params.sync_timeout
        pipe = self.pipeline
        now = self._now()
        n = 0
        for msg, _, mono, clock in self._pending:
            if (0.0 <= self._since(mono, clock) < timeout and pipe is not None
                    and not pipe.ping_ready(stamp_or_nan(msg), now, clock)):
                break
            n += 1
        return n

    def _hold(self, msg: Any, mono: float, clock: float | None) -> float:
        """Hold a ping until the pipeline has the samples after its stamp or sync_timeout has
        passed since it arrived (module docstring, "Hold"); the time held (s)."""
        timeout = self.params.sync_timeout
        t = stamp_or_nan(msg)
        if timeout <= 0 or not math.isfinite(t):
            return 0.0
        start = (time.monotonic(), self._now())
        waits: tuple[str, ...] = ()
        with self._pending_cv:
            self._holding = True
            try:
                while not self._stopping:
                    waits = self.pipeline.ping_waits_for(t, self._now(), since=clock)
                    elapsed = self._since(mono, clock)
                    left = timeout - elapsed
                    if not waits or left <= 0 or elapsed < 0:  # < 0: the clock went back
                        break
                    self._pending_cv.wait(left)  # a sensor sample, a new ping or the timeout
            finally:
                self._holding = False
        for name in waits:
            self._count(f"sync_timeout_{name}")
        return max(self._since(*start), 0.0)

    def _work(self) -> None:
        """Worker thread: match pending pings oldest first until destroy_node()."""
        depth = self.params.sonar_qos_depth
        while True:
            with self._pending_cv:
                while not (self._pending or self._replaced or self._stopping):
                    self._pending_cv.wait()
                if self._stopping:
                    return
                replaced = list(self._replaced)
                self._replaced.clear()
                job = self._pending.popleft() if self._pending else None
                self._busy = True
            try:
                for old in replaced:
                    self._report(self.pipeline.reject(
                        stamp_or_nan(old), "stale_ping", f"replaced by a newer ping: {depth} "
                        f"ping(s) were waiting (sonar_qos_depth)"))
                if job is not None:
                    msg, kind, mono, clock = job
                    with self._stats_lock:
                        self._queue_wait.append(time.monotonic() - mono)
                    self._held = self._hold(msg, mono, clock)
                    with self._stats_lock:
                        self._holds.append(self._held)
                    self._publish(self._feed.sonar(msg, kind), msg)
            except Exception as exc:  # a bug, or the context shut down under us: keep going
                try:
                    self._count("sonar_internal_error")
                    if not self._stopping:
                        self._warn("sonar_internal_error",
                                   f"ping processing failed: {type(exc).__name__}: {exc}")
                except Exception:  # noqa: BLE001 - logging during shutdown; the thread lives on
                    pass
            finally:
                with self._pending_cv:
                    self._busy = False
                    self._pending_cv.notify_all()

    def _outstanding(self) -> int:
        """Pings queued, replaced but not yet reported, or in progress; hold _pending_cv."""
        return len(self._pending) + len(self._replaced) + int(self._busy)

    def pending(self) -> int:
        """Pings received and not yet finished by the worker (queued + in progress)."""
        with self._pending_cv:
            return self._outstanding()

    def wait_idle(self, timeout_sec: float) -> bool:
        """Block until the worker has finished every ping received so far (True), or
        ``timeout_sec`` passes (False).  For tests and benchmarks."""
        deadline = time.monotonic() + timeout_sec
        with self._pending_cv:
            while self._outstanding():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._pending_cv.wait(left)
            return True

    def _stop_worker(self) -> None:
        """Stop the worker (after the ping in progress, unmatched pings are abandoned)."""
        worker = self._worker
        if worker is not None:
            with self._pending_cv:
                self._stopping = True
                self._pending_cv.notify_all()
            if worker is not threading.current_thread():
                worker.join(timeout=5.0)
        self._worker = None

    # ------------------------------------------------------------------ output
    def _report(self, out: PingOutcome) -> None:
        if out.status != "ok":
            self._warn(f"ping_{out.reason}", f"ping at {out.stamp:.3f} s: {out.status} "
                       f"({out.reason}): {out.message}")

    def _publish(self, out: PingOutcome, msg: Any) -> None:
        self._report(out)
        if self.lifecycle_state != ACTIVE:  # deactivated while the ping was matched
            return
        if out.fix is not None:
            with self._stats_lock:
                self._processing.append(out.latency)
        if out.ok:
            fix = outgoing.fix(out, stamp_ns(msg.header.stamp), self.params.map_frame)
            if fix is None:
                self._count("fix_non_finite")
                self._warn("fix_non_finite", f"fix at {out.stamp:.3f} s is not finite: not "
                           "published")
            else:
                self.fix_pub.publish(to_message(fix))
                self.fix_info_pub.publish(to_message(outgoing.fix_info(
                    out, stamp_ns(msg.header.stamp), self.params.map_frame)))
                now = self._now()
                with self._stats_lock:
                    self._fixes_published += 1
                    if now is not None:
                        self._last_latency = now - out.stamp
                        self._latencies.append(self._last_latency)
        if (self.predicted_pub is not None and out.fix is not None
                and out.predicted_ranges is not None and isinstance(msg, LaserScan)):
            self.predicted_pub.publish(to_message(
                outgoing.predicted_scan(out, msg, self.params.max_range)))
        if out.fix is not None:
            self._publish_markers(out, msg)

    def _publish_markers(self, out: PingOutcome, msg: Any) -> None:
        """Add the ping's estimate to the RViz markers and publish them (markers_topic)."""
        if self.markers_pub is None or self.markers is None:
            return
        f = out.fix
        new = self.markers.add(stamp_ns(msg.header.stamp), f.position, f.covariance,
                               out.status)
        if new is not None:
            self.markers_pub.publish(new)

    # ------------------------------------------------------------------ diagnostics
    def diagnostics_status(self) -> DiagnosticStatus:
        """The node's DiagnosticStatus now (what publish_diagnostics sends)."""
        st = DiagnosticStatus()
        st.name = f"{self.get_name()}: bathymetric fix"
        st.hardware_id = str(self.bmap.source)
        c = self.pipeline.counters()
        last = self.pipeline.last_outcome
        with self._stats_lock:
            received, published = self._pings_received, self._fixes_published
            events = dict(self._events)
            stages = {"receive_delay": list(self._receive_delay),
                      "queue_wait": list(self._queue_wait), "hold": list(self._holds),
                      "processing": list(self._processing), "latency": list(self._latencies)}
            last_wall = self._last_ping_wall
            last_latency = self._last_latency
        stale = last_wall is None or (time.monotonic() - last_wall
                                      > 5.0 * self.params.diagnostics_period_sec + 1.0)
        if self.lifecycle_state != ACTIVE:
            st.level = DiagnosticStatus.STALE
            st.message = f"{self.lifecycle_state} (lifecycle): not subscribed"
        elif not self.params.enabled:
            st.level = DiagnosticStatus.WARN
            st.message = "disabled (enabled false, ~/enable): pings are not matched"
        elif last is None:
            st.level, st.message = DiagnosticStatus.STALE, "no sonar ping yet"
        elif stale:
            st.level = DiagnosticStatus.STALE
            st.message = f"no sonar ping for {time.monotonic() - last_wall:.1f} s"
        elif last.ok:
            st.level, st.message = DiagnosticStatus.OK, f"ok: {last.message}"
        else:
            st.level = DiagnosticStatus.WARN
            st.message = f"{last.status} ({last.reason}): {last.message}"
        kv: list[tuple[str, str]] = [
            ("pings_received", str(received)), ("pings_pending", str(self.pending())),
            ("fixes_published", str(published)),
            ("enabled", str(self.params.enabled).lower()),
            ("lifecycle_state", self.lifecycle_state),
        ]
        if last is not None:
            kv += [("last_status", last.status), ("last_reason", last.reason),
                   ("last_stamp", _fmt(last.stamp, 6)),
                   ("beams", str(last.n_beams)), ("beams_valid", str(last.n_valid)),
                   ("processing_ms", _fmt(1e3 * last.latency, 1))]
            f = last.fix
            if f is not None:
                used = np.asarray(f.used, bool)
                res = np.asarray(f.residuals, float)
                rms = (float(np.sqrt(np.mean(res[used] ** 2)))
                       if used.size == res.size and np.any(used) else math.nan)
                sig = np.sqrt(np.maximum(np.diag(f.covariance), 0.0))
                try:
                    major, minor, angle = error_ellipse(f.covariance[:2, :2])
                except (ValueError, np.linalg.LinAlgError):
                    major = minor = angle = math.nan
                kv += [("beams_used", str(f.n_used)), ("residual_rms", _fmt(rms)),
                       ("iterations", str(f.iterations)),
                       ("crlb_sigma_x", _fmt(float(sig[0]))),
                       ("crlb_sigma_y", _fmt(float(sig[1]))),
                       ("crlb_sigma_z", _fmt(float(sig[2]))),
                       ("crlb_major", _fmt(major)), ("crlb_minor", _fmt(minor)),
                       ("crlb_angle_deg", _fmt(math.degrees(angle), 1)
                        if math.isfinite(angle) else "n/a")]
        kv.append(("latency_ms", _fmt(1e3 * last_latency, 1)))
        for stage, values in stages.items():
            if values:
                a = 1e3 * np.asarray(values)
                kv += [(f"{stage}_p50_ms", _fmt(float(np.percentile(a, 50)), 1)),
                       (f"{stage}_p99_ms", _fmt(float(np.percentile(a, 99)), 1))]
        for k, v in sorted(c["statuses"].items()):
            kv.append((f"status.{k}", str(v)))
        for k, v in sorted(c["outcomes"].items()):
            kv.append((f"count.{k}", str(v)))
        for k, v in sorted(c["inputs"].items()):
            kv.append((f"input.{k}", str(v)))
        for k, v in sorted(events.items()):
            kv.append((f"event.{k}", str(v)))
        st.values = [KeyValue(key=k, value=v) for k, v in kv]
        return st

    def publish_diagnostics(self) -> None:
        try:
            arr = DiagnosticArray()
            arr.header.stamp = self.get_clock().now().to_msg()
            arr.status = [self.diagnostics_status()]
            self.diag_pub.publish(arr)
        except Exception as exc:
            self._warn("diagnostics_error", f"diagnostics failed: {type(exc).__name__}: {exc}")


#: The first line of ``--help``.
_SUMMARY = ("bathymetric position fixes from sonar pings, DVL altitude and the INS prior; "
            "publishes /bathy_fix/fix.")


def main(args: list[str] | None = None) -> int:
    """Console script ``fix_node``: build the node, spin an executor, exit cleanly.

    Returns 0 on Ctrl-C / external shutdown (also while the map loads), 2 when a parameter
    is invalid or the map does not load.
    """
    return run_node("fix_node", FixNode, (ConfigError, MapError), args,
                    help_text=lambda: help_text(fp.TABLE, _SUMMARY), kernels=True)


if __name__ == "__main__":
    sys.exit(main())
