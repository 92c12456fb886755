"""``sim_node``: the stand-in for the vehicle and for ``ros2 bag play``.

Two modes:

* **bag** (``bag_path`` set): plays a rosbag2 (MCAP or sqlite3, read with rosbags and the
  Jazzy typestore through :class:`bathy_fix.bag.reader.BagReader`, truncated bags included)
  at ``rate`` x real time.  Each message is deserialized and copied field by field into its
  rclpy class (:mod:`bathy_fix.ros.convert`).  Header stamps are left as recorded unless
  ``restamp`` is true (every stamp shifted by one offset so that the bag starts now).
* **live** (``bag_path`` empty): simulates a mission with :mod:`bathy_fix.core.sim` (the
  simulator the bags are made with) over ``map_path`` and publishes it as it happens: stamps
  are ``start + t`` with ``start`` the wall clock when playback begins.  The mission is
  simulated once, at start-up (about 1.3 s for 60 s of 20 Hz pings); playback does no ray
  casting.

Timing: a player thread paces messages on the wall clock (``time.monotonic``); it only calls
``publish`` (thread-safe in rclpy), so the node is spun by an executor like any other.  With
``publish_clock`` the node publishes ``/clock`` (rosgraph_msgs/Clock) at ``clock_hz`` and
before each message, carrying the time of the stream; nodes started with
``use_sim_time:=true`` then follow the bag or simulation clock (needed when ``rate != 1``
and stamps are not restamped to the wall clock).

Publishers are reliable (compatible with best-effort and reliable subscribers), depth 100.
Playback starts after ``start_delay_sec``, or once ``wait_for_topic`` has a subscriber
(bounded by ``wait_timeout_sec``) so that the first messages are not lost to discovery.

``python -m bathy_fix.ros.sim_node --ros-args -p bag_path:=bags/demo -p rate:=2.0``
``python -m bathy_fix.ros.sim_node --ros-args -p mission:=rough -p ping_rate_hz:=20.0``
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from ..errors import BagError, BathyFixError, ConfigError, MapError
from .convert import ConversionError, rclpy_class, to_rclpy
from .lifecycle import run_node

__all__ = ["SIM_PARAMS", "SimNode", "main"]


@dataclass(frozen=True)
class _P:
    name: str
    default: Any
    description: str


#: sim_node parameters: name, default, description.
SIM_PARAMS: tuple[_P, ...] = (
    _P("bag_path", "", "rosbag2 directory (or .mcap / .db3 file) to play; '' = live simulation"),
    _P("rate", 1.0, "playback speed as a multiple of real time (> 0)"),
    _P("loop", False, "bag mode: start again at the end"),
    _P("topics", "", "comma-separated topics to publish; '' = all (bag) / every simulated one"),
    _P("restamp", False, "bag mode: shift every header stamp (and /clock) so the bag starts now"),
    _P("publish_clock", False, "publish /clock (rosgraph_msgs/Clock) with the stream's time"),
    _P("clock_hz", 50.0, "/clock rate (Hz) while publish_clock is true"),
    _P("start_delay_sec", 0.5, "wait this long (s) before the first message"),
    _P("wait_for_topic", "", "start once this topic has a subscriber ('' = do not wait)"),
    _P("wait_timeout_sec", 30.0, "longest wait (s) for wait_for_topic"),
    _P("exit_when_done", True, "main(): exit when playback ends (no loop)"),
    # live simulation
    _P("map_path", "maps/demo_bay.tif", "live mode: bathymetry map (resolved like fix_node's)"),
    _P("mission", "rough", "live mode: 'rough' (straight run across the demo map's rough "
       "region), 'demo' (the demo bag's track) or 'lawnmower' (over the whole map)"),
    _P("duration_sec", 60.0, "live mode: mission length (s)"),
    _P("seed", 0, "live mode: random seed"),
    _P("ping_rate_hz", 2.0, "live mode: sonar ping rate (Hz)"),
    _P("altitude", 20.0, "live mode: altitude above the seafloor (m)"),
    _P("ins_initial_offset", 15.0, "live mode: initial INS horizontal error (m)"),
    _P("ins_initial_sigma", 10.0, "live mode: initial INS horizontal 1-sigma reported (m)"),
    _P("fix_params_file", "", "live mode: fix_node YAML whose sonar / DVL geometry and noise "
       "(sonar_geometry, sonar_depression_deg, mounts, range_cv) the simulated sensors use"),
)
_SIM_NAMES = tuple(p.name for p in SIM_PARAMS)
_MISSIONS = ("rough", "demo", "lawnmower")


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
        for p in SIM_PARAMS:
            self.declare_parameter(p.name, p.default, ParameterDescriptor(
                description=f"{p.description} [default {p.default!r}]", dynamic_typing=True,
                read_only=True))
        self.cfg = {p.name: self.get_parameter(p.name).value for p in SIM_PARAMS}
        self._validate(getattr(self, "_parameter_overrides", {}) or {})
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
    def _validate(self, overrides: dict) -> None:
        for name in overrides:
            if name not in _SIM_NAMES and name not in ("use_sim_time",
                                                       "start_type_description_service") \
                    and not name.startswith("qos_overrides."):
                raise ConfigError(f"unknown sim_node parameter {name!r} (known: "
                                  f"{', '.join(_SIM_NAMES)})")
        c = self.cfg
        for p in SIM_PARAMS:
            v = c[p.name]
            d = p.default
            if isinstance(d, bool):
                ok = isinstance(v, bool)
            elif isinstance(d, float):
                ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                if ok:
                    c[p.name] = float(v)
            elif isinstance(d, int):
                ok = isinstance(v, int) and not isinstance(v, bool)
            else:
                ok = isinstance(v, str)
            if not ok:
                raise ConfigError(f"sim_node parameter {p.name!r} must be a "
                                  f"{type(d).__name__}, got {v!r}")
        for name in ("rate", "clock_hz", "duration_sec", "ping_rate_hz", "altitude",
                     "ins_initial_sigma"):
            if not c[name] > 0:
                raise ConfigError(f"sim_node parameter {name!r} must be > 0, got {c[name]!r}")
        for name in ("start_delay_sec", "wait_timeout_sec", "ins_initial_offset"):
            if not c[name] >= 0:
                raise ConfigError(f"sim_node parameter {name!r} must be >= 0, got {c[name]!r}")
        if c["mission"] not in _MISSIONS:
            raise ConfigError(f"sim_node parameter 'mission' must be one of {list(_MISSIONS)}, "
                              f"got {c['mission']!r}")

    def _publisher(self, topic: str, msgtype: str):
        pub = self._pubs.get(topic)
        if pub is None:
            pub = self.create_publisher(rclpy_class(msgtype), topic, self._qos)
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
        from ..bag import writer
        from ..core import sim

        if simulation is None:
            simulation = self._build_simulation()
        self.simulation = simulation
        self._messages = writer.event_messages
        topics = {k: v for k, v in writer.SIM_TOPICS.items()
                  if v and (self._want is None or v in self._want)}
        if not topics:
            raise ConfigError(f"sim_node parameter 'topics' selects none of the simulated "
                              f"topics {sorted(v for v in writer.SIM_TOPICS.values() if v)}")
        self._live_topics = topics
        self._frames = dict(writer.FRAMES)
        types = dict(writer._TYPES) if hasattr(writer, "_TYPES") else {}
        for key, topic in topics.items():
            if key in types:
                self._publisher(topic, types[key])
        self._source = self._live_items
        self._sim_mod = sim
        # The whole mission (ray casts included) is simulated here, at start-up: playback
        # only converts each event to its message (~0.06 ms) ahead of its due time.
        self.get_logger().info(f"live simulation: {simulation!r}, "
                               f"{len(simulation)} messages at {self.cfg['rate']}x")

    def _build_simulation(self):
        from ..core import sim
        from ..core.bathymetry import BathymetryMap
        from ..core.terrain import DEMO_REGIONS
        from ..params import load_params, resolve_map_path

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
        return sim.simulate(bmap, cfg, seed=int(c["seed"]))

    def _live_items(self) -> Iterator[_Item]:
        topics, frames = self._live_topics, self._frames
        # published at each message's arrival time, stamped with its event's (they differ
        # only when the simulation has perturbations such as a transport delay)
        for a in self.simulation.arrivals():
            ns = int(round(a.event.t * 1e9))
            for topic, msg in self._messages(a.event, ns, topics, frames):
                def build(offset: int, msg=msg):
                    out = to_rclpy(msg)
                    if offset:
                        _shift_stamps(out, offset)
                    return out
                yield _Item(int(round(a.log_t * 1e9)), topic, "", build)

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
            self._publisher(item.topic, item.msgtype or _type_name(msg)).publish(msg)
            self.published[item.topic] += 1


def _close(reader: Any) -> None:
    close = getattr(reader, "close", None)
    if close is not None:
        close()


def _type_name(msg: Any) -> str:
    mod = type(msg).__module__.split(".")[0]
    return f"{mod}/msg/{type(msg).__name__}"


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


def main(args: list[str] | None = None) -> int:
    """Console script ``sim_node``: play, spin, exit at the end (or on Ctrl-C).

    Returns 0 at the end of the bag or on Ctrl-C, 1 when playing failed, 2 for a bad
    parameter, bag or map.
    """
    return run_node("sim_node", SimNode, (ConfigError, BagError, MapError, ConversionError),
                    args, spin=_play)


if __name__ == "__main__":
    sys.exit(main())
