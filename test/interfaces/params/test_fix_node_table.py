"""The fix_node parameter table (bathy_fix.interfaces.params.fix_node): YAML loading,
validation, conversion, config/fix_node.yaml."""

from __future__ import annotations

from pathlib import Path
import re

import numpy as np
import pytest

from bathy_fix.interfaces.params import fix_node as P
from bathy_fix.errors import ConfigError, MapError

REPO = Path(__file__).resolve().parents[3]
CONFIG = REPO / "config" / "fix_node.yaml"

DESIGN_NAMES = ("map_path", "sonar_geometry", "sonar_depression_deg", "sonar_mount_xyz",
                "sonar_mount_rpy_deg", "dvl_mount_xyz", "range_cv", "range_sigma_min",
                "dvl_sigma", "noise_model", "heading_reference")


def test_table_is_complete_and_consistent():
    names = [p.name for p in P.PARAMS]
    assert len(names) == len(set(names))
    for n in DESIGN_NAMES:
        assert n in names
    for p in P.PARAMS:
        assert p.description.strip(), p.name
        assert p.kind in ("str", "float", "int", "bool", "float3", "floats")
        if p.choices:
            assert p.default in p.choices
    d = P.FixNodeParams()
    assert d == P.validate({}) == P.validate(P.defaults())
    assert (d.sonar_depression_deg, d.range_cv, d.dvl_sigma, d.sonar_geometry,
            d.noise_model, d.heading_reference) == (15.0, 0.05, 0.1, "cone", "gaussian",
                                                   "true_north")
    assert (d.scan_topic, d.points_topic, d.dvl_topic, d.ins_topic, d.imu_topic,
            d.fix_topic, d.map_frame) == ("sonar/scan", "sonar/points", "dvl/altitude",
                                          "ins/odom", "", "bathy_fix/fix", "map")
    assert d.skip_if_predicted_sigma_above == 0.0
    assert d.fix_mode == "ping" and len(d.beam_vectors) == 12


def test_window_and_beam_vector_parameters_are_checked():
    p = P.validate({"fix_mode": "window", "sonar_geometry": "vectors",
                    "beam_vectors": [0, 0, -1, 1, 0, -1], "window_sec": 20})
    pc = p.pipeline_config()
    assert (pc.fix_mode, pc.window_sec, pc.sonar_geometry) == ("window", 20.0, "vectors")
    np.testing.assert_allclose(np.reshape(pc.beam_vectors, (-1, 3)),
                               [[0, 0, -1], [2**-0.5, 0, -2**-0.5]])
    with pytest.raises(ConfigError, match="beam_vectors.*3 numbers per beam"):
        P.validate({"beam_vectors": [0, 0, -1, 1]})
    with pytest.raises(ConfigError, match="beam_vectors.*zero vector"):
        P.validate({"beam_vectors": [0, 0, 0]})
    with pytest.raises(ConfigError, match="beam_vectors.*non-empty list"):
        P.validate({"beam_vectors": []})
    with pytest.raises(ConfigError, match="fix_mode"):
        P.validate({"fix_mode": "windows"})
    with pytest.raises(ConfigError, match="window_sec"):
        P.validate({"window_sec": 0.0})


def test_config_yaml_documents_every_key_with_its_default():
    text = CONFIG.read_text()
    lines = text.splitlines()
    for p in P.PARAMS:
        idx = [i for i, ln in enumerate(lines) if re.match(rf"\s+{p.name}:", ln)]
        assert len(idx) == 1, f"{p.name} appears {len(idx)} times in {CONFIG}"
        assert lines[idx[0] - 1].strip().startswith("#"), f"{p.name} has no comment above it"
    assert P.validate(P.load_params_yaml(CONFIG)) == P.FixNodeParams()
    assert set(P.load_params_yaml(CONFIG)) == set(P.PARAM_NAMES)
    assert "relative path" in text and "share" in text  # the map_path rule is documented
    assert text == P.render_yaml(), \
        "config/fix_node.yaml is stale: python -m bathy_fix.interfaces.params"


def test_sim_sonar_config_sets_only_the_intensity_key():
    """config/sim_sonar.yaml changes scan_intensities and nothing else, and layers on the
    closed-loop file without undoing it."""
    sim_sonar = CONFIG.parent / "sim_sonar.yaml"
    p = P.load_params(sim_sonar)
    base = P.validate({}).to_dict()
    assert {k for k, v in p.to_dict().items() if base[k] != v} == {"scan_intensities"}
    assert p.scan_intensities == "relative_amplitude"
    assert p.pipeline_config().range_sigma_from_intensity
    both = P.load_params([CONFIG.parent / "closed_loop.yaml", sim_sonar])
    assert both.scan_intensities == "relative_amplitude"
    assert both.prior_topic == "odometry/filtered" and both.ins_topic == "ins/odom"


def test_scan_intensities_auto_follows_what_the_source_declares():
    auto = P.validate({})
    assert auto.scan_intensities == "auto"
    assert not auto.pipeline_config().range_sigma_from_intensity
    on = P.resolve_scan_intensities(auto, "relative_amplitude")
    assert on.scan_intensities == "relative_amplitude"
    assert on.pipeline_config().range_sigma_from_intensity
    for declared in (None, "snr_db"):  # nothing, or a kind this version does not know
        assert P.resolve_scan_intensities(auto, declared).scan_intensities == "ignore"
    for explicit in ("ignore", "relative_amplitude"):  # an explicit setting wins
        p = P.validate({"scan_intensities": explicit})
        assert P.resolve_scan_intensities(p, "relative_amplitude" if explicit == "ignore"
                                          else None).scan_intensities == explicit
    with pytest.raises(ConfigError, match="scan_intensities"):
        P.validate({"scan_intensities": "yes"})


def test_layered_files_override_in_order(tmp_path):
    a, b, c = tmp_path / "a.yaml", tmp_path / "b.yaml", tmp_path / "c.yaml"
    a.write_text("fix_node:\n  ros__parameters:\n    range_cv: 0.02\n    dvl_sigma: 0.3\n")
    b.write_text("/**:\n  ros__parameters:\n    range_cv: 0.04\n")
    c.write_text("ekf_node:\n  ros__parameters:\n    frequency: 5.0\n")
    p = P.load_params([a, b])
    assert (p.range_cv, p.dvl_sigma) == (0.04, 0.3)
    with pytest.raises(ConfigError, match="no 'fix_node:'"):
        P.load_params([a, c])
    assert P.load_params([a, c], missing_ok=True).range_cv == 0.02
    assert P.load_params([]) == P.FixNodeParams()


def test_yaml_sections(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    range_cv: 0.02\n    use_sim_time: true\n"
                 "    dvl_sigma: 0.3\n"
                 "/robot/fix_node:\n  ros__parameters:\n    range_cv: 0.04\n"
                 "ekf_node:\n  ros__parameters:\n    whatever: 1\n")
    raw = P.load_params_yaml(f)
    assert raw == {"range_cv": 0.04, "use_sim_time": True, "dvl_sigma": 0.3}
    p = P.load_params(f, overrides={"noise_model": "laplace"})
    assert (p.range_cv, p.dvl_sigma, p.noise_model) == (0.04, 0.3, "laplace")
    f.write_text("fix_node:\n  ros__parameters:\n    nested:\n      a: 1\n")
    assert P.load_params_yaml(f) == {"nested.a": 1}


@pytest.mark.parametrize("text,match", [
    ("", "empty"),
    ("- a\n- b\n", "must map node names"),
    ("fix_node: [1, 2\n", "not valid YAML"),
    ("ekf_node:\n  ros__parameters:\n    a: 1\n", "no 'fix_node:'"),
    ("fix_node:\n  range_cv: 0.1\n", "ros__parameters"),
    ("fix_node:\n  ros__parameters: [1]\n", "mapping"),
])
def test_yaml_errors_name_the_file(tmp_path, text, match):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match) as ei:
        P.load_params_yaml(f)
    assert "bad.yaml" in str(ei.value)


def test_missing_yaml():
    with pytest.raises(ConfigError, match="nope.yaml"):
        P.load_params_yaml("/nonexistent/nope.yaml")


def test_unknown_key_in_file_names_key_and_file(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("fix_node:\n  ros__parameters:\n    sonar_depresion_deg: 12.0\n")
    with pytest.raises(ConfigError, match="sonar_depresion_deg.*p.yaml.*did you mean "
                                          "'sonar_depression_deg'"):
        P.load_params(f)


@pytest.mark.parametrize("key,value,match", [
    ("range_cv", "0.05", "must be a number"),
    ("range_cv", True, "must be a number"),
    ("range_cv", 1.5, r"must be in \[0, 1\)"),
    ("range_cv", float("nan"), "finite"),
    ("range_sigma_min", 0.0, "must be > 0"),
    ("min_beams", 2.5, "must be an integer"),
    ("min_beams", True, "must be an integer"),
    ("min_beams", 0, "must be >= 1"),
    ("require_dvl", 1, "true or false"),
    ("require_dvl", "yes", "true or false"),
    ("sonar_mount_xyz", [1.0, 2.0], "list of 3 numbers"),
    ("sonar_mount_xyz", "1 2 3", "list of 3 numbers"),
    ("sonar_mount_xyz", [1.0, "a", 2.0], "list of 3 numbers"),
    ("sonar_mount_rpy_deg", [0.0, float("inf"), 0.0], "finite"),
    ("sonar_geometry", "fan", r"one of \['cone', 'plane', 'vectors'\]"),
    ("sonar_input", "sonar", "one of"),
    ("estimator_method", "bfgs", "one of"),
    ("sonar_depression_deg", 90.0, r"\(-90, 90\)"),
    ("scan_topic", "", "not empty"),
    ("fix_topic", "/bathy fix", "valid ROS topic"),
    ("map_path", "  ", "must not be empty"),
    ("max_prior_sigma", 0.1, "min_prior_sigma"),
    ("default_prior_sigma", 100.0, "default_prior_sigma"),
    ("dvl_topic", "/ins/odom", "same topic"),
    ("predicted_topic", "/bathy_fix/fix", "predicted_topic"),
    ("map_frame", 3, "must be a string"),
])
def test_validate_rejects_naming_the_key(key, value, match):
    with pytest.raises(ConfigError, match=match) as ei:
        P.validate({key: value})
    msg = str(ei.value)
    assert key in msg or key in ("max_prior_sigma", "dvl_topic"), msg


def test_validate_converts():
    p = P.validate({"sonar_depression_deg": 20, "sonar_mount_xyz": np.array([1, 0, 0]),
                    "range_cv": np.float32(0.03), "min_beams": 12.0, "use_sim_time": True,
                    "qos_overrides./sonar/scan.subscription.depth": 5})
    assert p.sonar_depression_deg == 20.0 and isinstance(p.sonar_depression_deg, float)
    assert p.sonar_mount_xyz == (1.0, 0.0, 0.0)
    assert p.range_cv == pytest.approx(0.03) and p.min_beams == 12
    assert P.validate({"bogus": 1}, ignore_unknown=True) == P.FixNodeParams()
    assert p.replace(range_cv=0.07).range_cv == 0.07
    with pytest.raises(ConfigError):
        p.replace(range_cv=-1.0)


def test_core_configs():
    p = P.validate({"noise_model": "laplace", "estimator_method": "cg", "min_beams": 10,
                    "max_range": 250.0, "search_sigmas": 2.0, "imu_topic": "/ins/imu",
                    "sonar_mount_rpy_deg": [0, 10, 0], "max_future_sec": 0.2})
    fc = p.fix_config()
    assert (fc.noise, fc.method, fc.min_beams, fc.max_range, fc.search_sigmas) == (
        "laplace", "cg", 10, 250.0, 2.0)
    pc = p.pipeline_config()
    assert pc.fix == fc and pc.attitude_source == "imu" and pc.max_future == 0.2
    assert pc.sonar_mount_rpy_deg == (0.0, 10.0, 0.0)
    assert P.FixNodeParams().pipeline_config().attitude_source == "ins"


def test_resolve_map_path(tmp_path, monkeypatch):
    (tmp_path / "share" / "maps").mkdir(parents=True)
    (tmp_path / "share" / "maps" / "a.tif").write_bytes(b"x")
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")
    assert P.resolve_map_path("maps/a.tif", [tmp_path / "share"]) == \
        tmp_path / "share" / "maps" / "a.tif"
    (tmp_path / "cwd" / "maps").mkdir()
    (tmp_path / "cwd" / "maps" / "a.tif").write_bytes(b"y")
    assert P.resolve_map_path("maps/a.tif", [tmp_path / "share"]) == \
        tmp_path / "cwd" / "maps" / "a.tif"  # the working directory first
    with pytest.raises(MapError, match="b.tif.*tried"):
        P.resolve_map_path("maps/b.tif", [tmp_path / "share"])
    with pytest.raises(MapError, match="does not exist"):
        P.resolve_map_path(tmp_path / "nope.tif")
    with pytest.raises(MapError, match="empty"):
        P.resolve_map_path("")
    # the demo map is found from anywhere (source checkout / share dir)
    assert P.resolve_map_path("maps/demo_bay.tif").name == "demo_bay.tif"


def test_load_map_errors_name_the_path(tmp_path):
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"not a raster")
    with pytest.raises(MapError, match="junk.tif"):
        P.FixNodeParams(map_path=str(junk)).load_map()
    m = P.FixNodeParams().load_map()
    assert m.crs is not None and m.shape == (400, 500)


def test_prior_topic_and_closed_loop_forms():
    """prior_topic = the EKF's output (attitude and motion from ins_topic, no IMU needed),
    or the older ins_topic = the EKF's output with imu_topic; both need the extrapolation."""
    new = P.validate({"prior_topic": "/odometry/filtered", "ins_max_extrapolation": 0.25})
    pc = new.pipeline_config()
    assert (pc.prior_source, pc.attitude_source) == ("prior", "ins")
    assert new.ins_topic == "ins/odom" and new.imu_topic == ""
    old = P.validate({"ins_topic": "/odometry/filtered", "imu_topic": "/ins/imu",
                      "ins_max_extrapolation": 0.25})
    assert (old.pipeline_config().prior_source, old.pipeline_config().attitude_source) == (
        "ins", "imu")
    with pytest.raises(ConfigError, match="ins_max_extrapolation.*prior_topic"):
        P.validate({"prior_topic": "/odometry/filtered"})
    with pytest.raises(ConfigError, match="imu_topic.*Or keep ins_topic the INS"):
        P.validate({"ins_topic": "/odometry/filtered", "ins_max_extrapolation": 0.25})
    with pytest.raises(ConfigError, match="ins_topic.*must then be the INS"):
        P.validate({"ins_topic": "/odometry/filtered", "prior_topic": "/nav/prior",
                    "imu_topic": "/ins/imu", "ins_max_extrapolation": 0.25})
    with pytest.raises(ConfigError, match="prior_topic.*same topic as ins_topic"):
        P.validate({"prior_topic": "/ins/odom"})
    with pytest.raises(ConfigError, match="prior_topic.*same topic as fix_topic"):
        P.validate({"prior_topic": "/bathy_fix/fix"})
    # another filter's output as prior: not ekf_node's, so no closed-loop check
    assert P.validate({"prior_topic": "/nav/prior"}).pipeline_config().prior_source == "prior"
    # the shipped closed loop, layered on the defaults: the new form
    p = P.load_params([CONFIG, CONFIG.parent / "closed_loop.yaml"])
    assert (p.prior_topic, p.ins_topic, p.imu_topic) == ("odometry/filtered", "ins/odom", "")


def test_sync_timeout():
    assert P.FixNodeParams().sync_timeout == 0.25
    assert P.validate({"sync_timeout": 0}).sync_timeout == 0.0
    with pytest.raises(ConfigError, match="sync_timeout"):
        P.validate({"sync_timeout": -0.1})



def test_sync_rule_reaches_the_pipeline_with_sync_timeout():
    """sync_rule and sync_timeout are the pipeline's (node and replay apply one hold)."""
    p = P.FixNodeParams()
    assert p.sync_rule == "expected"
    c = P.validate({"sync_rule": "stamp", "sync_timeout": 0.4}).pipeline_config()
    assert (c.sync_rule, c.sync_timeout) == ("stamp", 0.4)
    with pytest.raises(ConfigError, match="sync_rule"):
        P.validate({"sync_rule": "always"})
    assert p.sonar_qos_depth == 1


def test_sensor_from_params_builds_the_beams_as_the_node():
    """The core sensor model of the fix node's parameters: the paper's cone by default, the
    mounts and noise of the parameters, and the same model the infomap command builds."""
    import dataclasses
    import math

    from bathy_fix.cli.infomap import sensor_from_params as cli_sensor
    from bathy_fix.core.frames import cone_beams, rotation_rpy_deg
    from bathy_fix.core.sensors import PAPER_DEPRESSION_DEG, paper_scan_angles

    d = P.sensor_from_params(P.FixNodeParams())
    assert np.allclose(d.beams, cone_beams(-math.radians(PAPER_DEPRESSION_DEG),
                                           -paper_scan_angles()))
    p = P.validate({"sonar_geometry": "plane", "sonar_mount_rpy_deg": [0, 15, 0],
                    "range_cv": 0.03, "dvl_mount_xyz": [0.2, 0, -0.1], "min_beams": 9})
    s = P.sensor_from_params(p, scan_angles=np.radians([-10.0, 0.0, 10.0]))
    assert s.beams.shape == (3, 3) and np.allclose(s.beams[:, 2], 0.0)  # the sonar's plane
    assert np.allclose(s.sonar_mount_rotation, rotation_rpy_deg((0, 15, 0)))
    assert (s.range_cv, s.min_rays, tuple(s.dvl_mount_xyz)) == (0.03, 9, (0.2, 0.0, -0.1))
    for params in (P.FixNodeParams(), p, {"sonar_depression_deg": 20.0}):
        a, b = P.sensor_from_params(params), cli_sensor(params)
        for f in dataclasses.fields(a):
            x, y = getattr(a, f.name), getattr(b, f.name)
            assert (np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y), f.name
    with pytest.raises(ValueError, match="sonar_geometry"):
        P.sensor_from_params({"sonar_geometry": "fan"})
    with pytest.raises(ValueError, match="scan_angles"):
        P.sensor_from_params(p, scan_angles=[np.nan])


def test_threads_parameter_reaches_the_estimator():
    """fix_node's ``threads`` is the estimator's (FixConfig.threads); negative is refused."""
    import pytest

    from bathy_fix.errors import ConfigError
    from bathy_fix.interfaces.params import fix_node as fp

    assert fp.validate(fp.defaults()).fix_config().threads == 1
    assert fp.validate({**fp.defaults(), "threads": 2}).fix_config().threads == 2
    with pytest.raises((ConfigError, ValueError), match="threads"):
        fp.validate({**fp.defaults(), "threads": -1})
