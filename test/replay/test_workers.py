"""The workers' claims on the pings (bathy_fix.replay.workers.WorkerPass.claim)."""

from __future__ import annotations

import multiprocessing as mp

from bathy_fix.interfaces.params import ekf_node as ep
from bathy_fix.interfaces.params import fix_node as fp
from bathy_fix.replay.topics import replay_roles
from bathy_fix.replay.workers import WorkerPass


def _workers(demo_map, n: int, shared):
    params = fp.validate({}).with_absolute_topics("/")
    ekf = ep.validate({}).with_absolute_topics("/")
    roles = replay_roles(params, ekf, True, "")
    return [WorkerPass(w, demo_map, params, roles, None, shared) for w in range(n)]


def test_each_ping_is_claimed_once_by_the_worker_ahead(demo_map):
    """A worker that starts late skips the pings already claimed and then shares the rest:
    every ping exactly once, none lost, whatever the interleaving."""
    shared = mp.get_context("spawn").Value("q", 0)
    a, b = _workers(demo_map, 2, shared)
    owner: dict[int, str] = {}

    def visit(worker, name, k):
        if worker.claim(k):
            assert k not in owner, f"ping {k} claimed twice"
            owner[k] = name

    nxt = {"a": 0, "b": 0}
    for rnd in range(40):        # b starts at round 10 and reads twice as fast as a
        for name, worker, speed in (("a", a, 1), ("b", b, 2 if rnd >= 10 else 0)):
            for _ in range(speed):
                if nxt[name] < 30:
                    visit(worker, name, nxt[name])
                    nxt[name] += 1
    assert sorted(owner) == list(range(30))
    assert [k for k, w in owner.items() if w == "b"], "the late worker never got a ping"
    assert all(owner[k] == "a" for k in range(10))


def test_without_a_shared_counter_a_worker_matches_every_ping(demo_map):
    (w,) = _workers(demo_map, 1, None)
    assert all(w.claim(k) for k in (0, 0, 1, 5))
