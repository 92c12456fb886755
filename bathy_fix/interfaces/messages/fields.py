"""Reading message fields, and times: the error of a malformed message (ROS-free).

Messages are read by field name, so rclpy messages, rosbags-deserialized messages and plain
namespaces read alike (arrays are ``array.array`` in rclpy, ``numpy.ndarray`` in rosbags,
lists in hand-made namespaces).  Times are float seconds in the core and integer
nanoseconds (or ``builtin_interfaces/Time``: ``sec``, ``nanosec``) in messages and bags
(design §2); the conversions between them are here, once.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...errors import BathyFixError

__all__ = [
    "MessageError",
    "ns_of_sec",
    "sec_to_stamp",
    "split_ns",
    "stamp_ns",
    "stamp_or_nan",
    "stamp_to_sec",
]


class MessageError(BathyFixError, ValueError):
    """A ROS message is malformed (names the message type and the field)."""


# ----------------------------------------------------------------------------- times
def stamp_to_sec(stamp: Any) -> float:
    """Float seconds of a ``builtin_interfaces/Time`` (``sec``, ``nanosec``), of a message
    header (``.stamp``) or of a message with a header; floats pass through.

    Raises MessageError when the fields are missing or ``nanosec`` is outside [0, 1e9).
    """
    if isinstance(stamp, (int, float)) and not isinstance(stamp, bool):
        return float(stamp)
    if not hasattr(stamp, "sec") and hasattr(stamp, "stamp"):
        stamp = stamp.stamp
    if not hasattr(stamp, "sec") and hasattr(stamp, "header"):
        stamp = stamp.header.stamp
    try:
        sec = int(stamp.sec)
        nsec = int(stamp.nanosec)
    except (AttributeError, TypeError, ValueError):
        raise MessageError(f"stamp must have integer fields sec and nanosec, got "
                           f"{stamp!r}") from None
    if not 0 <= nsec < 1_000_000_000:
        raise MessageError(f"stamp.nanosec must be in [0, 1e9), got {nsec}")
    return sec + nsec * 1e-9


def sec_to_stamp(t: float) -> tuple[int, int]:
    """``(sec, nanosec)`` of float seconds (nanosec in [0, 1e9), rounded to the nanosecond)."""
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f"t must be finite, got {t!r}")
    # Split first: t * 1e9 at epoch times (~1.7e18) is past 2^53 and would round by up to
    # 128 ns; t - floor(t) is exact, so this is the nanosecond nearest to t itself.
    sec = math.floor(t)
    nsec = round((t - sec) * 1e9)
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return int(sec), int(nsec)


def ns_of_sec(t: float) -> int:
    """Integer nanoseconds of float seconds (:func:`sec_to_stamp`'s nanosecond)."""
    sec, nsec = sec_to_stamp(t)
    return sec * 1_000_000_000 + nsec


def split_ns(ns: int) -> tuple[int, int]:
    """(sec, nanosec) of an integer time in ns (nanosec in [0, 1e9))."""
    ns = int(ns)
    return ns // 1_000_000_000, ns % 1_000_000_000


def stamp_ns(stamp: Any) -> int:
    """Integer ns of a builtin_interfaces/Time (any object with ``sec`` and ``nanosec``)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def stamp_or_nan(msg: Any) -> float:
    """``msg.header.stamp`` in seconds, NaN when the header is missing or malformed."""
    try:
        return stamp_to_sec(msg.header)
    except (BathyFixError, ValueError, AttributeError):
        return math.nan


# ----------------------------------------------------------------------------- fields
def get(msg: Any, name: str, what: str) -> Any:
    """``msg.<name>``; MessageError naming ``what`` when the field is missing."""
    try:
        return getattr(msg, name)
    except AttributeError:
        raise MessageError(f"{what}: message has no field {name!r} "
                           f"(got {type(msg).__name__})") from None


def number(msg: Any, name: str, what: str) -> float:
    """``msg.<name>`` as a float; MessageError when it is missing or not a number."""
    v = get(msg, name, what)
    try:
        return float(v)
    except (TypeError, ValueError):
        raise MessageError(f"{what}.{name} must be a number, got {v!r}") from None


def array(value: Any, what: str, dtype=float) -> np.ndarray:
    """A flat array of ``value``; MessageError when it is not an array of numbers."""
    try:
        return np.asarray(value, dtype=dtype).reshape(-1)
    except (TypeError, ValueError):
        raise MessageError(f"{what} must be an array of numbers") from None


def vector(obj: Any, names: str, what: str) -> np.ndarray:
    """The float fields ``names`` (e.g. ``"xyz"``, ``"xyzw"``) of ``obj`` as an array."""
    return np.array([number(obj, n, what) for n in names], dtype=float)


def matrix(value: Any, n: int, what: str) -> np.ndarray:
    """An ``n * n`` row-major covariance as an (n, n) array; MessageError for another size."""
    a = array(value, what)
    if a.size != n * n:
        raise MessageError(f"{what} must have {n * n} values, got {a.size}")
    return a.reshape(n, n)


def frame_of(msg: Any) -> str:
    """``msg.header.frame_id`` ('' without a header)."""
    header = getattr(msg, "header", None)
    return str(getattr(header, "frame_id", "")) if header is not None else ""
