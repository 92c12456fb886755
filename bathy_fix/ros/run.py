"""Every node's ``main()``: start-up, spinning and teardown, with the same exit codes.

:func:`run_node` is the body of the console scripts ``fix_node``, ``ekf_node`` and
``sim_node``: exit 0 on Ctrl-C or an external shutdown (also during start-up, e.g. while a
large map loads), 2 with a one-line message for a user error (a bad parameter, a map or bag
that does not load), a traceback only for a bug.
"""

from __future__ import annotations

import sys
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

__all__ = ["run_node", "teardown"]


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


def _spin(node, executor) -> int:
    executor.spin()
    return 0


def run_node(name: str, make_node: Callable[[], object], user_errors: tuple[type, ...],
             args: list[str] | None = None, spin: Callable[[object, object], int] = _spin,
             shutdown_timeout: float | None = 1.0) -> int:
    """rclpy.init, build the node, spin a SingleThreadedExecutor, tear down; the exit code.

    Parameters
    ----------
    name : the node's name, prefixed to the message of a user error
    make_node : builds the node (after rclpy.init)
    user_errors : exception types that are the user's to fix: printed as ``name: message`` on
        stderr, exit code 2
    args : command-line arguments for rclpy.init (None: sys.argv)
    spin : ``spin(node, executor) -> exit code``; default: ``executor.spin()`` until shutdown
    shutdown_timeout : for the executor's shutdown (s; None = wait for its callbacks)
    """
    rclpy.init(args=args)
    node = executor = None
    try:
        try:
            node = make_node()
        except user_errors as exc:
            print(f"{name}: {exc}", file=sys.stderr)
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        return spin(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    except Exception:
        if rclpy.ok():
            raise
        return 0  # Ctrl-C during start-up: rclpy's signal handler already shut the context down
    finally:
        teardown(node, executor, timeout_sec=shutdown_timeout)
