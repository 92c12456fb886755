"""Write rosbag2 bags with rosbags: simulated missions and replay outputs.

:class:`BagWriter` wraps :class:`rosbags.rosbag2.Writer` (format version 9, the ROS 2 Jazzy
typestore, MCAP with zstd chunk compression or sqlite3) with per-topic connections; each
message is written at the log time the caller gives, which need not be its header stamp (a
recorder logs a message when it arrives).  :meth:`BagWriter.write_message` writes an
outgoing description (:mod:`bathy_fix.interfaces.messages.outgoing`), :meth:`BagWriter.write`
a rosbags message, :meth:`BagWriter.write_raw` serialised bytes (a copy of another bag's).

:func:`write_simulation` turns the event stream of :mod:`bathy_fix.core.sim` into the
package's simulated topics (:data:`bathy_fix.interfaces.messages.simulation.SIM_TOPICS`):
each message stamped with its event's time and logged at its arrival time
(:meth:`bathy_fix.core.sim.Simulation.arrivals`: the stamp itself unless the simulation has
perturbations such as a transport delay), in arrival order, with the metadata keys of
:mod:`bathy_fix.bag.metadata`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, \
    QosTime
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

from ..core import sim
from ..errors import BagError
from ..interfaces.messages.outgoing import Outgoing
from ..interfaces.messages.simulation import (SIM_FRAMES, SIM_RELIABLE, SIM_TOPICS, SIM_TYPES,
                                              event_messages)
from .metadata import SCAN_INTENSITIES_KEY, SIMULATOR_KEY
from .types import to_rosbags, typestore

__all__ = [
    "SCAN_INTENSITIES_KEY",
    "SIMULATOR_KEY",
    "STORAGES",
    "BagWriter",
    "rewrite_bag",
    "sensor_qos",
    "write_simulation",
]

#: Storage plugins by name.
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}

_ZERO = QosTime(sec=0, nsec=0)
_INF = QosTime(sec=9223372036, nsec=854775807)


def sensor_qos(reliable: bool = False, depth: int = 10) -> Qos:
    """The QoS a topic is recorded with: sensor data (best effort) or reliable, volatile."""
    return Qos(history=QosHistory.KEEP_LAST, depth=depth,
               reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               durability=QosDurability.VOLATILE, deadline=_INF, lifespan=_INF,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=_INF,
               avoid_ros_namespace_conventions=False)


class BagWriter:
    """A rosbag2 being written: one connection per topic, messages in any order.

    Parameters
    ----------
    path : output directory (must not exist; its parent is created)
    storage : "mcap" (zstd chunk compression when ``compress``) or "sqlite3"
    compress : MCAP chunk compression (storage-level, as ``ros2 bag record`` presets do)

    Use as a context manager; on an exception the bag is still closed (what was written
    stays readable) and the exception propagates.
    """

    def __init__(self, path: str | Path, storage: str = "mcap", compress: bool = True) -> None:
        if storage not in STORAGES:
            raise BagError(f"storage must be one of {sorted(STORAGES)}, got {storage!r}")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"output bag {self.path} exists already: remove it or choose "
                           "another path")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.storage = storage
        self._w = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        if storage == "mcap" and compress:
            self._w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._conns: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self._open = False

    def __enter__(self) -> "BagWriter":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> None:
        try:
            self._w.open()
        except WriterError as exc:
            raise BagError(f"cannot create bag {self.path}: {exc}") from None
        self._open = True

    def close(self) -> None:
        if self._open:
            self._open = False
            self._w.close()

    def add_topic(self, topic: str, msgtype: str, *, msgdef: str | None = None,
                  rihs01: str | None = None, qos: Qos | None = None) -> None:
        """Declare ``topic`` with ``msgtype`` (from the Jazzy typestore unless ``msgdef`` and
        ``rihs01`` are given, e.g. to copy a connection of another bag)."""
        if topic in self._conns:
            if self._types[topic] != msgtype:
                raise BagError(f"topic {topic} already declared as {self._types[topic]}")
            return
        kw: dict[str, Any] = {}
        if msgdef and rihs01:
            kw.update(msgdef=msgdef, rihs01=rihs01)
        else:
            kw["typestore"] = typestore()
        if qos is not None:
            kw["offered_qos_profiles"] = [qos]
        self._conns[topic] = self._w.add_connection(topic, msgtype, **kw)
        self._types[topic] = msgtype
        self.counts[topic] = 0

    def set_custom_data(self, key: str, value: str) -> None:
        """A custom_data entry of metadata.yaml (str -> str)."""
        self._w.set_custom_data(key, str(value))

    def write(self, topic: str, log_ns: int, msg: Any) -> None:
        """Serialise and write ``msg`` (a rosbags message of the topic's type) at log time
        ``log_ns`` (int, ns since the epoch: when the recorder received it; the message's
        header stamp is its own and may differ)."""
        data = typestore().serialize_cdr(msg, self._types[topic])
        self.write_raw(topic, log_ns, data)

    def write_message(self, topic: str, log_ns: int, message: Outgoing) -> None:
        """Write an outgoing description (:func:`bathy_fix.bag.types.to_rosbags`) at log
        time ``log_ns``; its type must be the topic's."""
        if message.msgtype != self._types[topic]:
            raise BagError(f"topic {topic} is {self._types[topic]}, not {message.msgtype}")
        self.write(topic, log_ns, to_rosbags(message))

    def write_raw(self, topic: str, log_ns: int, data: bytes | memoryview) -> None:
        """Write already serialised CDR bytes at log time ``log_ns`` (int, ns).  Readers
        return messages in log-time order whatever the order of writing."""
        self._w.write(self._conns[topic], int(log_ns), data)
        self.counts[topic] += 1


def rewrite_bag(src: str | Path, dst: str | Path, edit: Callable[[str, int, Any], Any],
                storage: str = "mcap") -> None:
    """Copy the bag ``src`` to a new bag ``dst``, every message decoded and passed through
    ``edit(topic, k, msg) -> msg`` (``k``: its index on its topic, from 0) and written at its
    recorded log time; the topics and their types are kept.  For making faulty variants of
    a mission (stamps stepped, a scan enlarged, fields corrupted)."""
    from .reader import BagReader

    with BagReader(src) as r, BagWriter(dst, storage) as w:
        for t in r.topics.values():
            w.add_topic(t.name, t.msgtype)
        k: dict[str, int] = {}
        for m in r.messages():
            k[m.topic] = k.get(m.topic, -1) + 1
            w.write(m.topic, m.log_ns,
                    edit(m.topic, k[m.topic], BagReader.deserialize(m.data, m.msgtype)))


def _to_ns(epoch_ns: int, t: float) -> int:
    return int(epoch_ns) + int(round(t * 1e9))


def write_simulation(simulation: sim.Simulation, out: str | Path, storage: str = "mcap",
                     topics: Mapping[str, str | None] | None = None,
                     frames: Mapping[str, str] | None = None,
                     progress: bool | Callable[[Iterable], Iterable] = False,
                     metadata: Mapping[str, str] | None = None) -> dict[str, int]:
    """Write a simulated mission to a rosbag2 directory ``out``.

    Parameters
    ----------
    simulation : :class:`bathy_fix.core.sim.Simulation`
    out : bag directory to create (must not exist)
    storage : "mcap" (zstd chunks) or "sqlite3"
    topics : stream -> topic overrides of
        :data:`~bathy_fix.interfaces.messages.simulation.SIM_TOPICS` (None drops a stream)
    frames : frame-id overrides of
        :data:`~bathy_fix.interfaces.messages.simulation.SIM_FRAMES`
    progress : True for a tqdm bar on stderr, or a wrapper ``f(iterable) -> iterable``
    metadata : extra custom_data for metadata.yaml (str -> str)

    Returns
    -------
    dict topic -> number of messages written

    Each message is stamped ``epoch_ns + event.t`` and logged at ``epoch_ns + log_t`` of its
    :class:`bathy_fix.core.sim.Arrival`, in arrival order.  The custom_data of metadata.yaml
    names the simulator, seed, map and main settings, and lists the perturbations and the
    sea surface when the simulation has them.
    """
    tp = dict(SIM_TOPICS, **(topics or {}))
    tp["scan" if simulation.config.sonar.points else "points"] = None  # one sonar topic
    fr = dict(SIM_FRAMES, **(frames or {}))
    epoch = simulation.config.epoch_ns
    arrivals: Iterable[sim.Arrival] = simulation.arrivals()
    if progress is True:
        from tqdm import tqdm

        arrivals = tqdm(arrivals, total=len(simulation), unit="msg", desc="simulate",
                        dynamic_ncols=True, mininterval=0.5)
    elif callable(progress):
        arrivals = progress(arrivals)
    with BagWriter(out, storage) as w:
        for key, topic in tp.items():
            if topic:
                w.add_topic(topic, SIM_TYPES[key], qos=sensor_qos(reliable=key in SIM_RELIABLE))
        cfg = simulation.config
        custom = {
            SIMULATOR_KEY: "bathy_fix.core.sim",
            # each beam's LaserScan intensity is 1 / its noise gain (fix_node scan_intensities)
            SCAN_INTENSITIES_KEY: "relative_amplitude",
            "bathy_fix.seed": str(simulation.seed),
            "bathy_fix.map": str(simulation.map.source),
            "bathy_fix.duration_s": f"{simulation.duration:.3f}",
            "bathy_fix.ping_rate_hz": f"{cfg.sonar.ping_rate:g}",
            "bathy_fix.sonar_geometry": cfg.sonar.geometry,
            "bathy_fix.heading_bias_deg": f"{math.degrees(simulation.heading_bias):.4f}",
            "bathy_fix.velocity_scale": f"{simulation.velocity_scale:.5f}",
            "bathy_fix.velocity_misalignment_deg":
                f"{math.degrees(simulation.velocity_misalignment):.4f}",
        }
        custom.update(_variation(cfg))
        custom.update(metadata or {})
        for k, v in custom.items():
            w.set_custom_data(k, v)
        for a in arrivals:
            e = a.event
            log_ns = _to_ns(epoch, a.log_t)
            for topic, message in event_messages(e, _to_ns(epoch, e.t), tp, fr):
                w.write_message(topic, log_ns, message)
    return dict(w.counts)


def _variation(cfg: sim.SimConfig) -> dict[str, str]:
    """custom_data entries of the settings that make a mission depart from the defaults'
    timing and vertical reference (none for a default mission)."""
    out = {}
    if cfg.perturbations:
        out["bathy_fix.perturbations"] = "; ".join(repr(p) for p in cfg.perturbations)
    if not cfg.sea_surface.is_datum:
        out["bathy_fix.sea_surface"] = repr(cfg.sea_surface)
    if cfg.dvl.clock != "own":
        out["bathy_fix.dvl_clock"] = f"{cfg.dvl.clock} (offset {cfg.dvl.ping_offset:g} s)"
    ins = cfg.ins
    flags = [n for n, v in (("no heave in the twist", not ins.twist_heave),
                            ("pose covariance not reported", not ins.report_pose_covariance),
                            ("twist covariance not reported", not ins.report_twist_covariance))
             if v]
    if flags:
        out["bathy_fix.ins_reports"] = ", ".join(flags)
    return out
