"""bathy_fix.core.pipeline.FixPipeline: buffers, time alignment, policies, fixes."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from bathy_fix.core import frames
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.core.estimator import FixConfig
from bathy_fix.core.pipeline import (OUTCOME_STATUSES, REASONS, FixPipeline, PingOutcome,
                                     PipelineConfig)

import pingstream as ps

Q0 = frames.quat_from_hpr(math.radians(60.0), 0.0, 0.0)


@pytest.fixture(scope="module")
def demo_map():
    return ps.load_map()


@pytest.fixture(scope="module")
def samples(demo_map):
    return ps.stream(demo_map, 30, t0=100.0, dt=0.5, seed=21)


def _feed(pipe: FixPipeline, s: ps.Sample, dvl: bool = True) -> None:
    for dt in (-0.05, 0.05):
        pipe.add_ins(s.t + dt, s.ins, s.q, ps.INS_COV6)
    if dvl:
        pipe.add_dvl(s.t, s.altitude)


def _pipe(bmap, **kw) -> FixPipeline:
    return FixPipeline(bmap, PipelineConfig(**kw))


# ----------------------------------------------------------------------------- fixes
def test_stream_fixes_consistent_with_crlb(demo_map, samples):
    pipe = FixPipeline(demo_map)
    nees, errs = [], []
    for s in samples:
        _feed(pipe, s)
        out = pipe.process_scan(s.t, s.ranges, ps.ANGLES)
        assert out.status in OUTCOME_STATUSES and REASONS[out.reason] == out.status
        if out.ok:
            e = out.position - s.truth
            c = out.fix.covariance
            nees.append(float(e[:2] @ np.linalg.solve(c[:2, :2], e[:2])))
            errs.append(float(np.hypot(*e[:2])))
            assert out.used_dvl and out.altitude == pytest.approx(s.altitude)
            assert out.latency > 0 and out.predicted_ranges.shape == (ps.N_BEAMS,)
            assert np.nanmax(np.abs(out.predicted_ranges - s.ranges) / s.ranges) < 0.5
    assert len(nees) >= 0.8 * len(samples)
    assert np.mean(nees) < 4.0 and np.median(errs) < 1.5
    c = pipe.counters()
    assert c["outcomes"]["ok"] == len(nees)
    assert sum(c["statuses"].values()) == len(samples)


def test_points_equal_scan(demo_map, samples):
    s = samples[3]
    a, b = FixPipeline(demo_map), FixPipeline(demo_map)
    _feed(a, s)
    _feed(b, s)
    o1 = a.process_scan(s.t, s.ranges, ps.ANGLES)
    pts = frames.cone_beams(-ps.DEPRESSION, -ps.ANGLES) * s.ranges[:, None]
    pts = np.vstack([pts, [np.nan, 0.0, 0.0], [0.0, 0.0, 0.0]])  # dropped rows
    o2 = b.process_points(s.t, pts)
    assert o2.n_beams == ps.N_BEAMS and o2.angles is None
    assert np.allclose(o1.position, o2.position, atol=1e-6)


def test_plane_geometry_with_mount(demo_map):
    """A plane of beams tilted 20 deg down by the mount pitch, 1 m forward of base_link."""
    rng = np.random.default_rng(4)
    mount = frames.rotation_rpy_deg([0.0, 20.0, 0.0])
    beams = frames.plane_beams(ps.ANGLES)
    lever = np.array([1.0, 0.0, -0.3])
    pipe = _pipe(demo_map, sonar_geometry="plane", sonar_mount_rpy_deg=(0.0, 20.0, 0.0),
                 sonar_mount_xyz=tuple(lever))
    oks = 0
    for s in ps.stream(demo_map, 6, t0=10.0, dt=1.0, seed=8):
        eta = frames.grid_convergence(demo_map.crs, s.truth[0], s.truth[1])
        off, dirs = frames.beams_to_map(beams, lever, mount, s.q, eta)
        r = demo_map.raycast(s.truth + off, dirs).t * (1 + 0.05 * rng.standard_normal(48))
        _feed(pipe, s)
        out = pipe.process_scan(s.t, r, ps.ANGLES)
        if out.ok:
            oks += 1
            assert np.hypot(*(out.position - s.truth)[:2]) < 3.0
    assert oks >= 4


def test_fix_without_dvl_when_allowed(demo_map, samples):
    s = samples[5]
    strict, lax = _pipe(demo_map), _pipe(demo_map, require_dvl=False)
    for p in (strict, lax):
        _feed(p, s, dvl=False)
    assert strict.process_scan(s.t, s.ranges, ps.ANGLES).reason == "no_dvl"
    out = lax.process_scan(s.t, s.ranges, ps.ANGLES)
    assert out.fix is not None and not out.used_dvl and out.altitude is None
    if out.status == "ok":
        assert out.reason == "ok_no_dvl"


def test_predicted_bound_skip(demo_map, samples):
    s = samples[0]
    tight = _pipe(demo_map, skip_if_predicted_sigma_above=1e-3)
    loose = _pipe(demo_map, skip_if_predicted_sigma_above=50.0)
    for p in (tight, loose):
        _feed(p, s)
    o1 = tight.process_scan(s.t, s.ranges, ps.ANGLES)
    assert o1.reason == "predicted_bound" and o1.fix is None and o1.predicted_sigma > 1e-3
    o2 = loose.process_scan(s.t, s.ranges, ps.ANGLES)
    assert o2.fix is not None and 0 < o2.predicted_sigma < 50


def test_flat_seafloor_unobservable_and_never_non_finite():
    x = np.arange(0.0, 1000.0, 5.0)
    bmap = BathymetryMap.from_grid(x, x, np.full((x.size, x.size), -30.0))
    pipe = FixPipeline(bmap)
    q = frames.quat_from_hpr(0.0, 0.0, 0.0)
    p = np.array([500.0, 500.0, -10.0])
    beams = frames.cone_beams(-ps.DEPRESSION, -ps.ANGLES)
    off, dirs = frames.beams_to_map(beams, np.zeros(3), np.eye(3), q, 0.0)
    r = bmap.raycast(p + off, dirs).t
    pipe.add_ins(0.0, p, q, ps.INS_COV6)
    pipe.add_ins(1.0, p, q, ps.INS_COV6)
    pipe.add_dvl(0.5, 20.0)
    out = pipe.process_scan(0.5, r, ps.ANGLES)
    assert out.eta == 0.0  # no CRS: no convergence
    assert out.status == "unobservable" and not out.ok
    assert np.all(np.isfinite(out.fix.covariance))


# ----------------------------------------------------------------------------- time alignment
def _context_only(bmap):
    """A pipeline that stops after the context step (require_dvl, no DVL): prior is reported."""
    return _pipe(bmap, ins_max_extrapolation=0.1, ins_max_gap=1.0)


def test_linear_and_slerp_interpolation(demo_map):
    pipe = _context_only(demo_map)
    qa = frames.quat_from_hpr(0.0, 0.0, 0.0)
    qb = frames.quat_from_hpr(math.radians(40.0), math.radians(4.0), 0.0)
    pa, pb = np.array([300500.0, 4597500.0, -5.0]), np.array([300501.0, 4597502.0, -5.5])
    pipe.add_ins(10.0, pa, qa)
    pipe.add_ins(10.8, pb, qb)
    out = pipe.process_scan(10.2, [20.0], [0.0])
    assert out.reason == "no_dvl"
    assert np.allclose(out.prior_position, pa + 0.25 * (pb - pa))
    assert np.allclose(out.attitude, frames.slerp(qa, qb, 0.25))
    # extrapolation within the tolerance: linear from the last two samples
    out = pipe.process_scan(10.85, [20.0], [0.0])
    assert out.reason == "no_dvl"
    assert np.allclose(out.prior_position, pa + (0.85 / 0.8) * (pb - pa))
    # beyond: refused
    assert pipe.process_scan(11.0, [20.0], [0.0]).reason == "ins_extrapolation"


def test_before_buffer_and_gaps(demo_map):
    pipe = _context_only(demo_map)
    p = np.array([300500.0, 4597500.0, -5.0])
    assert pipe.process_scan(1.0, [20.0], [0.0]).reason == "no_ins"
    pipe.add_ins(5.0, p, Q0)
    pipe.add_ins(9.0, p, Q0)
    assert pipe.process_scan(4.95, [20.0], [0.0]).reason == "no_dvl"  # hold within tolerance
    pipe.reset()
    pipe.add_ins(5.0, p, Q0)
    pipe.add_ins(9.0, p, Q0)
    assert pipe.process_scan(7.0, [20.0], [0.0]).reason == "ins_gap"
    pipe.reset()
    pipe.add_ins(5.0, p, Q0)
    pipe.add_ins(5.5, p, Q0)
    assert pipe.process_scan(4.0, [20.0], [0.0]).reason == "ins_extrapolation"


# DVL alignment (module docstring, "Time alignment"): a sloping plane z = Z0 + SLOPE (x - X0),
# whose quadratic spline is exact, and a vehicle at constant depth running up-slope along x,
# so that the altitude changes along track: dh/dt = -SLOPE * SPEED.
X0, Z0, SLOPE, SPEED, DEPTH = 500.0, -40.0, 0.1, 2.0, -15.0
INS_ERR = np.array([3.0, -2.0, 0.4])  # the INS's absolute error (its relative motion is exact)


@pytest.fixture(scope="module")
def slope_map():
    x = np.arange(0.0, 1000.0, 5.0)
    z = Z0 + SLOPE * (x - X0)
    return BathymetryMap.from_grid(x, x, np.broadcast_to(z, (x.size, x.size)).copy())


def _truth(t: float) -> np.ndarray:
    return np.array([X0 + SPEED * t, 500.0, DEPTH])


def _altitude(t: float) -> float:
    """Exact altitude at t: the vehicle's z minus the plane below it."""
    p = _truth(t)
    return float(p[2] - (Z0 + SLOPE * (p[0] - X0)))


def _yaw_q(t: float) -> np.ndarray:
    """A heading turning 10 deg/s, so that the lever arm's rotation differs between stamps."""
    return frames.quat_from_rpy(0.0, 0.0, math.radians(20.0 + 10.0 * t))


def _slope_pipe(bmap, ins_times, dvl, **kw) -> FixPipeline:
    pipe = _pipe(bmap, **kw)
    for t in ins_times:
        assert pipe.add_ins(t, _truth(t) + INS_ERR, _yaw_q(t), ps.INS_COV6) is None
    for t, alt in dvl:
        assert pipe.add_dvl(t, alt) is None
    return pipe


def _ping(bmap, pipe, t):
    beams = frames.cone_beams(-ps.DEPRESSION, -ps.ANGLES)
    off, dirs = frames.beams_to_map(beams, np.zeros(3), np.eye(3), _yaw_q(t), 0.0)
    r = bmap.raycast(_truth(t) + off, dirs).t
    return pipe.process_scan(t, r, ps.ANGLES)


def _cast_down(bmap, origin) -> float:
    return float(bmap.raycast(np.asarray(origin)[None], np.array([[0.0, 0.0, -1.0]])).t[0])


def test_dvl_single_sample_cast_from_its_own_stamp(slope_map):
    """One DVL sample 0.4 s before the ping (the next 0.6 s after it, beyond dvl_max_age): its
    ray starts where the DVL was at its stamp, so that the cast from the true ping position
    plus the outcome's DVL offset returns the measured altitude exactly, where a cast from
    the ping position would be SLOPE * SPEED * 0.4 = 8 cm off."""
    from scipy.spatial.transform import Rotation

    lever = np.array([1.2, -0.3, -0.5])
    t, td = 3.0, 2.6

    def measured(tk):  # the true DVL's altitude: from its lever arm, straight down
        return _cast_down(slope_map, _truth(tk) + Rotation.from_quat(_yaw_q(tk)).apply(lever))

    pipe = _slope_pipe(slope_map, np.arange(2.0, 3.25, 0.1),
                       [(td, measured(td)), (td + 1.0, measured(td + 1.0))],
                       dvl_mount_xyz=tuple(lever))
    out = _ping(slope_map, pipe, t)
    assert out.dvl_rule == "own_stamp" and out.dvl_stamps == (td,)
    assert out.altitude == pytest.approx(measured(td))
    # independent route: the lever arm rotated by the attitude at the DVL stamp (scipy), plus
    # the true motion between the stamps (the INS error is constant, so its motion is exact)
    R_d = Rotation.from_quat(_yaw_q(td)).as_matrix()
    expect = R_d @ lever + (_truth(td) - _truth(t))
    np.testing.assert_allclose(out.dvl_offset, expect, atol=1e-9)
    foot = _cast_down(slope_map, _truth(t) + out.dvl_offset)
    assert foot == pytest.approx(out.altitude, abs=1e-9)
    naive = _cast_down(slope_map, _truth(t) + R_d @ lever)
    assert abs(naive - out.altitude) == pytest.approx(SLOPE * SPEED * (t - td), abs=1e-6)
    assert pipe.counters()["inputs"]["ping_dvl_own_stamp"] == 1


def test_dvl_after_the_ping_is_cast_from_its_own_stamp(slope_map):
    """The single sample may as well be after the ping (a DVL on its own clock)."""
    t, td = 3.0, 3.3
    pipe = _slope_pipe(slope_map, np.arange(2.0, 3.55, 0.1), [(2.0, _altitude(2.0)),
                                                           (td, _altitude(td))])
    out = _ping(slope_map, pipe, t)
    assert out.dvl_rule == "own_stamp" and out.dvl_stamps == (td,)
    np.testing.assert_allclose(out.dvl_offset, _truth(td) - _truth(t), atol=1e-9)
    assert _cast_down(slope_map, _truth(t) + out.dvl_offset) == pytest.approx(_altitude(td),
                                                                              abs=1e-9)


def test_dvl_vertical_motion_from_the_ins_depth_trend(slope_map):
    """An INS z that is a noisy depth sample per message (5 cm here) while the vehicle
    climbs at 0.3 m/s: the vertical motion to the DVL stamp is the trend of z over
    dvl_max_age around the ping, not the difference of two noisy samples."""
    rng = np.random.default_rng(5)
    t, td, climb = 3.0, 2.65, 0.3
    ins_t = np.arange(2.0, 3.55, 0.1)
    errs, naive = [], []
    for _ in range(40):
        pipe = _pipe(slope_map)
        noisy = {}
        for tk in ins_t:
            p = _truth(tk) + INS_ERR + [0.0, 0.0, climb * tk + 0.05 * rng.standard_normal()]
            noisy[round(tk, 2)] = p[2]
            pipe.add_ins(tk, p, _yaw_q(tk), ps.INS_COV6)
        pipe.add_dvl(td, 20.0)
        out = _ping(slope_map, pipe, t)
        assert out.dvl_rule == "own_stamp"
        errs.append(out.dvl_offset[2] - climb * (td - t))
        # what two interpolated samples would give (2.65 is between 2.6 and 2.7)
        naive.append(0.5 * (noisy[2.6] + noisy[2.7]) - noisy[3.0] - climb * (td - t))
    rms = float(np.sqrt(np.mean(np.square(errs))))
    assert rms < 0.03 and rms < 0.5 * float(np.sqrt(np.mean(np.square(naive)))), (rms, naive)
    assert abs(np.mean(errs)) < 0.01  # unbiased
    # horizontally the interpolated INS motion, exactly
    np.testing.assert_allclose(out.dvl_offset[:2], (_truth(td) - _truth(t))[:2], atol=1e-9)


def test_dvl_bracketing_samples_interpolated(slope_map):
    """Samples on both sides within dvl_max_age: the altitude is interpolated linearly (exact
    here: the altitude is linear in time over a plane), the ray from the ping position."""
    t, ta, tb = 3.0, 2.8, 3.1
    pipe = _slope_pipe(slope_map, np.arange(2.0, 3.25, 0.1),
                       [(ta, _altitude(ta) + 0.3), (tb, _altitude(tb) - 0.6)])
    out = _ping(slope_map, pipe, t)
    f = (t - ta) / (tb - ta)
    assert out.dvl_rule == "interpolated" and out.dvl_stamps == (ta, tb)
    assert out.altitude == pytest.approx((1 - f) * (_altitude(ta) + 0.3)
                                         + f * (_altitude(tb) - 0.6))
    np.testing.assert_allclose(out.dvl_offset, 0.0, atol=1e-12)
    clean = _slope_pipe(slope_map, np.arange(2.0, 3.25, 0.1),
                        [(ta, _altitude(ta)), (tb, _altitude(tb))])
    assert _ping(slope_map, clean, t).altitude == pytest.approx(_altitude(t), abs=1e-9)
    # a sample at the ping's own stamp is used as it is
    exact = _slope_pipe(slope_map, np.arange(2.0, 3.25, 0.1), [(t, _altitude(t))])
    o = _ping(slope_map, exact, t)
    assert o.dvl_rule == "own_stamp" and o.altitude == _altitude(t)
    np.testing.assert_allclose(o.dvl_offset, 0.0, atol=1e-12)


def test_dvl_further_than_max_age_is_stale_and_says_how_far(slope_map):
    """A DVL sample 0.9 s from every ping: skipped with the distance; require_dvl false fixes
    from the sonar alone and says why."""
    t = 3.0
    dvl = [(t - 0.9, _altitude(t - 0.9)), (t + 0.9, _altitude(t + 0.9))]
    pipe = _slope_pipe(slope_map, np.arange(2.0, 4.0, 0.1), dvl, dvl_max_age=0.5)
    out = _ping(slope_map, pipe, t)
    assert out.reason == "dvl_stale" and out.status == "skipped" and not out.used_dvl
    assert "0.900 s from the ping" in out.message and "dvl_max_age 0.5" in out.message
    lax = _slope_pipe(slope_map, np.arange(2.0, 4.0, 0.1), dvl, require_dvl=False)
    o = _ping(slope_map, lax, t)
    assert o.fix is not None and o.altitude is None and o.dvl_rule == ""
    assert o.dvl_offset is None
    if o.status == "ok":
        assert o.reason == "ok_no_dvl" and "0.900 s" in o.message


def test_dvl_in_an_ins_gap_cannot_be_placed(slope_map):
    """The INS cannot give its motion to the DVL stamp: a named reason, not a guess."""
    t, td = 3.0, 2.6
    ins = [1.0, 2.0, 2.95, 3.05]  # 2.0 .. 2.95 is a gap (ins_max_gap 0.5)
    pipe = _slope_pipe(slope_map, ins, [(td, _altitude(td))], ins_max_gap=0.5)
    out = _ping(slope_map, pipe, t)
    assert out.reason == "dvl_ins_gap" and "cannot be placed" in out.message


def test_ping_waits_for_the_samples_after_its_stamp(slope_map):
    """Readiness: every stream the ping uses has a sample at or after its stamp, or a later
    sample could no longer be used (the clock is past its horizon): sync_rule "stamp", the
    earlier fixed rule (the "expected" rule: test_pipeline_sync.py)."""
    t = 3.0
    pipe = _pipe(slope_map, dvl_max_age=0.5, ins_max_gap=1.0, ins_max_extrapolation=0.1,
                 sync_rule="stamp")
    assert pipe.ping_waits_for(t) == ("ins", "dvl")
    assert pipe.ping_waits_for(t, now=t + 0.05) == ("ins", "dvl")
    assert pipe.ping_waits_for(t, now=t + 0.2) == ("dvl",)  # no INS yet: 0.1 s horizon
    assert pipe.ping_waits_for(t, now=t + 0.6) == ()
    assert pipe.ping_waits_for(math.nan) == () and pipe.ping_waits_for("x") == ()
    for tk in (2.6, 2.7, 2.8, 2.9, 2.95):
        pipe.add_ins(tk, _truth(tk), _yaw_q(tk))
    assert pipe.ping_waits_for(t) == ("ins", "dvl")
    assert pipe.ping_waits_for(t, now=3.9) == ("ins",)   # newest 2.95 + ins_max_gap
    assert pipe.ping_waits_for(t, now=3.96) == ()
    pipe.add_ins(3.05, _truth(3.05), _yaw_q(3.05))
    assert pipe.ping_waits_for(t) == ("dvl",) and not pipe.ping_ready(t)
    pipe.add_dvl(2.8, 20.0)
    assert pipe.ping_waits_for(t) == ("dvl",)        # written after the scan: still coming
    pipe.add_dvl(3.0, 20.0)
    assert pipe.ping_waits_for(t) == () and pipe.ping_ready(t)
    # after an INS drop-out the next sample can still help up to ins_max_extrapolation
    assert pipe.ping_waits_for(9.0, now=9.05) == ("ins", "dvl")
    assert pipe.ping_waits_for(9.0, now=9.2) == ("dvl",)
    # the DVL is not waited for when it is optional and none was ever received
    lax = _pipe(slope_map, require_dvl=False, sync_rule="stamp")
    lax.add_ins(3.1, _truth(3.1), _yaw_q(3.1))
    assert lax.ping_waits_for(t) == ()
    lax.add_dvl(2.0, 20.0)
    assert lax.ping_waits_for(t) == ("dvl",)
    # the attitude and prior streams are waited for when the pipeline uses them
    both = _pipe(slope_map, attitude_source="imu", prior_source="prior", sync_rule="stamp")
    both.add_ins(3.1, _truth(3.1), _yaw_q(3.1))
    assert both.ping_waits_for(t) == ("imu", "prior", "dvl")
    both.add_imu(3.0, _yaw_q(3.0))
    both.add_prior(3.2, _truth(3.2))
    both.add_dvl(3.4, 20.0)
    assert both.ping_waits_for(t) == ()


def test_after_the_scan_arrival_order_is_normal(slope_map):
    """A 1 Hz DVL stamped at the ping's time but buffered after the scan arrived, and the
    INS sample after the stamp arriving last: the ping waits, then uses exactly them."""
    pipe = _pipe(slope_map)
    ins = np.arange(0.0, 3.95, 0.1)
    for tk in ins[ins < 3.0]:
        pipe.add_ins(tk, _truth(tk) + INS_ERR, _yaw_q(tk), ps.INS_COV6)
    pipe.add_dvl(2.0, _altitude(2.0))            # the previous ping's altitude, 1 s old
    t = 3.0
    # the scan has arrived; the INS 0.1 s before it would be extrapolated (sync_rule
    # "expected"), the fixed rule waits for the sample after the stamp as well
    assert pipe.ping_waits_for(t) == ("dvl",)
    pipe.config = PipelineConfig(sync_rule="stamp")
    assert pipe.ping_waits_for(t) == ("ins", "dvl")
    pipe.add_dvl(t, _altitude(t))                     # then its DVL ...
    pipe.add_ins(3.0, _truth(3.0) + INS_ERR, _yaw_q(3.0), ps.INS_COV6)  # ... then the INS
    assert pipe.ping_ready(t)
    out = _ping(slope_map, pipe, t)
    assert out.altitude == _altitude(t) and out.dvl_stamps == (t,)
    np.testing.assert_allclose(out.prior_position, _truth(t) + INS_ERR, atol=1e-9)
    # what used to happen: matched when the scan arrived, with the previous altitude
    early = _pipe(slope_map)
    for tk in ins[ins < 3.0]:
        early.add_ins(tk, _truth(tk) + INS_ERR, _yaw_q(tk), ps.INS_COV6)
    early.add_dvl(2.0, _altitude(2.0))
    assert _ping(slope_map, early, t).reason == "dvl_stale"


def test_samples_of_one_topic_out_of_order_are_refused(slope_map):
    pipe = _pipe(slope_map)
    assert pipe.add_dvl(3.0, 20.0) is None
    assert pipe.add_dvl(2.9, 20.0) == "dvl_stamp_backwards"
    assert pipe.add_dvl(3.0, 21.0) == "dvl_duplicate_stamp"
    assert pipe.add_prior(1.0, [0.0, 0.0, 0.0]) is None
    assert pipe.add_prior(0.5, [0.0, 0.0, 0.0]) == "prior_stamp_backwards"
    assert pipe.add_prior(2.0, [np.nan, 0.0, 0.0]) == "prior_bad_position"
    c = pipe.counters()["inputs"]
    assert c["dvl_stamp_backwards"] == 1 and c["dvl_duplicate_stamp"] == 1
    assert c["prior_stamp_backwards"] == 1 and c["prior_ok"] == 1
    assert pipe._dvl.values == [20.0]  # the buffered sample kept its value


def test_prior_from_its_own_stream(slope_map):
    """prior_source "prior": position and covariance from add_prior (a filter's posterior);
    the INS still gives the attitude and the motion to a DVL sample's stamp."""
    t, td = 3.0, 2.7
    pipe = _slope_pipe(slope_map, np.arange(2.0, 3.25, 0.1), [(td, _altitude(td))],
                       prior_source="prior")
    assert _ping(slope_map, pipe, t).reason == "no_prior"
    c6 = np.diag([0.5, 0.8, 0.1, 1.0, 1.0, 1.0])
    pipe.add_prior(2.9, _truth(2.9) + [0.2, 0.1, 0.0], c6)
    pipe.add_prior(3.1, _truth(3.1) + [0.4, 0.1, 0.0], 3 * c6)
    out = _ping(slope_map, pipe, t + 0.01)
    f = (t + 0.01 - 2.9) / 0.2
    np.testing.assert_allclose(out.prior_position, _truth(t + 0.01) + [0.2 + 0.2 * f, 0.1, 0.0],
                               atol=1e-9)
    np.testing.assert_allclose(np.diag(out.prior_covariance), (1 + 2 * f) * np.array([0.5, 0.8]))
    np.testing.assert_allclose(out.attitude, frames.slerp(_yaw_q(3.0), _yaw_q(3.1), 0.1),
                               atol=1e-12)
    # the attitude covariance is the INS's, not the prior's
    np.testing.assert_allclose(out.attitude_covariance, ps.INS_COV6[3:, 3:])
    np.testing.assert_allclose(out.dvl_offset, _truth(td) - _truth(t + 0.01), atol=1e-9)
    assert _ping(slope_map, pipe, 3.3).reason == "prior_extrapolation"


def test_ins_drop_out_named_and_recovered(demo_map, samples):
    """5 s without INS: the pings in it are skipped with a reason, the next ones are fixed."""
    pipe = FixPipeline(demo_map)
    reasons = []
    for s in samples[:20]:
        out_of_ins = samples[4].t <= s.t < samples[4].t + 5.0
        if not out_of_ins:
            _feed(pipe, s, dvl=False)
        pipe.add_dvl(s.t, s.altitude)
        out = pipe.process_scan(s.t, s.ranges, ps.ANGLES)
        reasons.append(out.reason)
        assert out.prior_position is None or np.all(np.isfinite(out.prior_position))
    dropped = reasons[4:14]
    assert set(dropped) <= {"ins_gap", "ins_extrapolation"}, dropped
    assert "ins_extrapolation" in dropped
    assert sum(r == "ok" for r in reasons[14:]) >= 4, reasons


def test_imu_attitude_source(demo_map):
    pipe = _pipe(demo_map, attitude_source="imu")
    p = np.array([300500.0, 4597500.0, -5.0])
    q_imu = frames.quat_from_hpr(math.radians(10.0), 0.0, 0.0)
    pipe.add_ins(0.0, p, Q0)
    pipe.add_ins(1.0, p, Q0)
    assert pipe.process_scan(0.5, [20.0], [0.0]).reason == "no_imu"
    pipe.add_imu(0.4, q_imu, np.diag([1e-4, 1e-4, 9e-4]))
    pipe.add_imu(0.8, q_imu)
    out = pipe.process_scan(0.6, [20.0], [0.0])
    assert np.allclose(out.attitude, q_imu) and np.allclose(np.diag(out.attitude_covariance),
                                                            [1e-4, 1e-4, 9e-4])


# ----------------------------------------------------------------------------- bad input
def test_ping_stamps(demo_map):
    pipe = _context_only(demo_map)
    assert pipe.process_scan(math.nan, [20.0], [0.0]).reason == "bad_stamp"
    assert pipe.process_scan("x", [20.0], [0.0]).reason == "bad_stamp"
    assert pipe.process_scan(10.0, [20.0], [0.0]).reason == "no_ins"
    assert pipe.process_scan(10.0, [20.0], [0.0]).reason == "duplicate_stamp"
    assert pipe.process_scan(9.0, [20.0], [0.0]).reason == "stamp_backwards"
    assert pipe.process_scan(20.0, [20.0], [0.0], now=19.0).reason == "stamp_future"
    assert pipe.process_scan(19.2, [20.0], [0.0], now=19.0).reason == "no_ins"  # within 0.5 s
    assert pipe.last_ping_stamp == 19.2


def test_bad_scans(demo_map):
    pipe = _context_only(demo_map)
    assert pipe.process_scan(1.0, [1.0, 2.0], [0.0]).reason == "bad_scan"
    assert pipe.process_scan(2.0, [[1.0]], [[0.0]]).reason == "bad_scan"
    assert pipe.process_scan(3.0, [], []).reason == "empty_scan"
    assert pipe.process_scan(4.0, [1.0], [math.nan]).reason == "bad_scan"
    assert pipe.process_scan(5.0, ["a"], [0.0]).reason == "bad_scan"
    assert pipe.process_points(6.0, np.ones((3, 2))).reason == "bad_scan"
    assert pipe.process_points(7.0, np.full((3, 3), np.nan)).reason == "empty_scan"
    assert pipe.process_points(8.0, []).reason == "empty_scan"
    out = pipe.process_scan(9.0, [np.nan, np.inf, -np.inf, -1.0, 0.0, 600.0, 20.0],
                            np.zeros(7))
    assert out.n_beams == 7 and out.reason == "no_ins"
    assert pipe.counters()["statuses"]["rejected"] == 8


def test_beam_sigmas_from_intensities(demo_map, samples):
    """range_sigma_from_intensity (fix_node: scan_intensities 'relative_amplitude'): each
    beam's sigma over its intensity, clipped to [intensity_min, 1]; non-finite =
    intensity_min; none (or off) = nominal beams."""
    s = samples[2]

    def fix(intensities, **kw):
        pipe = _pipe(demo_map, **kw)
        _feed(pipe, s)
        out = pipe.process_scan(s.t, s.ranges, ps.ANGLES, intensities=intensities)
        assert out.fix is not None, out.message
        return out, pipe.counters()["inputs"]

    nominal, _ = fix(None)
    on = dict(range_sigma_from_intensity=True, intensity_min=0.25)
    # intensities of 1 or more, or the option off: the nominal fix exactly
    for inten, kw in ((np.ones(ps.N_BEAMS), on), (np.full(ps.N_BEAMS, 3.0), on),
                      (np.full(ps.N_BEAMS, 0.5), {})):
        o, _ = fix(inten, **kw)
        np.testing.assert_array_equal(o.fix.covariance, nominal.fix.covariance)
        np.testing.assert_array_equal(o.position, nominal.position)
    # no intensities with the option on: nominal, and counted
    o, inputs = fix(None, **on)
    np.testing.assert_array_equal(o.fix.covariance, nominal.fix.covariance)
    assert inputs["scan_intensities_missing"] == 1
    o, inputs = fix(np.ones(3), **on)
    assert inputs["scan_intensities_missing"] == 1
    # weak beams: larger sigmas there, a broader bound; the fix's residuals are whitened by
    # the weak beams' sigmas (twice the nominal at intensity 0.5)
    weak = np.ones(ps.N_BEAMS)
    weak[30:] = 0.5
    o, _ = fix(weak, **on)
    assert np.trace(o.fix.covariance) > np.trace(nominal.fix.covariance)
    # a NaN intensity counts as intensity_min, one below it is clipped to it
    a = weak.copy()
    a[5], a[6] = np.nan, 0.01
    b = weak.copy()
    b[5] = b[6] = 0.25
    oa, _ = fix(a, **on)
    ob, _ = fix(b, **on)
    np.testing.assert_array_equal(oa.fix.covariance, ob.fix.covariance)
    np.testing.assert_array_equal(oa.position, ob.position)


def test_sanitised_ranges(demo_map, samples):
    s = samples[1]
    pipe = _pipe(demo_map, fix=FixConfig(max_range=100.0))
    _feed(pipe, s)
    r = s.ranges.copy()
    r[:4] = [np.nan, -1.0, 0.0, 150.0]
    out = pipe.process_scan(s.t, r, ps.ANGLES)
    assert out.n_valid == ps.N_BEAMS - 4 and np.isnan(out.ranges[:4]).all()


def test_refused_inputs_are_counted(demo_map):
    pipe = FixPipeline(demo_map)
    p = [300500.0, 4597500.0, -5.0]
    assert pipe.add_ins(1.0, p, [0, 0, 0, 0]) == "ins_bad_quaternion"
    assert pipe.add_ins(1.0, p, [0, 0, np.nan, 1]) == "ins_bad_quaternion"
    assert pipe.add_ins(1.0, [np.nan, 0, 0], Q0) == "ins_bad_position"
    assert pipe.add_ins(1.0, [1.0, 2.0], Q0) == "ins_bad_position"
    assert pipe.add_ins(math.inf, p, Q0) == "ins_bad_stamp"
    assert pipe.add_ins(100.0, p, Q0, now=10.0) == "ins_stamp_future"
    assert pipe.add_ins(2.0, p, Q0) is None
    assert pipe.add_ins(2.0, p, Q0) == "ins_duplicate_stamp"
    assert pipe.add_ins(1.5, p, Q0) == "ins_stamp_backwards"
    assert pipe.add_ins(3.0, p, [0, 0, 0, 2.0]) is None  # normalised
    assert pipe.add_dvl(2.0, math.nan) == "dvl_invalid"
    assert pipe.add_dvl(2.0, -1.0) == "dvl_invalid"
    assert pipe.add_dvl(2.0, 12.0) is None
    assert pipe.add_imu(2.0, [0, 0, 0, 0]) == "imu_bad_quaternion"
    c = pipe.counters()["inputs"]
    assert c["ins_ok"] == 2 and c["ins_bad_quaternion"] == 2 and c["dvl_invalid"] == 2


def test_reject_records(demo_map):
    pipe = FixPipeline(demo_map)
    out = pipe.reject(3.0, "stale_ping", "too old")
    assert out.status == "skipped" and pipe.counters()["outcomes"] == {"stale_ping": 1}
    assert pipe.reject(4.0, "bad_message", "x").status == "rejected"
    assert pipe.last_outcome.reason == "bad_message"


# ----------------------------------------------------------------------------- prior, frames
@pytest.mark.parametrize("cov_xy,expect", [
    (np.diag([4.0, 9.0]), [4.0, 9.0]),
    (np.diag([1e-4, 1e6]), [0.25, 2500.0]),  # floored at 0.5 m, capped at 50 m
    (np.zeros((2, 2)), [25.0, 25.0]),  # not reported: default 5 m
    (np.diag([-1.0, 4.0]), [25.0, 25.0]),
    (np.diag([np.nan, 4.0]), [25.0, 25.0]),
])
def test_prior_covariance(demo_map, cov_xy, expect):
    pipe = _context_only(demo_map)
    c6 = np.zeros((6, 6))
    c6[:2, :2] = cov_xy
    p = np.array([300500.0, 4597500.0, -5.0])
    pipe.add_ins(0.0, p, Q0, c6)
    pipe.add_ins(1.0, p, Q0, c6)
    pipe.add_dvl(0.5, 10.0)
    out = pipe.process_scan(0.5, np.full(48, 30.0), ps.ANGLES)
    assert np.allclose(np.diag(out.prior_covariance), expect)
    # attitude covariance not reported -> default 1 deg
    assert np.allclose(np.diag(out.attitude_covariance), math.radians(1.0) ** 2)


def test_grid_convergence_by_heading_reference(demo_map, samples):
    s = samples[0]
    true_north, grid = _pipe(demo_map), _pipe(demo_map, heading_reference="grid")
    for p in (true_north, grid):
        _feed(p, s)
    o1 = true_north.process_scan(s.t, s.ranges, ps.ANGLES)
    o2 = grid.process_scan(s.t, s.ranges, ps.ANGLES)
    assert o1.eta == pytest.approx(math.radians(1.59), abs=math.radians(0.02))
    assert o2.eta == 0.0
    # the stream is true-north referenced: ignoring eta biases the fix
    if o1.ok and o2.fix is not None:
        assert np.hypot(*(o1.position - s.truth)[:2]) < np.hypot(*(o2.position - s.truth)[:2]) \
            + 0.5


def test_covariance6_layout(demo_map, samples):
    s = samples[4]
    pipe = FixPipeline(demo_map)
    _feed(pipe, s)
    out = pipe.process_scan(s.t, s.ranges, ps.ANGLES)
    c = out.covariance6()
    assert c.shape == (6, 6) and np.allclose(c[:3, :3], out.fix.covariance)
    assert np.allclose(c[3:, 3:], ps.INS_COV6[3:, 3:]) and not c[:3, 3:].any()
    with pytest.raises(ValueError, match="no fix"):
        PingOutcome(1.0, "skipped", "no_ins", "").covariance6()


def test_config_forms(demo_map):
    from bathy_fix.interfaces.params.fix_node import FixNodeParams

    assert FixPipeline(demo_map, FixConfig(noise="laplace")).config.fix.noise == "laplace"
    p = FixPipeline(demo_map, FixNodeParams(imu_topic="/ins/imu", range_cv=0.03))
    assert p.config.attitude_source == "imu" and p.config.range_cv == 0.03
    with pytest.raises(ValueError, match="BathymetryMap"):
        FixPipeline("map.tif")
    with pytest.raises(ValueError, match="pipeline_config"):
        FixPipeline(demo_map, {"range_cv": 0.1})
    with pytest.raises(ValueError, match="sonar_geometry"):
        PipelineConfig(sonar_geometry="fan")
    with pytest.raises(ValueError, match="sonar_mount_xyz"):
        PipelineConfig(sonar_mount_xyz=(1.0, 2.0))
    with pytest.raises(ValueError, match="default_prior_sigma"):
        PipelineConfig(default_prior_sigma=100.0)


def test_ins_added_while_estimating(demo_map, samples):
    """The lock is not held during the estimate: another thread keeps buffering."""
    pipe = FixPipeline(demo_map)
    s = samples[6]
    _feed(pipe, s)
    added = []

    def feeder():
        for k in range(50):
            added.append(pipe.add_ins(s.t + 0.1 + 0.01 * k, s.ins, s.q, ps.INS_COV6))

    th = threading.Thread(target=feeder)
    th.start()
    out = pipe.process_scan(s.t, s.ranges, ps.ANGLES)
    th.join(10)
    assert out.fix is not None and added.count(None) == 50
