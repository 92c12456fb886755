"""Helpers for ROS tests without launch files (after rclpy's own tests).

Use with the ``ros_context`` / ``ros_executor`` fixtures of ``test/conftest.py``::

    from ros_helpers import spin_until, wait_for_match

    def test_round_trip(ros_context, ros_executor):
        node = MyNode(context=ros_context)
        ros_executor.add_node(node)
        assert wait_for_match(ros_executor, pub, subscriptions=1)
        assert spin_until(ros_executor, lambda: received, timeout_sec=5.0)

Never sleep in a test: spin with a bound and assert on the predicate.
"""

from __future__ import annotations

import time
from typing import Any, Callable

__all__ = ['spin_until', 'wait_for_match']

SPIN_STEP_SEC = 0.05


def spin_until(executor: Any, predicate: Callable[[], bool], timeout_sec: float) -> bool:
    """Spin ``executor`` in bounded steps until ``predicate()`` is true.

    Parameters
    ----------
    executor : rclpy.executors.Executor
        Executor holding the nodes whose callbacks must run.
    predicate : callable
        Called with no argument before each step; truthy ends the loop.
    timeout_sec : float
        Wall-clock bound, seconds.

    Returns
    -------
    bool
        The last value of ``predicate()``: True if it became true in time.
    """
    if timeout_sec < 0:
        raise ValueError(f'timeout_sec must be >= 0, got {timeout_sec!r}')
    deadline = time.monotonic() + timeout_sec
    while not predicate():
        if time.monotonic() >= deadline:
            return bool(predicate())
        executor.spin_once(timeout_sec=SPIN_STEP_SEC)
    return True


def wait_for_match(
    executor: Any,
    endpoint: Any,
    count: int = 1,
    timeout_sec: float = 10.0,
) -> bool:
    """Spin until a publisher sees ``count`` subscriptions, or a subscription ``count`` publishers.

    Discovery is asynchronous: wait for it before publishing, or the first messages are lost.

    Parameters
    ----------
    executor : rclpy.executors.Executor
    endpoint : rclpy.publisher.Publisher or rclpy.subscription.Subscription
    count : int
        Number of matched endpoints to wait for.
    timeout_sec : float
        Wall-clock bound, seconds.
    """
    if hasattr(endpoint, 'get_subscription_count'):
        def matched() -> bool:
            return endpoint.get_subscription_count() >= count
    elif hasattr(endpoint, 'get_publisher_count'):
        def matched() -> bool:
            return endpoint.get_publisher_count() >= count
    else:
        raise ValueError(f'endpoint must be a Publisher or Subscription, got {type(endpoint)!r}')
    return spin_until(executor, matched, timeout_sec)
