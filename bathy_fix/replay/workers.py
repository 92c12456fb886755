"""Parallel replay: the pings' outcomes from worker processes (``jobs > 1``).

Pings are independent given the INS / DVL / IMU / prior streams, so each worker process
(spawned) reads the bag, feeds every such message to its own FixPipeline and matches the
pings it claims under the same look-ahead (:class:`WorkerPass`, the sequential pass's loop
and dispatch: :class:`bathy_fix.replay.passes.Pass`).  The rule is monotone in the stamp, so
a worker releases each ping at the same message as the single pipeline would.  The pipeline
refuses a ping stamped at or before the previous one; a worker sees only the pings it
claimed, so it replays that check against every ping's stamp, and the outcomes equal a
single pipeline's.  The main process then makes the sequential pass (bag copy, EKF,
outputs) with these outcomes.

Balance: a worker claims a released ping unless a worker further on in the bag has already
claimed a later one (one shared counter, :meth:`WorkerPass.claim`): whichever worker is
ahead takes the next ping, and one that is behind (it started later, its core is shared
with another process, it drew costly pings) skips to the front at the price of feeding the
INS / DVL samples only.  A fixed share (every ``jobs``-th ping) finished one worker seconds
after the other: the processes started one after the other (each ``start`` waited for the
child to read the pickled map) and a loaded core slowed one worker alone.  The map now
reaches the workers through a queue once all of them are started, so they start together.
"""
from __future__ import annotations

import math
import multiprocessing as mp
import os
import queue as queue_mod
import signal
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any, Callable, NamedTuple

from ..bag.reader import BagReader
from ..errors import BagError, BathyFixError
from ..interfaces import messages as msgs
from .passes import Feeder, HeldPing, Message, Pass, make_pipeline, sonar_kind
from .topics import Roles

__all__ = ["AUTO_JOBS_MIN_PINGS", "PIPELINE_ROLES", "Outcomes", "WorkerPass", "auto_jobs",
           "cap_jobs", "parallel_outcomes", "progress_bar", "usable_cpus"]

#: with ``jobs=0`` (auto), bags with fewer pings than this are replayed in process (starting
#: workers costs a few seconds).
AUTO_JOBS_MIN_PINGS = 200

#: The roles a worker reads: the fix pipeline's inputs.
PIPELINE_ROLES = ("sonar", "ins", "dvl", "imu", "prior")


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask; the CPU count elsewhere)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def cap_jobs(jobs: int, n_pings: int | None) -> tuple[int, str | None]:
    """``jobs`` worker processes capped at the usable CPUs and at the pings; (jobs, why it
    was capped or None).

    Each worker is a whole pass over the bag (it reads every INS / DVL sample and matches
    its share of the pings), so workers beyond the CPUs only compete for them while each
    still pays its start-up and its read of the bag: 1,000 workers on 2 CPUs made no
    progress at all.
    """
    cpus = usable_cpus()
    cap = min(cpus, n_pings) if n_pings else cpus
    if jobs <= max(1, cap):
        return jobs, None
    cap = max(1, cap)
    why = f"{cpus} usable CPU{'s' if cpus > 1 else ''}" if cap == cpus else f"{n_pings} pings"
    return cap, (f"--jobs {jobs} capped to {cap} ({why}): each worker is a pass over the "
                 "whole bag, so more workers than CPUs only compete for them")


def auto_jobs(n_pings: int | None) -> int:
    """Worker processes of ``jobs=0``: 1 for bags of fewer than AUTO_JOBS_MIN_PINGS pings,
    else the CPUs that are idle now (usable CPUs minus the 1-minute load average, rounded),
    at least 1 and at most 4.

    Workers pay off only on idle cores: a worker takes seconds to start (spawn, imports,
    numba caches) and each reads the whole bag, so two cost about 1.3 times the CPU of one
    process (bench/replay_speed.py measures the trade-off).
    """
    if n_pings is not None and n_pings < AUTO_JOBS_MIN_PINGS:
        return 1
    cpus = usable_cpus()
    try:
        idle = cpus - os.getloadavg()[0]
    except OSError:  # pragma: no cover - no load average
        idle = cpus
    return max(1, min(4, cpus, int(idle + 0.5)))


def progress_bar(progress: bool, total: int | None, unit: str):
    """A tqdm bar on stderr, or None without ``progress``."""
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, desc="replay", dynamic_ncols=True, mininterval=0.5,
                smoothing=0.1)


class _Notes(NamedTuple):
    """What a worker knows of a held ping beyond the message: its arrays (None: it did not
    convert), whether the single pipeline would remember its stamp, and the newest such
    stamp before it."""

    arrays: Any
    counts: bool
    running: float


class WorkerPass(Pass):
    """Worker ``w``: feeds every pipeline input, matches the pings it claims
    (:meth:`claim`) and puts ``("ping", k, outcome)`` on ``queue`` for each; errors are the
    main pass's to count.

    ``next_ping`` is the workers' shared counter (a ``multiprocessing.Value``, ``'q'``): the
    index of the first ping no worker has claimed.  None: this worker matches every ping.
    """

    def __init__(self, w: int, bmap: Any, params: Any, roles: Roles, queue: Any,
                 next_ping: Any = None) -> None:
        pipe = make_pipeline(bmap, params)
        mine = {r: v for r, v in roles.items() if r in PIPELINE_ROLES}
        super().__init__(pipe, Feeder(pipe, params, Counter()), mine)
        self.w, self.queue, self.next_ping = w, queue, next_ping
        self.kind = sonar_kind(params)
        self.topics = {topic for topic, _, _ in mine.values()}
        self.running = -math.inf  # newest ping stamp the single pipeline would remember
        self.busy = 0.0  # s spent matching the pings claimed
        self.claimed = 0

    def claim(self, k: int) -> bool:
        """True when ping ``k`` is this worker's to match: no worker has claimed ``k`` or a
        later ping.  Every worker releases the pings in increasing ``k``, so each ping is
        claimed exactly once (by the worker that reaches it first)."""
        if self.next_ping is None:
            return True
        with self.next_ping.get_lock():
            if k < self.next_ping.value:
                return False
            self.next_ping.value = k + 1
        return True

    def on_sonar(self, m: Message) -> None:
        try:
            arrays = self.feed.convert_sonar(m.msg, self.kind)
        except msgs.MessageError:
            arrays = None
        t = arrays.t if arrays is not None else math.nan
        # stamps that the single pipeline would have remembered (passed the conversion and
        # the frame gate, finite)
        counts = (arrays is not None and math.isfinite(t)
                  and self.feed.reaches_pipeline(arrays.frame_id))
        self.held.add(msgs.stamp_or_nan(m.msg), HeldPing(
            self.k, m.raw, m.msg, m.ns, extra=_Notes(arrays, counts, self.running)))
        if counts:
            self.running = max(self.running, t)

    def match(self, ping: HeldPing) -> None:
        if not self.claim(ping.k):
            return
        self.claimed += 1
        arrays, counts, running = ping.extra
        t = arrays.t if arrays is not None else math.nan
        last = self.pipe.last_ping_stamp
        t0 = time.perf_counter()
        try:
            if counts and t <= running and (last is None or t > last):
                why = "duplicate_stamp" if t == running else "stamp_backwards"
                o = self.pipe.reject(t, why, f"ping stamp {t:.6f} s is not after the previous "
                                     f"ping's ({running:.6f} s)")
            else:
                o = self.feed.sonar(ping.msg, self.kind, arrays)
        except (BathyFixError, ValueError):
            return  # counted by the main pass
        finally:
            self.busy += time.perf_counter() - t0
        self.queue.put(("ping", ping.k, o))


# ----------------------------------------------------------------------------- processes
def _worker_main(w: int, jobs: int, setup: Any, queue: Any, next_ping: Any) -> None:
    """Worker ``w``'s process: takes (bag, params, roles, map) from ``setup``, makes its
    pass, sends each outcome as soon as it is known (``("ping", k, outcome)``), then
    ``("done", w, counters)`` (with ``counters["timing"]``: :func:`_timing`), or
    ``("error", w, text)``.

    SIGINT is blocked (:func:`_start_workers`) and ignored: the terminal sends Ctrl-C to
    the whole process group, and the main process decides (:func:`parallel_outcomes`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        try:  # share the cores among the workers instead of oversubscribing them
            import numba

            numba.set_num_threads(max(1, numba.config.NUMBA_NUM_THREADS // jobs))
        except (ImportError, ValueError):  # pragma: no cover
            pass
        bag, params, roles, bmap = setup.get()
        t0, c0, ready = time.perf_counter(), time.process_time(), time.time()
        wp = WorkerPass(w, bmap, params, roles, queue, next_ping)
        with BagReader(bag) as reader:
            wp.run(reader.messages(wp.topics))
        counters = wp.pipe.counters()
        counters["timing"] = {"pings": wp.claimed, "busy_s": wp.busy,
                              "cpu_s": time.process_time() - c0,
                              "pass_s": time.perf_counter() - t0, "ready": ready,
                              "done": time.time()}
        queue.put(("done", w, counters))
    except Exception as exc:  # noqa: BLE001 - reported by the main process
        queue.put(("error", w, f"{type(exc).__name__}: {exc}"))


def _start_workers(ctx: Any, jobs: int, args: tuple, queue: Any) -> tuple[list, tuple]:
    """Start the worker processes, then hand each its inputs (``args``: bag, params,
    roles, map) through a queue; (processes, the shared objects they use: to be kept
    referenced until they are done).

    The map is megabytes: passed as a process argument, each ``start`` waits until its
    child has started Python and read it, so the workers started one after the other
    (seconds apart).  Through the queue they start together.

    SIGINT is blocked meanwhile: the mask is inherited through spawn's exec, so a Ctrl-C
    (sent to the whole process group) never reaches a worker, and one that arrives here
    while a worker starts is delivered to this process afterwards."""
    main = threading.current_thread() is threading.main_thread()
    setup = ctx.Queue()
    next_ping = ctx.Value("q", 0)
    if main:
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        procs = [ctx.Process(target=_worker_main, args=(w, jobs, setup, queue, next_ping),
                             daemon=True, name=f"bathy_fix replay worker {w}")
                 for w in range(jobs)]
        for p in procs:
            p.start()
    finally:
        if main:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    for _ in procs:
        setup.put(args)
    return procs, (setup, next_ping)


def _timing(finished: list[dict], launched: float) -> list[dict]:
    """Per worker (in the order they finished): pings matched, busy s (matching them),
    CPU s and wall s of its pass, and when it was ready and done (s after the launch)."""
    out = []
    for c in finished:
        t = c.get("timing") or {}
        out.append({"pings": t.get("pings"), "busy_s": t.get("busy_s"),
                    "cpu_s": t.get("cpu_s"), "pass_s": t.get("pass_s"),
                    "ready_s": t.get("ready", launched) - launched,
                    "done_s": t.get("done", launched) - launched})
    return out


class Outcomes(NamedTuple):
    """What the workers produced: ``{k: outcome}``, the merged counters (None when the run
    was interrupted before every worker finished), the signal that interrupted it and each
    finished worker's timing (:func:`_timing`)."""

    outcomes: dict
    counters: dict | None
    interrupted: str | None
    workers: tuple = ()


def parallel_outcomes(bag: Path, params: Any, roles: Roles, jobs: int, bmap: Any,
                      progress: bool, n_pings: int | None,
                      stop: Callable[[], Any] | None = None) -> Outcomes:
    """The outcomes of every ping of ``bag`` from ``jobs`` worker processes.

    ``stop()`` is polled every 0.25 s: when it returns a true value (a signal's name) the
    workers are terminated and the outcomes received so far are returned.

    Raises
    ------
    BagError
        A worker failed or died (its error or exit code).
    """
    # spawn, not fork: a forked child of a process that has run numba / threads can deadlock
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    bar = progress_bar(progress, n_pings, "ping")
    launched = time.time()
    procs, shared = _start_workers(ctx, jobs, (str(bag), params, roles, bmap), q)
    outcomes: dict[int, Any] = {}
    finished: list[dict] = []
    interrupted = None
    try:
        while len(finished) < jobs:
            interrupted = stop() if stop is not None else None
            if interrupted:
                _drain(q, outcomes, finished)
                break
            try:
                item = q.get(timeout=0.25)
            except queue_mod.Empty:
                _check_alive(procs, finished)
                continue
            _receive(item, outcomes, finished, bar)
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(5.0)
            if p.is_alive():  # pragma: no cover - a worker that ignores SIGTERM
                p.kill()
                p.join()
        shared[0].cancel_join_thread()  # the setup queue: what a dead worker left unread
        shared[0].close()
        if bar is not None:
            bar.close()
    counters = _merge_counters(finished) if len(finished) == jobs else None
    return Outcomes(outcomes, counters, str(interrupted) if interrupted else None,
                    tuple(_timing(finished, launched)))


def _receive(item: tuple, outcomes: dict, finished: list, bar: Any) -> None:
    kind = item[0]
    if kind == "ping":
        outcomes[item[1]] = item[2]
        if bar is not None:
            bar.update(1)
    elif kind == "done":
        finished.append(item[2])
    else:
        raise BagError(f"replay worker {item[1]} failed: {item[2]}")


def _drain(q: Any, outcomes: dict, finished: list, seconds: float = 0.5) -> None:
    """Take the outcomes already sent (for at most ``seconds``) before the workers stop."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            item = q.get(timeout=0.05)
        except queue_mod.Empty:
            return
        if item[0] != "error":
            _receive(item, outcomes, finished, None)


def _check_alive(procs: list, finished: list) -> None:
    dead = [p for p in procs if not p.is_alive() and p.exitcode not in (0, None)]
    if dead and len(finished) < len(procs):
        p = dead[0]
        raise BagError(f"{p.name} died (exit code {p.exitcode}: a negative code is the "
                       "signal that killed it)")


def _merge_counters(finished: list[dict]) -> dict:
    """The workers' ping outcomes, statuses and per-ping input counts, summed."""
    counters = {"outcomes": Counter(), "statuses": Counter(), "pings": Counter()}
    for c in finished:
        counters["outcomes"].update(c["outcomes"])
        counters["statuses"].update(c["statuses"])
        # per-ping input counts (how the DVL was aligned): only the workers see the pings
        counters["pings"].update({key: n for key, n in c["inputs"].items()
                                  if key.startswith("ping_")})
    return {key: dict(v) for key, v in counters.items()}
