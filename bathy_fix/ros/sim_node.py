"""``sim_node``: the stand-in for the vehicle and for ``ros2 bag play``.

Two modes:

* **bag** (``bag_path`` set): plays a rosbag2 (MCAP or sqlite3, read with rosbags and the
  Jazzy typestore through :class:`bathy_fix.bag.reader.BagReader`, truncated bags included)
  at ``rate`` x real time.  Each message is deserialized and copied field by field into its
  rclpy class (:mod:`bathy_fix.ros.convert`).  Header stamps are left as recorded unless
  ``restamp`` is true (every stamp shifted by one offset so that the bag starts now).
* **live** (``bag_path`` empty): simulates a mission with :mod:`bathy_fix.core.sim` (the
  simulator the bags are made with) over ``map_path`` and publishes it as it happens: stamps
  are ``start + t`` with ``start`` the wall clock when playback begins.  The messages are
  those a simulated bag carries (:mod:`bathy_fix.interfaces.messages.simulation`, filled for
  rclpy by :func:`bathy_fix.ros.convert.to_message`).  The mission is simulated once, at
  start-up; playback does no ray casting.

Timing: a player thread paces messages on the wall clock (``time.monotonic``); it only calls
``publish`` (thread-safe in rclpy), so the node is spun by an executor like any other.  With
``publish_clock`` the node publishes ``/clock`` (rosgraph_msgs/Clock) at ``clock_hz`` and
before each message, carrying the time of the stream; nodes started with
``use_sim_time:=true`` then follow the bag or simulation clock (needed when ``rate != 1``
and stamps are not restamped to the wall clock).

Publishers are reliable (compatible with best-effort and reliable subscribers), depth 100.
Playback starts after ``start_delay_sec``, or once ``wait_for_topic`` has a subscriber
(bounded by ``wait_timeout_sec``) so that the first messages are not lost to discovery.
Parameters: :mod:`bathy_fix.interfaces.params.sim_node` (``docs/parameters.md``).

``python -m bathy_fix.ros.sim_node --ros-args -p bag_path:=bags/demo -p rate:=2.0``
``python -m bathy_fix.ros.sim_node --ros-args -p mission:=rough -p ping_rate_hz:=20.0``
"""

from __future__ import annotations

import sys
import threading
import time
from collections import Counter
from typing import Any, Callable, Iterator

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from rosgraph_msgs.msg import Clock

from ..errors import BagError, BathyFixError, ConfigError, MapError
from ..interfaces.params import sim_node as sp
from .convert import ConversionError, rclpy_class, to_message, to_rclpy
from .parameters import declare_table, help_text
from .run import run_node

#: qos_overrides./<topic>.publisher.* parameters are honoured on every publisher
_QOS_OPTIONS = QoSOverridingOptions.with_default_policies()

__all__ = ["SimNode", "main"]


class _Item:
    """One message to publish: stream time (ns) and a function building the rclpy message."""

    __slots__ = ("ns", "topic", "msgtype", "build")

    def __init__(self, ns: int, topic: str, msgtype: str, build: Callable[[int], Any]):
        self.ns, self.topic, self.msgtype, self.build = ns, topic, msgtype, build


def _shift_stamps(msg: Any, offset_ns: int) -> None:
    h = getattr(msg, "header", None)
    if h is None or not hasattr(h, "stamp"):
        return
    ns = int(h.stamp.sec) * 1_000_000_000 + int(h.stamp.nanosec) + offset_ns
    h.stamp.sec, h.stamp.nanosec = divmod(max(ns, 0), 1_000_000_000)


class SimNode(Node):
    """Bag player / live mission publisher (see the module docstring).

    ``**kwargs`` go to ``rclpy.node.Node``.  ``simulation`` (a
    :class:`bathy_fix.core.sim.Simulation`) may be given instead of building one from the
    live-mode parameters (tests).  Raises ConfigError / BagError / MapError at start-up.
    """

    def __init__(self, node_name: str = "sim_node", *, simulation=None, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.params: sp.SimNodeParams = declare_table(self, sp.TABLE)
        #: the parameters by name (what the player reads)
        self.cfg: dict[str, Any] = self.params.to_dict()
        self.published: Counter[str] = Counter()
        self.done = False
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pubs: dict[str, Any] = {}
        self._qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self._clock_pub = (self.create_publisher(Clock, "/clock", QoSProfile(depth=10))
                           if self.cfg["publish_clock"] else None)
        want = [t.strip() for t in str(self.cfg["topics"]).split(",") if t.strip()]
        self._want = set(want) or None
        if self.cfg["bag_path"]:
            self._open_bag()
        else:
            self._open_live(simulation)

    # ------------------------------------------------------------------ set-up
    def _publisher(self, topic: str, msgtype: str):
        pub = self._pubs.get(topic)
        if pub is None:
            # a bag's (and the simulation's) names are absolute: published relative, so that
            # ``-r __ns:=/auv1`` moves them with the rest of the vehicle's stack
            pub = self.create_publisher(rclpy_class(msgtype), topic.lstrip("/"), self._qos,
                                        qos_overriding_options=_QOS_OPTIONS)
            self._pubs[topic] = pub
        return pub

    def _open_bag(self) -> None:
        from ..bag.reader import BagReader

        path = self.cfg["bag_path"]
        reader = BagReader(path)  # BagError names the path
        topics = {}
        for name, t in reader.topics.items():
            if self._want is not None and name not in self._want:
                continue
            try:
                self._publisher(name, t.msgtype)
                topics[name] = t.msgtype
            except ConversionError as exc:
                self.get_logger().warning(f"topic {name} ({t.msgtype}) not played: {exc}")
        missing = sorted((self._want or set()) - set(reader.topics))
        _close(reader)
        if missing:
            raise BagError(f"{path}: topics {missing} are not in the bag (it has "
                           f"{sorted(reader.topics)})")
        if not topics:
            raise BagError(f"{path}: no playable topic (bag topics: {sorted(reader.topics)})")
        self._bag_topics = topics
        self._source = self._bag_items
        self.get_logger().info(f"playing {path}: {len(topics)} topics at {self.cfg['rate']}x"
                               f"{' (restamped)' if self.cfg['restamp'] else ''}")

    def _bag_items(self) -> Iterator[_Item]:
        from ..bag.reader import BagReader

        reader = BagReader(self.cfg["bag_path"])
        try:
            for raw in reader.messages(list(self._bag_topics)):
                def build(offset: int, raw=raw):
                    msg = to_rclpy(BagReader.deserialize(raw.data, raw.msgtype), raw.msgtype)
                    if offset:
                        _shift_stamps(msg, offset)
                    return msg
                yield _Item(raw.log_ns, raw.topic, raw.msgtype, build)
            if reader.truncated:
                self.get_logger().warning(f"bag {self.cfg['bag_path']}: {reader.truncated}")
        finally:
            _close(reader)

    def _open_live(self, simulation) -> None:
        from ..interfaces.messages import simulation as simmsgs

        if simulation is None:
            simulation = self._build_simulation()
        self.simulation = simulation
        topics = {k: v for k, v in simmsgs.SIM_TOPICS.items()
                  if v and (self._want is None or v in self._want)}
        topics.pop("scan" if simulation.config.sonar.points else "points", None)  # one sonar
        if not topics:
            raise ConfigError(f"sim_node parameter 'topics' selects none of the simulated "
                              f"topics {sorted(v for v in simmsgs.SIM_TOPICS.values() if v)}")
        self._live_topics = topics
        self._event_messages = simmsgs.event_messages
        for key, topic in topics.items():
            self._publisher(topic, simmsgs.SIM_TYPES[key])
        self._source = self._live_items
        # The whole mission (ray casts included) is simulated here, at start-up: playback
        # only converts each event to its message (~0.06 ms) ahead of its due time.
        self.get_logger().info(f"live simulation: {simulation!r}, "
                               f"{len(simulation)} messages at {self.cfg['rate']}x")

    def _build_simulation(self):
        from ..core import sim
        from ..core.bathymetry import BathymetryMap
        from ..core.terrain import DEMO_REGIONS
        from ..interfaces.params.fix_node import load_params
        from ..interfaces.params.map_path import resolve_map_path

        c = self.cfg
        path = resolve_map_path(c["map_path"])
        try:
            bmap = BathymetryMap.from_file(path)
        except (MapError, OSError, ValueError) as exc:
            raise MapError(f"sim_node map_path {c['map_path']!r} ({path}) does not load: "
                           f"{exc}") from exc
        sonar = sim.SonarModel(ping_rate=c["ping_rate_hz"])
        dvl = sim.DvlModel()
        if c["fix_params_file"]:
            fp = load_params(c["fix_params_file"])
            sonar = sim.SonarModel(ping_rate=c["ping_rate_hz"], geometry=fp.sonar_geometry,
                                   depression_deg=fp.sonar_depression_deg,
                                   mount_xyz=fp.sonar_mount_xyz,
                                   mount_rpy_deg=fp.sonar_mount_rpy_deg, range_cv=fp.range_cv)
            dvl = sim.DvlModel(mount_xyz=fp.dvl_mount_xyz, sigma=fp.dvl_sigma)
        ins = sim.InsModel(initial_offset=c["ins_initial_offset"],
                           initial_sigma=c["ins_initial_sigma"])
        duration = c["duration_sec"]
        if c["mission"] == "rough":
            r = DEMO_REGIONS["rough"]
            yc = r.center[1]
            track = sim.straight_run((r.xmin + 20.0, yc), (r.xmax - 20.0, yc))
        elif c["mission"] == "demo":
            track = sim.demo_path()
        else:
            track = sim.map_lawnmower(bmap, duration)
        speed = 1.5
        if duration * speed > track.length:
            raise ConfigError(f"sim_node parameter 'duration_sec' {duration:g} s is longer "
                              f"than the {c['mission']} track ({track.length / speed:.0f} s at "
                              f"{speed} m/s)")
        cfg = sim.SimConfig(path=track, duration=duration, speed=speed, altitude=c["altitude"],
                            sonar=sonar, dvl=dvl, ins=ins)
        from ..core.kernels import compile_notice

        notice = compile_notice("sim_node")  # the simulator's ray casts
        if notice:
            self.get_logger().info(notice)
        return sim.simulate(bmap, cfg, seed=int(c["seed"]))

    def _live_items(self) -> Iterator[_Item]:
        from ..interfaces.messages.simulation import SIM_FRAMES

        topics = self._live_topics
        # published at each message's arrival time, stamped with its event's (they differ
        # only when the simulation has perturbations such as a transport delay)
        for a in self.simulation.arrivals():
            ns = int(round(a.event.t * 1e9))
            for topic, message in self._event_messages(a.event, ns, topics, SIM_FRAMES):
                def build(offset: int, message=message):
                    out = to_message(message)
                    if offset:
                        _shift_stamps(out, offset)
                    return out
                yield _Item(int(round(a.log_t * 1e9)), topic, message.msgtype, build)

    # ------------------------------------------------------------------ playback
    def start(self) -> None:
        """Start the player thread (idempotent)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="sim_node_player",
                                            daemon=True)
            self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def destroy_node(self) -> None:
        self.stop()
        super().destroy_node()

    def _publish_clock(self, ns: int) -> None:
        if self._clock_pub is not None:
            m = Clock()
            m.clock.sec, m.clock.nanosec = divmod(max(int(ns), 0), 1_000_000_000)
            self._clock_pub.publish(m)

    def _wait_start(self) -> None:
        c = self.cfg
        if c["start_delay_sec"] > 0:
            self._stop.wait(c["start_delay_sec"])
        topic = c["wait_for_topic"]
        if topic:
            pub = self._pubs.get(topic)
            deadline = time.monotonic() + c["wait_timeout_sec"]
            while (pub is not None and pub.get_subscription_count() < 1
                   and time.monotonic() < deadline and not self._stop.is_set()):
                self._stop.wait(0.05)

    def _run(self) -> None:
        try:
            self._wait_start()
            while not self._stop.is_set():
                self._play_once()
                if not (self.cfg["loop"] and self.cfg["bag_path"]):
                    break
        except (BathyFixError, ConversionError, ValueError) as exc:
            self.error = str(exc)
            self.get_logger().error(f"playback stopped: {exc}")
        except Exception as exc:  # context shut down under us, or a bug: stop, say why
            if not self._stop.is_set():
                self.error = f"{type(exc).__name__}: {exc}"
                self.get_logger().error(f"playback stopped: {self.error}")
        finally:
            self.done = True

    def _play_once(self) -> None:
        rate = self.cfg["rate"]
        clock_dt = 1.0 / self.cfg["clock_hz"]
        wall0 = time.monotonic()
        start_ns = time.time_ns()
        first_ns: int | None = None
        offset = 0
        for item in self._source():
            if self._stop.is_set():
                return
            if first_ns is None:
                first_ns = item.ns
                live = not self.cfg["bag_path"]
                offset = start_ns - first_ns if (live or self.cfg["restamp"]) else 0
            msg = item.build(offset)
            due = wall0 + (item.ns - first_ns) * 1e-9 / rate
            while True:
                now = time.monotonic()
                if now >= due or self._stop.is_set():
                    break
                if self._clock_pub is not None:
                    self._publish_clock(first_ns + offset + int((now - wall0) * rate * 1e9))
                    self._stop.wait(min(clock_dt, due - now))
                else:
                    self._stop.wait(due - now)
            if self._stop.is_set():
                return
            self._publish_clock(item.ns + offset)
            self._publisher(item.topic, item.msgtype).publish(msg)
            self.published[item.topic] += 1


def _close(reader: Any) -> None:
    close = getattr(reader, "close", None)
    if close is not None:
        close()


def _play(node: SimNode, executor) -> int:
    """Spin while the player publishes; 1 when it stopped on an error, even when Ctrl-C then
    ends the spinning (``exit_when_done: false`` keeps a failed player's node up)."""
    node.start()
    try:
        while rclpy.ok() and not (node.done and node.cfg["exit_when_done"]):
            executor.spin_once(timeout_sec=0.1)
    except KeyboardInterrupt:
        if not node.error:
            raise
    finally:
        node.stop()
    if node.error:
        print(f"sim_node: {node.error}", file=sys.stderr)
        return 1
    return 0


#: The first line of ``--help``.
_SUMMARY = ("plays a rosbag2 (as ros2 bag play, optionally with /clock) or simulates a "
            "mission live.")


def main(args: list[str] | None = None) -> int:
    """Console script ``sim_node``: play, spin, exit at the end (or on Ctrl-C).

    Returns 0 at the end of the bag or on Ctrl-C, 1 when playing failed, 2 for a bad
    parameter, bag or map.
    """
    return run_node("sim_node", SimNode, (ConfigError, BagError, MapError, ConversionError),
                    args, spin=_play, help_text=lambda: help_text(sp.TABLE, _SUMMARY))


if __name__ == "__main__":
    sys.exit(main())
