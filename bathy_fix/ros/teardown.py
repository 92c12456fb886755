"""The end of every node's ``main()``: executor, node and context, in that order."""

from __future__ import annotations

import rclpy

__all__ = ["teardown"]


def teardown(node, executor, timeout_sec: float | None = 1.0) -> None:
    """Shut ``executor`` down, destroy ``node`` (either may be None) and shut rclpy down.

    rclpy's SIGINT handler can shut the default context down between ``try_shutdown``'s own
    check and its shutdown call; that RuntimeError means the work is already done.
    """
    if executor is not None:
        executor.shutdown(timeout_sec=timeout_sec)
    if node is not None:
        node.destroy_node()
    try:
        rclpy.try_shutdown()
    except RuntimeError:
        pass
