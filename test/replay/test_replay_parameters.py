"""summary.json and report.png record the parameters a replay ran with: the files, in layering
order, every value and those changed from the defaults (issue 22, item 12)."""

from __future__ import annotations

import json

from bathy_fix.cli import main
from bathy_fix.interfaces.params import ekf_node as ep
from bathy_fix.interfaces.params import fix_node as fp
from bathy_fix.replay.report import _parameters_line


def test_two_runs_can_be_told_apart(sim_bags, tmp_path, capsys):
    a = tmp_path / "a.yaml"
    a.write_text("fix_node:\n  ros__parameters:\n    range_cv: 0.06\n"
                 "ekf_node:\n  ros__parameters:\n    heading_bias_rw: 3e-5\n")
    b = tmp_path / "b.yaml"
    b.write_text("/**:\n  ros__parameters:\n    range_cv: 0.04\n")
    out = tmp_path / "out"
    assert main(["replay", str(sim_bags["mcap"]), "--out", str(out), "--quiet", "--no-report",
                 "--params", str(a), "--params", str(b)]) == 0
    p = json.loads((out / "summary.json").read_text())["parameters"]
    assert p["files"] == {"fix_node": [str(a), str(b)], "ekf_node": [str(a), str(b)]}
    assert p["changed"]["fix_node"]["range_cv"] == 0.04  # b layered on a
    assert p["changed"]["ekf_node"] == {"heading_bias_rw": 3e-5}
    assert set(p["values"]["fix_node"]) == set(fp.PARAM_NAMES)
    assert set(p["values"]["ekf_node"]) == set(ep.PARAM_NAMES)
    assert p["values"]["ekf_node"]["frequency"] == ep.defaults()["frequency"]

    out2 = tmp_path / "defaults"
    assert main(["replay", str(sim_bags["mcap"]), "--out", str(out2), "--quiet",
                 "--no-report"]) == 0
    p2 = json.loads((out2 / "summary.json").read_text())["parameters"]
    assert p2["files"] == {"fix_node": [], "ekf_node": []}
    assert "range_cv" not in p2["changed"]["fix_node"] and p2["changed"]["ekf_node"] == {}
    line = _parameters_line(p)
    assert line.startswith("parameters: a.yaml, b.yaml; changed from the defaults: ")
    assert "range_cv=0.04" in line and "heading_bias_rw=3e-05" in line
    assert _parameters_line(p2).startswith("parameters: defaults; changed from the defaults:")
