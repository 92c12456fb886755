"""The numba kernels: which there are, whether numba's on-disk cache holds them, a warm-up.

Every kernel (:mod:`bathy_fix.core.raycast`, :mod:`bathy_fix.core.likelihood`,
:mod:`bathy_fix.core.soundings`, :mod:`bathy_fix.core.lm`) is compiled
with ``cache=True``: numba writes the machine code next to the source, in the package's
``__pycache__`` (the source tree's for ``python -m`` from a checkout, site-packages' for an
installed package), or, where that folder is not writable (a system-wide install), under the
user's cache folder (``~/.cache/numba``-like), or under ``NUMBA_CACHE_DIR`` when it is set.
A cache entry is valid while its source file keeps its modification time and size, so the
first run after an install or an edit compiles (about half a minute on one core) and the
next ones load the code in well under a second.

:func:`cold_kernels` says which kernels have no valid cache entry yet (what the command line
and the nodes print a one-line notice for before they compile), :func:`warm_up` compiles
every kernel with the argument types the estimator, the simulator and the fix-ability maps
use, so that ``make venv`` pays for the compilation once (``python -m
bathy_fix.cli.warmup``).  Like the rest of the core this module never logs; the callers do.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

__all__ = ["KERNEL_MODULES", "cold_kernels", "compile_notice", "kernels", "warm_up"]

#: The modules that define numba kernels.
KERNEL_MODULES = ("bathy_fix.core.raycast", "bathy_fix.core.likelihood",
                  "bathy_fix.core.soundings", "bathy_fix.core.lm")


def kernels() -> dict[str, Any]:
    """The cached kernels, ``module.name`` -> numba dispatcher: every ``@numba.njit``
    function of :data:`KERNEL_MODULES` that is compiled on its own (those with
    ``inline="always"`` are compiled into their callers and have no cache entry)."""
    import importlib

    from numba.core.registry import CPUDispatcher

    out: dict[str, Any] = {}
    for modname in KERNEL_MODULES:
        mod = importlib.import_module(modname)
        for name, obj in vars(mod).items():
            if (isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == modname
                    and obj.targetoptions.get("inline", "never") != "always"):
                out[f"{modname.rsplit('.', 1)[-1]}.{name}"] = obj
    return out


def cold_kernels() -> list[str] | None:
    """Names of the kernels numba's cache holds no valid compiled code for (sorted; [] when
    every kernel loads from the cache), or None when the cache cannot be inspected (a numba
    whose cache layout this module does not know: nothing can be said)."""
    cold = []
    try:
        for name, d in kernels().items():
            cache = d._cache  # numba.core.caching.FunctionCache
            if not cache._cache_file._load_index():  # {} when missing or stale
                cold.append(name)
    except (AttributeError, TypeError, ImportError):
        return None
    return sorted(cold)


def compile_notice(prog: str) -> str | None:
    """The one line a program prints before its first ping when the kernels will compile
    (:func:`cold_kernels` not empty), else None."""
    cold = cold_kernels()
    if not cold:
        return None
    return (f"{prog}: compiling {len(cold)} numba kernels once (about 30 s on one core; "
            "cached on disk for the next runs, `python -m bathy_fix.cli.warmup` does it "
            "ahead)")


def _map():
    """A small synthetic map (61 x 61 nodes, 5 m, smooth relief in a local frame)."""
    from .bathymetry import BathymetryMap

    x = np.arange(61) * 5.0
    y = np.arange(61) * 5.0
    X, Y = np.meshgrid(x, y)
    z = -60.0 + 8.0 * np.sin(X / 37.0) * np.cos(Y / 23.0) + 0.02 * X - 0.03 * Y
    return BathymetryMap.from_grid(x, y, z)


def warm_up() -> float:
    """Compile every kernel (or load it from the cache) on a synthetic map and ping: heights,
    serial and parallel ray casts, a fix with a search (serial and threaded lattice), a local
    refinement, the bound, and a fix on a map with a per-cell uncertainty.  Returns the
    seconds it took."""
    from . import sensors
    from .estimator import FixConfig, crlb, estimate_fix, ping_from_beams
    from .raycast import PARALLEL_MIN_RAYS

    t0 = time.perf_counter()
    m = _map()
    m.elevation(np.array([150.0, 1e6]), np.array([150.0, 0.0]))
    m.gradient(np.array([150.0]), np.array([150.0]))
    truth = np.array([150.0, 150.0, float(m.elevation(150.0, 150.0)) + 20.0])
    down = np.array([[0.0, 0.0, -1.0]])
    for n in (1, max(PARALLEL_MIN_RAYS, 2)):
        origins = np.repeat(truth[None], n, 0)
        m.raycast(origins, np.repeat(down, n, 0))
        origins.setflags(write=False)  # the simulator's origins are read-only views
        m.raycast(origins, np.repeat(down, n, 0))
    beams = sensors.paper_beams()
    mount = dict(mount_xyz=[0.0, 0.0, 0.0], mount_rotation=np.eye(3),
                 attitude_q=np.array([0.0, 0.0, 0.0, 1.0]), eta=0.0)
    rays = ping_from_beams(beams, np.ones(len(beams)), **mount)
    ranges = m.raycast(truth + rays.offsets, rays.directions).t
    ping = ping_from_beams(beams, ranges, altitude=20.0, **mount)
    prior = truth + [6.0, -4.0, 0.0]
    for threads in (1, 2):
        estimate_fix(m, ping, prior, np.diag([5.0, 5.0]) ** 2, FixConfig(threads=threads))
    estimate_fix(m, ping, prior)
    crlb(m, ping, truth)
    # a per-cell map uncertainty (design §3.7): the same kernels, and the variances at points
    mu = m.with_uncertainty(np.full(m.z.shape, 0.3))
    mu.map_variance(np.array([150.0]), np.array([150.0]), 0.2)
    estimate_fix(mu, ping, prior)
    _warm_screen(m, ping, truth)
    _warm_callees(m, ping, truth)
    return time.perf_counter() - t0


def _warm_callees(m, ping, truth) -> None:
    """``eval_ping`` and ``damped_step`` on their own: the estimator calls them only from
    inside other kernels (:mod:`bathy_fix.core.lm`), whose cached code does not give them a
    cache entry of their own, so without this they would stay listed as cold."""
    from .likelihood import NO_UNCERTAINTY, damped_step, eval_ping

    B = ping.n_rays
    sums = np.empty(16)
    eval_ping(truth.astype(float), ping.offsets, ping.directions, ping.ranges, ping.sigmas,
              np.ones(B, dtype=np.bool_), False, -8.0, 0.15, 500.0, *m.kernel_arrays,
              *NO_UNCERTAINTY, 0.2, np.empty(B), np.empty((B, 3)), np.empty(B, dtype=np.bool_),
              sums, np.zeros(0))
    damped_step(sums[4:13].reshape(3, 3).copy(), sums[1:4].copy(), np.ones(3, dtype=np.bool_),
                1e-3, 5.0, np.empty(3))


def _warm_screen(m, ping, truth) -> None:
    """The sounding screen's serial and threaded kernels (a fix's searches here are too
    small for its threads)."""
    import numba

    from .likelihood import NO_UNCERTAINTY
    from .soundings import PARALLEL_MIN_SOUNDINGS, sounding_loglik

    rows = np.arange(ping.n_rays, dtype=np.int64)
    n = PARALLEL_MIN_SOUNDINGS // rows.size + 1
    cands = np.repeat(truth[None], n, 0)
    before = numba.get_num_threads()
    for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
        numba.set_num_threads(threads)
        try:
            sounding_loglik(cands, rows, ping.offsets, ping.directions, ping.ranges,
                            ping.sigmas, False, -8.0, 1.0, True, m.kernel_arrays,
                            NO_UNCERTAINTY, 0.2)
        finally:
            numba.set_num_threads(before)
