"""bathy_fix.core.sim: paths, truth, sensors, INS drift, noise statistics, event stream."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bathy_fix.core import frames, sim, terrain
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.errors import MapError

X0, Y0 = terrain.DEMO_ORIGIN


@pytest.fixture(scope="module")
def rough_map() -> BathymetryMap:
    """1 km x 1 km of rough relief at -40 m at the demo site (grid convergence ~1.6 deg)."""
    t = terrain.rough(seed=3, extent=(1000.0, 1000.0), relief_m=2.0, elevation=-40.0,
                      origin=(X0, Y0))
    return BathymetryMap.from_grid(t.x, t.y, t.z, crs=terrain.DEMO_CRS)


@pytest.fixture(scope="module")
def slope_map() -> BathymetryMap:
    """A tilted plane (exact for the spline): ranges are smooth, noise is easy to isolate."""
    x = X0 + np.arange(0.0, 1005.0, 5.0)
    y = Y0 + np.arange(0.0, 1005.0, 5.0)
    xx, yy = np.meshgrid(x - x.mean(), y - y.mean())
    z = -40.0 + 0.02 * xx - 0.01 * yy
    return BathymetryMap.from_grid(x, y, z, crs=terrain.DEMO_CRS)


def _run(bmap, duration=60.0, seed=0, **kw):
    path = kw.pop("path", sim.straight_run((X0 + 300, Y0 + 500), (X0 + 900, Y0 + 500)))
    return sim.simulate(bmap, sim.SimConfig(path=path, duration=duration, **kw), seed=seed)


def _of(s, kind):
    return [e for e in s.events() if isinstance(e, kind)]


# ----------------------------------------------------------------------------- paths
def test_straight_run_geometry():
    p = sim.straight_run((0.0, 0.0), (300.0, 400.0))
    assert p.length == pytest.approx(500.0)
    s = p.sample([0.0, 250.0, 500.0])
    np.testing.assert_allclose(s.x, [0, 150, 300], atol=1e-9)
    np.testing.assert_allclose(s.y, [0, 200, 400], atol=1e-9)
    np.testing.assert_allclose(s.bearing, math.atan2(3, 4))
    np.testing.assert_allclose(s.curvature, 0.0)


def test_lawnmower_is_continuous_with_semicircle_turns():
    L, S, n = 400.0, 60.0, 4
    p = sim.lawnmower((0.0, 0.0), 90.0, L, S, n, first_turn="left")
    assert p.length == pytest.approx(n * L + (n - 1) * math.pi * S / 2, rel=1e-9)
    s = np.linspace(0, p.length, 20001)
    ps = p.sample(s)
    step = np.hypot(np.diff(ps.x), np.diff(ps.y))
    np.testing.assert_allclose(step, s[1] - s[0], rtol=1e-6)   # unit speed, no jumps
    # legs alternate east / west and stack northwards
    assert ps.y.min() == pytest.approx(0.0, abs=1e-6)
    assert ps.y.max() == pytest.approx((n - 1) * S, abs=1e-6)
    np.testing.assert_allclose(np.abs(ps.curvature[ps.curvature != 0]), 2 / S)
    end = p.sample([p.length])
    assert (end.x[0], end.y[0]) == pytest.approx((0.0, (n - 1) * S), abs=1e-6)


def test_waypoint_path_rounds_corners():
    p = sim.waypoint_path([(0, 0), (100, 0), (100, 100)], turn_radius=20.0)
    assert p.length == pytest.approx(200 - 2 * 20 + math.pi / 2 * 20)
    with pytest.raises(ValueError, match="turn_radius"):
        sim.waypoint_path([(0, 0), (10, 0), (10, 10)], turn_radius=20.0)
    with pytest.raises(ValueError, match="180"):
        sim.waypoint_path([(0, 0), (10, 0), (0, 0)], turn_radius=1.0)
    with pytest.raises(ValueError, match="points"):
        sim.waypoint_path([(0, 0)], turn_radius=1.0)


# ----------------------------------------------------------------------------- truth
def test_truth_follows_track_altitude_and_grid_convergence(rough_map):
    s = _run(rough_map, duration=100.0)
    tr = s.truth(np.arange(0.0, 100.0, 0.5))
    floor = rough_map.elevation(tr.position[:, 0], tr.position[:, 1])
    alt = tr.position[:, 2] - floor
    assert 12.0 < np.median(alt) < 28.0 and alt.min() >= 5.0 - 1e-6
    np.testing.assert_allclose(tr.position[:, 1], Y0 + 500, atol=1e-9)
    assert np.all(np.diff(tr.position[:, 0]) > 0)
    heading, pitch, roll = frames.hpr_from_quat(tr.orientation)
    eta = frames.grid_convergence(rough_map.crs, tr.position[:, 0], tr.position[:, 1])
    assert np.degrees(eta).mean() == pytest.approx(1.59, abs=0.05)
    # true heading = grid track bearing (east) - eta, plus a crab of ~0.5 deg RMS
    crab = np.degrees(heading - (math.pi / 2 - eta))
    assert abs(crab.mean()) < 1.0 and 0.05 < crab.std() < 1.5
    # body velocity is mostly forward at 1.5 m/s
    assert np.median(tr.velocity_body[:, 0]) == pytest.approx(1.5, abs=0.01)
    assert np.all(np.abs(tr.velocity_body[:, 1]) < 0.1)


def test_constant_depth_and_clearance(rough_map):
    s = _run(rough_map, duration=30.0, depth=30.0)
    tr = s.truth(np.arange(0, 30, 1.0))
    np.testing.assert_allclose(tr.position[:, 2], -30.0)
    with pytest.raises(ValueError, match="within"):
        _run(rough_map, duration=30.0, depth=39.0)


def test_track_off_map_and_bad_config(rough_map):
    with pytest.raises(MapError, match="leaves the map"):
        _run(rough_map, path=sim.straight_run((X0 + 500, Y0 + 500), (X0 + 2000, Y0 + 500)),
             duration=600.0)
    with pytest.raises(ValueError, match="duration"):
        sim.SimConfig(path=sim.straight_run((0, 0), (100, 0)), duration=100.0)
    with pytest.raises(ValueError, match="geometry"):
        sim.SonarModel(geometry="fan")
    with pytest.raises(ValueError, match="outlier_fraction"):
        sim.SonarModel(outlier_fraction=1.5)
    with pytest.raises(ValueError, match="path"):
        sim.SimConfig(path=[(0, 0), (1, 1)])


# ----------------------------------------------------------------------------- stream
def test_event_stream_order_rates_and_determinism(rough_map):
    s = _run(rough_map, duration=20.0, seed=5)
    ev = list(s.events())
    t = np.array([e.t for e in ev])
    assert np.all(np.diff(t) >= 0)
    c = s.counts()
    assert c["InsOdom"] == c["ImuSample"] == c["GroundTruth"] == 201
    assert c["SonarScan"] == 40 and c["DvlAltitude"] == 100 and c["DepthSample"] == 20
    again = list(_run(rough_map, duration=20.0, seed=5).events())
    for a, b in zip(ev, again):
        assert type(a) is type(b) and a.t == b.t
        for fa, fb in zip(a, b):
            np.testing.assert_array_equal(fa, fb)
    other = [e for e in _run(rough_map, duration=20.0, seed=6).events()
             if isinstance(e, sim.SonarScan)]
    assert not np.array_equal(other[5].ranges, _of(s, sim.SonarScan)[5].ranges, equal_nan=True)


def test_scan_fields_match_the_paper_sonar(rough_map):
    s = _run(rough_map, duration=5.0)
    scan = _of(s, sim.SonarScan)[0]
    assert scan.ranges.shape == (48,)
    assert math.degrees(scan.angle_increment) == pytest.approx(2.5)
    assert math.degrees(scan.angle_min) == pytest.approx(-58.75)
    assert scan.range_max == 200.0 and scan.scan_time == pytest.approx(0.5)
    beams = sim.SonarModel().beams_sensor()
    np.testing.assert_allclose(np.degrees(np.arcsin(-beams[:, 2])), 15.0)   # a cone


# ----------------------------------------------------------------------------- sensors
def test_noise_free_ranges_equal_the_ray_caster(rough_map):
    son = sim.SonarModel().noise_free()
    s = _run(rough_map, duration=20.0, sonar=son, dvl=sim.DvlModel(sigma=0.0))
    scans = _of(s, sim.SonarScan)
    t = np.array([e.t for e in scans])
    R = np.array([e.ranges for e in scans])
    # independent route: the ROS-style beam chain of core.frames at the true pose
    tr = s.truth(t)
    for k in range(len(t)):
        off, d = frames.beams_to_map(son.beams_sensor(), son.mount_xyz, son.mount_rotation(),
                                     tr.orientation[k], tr.eta[k])
        ref = rough_map.raycast(tr.position[k] + off, d, max_range=son.max_range).t
        np.testing.assert_allclose(R[k], ref, rtol=1e-9, atol=1e-9)
    assert np.isfinite(R).mean() > 0.95
    dvl = _of(s, sim.DvlAltitude)
    td = np.array([e.t for e in dvl])
    trd = s.truth(td)
    floor = rough_map.raycast(trd.position, np.tile([0, 0, -1.0], (len(td), 1))).t
    np.testing.assert_allclose([e.altitude for e in dvl], floor, rtol=1e-12)


def test_plane_geometry_uses_the_mount_tilt(slope_map):
    son = sim.SonarModel(geometry="plane", mount_rpy_deg=(0.0, 15.0, 0.0)).noise_free()
    cone = sim.SonarModel().noise_free()
    a = _run(slope_map, duration=5.0, sonar=son)
    b = _run(slope_map, duration=5.0, sonar=cone)
    ra = _of(a, sim.SonarScan)[0].ranges
    rb = _of(b, sim.SonarScan)[0].ranges
    # the centre beams coincide (both 15 deg down straight ahead); the outer ones differ
    np.testing.assert_allclose(ra[23:25], rb[23:25], rtol=1e-3)
    assert np.all(ra[[0, -1]] > rb[[0, -1]] * 1.2)


@pytest.mark.parametrize("noise", ["gaussian", "laplace"])
def test_range_noise_statistics(slope_map, noise):
    son = sim.SonarModel(noise=noise, outlier_fraction=0.0, dropout=0.0, weak_dropout=0.0,
                         far_dropout=0.0, weak_noise_gain=2.0, ping_rate=10.0)
    s = _run(slope_map, duration=60.0, sonar=son, seed=11)
    scans = _of(s, sim.SonarScan)
    t = np.array([e.t for e in scans])
    rel = (np.array([e.ranges for e in scans]) - s.exact_ranges(t)) / s.exact_ranges(t)
    strong = rel[:, :35].ravel()
    assert np.std(strong) == pytest.approx(0.05, rel=0.05)
    assert abs(np.mean(strong)) < 0.002
    kurt = np.mean(strong ** 4) / np.var(strong) ** 2
    assert kurt == pytest.approx(6.0 if noise == "laplace" else 3.0, abs=0.5)
    assert np.std(rel[:, -1]) == pytest.approx(0.10, rel=0.1)   # the weakest beam: x2


def test_outliers_and_dropouts_favour_weak_beams(slope_map):
    son = sim.SonarModel(outlier_fraction=0.05, dropout=0.01, weak_dropout=0.3, ping_rate=10.0)
    s = _run(slope_map, duration=60.0, sonar=son, seed=2)
    scans = _of(s, sim.SonarScan)
    t = np.array([e.t for e in scans])
    R = np.array([e.ranges for e in scans])
    exact = s.exact_ranges(t)
    drop = np.isnan(R) & np.isfinite(exact)
    assert drop[:, :35].mean() == pytest.approx(0.01, abs=0.006)
    assert drop[:, -1].mean() == pytest.approx(0.3, abs=0.05)
    # outliers are uniform in [0.3, 1.3] x the true range: 60 % of them beyond 4 sigma
    big = np.abs(R - exact) > 4 * 0.05 * exact
    assert big[:, :35].mean() == pytest.approx(0.6 * 0.05, abs=0.008)
    assert big[:, 40:].mean() > 1.2 * big[:, :35].mean()


def test_ins_drifts_about_one_percent_of_distance(rough_map):
    path = sim.straight_run((X0 + 100, Y0 + 300), (X0 + 950, Y0 + 300))
    for seed in (0, 1, 2):
        s = _run(rough_map, duration=500.0, seed=seed, path=path)
        ins = _of(s, sim.InsOdom)
        gt = _of(s, sim.GroundTruth)
        err = np.array([a.position - b.position for a, b in zip(ins, gt)])
        dist = 1.5 * ins[-1].t
        drift = np.hypot(*(err[-1, :2] - err[0, :2])) / dist
        assert 0.007 < drift < 0.013, (seed, drift)
        assert np.hypot(*err[0, :2]) == pytest.approx(15.0)       # initial offset
        assert np.all(np.abs(err[:, 2]) < 0.3)                    # depth aided
        var = np.array([e.pose_covariance[0, 0] for e in ins])
        assert np.all(np.diff(var) >= 0) and var[0] == pytest.approx(100.0)
        assert math.sqrt(var[-1]) == pytest.approx(math.hypot(10, 0.01 * dist), rel=1e-6)
        # heading bias: INS yaw minus true yaw, +-0.05 deg; velocity misalignment +-0.4 deg
        yi = frames.rpy_from_quat(np.array([e.orientation for e in ins]))[2]
        yt = frames.rpy_from_quat(np.array([e.orientation for e in gt]))[2]
        dyaw = np.degrees(np.angle(np.exp(1j * (yi - yt))))
        assert abs(abs(np.median(dyaw)) - 0.05) < 0.01
        vi = np.array([e.velocity for e in ins])
        vt = np.array([e.velocity for e in gt])
        mis = np.degrees(np.median(np.arctan2(vi[:, 1], vi[:, 0]) - np.arctan2(vt[:, 1],
                                                                              vt[:, 0])))
        assert abs(abs(mis) - 0.4) < 0.02
        assert mis == pytest.approx(math.degrees(s.velocity_misalignment), abs=0.02)


def test_perfect_ins_dead_reckons_the_truth(rough_map):
    s = _run(rough_map, duration=100.0, ins=sim.InsModel().perfect())
    ins = _of(s, sim.InsOdom)
    gt = _of(s, sim.GroundTruth)
    err = np.array([a.position - b.position for a, b in zip(ins, gt)])
    assert np.abs(err[:, :2]).max() < 0.05     # zero-order hold of a smooth velocity


def test_map_lawnmower_fits_the_map(rough_map):
    p = sim.map_lawnmower(rough_map, duration=1500.0)
    s = sim.simulate(rough_map, sim.SimConfig(path=p, duration=1500.0))
    assert s.duration == 1500.0
    with pytest.raises(MapError, match="too small"):
        sim.map_lawnmower(rough_map, duration=100000.0)
