"""Run a batch of independent tasks in this process, on a Dask LocalCluster, or on a cluster.

The fix-ability map's tiles and a fleet's mission bags are both embarrassingly parallel: many
tasks, each a function call whose result the caller keeps (writes to disk).  This module runs
such a batch on one of three engines, chosen by :class:`Scheduler`:

* in process (neither ``address`` nor ``workers``): the tasks run one after the other here,
  with no Dask at all;
* ``workers=N``: a Dask ``LocalCluster`` of N worker processes on this machine (one thread
  each; ``worker_env`` sets their environment, e.g. a compute library's thread count);
* ``address="tcp://host:8786"``: the workers of a running ``dask.distributed`` scheduler.
  Its workers import the same task functions, so they need the same package installed, and
  whatever files the tasks read at the same paths.

Whatever the engine, :meth:`Scheduler.run` does the same:

1. tasks for which ``skip(task)`` is true are not run (a rerun skips what is complete: the
   caller says what complete means, e.g. a result file exists);
2. the others run, at most ``max_in_flight`` at a time on a cluster, so that results waiting
   to be collected stay bounded;
3. each result is handed to ``on_result(task, result)`` here, in this process, as it comes
   (the caller writes it), and ``progress(1)`` is called per finished task;
4. a task that raises is recorded as a :class:`TaskFailure` (key, error, message, traceback)
   and the batch goes on; the others' results are kept;
5. a task whose worker dies under it (killed, out of memory) is run again on another worker
   by the Dask scheduler, up to ``allowed_failures`` worker deaths per task (the scheduler's
   ``distributed.scheduler.allowed-failures``: set for a LocalCluster, the cluster's own for
   a remote scheduler); past that it fails as ``KilledWorker``.

A scheduler that does not answer within ``connect_timeout`` seconds, or has no workers, is
a :class:`SchedulerError` (a ``ValueError``, so the command line reports it in one line).
:func:`choose_scheduler` turns a command line's ``--workers`` / ``--scheduler`` choice into a
Scheduler (the workers capped at the CPUs, which they share out: :func:`local_worker_env`).
This module knows nothing of maps or bags, and the library below it nothing of Dask.
"""

from __future__ import annotations

import logging
import math
import os
import time
import traceback
import uuid
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from .errors import BathyFixError

__all__ = ["DEFAULT_ALLOWED_FAILURES", "DEFAULT_CONNECT_TIMEOUT", "BatchReport", "Scheduler",
           "SchedulerError", "Task", "TaskFailure", "cap_workers", "choose_scheduler",
           "local_worker_env", "usable_cpus"]

#: Seconds to wait for a scheduler (and for its first worker) before giving up.
DEFAULT_CONNECT_TIMEOUT = 10.0

#: Worker deaths a task may cause before it fails (Dask's own default is 3 as well).
DEFAULT_ALLOWED_FAILURES = 3


class SchedulerError(BathyFixError, ValueError):
    """No usable Dask scheduler: it does not answer, has no workers, or was lost."""


@dataclass(frozen=True)
class Task:
    """One call ``fn(*args, **kwargs)``, named by ``key``.

    ``key`` is unique in a batch and stable across reruns (it names the result the caller
    keeps).  ``fn`` must be importable by the workers (a module-level function) and its
    arguments picklable.
    """

    key: str
    fn: Callable[..., Any]
    args: tuple = ()
    kwargs: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TaskFailure:
    """A task that raised (or whose workers kept dying): its key and the error."""

    key: str
    error: str
    message: str
    traceback: str = ""

    def __str__(self) -> str:
        return f"{self.key}: {self.error}: {self.message}"


@dataclass
class BatchReport:
    """What :meth:`Scheduler.run` did.

    Attributes
    ----------
    where : str, the engine ("in process", "on a LocalCluster of 2 worker processes", "on the
        Dask scheduler tcp://host:8786 (4 workers, 8 threads)")
    completed, skipped : lists of task keys, in the order they finished / were skipped
    failed : list of TaskFailure
    elapsed : float, s (wall clock)
    """

    where: str
    completed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[TaskFailure] = field(default_factory=list)
    elapsed: float = 0.0

    @property
    def ok(self) -> bool:
        """True when no task failed."""
        return not self.failed


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask; ``os.cpu_count()`` elsewhere)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def cap_workers(requested: int, cpus: int | None = None) -> tuple[int, str | None]:
    """Worker processes for a LocalCluster: ``requested``, at most one per CPU.

    Returns
    -------
    (workers, reason) : reason is None, or why the request was capped.  More processes than
    CPUs only share the CPUs (no faster) while each holds its own copy of the task's data.
    """
    if isinstance(requested, bool) or int(requested) != requested or requested < 1:
        raise ValueError(f"--workers must be an integer >= 1, got {requested!r}")
    n = usable_cpus() if cpus is None else int(cpus)
    if requested <= n:
        return int(requested), None
    return n, (f"--workers {requested} capped to {n}: this machine gives this process {n} "
               f"CPU{'s' if n > 1 else ''}, and more worker processes than CPUs would only "
               "share them while each holds its own memory")


def local_worker_env(workers: int, cpus: int | None = None) -> dict[str, str]:
    """Environment of a LocalCluster's ``workers`` processes: the CPUs shared out.

    Each worker's numba kernels get ``cpus // workers`` threads (at least 1), the BLAS
    libraries one (their calls are small; threads of their own would only oversubscribe).
    """
    n = usable_cpus() if cpus is None else int(cpus)
    return {"NUMBA_NUM_THREADS": str(max(1, n // max(1, int(workers)))),
            "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def choose_scheduler(*, address: str | None = None, workers: int | None = None,
                     connect_timeout: float = DEFAULT_CONNECT_TIMEOUT,
                     what: str = "the tasks") -> tuple[Scheduler, str | None]:
    """The :class:`Scheduler` of a command line's ``--scheduler`` / ``--workers`` choice.

    Neither: in process.  ``workers``: a LocalCluster of at most one worker process per CPU
    (:func:`cap_workers`) with :func:`local_worker_env`.  ``address``: that scheduler.

    Returns
    -------
    (scheduler, note) : not entered yet; note is None, or why ``workers`` was capped.

    Raises
    ------
    ValueError
        Both given (``what`` names what would run, for the message), or a bad value.
    """
    if address is not None and workers is not None:
        raise ValueError(f"--scheduler and --workers exclude each other: {what} run on the "
                         "scheduler's cluster or on a LocalCluster started here")
    if not (isinstance(connect_timeout, (int, float)) and math.isfinite(connect_timeout)
            and connect_timeout > 0):
        raise ValueError(f"--scheduler-timeout must be > 0 (s), got {connect_timeout}")
    if address is not None:
        return Scheduler(address=address, connect_timeout=connect_timeout), None
    if workers is None:
        return Scheduler(connect_timeout=connect_timeout), None
    n, why = cap_workers(workers)
    return Scheduler(workers=n, worker_env=local_worker_env(n),
                     connect_timeout=connect_timeout), why


def _probe(address: str, timeout: float) -> None:
    """Open and close one Dask comm to ``address`` within ``timeout`` seconds.

    ``distributed.comm.connect`` bounds the TCP connection by its timeout but not the
    handshake that follows, so a port that accepts and never answers (not a Dask
    scheduler, or a wedged one) would hang ``Client()``; this deadline covers both.
    """
    import asyncio

    from distributed.comm import connect

    async def attempt() -> None:
        comm = await connect(address, timeout=timeout)
        await comm.close()

    try:
        asyncio.run(asyncio.wait_for(attempt(), timeout))
    except asyncio.TimeoutError:
        raise OSError(f"no Dask handshake within {timeout:g} s") from None


def _call(fn: Callable[..., Any], args: tuple, kwargs: Mapping[str, Any]) -> Any:
    """What a worker runs: the task's call (its keywords kept apart from Dask's own)."""
    return fn(*args, **kwargs)


def _failure(key: str, exc: BaseException, tb: Any = None) -> TaskFailure:
    tb = tb if tb is not None else exc.__traceback__
    text = "".join(traceback.format_exception(type(exc), exc, tb)) if tb is not None else ""
    return TaskFailure(key, type(exc).__name__, str(exc) or repr(exc), text)


class Scheduler:
    """Where a batch runs: in process, a LocalCluster, or a Dask scheduler (module docstring).

    Use as a context manager; entering it starts the LocalCluster or connects to the
    scheduler (raising :class:`SchedulerError` in at most ``connect_timeout`` seconds), and
    leaving it shuts down what it started.

    Parameters
    ----------
    address : str or None, a Dask scheduler address (``tcp://host:8786``, ``host:8786``)
    workers : int or None, worker processes of a LocalCluster (see :func:`cap_workers`)
    worker_env : mapping, environment variables of the LocalCluster's worker processes
    connect_timeout : float, s
    allowed_failures : int, worker deaths per task before it fails (LocalCluster only)
    processes : bool, LocalCluster workers as processes (True) or threads of this process
    """

    def __init__(self, *, address: str | None = None, workers: int | None = None,
                 worker_env: Mapping[str, str] | None = None,
                 connect_timeout: float = DEFAULT_CONNECT_TIMEOUT,
                 allowed_failures: int = DEFAULT_ALLOWED_FAILURES,
                 processes: bool = True) -> None:
        if address is not None and workers is not None:
            raise ValueError("give a scheduler address or a number of workers, not both")
        if address is not None and (not isinstance(address, str) or not address.strip()):
            raise ValueError(f"scheduler address must be a non-empty string, got {address!r}")
        if workers is not None and (isinstance(workers, bool) or int(workers) != workers
                                    or workers < 1):
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        if not (connect_timeout > 0):
            raise ValueError(f"connect_timeout must be > 0 (s), got {connect_timeout!r}")
        if isinstance(allowed_failures, bool) or int(allowed_failures) != allowed_failures \
                or allowed_failures < 0:
            raise ValueError(f"allowed_failures must be an integer >= 0, "
                             f"got {allowed_failures!r}")
        self.address = address.strip() if address is not None else None
        self.workers = int(workers) if workers is not None else None
        self.worker_env = dict(worker_env or {})
        self.connect_timeout = float(connect_timeout)
        self.allowed_failures = int(allowed_failures)
        self.processes = bool(processes)
        self.client: Any = None
        self._cluster: Any = None
        self.where = "in process"

    # ------------------------------------------------------------------ life cycle
    def __enter__(self) -> Scheduler:
        if self.address is not None:
            self._connect()
        elif self.workers is not None:
            self._start_local()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect, and shut down a LocalCluster this scheduler started."""
        client, cluster = self.client, self._cluster
        self.client = self._cluster = None
        try:
            if client is not None:
                client.close()
        finally:
            if cluster is not None:
                cluster.close()

    def _connect(self) -> None:
        from distributed import Client

        a, t = self.address, self.connect_timeout
        try:
            _probe(a, t)
            client = Client(a, timeout=t, set_as_default=False)
        except ValueError as exc:
            raise SchedulerError(f"scheduler address {a!r} is not one Dask understands "
                                 f"({exc}); expected e.g. tcp://host:8786") from None
        except (OSError, TimeoutError) as exc:
            raise SchedulerError(f"no Dask scheduler answers at {a!r} within {t:g} s "
                                 f"({exc})") from None
        except TypeError as exc:  # tls:// without Dask security settings
            raise SchedulerError(f"cannot connect to {a!r}: {exc}") from None
        try:
            client.wait_for_workers(1, timeout=t)
        except (OSError, TimeoutError):
            client.close()
            raise SchedulerError(f"the Dask scheduler at {a!r} has no workers "
                                 f"(waited {t:g} s)") from None
        self.client = client
        info = client.scheduler_info()["workers"]
        threads = sum(int(w.get("nthreads", 1)) for w in info.values())
        self.where = (f"on the Dask scheduler {a} ({len(info)} worker"
                      f"{'s' * (len(info) != 1)}, "
                      f"{threads} thread{'s' * (threads != 1)})")

    def _start_local(self) -> None:
        import dask
        from distributed import Client, LocalCluster

        kwargs: dict[str, Any] = {}
        if self.processes and self.worker_env:
            kwargs["env"] = self.worker_env
        try:
            with dask.config.set({"distributed.scheduler.allowed-failures":
                                  self.allowed_failures}):
                self._cluster = LocalCluster(
                    n_workers=self.workers, threads_per_worker=1, processes=self.processes,
                    dashboard_address=None, silence_logs=logging.ERROR,
                    # its bare HTTP server (no dashboard) on any free port
                    scheduler_kwargs={"dashboard_address": ":0"}, **kwargs)
        except (OSError, RuntimeError, TimeoutError) as exc:
            raise SchedulerError(f"could not start a LocalCluster of {self.workers} "
                                 f"workers: {exc}") from exc
        try:
            self.client = Client(self._cluster, set_as_default=False)
            self.client.wait_for_workers(self.workers, timeout=max(self.connect_timeout, 60.0))
        except BaseException:
            self.close()
            raise
        kind = "process" if self.processes else "thread"
        plural = ("es" if self.processes else "s") if self.workers != 1 else ""
        self.where = f"on a LocalCluster of {self.workers} worker {kind}{plural}"

    @property
    def slots(self) -> int:
        """Tasks that can run at once: 1 in process, else the cluster's worker threads."""
        if self.client is None:
            return 1
        info = self.client.scheduler_info()["workers"]
        return max(1, sum(int(w.get("nthreads", 1)) for w in info.values()))

    # ------------------------------------------------------------------ running
    def run(self, tasks: Iterable[Task], on_result: Callable[[Task, Any], None], *,
            skip: Callable[[Task], bool] | None = None,
            progress: Callable[[int], Any] | None = None,
            max_in_flight: int | None = None) -> BatchReport:
        """Run the tasks (module docstring, steps 1-5); returns the :class:`BatchReport`.

        ``on_result`` runs in this process; an exception it raises (a full disk, say) stops
        the batch and propagates, as does KeyboardInterrupt, after the tasks still queued on
        the cluster are cancelled.  Results already handed over stay with the caller.
        """
        t0 = time.perf_counter()
        report = BatchReport(self.where)
        todo: list[Task] = []
        keys: set[str] = set()
        for task in tasks:
            if task.key in keys:
                raise ValueError(f"task key {task.key!r} appears twice in the batch")
            keys.add(task.key)
            if skip is not None and skip(task):
                report.skipped.append(task.key)
            else:
                todo.append(task)
        if self.client is None:
            self._run_here(todo, on_result, progress, report)
        else:
            limit = max_in_flight if max_in_flight is not None else 2 * self.slots + 1
            if isinstance(limit, bool) or int(limit) != limit or limit < 1:
                raise ValueError(f"max_in_flight must be an integer >= 1, got {limit!r}")
            self._run_dask(todo, on_result, progress, report, int(limit))
        report.elapsed = time.perf_counter() - t0
        return report

    @staticmethod
    def _run_here(todo: list[Task], on_result, progress, report: BatchReport) -> None:
        for task in todo:
            try:
                result = task.fn(*task.args, **task.kwargs)
            except Exception as exc:  # a task's failure is recorded; the batch goes on
                report.failed.append(_failure(task.key, exc))
            else:
                on_result(task, result)
                report.completed.append(task.key)
            if progress is not None:
                progress(1)

    def _run_dask(self, todo: list[Task], on_result, progress, report: BatchReport,
                  limit: int) -> None:
        from distributed import as_completed

        client = self.client
        token = uuid.uuid4().hex[:10]
        queue = iter(todo)
        running: dict[str, tuple[Task, Any]] = {}
        done = as_completed(loop=client.loop)

        def submit_next() -> None:
            task = next(queue, None)
            if task is not None:
                fut = client.submit(_call, task.fn, tuple(task.args), dict(task.kwargs),
                                    key=f"{task.key}-{token}", pure=False)
                running[fut.key] = (task, fut)
                done.add(fut)

        for _ in range(min(limit, len(todo))):
            submit_next()
        try:
            for fut in done:
                task, _ = running.pop(fut.key)
                self._collect(task, fut, on_result, report)
                fut.release()
                if progress is not None:
                    progress(1)
                submit_next()
        except BaseException:
            client.cancel([f for _, f in running.values()])
            raise

    @staticmethod
    def _collect(task: Task, fut: Any, on_result, report: BatchReport) -> None:
        """Hand a finished future's result over, or record why it has none."""
        if fut.status == "finished":
            try:
                result = fut.result()
            except Exception as exc:  # lost on the way here and not recomputed
                report.failed.append(_failure(task.key, exc))
                return
            on_result(task, result)
            report.completed.append(task.key)
        elif fut.status == "cancelled":
            report.failed.append(TaskFailure(
                task.key, "CancelledError", "cancelled by the scheduler (connection lost?)"))
        else:
            report.failed.append(_failure(task.key, fut.exception(), fut.traceback()))
