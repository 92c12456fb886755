"""Every node's ``main()``: start-up, spinning and teardown, with the same exit codes.

:func:`run_node` is the body of the console scripts ``fix_node``, ``ekf_node`` and
``sim_node``: exit 0 on Ctrl-C or an external shutdown (also during start-up, e.g. while a
large map loads), 2 with a one-line message for a user error (a bad parameter, a map or bag
that does not load, a ``--params-file`` that does not exist or that rcl cannot parse, a ROS
argument rcl refuses), a traceback only for a bug.

Before rclpy starts, the command line is looked at for two things a user asks of any
program: ``-h`` / ``--help`` prints the node's parameter table
(:func:`bathy_fix.ros.parameters.help_text`) and exits 0 without starting the node, and a
``--params-file`` that is not a readable file is named in one line instead of rcl's
``RCLError`` traceback.
"""

from __future__ import annotations

import os
import re
import sys
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

__all__ = ["HELP_FLAGS", "check_command_line", "run_node", "teardown"]

#: The command-line words that ask a node for its help instead of starting it.
HELP_FLAGS = ("-h", "--help")


def _ros_args_files(argv: list[str]) -> list[str]:
    """The ``--params-file`` paths inside the ``--ros-args`` sections of ``argv``."""
    files, in_ros, i = [], False, 0
    while i < len(argv):
        a = argv[i]
        if a == "--ros-args":
            in_ros = True
        elif a == "--":
            in_ros = False
        elif in_ros and a == "--params-file":
            files.append(argv[i + 1] if i + 1 < len(argv) else "")
            i += 1
        i += 1
    return files


def check_command_line(name: str, argv: list[str]) -> str | None:
    """The one-line error for a ``--params-file`` of ``argv`` that rcl could not open
    (missing, empty argument, a directory, unreadable), None when every file is readable."""
    for path in _ros_args_files(argv):
        if not path:
            return f"{name}: --params-file needs a file name"
        if not os.path.exists(path):
            return f"{name}: --params-file {path}: no such file"
        if not os.path.isfile(path) or not os.access(path, os.R_OK):
            return f"{name}: --params-file {path}: not a readable file"
    return None


def _rcl_message(exc: Exception) -> str:
    """rcl's error text without its C source locations (``, at /src/parser.c:271``)."""
    return re.sub(r",? at /\S+:\d+", "", str(exc)).strip()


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
             shutdown_timeout: float | None = 1.0, help_text: Callable[[], str] | None = None,
             kernels: bool = False) -> int:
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
    help_text : gives what ``-h`` / ``--help`` prints (the parameter table); None: the help
        flags go to rclpy as any other argument
    kernels : the node runs the numba kernels: say so in one line on stderr when they will
        compile first (:func:`bathy_fix.core.kernels.compile_notice`)
    """
    argv = list(sys.argv if args is None else args)
    if help_text is not None and any(a in HELP_FLAGS for a in argv):
        try:
            print(help_text(), flush=True)
        except BrokenPipeError:  # `fix_node --help | head`: the reader has all it wanted
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    problem = check_command_line(name, argv)
    if problem is not None:
        print(problem, file=sys.stderr)
        return 2
    if kernels:
        from ..core.kernels import compile_notice

        notice = compile_notice(name)
        if notice:
            print(notice, file=sys.stderr, flush=True)
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    try:
        rclpy.init(args=args)
    except _rclpy.UnknownROSArgsError as exc:
        print(f"{name}: unknown ROS arguments {_rcl_message(exc)} (see --help)",
              file=sys.stderr)
        return 2
    except _rclpy.RCLError as exc:  # e.g. a params file rcl cannot parse
        print(f"{name}: {_rcl_message(exc)}", file=sys.stderr)
        return 2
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
