"""Offline replay: run the fix node's per-ping code (and the EKF node's filter) over a rosbag2.

``bathy_fix replay BAG --out OUT`` (:func:`replay`) reads any rosbag2 with the topics of
DESIGN.md section 5 -- from ``bathy_fix simulate`` or recorded with ``ros2 bag record`` -- and
feeds its messages in log-time order to exactly what the nodes run:

* :class:`bathy_fix.core.pipeline.FixPipeline` (configured by the ``fix_node`` parameters,
  :mod:`bathy_fix.params`), each message read by :mod:`bathy_fix.msgconv` and dispatched by
  :class:`bathy_fix.feed.SensorFeed` as in ``fix_node`` (frame checks, DVL status,
  malformed scans rejected and counted);
* :class:`bathy_fix.core.ekf_runner.EkfRunner` (the ``ekf_node`` parameters,
  :mod:`bathy_fix.ekf_params`), fed the INS odometry (:mod:`bathy_fix.ekf_msgconv`), every
  ok fix at its ping stamp, and the depth topic when ``depth_topic`` is set.

Outputs in OUT: ``bag/`` (every input topic copied, plus ``/bathy_fix/fix``
PoseWithCovarianceStamped and ``/odometry/filtered`` Odometry; same storage as the input),
``summary.json`` (:func:`bathy_fix.bag.summary.summarize`) and ``report.png``
(:mod:`bathy_fix.bag.report`).  Whatever could be processed is written even when reading
stops early (a truncated bag) or is interrupted.

Look-ahead: a ping is matched with the sensor state at its own stamp (the pipeline's rule,
:mod:`bathy_fix.core.pipeline` "Time alignment"), so replay holds each ping, in bag order,
until :meth:`FixPipeline.ping_waits_for` names no stream, with the bag's log time as the
clock: every stream the ping uses has a sample at or after its stamp (a DVL altitude written
after its scan, the next INS sample, the EKF state after it in closed loop), or the bag's
log time has passed the last moment a later sample could be used -- ``dvl_max_age`` after the
stamp for the DVL, ``ins_max_gap`` after the newest sample (and at least
``ins_max_extrapolation`` after the stamp) for the INS / IMU / prior.  Pings past that are
released before the next message is fed, so a message logged beyond the horizon is never
used; at the end of the bag every held ping is released.  The rule depends on the stamps,
the log times and the samples only, not on the arrival order between topics.  (Stamps far
behind the log times, from another clock, make every ping due at once: it is then matched
on arrival, with the samples logged before it.)

Closed loop (:func:`is_closed_loop`: fix_node's ``prior_topic``, or in the older form its
``ins_topic``, is the EKF's ``odom_topic``): every state the inline EKF publishes is fed to
the pipeline as the Odometry fix_node would receive on that topic, so each fix's prior is the
filter's posterior; the look-ahead then holds a ping until a state at or after its stamp
exists (the prior brackets it), and its fix is fused at its stamp.  With ``prior_topic`` the
attitude and motion come from the bag's INS (``ins_topic``).  Pings depend on the fixes
before them: one job.

Parallel replay (``jobs > 1``): pings are independent given the INS / DVL / IMU / prior
streams, so worker processes (spawned) each read the bag, feed every such message to their
own FixPipeline and process every ``jobs``-th ping under the same look-ahead (the rule is
monotone in the stamp, so a worker holding only its own pings releases each at the same
message as the single pipeline would); the main process then makes the sequential pass (bag
copy, EKF, outputs) with those outcomes.  Ping-stamp order checks are replicated so that the
outcomes equal those of a single pipeline.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import ekf_msgconv, msgconv
from ..errors import BagError, BathyFixError, ConfigError
from ..feed import SensorFeed, fix_pose, stamp_or_nan
from ..params import check_closed_loop, resolve_scan_intensities
from . import messages as m
from .reader import BagReader
from .writer import SCAN_INTENSITIES_KEY, SIMULATOR_KEY, BagWriter, sensor_qos

__all__ = ["REPLAY_MARKER", "ReplayData", "ReplayOptions", "auto_jobs",
           "declared_scan_intensities", "is_closed_loop", "is_replay_output", "replay",
           "replay_roles", "required_topics", "topic_roles"]

#: with ``jobs=0`` (auto), bags with fewer pings than this are replayed in process (starting
#: workers costs a few seconds).
AUTO_JOBS_MIN_PINGS = 200

#: custom_data key of a replay's output bag (its value: the input bag).
REPLAY_MARKER = "bathy_fix.replay_of"


def auto_jobs(n_pings: int | None) -> int:
    """Worker processes of ``jobs=0``: 1 for bags of fewer than AUTO_JOBS_MIN_PINGS pings,
    else the CPUs that are idle now (usable CPUs minus the 1-minute load average, rounded),
    at least 1 and at most 4.

    Workers pay off only on idle cores: a worker starts in ~2.6 s here (spawn, imports,
    numba caches), and a single process already runs the search lattice on every numba
    thread.  Measured on 2 shared cores (bench/replay_speed.py, 300 pings): 10.8 s with 2
    jobs against 11.9 s with 1 when quiet, 30.0 s against 19.3 s at load 3.
    """
    if n_pings is not None and n_pings < AUTO_JOBS_MIN_PINGS:
        return 1
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        cpus = os.cpu_count() or 1
    try:
        idle = cpus - os.getloadavg()[0]
    except OSError:  # pragma: no cover - no load average
        idle = cpus
    return max(1, min(4, cpus, int(idle + 0.5)))


def declared_scan_intensities(bag: str | os.PathLike) -> str | None:
    """What ``bag``'s metadata.yaml declares its LaserScan intensities to be
    (``bathy_fix.scan_intensities``, or 'relative_amplitude' for any bag written by
    ``bathy_fix simulate``), None when it declares nothing (a recording, a bare storage file).
    A replay's output bag carries its input's declaration (it copies the input's scans)."""
    import yaml

    meta = Path(bag) / "metadata.yaml"
    try:
        doc = yaml.safe_load(meta.read_text())
        custom = doc["rosbag2_bagfile_information"].get("custom_data") or {}
    except (OSError, yaml.YAMLError, TypeError, KeyError, AttributeError):
        return None
    if not isinstance(custom, dict):
        return None
    if SCAN_INTENSITIES_KEY in custom:
        return str(custom[SCAN_INTENSITIES_KEY])
    return "relative_amplitude" if custom.get(SIMULATOR_KEY) == "bathy_fix.core.sim" else None


def is_replay_output(bag_dir: str | os.PathLike) -> bool:
    """True when ``bag_dir`` is the output bag of an earlier replay (safe to replace)."""
    meta = Path(bag_dir) / "metadata.yaml"
    try:
        return REPLAY_MARKER in meta.read_text()
    except OSError:
        return False

SCAN, POINTS, ODOM, RANGE, IMU = (m.LASER_SCAN, "sensor_msgs/msg/PointCloud2", m.ODOMETRY,
                                  m.RANGE, m.IMU)


@dataclass
class ReplayOptions:
    """How to replay.

    Attributes
    ----------
    params : FixNodeParams (``bathy_fix.params``); None = defaults
    ekf_params : EkfNodeParams (``bathy_fix.ekf_params``); None = defaults
    ekf : run the EKF and write /odometry/filtered
    truth_topic : ground-truth nav_msgs/Odometry (simulated bags); '' = none
    bmap : a BathymetryMap to use instead of loading ``params.map_path``
    jobs : worker processes for the pings (1 = in process; 0 = auto, :func:`auto_jobs`: the
        idle CPUs, at most 4, for bags of at least AUTO_JOBS_MIN_PINGS pings, else 1); a
        closed loop (:func:`is_closed_loop`) always runs in process
    progress : tqdm progress bar on stderr
    write_bag, write_report : produce OUT/bag and OUT/report.png
    storage : output bag storage ("mcap" / "sqlite3"); None = as the input
    """

    params: Any = None
    ekf_params: Any = None
    ekf: bool = True
    truth_topic: str = "/ground_truth/odom"
    bmap: Any = None
    jobs: int = 1
    progress: bool = True
    write_bag: bool = True
    write_report: bool = True
    storage: str | None = None


@dataclass
class ReplayData:
    """Everything a replay produced, for the summary and the report (arrays in SI units).

    Attributes
    ----------
    outcomes : list of PingOutcome, in bag order
    ins : (N, 1 + 3 + 2) t, position, horizontal variances (x, y) of the INS
    truth : (M, 4) t, position of the ground truth (empty without truth)
    ekf : (K, 1 + 3 + 9) t, position, position covariance (row-major) of the EKF outputs
    ekf_diagnostics : dict or None, :meth:`EkfRunner.diagnostics`
    pipeline_counters : dict, :meth:`FixPipeline.counters` (merged over workers)
    messages : Counter topic -> messages read
    stamp_backwards : Counter topic -> header stamps older than the previous on that topic
    bad_messages : Counter role -> messages that did not convert
    warnings : list of str
    closed_loop : bool, the fixes' prior was the EKF's output (:func:`is_closed_loop`)
    scan_intensities : the fix node's ``scan_intensities`` as used ('auto' resolved)
    scan_intensities_declared : what the bag's metadata declares them to be, or None
    truncated : str or None
    wall : dict stage -> seconds
    bag_span : (start, end) s of the log times read
    """

    outcomes: list = field(default_factory=list)
    ins: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    truth: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    ekf: np.ndarray = field(default_factory=lambda: np.zeros((0, 13)))
    ekf_diagnostics: dict | None = None
    pipeline_counters: dict = field(default_factory=dict)
    messages: Counter = field(default_factory=Counter)
    stamp_backwards: Counter = field(default_factory=Counter)
    bad_messages: Counter = field(default_factory=Counter)
    warnings: list = field(default_factory=list)
    truncated: str | None = None
    wall: dict = field(default_factory=dict)
    bag_span: tuple = (math.nan, math.nan)
    bag_path: str = ""
    map_source: str = ""
    map_bounds: tuple = ()
    params: Any = None
    jobs: int = 1
    closed_loop: bool = False
    scan_intensities: str = "ignore"
    scan_intensities_declared: str | None = None


# ----------------------------------------------------------------------------- topics
def required_topics(params, truth_topic: str = "") -> dict[str, tuple[str, str, bool]]:
    """role -> (topic, message type, required) for a replay with ``params``."""
    roles: dict[str, tuple[str, str, bool]] = {}
    if params.sonar_input == "points":
        roles["sonar"] = (params.points_topic, POINTS, True)
    else:
        roles["sonar"] = (params.scan_topic, SCAN, True)
    roles["ins"] = (params.ins_topic, ODOM, True)
    roles["dvl"] = (params.dvl_topic, RANGE, bool(params.require_dvl))
    if params.imu_topic:
        roles["imu"] = (params.imu_topic, IMU, True)
    if params.prior_topic:
        roles["prior"] = (params.prior_topic, ODOM, True)
    if truth_topic:
        roles["truth"] = (truth_topic, ODOM, False)
    return roles


def topic_roles(roles: dict[str, tuple[str, str, bool]]) -> dict[str, tuple[str, ...]]:
    """topic -> the roles its messages play (one topic may feed several: /ins/odom is both
    the fix pipeline's INS and the EKF's)."""
    out: dict[str, tuple[str, ...]] = {}
    for role, (topic, _, _) in roles.items():
        out[topic] = out.get(topic, ()) + (role,)
    return out


def is_closed_loop(params, ekf_params) -> bool:
    """True when the fix node's prior is the EKF's output (``prior_topic``, or in the older
    form ``ins_topic``, equal to its ``odom_topic``): the prior of every fix is then the
    filter's posterior, as on a vehicle where fix_node subscribes to ekf_node's
    ``/odometry/filtered``."""
    return ekf_params.odom_topic in (params.prior_topic, params.ins_topic)


def _loop_role(params, ekf_params) -> str:
    """The pipeline role the EKF's output feeds in closed loop: 'prior' or (older) 'ins'."""
    return "prior" if params.prior_topic == ekf_params.odom_topic else "ins"


def replay_roles(params, ekf_params, ekf: bool, truth_topic: str = ""
                 ) -> dict[str, tuple[str, str, bool]]:
    """role -> (topic, type, required) of a replay: the fix pipeline's inputs
    (:func:`required_topics`) plus the EKF's INS input (role ``ekf_ins``) and depth.

    Closed loop (:func:`is_closed_loop`): the pipeline's ``prior`` role (older form: its
    ``ins`` role) is not read from the bag (the replay's own EKF output feeds it); with
    ``prior_topic`` the bag needs only ``ins_topic`` (the INS), the sonar and the DVL.

    Raises
    ------
    ConfigError
        Closed loop without the EKF; the older form without ``imu_topic``.
    """
    roles = required_topics(params, truth_topic)
    if is_closed_loop(params, ekf_params):
        role = _loop_role(params, ekf_params)
        topic = roles[role][0]
        if role == "ins" and params.prior_topic:
            raise ConfigError(f"fix_node ins_topic {topic!r} is the EKF's output while "
                              f"prior_topic {params.prior_topic!r} gives the prior: ins_topic "
                              "must be the INS (its attitude and motion)")
        if not ekf:
            raise ConfigError(f"fix_node {role}_topic {topic!r} is the EKF's output (closed "
                              f"loop): the replay needs the EKF (drop --no-ekf) or a "
                              f"{role.upper()} topic in the bag")
        check_closed_loop(params)
        del roles[role]
    if ekf:
        roles["ekf_ins"] = (ekf_params.ins_topic, ODOM, True)
        if ekf_params.depth_topic:
            roles["depth"] = (ekf_params.depth_topic, m.POSE_COV_STAMPED, False)
    return roles


def _check_topics(reader: BagReader, roles: dict[str, tuple[str, str, bool]]) -> list[str]:
    """Raise BagError for missing required topics or wrong types; warnings for the rest."""
    missing, wrong, notes = [], [], []
    seen = set()
    for role, (topic, mtype, req) in roles.items():
        if topic in seen:  # one topic, several roles: report it once
            continue
        seen.add(topic)
        t = reader.topics.get(topic)
        if t is None:
            if req:
                missing.append(f"{topic} ({mtype}, {role})")
            elif role != "truth":
                notes.append(f"optional topic {topic} ({role}) is not in the bag")
            continue
        if t.msgtype != mtype:
            wrong.append(f"{topic} has type {t.msgtype}, the {role} input needs {mtype}")
        elif t.count == 0:
            (missing if req else notes).append(f"{topic} ({mtype}, {role}) has no messages")
    if missing or wrong:
        parts = []
        if missing:
            parts.append("missing topics: " + "; ".join(missing))
        if wrong:
            parts.append("unsupported message types: " + "; ".join(wrong))
        raise BagError(f"{reader.path}: cannot replay: {'. '.join(parts)}. The bag has: "
                       f"{reader.describe_topics()}. Topic names are fix_node parameters "
                       "(scan_topic, ins_topic, dvl_topic, imu_topic): set them with --params")
    return notes


# ----------------------------------------------------------------------------- feeding
class _Feeder(SensorFeed):
    """Message dispatch as fix_node's callbacks do it (:class:`bathy_fix.feed.SensorFeed`),
    counting dropped messages and frame mismatches into the replay's data."""

    def __init__(self, pipe, params, roles, data: ReplayData) -> None:
        super().__init__(pipe, params)
        self.p, self.data = params, data
        self.topic_roles = topic_roles(roles)
        self.frame_mismatch: Counter = Counter()

    def on_frame_mismatch(self, kind: str, got: str, expected: str) -> None:
        self.frame_mismatch[kind] += 1

    def on_dropped(self, key: str, text: str | None) -> None:
        self.data.bad_messages[key] += 1

    def reaches_pipeline(self, frame: str) -> bool:
        """False when strict_frames drops a ping of this frame before the pipeline."""
        return not (self.p.strict_frames and self.p.sonar_frame_id
                    and frame != self.p.sonar_frame_id)


def _make_pipeline(bmap, params):
    from ..core.pipeline import FixPipeline

    return FixPipeline(bmap, params.pipeline_config())


class _LookAhead:
    """Pings held in bag order until the pipeline is ready for them (module docstring).

    ``add(t, item)`` queues a ping stamped ``t`` (NaN: due at once, behind the others);
    ``due(now)`` pops, oldest first, the items whose ping is ready at log time ``now`` (s;
    ``math.inf`` at the end of the bag: all of them).  Release is strictly first in, first
    out: a later ping needs later samples, so it is never ready before an earlier one.
    """

    def __init__(self, pipe) -> None:
        self.pipe = pipe
        self.items: deque = deque()

    def add(self, t: float, item: Any) -> None:
        self.items.append((t, item))

    def due(self, now: float) -> list:
        out = []
        while self.items and self.pipe.ping_ready(self.items[0][0], now):
            out.append(self.items.popleft()[1])
        return out


# ----------------------------------------------------------------------------- workers
_WORK: dict[str, Any] = {}


def _init_worker(bag, params, roles, jobs, bmap, counter) -> None:
    """Pool initializer (spawned processes: nothing is inherited but these arguments)."""
    try:  # share the cores among the workers instead of oversubscribing them
        import numba

        numba.set_num_threads(max(1, numba.config.NUMBA_NUM_THREADS // jobs))
    except (ImportError, ValueError):  # pragma: no cover
        pass
    _WORK.update(bag=bag, params=params, roles=roles, jobs=jobs, bmap=bmap, counter=counter)


def _worker(w: int) -> tuple[list, dict]:
    """Process the pings k with k % jobs == w under the look-ahead of the sequential pass;
    returns ([(k, outcome)], pipeline counters)."""
    bag, params, roles, jobs, bmap, counter = (_WORK[k] for k in (
        "bag", "params", "roles", "jobs", "bmap", "counter"))
    data = ReplayData()
    pipe = _make_pipeline(bmap, params)
    feed = _Feeder(pipe, params, roles, data)
    sonar_topic = roles["sonar"][0]
    kind = "points" if params.sonar_input == "points" else "scan"
    want = {roles[r][0] for r in ("sonar", "ins", "dvl", "imu", "prior") if r in roles}
    out: list = []
    held = _LookAhead(pipe)

    def match(item) -> None:
        k, msg, arrays, counts, running = item
        t = arrays.t if arrays is not None else math.nan
        last = pipe.last_ping_stamp
        if counts and t <= running and (last is None or t > last):
            why = "duplicate_stamp" if t == running else "stamp_backwards"
            o = pipe.reject(t, why, f"ping stamp {t:.6f} s is not after the previous "
                            f"ping's ({running:.6f} s)")
        else:
            o = feed.sonar(msg, kind, arrays)
        out.append((k, o))
        with counter.get_lock():
            counter.value += 1

    def release(now: float) -> None:
        for item in held.due(now):
            try:
                match(item)
            except (BathyFixError, ValueError):
                continue  # counted by the main pass

    k = -1
    running = -math.inf
    with BagReader(bag) as reader:
        for raw in reader.messages(want):
            now = raw.log_ns * 1e-9
            release(now)  # before the message: pings whose horizon the bag has passed
            if raw.topic == sonar_topic:
                k += 1
            try:
                msg = BagReader.deserialize(raw.data, raw.msgtype)
                m.stamp_ns(msg.header.stamp)
            except Exception:  # noqa: BLE001 - the main pass records undecodable messages
                continue
            try:
                if raw.topic == sonar_topic:
                    try:
                        arrays = feed.convert_sonar(msg, kind)
                    except msgconv.MessageError:
                        arrays = None
                    t = arrays.t if arrays is not None else math.nan
                    # stamps that the single pipeline would have remembered (passed the
                    # conversion and the frame gate, finite)
                    counts = (arrays is not None and math.isfinite(t)
                              and feed.reaches_pipeline(arrays.frame_id))
                    if k % jobs == w:
                        held.add(stamp_or_nan(msg), (k, msg, arrays, counts, running))
                    if counts:
                        running = max(running, t)
                else:
                    for role in feed.topic_roles.get(raw.topic, ()):
                        if role == "ins":
                            feed.ins(msg)
                        elif role == "dvl":
                            feed.dvl(msg)
                        elif role == "imu":
                            feed.imu(msg)
                        elif role == "prior":
                            feed.prior(msg)
            except (BathyFixError, ValueError):
                pass  # counted by the main pass
            release(now)
        release(math.inf)
    return out, pipe.counters()


def _parallel_outcomes(bag: Path, params, roles, jobs: int, bmap, progress, n_pings) -> tuple:
    # spawn, not fork: a forked child of a process that has run numba / threads can deadlock
    ctx = mp.get_context("spawn")
    counter = ctx.Value("i", 0)
    bar = _bar(progress, n_pings, "ping")
    try:
        with ctx.Pool(jobs, initializer=_init_worker,
                      initargs=(str(bag), params, roles, jobs, bmap, counter)) as pool:
            res = pool.map_async(_worker, range(jobs))
            last = 0
            while not res.ready():
                res.wait(0.25)
                if bar is not None:
                    v = counter.value
                    bar.update(v - last)
                    last = v
            results = res.get()
        if bar is not None:
            bar.update(counter.value - last)
    finally:
        if bar is not None:
            bar.close()
    outcomes: dict[int, Any] = {}
    counters = {"outcomes": Counter(), "statuses": Counter(), "pings": Counter()}
    for out, c in results:
        outcomes.update(dict(out))
        counters["outcomes"].update(c["outcomes"])
        counters["statuses"].update(c["statuses"])
        # per-ping input counts (how the DVL was aligned): only the workers see the pings
        counters["pings"].update({key: n for key, n in c["inputs"].items()
                                  if key.startswith("ping_")})
    return outcomes, {key: dict(v) for key, v in counters.items()}


def _bar(progress, total, unit):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, desc="replay", dynamic_ncols=True, mininterval=0.5,
                smoothing=0.1)


# ----------------------------------------------------------------------------- replay
def _load_params(options: ReplayOptions):
    from .. import ekf_params as ep
    from .. import params as fp

    p = options.params if options.params is not None else fp.validate({})
    e = options.ekf_params if options.ekf_params is not None else ep.validate({})
    return p, e


def _fix_msg(out, stamp_ns: int, frame: str):
    pose = fix_pose(out)
    if pose is None:
        return None
    pos, q, cov = pose
    return m.pose_cov_stamped_msg(stamp_ns, frame, pos, q, cov)


def _odom_msg(state, frame: str, child: str):
    ns = int(round(state.t * 1e9))
    return m.odometry_msg(ns, frame, child, state.position, state.orientation,
                          state.pose_covariance, state.velocity_body,
                          state.angular_velocity_body, state.twist_covariance)


def replay(bag: str | os.PathLike, out: str | os.PathLike,
           options: ReplayOptions | None = None) -> ReplayData:
    """Replay ``bag`` into ``out`` (see the module docstring).

    Returns
    -------
    ReplayData (also summarised in ``out/summary.json``).

    Raises
    ------
    BagError
        ``bag`` is not a rosbag2, lacks a required topic or has a wrong message type on one
        (the message names what is missing and what the bag has); ``out/bag`` exists.
    MapError, ConfigError
        The map does not load; a parameter is invalid.
    """
    from . import summary as summ

    opts = options or ReplayOptions()
    params, ekf_params = _load_params(opts)
    bag = Path(bag)
    out = Path(out)
    declared = declared_scan_intensities(bag)
    params = resolve_scan_intensities(params, declared)
    data = ReplayData(bag_path=str(bag), params=params, jobs=int(opts.jobs),
                      scan_intensities=params.scan_intensities,
                      scan_intensities_declared=declared)
    t_all = time.perf_counter()
    bmap = None
    reader = BagReader(bag)
    try:
        roles = replay_roles(params, ekf_params, opts.ekf, opts.truth_topic)
        data.warnings += _check_topics(reader, roles)
        if reader.truncated:
            data.warnings.append(reader.truncated)
        out.mkdir(parents=True, exist_ok=True)
        if opts.write_bag and (out / "bag").exists():
            raise BagError(f"{out / 'bag'} exists already: remove it or choose another --out")
        t0 = time.perf_counter()
        bmap = opts.bmap if opts.bmap is not None else params.load_map()
        data.map_source, data.map_bounds = str(bmap.source), tuple(bmap.bounds)
        data.wall["map_load"] = time.perf_counter() - t0
        _run(reader, bag, out, opts, params, ekf_params, roles, bmap, data)
    finally:
        data.truncated = reader.truncated
        reader.close()
        data.wall["total"] = time.perf_counter() - t_all
    _coverage_warning(data)
    s = summ.summarize(data, bmap)
    (out / "summary.json").write_text(json.dumps(s, indent=2, allow_nan=False) + "\n")
    if opts.write_report:
        t0 = time.perf_counter()
        from .report import write_report

        try:
            write_report(data, bmap, out / "report.png", params)
        except Exception as exc:  # noqa: BLE001 - the report must not lose the replay
            data.warnings.append(f"report.png could not be drawn: {type(exc).__name__}: {exc}")
        data.wall["report"] = time.perf_counter() - t0
    return data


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


def _run(reader: BagReader, bag: Path, out: Path, opts: ReplayOptions, params, ekf_params,
         roles, bmap, data: ReplayData) -> None:
    from ..core.ekf_runner import EkfRunner, FixSample

    sonar_topic = roles["sonar"][0]
    n_pings = reader.topics[sonar_topic].count
    jobs = data.jobs
    if jobs <= 0:
        jobs = auto_jobs(n_pings)
    closed = opts.ekf and is_closed_loop(params, ekf_params)
    if closed and jobs > 1:
        if data.jobs > 1:  # asked for explicitly (0 = auto says nothing)
            data.warnings.append(f"closed loop (ins_topic {params.ins_topic} = the EKF's "
                                 f"output): every prior depends on the previous fixes, so the "
                                 f"pings are matched in sequence: {jobs} jobs -> 1")
        jobs = 1
    data.jobs = jobs
    data.closed_loop = closed
    precomputed = counters = None
    if jobs > 1:
        t0 = time.perf_counter()
        precomputed, counters = _parallel_outcomes(bag, params, roles, jobs, bmap,
                                                   opts.progress, n_pings)
        data.wall["pings_parallel"] = time.perf_counter() - t0
    pipe = _make_pipeline(bmap, params)
    feed = _Feeder(pipe, params, roles, data)
    runner = EkfRunner(ekf_params.runner_config()) if opts.ekf else None
    kind = "points" if params.sonar_input == "points" else "scan"
    writer = None
    fix_topic, odom_topic = params.fix_topic, ekf_params.odom_topic
    map_frame, base_frame = params.map_frame, ekf_params.base_frame_id
    if opts.write_bag:
        writer = BagWriter(out / "bag", opts.storage or reader.storage)
        writer.open()
        writer.set_custom_data(REPLAY_MARKER, str(bag))
        if data.scan_intensities_declared:  # the copied scans keep what they are
            writer.set_custom_data(SCAN_INTENSITIES_KEY, data.scan_intensities_declared)
        for t in reader.topics.values():
            if t.name in (fix_topic, odom_topic):
                data.warnings.append(f"input topic {t.name} is replaced by the replay's output")
                continue
            if t.msgtype in m.typestore().types:
                writer.add_topic(t.name, t.msgtype)
            elif t.msgdef and t.rihs01:
                writer.add_topic(t.name, t.msgtype, msgdef=t.msgdef, rihs01=t.rihs01)
            else:
                data.warnings.append(f"input topic {t.name} ({t.msgtype}) not copied: type "
                                     "unknown to the Jazzy typestore")
        writer.add_topic(fix_topic, m.POSE_COV_STAMPED, qos=sensor_qos(reliable=True))
        if runner is not None:
            writer.add_topic(odom_topic, m.ODOMETRY, qos=sensor_qos(reliable=True))
    copied = set(writer.counts) if writer is not None else set()
    ins_rows, truth_rows, ekf_rows = [], [], []
    last_stamp: dict[str, int] = {}
    span = [None, None]
    bar = _bar(opts.progress and jobs == 1, n_pings, "ping")
    k = -1
    t_loop = time.perf_counter()
    clock = {"pipe": 0.0, "ekf": 0.0}
    # The look-ahead (module docstring): every ping waits in bag order until the pipeline
    # has the samples after its stamp or the log time is past their horizon; in closed loop
    # the EKF's states are one of those streams, so a ping waits until a state at or after
    # its stamp exists, and its fix is fused at its own stamp (the EKF replays its history).
    held = _LookAhead(pipe)
    loop_role = _loop_role(params, ekf_params) if closed else None

    def ping(raw, msg, ns, exc) -> None:
        """Match one sonar message (exc: why it did not decode) and fuse its fix."""
        nonlocal k
        k += 1
        if exc is not None:
            o = pipe.reject(math.nan, "bad_message", f"undecodable message: {exc}")
            data.outcomes.append(o)
            return
        if precomputed is not None:
            o = precomputed.get(k)
            if o is None:
                o = pipe.reject(ns * 1e-9, "bad_message", "ping lost by a worker")
        else:
            t0 = time.perf_counter()
            o = feed.sonar(msg, kind)
            clock["pipe"] += time.perf_counter() - t0
        data.outcomes.append(o)
        if bar is not None:
            bar.update(1)
        if not o.ok:
            return
        fm = _fix_msg(o, ns, map_frame)
        if fm is None:
            return
        if writer is not None:
            writer.write(fix_topic, raw.log_ns, fm)
        if runner is not None:
            t0 = time.perf_counter()
            runner.add_fix(FixSample(o.stamp, o.fix.position, o.fix.covariance))
            clock["ekf"] += time.perf_counter() - t0

    def release(now_s: float) -> None:
        """Match the held pings that are ready at log time now_s (s), oldest first."""
        for raw, msg, ns, exc in held.due(now_s):
            try:
                ping(raw, msg, ns, exc)
            except (BathyFixError, ValueError) as err:
                data.bad_messages["sonar_bad_message"] += 1
                if len(data.warnings) < 50:
                    data.warnings.append(f"{raw.topic} message at {ns * 1e-9:.3f} s: {err}")

    def ekf_ins(raw, msg, od) -> None:
        """Feed one INS message to the EKF; write (and in closed loop, feed) its outputs."""
        if od is None:
            od = msgconv.odom_to_arrays(msg)
        if "ins" not in roles:  # older closed-loop form: the INS feeds only the EKF
            pc = od.pose_covariance
            ins_rows.append((od.t, *od.position, pc[0, 0], pc[1, 1]))
        t0 = time.perf_counter()
        s = ekf_msgconv.ins_from_arrays(od, msg.header, ekf_params.map_frame)
        states = [] if isinstance(s, str) else runner.add_ins(s)
        clock["ekf"] += time.perf_counter() - t0
        for st in states:
            ekf_rows.append((st.t, *st.position, *st.pose_covariance[:3, :3].reshape(-1)))
            om = _odom_msg(st, map_frame, base_frame)
            if writer is not None:
                writer.write(odom_topic, max(raw.log_ns, int(round(st.t * 1e9))), om)
            if loop_role == "prior":  # what fix_node receives on prior_topic
                feed.prior(om)
            elif loop_role == "ins":  # ... on ins_topic = /odometry/filtered (older form)
                feed.ins(om)

    try:
        for raw in reader.messages():
            release(raw.log_ns * 1e-9)  # pings whose horizon the bag has now passed
            data.messages[raw.topic] += 1
            span[0] = raw.log_ns if span[0] is None else span[0]
            span[1] = raw.log_ns
            if writer is not None and raw.topic in copied:
                writer.write_raw(raw.topic, raw.log_ns, raw.data)
            these = feed.topic_roles.get(raw.topic)
            if these is None:
                continue
            first = these[0]
            try:
                msg = BagReader.deserialize(raw.data, raw.msgtype)
                ns = m.stamp_ns(msg.header.stamp)
            except Exception as exc:  # noqa: BLE001 - a corrupt message is data, not a crash
                data.bad_messages[f"{first}_undecodable"] += 1
                if first == "sonar":
                    held.add(math.nan, (raw, None, 0, exc))
                    release(raw.log_ns * 1e-9)
                continue
            prev = last_stamp.get(raw.topic)
            if prev is not None and ns < prev:
                data.stamp_backwards[raw.topic] += 1
            last_stamp[raw.topic] = ns if prev is None else max(prev, ns)
            od = None
            for role in these:
                try:
                    if role == "sonar":
                        held.add(stamp_or_nan(msg), (raw, msg, ns, None))
                    elif role == "ins":
                        od = feed.ins(msg)
                        if od is not None:
                            pc = od.pose_covariance
                            ins_rows.append((od.t, *od.position, pc[0, 0], pc[1, 1]))
                    elif role == "ekf_ins":
                        ekf_ins(raw, msg, od)
                    elif role == "truth":
                        o = msgconv.odom_to_arrays(msg)
                        truth_rows.append((o.t, *o.position))
                    elif role == "depth":
                        dp = ekf_msgconv.depth_from_pose(msg, ekf_params.map_frame,
                                                         ekf_params.depth_sigma_default)
                        if isinstance(dp, str):
                            data.bad_messages[f"depth_{dp}"] += 1
                        else:
                            runner.add_depth(dp)
                    elif role == "dvl":
                        feed.dvl(msg)
                    elif role == "imu":
                        feed.imu(msg)
                    elif role == "prior":
                        feed.prior(msg)
                except (BathyFixError, ValueError) as exc:
                    data.bad_messages[f"{role}_bad_message"] += 1
                    if len(data.warnings) < 50:
                        data.warnings.append(f"{raw.topic} message at {ns * 1e-9:.3f} s: {exc}")
            release(raw.log_ns * 1e-9)
        release(math.inf)
    except KeyboardInterrupt:
        data.warnings.append("interrupted: outputs hold what was processed")
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
        data.wall["loop"] = time.perf_counter() - t_loop
        data.wall["pipeline"] = clock["pipe"]
        data.wall["ekf"] = clock["ekf"]
        data.ins = np.array(ins_rows, dtype=float).reshape(-1, 6)
        data.truth = np.array(truth_rows, dtype=float).reshape(-1, 4)
        data.ekf = np.array(ekf_rows, dtype=float).reshape(-1, 13)
        data.ekf_diagnostics = runner.diagnostics() if runner is not None else None
        data.pipeline_counters = pipe.counters()
        if counters is not None:  # ping outcomes come from the workers
            data.pipeline_counters.update(outcomes=counters["outcomes"],
                                          statuses=counters["statuses"])
            data.pipeline_counters["inputs"].update(counters["pings"])
        if feed.frame_mismatch:
            data.warnings.append("frame ids differ from the parameters (used anyway unless "
                                 "strict_frames): " + ", ".join(
                                     f"{k} x{v}" for k, v in feed.frame_mismatch.items()))
        for topic, n in data.stamp_backwards.items():
            data.warnings.append(f"{topic}: {n} message(s) stamped earlier than the previous "
                                 "one (out of order; the pipeline rejects such pings and INS "
                                 "samples and counts them)")
        if span[0] is not None:
            data.bag_span = (span[0] * 1e-9, span[1] * 1e-9)
