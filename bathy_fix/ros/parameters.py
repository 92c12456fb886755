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
"""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from ..interfaces.params.table import ParamTable, is_builtin

__all__ = ["declare_table", "read_table"]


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
