"""``bathy_fix simulate --geometry janus``: a DVL's four beams as 4-point PointCloud2s."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from bathy_fix import cli
from bathy_fix.bag.reader import BagReader
from bathy_fix.core.sensors import janus_beams
from bathy_fix.interfaces import messages as msgs

REPO = Path(__file__).resolve().parents[2]


def test_simulate_writes_dvl_beam_missions(tmp_path):
    out = tmp_path / "dvl"
    assert cli.main(["simulate", "--map", str(REPO / "maps" / "demo_bay.tif"), "--duration",
                     "6", "--seed", "2", "--out", str(out), "--geometry", "janus",
                     "--ping-rate", "2", "--route", "straight", "--start", "300500,4597200",
                     "--heading", "45", "--quiet"]) == 0
    with BagReader(out) as r:
        assert "/sonar/points" in r.topics and "/sonar/scan" not in r.topics
        assert "/dvl/altitude" not in r.topics          # a DVL's altitude is its beams'
        clouds = [msgs.pointcloud_to_points(BagReader.deserialize(m.data, m.msgtype))
                  for m in r.messages() if m.topic == "/sonar/points"]
    assert len(clouds) == 12
    beams = janus_beams()
    for c in clouds:
        assert c.points.shape == (4, 3) and c.frame_id == "sonar_link"
        d = c.points / np.linalg.norm(c.points, axis=1, keepdims=True)
        np.testing.assert_allclose(d, beams, atol=1e-6)
        assert np.all((np.linalg.norm(c.points, axis=1) > 15) & (np.linalg.norm(
            c.points, axis=1) < 40))                   # ~20 m altitude / cos 30 deg
    custom = yaml.safe_load((out / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]["custom_data"]
    assert custom["bathy_fix.sonar_geometry"] == "vectors"


def test_sonar_model_beam_vectors_are_checked():
    import pytest

    from bathy_fix.core import sim

    m = sim.SonarModel(geometry="vectors", beam_vectors=(0, 0, -2, 1, 0, -1), points=True)
    assert m.n_beams == 2
    np.testing.assert_allclose(m.beams_sensor(), [[0, 0, -1], [2**-0.5, 0, -2**-0.5]])
    with pytest.raises(ValueError, match="beam_vectors must be finite numbers, 3 per beam"):
        sim.SonarModel(geometry="vectors", beam_vectors=(0, 0))
    with pytest.raises(ValueError, match="zero vector"):
        sim.SonarModel(geometry="vectors", beam_vectors=(0, 0, 0))
