"""The parameter table of a node: one type for every node's parameters (ROS-free).

A node's parameters are a :class:`ParamTable` of :class:`ParamSpec` entries, declared once.
From the table come everything the node and the tools need:

* the defaults and the validated value object (a frozen dataclass, one field a parameter,
  :meth:`ParamTable.value_class`), with the node's conversions to the core's configs;
* validation of a mapping of values (:meth:`ParamTable.validate`): each value converted to its
  kind and checked, unknown keys refused with the closest known name ("did you mean"),
  then the node's cross checks;
* reading ROS-style parameter files, several layered in order (:meth:`ParamTable.load`);
* the ROS ``ParameterDescriptor`` text (:meth:`ParamTable.ros_description`), the commented
  YAML file (:meth:`ParamTable.render_yaml`, ``config/<node>.yaml``) and the Markdown
  reference (:meth:`ParamTable.render_markdown`, ``docs/parameters.md``).

Kinds: ``str``, ``float``, ``int``, ``bool``, ``float3`` (list of three numbers), ``floats``
(a non-empty list of numbers).  Integers
are accepted where a float is expected (``-p sonar_depression_deg:=20`` arrives as an integer).
Every error is a :class:`bathy_fix.errors.ConfigError` whose message names the node and the
key.

Unknown keys are refused the same way for every node.  ROS's own parameters
(``use_sim_time``, ``qos_overrides.*``) are accepted and ignored.  A ``/**`` section applies
to every node, so one file configures them all: there, the keys of the other nodes of the
table's :class:`ParamFamily` are not this node's business and are skipped; any other key is
checked as the node's own section's are.  The nodes apply the same rule to the overrides
rclpy hands them (``bathy_fix.ros.parameters``), which merge both sections.
"""

from __future__ import annotations

import difflib
import json
import math
import os
import textwrap
from dataclasses import dataclass, fields, make_dataclass
from pathlib import Path
from typing import Any, Callable, ClassVar, Mapping, Sequence

from ...errors import ConfigError

__all__ = [
    "KINDS",
    "NODES",
    "ROS_BUILTIN_PARAMS",
    "ROS_BUILTIN_PREFIXES",
    "ParamFamily",
    "ParamSpec",
    "ParamTable",
    "ParamsBase",
    "all_gt",
    "closest",
    "convert",
    "flatten",
    "frame_id",
    "ge",
    "gt",
    "has_section",
    "is_builtin",
    "is_number",
    "load_params_sections",
    "load_params_yaml",
    "node_matches",
    "nonempty",
    "params_loader",
    "paths_of",
    "resolve_name",
    "topic",
    "within",
]

#: Parameters that rclpy declares itself (or that ROS tools set); accepted, never ours.
ROS_BUILTIN_PARAMS = ("use_sim_time", "start_type_description_service")
#: Name prefixes of ROS's own parameters (``qos_overrides.<topic>.<policy>``).
ROS_BUILTIN_PREFIXES = ("qos_overrides.",)

#: The value kinds a :class:`ParamSpec` may have, and the Python type a value object holds.
KINDS = {"str": str, "float": float, "int": int, "bool": bool, "float3": tuple,
         "floats": tuple}

#: Width of the description comments in a rendered YAML file.
_YAML_WRAP = 91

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
    runtime: bool = False

    @property
    def field_default(self) -> Any:
        """The default as a value object holds it (``float3`` lists become tuples)."""
        return tuple(self.default) if isinstance(self.default, list) else self.default

    @property
    def plain_default(self) -> Any:
        """The default as YAML / ROS give it (``float3`` as a list)."""
        return list(self.default) if isinstance(self.default, (list, tuple)) else self.default

    def full_description(self) -> str:
        """The description, with the allowed values of a ``str`` that has choices."""
        if self.choices:
            return f"{self.description} One of: {', '.join(self.choices)}."
        return self.description


class ParamsBase:
    """Methods of every validated value object (a frozen dataclass, one field a parameter, in
    table order; made by :meth:`ParamTable.value_class`)."""

    #: the table the class was made from
    _table: ClassVar["ParamTable"]

    def to_dict(self) -> dict[str, Any]:
        """Plain values (lists for float3) keyed by parameter name, in table order."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    def replace(self, **changes: Any):
        """A validated copy with some values changed (ConfigError as :meth:`validate`)."""
        d = self.to_dict()
        d.update(changes)
        return type(self)._table.validate(d)

    def with_frame_prefix(self):
        """A copy whose frame ids (parameters named ``*_frame`` or ``*_frame_id``; '' stays
        '' = no check) carry the ``frame_prefix`` parameter in front (a copy as it is when
        the table has none or it is '')."""
        from dataclasses import replace

        prefix = getattr(self, "frame_prefix", "")
        if not prefix:
            return self
        return replace(self, **{n: prefix + getattr(self, n)
                                for n in type(self)._table.frame_names if getattr(self, n)})

    def with_absolute_topics(self, namespace: str = "/"):
        """A copy whose topic parameters (names ending in ``_topic``) are resolved as a node in
        ``namespace`` would resolve them (:func:`resolve_name`; ``~/`` names are private to
        the node and stay as they are).  Replay uses it with '/' so that the relative
        defaults (``sonar/scan``) name a bag's recorded topics (``/sonar/scan``)."""
        from dataclasses import replace

        changes = {n: resolve_name(getattr(self, n), namespace)
                   for n in type(self)._table.topic_names}
        return replace(self, **changes)


class ParamFamily:
    """The tables of the nodes one system runs together, which share parameter files.

    A key under ``/**`` that is another member's parameter is expected there, not a
    misspelling; :meth:`ParamTable.load` and the nodes skip it.
    """

    def __init__(self) -> None:
        self._tables: dict[str, ParamTable] = {}

    def add(self, table: "ParamTable") -> None:
        self._tables[table.node_name] = table

    @property
    def tables(self) -> tuple["ParamTable", ...]:
        """The members, in the order they were added."""
        return tuple(self._tables.values())

    def names_of_others(self, node_name: str) -> frozenset[str]:
        """The parameter names of every member but ``node_name``."""
        return frozenset(n for t in self._tables.values() if t.node_name != node_name
                         for n in t.names)


#: The nodes of bathy_fix (fix_node, ekf_node, sim_node), which share parameter files.
#: :mod:`bathy_fix.interfaces.params` imports every node's table, so the family is complete
#: whenever one of them is used.
NODES = ParamFamily()


class ParamTable:
    """The parameters of one node (module docstring).

    Parameters
    ----------
    node_name : str
        The node's default name: its section in parameter files and the prefix of errors.
    specs : sequence of ParamSpec
        The table, in the order files and documents list it.
    groups : mapping name -> heading
        The first parameter of each group, and the group's heading in YAML and Markdown.
    cross_check : callable ``(params, where) -> None``, optional
        Raises ConfigError for a combination of values that is invalid although each value
        is fine (``where``: the source, for the message).
    yaml_head : str
        Comment lines at the top of the rendered YAML file.
    family : ParamFamily, optional
        The nodes that share parameter files with this one.
    read_only : bool
        The node reads its parameters once, at start-up (declared read-only: a change needs
        a restart).
    """

    def __init__(self, node_name: str, specs: Sequence[ParamSpec], *,
                 groups: Mapping[str, str] | None = None,
                 cross_check: Callable[[Any, str], None] | None = None,
                 yaml_head: str = "", family: ParamFamily | None = None,
                 read_only: bool = True) -> None:
        self.node_name = node_name
        self.specs = tuple(specs)
        self.names = tuple(s.name for s in self.specs)
        self.by_name = {s.name: s for s in self.specs}
        if len(self.by_name) != len(self.specs):
            raise ValueError(f"{node_name}: a parameter is declared twice")
        for s in self.specs:
            if s.kind not in KINDS:
                raise ValueError(f"{node_name} parameter {s.name!r}: kind {s.kind!r} is not "
                                 f"one of {list(KINDS)}")
        #: the parameters that name a topic (by convention their names end in ``_topic``)
        self.topic_names = tuple(n for n in self.names if n.endswith("_topic"))
        #: the frame-id parameters (names ending in ``_frame`` or ``_frame_id``)
        self.frame_names = tuple(n for n in self.names if n.endswith(("_frame", "_frame_id")))
        #: the parameters the node applies while it runs (ParamSpec.runtime)
        self.runtime_names = tuple(s.name for s in self.specs if s.runtime)
        self.groups = dict(groups or {})
        self.cross_check = cross_check
        self.yaml_head = yaml_head
        self.family = family
        self.read_only = read_only
        self._value_class: type | None = None
        if family is not None:
            family.add(self)

    # ------------------------------------------------------------------ value object
    def value_class(self, name: str, module: str, methods: type = ParamsBase,
                    doc: str = "") -> type:
        """Make the table's frozen value class (once): one field a parameter, with its
        default, in table order; ``methods`` (a ParamsBase subclass) its base."""
        if self._value_class is not None:
            raise RuntimeError(f"{self.node_name}: the value class exists already")
        cls = make_dataclass(name, [(s.name, KINDS[s.kind], s.field_default)
                                    for s in self.specs],
                             bases=(methods,), frozen=True, namespace={"_table": self})
        cls.__module__ = module
        cls.__doc__ = doc or (f"Validated ``{self.node_name}`` parameters: one attribute per "
                              "table entry (``float3`` as tuples).")
        self._value_class = cls
        return cls

    def defaults(self) -> dict[str, Any]:
        """Default value of every parameter, keyed by name (lists for float3)."""
        return {s.name: s.plain_default for s in self.specs}

    # ------------------------------------------------------------------ validation
    def validate(self, values: Mapping[str, Any] | None = None, *,
                 ignore_unknown: bool = False, source: str = ""):
        """Check parameter values and return the value object (defaults for the rest).

        Parameters
        ----------
        values : mapping name -> value, or None
            YAML / ROS parameter values (str, bool, int, float, lists); keys not given take
            their defaults.  ROS's own parameters (:func:`is_builtin`) are ignored.
        ignore_unknown : bool
            Accept (and drop) keys that are not the node's parameters.
        source : str
            Where the values came from (a file, a node), added to error messages.

        Raises
        ------
        ConfigError
            Naming the key: a non-string or unknown key (with the closest known name as a
            hint), a value :func:`convert` refuses, or a combination the node's cross
            check refuses.
        """
        if self._value_class is None:
            raise RuntimeError(f"{self.node_name}: value_class() was not called")
        where = f" (in {source})" if source else ""
        out: dict[str, Any] = {}
        for name, value in dict(values or {}).items():
            if not isinstance(name, str):
                raise ConfigError(f"{self.node_name} parameter names must be strings, got "
                                  f"{name!r}{where}")
            if is_builtin(name):
                continue
            spec = self.by_name.get(name)
            if spec is None:
                if ignore_unknown:
                    continue
                raise self.unknown(name, where)
            try:
                out[name] = convert(spec, value, self.node_name)
            except ConfigError as exc:
                raise ConfigError(f"{exc}{where}") from None
        p = self._value_class(**out)
        if self.cross_check is not None:
            self.cross_check(p, where)
        return p

    def unknown(self, name: str, where: str = "") -> ConfigError:
        """The error of an unknown key: names it, the closest known name and the table."""
        close = closest(name, list(self.names))
        hint = f"; did you mean {close!r}?" if close else ""
        return ConfigError(f"unknown {self.node_name} parameter {name!r}{where}{hint} "
                           f"(known: {', '.join(self.names)})")

    def is_shared(self, name: str) -> bool:
        """True for a key that is not this node's but another member's of its family (it
        belongs under ``/**``, which gives every node the keys of all)."""
        return (name not in self.by_name and self.family is not None
                and name in self.family.names_of_others(self.node_name))

    # ------------------------------------------------------------------ files
    def load_yaml(self, path: str | os.PathLike, node_name: str | None = None
                  ) -> dict[str, Any]:
        """The overrides one ROS-style YAML file gives the node, unvalidated
        (:func:`load_params_yaml`; pass them to :meth:`validate` or use :meth:`load`)."""
        return load_params_yaml(path, node_name or self.node_name)

    def load(self, path: str | os.PathLike | Sequence[str | os.PathLike] | None = None,
             node_name: str | None = None, overrides: Mapping[str, Any] | None = None,
             missing_ok: bool = False):
        """Validated parameters from a YAML file, or from several layered in order (later
        files override earlier keys, as repeated ``--params-file``); None: the defaults.

        Each file's ``/**`` keys apply first, then its section for the node; under ``/**``
        the keys of the other nodes of the family are skipped (module docstring).
        ``overrides`` go on top.  ``missing_ok``: a file without a section for the node
        adds nothing.  Raises ConfigError naming the key and the files.
        """
        node = node_name or self.node_name
        paths = paths_of(path)
        values: dict[str, Any] = {}
        for p in paths:
            wild, own = load_params_sections(p, node, missing_ok)
            values.update({k: v for k, v in wild.items() if not self.is_shared(k)})
            values.update(own)
        if overrides:
            values.update(overrides)
        return self.validate(values, source=", ".join(str(p) for p in paths))

    # ------------------------------------------------------------------ documents
    def ros_description(self, spec: ParamSpec) -> str:
        """The ``ParameterDescriptor.description`` of a parameter: its description, its
        choices, kind and default."""
        when = "settable at run time" if spec.runtime else "read-only: restart to change"
        return (f"{spec.full_description()} [{spec.kind}, default {spec.plain_default!r}; "
                f"{when}]")

    def render_yaml(self, params: Any = None, node_name: str | None = None) -> str:
        """A ROS parameter file listing every key with its description as a comment and its
        value (``params``' values, default: the defaults)."""
        values = params.to_dict() if params is not None else self.defaults()
        lines = [self.yaml_head.rstrip("\n"), f"{node_name or self.node_name}:",
                 "  ros__parameters:"]
        for spec in self.specs:
            if spec.name in self.groups:
                lines += ["", f"    # ---- {self.groups[spec.name]}"]
            text = spec.full_description() + (" Settable at run time." if spec.runtime else "")
            lines += ["    # " + ln for ln in textwrap.wrap(text, _YAML_WRAP)]
            lines.append(f"    {spec.name}: {yaml_value(values[spec.name])}")
        return "\n".join(lines) + "\n"

    def render_markdown(self, title: str = "", intro: str = "") -> str:
        """The node's section of ``docs/parameters.md``: a table per group (name, kind,
        default, description) and whether the parameters change at run time."""
        out = [f"## {title or self.node_name}", ""]
        if intro:
            out += [intro.strip(), ""]
        if self.runtime_names:
            out += ["Parameters marked **run time** may be changed while the node runs "
                    "(`ros2 param set`): a new value is validated as at start-up and refused "
                    "with the same message (the old value is kept). The others are declared "
                    "read-only: a change needs a restart.", ""]
        else:
            out += [("Read once at start-up: every parameter is declared read-only; a change "
                     "needs a restart." if self.read_only else
                     "Parameters may be changed while the node runs."), ""]
        header = ["| name | type | default | description |", "| --- | --- | --- | --- |"]
        if self.specs and self.specs[0].name not in self.groups:
            out += header
        for spec in self.specs:
            if spec.name in self.groups:
                if out[-1] != "":
                    out.append("")
                out += [f"### {self.groups[spec.name]}", ""] + header
            desc = spec.full_description().replace("|", "\\|")
            if spec.runtime:
                desc = "**run time.** " + desc
            out.append(f"| `{spec.name}` | {spec.kind} | `{yaml_value(spec.plain_default)}` "
                       f"| {desc} |")
        return "\n".join(out) + "\n"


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


def resolve_name(name: str, namespace: str = "/") -> str:
    """A topic name resolved as a node in ``namespace`` resolves it: '' and absolute names
    ('/...') and private names ('~...') as they are, a relative name under the namespace
    (``resolve_name("sonar/scan", "/auv1")`` is '/auv1/sonar/scan'; in '/' it is
    '/sonar/scan')."""
    if not name or name.startswith(("/", "~")):
        return name
    return namespace.rstrip("/") + "/" + name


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


def _as_float3(spec: ParamSpec, value: Any, key: str) -> tuple[float, float, float]:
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
    return out


def _as_kind(spec: ParamSpec, value: Any, key: str) -> Any:
    """``value`` as ``spec.kind`` (no check), or ConfigError."""
    kind = spec.kind
    if kind == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {type(value).__name__} {value!r}")
        if spec.choices is not None and value not in spec.choices:
            raise ConfigError(f"{key} must be one of {list(spec.choices)}, got {value!r}")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {type(value).__name__} "
                              f"{value!r}")
        return value
    if kind == "int":
        if (not is_number(value) or not math.isfinite(float(value))
                or float(value) != int(value)):
            raise ConfigError(f"{key} must be an integer, got {type(value).__name__} "
                              f"{value!r}")
        return int(value)
    if kind == "float":
        if not is_number(value):
            raise ConfigError(f"{key} must be a number, got {type(value).__name__} {value!r}")
        out = float(value)
        if math.isnan(out) or (math.isinf(out) and not (spec.allow_inf and out > 0)):
            raise ConfigError(f"{key} must be finite{' or .inf' if spec.allow_inf else ''}, "
                              f"got {value!r}")
        return out
    if kind == "floats":
        return _as_floats(value, key)
    return _as_float3(spec, value, key)


def _as_floats(value: Any, key: str) -> tuple[float, ...]:
    """A non-empty list of finite numbers as a tuple, or ConfigError."""
    try:
        seq = list(value)
    except TypeError:
        seq = None
    if isinstance(value, (str, bytes)) or not seq or not all(is_number(v) for v in seq):
        raise ConfigError(f"{key} must be a non-empty list of numbers, got {value!r}")
    out = tuple(float(v) for v in seq)
    if not all(math.isfinite(v) for v in out):
        raise ConfigError(f"{key} must be finite, got {value!r}")
    return out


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
    out = _as_kind(spec, value, key)
    if spec.check is not None:
        problem = spec.check(out)
        if problem:
            raise ConfigError(f"{key} {problem}, got {value!r}")
    return out


def closest(name: str, known: list[str]) -> str | None:
    """The known name spelled most like ``name`` (difflib ratio above 0.8), or None."""
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.8)
    return close[0] if close else None


def yaml_value(v: Any) -> str:
    """A YAML 1.1 scalar or list: floats always with a '.' or an exponent that YAML 1.1 reads
    as a float (``2.0e-5``; PyYAML reads ``2e-5`` as a string), strings quoted."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(yaml_value(float(a)) for a in v) + "]"
    if math.isinf(v):
        return ".inf" if v > 0 else "-.inf"
    if v != 0 and not 1e-3 <= abs(v) < 1e6:
        mant, exp = f"{v:.12e}".split("e")
        mant = mant.rstrip("0")
        return f"{mant}0e{int(exp):+d}" if mant.endswith(".") else f"{mant}e{int(exp):+d}"
    return repr(float(v))


# ----------------------------------------------------------------------------- YAML files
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


def paths_of(path: Any) -> list:
    """The parameter files of a ``load(path)``: None -> [], one path -> [path], a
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


#: YAML 1.2 / rcl's float forms that YAML 1.1 (PyYAML) reads as strings: an exponent
#: without a '.' (``2e-5``, ``1E+3``) or a '.' without digits before it (``.5e-3``).
_FLOAT_12 = (r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"
             r"|^[-+]?(?:[0-9][0-9_]*\.[0-9_]*|\.[0-9_]+)$"
             r"|^[-+]?\.(?:inf|Inf|INF)$|^\.(?:nan|NaN|NAN)$")


def params_loader() -> type:
    """A PyYAML SafeLoader that reads numbers as ROS does (rcl's parameter-file parser and
    ``-p name:=value``): ``2e-5`` is the float 2e-05, not the string YAML 1.1 makes of it."""
    import re

    import yaml

    global _LOADER
    if _LOADER is None:
        class ParamsLoader(yaml.SafeLoader):
            """SafeLoader with the YAML 1.2 float forms (:data:`_FLOAT_12`)."""

        ParamsLoader.add_implicit_resolver("tag:yaml.org,2002:float", re.compile(_FLOAT_12),
                                           list("-+0123456789."))
        _LOADER = ParamsLoader
    return _LOADER


_LOADER: type | None = None


def _read_doc(path: str | os.PathLike) -> Mapping:
    import yaml

    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"parameter file {str(p)!r} cannot be read: {exc}") from exc
    try:
        doc = yaml.load(text, Loader=params_loader())  # noqa: S506 - a SafeLoader
    except yaml.YAMLError as exc:
        raise ConfigError(f"parameter file {str(p)!r} is not valid YAML: {exc}") from exc
    if doc is None:
        raise ConfigError(f"parameter file {str(p)!r} is empty")
    if not isinstance(doc, Mapping):
        raise ConfigError(f"parameter file {str(p)!r} must map node names to "
                          "'ros__parameters:' sections")
    return doc


def _section_names(path: str | os.PathLike) -> list[str]:
    return [str(k) for k in _read_doc(path)]


def _sections(path: str | os.PathLike, node_name: str
              ) -> tuple[dict[str, Any], dict[str, Any]] | None:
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
