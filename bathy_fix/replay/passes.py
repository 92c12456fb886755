"""One pass over a bag: read its messages in log-time order, dispatch each by its topic's role,
hold every ping until the pipeline has the samples after its stamp.

The replay makes this pass once in the main process (:class:`bathy_fix.replay.run.ReplayRun`)
and, with ``jobs > 1``, once in each worker (:class:`bathy_fix.replay.workers.WorkerPass`).
Both are a :class:`Pass`: the loop, the look-ahead and the dispatch are written once, in
:meth:`Pass.step` and :data:`Pass.HANDLERS`; what differs is what a pass does with a ping
and which roles it reads (a worker reads only the fix pipeline's inputs).

Look-ahead (:class:`LookAhead`): a ping is matched with the sensor state at its own stamp (the
pipeline's rule, :mod:`bathy_fix.core.pipeline` "Time alignment"), so each ping is held, in bag
order, until :meth:`FixPipeline.ping_ready` says so at the bag's log time (the ping's own log
time is its arrival, ``since``, and each DVL sample's its ``received``: the rule fix_node
applies on its clock, hold ``sync_timeout`` included); pings past their
horizon are released before the next message is fed, so a message logged beyond it is never
used; at the end of the bag every held ping is released.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any, ClassVar, Iterable, NamedTuple

from ..bag.reader import BagReader, RawMessage
from ..errors import BathyFixError
from ..interfaces import messages as msgs
from ..interfaces.feed import SensorFeed
from .topics import Roles, topic_roles

__all__ = ["Feeder", "HeldPing", "LookAhead", "Message", "Pass", "make_pipeline",
           "sonar_kind"]


def make_pipeline(bmap: Any, params: Any):
    """The fix node's per-ping pipeline for ``params`` over ``bmap``."""
    from ..core.pipeline import FixPipeline

    return FixPipeline(bmap, params.pipeline_config())


def sonar_kind(params: Any) -> str:
    """'scan', 'points' or 'detections': the sonar messages the fix node's parameters
    select."""
    return params.sonar_input if params.sonar_input in ("points", "detections") else "scan"


class Feeder(SensorFeed):
    """Message dispatch as fix_node's callbacks do it (:class:`bathy_fix.interfaces.feed.
    SensorFeed`), counting dropped messages into ``bad_messages`` (with the first reason of
    each kind in ``dropped_why``) and frame mismatches."""

    def __init__(self, pipe: Any, params: Any, bad_messages: Counter) -> None:
        super().__init__(pipe, params)
        #: log time (s) of the message being dispatched: when its sample "arrived"
        self.log_time: float | None = None
        self.bad_messages = bad_messages
        self.frame_mismatch: Counter = Counter()
        #: drop key -> the first sentence saying why (the replay's warnings repeat it)
        self.dropped_why: dict[str, str] = {}

    def received(self) -> float | None:
        return self.log_time

    def on_frame_mismatch(self, kind: str, got: str, expected: str) -> None:
        self.frame_mismatch[kind] += 1

    def on_dropped(self, key: str, text: str | None) -> None:
        self.bad_messages[key] += 1
        if text is not None:
            self.dropped_why.setdefault(key, text)

    def reaches_pipeline(self, frame: str) -> bool:
        """False when strict_frames drops a ping of this frame before the pipeline."""
        p = self.params
        return not (p.strict_frames and p.sonar_frame_id and frame != p.sonar_frame_id)


class LookAhead:
    """Pings held in bag order until the pipeline is ready for them (module docstring).

    ``add(t, item)`` queues a ping stamped ``t`` (NaN: due at once, behind the others) that
    arrived at log time ``now`` (the attribute, s: the message being dispatched);
    ``due(now)`` pops, oldest first, the items whose ping is ready at log time ``now`` (s;
    ``math.inf`` at the end of the bag: all of them).  Release is strictly first in, first
    out: a later ping needs later samples, so it is never ready before an earlier one.
    """

    def __init__(self, pipe: Any) -> None:
        self.pipe = pipe
        self.items: deque = deque()
        #: log time (s) of the message being dispatched (set by :meth:`Pass.step`)
        self.now: float | None = None

    def add(self, t: float, item: Any) -> None:
        self.items.append((t, item, self.now))

    def due(self, now: float) -> list:
        out = []
        while self.items and self.pipe.ping_ready(self.items[0][0], now, self.items[0][2]):
            out.append(self.items.popleft()[1])
        return out


@dataclass
class Message:
    """One decoded bag message being dispatched: the raw record, the rosbags message, its
    header stamp (ns) and, once a role has read it, its Odometry arrays (so that the EKF's
    INS role does not convert the pipeline's INS message again)."""

    raw: RawMessage
    msg: Any
    ns: int
    odom: msgs.OdomArrays | None = None


class HeldPing(NamedTuple):
    """A sonar message waiting for its samples: its index among the bag's sonar messages
    (``k``), the message (None when it did not decode, with ``error`` saying why), and the
    pass's own notes (``extra``)."""

    k: int
    raw: RawMessage
    msg: Any
    ns: int
    error: Exception | None = None
    extra: Any = None


class Pass:
    """One pass over a bag (module docstring).

    Parameters
    ----------
    pipe : FixPipeline
    feed : Feeder of ``pipe``
    roles : role -> (topic, type, required) the pass reads (:func:`replay_roles`)

    Subclasses give :meth:`on_sonar` (hold a ping), :meth:`match` (a released ping) and the
    handlers of the roles they read beyond the pipeline's inputs; the hooks :meth:`seen`,
    :meth:`stamped`, :meth:`undecodable` and :meth:`bad_message` do nothing here.
    """

    #: role -> the method that handles a message of that role: the one dispatch table
    HANDLERS: ClassVar[dict[str, str]] = {
        "sonar": "on_sonar", "ins": "on_ins", "dvl": "on_dvl", "imu": "on_imu",
        "prior": "on_prior", "ekf_ins": "on_ekf_ins", "truth": "on_truth", "depth": "on_depth",
    }

    def __init__(self, pipe: Any, feed: Feeder, roles: Roles) -> None:
        self.pipe = pipe
        self.feed = feed
        self.sonar_topic = roles["sonar"][0]
        self.topic_roles = topic_roles(roles)
        self.held = LookAhead(pipe)
        self.k = -1  # index of the last sonar message read

    # ------------------------------------------------------------------ the loop
    def run(self, messages: Iterable[RawMessage]) -> None:
        """Dispatch every message (until :meth:`stopped`), then release the pings still
        held."""
        for raw in messages:
            if self.stopped(raw):
                break
            self.step(raw)
        self.release(math.inf)

    def stopped(self, raw: RawMessage) -> bool:
        """True to end the pass before ``raw`` (an interrupted replay); never here."""
        return False

    def step(self, raw: RawMessage) -> None:
        """Release the pings the bag has passed, decode and dispatch one message by each
        role of its topic, release again."""
        now = raw.log_ns * 1e-9
        self.release(now)
        self.held.now = self.feed.log_time = now
        self.seen(raw)
        roles = self.topic_roles.get(raw.topic)
        if roles is None:
            return
        if raw.topic == self.sonar_topic:
            self.k += 1
        try:
            msg = BagReader.deserialize(raw.data, raw.msgtype)
            ns = msgs.stamp_ns(msg.header.stamp)
        except Exception as exc:  # noqa: BLE001 - a corrupt message is data, not a crash
            self.undecodable(roles[0], raw, exc)
        else:
            m = Message(raw, msg, ns)
            self.stamped(raw.topic, ns)
            for role in roles:
                try:
                    getattr(self, self.HANDLERS[role])(m)
                except (BathyFixError, ValueError) as exc:
                    self.bad_message(role, m, exc)
        self.release(now)

    def release(self, now: float) -> None:
        """Match the held pings that are ready at log time ``now`` (s), oldest first."""
        for ping in self.held.due(now):
            self.match(ping)

    # ------------------------------------------------------------------ hooks
    def seen(self, raw: RawMessage) -> None:
        """Every message read, before its dispatch."""

    def stamped(self, topic: str, ns: int) -> None:
        """A decoded message's header stamp (ns)."""

    def undecodable(self, role: str, raw: RawMessage, exc: Exception) -> None:
        """A message of ``role`` (its topic's first) that did not decode."""

    def bad_message(self, role: str, m: Message, exc: Exception) -> None:
        """A message that ``role``'s handler refused (BathyFixError / ValueError)."""

    def on_sonar(self, m: Message) -> None:
        raise NotImplementedError

    def match(self, ping: HeldPing) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------------ the pipeline's inputs
    def on_ins(self, m: Message) -> None:
        m.odom = self.feed.ins(m.msg)

    def on_dvl(self, m: Message) -> None:
        self.feed.dvl(m.msg)

    def on_imu(self, m: Message) -> None:
        self.feed.imu(m.msg)

    def on_prior(self, m: Message) -> None:
        self.feed.prior(m.msg)
