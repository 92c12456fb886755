"""The generic parameter table: the same rules for every node, and the files made from the
tables (docs/parameters.md, config/*.yaml) kept up to date."""

from __future__ import annotations

from pathlib import Path

import pytest

from bathy_fix.errors import ConfigError
from bathy_fix.interfaces.params import GENERATED, NODES, ekf_node, fix_node, sim_node
from bathy_fix.interfaces.params.table import ParamFamily, ParamSpec, ParamTable, ge, yaml_value

REPO = Path(__file__).resolve().parents[3]

TABLES = {t.node_name: t for t in NODES.tables}


def test_every_node_has_a_table_in_the_family():
    assert list(TABLES) == ["fix_node", "ekf_node", "sim_node"]
    assert (TABLES["fix_node"], TABLES["ekf_node"], TABLES["sim_node"]) == (
        fix_node.TABLE, ekf_node.TABLE, sim_node.TABLE)


@pytest.mark.parametrize("rel", sorted(GENERATED))
def test_generated_files_are_up_to_date(rel):
    """config/fix_node.yaml, config/ekf_node.yaml and docs/parameters.md are the tables'."""
    assert (REPO / rel).read_text() == GENERATED[rel](), (
        f"{rel} is stale: regenerate it with `python -m bathy_fix.interfaces.params` from the "
        "repository root")


def test_parameters_md_lists_every_parameter_once_with_its_default():
    text = (REPO / "docs" / "parameters.md").read_text()
    for table in NODES.tables:
        assert f"## {table.node_name}" in text
        for spec in table.specs:
            rows = [ln for ln in text.splitlines() if ln.startswith(f"| `{spec.name}` |")]
            assert rows, (table.node_name, spec.name)
            assert any(f"`{yaml_value(spec.plain_default)}`" in r for r in rows), spec.name
    assert "read-only" in text  # whether a parameter changes at run time


@pytest.mark.parametrize("node", ["fix_node", "ekf_node", "sim_node"])
def test_unknown_keys_are_refused_alike_for_every_node(node, tmp_path):
    """A misspelt key stops every node the same way, with the closest name as a hint: given
    directly, in the node's section of a file, or under /**; another node's key under /** is
    skipped, not refused."""
    table = TABLES[node]
    name = table.names[-1]
    typo = name[:-1] + ("x" if name[-1] != "x" else "y")
    with pytest.raises(ConfigError, match=f"unknown {node} parameter {typo!r}.*did you mean "
                                          f"{name!r}"):
        table.validate({typo: table.specs[-1].default})
    own = tmp_path / "own.yaml"
    own.write_text(f"{node}:\n  ros__parameters:\n    {typo}: 1\n")
    with pytest.raises(ConfigError, match=f"{typo}.*own.yaml.*did you mean"):
        table.load(own)
    wild = tmp_path / "wild.yaml"
    wild.write_text(f"/**:\n  ros__parameters:\n    {typo}: 1\n")
    with pytest.raises(ConfigError, match=f"{typo}.*wild.yaml"):
        table.load(wild)
    others = sorted(NODES.names_of_others(node) - set(table.names))
    shared = tmp_path / "shared.yaml"
    shared.write_text("/**:\n  ros__parameters:\n    use_sim_time: true\n"
                      + "".join(f"    {k}: 0\n" for k in others[:3])
                      + f"{node}:\n  ros__parameters: {{}}\n")
    assert table.load(shared) == table.validate({})
    # ... but in the node's own section another node's key is a mistake
    own.write_text(f"{node}:\n  ros__parameters:\n    {others[0]}: 0\n")
    with pytest.raises(ConfigError, match=f"unknown {node} parameter {others[0]!r}"):
        table.load(own)


def test_a_table_outside_the_family_knows_no_other_node():
    family = ParamFamily()
    a = ParamTable("a_node", (ParamSpec("alpha", 1.0, "float", "A.", ge(0.0)),), family=family)
    b = ParamTable("b_node", (ParamSpec("beta", 1, "int", "B."),), family=family)
    lone = ParamTable("lone", (ParamSpec("alpha", 1.0, "float", "A."),))
    for t in (a, b, lone):
        t.value_class(f"{t.node_name.title()}Params", __name__)
    assert a.is_shared("beta") and not a.is_shared("alpha") and not a.is_shared("gamma")
    assert not lone.is_shared("beta")
    assert a.validate({"alpha": 2}).alpha == 2.0
    with pytest.raises(ConfigError, match="must be >= 0"):
        a.validate({"alpha": -1.0})
    assert [t.node_name for t in family.tables] == ["a_node", "b_node"]
    with pytest.raises(ValueError, match="declared twice"):
        ParamTable("dup", (ParamSpec("x", 1, "int", "X."), ParamSpec("x", 2, "int", "X.")))
    with pytest.raises(ValueError, match="kind 'complex'"):
        ParamTable("bad", (ParamSpec("x", 1j, "complex", "X."),))


def test_descriptions_say_choices_kind_and_default():
    spec = fix_node.TABLE.by_name["sonar_geometry"]
    text = fix_node.TABLE.ros_description(spec)
    assert text.startswith(spec.description) and "One of: cone, plane, vectors." in text
    assert text.endswith("[str, default 'cone'; read-only: restart to change]")
    assert ekf_node.TABLE.ros_description(ekf_node.TABLE.by_name["initial_position_sigma"]) \
        .endswith("[float3, default [5.0, 5.0, 1.0]; read-only: restart to change]")
    assert fix_node.TABLE.ros_description(fix_node.TABLE.by_name["ambiguity_loglik"]) \
        .endswith("; settable at run time]")
    assert all(t.read_only for t in NODES.tables)


def test_runtime_parameters_and_name_resolution():
    """The run-time entries are flagged in the table and its documents; relative topic
    defaults resolve in '/' to the absolute names a bag records; frame_prefix prefixes the
    frame ids."""
    from bathy_fix.interfaces.params.table import resolve_name

    assert "ambiguity_loglik" in fix_node.TABLE.runtime_names
    assert "map_path" not in fix_node.TABLE.runtime_names
    assert "fix_gate_sigmas" in ekf_node.TABLE.runtime_names
    assert "Settable at run time." in fix_node.render_yaml()
    assert "**run time.**" in fix_node.TABLE.render_markdown()
    assert resolve_name("sonar/scan") == "/sonar/scan"
    assert resolve_name("sonar/scan", "/auv1") == "/auv1/sonar/scan"
    assert resolve_name("/abs", "/auv1") == "/abs" and resolve_name("~/markers") == "~/markers"
    assert resolve_name("") == ""
    a = fix_node.validate({}).with_absolute_topics()
    assert (a.scan_topic, a.fix_topic, a.imu_topic) == ("/sonar/scan", "/bathy_fix/fix", "")
    e = ekf_node.validate({"frame_prefix": "auv1/"}).with_frame_prefix()
    assert (e.map_frame, e.odom_frame_id, e.base_frame_id) == ("auv1/map", "auv1/odom",
                                                               "auv1/base_link")
    f = fix_node.validate({"frame_prefix": "auv2/", "dvl_frame_id": ""}).with_frame_prefix()
    assert (f.map_frame, f.sonar_frame_id, f.dvl_frame_id) == ("auv2/map", "auv2/sonar_link",
                                                               "")
    assert fix_node.validate({}).with_frame_prefix().map_frame == "map"


def test_yaml_values_read_back_as_written():
    import yaml

    for v in (2e-5, 1e-3, 1e8, 0.0, 12.5, float("inf"), 3, True, "", "/a:b", [1, 2.5, -3]):
        assert yaml.safe_load(f"k: {yaml_value(v)}")["k"] == v, v


def test_sim_node_table_checks_what_the_node_checked():
    p = sim_node.validate({"rate": 2, "seed": 3})
    assert p.rate == 2.0 and isinstance(p.rate, float) and p.seed == 3
    for key, value in (("rate", 0.0), ("clock_hz", -1.0), ("start_delay_sec", -0.1),
                       ("mission", "spiral"), ("loop", 1), ("bag_path", 3)):
        with pytest.raises(ConfigError, match=key):
            sim_node.validate({key: value})
