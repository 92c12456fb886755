"""The ROS 2 Jazzy message types of rosbags, and rosbags messages from outgoing descriptions.

:func:`typestore` is the one typestore the reader and writer use (rosbags' ``LATEST`` is a
later distribution than the nodes').  :func:`to_rosbags` fills the rosbags dataclass of an
:class:`~bathy_fix.interfaces.messages.outgoing.Outgoing` description field by field from the
typestore's field definitions, as :func:`bathy_fix.ros.convert.to_message` fills the rclpy
class: the message itself is described once, in :mod:`bathy_fix.interfaces.messages.outgoing`.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ..interfaces.messages.outgoing import Outgoing

__all__ = ["MSG_DIR", "shipped_types", "to_rosbags", "typestore"]

#: Message definitions the package ships for types that the Jazzy store lacks
#: (``<package>/msg/<Name>.msg``): marine_acoustic_msgs' SonarDetections and its parts.
MSG_DIR = Path(__file__).with_name("msg")

#: NumPy dtype of each numeric ROS base type (arrays and sequences of them are ndarrays).
_DTYPES = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8,
           "uint8": np.uint8, "int16": np.int16, "uint16": np.uint16, "int32": np.int32,
           "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64,
           "float32": np.float32, "float64": np.float64}


def shipped_types() -> dict:
    """rosbags type definitions of the shipped ``.msg`` files (:data:`MSG_DIR`), keyed
    ``<package>/msg/<Name>``."""
    types: dict = {}
    for path in sorted(MSG_DIR.glob("*/msg/*.msg")):
        name = f"{path.parent.parent.name}/msg/{path.stem}"
        types.update(get_types_from_msg(path.read_text(), name))
    return types


@lru_cache(maxsize=1)
def typestore():
    """The ROS 2 Jazzy typestore (explicitly: rosbags' LATEST is a later distribution), with
    the shipped message definitions (:func:`shipped_types`) registered, so that bags of
    ``marine_acoustic_msgs/msg/SonarDetections`` read and write without that package."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(shipped_types())
    return ts


def to_rosbags(message: Outgoing) -> Any:
    """The rosbags message (Jazzy typestore) of ``message``, ready for ``serialize_cdr``.

    Raises
    ------
    ValueError
        The description lacks a field of the type, has one the type does not, or gives an
        array of the wrong size (the message names the field).
    """
    return _build(message.msgtype, message.fields)


def _build(msgtype: str, values: Mapping[str, Any]) -> Any:
    ts = typestore()
    try:
        cls = ts.types[msgtype]
        _, defs = ts.fielddefs[msgtype]
    except KeyError:
        raise ValueError(f"message type {msgtype!r} is not in the Jazzy typestore") from None
    names = [name for name, _ in defs]
    extra = sorted(set(values) - set(names))
    if extra:
        raise ValueError(f"{msgtype} has no field(s) {extra}")
    kwargs = {}
    for name, (node, desc) in defs:
        if name not in values:
            raise ValueError(f"{msgtype}.{name} is not given")
        kwargs[name] = _value(node, desc, values[name], f"{msgtype}.{name}")
    return cls(**kwargs)


def _value(node: Nodetype, desc: Any, value: Any, what: str) -> Any:
    """One field's value as the rosbags dataclass holds it."""
    if node == Nodetype.NAME:
        return _build(desc, value)
    if node == Nodetype.BASE:
        base = desc[0]
        if base == "string":
            return str(value)
        if base == "bool":
            return bool(value)
        return float(value) if base.startswith("float") else int(value)
    (elem_node, elem_desc), size = desc
    if elem_node == Nodetype.BASE and elem_desc[0] in _DTYPES:
        a = np.ascontiguousarray(np.asarray(value, dtype=_DTYPES[elem_desc[0]]).reshape(-1))
        if node == Nodetype.ARRAY and a.size != size:
            raise ValueError(f"{what} must have {size} values, got {a.size}")
        return a
    return [_value(elem_node, elem_desc, v, what) for v in value]
