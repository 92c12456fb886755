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


# ----------------------------------------------------------------------------- defaults
def test_defaults_reproduce_the_simulator_before_the_timing_options(rough_map):
    """Values of a default mission as the simulator wrote them before perturbations, the DVL
    clock, the sea surface and the INS reporting options existed (same seed, same order)."""
    s = _run(rough_map, duration=20.0, seed=5)
    ins, imu = _of(s, sim.InsOdom), _of(s, sim.ImuSample)
    np.testing.assert_allclose(ins[0].position, [298808.88992360956, 4596512.081773803,
                                                 -19.68717745039259], rtol=1e-12)
    np.testing.assert_allclose(ins[-1].position, [298839.09373927896, 4596511.889013958,
                                                  -20.72315424982401], rtol=1e-12)
    np.testing.assert_allclose(ins[-1].velocity, [1.5315459390430373, 0.021760139267511358,
                                                  -0.027704336015319256], rtol=1e-9)
    np.testing.assert_allclose(imu[10].linear_acceleration,
                               [0.006283464862746989, 0.11101451636346969, 9.809838467579564],
                               rtol=1e-9)
    scan = _of(s, sim.SonarScan)[7].ranges
    assert np.nansum(scan) == pytest.approx(3338.4489189373908, rel=1e-9)
    assert np.isnan(scan).sum() == 2
    dvl = _of(s, sim.DvlAltitude)[3]
    assert (dvl.t, dvl.altitude) == pytest.approx((0.613, 19.00485218797866), rel=1e-9)
    assert _of(s, sim.DepthSample)[2].z == pytest.approx(-19.771657663228893, rel=1e-12)
    names = [type(e).__name__ for e in list(s.events())[:6]]
    assert names == ["GroundTruth", "InsOdom", "ImuSample", "DvlAltitude", "DepthSample",
                     "SonarScan"]
    arr = list(s.arrivals())
    assert all(a.log_t == a.event.t for a in arr)
    # perturbations that change nothing give the very same stream
    noop = _run(rough_map, duration=20.0, seed=5, perturbations=(
        sim.Delay(sim.STREAMS, 0.0), sim.Dropout("dvl", 500.0, 5.0), sim.StampShift(0.0)))
    for a, b in zip(arr, noop.arrivals()):
        assert a.log_t == b.log_t and type(a.event) is type(b.event)
        for fa, fb in zip(a.event, b.event):
            np.testing.assert_array_equal(fa, fb)


# ----------------------------------------------------------------------------- timing
def _same_values(a, b):
    """Two events equal in every field but the stamp."""
    assert type(a) is type(b)
    for fa, fb in zip(a[1:], b[1:]):
        np.testing.assert_array_equal(fa, fb)


def test_dvl_with_the_ping_written_after_the_scan(rough_map):
    dvl = sim.DvlModel(clock="ping")
    delays = (sim.Delay("scan", 0.1), sim.Delay("dvl", 0.15))
    plain = _run(rough_map, duration=20.0, seed=2, dvl=dvl)
    s = _run(rough_map, duration=20.0, seed=2, dvl=dvl, perturbations=delays)
    scans, dvls = _of(s, sim.SonarScan), _of(s, sim.DvlAltitude)
    assert [d.t for d in dvls] == [e.t for e in scans]          # sampled at the ping stamps
    for a, b in zip(dvls, _of(plain, sim.DvlAltitude)):
        assert a.t == b.t and a.altitude == b.altitude            # stamps and values kept
    arr = list(s.arrivals())
    for a in arr:
        want = {sim.SonarScan: 0.1, sim.DvlAltitude: 0.15}.get(type(a.event), 0.0)
        assert a.log_t == pytest.approx(a.event.t + want, abs=1e-12)
    assert np.all(np.diff([a.log_t for a in arr]) >= 0)          # in arrival order
    pos = {(type(a.event), a.event.t): i for i, a in enumerate(arr)}
    for e in scans:   # each altitude arrives after the scan of its instant, before the next
        i = pos[(sim.DvlAltitude, e.t)]
        assert i > pos[(sim.SonarScan, e.t)]
        assert all(type(x.event) is not sim.SonarScan for x in arr[pos[(sim.SonarScan, e.t)]
                                                                    + 1:i])
    # an offset from every ping: the DVL samples 0.9 s after each ping (inside the mission)
    off = _of(_run(rough_map, duration=20.0, dvl=sim.DvlModel(clock="ping", ping_offset=0.9)),
              sim.DvlAltitude)
    t_ping = np.array([e.t for e in scans])
    np.testing.assert_allclose([d.t for d in off], t_ping[t_ping + 0.9 <= 20.0] + 0.9)


def test_delay_jitter_is_seeded_and_bounded(rough_map):
    p = (sim.Delay("ins", 0.02, jitter=0.01),)
    a = [x for x in _run(rough_map, duration=10.0, seed=4, perturbations=p).arrivals()
         if isinstance(x.event, sim.InsOdom)]
    b = [x for x in _run(rough_map, duration=10.0, seed=4, perturbations=p).arrivals()
         if isinstance(x.event, sim.InsOdom)]
    lag = np.array([x.log_t - x.event.t for x in a])
    assert [x.log_t for x in a] == [x.log_t for x in b]
    assert lag.min() >= 0.02 - 1e-12 and lag.max() < 0.03 and lag.std() > 0.002


def test_dropout_windows_are_empty(rough_map):
    drops = (sim.Dropout("dvl", 4.0, 5.0), sim.Dropout(("ins", "imu"), 10.0, 5.0),
             sim.Dropout("scan", 12.0, 5.0))
    plain = _run(rough_map, duration=20.0, seed=1)
    s = _run(rough_map, duration=20.0, seed=1, perturbations=drops)
    windows = {sim.DvlAltitude: (4.0, 9.0), sim.InsOdom: (10.0, 15.0),
               sim.ImuSample: (10.0, 15.0), sim.SonarScan: (12.0, 17.0)}
    for kind in (sim.DvlAltitude, sim.InsOdom, sim.ImuSample, sim.SonarScan, sim.GroundTruth,
                 sim.DepthSample):
        lo, hi = windows.get(kind, (np.inf, np.inf))
        want = [e for e in _of(plain, kind) if not lo <= e.t < hi]
        got = _of(s, kind)
        assert len(got) == len(want)
        if kind in windows:
            assert len(want) < len(_of(plain, kind))
        for a, b in zip(got, want):
            assert a.t == b.t
            _same_values(a, b)
    assert len(_of(s, sim.DvlAltitude)) == 100 - 25 and len(_of(s, sim.SonarScan)) == 40 - 10


def test_clock_step_shifts_every_stamp_from_its_time(rough_map):
    plain = _run(rough_map, duration=20.0, seed=3)
    s = _run(rough_map, duration=20.0, seed=3, perturbations=(sim.StampShift(2.5, start=8.0),))
    a, b = list(s.arrivals()), list(plain.arrivals())
    assert len(a) == len(b)
    for x, y in zip(a, b):                     # the same arrivals, the same values
        assert x.log_t == y.log_t
        _same_values(x.event, y.event)
        assert x.event.t == (y.event.t + 2.5 if y.event.t >= 8.0 else y.event.t)
    # one stream only (a driver stamping on receipt): the others keep their stamps
    one = _run(rough_map, duration=20.0, seed=3, perturbations=(
        sim.StampShift(0.05, streams="dvl"), sim.Delay("dvl", 0.05)))
    late = [x for x in one.arrivals() if isinstance(x.event, sim.DvlAltitude)]
    for x, y in zip(late, _of(plain, sim.DvlAltitude)):
        assert x.event.t == pytest.approx(y.t + 0.05, abs=1e-12)
        assert x.log_t == pytest.approx(x.event.t, abs=1e-12)   # stamped when received
        _same_values(x.event, y)
    assert [e.t for e in _of(one, sim.InsOdom)] == [e.t for e in _of(plain, sim.InsOdom)]


def test_out_of_order_messages_arrive_after_their_successor(rough_map):
    s = _run(rough_map, duration=20.0, seed=3, perturbations=(sim.OutOfOrder("ins", every=20),))
    ins = [a for a in s.arrivals() if isinstance(a.event, sim.InsOdom)]
    t = np.array([a.event.t for a in ins])
    back = np.flatnonzero(np.diff(t) < 0)
    assert back.size == 10                     # messages 19, 39, ..., 199 of 201
    np.testing.assert_allclose(t[back], np.arange(20, 201, 20) * 0.1)       # the successors
    np.testing.assert_allclose(t[back + 1], np.arange(19, 200, 20) * 0.1)   # then the late one
    for k in back:
        assert ins[k + 1].log_t == pytest.approx(ins[k].log_t + 1e-3)
    others = [a for a in s.arrivals() if not isinstance(a.event, sim.InsOdom)]
    assert all(a.log_t == a.event.t for a in others)


# ----------------------------------------------------------------------------- INS reports
def _map_velocity(e: sim.InsOdom, eta: float) -> np.ndarray:
    """The reported twist in the map frame, as a consumer rotates it (attitude, then eta)."""
    v_enu = frames.quat_to_matrix(e.orientation[None])[0] @ e.velocity
    return frames.true_to_grid_matrix(np.array([eta]))[0] @ v_enu


def test_twist_without_heave_has_no_vertical_map_velocity(rough_map):
    heave = _run(rough_map, duration=60.0, seed=7)
    flat = _run(rough_map, duration=60.0, seed=7, ins=sim.InsModel(twist_heave=False))
    a, b = _of(heave, sim.InsOdom), _of(flat, sim.InsOdom)
    eta = heave.truth([e.t for e in a]).eta
    vz_heave = np.array([_map_velocity(e, h)[2] for e, h in zip(a, eta)])
    vz_flat = np.array([_map_velocity(e, h)[2] for e, h in zip(b, eta)])
    np.testing.assert_allclose(vz_flat, 0.0, atol=1e-12)
    # with heave the twist climbs with the vehicle (terrain following over rough relief)
    climb = heave.truth([e.t for e in a]).velocity_map[:, 2]
    assert np.std(climb) > 0.05
    assert np.sqrt(np.mean((vz_heave - climb) ** 2)) < 0.05
    # the same horizontal twist, dead reckoning and pose either way
    for x, y, h in zip(a, b, eta):
        np.testing.assert_allclose(_map_velocity(x, h)[:2], _map_velocity(y, h)[:2],
                                   atol=1e-12)
        np.testing.assert_array_equal(x.position, y.position)
        np.testing.assert_array_equal(x.orientation, y.orientation)


def test_covariances_not_reported_are_zero(rough_map):
    ins = sim.InsModel(depth_sigma=0.1, report_pose_covariance=False,
                       report_twist_covariance=False)
    s = _run(rough_map, duration=5.0, ins=ins)
    for e in _of(s, sim.InsOdom):
        assert not e.pose_covariance.any() and not e.twist_covariance.any()
    reported = _of(_run(rough_map, duration=5.0, ins=sim.InsModel(depth_sigma=0.1)), sim.InsOdom)
    assert reported[0].pose_covariance[2, 2] == pytest.approx(0.01)   # z: depth, sigma 0.1 m
    for x, y in zip(_of(s, sim.InsOdom), reported):
        np.testing.assert_array_equal(x.position, y.position)


def test_tide_and_datum_offset_move_ins_and_depth_z_not_the_truth(rough_map):
    sea = sim.SeaSurface(datum_offset=2.0, tide_amplitude=0.5, tide_period=600.0,
                         tide_phase_deg=30.0)
    plain = _run(rough_map, duration=60.0, seed=8)
    s = _run(rough_map, duration=60.0, seed=8, sea_surface=sea)
    for kind in (sim.InsOdom, sim.DepthSample):
        for x, y in zip(_of(s, kind), _of(plain, kind)):
            h = 2.0 + 0.5 * math.sin(2 * math.pi * x.t / 600.0 + math.radians(30.0))
            z_x = x.position[2] if kind is sim.InsOdom else x.z
            z_y = y.position[2] if kind is sim.InsOdom else y.z
            assert z_x == pytest.approx(z_y - h, abs=1e-9)
            if kind is sim.InsOdom:
                np.testing.assert_array_equal(x.position[:2], y.position[:2])
    for kind in (sim.GroundTruth, sim.DvlAltitude, sim.SonarScan):
        for x, y in zip(_of(s, kind), _of(plain, kind)):
            assert x.t == y.t
            _same_values(x, y)
    assert sea.height(np.array([0.0]))[0] == pytest.approx(2.25)
    assert sim.SeaSurface().is_datum and not sea.is_datum


# ----------------------------------------------------------------------------- bad options
@pytest.mark.parametrize("make, match", [
    (lambda: sim.Delay("sonar", 0.1), "Delay.streams"),
    (lambda: sim.Delay((), 0.1), "Delay.streams"),
    (lambda: sim.Delay("dvl", -0.1), "Delay.seconds"),
    (lambda: sim.Delay("dvl", 0.1, jitter=math.nan), "Delay.jitter"),
    (lambda: sim.Dropout("ins", 10.0, 0.0), "Dropout.duration"),
    (lambda: sim.Dropout("ins", math.inf, 5.0), "Dropout.start"),
    (lambda: sim.StampShift(math.nan), "StampShift.shift"),
    (lambda: sim.StampShift(1.0, streams=["ins", "gps"]), "StampShift.streams"),
    (lambda: sim.OutOfOrder("ins", every=1), "OutOfOrder.every"),
    (lambda: sim.OutOfOrder("ins", every=5, first=-1), "OutOfOrder.first"),
    (lambda: sim.OutOfOrder("ins", every=5, lag=0.0), "OutOfOrder.lag"),
    (lambda: sim.DvlModel(clock="sonar"), "DvlModel.clock"),
    (lambda: sim.DvlModel(clock="ping", ping_offset=math.inf), "DvlModel.ping_offset"),
    (lambda: sim.InsModel(twist_heave="no"), "InsModel.twist_heave"),
    (lambda: sim.InsModel(report_pose_covariance=None), "InsModel.report_pose_covariance"),
    (lambda: sim.SeaSurface(tide_period=0.0), "SeaSurface.tide_period"),
    (lambda: sim.SeaSurface(tide_amplitude=-0.5), "SeaSurface.tide_amplitude"),
    (lambda: sim.SeaSurface(datum_offset="high"), "SeaSurface.datum_offset"),
    (lambda: sim.SimConfig(path=sim.straight_run((0, 0), (100, 0)),
                           perturbations=[("dvl", 0.1)]), "SimConfig.perturbations"),
    (lambda: sim.SimConfig(path=sim.straight_run((0, 0), (100, 0)),
                           perturbations=sim.Delay("dvl", 0.1)), "SimConfig.perturbations"),
    (lambda: sim.SimConfig(path=sim.straight_run((0, 0), (100, 0)), sea_surface=0.5),
     "SimConfig.sea_surface"),
])
def test_bad_timing_and_ins_options_name_the_field(make, match):
    with pytest.raises(ValueError, match=match):
        make()
