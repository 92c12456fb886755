"""Parameter-table machinery shared by :mod:`bathy_fix.params` and :mod:`bathy_fix.ekf_params`.

ROS-free.  A node's parameters are a table of :class:`ParamSpec` entries; this module holds
what does not depend on one table: the spec type, value checks, conversion of one YAML / ROS
value to its kind, the loop that validates a mapping of values against a table, and the
reader of ROS-style parameter files.  The tables themselves, the validated value objects,
the cross checks and each node's defaults (``NODE_NAME``) live in the node's own module.

Kinds: ``str``, ``float``, ``int``, ``bool``, ``float3`` (list of three numbers).  Integers
are accepted where a float is expected.  Every error is a :class:`bathy_fix.errors.ConfigError`
whose message names the node and the key.
"""

from __future__ import annotations

import difflib
import math
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from .errors import ConfigError

__all__ = [
    "KINDS",
    "ROS_BUILTIN_PARAMS",
    "ROS_BUILTIN_PREFIXES",
    "ParamSpec",
    "ParamsBase",
    "all_gt",
    "closest",
    "convert",
    "defaults_of",
    "field_default",
    "flatten",
    "frame_id",
    "ge",
    "gt",
    "is_builtin",
    "is_number",
    "load_params_yaml",
    "node_matches",
    "nonempty",
    "topic",
    "validate_values",
    "within",
]

#: Parameters that rclpy declares itself (or that ROS tools set); accepted, never ours.
ROS_BUILTIN_PARAMS = ("use_sim_time", "start_type_description_service")
#: Name prefixes of ROS's own parameters (``qos_overrides.<topic>.<policy>``).
ROS_BUILTIN_PREFIXES = ("qos_overrides.",)

#: The value kinds a :class:`ParamSpec` may have.
KINDS = ("str", "float", "int", "bool", "float3")

Check = Callable[[Any], "str | None"]


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, default, kind, description and an optional value check.

    ``check(value)`` gets the converted value and returns None when it is fine, else a
    phrase saying what is required ("must be > 0").  ``choices``: the allowed values of a
    ``str``.  ``allow_inf``: a ``float`` that may be ``+inf``.
    """

    name: str
    default: Any
    kind: str
    description: str
    check: Callable[[Any], str | None] | None = None
    choices: tuple[str, ...] | None = None
    allow_inf: bool = False


class ParamsBase:
    """Methods shared by the validated value objects (frozen dataclasses, one field a parameter).

    A subclass's fields are its table in table order; after the node module defines its
    ``validate`` it sets ``<Class>._validate = staticmethod(validate)`` for :meth:`replace`.
    """

    def to_dict(self) -> dict[str, Any]:
        """Plain values (lists for float3) keyed by parameter name, in table order."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    def replace(self, **changes: Any):
        """A validated copy with some values changed."""
        d = self.to_dict()
        d.update(changes)
        return type(self)._validate(d)


# ----------------------------------------------------------------------------- checks
def gt(lo: float) -> Check:
    """Check ``value > lo``."""
    return lambda v: None if v > lo else f"must be > {lo:g}"


def ge(lo: float) -> Check:
    """Check ``value >= lo``."""
    return lambda v: None if v >= lo else f"must be >= {lo:g}"


def all_gt(lo: float) -> Check:
    """Check that every element of a ``float3`` is ``> lo``."""
    return lambda v: None if all(x > lo for x in v) else f"must all be > {lo:g}"


def within(lo: float, hi: float, lo_open: bool = False, hi_open: bool = False) -> Check:
    """Check that the value lies in the interval from ``lo`` to ``hi`` (ends open or closed)."""
    def check(v):
        ok_lo = v > lo if lo_open else v >= lo
        ok_hi = v < hi if hi_open else v <= hi
        if ok_lo and ok_hi:
            return None
        return (f"must be in {'(' if lo_open else '['}{lo:g}, {hi:g}"
                f"{')' if hi_open else ']'}")
    return check


def topic(allow_empty: bool = False) -> Check:
    """Check a ROS topic name (no spaces, no trailing or double '/'); '' only if allowed."""
    def check(v: str):
        if v == "":
            return None if allow_empty else "must be a topic name, not empty"
        if any(c.isspace() for c in v) or v.endswith("/") or "//" in v:
            return "must be a valid ROS topic name (no spaces, no trailing or double '/')"
        return None
    return check


def frame_id(allow_empty: bool = True) -> Check:
    """Check a frame id (no spaces); with ``allow_empty=False`` a blank one is refused."""
    def check(v: str) -> str | None:
        if not allow_empty and not v.strip():
            return "must not be empty"
        if any(c.isspace() for c in v):
            return "must be a frame id without spaces"
        return None
    return check


def nonempty(v: str) -> str | None:
    """Check that a string is not blank."""
    return None if v.strip() else "must not be empty"


# ----------------------------------------------------------------------------- conversion
def is_builtin(name: str) -> bool:
    """True for ROS's own parameters (``use_sim_time``, ``qos_overrides.*``, ...)."""
    return name in ROS_BUILTIN_PARAMS or name.startswith(ROS_BUILTIN_PREFIXES)


def is_number(v: Any) -> bool:
    """True for int / float (not bool) and numpy integer / float scalars."""
    if isinstance(v, bool):
        return False
    if isinstance(v, (int, float)):
        return True
    return (type(v).__module__ == "numpy" and hasattr(v, "dtype") and v.dtype.kind in "iuf"
            and getattr(v, "ndim", 1) == 0)


def convert(spec: ParamSpec, value: Any, node_name: str) -> Any:
    """``value`` converted to ``spec.kind`` and checked (``float3`` becomes a tuple).

    Raises
    ------
    ConfigError
        ``"<node_name> parameter '<name>' must ..."``: wrong type, non-finite number (a
        ``float`` with ``allow_inf`` may be ``+inf``), value not in ``choices``, or the
        spec's check fails.
    """
    key = f"{node_name} parameter {spec.name!r}"
    kind = spec.kind
    if kind == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {type(value).__name__} {value!r}")
        out: Any = value
        if spec.choices is not None and value not in spec.choices:
            raise ConfigError(f"{key} must be one of {list(spec.choices)}, got {value!r}")
    elif kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {type(value).__name__} "
                              f"{value!r}")
        out = value
    elif kind == "int":
        if (not is_number(value) or not math.isfinite(float(value))
                or float(value) != int(value)):
            raise ConfigError(f"{key} must be an integer, got {type(value).__name__} "
                              f"{value!r}")
        out = int(value)
    elif kind == "float":
        if not is_number(value):
            raise ConfigError(f"{key} must be a number, got {type(value).__name__} {value!r}")
        out = float(value)
        if math.isnan(out) or (math.isinf(out) and not (spec.allow_inf and out > 0)):
            raise ConfigError(f"{key} must be finite{' or .inf' if spec.allow_inf else ''}, "
                              f"got {value!r}")
    elif kind == "float3":
        try:
            seq = list(value)
        except TypeError:
            seq = None
        if isinstance(value, (str, bytes)) or seq is None or len(seq) != 3 or not all(
                is_number(v) for v in seq):
            raise ConfigError(f"{key} must be a list of 3 numbers, got {value!r}")
        out = tuple(float(v) for v in seq)
        if not all(math.isfinite(v) for v in out):
            raise ConfigError(f"{key} must be finite, got {value!r}")
    else:  # pragma: no cover
        raise AssertionError(kind)
    if spec.check is not None:
        problem = spec.check(out)
        if problem:
            raise ConfigError(f"{key} {problem}, got {value!r}")
    return out


def field_default(spec: ParamSpec) -> Any:
    """The default as a value-object field holds it (``float3`` lists become tuples)."""
    return tuple(spec.default) if isinstance(spec.default, list) else spec.default


def defaults_of(params: Sequence[ParamSpec]) -> dict[str, Any]:
    """Default value of every parameter of a table, keyed by name (lists for float3)."""
    return {p.name: (list(p.default) if isinstance(p.default, list) else p.default)
            for p in params}


def validate_values(values: Mapping[str, Any] | None, by_name: Mapping[str, ParamSpec],
                    node_name: str, *, ignore_unknown: bool = False,
                    where: str = "") -> dict[str, Any]:
    """Convert and check ``values`` against a table; the converted values by name.

    Parameters
    ----------
    values : mapping name -> value, or None
        YAML / ROS parameter values.  ROS's own parameters (:func:`is_builtin`) are dropped.
    by_name : mapping name -> ParamSpec
        The node's table, in table order (the order the known names are listed in).
    node_name : str
        Named in error messages.
    ignore_unknown : bool
        Drop keys that are not in the table instead of raising.
    where : str
        Appended to error messages (e.g. ``" (in p.yaml)"``).

    Raises
    ------
    ConfigError
        Non-string or unknown key (with the closest known name as a hint, :func:`closest`),
        or a value :func:`convert` refuses.
    """
    known = list(by_name)
    out: dict[str, Any] = {}
    for name, value in dict(values or {}).items():
        if not isinstance(name, str):
            raise ConfigError(f"{node_name} parameter names must be strings, got "
                              f"{name!r}{where}")
        if is_builtin(name):
            continue
        spec = by_name.get(name)
        if spec is None:
            if ignore_unknown:
                continue
            close = closest(name, known)
            hint = f"; did you mean {close!r}?" if close else ""
            raise ConfigError(f"unknown {node_name} parameter {name!r}{where}{hint} "
                              f"(known: {', '.join(known)})")
        try:
            out[name] = convert(spec, value, node_name)
        except ConfigError as exc:
            raise ConfigError(f"{exc}{where}") from None
    return out


def closest(name: str, known: list[str]) -> str | None:
    """The known name spelled most like ``name`` (difflib ratio above 0.8), or None."""
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.8)
    return close[0] if close else None


# ----------------------------------------------------------------------------- YAML
def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mappings flattened to ``a.b.c`` keys, as ROS reads parameter files."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, name + "."))
        else:
            out[name] = v
    return out


def node_matches(key: str, node_name: str) -> str | None:
    """'wild' for /** style keys, 'node' for this node's own section, else None."""
    k = str(key).strip()
    if k in ("/**", "**"):
        return "wild"
    parts = [s for s in k.split("/") if s]
    if parts and parts[-1] == node_name:  # <node>, /<node>, /<namespace>/<node>
        return "node"
    return None


def load_params_yaml(path: str | os.PathLike, node_name: str,
                     missing_ok: bool = False) -> dict[str, Any]:
    """The parameter overrides a ROS-style YAML file gives node ``node_name``.

    Reads ``<node>: ros__parameters: {...}`` (also ``/<node>``, ``/<ns>/<node>``) and
    ``/**: ros__parameters: {...}``; node-specific keys override wildcard keys; nested
    mappings are flattened with '.' as ROS does.  Values are returned unvalidated.
    ``missing_ok``: a file with no section for the node gives {} instead of an error.

    Raises
    ------
    ConfigError
        Naming the file: missing / unreadable, not YAML, not the ROS layout, or (unless
        ``missing_ok``) no section for ``node_name`` and no ``/**`` section.
    """
    wild, own = load_params_sections(path, node_name, missing_ok)
    merged = dict(wild)
    merged.update(own)
    return merged


def load_params_sections(path: str | os.PathLike, node_name: str,
                         missing_ok: bool = False) -> tuple[dict[str, Any], dict[str, Any]]:
    """The file's flattened keys for ``node_name`` kept apart, from one read: ``(wildcard
    keys (``/**``), the node's own keys)``; :func:`load_params_yaml` is the two merged, and
    raises as it does (``missing_ok``: ({}, {}) for a file with no section for the node)."""
    split = _sections(path, node_name)
    if split is None:
        if missing_ok:
            return {}, {}
        raise ConfigError(f"parameter file {str(path)!r} has no '{node_name}:' (or '/**:') "
                          f"section; sections found: {_section_names(path)}")
    return split


def paths_of(path) -> list:
    """The parameter files of a ``load_params(path)``: None -> [], one path -> [path], a
    sequence of paths -> a list of them (layered in that order)."""
    if path is None:
        return []
    if isinstance(path, (str, os.PathLike)):
        return [path]
    return list(path)


def has_section(path: str | os.PathLike, node_name: str) -> bool:
    """Whether the file has a ``node_name`` (or ``/**``) section (ConfigError as
    :func:`load_params_yaml` for a file that is not a ROS parameter file)."""
    return _sections(path, node_name) is not None


def _read_doc(path: str | os.PathLike) -> Mapping:
    import yaml

    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"parameter file {str(p)!r} cannot be read: {exc}") from exc
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"parameter file {str(p)!r} is not valid YAML: {exc}") from exc
    if doc is None:
        raise ConfigError(f"parameter file {str(p)!r} is empty")
    if not isinstance(doc, Mapping):
        raise ConfigError(f"parameter file {str(p)!r} must map node names to "
                          "'ros__parameters:' sections")
    return doc


def _section_names(path) -> list[str]:
    return [str(k) for k in _read_doc(path)]


def _sections(path, node_name: str) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """The node's flattened keys as (wildcard keys, its own keys), None without a section
    for it."""
    p = Path(path)
    doc = _read_doc(p)
    wild: dict[str, Any] = {}
    own: dict[str, Any] = {}
    found = False
    for key, section in doc.items():
        which = node_matches(str(key), node_name)
        if which is None:
            continue
        if not isinstance(section, Mapping) or "ros__parameters" not in section:
            raise ConfigError(f"parameter file {str(p)!r}: section {key!r} must contain "
                              "'ros__parameters:'")
        params = section["ros__parameters"] or {}
        if not isinstance(params, Mapping):
            raise ConfigError(f"parameter file {str(p)!r}: {key}.ros__parameters must be a "
                              "mapping of names to values")
        found = True
        (wild if which == "wild" else own).update(flatten(params))
    if not found:
        return None
    return wild, own
