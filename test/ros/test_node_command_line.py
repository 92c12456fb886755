"""The nodes' command line before rclpy starts (issue 22, items 7, 8 and 10).

``--help`` prints the parameter table and exits 0 without initialising rclpy (so without
starting the node); a ``--params-file`` that is missing or that rcl cannot parse is one line
on stderr and exit 2, never an ``RCLError`` traceback; a parameter file written as ROS users
write it (``2e-5``) is read by rcl as a number.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

rclpy = pytest.importorskip("rclpy")

from bathy_fix.interfaces.params import ekf_node as ep  # noqa: E402
from bathy_fix.interfaces.params import fix_node as fp  # noqa: E402
from bathy_fix.interfaces.params import sim_node as sp  # noqa: E402
from bathy_fix.ros import ekf_node, fix_node, sim_node  # noqa: E402
from bathy_fix.ros.ekf_node import EkfNode  # noqa: E402
from bathy_fix.ros.run import check_command_line  # noqa: E402

NODES = [pytest.param(m.main, t.TABLE, id=t.NODE_NAME)
         for m, t in ((fix_node, fp), (ekf_node, ep), (sim_node, sp))]


@pytest.mark.parametrize("flag", ["--help", "-h"])
@pytest.mark.parametrize("main, table", NODES)
def test_help_prints_the_parameter_table_without_starting(main, table, flag, capsys):
    assert main([table.node_name, flag]) == 0
    assert not rclpy.ok()  # rclpy.init never ran: no node, no publisher
    out = capsys.readouterr().out
    assert out.startswith(f"{table.node_name}: ")
    lines = out.splitlines()
    for spec in table.specs:  # every parameter, its kind and default on one line
        assert any(ln.split()[:2] == [spec.name, spec.kind] for ln in lines), spec.name
    assert max(len(ln) for ln in lines) <= 99


def test_help_in_ros_args_is_help_too(capsys):
    assert ekf_node.main(["ekf_node", "--ros-args", "-p", "frequency:=20.0", "--help"]) == 0
    assert "heading_bias_rw" in capsys.readouterr().out


@pytest.mark.parametrize("main, table", NODES)
def test_missing_params_file_is_one_line(main, table, tmp_path, capsys):
    missing = tmp_path / "nope.yaml"
    assert main([table.node_name, "--ros-args", "--params-file", str(missing)]) == 2
    err = capsys.readouterr().err
    assert err == f"{table.node_name}: --params-file {missing}: no such file\n"
    assert not rclpy.ok()


def test_params_file_errors_named(tmp_path, capsys):
    assert check_command_line("x", ["x", "--ros-args", "--params-file"]) == (
        "x: --params-file needs a file name")
    assert check_command_line("x", ["x", "--ros-args", "--params-file", str(tmp_path)]) == (
        f"x: --params-file {tmp_path}: not a readable file")
    # a --params-file outside --ros-args is the program's, not rcl's: not checked
    assert check_command_line("x", ["x", "--params-file", "nope.yaml"]) is None
    bad = tmp_path / "bad.yaml"
    bad.write_text("ekf_node: [\n")
    assert ekf_node.main(["ekf_node", "--ros-args", "--params-file", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("ekf_node: ") and str(bad) in err
    assert "/project/src" not in err and "Traceback" not in err
    assert ekf_node.main(["ekf_node", "--ros-args", "--bogus"]) == 2
    assert "unknown ROS arguments ['--bogus']" in capsys.readouterr().err


def test_exponent_floats_from_a_params_file_and_the_command_line(ros_context, tmp_path):
    """rcl reads ``2e-5`` as a float (the table refuses a string): the README's way."""
    f = tmp_path / "ekf.yaml"
    f.write_text("ekf_node:\n  ros__parameters:\n    heading_bias_rw: 2e-5\n")
    node = EkfNode(context=ros_context, cli_args=["--ros-args", "--params-file", str(f),
                                                  "-p", "frequency:=2e1"])
    try:
        assert node.params.heading_bias_rw == pytest.approx(2e-5)
        assert node.params.frequency == 20.0
    finally:
        node.destroy_node()


def test_sim_node_help_process_publishes_nothing():
    """The issue's case: ``sim_node --help`` began publishing; now it prints and exits."""
    r = subprocess.run([sys.executable, "-m", "bathy_fix.ros.sim_node", "--help"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "bag_path" in r.stdout and "restamp" in r.stdout
    assert "playing" not in r.stderr and "live simulation" not in r.stderr


def test_help_into_a_closed_pipe_is_no_traceback():
    r = subprocess.run(["bash", "-c", f"set -o pipefail; '{sys.executable}' -m "
                        "bathy_fix.ros.ekf_node --help | head -1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ekf_node: ") and "Traceback" not in r.stderr
