"""The simulator's field errors (issue 20): a seafloor finer than the map (sub-grid relief of
a stated spectrum) and a sound-speed error scaling the sonar ranges."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from bathy_fix.bag.reader import BagReader
from bathy_fix.cli import main
from bathy_fix.core import sim
from bathy_fix.core.bathymetry import BathymetryMap

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def demo():
    return BathymetryMap.from_file(ROOT / "maps" / "demo_bay.tif")


def _cfg(**kw):
    path = sim.straight_run((300480.0, 4597600.0), (300600.0, 4597600.0))
    return sim.SimConfig(path=path, duration=10.0, **kw)


def test_subgrid_relief_has_its_rms_and_no_map_scale_content():
    rng = np.random.default_rng(1)
    r = sim.subgrid_relief(rng, (400, 500), 1.0, 5.0, 0.3, 0.8)
    assert r.std() == pytest.approx(0.3, rel=1e-9) and abs(r.mean()) < 1e-12
    # spectrum: nothing at wavelengths the 5 m map's nodes resolve (f below its Nyquist
    # frequency 1 / 10 m), a power law f^-(2H + 2) = f^-3.6 above the taper (0.1 .. 0.14)
    P = np.abs(np.fft.rfft2(r)) ** 2
    f = np.hypot(np.fft.fftfreq(400, 1.0)[:, None], np.fft.rfftfreq(500, 1.0)[None, :])
    assert P[(f > 0) & (f < 0.095)].sum() < 2e-3 * P.sum()  # crop leakage only
    lo, hi = P[(f > 0.15) & (f < 0.17)].mean(), P[(f > 0.4) & (f < 0.45)].mean()
    assert np.log(lo / hi) / np.log(0.425 / 0.16) == pytest.approx(3.6, abs=0.25)


def test_finer_truth_is_the_map_plus_relief(demo):
    b = (300400.0, 4597500.0, 300600.0, 4597700.0)
    t = sim.finer_truth(demo, 1.0, 0.25, 0.8, b, np.random.default_rng(2))
    assert t.spacing == (1.0, 1.0) and t.shape == (201, 201) and t.crs == demo.crs
    X, Y = np.meshgrid(t.x, t.y)
    d = t.z - demo.elevation(X, Y)
    assert np.nanstd(d) == pytest.approx(0.25, rel=1e-6)
    with pytest.raises(ValueError, match="truth resolution must be in"):
        sim.finer_truth(demo, 10.0, 0.25, 0.8, b, np.random.default_rng(2))
    with pytest.raises(ValueError, match="truth_resolution"):
        _cfg(truth_resolution=0.0)
    with pytest.raises(ValueError, match="truth_relief_hurst"):
        _cfg(truth_relief_hurst=1.5)


def test_ranges_come_from_the_finer_truth_other_streams_unchanged(demo):
    a = sim.simulate(demo, _cfg(), seed=5)
    b = sim.simulate(demo, _cfg(truth_resolution=1.0, truth_relief_rms=0.3), seed=5)
    assert a.truth_map is demo and b.truth_map is not demo
    t = np.array([2.0, 6.0])
    o, d, _, _ = b._rays(t, b.config.sonar.beams_sensor(), b.config.sonar.mount_xyz,
                         b.config.sonar.mount_rotation())
    np.testing.assert_array_equal(b.exact_ranges(t).ravel(),
                                  b.truth_map.raycast(o, d, max_range=200.0).t)
    diff = b.exact_ranges(t) - a.exact_ranges(t)
    assert 0.05 < np.nanmedian(np.abs(diff)) < 2.0  # decimetres of relief, oblique beams
    assert np.all(np.abs(b.exact_altitudes(t) - a.exact_altitudes(t)) < 1.5)
    ins_a = [e for e in a.events() if isinstance(e, sim.InsOdom)]
    ins_b = [e for e in b.events() if isinstance(e, sim.InsOdom)]
    assert all(np.array_equal(x.position, y.position) for x, y in zip(ins_a, ins_b))


def test_range_scale_scales_every_sonar_range(demo):
    a = sim.simulate(demo, _cfg(), seed=6)
    son = replace(sim.SonarModel(), range_scale=1.01)
    b = sim.simulate(demo, _cfg(sonar=son), seed=6)
    sa = [e for e in a.events() if isinstance(e, sim.SonarScan)]
    sb = [e for e in b.events() if isinstance(e, sim.SonarScan)]
    assert len(sa) == len(sb) == 20
    ra = np.concatenate([s.ranges for s in sa])
    rb = np.concatenate([s.ranges for s in sb])
    ok = np.isfinite(ra) & np.isfinite(rb)
    assert ok.mean() > 0.9
    np.testing.assert_allclose(rb[ok], 1.01 * ra[ok], rtol=1e-12)
    da = [e.altitude for e in a.events() if isinstance(e, sim.DvlAltitude)]
    db = [e.altitude for e in b.events() if isinstance(e, sim.DvlAltitude)]
    np.testing.assert_array_equal(da, db)  # the DVL is not scaled
    with pytest.raises(ValueError, match="range_scale"):
        sim.SonarModel(range_scale=0.0)


def test_cli_simulate_with_field_errors(tmp_path, capsys):
    out = tmp_path / "bag"
    rc = main(["simulate", "--map", str(ROOT / "maps" / "demo_bay.tif"), "--duration", "4",
               "--out", str(out), "--quiet", "--truth-resolution", "1",
               "--truth-relief-rms", "0.3", "--range-scale", "1.01"])
    assert rc == 0, capsys.readouterr().err
    with BagReader(out) as r:
        assert r.topics["/sonar/scan"].count == 8
    rc = main(["simulate", "--map", str(ROOT / "maps" / "demo_bay.tif"), "--duration", "4",
               "--out", str(tmp_path / "b2"), "--quiet", "--truth-resolution", "9"])
    assert rc == 2 and "truth resolution must be in" in capsys.readouterr().err


def test_finer_truth_takes_a_per_node_rms(demo):
    b = (300400.0, 4597500.0, 300600.0, 4597700.0)
    rms = np.where(demo.x[None, :] < 300500.0, 0.1, 0.4) * np.ones(demo.shape)
    t = sim.finer_truth(demo, 1.0, rms, 0.8, b, np.random.default_rng(3))
    X, Y = np.meshgrid(t.x, t.y)
    d = t.z - demo.elevation(X, Y)
    west, east = d[:, t.x < 300490.0], d[:, t.x > 300510.0]
    assert np.nanstd(east) > 2.5 * np.nanstd(west)
    with pytest.raises(ValueError, match="map's shape"):
        sim.finer_truth(demo, 1.0, np.ones((3, 3)), 0.8, b, np.random.default_rng(3))
    with pytest.raises(ValueError, match="truth_relief_rms"):
        _cfg(truth_relief_rms=-1.0)
