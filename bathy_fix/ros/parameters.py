"""Declare a node's parameter table on an rclpy node and read it back validated.

The one place where a :class:`~bathy_fix.interfaces.params.table.ParamTable` meets rclpy,
used by every node (``fix_node``, ``ekf_node``, ``sim_node``), so that their parameters are
declared, described and checked alike:

* every table entry is declared with its default and a ``ParameterDescriptor`` (the
  description with its choices, kind and default; read-only unless the entry is a run-time
  one (``ParamSpec.runtime``, applied by :mod:`bathy_fix.ros.managed`); dynamic typing, so
  that an integer may set a float and the table does the converting);
* every override rclpy was given (``-p``, ``--params-file`` with its ``/**`` and node
  sections merged) that is not a declared parameter, not ROS's own and not another bathy_fix
  node's (a shared ``/**`` section) stops start-up with the table's "unknown parameter"
  error, as a parameter file's unknown key does;
* the values are validated by the table (:class:`bathy_fix.errors.ConfigError` naming the
  key) into the node's value object.

:func:`help_text` is what a node prints for ``--help`` (:func:`bathy_fix.ros.run.run_node`):
its usage and the same table, without starting the node.
"""

from __future__ import annotations

import textwrap
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from ..interfaces.params.table import ParamTable, is_builtin, yaml_value

__all__ = ["declare_table", "help_text", "read_table"]

_HELP_WIDTH = 99


def help_text(table: ParamTable, summary: str = "") -> str:
    """A node's ``--help``: what it is, how to set its parameters, and its parameter table
    (name, kind, default; the description below each, grouped as in the YAML file).

    Parameters
    ----------
    table : the node's parameter table
    summary : one line saying what the node does
    """
    name = table.node_name
    usage = (f"usage: {name} [-h] [--ros-args [-p NAME:=VALUE ...] [--params-file FILE ...] "
             "[-r __ns:=/NAMESPACE] [-p use_sim_time:=true]]")
    when = ("those marked [runtime] can be changed with `ros2 param set`, the rest are read "
            "at start-up; " if table.runtime_names else "read once at start-up; ")
    rules = ("Parameters (" + when + "an unknown or misspelt one stops start-up). A "
             f"parameter file has a '{name}:' or '/**:' section with 'ros__parameters:'; "
             "docs/parameters.md lists every node's.")
    out = [*textwrap.wrap(f"{name}: {summary}" if summary else name, _HELP_WIDTH), "",
           *textwrap.wrap(usage, _HELP_WIDTH, subsequent_indent=" " * (8 + len(name))), "",
           *textwrap.wrap(rules, _HELP_WIDTH), ""]
    width = max(len(s.name) for s in table.specs) + 2
    for spec in table.specs:
        if spec.name in table.groups:
            out += [f"  {table.groups[spec.name]}:"]
        mark = "  [runtime]" if spec.runtime else ""
        line = f"  {spec.name:<{width}}{spec.kind:<7} {yaml_value(spec.plain_default)}{mark}"
        if len(line) > _HELP_WIDTH:  # a long list default (beam_vectors) goes on
            indent = " " * (width + 10)
            line = "\n".join(textwrap.wrap(line, _HELP_WIDTH, subsequent_indent=indent))
        out.append(line)
        out += textwrap.wrap(spec.full_description(), _HELP_WIDTH, initial_indent=" " * 6,
                             subsequent_indent=" " * 6)
    return "\n".join(out)


def declare_table(node: Node, table: ParamTable, validate: bool = True) -> Any:
    """Declare ``table`` on ``node``; its validated value object (:func:`read_table`), or
    None with ``validate=False`` (a managed node validates when it is configured).

    Raises
    ------
    ConfigError
        As :func:`read_table`.
    """
    for spec in table.specs:
        desc = ParameterDescriptor(
            description=table.ros_description(spec),
            additional_constraints=f"one of {list(spec.choices)}" if spec.choices else "",
            dynamic_typing=True, read_only=table.read_only and not spec.runtime)
        node.declare_parameter(spec.name, spec.default, desc)
    return read_table(node, table) if validate else None


def read_table(node: Node, table: ParamTable) -> Any:
    """The node's current values of ``table`` (declared), validated.

    Raises
    ------
    ConfigError
        An invalid value, or an override that is not one of the node's parameters (the
        message names the key and the closest known name).
    """
    values = {name: node.get_parameter(name).value for name in table.names}
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    for name in sorted(overrides):
        if name in table.by_name or is_builtin(name) or table.is_shared(name):
            continue
        values[name] = overrides[name].value  # validate() names it, with a hint
    return table.validate(values, source=f"node {node.get_fully_qualified_name()}")
