"""A replay with ``estimate_range_scale``: the scale and its sigma in summary.json and in
every fix_info message (what issue 20 estimated, made visible downstream)."""

from __future__ import annotations

import json
import math

from bathy_fix.bag.reader import BagReader
from bathy_fix.cli import main
from bathy_fix.interfaces.messages.outgoing import FIX_INFO_KEYS


def test_range_scale_in_summary_and_fix_info(sim_bags, tmp_path):
    params = tmp_path / "k.yaml"
    params.write_text("fix_node:\n  ros__parameters:\n    estimate_range_scale: true\n")
    out = tmp_path / "out"
    assert main(["replay", str(sim_bags["mcap"]), "--out", str(out), "--quiet", "--no-report",
                 "--no-ekf", "--params", str(params)]) == 0
    fixes = json.loads((out / "summary.json").read_text())["fixes"]
    assert fixes["n"] > 10
    assert abs(fixes["range_scale"]["median"] - 1.0) < 0.02   # the simulator's ranges: k = 1
    assert 0 < fixes["range_scale_sigma"]["median"] < 0.05
    assert {"range_scale", "range_scale_sigma"} <= set(FIX_INFO_KEYS)
    seen = 0
    with BagReader(out / "bag") as bag:
        for m in bag.messages(["/bathy_fix/fix_info"]):
            msg = BagReader.deserialize(m.data, m.msgtype)
            values = {v.key: v.value for v in msg.status[0].values}
            assert abs(float(values["range_scale"]) - 1.0) < 0.1
            assert math.isfinite(float(values["range_scale_sigma"]))
            seen += 1
    assert seen == fixes["n"]
