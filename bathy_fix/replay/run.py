"""One replay: :func:`replay` and its sequential pass, :class:`ReplayRun` (package docstring).

:func:`replay` loads the parameters and the map, checks the bag's topics, runs the pass
(after the workers' pings when ``jobs > 1``: :mod:`bathy_fix.replay.workers`) and writes
``summary.json`` and ``report.png``.  :class:`ReplayRun` is the pass: the loop and dispatch
of :class:`bathy_fix.replay.passes.Pass`, plus what only the main process does: copy the bag,
run the EKF, write the fixes and the filtered odometry, record the tracks and the counts.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..bag.metadata import SCAN_INTENSITIES_KEY, custom_data, declared_scan_intensities
from ..bag.reader import BagReader, RawMessage
from ..bag.types import to_rosbags, typestore
from ..bag.writer import BagWriter, sensor_qos
from ..core.pipeline import plausible_position
from ..errors import BathyFixError, OutputError
from ..interfaces import messages as msgs
from ..interfaces.messages import outgoing
from ..interfaces.params.fix_node import resolve_scan_intensities
from .data import ReplayData, ReplayOptions
from .outputs import ReplayOutputs, atomic_path, atomic_write_text
from .passes import Feeder, HeldPing, Message, Pass, make_pipeline, sonar_kind
from .topics import Roles, check_topics, is_closed_loop, loop_role, replay_roles
from .stop import StopSignals
from .workers import auto_jobs, cap_jobs, parallel_outcomes, progress_bar

__all__ = ["REPLAY_MARKER", "ReplayRun", "is_replay_output", "replay"]

#: custom_data key of a replay's output bag (its value: the input bag).
REPLAY_MARKER = "bathy_fix.replay_of"

#: custom_data key set to "interrupted" in the output bag of an interrupted replay
REPLAY_STATUS = "bathy_fix.replay_status"

#: at most this many per-message warnings are kept in a replay's summary
_MAX_MESSAGE_WARNINGS = 50


def is_replay_output(bag_dir: str | os.PathLike) -> bool:
    """True when ``bag_dir`` is the output bag of an earlier replay (safe to replace)."""
    meta = Path(bag_dir) / "metadata.yaml"
    try:
        return REPLAY_MARKER in meta.read_text()
    except OSError:
        return False


def replay_of(bag: str | os.PathLike) -> str | None:
    """The input of the replay whose output bag ``bag`` is, or None (not a replay output)."""
    return custom_data(bag).get(REPLAY_MARKER)


# ----------------------------------------------------------------------------- replay
def replay(bag: str | os.PathLike, out: str | os.PathLike,
           options: ReplayOptions | None = None) -> ReplayData:
    """Replay ``bag`` into ``out`` (see the package docstring).

    The output bag is staged in ``out/bag.partial/bag`` and moved to ``out/bag`` once closed;
    ``summary.json`` and ``report.png`` are written atomically
    (:mod:`bathy_fix.replay.outputs`).  SIGINT / SIGTERM stop the replay between two
    messages (:mod:`bathy_fix.replay.stop`): what was processed is kept and the summary says
    ``interrupted``.

    Returns
    -------
    ReplayData (also summarised in ``out/summary.json``); ``output_errors`` lists the outputs
    that could not be written (a report that failed to draw, a full disk).

    Raises
    ------
    BagError
        ``bag`` is not a rosbag2, lacks a required topic or has a wrong message type on one
        (the message names what is missing and what the bag has); ``out/bag`` exists and is
        neither an earlier replay's output nor to be replaced (``options.replace_bag``);
        ``bag`` lies under a path the replay writes.
    MapError, ConfigError, OutputError
        The map does not load; a parameter is invalid; ``out`` is not a writable folder.
    """
    opts = options or ReplayOptions()
    params, ekf_params = _load_params(opts)
    bag = Path(bag)
    outputs = ReplayOutputs(out, replace_bag=opts.replace_bag)
    outputs.check_input([bag])
    declared = declared_scan_intensities(bag)
    params = resolve_scan_intensities(params, declared)
    data = ReplayData(bag_path=str(bag), params=params, ekf_params=ekf_params,
                      params_files=tuple(map(str, opts.params_files)),
                      ekf_params_files=tuple(map(str, opts.ekf_params_files)),
                      jobs=int(opts.jobs),
                      scan_intensities=params.scan_intensities,
                      scan_intensities_declared=declared)
    with StopSignals() as stop:  # from here on a signal ends the replay, keeping its outputs
        _run(bag, outputs, opts, params, ekf_params, data, stop)
    return data


def _run(bag: Path, outputs: ReplayOutputs, opts: ReplayOptions, params: Any, ekf_params: Any,
         data: ReplayData, stop: StopSignals) -> None:
    """:func:`replay` once its inputs are checked: the pass, then the outputs."""
    t_all = time.perf_counter()
    bmap = None
    reader = BagReader(bag)
    try:
        roles = replay_roles(params, ekf_params, opts.ekf, opts.truth_topic)
        data.warnings += check_topics(reader, roles)
        if reader.truncated:
            data.warnings.append(reader.truncated)
        outputs.prepare(opts.write_bag, is_replay_output)
        t0 = time.perf_counter()
        bmap = opts.bmap if opts.bmap is not None else params.load_map()
        data.map_source, data.map_bounds = str(bmap.source), tuple(bmap.bounds)
        data.wall["map_load"] = time.perf_counter() - t0
        _reprojection_note(bmap, params, data)
        ReplayRun(reader, bag, outputs, opts, params, ekf_params, roles, bmap, data,
                  stop).execute()
        if opts.write_bag:
            outputs.commit_bag()
    finally:
        data.truncated = reader.truncated
        reader.close()
        data.wall["total"] = time.perf_counter() - t_all
    _coverage_warning(data)
    _write_outputs(data, bmap, outputs, opts, params)


def _load_params(options: ReplayOptions) -> tuple[Any, Any]:
    from ..interfaces.params import ekf_node as ep
    from ..interfaces.params import fix_node as fp

    p = options.params if options.params is not None else fp.validate({})
    e = options.ekf_params if options.ekf_params is not None else ep.validate({})
    # a bag's topic names are absolute: relative defaults (sonar/scan) resolve as in '/'
    return p.with_absolute_topics("/"), e.with_absolute_topics("/")


def _reprojection_note(bmap: Any, params: Any, data: ReplayData) -> None:
    """Say so when the map was reprojected (a geographic file), and what that costs the
    fixes (:class:`bathy_fix.core.pipeline.FixPipeline` adds the resampling error to
    map_sigma)."""
    extra = float(getattr(bmap, "resampling_sigma", 0.0) or 0.0)
    provenance = str(getattr(bmap, "provenance", ""))
    if "reprojected" not in provenance:
        return
    ms = float(params.map_sigma)
    data.warnings.append(f"map {provenance.split(' [')[0]} is geographic: "
                         + provenance.split("; ", 1)[-1]
                         + f"; map_sigma {ms:.2f} m -> {math.hypot(ms, extra):.2f} m with it. "
                         "The bound does not cover the smoothing's correlated error: fixes on "
                         "a resampled map are less consistent (supply the projected map)")


def _coverage_warning(data: ReplayData) -> None:
    n_off = sum(1 for o in data.outcomes if o.status == "off_map")
    if not n_off:
        return
    b = data.map_bounds
    ins = data.ins
    track = (f"; the INS track spans x {ins[:, 1].min():.0f}..{ins[:, 1].max():.0f}, "
             f"y {ins[:, 2].min():.0f}..{ins[:, 2].max():.0f}" if ins.shape[0] else "")
    data.warnings.append(f"the map does not cover the track: {n_off} of {len(data.outcomes)} "
                         f"pings have the INS position off the map (map x {b[0]:.0f}..{b[2]:.0f},"
                         f" y {b[1]:.0f}..{b[3]:.0f}{track})")


def _write_outputs(data: ReplayData, bmap: Any, outputs: ReplayOutputs, opts: ReplayOptions,
                   params: Any) -> None:
    """``summary.json``, then ``report.png`` unless the options say no, each written
    atomically.  A report that fails to draw or to be written is a warning and an entry of
    ``data.output_errors`` (it must not lose the replay; a stale report.png of an earlier
    run is removed, as it is when no report is asked for); a summary that cannot be written
    raises OutputError."""
    from .summary import summarize

    if opts.write_bag:
        data.written.append(str(outputs.bag))
    report = None
    if opts.write_report:
        t0 = time.perf_counter()
        from .report import write_report

        try:
            with atomic_path(outputs.report) as tmp:
                write_report(data, bmap, tmp, params)
            report = str(outputs.report)
        except Exception as exc:  # noqa: BLE001 - the report must not lose the replay
            why = f"report.png not written: {type(exc).__name__}: {exc}"
            data.warnings.append(why)
            data.output_errors.append(why)
            with contextlib.suppress(OSError):  # not a previous run's figure beside it
                outputs.report.unlink()
        data.wall["report"] = time.perf_counter() - t0
    elif outputs.report.exists():  # --no-report: an earlier figure must not pass as this one
        with contextlib.suppress(OSError):
            outputs.report.unlink()
            data.warnings.append(f"removed {outputs.report}: an earlier replay's figure "
                                 "(this run writes no report)")
    text = json.dumps(summarize(data, bmap), indent=2, allow_nan=False) + "\n"
    try:
        atomic_write_text(outputs.summary, text)
    except OSError as exc:
        raise OutputError(f"{outputs.summary} could not be written: "
                          f"{exc.strerror or exc}") from None
    data.written.insert(0, str(outputs.summary))
    if report is not None:
        data.written.insert(1, report)


def _counted(outcomes: list) -> dict:
    """Outcome and status counts of ``outcomes`` (the workers' counters when they were
    interrupted before they could send theirs)."""
    from collections import Counter

    return {"outcomes": dict(Counter(o.reason for o in outcomes)),
            "statuses": dict(Counter(o.status for o in outcomes)), "pings": {}}


# ----------------------------------------------------------------------------- the pass
class ReplayRun(Pass):
    """The sequential pass of one replay: every message of the bag through the fix node's
    pipeline and the EKF node's filter, in log-time order (module docstring).

    The pings' outcomes come from the pipeline here (``jobs`` 1), or from the workers
    (:func:`bathy_fix.replay.workers.parallel_outcomes`), looked up by their index.  In
    closed loop (:func:`bathy_fix.replay.topics.is_closed_loop`) every EKF state is fed to
    the pipeline as the Odometry fix_node would receive on ``prior_topic`` (older form:
    ``ins_topic``), so each fix's prior is the filter's posterior, and its fix is fused at
    its stamp.  What it produced goes into ``data`` (:class:`ReplayData`).
    """

    def __init__(self, reader: BagReader, bag: Path, outputs: ReplayOutputs,
                 opts: ReplayOptions, params: Any, ekf_params: Any, roles: Roles, bmap: Any,
                 data: ReplayData, stop: Any = None) -> None:
        from ..core.ekf_runner import EkfRunner

        self.reader, self.opts, self.data = reader, opts, data
        self.params, self.ekf_params = params, ekf_params
        self.stop = stop if stop is not None else (lambda: None)
        n_pings = reader.topics[roles["sonar"][0]].count
        self.jobs = self._choose_jobs(n_pings)
        self.precomputed: dict[int, Any] | None = None
        self.worker_counters: dict | None = None
        #: pings from this index on are not replayed (the workers were interrupted first)
        self.limit: int | None = None
        if self.jobs > 1:
            self._parallel(bag, roles, bmap, n_pings)
        pipe = make_pipeline(bmap, params)
        super().__init__(pipe, Feeder(pipe, params, data.bad_messages), roles)
        #: the pipeline reads the INS (else, older closed-loop form: only the EKF does)
        self.pipeline_ins = "ins" in roles
        self.runner = EkfRunner(ekf_params.runner_config()) if opts.ekf else None
        self.kind = sonar_kind(params)
        self.loop_role = loop_role(params, ekf_params) if data.closed_loop else None
        self.copied: set[str] = set()
        self.writer = (self._open_writer(outputs.staged_bag, bag) if opts.write_bag
                       else None)
        self.rows: dict[str, list] = {"ins": [], "truth": [], "ekf": []}
        self.last_stamp: dict[str, int] = {}
        self.span: list[int | None] = [None, None]
        self.bar = progress_bar(opts.progress and self.jobs == 1, n_pings, "ping")
        self.clock = {"pipeline": 0.0, "ekf": 0.0}
        self.n_pings = n_pings

    def _parallel(self, bag: Path, roles: Roles, bmap: Any, n_pings: int | None) -> None:
        """The workers' outcomes; interrupted, the pass replays the bag up to the last ping
        a worker matched, the pings no worker reached before it ``skipped`` (reason
        ``interrupted``), so that the bag, the EKF and the summary agree."""
        t0 = time.perf_counter()
        res = parallel_outcomes(bag, self.params, roles, self.jobs, bmap, self.opts.progress,
                                n_pings, self.stop)
        self.precomputed, self.worker_counters = res.outcomes, res.counters
        self.data.workers = list(res.workers)
        if res.interrupted:  # replay up to the last ping a worker matched
            self.data.interrupted = res.interrupted
            self.limit = max(res.outcomes, default=-1) + 1
        self.data.wall["pings_parallel"] = time.perf_counter() - t0

    def _choose_jobs(self, n_pings: int | None) -> int:
        """The worker processes (ReplayOptions.jobs, 0 = auto); 1 in closed loop, where
        every prior depends on the previous fixes.  Sets ``data.jobs``, ``closed_loop``."""
        data, opts = self.data, self.opts
        jobs = data.jobs if data.jobs > 0 else auto_jobs(n_pings)
        jobs, capped = cap_jobs(jobs, n_pings)
        if capped:
            data.warnings.append(capped)
        closed = opts.ekf and is_closed_loop(self.params, self.ekf_params)
        if closed and jobs > 1:
            if data.jobs > 1:  # asked for explicitly (0 = auto says nothing)
                data.warnings.append(f"closed loop (ins_topic {self.params.ins_topic} = the "
                                     f"EKF's output): every prior depends on the previous "
                                     f"fixes, so the pings are matched in sequence: {jobs} "
                                     f"jobs -> 1")
            jobs = 1
        if self.params.fix_mode != "ping" and jobs > 1:
            if data.jobs > 1:
                data.warnings.append(f"fix_mode {self.params.fix_mode}: a window holds the "
                                     f"pings before it, so the pings are matched in sequence: "
                                     f"{jobs} jobs -> 1")
            jobs = 1
        data.jobs, data.closed_loop = jobs, closed
        return jobs

    def _open_writer(self, path: Path, bag: Path) -> BagWriter:
        """The output bag: every input topic that can be copied, the fixes and the EKF's
        output; marked as a replay of ``bag`` and with its intensity declaration."""
        data, reader = self.data, self.reader
        fix_topic, odom_topic = self.params.fix_topic, self.ekf_params.odom_topic
        writer = BagWriter(path, self.opts.storage or reader.storage)
        writer.open()
        writer.set_custom_data(REPLAY_MARKER, str(bag))
        if data.scan_intensities_declared:  # the copied scans keep what they are
            writer.set_custom_data(SCAN_INTENSITIES_KEY, data.scan_intensities_declared)
        earlier = replay_of(bag)
        outputs = (fix_topic, odom_topic, self.params.fix_info_topic)
        for t in reader.topics.values():
            if t.name in outputs:  # never copied: the output would interleave old and new
                what = (f"the output of an earlier replay (of {earlier})" if earlier
                        else "an input")
                data.warnings.append(f"{t.name} of {what}: its {t.count} message(s) are "
                                     "dropped and replaced by this replay's output")
            elif t.msgtype in typestore().types:
                writer.add_topic(t.name, t.msgtype)
            elif t.msgdef and t.rihs01:
                writer.add_topic(t.name, t.msgtype, msgdef=t.msgdef, rihs01=t.rihs01)
            else:
                data.warnings.append(f"input topic {t.name} ({t.msgtype}) not copied: type "
                                     "unknown to the Jazzy typestore")
        self.copied = set(writer.counts)
        writer.add_topic(fix_topic, outgoing.POSE_COV_STAMPED, qos=sensor_qos(reliable=True))
        writer.add_topic(self.params.fix_info_topic, outgoing.DIAGNOSTIC_ARRAY,
                         qos=sensor_qos(reliable=True))
        if self.runner is not None:
            writer.add_topic(odom_topic, outgoing.ODOMETRY, qos=sensor_qos(reliable=True))
        return writer

    # ------------------------------------------------------------------ the loop
    def execute(self) -> None:
        """The pass over the whole bag; whatever was processed is kept when it stops early
        (a signal, a truncated bag).  The bag is closed whatever happens; its metadata
        records an interrupted replay (``bathy_fix.replay_status``)."""
        t0 = time.perf_counter()
        try:
            self.run(self.reader.messages())
        except KeyboardInterrupt:  # a second signal (bathy_fix.replay.stop)
            self.data.interrupted = self.data.interrupted or "SIGINT"
        finally:
            if self.bar is not None:
                self.bar.close()
            self._close_writer()
            self.data.wall["loop"] = time.perf_counter() - t0
            self._finish()

    def stopped(self, raw: RawMessage) -> bool:
        """End the pass at a stop signal, or (the workers were interrupted) after the last
        ping a worker matched."""
        if self.limit is not None:
            return raw.topic == self.sonar_topic and self.k + 1 >= self.limit
        sig = self.stop()
        if sig:
            self.data.interrupted = str(sig)
        return bool(sig)

    def _close_writer(self) -> None:
        if self.writer is None:
            return
        if self.data.interrupted:
            self.writer.set_custom_data(REPLAY_STATUS, "interrupted")
        self.writer.close()

    def seen(self, raw: RawMessage) -> None:
        self.data.messages[raw.topic] += 1
        self.span[0] = raw.log_ns if self.span[0] is None else self.span[0]
        self.span[1] = raw.log_ns
        if raw.topic in self.copied:
            self.writer.write_raw(raw.topic, raw.log_ns, raw.data)

    def stamped(self, topic: str, ns: int) -> None:
        prev = self.last_stamp.get(topic)
        if prev is not None and ns < prev:
            self.data.stamp_backwards[topic] += 1
        self.last_stamp[topic] = ns if prev is None else max(prev, ns)

    def undecodable(self, role: str, raw: RawMessage, exc: Exception) -> None:
        self.data.bad_messages[f"{role}_undecodable"] += 1
        if role == "sonar":  # still a ping: its outcome says why
            self.held.add(math.nan, HeldPing(self.k, raw, None, 0, exc))

    def bad_message(self, role: str, m: Message, exc: Exception) -> None:
        self._bad(role, m.raw, m.ns, exc)

    def _bad(self, role: str, raw: RawMessage, ns: int, exc: Exception) -> None:
        self.data.bad_messages[f"{role}_bad_message"] += 1
        if len(self.data.warnings) < _MAX_MESSAGE_WARNINGS:
            self.data.warnings.append(f"{raw.topic} message at {ns * 1e-9:.3f} s: {exc}")

    # ------------------------------------------------------------------ the roles
    def on_sonar(self, m: Message) -> None:
        self.held.add(msgs.stamp_or_nan(m.msg), HeldPing(self.k, m.raw, m.msg, m.ns))

    def on_ins(self, m: Message) -> None:
        super().on_ins(m)
        if m.odom is not None:
            self._ins_row(m.odom)

    def _ins_row(self, od: msgs.OdomArrays) -> None:
        """Record an INS sample for the statistics: only a finite stamp and a plausible
        position (:func:`bathy_fix.core.pipeline.plausible_position`; a corrupted message
        must not become a 1e91 m error in the summary)."""
        if not (math.isfinite(od.t) and plausible_position(od.position)):
            self.data.bad_messages["ins_implausible"] += 1
            return
        pc = od.pose_covariance
        self.rows["ins"].append((od.t, *od.position, pc[0, 0], pc[1, 1]))

    def on_truth(self, m: Message) -> None:
        o = msgs.odom_to_arrays(m.msg)
        if not (math.isfinite(o.t) and plausible_position(o.position)):
            self.data.bad_messages["truth_implausible"] += 1
            return
        self.rows["truth"].append((o.t, *o.position))

    def on_depth(self, m: Message) -> None:
        e = self.ekf_params
        dp = msgs.depth_from_pose(m.msg, e.map_frame, e.depth_sigma_default)
        if isinstance(dp, str):
            self.data.bad_messages[f"depth_{dp}"] += 1
        else:
            self.runner.add_depth(dp)

    def on_ekf_ins(self, m: Message) -> None:
        """Feed one INS message to the EKF; write (and in closed loop, feed) its outputs."""
        od = m.odom if m.odom is not None else msgs.odom_to_arrays(m.msg)
        if not self.pipeline_ins:  # older closed-loop form: the INS feeds only the EKF
            self._ins_row(od)
        t0 = time.perf_counter()
        s = msgs.ins_from_arrays(od, m.msg.header, self.ekf_params.map_frame)
        if isinstance(s, str):
            self.data.bad_messages[f"ekf_ins_{s}"] += 1
        states = [] if isinstance(s, str) else self.runner.add_ins(s)
        self.clock["ekf"] += time.perf_counter() - t0
        for st in states:
            self._ekf_output(st, m.raw)

    def _ekf_output(self, st: Any, raw: RawMessage) -> None:
        """Record one EKF state, write it as /odometry/filtered and, in closed loop, feed it
        to the pipeline as fix_node would receive it."""
        self.rows["ekf"].append((st.t, *st.position, *st.pose_covariance[:3, :3].reshape(-1)))
        message = outgoing.filtered_odometry(st, self.params.map_frame,
                                             self.ekf_params.base_frame_id)
        if self.writer is None and self.loop_role is None:
            return
        om = to_rosbags(message)
        if self.writer is not None:
            log_ns = max(raw.log_ns, msgs.stamp_ns(om.header.stamp))
            self.writer.write(self.ekf_params.odom_topic, log_ns, om)
        if self.loop_role == "prior":  # what fix_node receives on prior_topic
            self.feed.prior(om)
        elif self.loop_role == "ins":  # ... on ins_topic = /odometry/filtered (older form)
            self.feed.ins(om)

    # ------------------------------------------------------------------ the pings
    def match(self, ping: HeldPing) -> None:
        try:
            o = self._outcome(ping)
            self.data.outcomes.append(o)
            if ping.error is None:
                if self.bar is not None:
                    self.bar.update(1)
                self._fuse(o, ping)
        except (BathyFixError, ValueError) as err:
            self._bad("sonar", ping.raw, ping.ns, err)

    def _outcome(self, ping: HeldPing) -> Any:
        """The ping's PingOutcome: why it did not decode, the worker's, or the pipeline's."""
        if ping.error is not None:
            return self.pipe.reject(math.nan, "bad_message", f"undecodable message: "
                                    f"{ping.error}")
        if self.precomputed is not None:
            o = self.precomputed.get(ping.k)
            if o is None and self.data.interrupted:
                o = self.pipe.reject(ping.ns * 1e-9, "interrupted", "not matched: the replay "
                                     "was interrupted before a worker reached this ping")
            elif o is None:
                o = self.pipe.reject(ping.ns * 1e-9, "bad_message", "ping lost by a worker")
            return o
        t0 = time.perf_counter()
        o = self.feed.sonar(ping.msg, self.kind)
        self.clock["pipeline"] += time.perf_counter() - t0
        return o

    def _fuse(self, o: Any, ping: HeldPing) -> None:
        """An ok fix: write it at the ping's log time and fuse it at its stamp."""
        from ..core.ekf_runner import FixSample

        if not o.ok:
            return
        message = outgoing.fix(o, ping.ns, self.params.map_frame)
        if message is None:
            return
        if self.writer is not None:
            self.writer.write_message(self.params.fix_topic, ping.raw.log_ns, message)
            self.writer.write_message(self.params.fix_info_topic, ping.raw.log_ns,
                                      outgoing.fix_info(o, ping.ns, self.params.map_frame))
        if self.runner is not None:
            t0 = time.perf_counter()
            self.runner.add_fix(FixSample(o.stamp, o.fix.position, o.fusion_covariance()))
            self.clock["ekf"] += time.perf_counter() - t0

    # ------------------------------------------------------------------ the end
    def _finish(self) -> None:
        """Put the tracks, the counters and the input warnings into ``data``."""
        data = self.data
        data.wall["pipeline"] = self.clock["pipeline"]
        data.wall["ekf"] = self.clock["ekf"]
        data.ins = np.array(self.rows["ins"], dtype=float).reshape(-1, 6)
        data.truth = np.array(self.rows["truth"], dtype=float).reshape(-1, 4)
        data.ekf = np.array(self.rows["ekf"], dtype=float).reshape(-1, 13)
        data.ekf_diagnostics = self.runner.diagnostics() if self.runner is not None else None
        data.pipeline_counters = self.pipe.counters()
        if self.precomputed is not None:  # ping outcomes come from the workers
            c = self.worker_counters or _counted(data.outcomes)
            data.pipeline_counters.update(outcomes=c["outcomes"], statuses=c["statuses"])
            data.pipeline_counters["inputs"].update(c["pings"])
        if data.interrupted:
            total = "" if self.n_pings is None else f" of {self.n_pings}"
            data.warnings.append(f"interrupted ({data.interrupted}) after {len(data.outcomes)}"
                                 f"{total} pings: the outputs hold what was processed")
        for key, why in self.feed.dropped_why.items():
            data.warnings.append(f"{data.bad_messages[key]} message(s) dropped ({key}): "
                                 + why.removesuffix(": dropped"))
        if self.feed.frame_mismatch:
            data.warnings.append("frame ids differ from the parameters (used anyway unless "
                                 "strict_frames): " + ", ".join(
                                     f"{k} x{v}" for k, v in self.feed.frame_mismatch.items()))
        for topic, n in data.stamp_backwards.items():
            data.warnings.append(f"{topic}: {n} message(s) stamped earlier than the previous "
                                 "one (out of order; the pipeline rejects such pings and INS "
                                 "samples and counts them)")
        if self.span[0] is not None:
            data.bag_span = (self.span[0] * 1e-9, self.span[1] * 1e-9)
