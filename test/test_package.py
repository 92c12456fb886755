"""Packaging checks: package.xml, core and interfaces purity, install layout (ament index,
console scripts)."""

from __future__ import annotations

from importlib import metadata
import json
import os
from pathlib import Path
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

REPO = Path(__file__).resolve().parents[1]
CORE_DIR = REPO / 'bathy_fix' / 'core'
INTERFACES_DIR = REPO / 'bathy_fix' / 'interfaces'

ROS_EXEC_DEPENDS = {
    'rclpy', 'builtin_interfaces', 'std_msgs', 'geometry_msgs', 'sensor_msgs', 'nav_msgs',
    'diagnostic_msgs', 'std_srvs', 'lifecycle_msgs', 'visualization_msgs', 'tf2_msgs', 'launch',
    'launch_ros',
}
PY_EXEC_DEPENDS = {
    'python3-numpy', 'python3-scipy', 'python3-pyproj', 'python3-rasterio',
    'python3-matplotlib', 'python3-yaml', 'python3-numba', 'python3-filterpy', 'python3-rosbags',
}
CONSOLE_SCRIPTS = {
    'bathy_fix': 'bathy_fix.cli:main',
    'fix_node': 'bathy_fix.ros.fix_node:main',
    'ekf_node': 'bathy_fix.ros.ekf_node:main',
    'sim_node': 'bathy_fix.ros.sim_node:main',
}
# Top-level names that bathy_fix.core must never pull in: the core is pure (no ROS).
FORBIDDEN_PREFIXES = ('rclpy', 'rosbags', 'builtin_interfaces', 'rosidl', 'rpyutils')
FORBIDDEN_SUFFIXES = ('_msgs', '_srvs', '_interfaces')


def _core_modules(root: Path = CORE_DIR) -> list[str]:
    """bathy_fix.core (or another package ``root``) and every module and package below it."""
    mods = []
    for p in sorted(root.rglob('*.py')):
        parts = p.relative_to(REPO).with_suffix('').parts
        mods.append('.'.join(parts[:-1] if parts[-1] == '__init__' else parts))
    return sorted(mods)


def test_package_xml_parses_and_names_the_deps():
    root = ET.parse(REPO / 'package.xml').getroot()
    assert root.tag == 'package'
    assert root.get('format') == '3'
    assert root.findtext('name') == 'bathy_fix'
    assert root.findtext('license') == 'Apache-2.0'
    assert root.findtext('export/build_type') == 'ament_python'
    assert root.find('maintainer') is not None
    exec_depends = {e.text for e in root.findall('exec_depend')}
    missing = (ROS_EXEC_DEPENDS | PY_EXEC_DEPENDS) - exec_depends
    assert not missing, f'package.xml lacks exec_depend {sorted(missing)}'
    assert 'python3-pytest' in {e.text for e in root.findall('test_depend')}


def test_package_xml_version_matches_setup_and_module():
    import bathy_fix

    root = ET.parse(REPO / 'package.xml').getroot()
    assert root.findtext('version') == bathy_fix.__version__
    assert f"version='{bathy_fix.__version__}'" in (REPO / 'setup.py').read_text()


@pytest.mark.parametrize('module', _core_modules())
def test_core_module_imports_no_ros(module):
    """Importing a core module in a fresh interpreter loads no rclpy, no *_msgs, no rosbags."""
    code = (
        'import importlib, json, sys\n'
        f'importlib.import_module({module!r})\n'
        'print(json.dumps(sorted(sys.modules)))\n'
    )
    bad = _ros_modules_loaded(code, module)
    assert not bad, f'{module} imports ROS modules: {bad[:10]}'


def _ros_modules_loaded(code: str, what: str) -> list[str]:
    """The ROS modules in ``sys.modules`` after ``code`` ran in a fresh interpreter."""
    proc = subprocess.run(
        [sys.executable, '-c', code], cwd=REPO, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, f'importing {what} failed:\n{proc.stderr}'
    loaded = json.loads(proc.stdout.strip().splitlines()[-1])
    return sorted(
        name for name in loaded
        if name.split('.')[0].startswith(FORBIDDEN_PREFIXES)
        or name.split('.')[0].endswith(FORBIDDEN_SUFFIXES)
    )


def test_interfaces_import_no_ros():
    """The parameter tables, message conversions and the feed are ROS-shaped but ROS-free:
    importing every module of bathy_fix.interfaces at once loads no rclpy, *_msgs, rosbags."""
    modules = _core_modules(INTERFACES_DIR)
    assert 'bathy_fix.interfaces.messages.outgoing' in modules
    code = (
        'import importlib, json, sys\n'
        f'for m in {modules!r}:\n'
        '    importlib.import_module(m)\n'
        'print(json.dumps(sorted(sys.modules)))\n'
    )
    bad = _ros_modules_loaded(code, 'bathy_fix.interfaces')
    assert not bad, f'bathy_fix.interfaces imports ROS modules: {bad[:10]}'


def test_ament_index_finds_installed_package(monkeypatch):
    from ament_index_python.packages import get_package_share_directory
    from ament_index_python.resources import get_resource

    monkeypatch.setenv('AMENT_PREFIX_PATH', sys.prefix)
    share = Path(get_package_share_directory('bathy_fix'))
    assert share == Path(sys.prefix) / 'share' / 'bathy_fix', (
        f'bathy_fix share dir {share} is not under {sys.prefix}: run `make venv`'
    )
    assert (share / 'package.xml').is_file()
    _content, prefix = get_resource('packages', 'bathy_fix')
    assert Path(prefix) == Path(sys.prefix)


def test_installed_data_files_match_source():
    """Every shipped config/*.yaml, maps/* and launch/*.launch.py is installed under
    share/bathy_fix."""
    share = Path(sys.prefix) / 'share' / 'bathy_fix'
    for sub, pattern in (('config', '*.yaml'), ('maps', '*'), ('launch', '*.launch.py')):
        for src in (REPO / sub).glob(pattern):
            if src.is_file():
                assert (share / sub / src.name).is_file(), f'{src.name} not installed: make venv'


def test_console_scripts_declared_and_installed():
    dist = metadata.distribution('bathy_fix')
    eps = {ep.name: ep.value for ep in dist.entry_points if ep.group == 'console_scripts'}
    assert eps == CONSOLE_SCRIPTS
    # pip builds a wheel, which ignores setup.cfg's install_scripts: scripts go to bin/.
    bindir = Path(sys.prefix) / 'bin'
    for name in CONSOLE_SCRIPTS:
        assert (bindir / name).is_file(), f'{bindir / name} missing: run `make venv`'


def test_python_dash_m_bathy_fix_help():
    env = dict(os.environ)
    proc = subprocess.run(
        [sys.executable, '-m', 'bathy_fix', '--help'],
        cwd=REPO, capture_output=True, text=True, timeout=120, env=env,
    )
    assert proc.returncode == 0, proc.stderr
    assert 'usage' in proc.stdout.lower()
