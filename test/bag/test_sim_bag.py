"""Simulated bags whose log times differ from the stamps (transport delays, reordering)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from bathy_fix.bag.reader import BagReader
from bathy_fix.bag.writer import BagWriter, write_simulation
from bathy_fix.interfaces.messages import outgoing, stamp_ns
from bathy_fix.core import sim

TOPIC = {sim.SonarScan: "/sonar/scan", sim.DvlAltitude: "/dvl/altitude",
         sim.InsOdom: "/ins/odom", sim.ImuSample: "/ins/imu",
         sim.GroundTruth: "/ground_truth/odom"}


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_delayed_streams_are_logged_at_arrival_stamped_at_measurement(demo_map, tmp_path,
                                                                      storage):
    path = sim.straight_run((300480.0, 4597600.0), (300600.0, 4597600.0))
    cfg = sim.SimConfig(path=path, duration=12.0, dvl=sim.DvlModel(clock="ping"),
                        perturbations=(sim.Delay("scan", 0.1), sim.Delay("dvl", 0.15),
                                       sim.OutOfOrder("ins", every=25)))
    s = sim.simulate(demo_map, cfg, seed=3)
    write_simulation(s, tmp_path / "bag", storage=storage)
    epoch = cfg.epoch_ns
    want = [(TOPIC[type(a.event)], epoch + round(a.log_t * 1e9), epoch + round(a.event.t * 1e9))
            for a in s.arrivals() if type(a.event) in TOPIC]
    got = []
    with BagReader(tmp_path / "bag") as r:
        for raw in r.messages():
            msg = BagReader.deserialize(raw.data, raw.msgtype)
            got.append((raw.topic, raw.log_ns, stamp_ns(msg.header.stamp)))
    assert got == want
    delay = {t: {ln - st for tp, ln, st in got if tp == t} for t in TOPIC.values()}
    assert delay["/sonar/scan"] == {100_000_000} and delay["/dvl/altitude"] == {150_000_000}
    # each DVL altitude is read after the scan stamped like it, before the next scan
    order = [(tp, st) for tp, _, st in got if tp in ("/sonar/scan", "/dvl/altitude")]
    assert order[0::2] == [("/sonar/scan", st) for _, st in order[0::2]]
    assert [st for _, st in order[0::2]] == [st for _, st in order[1::2]]
    ins = [st for tp, _, st in got if tp == "/ins/odom"]
    assert int(np.sum(np.diff(ins) < 0)) == len(ins[24:-1:25])      # the late ones
    custom = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]["custom_data"]
    assert "Delay(streams=('dvl',), seconds=0.15" in custom["bathy_fix.perturbations"]
    assert custom["bathy_fix.dvl_clock"].startswith("ping")


def test_default_bag_has_no_variation_keys(short_sim, sim_bags):
    custom = yaml.safe_load((sim_bags["mcap"] / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]["custom_data"]
    assert not {k for k in custom if k in ("bathy_fix.perturbations", "bathy_fix.sea_surface",
                                           "bathy_fix.dvl_clock", "bathy_fix.ins_reports")}


def test_bag_writer_log_time_is_independent_of_the_stamp(tmp_path):
    with BagWriter(tmp_path / "b") as w:
        w.add_topic("/r", outgoing.RANGE)
        for log_ns, stamp in ((3_000, 1_000), (2_000, 2_500), (5_000, 500)):
            w.write_message("/r", log_ns, outgoing.dvl_range(stamp, "dvl_link", 10.0, 0.3, 100.0,
                                                             0.07))
    with BagReader(tmp_path / "b") as r:
        rows = [(raw.log_ns, stamp_ns(BagReader.deserialize(raw.data, raw.msgtype)
                                      .header.stamp)) for raw in r.messages()]
    assert rows == [(2_000, 2_500), (3_000, 1_000), (5_000, 500)]   # log-time order
