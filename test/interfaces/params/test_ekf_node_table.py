"""The ekf_node parameter table (bathy_fix.interfaces.params.ekf_node) and
config/ekf_node.yaml."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
import yaml

from bathy_fix.core.ekf import EkfConfig
from bathy_fix.core.ekf_runner import RunnerConfig
from bathy_fix.interfaces.params.ekf_node import (PARAM_NAMES, PARAMS, EkfNodeParams, defaults,
                                                  load_params, load_params_yaml, render_yaml,
                                                  validate)
from bathy_fix.errors import ConfigError

REPO = Path(__file__).resolve().parents[3]
YAML = REPO / "config" / "ekf_node.yaml"


def test_yaml_documents_every_parameter_with_its_default():
    assert YAML.read_text() == render_yaml(), \
        "config/ekf_node.yaml is stale: python -m bathy_fix.interfaces.params"
    doc = yaml.safe_load(YAML.read_text())
    keys = doc["ekf_node"]["ros__parameters"]
    assert tuple(keys) == PARAM_NAMES
    assert load_params(YAML) == EkfNodeParams()
    # every key is preceded by a comment line
    lines = YAML.read_text().splitlines()
    for name in PARAM_NAMES:
        i = next(k for k, line in enumerate(lines) if re.match(rf"\s+{name}:", line))
        assert lines[i - 1].strip().startswith("#"), name


def test_table_is_complete():
    for p in PARAMS:
        assert p.description and p.kind in ("str", "float", "int", "bool", "float3")
    assert validate() == EkfNodeParams()
    assert set(defaults()) == set(PARAM_NAMES)
    # every EkfConfig field is a parameter with the same default
    ekf = EkfNodeParams().ekf_config()
    assert ekf == EkfConfig()
    rc = EkfNodeParams().runner_config()
    assert isinstance(rc, RunnerConfig) and rc.rate == 10.0
    assert rc.default_attitude_sigma[2] == pytest.approx(math.radians(0.5))
    # every RunnerConfig field but the derived ones is a parameter with the same default
    derived = {"ekf", "rate", "default_attitude_sigma", "default_velocity_sigma",
               "default_angular_velocity_sigma", "ins_depth", "depth_messages"}
    for f in RunnerConfig.__dataclass_fields__:
        if f not in derived:
            assert getattr(rc, f) == getattr(RunnerConfig(), f), f
            assert f in PARAM_NAMES, f


@pytest.mark.parametrize("source,topic,expected", [
    ("auto", "", (True, False)), ("auto", "/depth", (False, True)),
    ("ins_pose", "/depth", (True, False)), ("depth_topic", "/depth", (False, True)),
    ("none", "/depth", (False, False)), ("none", "", (False, False)),
])
def test_depth_source_selects_the_inputs(source, topic, expected):
    p = validate({"depth_source": source, "depth_topic": topic})
    assert p.depth_inputs() == expected
    rc = p.runner_config()
    assert (rc.ins_depth, rc.depth_messages) == expected


@pytest.mark.parametrize("key,value", [
    ("frequency", 0.0), ("frequency", "10"), ("frequency", float("nan")), ("frequency", 1e5),
    ("frequency", float("inf")), ("qos_depth", 1.5), ("qos_depth", True),
    ("gate_mode", "median"), ("initial_position_sigma", [1.0, 1.0]),
    ("initial_position_sigma", [1.0, -1.0, 1.0]), ("init_from_ins_covariance", "yes"),
    ("odom_topic", ""), ("odom_topic", "/a b"), ("map_frame", ""), ("fix_gate_sigmas", -1.0),
    ("fix_gate_sigmas", float("-inf")), ("max_fix_variance", 1e-5),
    ("fix_topic", "/ins/odom"), ("odom_topic", "ins/odom"),
    ("depth_source", "pressure"), ("depth_source", "depth_topic"), ("depth_period", -1.0),
    ("reinit_min_fixes", 1), ("health_window", 0), ("degraded_rejected_fraction", 0.0),
    ("degraded_rejected_fraction", 1.5), ("lost_position_sigma", 0.0), ("heave_sigma", -0.1),
    ("heave_time_constant", 0.0), ("confirm_gate_sigmas", 0.0), ("horizontal_gate", "yes"),
    ("vertical_offset_rw", float("nan")), ("clock_step_min_distance", -2.0),
])
def test_bad_values_raise_naming_the_key(key, value):
    with pytest.raises(ConfigError, match=key):
        validate({key: value})


def test_accepted_conversions():
    p = validate({"frequency": 20, "fix_gate_sigmas": float("inf"), "use_sim_time": True,
                  "qos_overrides./ins/odom.subscription.depth": 5,
                  "initial_position_sigma": (1, 2, 3)})
    assert p.frequency == 20.0 and isinstance(p.frequency, float)
    assert math.isinf(p.ekf_config().fix_gate_sigmas)
    assert p.initial_position_sigma == (1.0, 2.0, 3.0)
    assert p.replace(frequency=5.0).frequency == 5.0
    with pytest.raises(ConfigError, match="frequency"):
        p.replace(frequency=-5.0)


def test_unknown_key_suggests():
    with pytest.raises(ConfigError, match="did you mean 'frequency'"):
        validate({"frequncy": 10.0})
    assert validate({"frequncy": 10.0}, ignore_unknown=True) == EkfNodeParams()


def test_yaml_sections_wildcard_and_errors(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    use_sim_time: true\n    frequency: 5.0\n"
                 "    map_path: maps/x.tif\n"
                 "fix_node:\n  ros__parameters:\n    range_cv: 0.03\n"
                 "/auv/ekf_node:\n  ros__parameters:\n    frequency: 20.0\n"
                 "    initial_position_sigma: [2.0, 2.0, 0.5]\n")
    raw = load_params_yaml(f)
    assert raw["frequency"] == 20.0 and "range_cv" not in raw
    p = load_params(f)                       # map_path (fix_node's, under /**) is ignored
    assert p.frequency == 20.0 and p.initial_position_sigma == (2.0, 2.0, 0.5)
    assert load_params(f, overrides={"frequency": 1.0}).frequency == 1.0
    f.write_text("ekf_node:\n  ros__parameters:\n    frequncy: 5.0\n")
    with pytest.raises(ConfigError, match="frequncy"):
        load_params(f)
    for text, match in (("fix_node:\n  ros__parameters:\n    a: 1\n", "no 'ekf_node:'"),
                        ("ekf_node: 3\n", "ros__parameters"), ("", "empty"),
                        ("ekf_node: [\n", "not valid YAML"),
                        ("ekf_node:\n  ros__parameters:\n    frequency: -1.0\n", "frequency")):
        f.write_text(text)
        with pytest.raises(ConfigError, match=match):
            load_params(f)
    with pytest.raises(ConfigError, match="cannot be read"):
        load_params(tmp_path / "missing.yaml")


def test_ekf_params_imports_no_ros():
    import subprocess
    import sys

    code = ("import sys, bathy_fix.interfaces.params.ekf_node, bathy_fix.interfaces.messages; "
            "sys.exit(any(m.split('.')[0] in ('rclpy', 'rosbags') or m.endswith('_msgs') "
            "for m in sys.modules))")
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO).returncode == 0
