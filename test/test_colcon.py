"""The package builds with colcon (ament_python) into the Jazzy layout `ros2 run` expects."""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = ('fix_node', 'ekf_node', 'sim_node', 'bathy_fix')
# What colcon needs of the source tree (copied so the build never writes into the checkout).
SOURCES = ('package.xml', 'setup.py', 'setup.cfg', 'resource', 'bathy_fix', 'config', 'maps')


def _colcon() -> str:
    exe = Path(sys.prefix) / 'bin' / 'colcon'
    if exe.is_file():
        return str(exe)
    found = shutil.which('colcon')
    assert found, 'colcon not found: it is in requirements.txt, run `make venv`'
    return found


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp('colcon')
    src = tmp / 'src' / 'bathy_fix'
    src.mkdir(parents=True)
    ignore = shutil.ignore_patterns('__pycache__', '*.pyc', '*.egg-info')
    for name in SOURCES:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=ignore)
        elif path.is_file():
            shutil.copy2(path, src / name)
    env = dict(os.environ, COLCON_HOME=str(tmp / 'colcon_home'))
    cmd = [
        _colcon(), '--log-base', str(tmp / 'log'), 'build',
        '--base-paths', str(tmp / 'src'),
        '--build-base', str(tmp / 'build'),
        '--install-base', str(tmp / 'install'),
        '--event-handlers', 'console_direct+',
    ]
    proc = subprocess.run(
        cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=180,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, f'colcon build failed:\n{proc.stdout}\n{proc.stderr}'
    return tmp / 'install' / 'bathy_fix'


@pytest.mark.slow
def test_colcon_installs_scripts_under_lib_package(colcon_install):
    libdir = colcon_install / 'lib' / 'bathy_fix'
    for name in SCRIPTS:
        script = libdir / name
        assert script.is_file(), f'{script} missing (setup.cfg install_scripts?)'
        assert os.access(script, os.X_OK), f'{script} not executable'
    # Nothing in bin/: `ros2 run` looks only in lib/<package>.
    assert not (colcon_install / 'bin').exists()


@pytest.mark.slow
def test_colcon_installs_ament_index_and_share(colcon_install):
    marker = colcon_install / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'bathy_fix'
    assert marker.is_file()
    assert (colcon_install / 'share' / 'bathy_fix' / 'package.xml').is_file()
    for sub, pattern in (('config', '*.yaml'), ('maps', '*')):
        for src in (REPO / sub).glob(pattern):
            if src.is_file():
                assert (colcon_install / 'share' / 'bathy_fix' / sub / src.name).is_file()


@pytest.mark.slow
def test_colcon_installed_cli_runs(colcon_install):
    """The colcon-installed `bathy_fix` script runs from the install space, as `ros2 run` would."""
    site = colcon_install / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}'
    site = site / 'site-packages'
    assert (site / 'bathy_fix' / '__init__.py').is_file()
    env = dict(os.environ, PYTHONPATH=str(site), AMENT_PREFIX_PATH=str(colcon_install))
    code = (
        'import bathy_fix, sys\n'
        'from ament_index_python.packages import get_package_share_directory as g\n'
        'print(bathy_fix.__file__); print(g("bathy_fix"))\n'
    )
    proc = subprocess.run(
        [sys.executable, '-c', code], cwd=colcon_install, env=env,
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    module_file, share = proc.stdout.strip().splitlines()[-2:]
    assert Path(module_file).is_relative_to(site)
    assert Path(share) == colcon_install / 'share' / 'bathy_fix'
    script = colcon_install / 'lib' / 'bathy_fix' / 'bathy_fix'
    proc = subprocess.run(
        [str(script), '--help'], cwd=colcon_install, env=env,
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert 'usage' in proc.stdout.lower()
