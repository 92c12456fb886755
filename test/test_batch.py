"""Tests of bathy_fix.batch: the same batch in process and on a LocalCluster, failures per
task, skipping, a killed worker's task run again, a scheduler that does not answer."""

from __future__ import annotations

import os
import signal
import socket
import threading
import time
from pathlib import Path

import pytest

from bathy_fix.batch import (Scheduler, SchedulerError, Task, cap_workers, choose_scheduler,
                             local_worker_env, usable_cpus)


def square_or_fail(i: int) -> int:
    if i == 3:
        raise ValueError(f"task {i} refuses")
    return i * i


def wait_for_go(folder: str, name: str, timeout: float = 60.0) -> int:
    """Leave a file ``name.<pid>`` in ``folder``, wait until ``folder/go`` exists; the pid."""
    d = Path(folder)
    (d / f"{name}.{os.getpid()}").write_text("")
    t0 = time.monotonic()
    while not (d / "go").exists():
        if time.monotonic() - t0 > timeout:
            raise TimeoutError("no go")
        time.sleep(0.02)
    return os.getpid()


def _tasks(n=6):
    return [Task(f"t{i}", square_or_fail, (i,)) for i in range(n)]


def _run(sched, tasks, skip=None):
    got = {}
    ticks = []
    report = sched.run(tasks, lambda t, r: got.__setitem__(t.key, r), skip=skip,
                       progress=ticks.append)
    return report, got, ticks


def test_in_process_failures_and_skips():
    with Scheduler() as s:
        assert s.where == "in process" and s.slots == 1
        report, got, ticks = _run(s, _tasks(), skip=lambda t: t.key == "t5")
    assert got == {"t0": 0, "t1": 1, "t2": 4, "t4": 16}
    assert report.completed == ["t0", "t1", "t2", "t4"] and report.skipped == ["t5"]
    assert [str(f) for f in report.failed] == ["t3: ValueError: task 3 refuses"]
    assert "square_or_fail" in report.failed[0].traceback
    assert not report.ok and sum(ticks) == 5


@pytest.fixture(scope="module")
def cluster():
    with Scheduler(workers=2) as s:
        yield s


def test_local_cluster_runs_the_same_batch(cluster):
    assert cluster.where == "on a LocalCluster of 2 worker processes" and cluster.slots == 2
    report, got, ticks = _run(cluster, _tasks(), skip=lambda t: t.key == "t5")
    assert got == {"t0": 0, "t1": 1, "t2": 4, "t4": 16}
    assert sorted(report.completed) == ["t0", "t1", "t2", "t4"] and report.skipped == ["t5"]
    assert [str(f) for f in report.failed] == ["t3: ValueError: task 3 refuses"]
    assert sum(ticks) == 5
    # bounded in flight: one at a time still gets everything
    report, got, _ = _run(cluster, _tasks()[:3])
    assert got == {"t0": 0, "t1": 1, "t2": 4} and report.ok


def test_a_killed_workers_task_runs_again(cluster, tmp_path):
    """SIGKILL the worker process running a task: the task is run again, elsewhere."""
    pids = set(cluster.client.run(os.getpid).values())
    assert len(pids) == 2

    def killer():
        t0 = time.monotonic()
        while not list(tmp_path.glob("a.*")) and time.monotonic() - t0 < 60:
            time.sleep(0.02)
        first = int(next(tmp_path.glob("a.*")).suffix[1:])
        os.kill(first, signal.SIGKILL)
        killed.append(first)
        (tmp_path / "go").write_text("")

    killed: list[int] = []
    th = threading.Thread(target=killer)
    th.start()
    try:
        report, got, _ = _run(cluster, [Task("a", wait_for_go, (str(tmp_path), "a"))])
    finally:
        th.join(timeout=90)
    assert report.ok and report.completed == ["a"]
    assert killed and killed[0] in pids and got["a"] != killed[0]
    attempts = sorted(int(p.suffix[1:]) for p in tmp_path.glob("a.*"))
    assert len(attempts) == 2 and killed[0] in attempts and got["a"] in attempts


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_scheduler_that_does_not_answer():
    port = _free_port()
    t0 = time.monotonic()
    with pytest.raises(SchedulerError, match=f"no Dask scheduler answers at 'tcp://127.0.0.1:"
                                             f"{port}' within 1 s"):
        Scheduler(address=f"tcp://127.0.0.1:{port}", connect_timeout=1.0).__enter__()
    assert time.monotonic() - t0 < 10


def test_a_port_that_is_not_a_scheduler():
    """Something listens and accepts, but never speaks Dask: an error, not a hang."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    port = srv.getsockname()[1]
    try:
        t0 = time.monotonic()
        with pytest.raises(SchedulerError, match="no Dask scheduler answers"):
            Scheduler(address=f"127.0.0.1:{port}", connect_timeout=1.0).__enter__()
        assert time.monotonic() - t0 < 15
    finally:
        srv.close()


@pytest.mark.parametrize("kwargs, message", [
    ({"address": "no port here"}, "not one Dask understands"),
])
def test_bad_addresses(kwargs, message):
    with pytest.raises(SchedulerError, match=message):
        Scheduler(**kwargs).__enter__()


@pytest.mark.parametrize("kwargs, message", [
    ({"address": "tcp://a:1", "workers": 2}, "not both"),
    ({"workers": 0}, "workers must be an integer >= 1"),
    ({"workers": True}, "workers must be an integer >= 1"),
    ({"address": ""}, "non-empty"),
    ({"connect_timeout": 0}, "connect_timeout"),
    ({"allowed_failures": -1}, "allowed_failures"),
])
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Scheduler(**kwargs)


def test_duplicate_keys():
    with Scheduler() as s, pytest.raises(ValueError, match="appears twice"):
        s.run([Task("a", abs, (1,)), Task("a", abs, (2,))], lambda t, r: None)


def test_cap_workers():
    assert cap_workers(2, cpus=4) == (2, None)
    n, why = cap_workers(9, cpus=2)
    assert n == 2 and "--workers 9 capped to 2" in why and "2 CPUs" in why
    assert cap_workers(5)[0] == min(5, usable_cpus())
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="--workers"):
            cap_workers(bad)


def test_choose_scheduler_from_the_command_line():
    assert local_worker_env(2, cpus=4)["NUMBA_NUM_THREADS"] == "2"
    assert local_worker_env(4, cpus=2)["NUMBA_NUM_THREADS"] == "1"
    assert local_worker_env(1, cpus=2)["OMP_NUM_THREADS"] == "1"
    s, why = choose_scheduler()
    assert s.address is None and s.workers is None and why is None
    s, why = choose_scheduler(workers=usable_cpus() + 1)
    assert s.workers == usable_cpus() and "capped" in why
    assert s.worker_env == local_worker_env(s.workers)
    s, _ = choose_scheduler(address="tcp://h:1", connect_timeout=2.5)
    assert s.address == "tcp://h:1" and s.connect_timeout == 2.5 and s.client is None
    with pytest.raises(ValueError, match="exclude each other: the bags run"):
        choose_scheduler(address="h:1", workers=1, what="the bags")
    for t in (0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="--scheduler-timeout must be > 0"):
            choose_scheduler(connect_timeout=t)
