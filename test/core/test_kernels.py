"""The numba kernels cached on disk, the notice before they compile, the warm-up (issue 22,
item 9: the first run was silent for ~45 s and nothing cached it)."""

from __future__ import annotations

import importlib
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

from numba.core.caching import FunctionCache
from numba.core.registry import CPUDispatcher

import bathy_fix.core
from bathy_fix.core import kernels

REPO = Path(__file__).resolve().parents[2]


def _core_dispatchers():
    for info in pkgutil.walk_packages(bathy_fix.core.__path__, "bathy_fix.core."):
        mod = importlib.import_module(info.name)
        for name, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == info.name:
                yield f"{info.name}.{name}", obj


def test_every_core_kernel_is_cached_on_disk_and_listed():
    found = dict(_core_dispatchers())
    assert len(found) >= 10
    for name, d in found.items():
        assert isinstance(d._cache, FunctionCache), f"{name} lacks cache=True"
        assert d.py_func.__module__ in kernels.KERNEL_MODULES, name
    listed = kernels.kernels()
    assert {"raycast._cast_serial", "raycast._cast_parallel", "likelihood.eval_ping",
            "likelihood._lattice_parallel"} <= set(listed)
    assert all(d.targetoptions.get("inline") != "always" for d in listed.values())


def _in_fresh_cache(tmp_path, code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"),
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, cwd=REPO, timeout=120)


def test_cold_kernels_and_the_notice_follow_the_cache(tmp_path):
    """In an empty cache every kernel is cold and the notice says so; one compiled kernel
    is written to disk and is no longer cold in the next process."""
    r = _in_fresh_cache(tmp_path, (
        "from bathy_fix.core import kernels as k, raycast\n"
        "print(len(k.cold_kernels()), len(k.kernels()))\n"
        "print(k.compile_notice('bathy_fix replay'))\n"
        "raycast.scratch()\n"))
    assert r.returncode == 0, r.stderr
    counts, notice = r.stdout.splitlines()
    n_cold, n_all = counts.split()
    assert n_cold == n_all
    assert notice.startswith(f"bathy_fix replay: compiling {n_all} numba kernels once")
    assert list((tmp_path / "numba").rglob("raycast.scratch-*.nbc"))
    r = _in_fresh_cache(tmp_path, "from bathy_fix.core import kernels as k\n"
                                  "print('raycast.scratch' in k.cold_kernels())\n")
    assert r.stdout.strip() == "False", r.stderr


def test_warm_up_leaves_no_kernel_cold():
    """What ``make venv`` runs (on this source tree's cache: loads when it is warm)."""
    r = subprocess.run([sys.executable, "-m", "bathy_fix.cli.warmup", "--this-copy"],
                       capture_output=True, text=True, cwd=REPO, timeout=600,
                       env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("bathy_fix warm-up (imported, ")
    assert kernels.cold_kernels() == []
    assert kernels.compile_notice("x") is None


def test_the_command_line_prints_the_notice_first(monkeypatch, capsys, tmp_path):
    from bathy_fix import cli

    monkeypatch.setattr(kernels, "compile_notice", lambda prog: f"{prog}: compiling 3 ...")
    assert cli.main(["replay", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "bathy_fix replay: compiling 3 ..."


def test_installed_copy_is_looked_for_in_site_packages_only(tmp_path, monkeypatch):
    """``make venv`` runs the warm-up from the checkout, whose ``bathy_fix.egg-info`` (left
    by ``pip install .``) must not pass for the installed copy."""
    import site

    from bathy_fix.cli.warmup import installed_copy

    sp = tmp_path / "site-packages"
    (sp / "bathy_fix").mkdir(parents=True)
    (sp / "bathy_fix" / "__init__.py").write_text("")
    (sp / "bathy_fix-0.1.0.dist-info").mkdir()
    (sp / "bathy_fix-0.1.0.dist-info" / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: bathy_fix\nVersion: 0.1.0\n")
    checkout = tmp_path / "checkout"
    (checkout / "bathy_fix.egg-info").mkdir(parents=True)
    (checkout / "bathy_fix.egg-info" / "PKG-INFO").write_text(
        "Metadata-Version: 2.1\nName: bathy_fix\nVersion: 0.1.0\n")
    monkeypatch.chdir(checkout)
    monkeypatch.syspath_prepend(str(checkout))
    monkeypatch.setattr(site, "getusersitepackages", lambda: str(tmp_path / "none"))
    monkeypatch.setattr(site, "getsitepackages", lambda: [str(sp)])
    assert installed_copy() == sp / "bathy_fix"
    monkeypatch.setattr(site, "getsitepackages", lambda: [str(tmp_path / "empty")])
    assert installed_copy() is None
