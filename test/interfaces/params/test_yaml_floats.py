"""Parameter files read as ROS reads them (issue 22, item 10): ``heading_bias_rw: 2e-5`` is a
number for replay, ``infomap --params`` and sim_node's ``fix_params_file`` as it is for rcl.

PyYAML implements YAML 1.1, where a float needs a '.', so ``2e-5`` was the string '2e-5' and
the table refused it; rcl's parser (the nodes' ``--params-file``) reads it as 2e-05.
"""

from __future__ import annotations

import math

import pytest
import yaml

from bathy_fix.errors import ConfigError
from bathy_fix.interfaces.params import ekf_node as ep
from bathy_fix.interfaces.params import fix_node as fp
from bathy_fix.interfaces.params.table import load_params_yaml, params_loader


@pytest.mark.parametrize("text, value", [
    ("2e-5", 2e-5), ("2E-5", 2e-5), ("-3e2", -300.0), ("+1e+3", 1000.0), ("1.5e-3", 1.5e-3),
    (".5e-3", 5e-4), ("1.", 1.0), (".5", 0.5), ("10", 10), ("1_000", 1000),
    (".inf", math.inf), ("-.inf", -math.inf)])
def test_numbers_as_ros_reads_them(text, value):
    got = yaml.load(f"k: {text}", Loader=params_loader())["k"]
    assert got == value and type(got) is type(value), (text, got)


@pytest.mark.parametrize("text", ["1e", "e5", "2e-5x", "abc", "'2e-5'", "1e-5.0"])
def test_strings_stay_strings(text):
    assert isinstance(yaml.load(f"k: {text}", Loader=params_loader())["k"], str)


def test_the_readme_way_loads_for_replay(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    heading_bias_rw: 2e-5\n    range_cv: 3e-2\n"
                 "ekf_node:\n  ros__parameters:\n    velocity_scale_rw: 1E-6\n")
    assert load_params_yaml(f, "ekf_node")["heading_bias_rw"] == 2e-5
    e = ep.load_params([f], missing_ok=True)  # what `bathy_fix replay --params` does
    assert e.heading_bias_rw == 2e-5 and e.velocity_scale_rw == 1e-6
    assert fp.load_params([f], missing_ok=True).range_cv == pytest.approx(0.03)


def test_a_quoted_number_is_still_refused_by_name(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("ekf_node:\n  ros__parameters:\n    heading_bias_rw: '2e-5'\n")
    with pytest.raises(ConfigError, match="heading_bias_rw' must be a number, got str"):
        ep.load_params(f)

