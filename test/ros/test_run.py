"""bathy_fix.ros.run.run_node: the exit codes every node's main() shares.

In process, on rclpy's default context (run_node initialises and shuts it down itself); the
nodes' own main()s are run as processes in test_fix_node_process, test_ekf_node and
test_sim_node.
"""

from __future__ import annotations

import pytest
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from bathy_fix.errors import ConfigError
from bathy_fix.ros.run import run_node


class _Recorder:
    """make_node / spin stand-ins that record what run_node did with them."""

    def __init__(self, *, build_raises=None, spin_raises=None, spin_returns=0):
        self.build_raises, self.spin_raises, self.spin_returns = (build_raises, spin_raises,
                                                                  spin_returns)
        self.node = None
        self.destroyed = False

    def make_node(self):
        if self.build_raises is not None:
            raise self.build_raises
        rec = self

        class _Node(Node):
            def destroy_node(self):
                rec.destroyed = True
                super().destroy_node()

        self.node = _Node("lifecycle_test")
        return self.node

    def spin(self, node, executor):
        assert node is self.node and node in executor.get_nodes()
        if self.spin_raises is not None:
            raise self.spin_raises
        return self.spin_returns


@pytest.mark.parametrize("where", ["build", "spin"])
@pytest.mark.parametrize("exc", [KeyboardInterrupt(), ExternalShutdownException()])
def test_ctrl_c_or_external_shutdown_exits_0(where, exc):
    rec = _Recorder(**{f"{where}_raises": exc})
    assert run_node("x_node", rec.make_node, (ConfigError,), [], spin=rec.spin) == 0
    assert rec.destroyed == (where == "spin")
    assert not rclpy.ok()


def test_user_error_exits_2_with_one_line(capsys):
    rec = _Recorder(build_raises=ConfigError("frequency must be > 0, got -3"))
    assert run_node("x_node", rec.make_node, (ConfigError,), [], spin=rec.spin) == 2
    assert capsys.readouterr().err == "x_node: frequency must be > 0, got -3\n"
    assert not rclpy.ok()


def test_spin_exit_code_is_returned_and_the_node_destroyed():
    rec = _Recorder(spin_returns=1)
    assert run_node("x_node", rec.make_node, (ConfigError,), [], spin=rec.spin) == 1
    assert rec.destroyed and not rclpy.ok()


def test_a_bug_is_raised_not_hidden():
    rec = _Recorder(spin_raises=ZeroDivisionError("a bug"))
    with pytest.raises(ZeroDivisionError, match="a bug"):
        run_node("x_node", rec.make_node, (ConfigError,), [], spin=rec.spin)
    assert rec.destroyed and not rclpy.ok()


def test_an_error_after_rclpy_shut_down_is_a_ctrl_c_during_start_up():
    """rclpy's SIGINT handler shuts the context down and the interrupted call then fails with
    whatever error it meets (e.g. a publisher on a dead context): that is an exit 0."""
    def make_node():
        rclpy.shutdown()
        raise RuntimeError("context is not valid")

    assert run_node("x_node", make_node, (ConfigError,), []) == 0
