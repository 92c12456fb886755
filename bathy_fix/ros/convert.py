"""rclpy messages: from outgoing descriptions, and copied from and to rosbags messages.

rosbags deserializes into its own dataclasses (``msg.__msgtype__ == "sensor_msgs/msg/Imu"``,
numpy arrays for numeric sequences); rclpy publishes its generated classes.  Field names
are the same, so one recursive fill serves every type::

    from bathy_fix.ros.convert import to_message, to_rclpy, from_rclpy, rclpy_class

    ros_msg = to_message(outgoing.fix(out, ns, "map"))   # a described outgoing message
    ros_msg = to_rclpy(bag_msg)                          # type from bag_msg.__msgtype__
    ros_msg = to_rclpy(bag_msg, "sensor_msgs/msg/Imu")   # or given explicitly
    bag_msg = from_rclpy(ros_msg, typestore)             # rosbags typestore (Jazzy)

Type names may be given as ``pkg/msg/Name`` or ``pkg/Name``.  What bathy_fix sends is
described once (:mod:`bathy_fix.interfaces.messages.outgoing`) and filled here for rclpy, as
:func:`bathy_fix.bag.types.to_rosbags` fills it for rosbags.
"""

from __future__ import annotations

import array
import importlib
from functools import lru_cache
from typing import Any, Mapping

import numpy as np

from ..interfaces.messages.outgoing import Outgoing

__all__ = ["ConversionError", "from_rclpy", "msgtype_of", "rclpy_class", "to_message",
           "to_rclpy"]


class ConversionError(ValueError):
    """A message type cannot be imported or a field cannot be copied."""


def _split(msgtype: str) -> tuple[str, str]:
    parts = [p for p in str(msgtype).replace("::", "/").split("/") if p]
    if len(parts) == 3 and parts[1] in ("msg", "srv", "action"):
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise ConversionError(f"message type {msgtype!r} is not 'pkg/msg/Name' or 'pkg/Name'")


@lru_cache(maxsize=None)
def rclpy_class(msgtype: str) -> type:
    """The rclpy message class of ``msgtype`` (e.g. ``sensor_msgs/msg/LaserScan``)."""
    pkg, name = _split(msgtype)
    try:
        mod = importlib.import_module(f"{pkg}.msg")
        return getattr(mod, name)
    except (ImportError, AttributeError) as exc:
        raise ConversionError(f"message type {msgtype!r} is not available to rclpy "
                              f"({exc})") from exc


def msgtype_of(msg: Any) -> str:
    """``pkg/msg/Name`` of an rclpy or rosbags message instance."""
    t = getattr(msg, "__msgtype__", None)
    if t:
        return str(t)
    cls = type(msg)
    mod = cls.__module__.split(".")
    if len(mod) >= 2 and mod[1] == "msg":
        return f"{mod[0]}/msg/{cls.__name__}"
    raise ConversionError(f"cannot tell the message type of {cls.__name__}")


def _element_type(type_str: str) -> str | None:
    """Nested message type of a field type string, or None for primitives."""
    s = type_str
    if s.startswith("sequence<"):
        s = s[len("sequence<"):].rstrip(">").split(",")[0].strip()
    if "[" in s:
        s = s[: s.index("[")]
    return s if "/" in s else None


def _primitive(value: Any, type_str: str) -> Any:
    if isinstance(value, np.ndarray):
        if value.dtype == np.bool_:
            return [bool(v) for v in value]
        if type_str in ("sequence<uint8>", "sequence<octet>") or type_str.startswith(
                ("uint8[", "octet[")):
            return array.array("B", value.astype(np.uint8, copy=False).tobytes()) \
                if type_str.startswith("sequence") else value.astype(np.uint8)
        return value
    if isinstance(value, np.generic):
        value = value.item()
    if type_str == "octet" and isinstance(value, int):   # a ROS byte: rclpy takes bytes
        return bytes([value])
    return value


#: array.array type code of the numeric sequence element types an ndarray may fill
_TYPECODES = {"float": "f", "double": "d"}


def to_message(message: Outgoing) -> Any:
    """The rclpy message of an outgoing description, ready to publish.

    Raises ConversionError naming the type and field when the description has a field the
    type does not, or a value that does not fit.
    """
    return _fill(rclpy_class(message.msgtype), message.fields)


def _fill(cls: type, src: Any) -> Any:
    """An instance of the rclpy class ``cls`` with the fields of ``src``: a mapping (an
    outgoing description, whose every key must be a field of ``cls``) or a message object
    (rosbags: those of its attributes that are fields)."""
    out = cls()
    types = cls.get_fields_and_field_types()
    if isinstance(src, Mapping):
        unknown = sorted(set(src) - set(types))
        if unknown:
            raise ConversionError(f"{cls.__module__}.{cls.__name__} has no field(s) {unknown}")
        items: Any = src.items()
    else:
        items = ((name, getattr(src, name)) for name in types if hasattr(src, name))
    for name, value in items:
        type_str = types[name]
        elem = _element_type(type_str)
        try:
            if elem is None:
                code = _TYPECODES.get(type_str[len("sequence<"):-1])
                if code and type_str.startswith("sequence<") and isinstance(value, np.ndarray):
                    value = array.array(code, value.astype(code, copy=False).tobytes())
                setattr(out, name, _primitive(value, type_str))
            elif type_str.startswith("sequence<") or "[" in type_str:
                setattr(out, name, [_fill(rclpy_class(elem), v) for v in value])
            else:
                setattr(out, name, _fill(rclpy_class(elem), value))
        except (TypeError, ValueError, AssertionError) as exc:
            raise ConversionError(f"{cls.__module__}.{cls.__name__}.{name} ({type_str}): "
                                  f"cannot set {type(value).__name__}: {exc}") from exc
    return out


def to_rclpy(msg: Any, msgtype: str | None = None) -> Any:
    """Copy a rosbags (or any attribute-compatible) message into the rclpy class.

    Raises ConversionError naming the type and field when a value does not fit.
    """
    return _fill(rclpy_class(msgtype or msgtype_of(msg)), msg)


def from_rclpy(msg: Any, typestore: Any, msgtype: str | None = None) -> Any:
    """Copy an rclpy message into the rosbags dataclass of ``typestore`` (for writing bags)."""
    name = msgtype or msgtype_of(msg)
    pkg, short = _split(name)
    full = f"{pkg}/msg/{short}"
    try:
        cls = typestore.types[full]
    except KeyError:
        raise ConversionError(f"message type {full!r} is not in the rosbags typestore") from None
    return _copy_from(cls, msg, typestore)


def _copy_from(cls: type, src: Any, typestore: Any) -> Any:
    kwargs = {}
    rcls = type(src)
    for name, type_str in rcls.get_fields_and_field_types().items():
        value = getattr(src, name)
        elem = _element_type(type_str)
        if elem is None:
            if isinstance(value, array.array):
                value = np.frombuffer(value, dtype=np.dtype(value.typecode)).copy() \
                    if value.typecode != "B" else np.frombuffer(value, np.uint8).copy()
            elif isinstance(value, np.ndarray):
                value = value.copy()
            elif isinstance(value, (list, tuple)) and type_str.startswith(("sequence<", )):
                value = np.asarray(value)
            elif isinstance(value, bytes):
                value = np.frombuffer(value, np.uint8).copy()
            kwargs[name] = value
        else:
            pkg, short = _split(elem)
            sub = typestore.types[f"{pkg}/msg/{short}"]
            if type_str.startswith("sequence<") or "[" in type_str:
                kwargs[name] = [_copy_from(sub, v, typestore) for v in value]
            else:
                kwargs[name] = _copy_from(sub, value, typestore)
    return cls(**kwargs)
