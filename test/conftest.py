"""Suite-wide test set-up: ROS isolation, markers, private rclpy contexts.

The environment defaults are set at import time, i.e. before any test module imports rclpy,
so that a bare ``python -m pytest`` is isolated as ``make test`` is:

* ``ROS_DOMAIN_ID``: random in 1..101 per run unless already set;
* ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: no DDS traffic leaves this host;
* ``AMENT_PREFIX_PATH``: the running environment (``sys.prefix``), where ``make venv``
  installs the ament index marker and ``share/bathy_fix``.

This module must not import rclpy itself (test/test_package.py checks core purity in a
subprocess, but collection should stay cheap for core-only runs).
"""

from __future__ import annotations

import os
import random
import sys

import pytest

os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 101)))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

# test/ is on sys.path in pytest's default (prepend) import mode, so ``import ros_helpers``
# works from any test module; re-exported here for convenience.
from ros_helpers import spin_until, wait_for_match  # noqa: E402

__all__ = ['spin_until', 'wait_for_match']


def pytest_configure(config: pytest.Config) -> None:
    # Also declared in setup.cfg [tool:pytest]; repeated so the marker exists if pytest is run
    # with another ini file.
    config.addinivalue_line('markers', 'slow: takes more than a few seconds (runs in make test)')


def pytest_report_header(config: pytest.Config) -> list[str]:
    keys = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'AMENT_PREFIX_PATH')
    return ['ros isolation: ' + ' '.join(f'{k}={os.environ.get(k)}' for k in keys)]


@pytest.fixture
def ros_context():
    """A private, initialised ``rclpy.Context``; shut down after the test.

    Pass it to nodes (``Node(..., context=ros_context)``) and executors. Nothing is shared with
    the global default context, so tests do not leak nodes into each other.
    """
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


@pytest.fixture
def ros_executor(ros_context):
    """A ``SingleThreadedExecutor`` on ``ros_context``; its nodes are destroyed at teardown."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=ros_context)
    try:
        yield executor
    finally:
        for node in list(executor.get_nodes()):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown(timeout_sec=1.0)
