"""Parallel replay: the pings' outcomes from worker processes (``jobs > 1``).

Pings are independent given the INS / DVL / IMU / prior streams, so each worker process
(spawned) reads the bag, feeds every such message to its own FixPipeline and matches every
``jobs``-th ping under the same look-ahead (:class:`WorkerPass`, the sequential pass's loop
and dispatch: :class:`bathy_fix.replay.passes.Pass`).  The rule is monotone in the stamp, so
a worker holding only its own pings releases each at the same message as the single pipeline
would.  The pipeline refuses a ping stamped at or before the previous one; a worker sees only
its own pings, so it replays that check against every ping's stamp, and the outcomes equal a
single pipeline's.  The main process then makes the sequential pass (bag copy, EKF, outputs)
with these outcomes.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
from collections import Counter
from pathlib import Path
from typing import Any, NamedTuple

from ..bag.reader import BagReader
from ..errors import BathyFixError
from ..interfaces import messages as msgs
from .passes import Feeder, HeldPing, Message, Pass, make_pipeline, sonar_kind
from .topics import Roles

__all__ = ["AUTO_JOBS_MIN_PINGS", "PIPELINE_ROLES", "WorkerPass", "auto_jobs",
           "parallel_outcomes", "progress_bar"]

#: with ``jobs=0`` (auto), bags with fewer pings than this are replayed in process (starting
#: workers costs a few seconds).
AUTO_JOBS_MIN_PINGS = 200

#: The roles a worker reads: the fix pipeline's inputs.
PIPELINE_ROLES = ("sonar", "ins", "dvl", "imu", "prior")


def auto_jobs(n_pings: int | None) -> int:
    """Worker processes of ``jobs=0``: 1 for bags of fewer than AUTO_JOBS_MIN_PINGS pings,
    else the CPUs that are idle now (usable CPUs minus the 1-minute load average, rounded),
    at least 1 and at most 4.

    Workers pay off only on idle cores: a worker takes seconds to start (spawn, imports,
    numba caches), and a single process already runs the search lattice on every numba
    thread (bench/replay_speed.py measures the trade-off).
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
    """Worker ``w`` of ``jobs``: feeds every pipeline input, matches the pings
    ``k % jobs == w``; errors are the main pass's to count."""

    def __init__(self, w: int, jobs: int, bmap: Any, params: Any, roles: Roles,
                 counter: Any) -> None:
        pipe = make_pipeline(bmap, params)
        mine = {r: v for r, v in roles.items() if r in PIPELINE_ROLES}
        super().__init__(pipe, Feeder(pipe, params, Counter()), mine)
        self.w, self.jobs, self.counter = w, jobs, counter
        self.kind = sonar_kind(params)
        self.topics = {topic for topic, _, _ in mine.values()}
        self.running = -math.inf  # newest ping stamp the single pipeline would remember
        self.outcomes: list[tuple[int, Any]] = []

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
        if self.k % self.jobs == self.w:
            self.held.add(msgs.stamp_or_nan(m.msg), HeldPing(
                self.k, m.raw, m.msg, m.ns, extra=_Notes(arrays, counts, self.running)))
        if counts:
            self.running = max(self.running, t)

    def match(self, ping: HeldPing) -> None:
        arrays, counts, running = ping.extra
        t = arrays.t if arrays is not None else math.nan
        last = self.pipe.last_ping_stamp
        try:
            if counts and t <= running and (last is None or t > last):
                why = "duplicate_stamp" if t == running else "stamp_backwards"
                o = self.pipe.reject(t, why, f"ping stamp {t:.6f} s is not after the previous "
                                     f"ping's ({running:.6f} s)")
            else:
                o = self.feed.sonar(ping.msg, self.kind, arrays)
        except (BathyFixError, ValueError):
            return  # counted by the main pass
        self.outcomes.append((ping.k, o))
        with self.counter.get_lock():
            self.counter.value += 1


# ----------------------------------------------------------------------------- processes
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
    """Worker ``w``'s pass; ([(k, outcome)], its pipeline's counters)."""
    wp = WorkerPass(w, _WORK["jobs"], _WORK["bmap"], _WORK["params"], _WORK["roles"],
                    _WORK["counter"])
    with BagReader(_WORK["bag"]) as reader:
        wp.run(reader.messages(wp.topics))
    return wp.outcomes, wp.pipe.counters()


def parallel_outcomes(bag: Path, params: Any, roles: Roles, jobs: int, bmap: Any,
                      progress: bool, n_pings: int | None) -> tuple[dict, dict]:
    """``({k: outcome}, counters)`` of every ping of ``bag`` from ``jobs`` workers; the
    counters are the workers' ping outcomes, statuses and per-ping input counts."""
    # spawn, not fork: a forked child of a process that has run numba / threads can deadlock
    ctx = mp.get_context("spawn")
    counter = ctx.Value("i", 0)
    bar = progress_bar(progress, n_pings, "ping")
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
