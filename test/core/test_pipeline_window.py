"""FixPipeline's window fixes (fix_mode window / auto): the window buffer, its cuts, the
explicit beam vectors, and what an outcome says about its window."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bathy_fix.core import frames
from bathy_fix.core.estimator import FixConfig
from bathy_fix.core.pipeline import FixPipeline, PipelineConfig
from bathy_fix.core.sensors import janus_beams
from bathy_fix.core.terrain import DEMO_REGIONS

import pingstream as ps

JANUS = tuple(janus_beams().ravel())
DT = 0.5
HEADING = math.radians(60.0)
Q = frames.quat_from_hpr(HEADING, 0.0, 0.0)
OFFSET = np.array([3.0, -2.0, 0.0])          # the INS's error: constant, so its motion is exact


@pytest.fixture(scope="module")
def demo_map():
    return ps.load_map()


def _truth(bmap, k: int) -> np.ndarray:
    x0, y0 = DEMO_REGIONS["rough"].center
    x = x0 - 40.0 + 1.5 * DT * k * math.sin(HEADING)
    y = y0 - 40.0 + 1.5 * DT * k * math.cos(HEADING)
    return np.array([x, y, float(bmap.elevation(x, y)) + ps.ALTITUDE])


def _dvl_ranges(bmap, truth, rng) -> np.ndarray:
    eta = float(frames.grid_convergence(bmap.crs, truth[0], truth[1]))
    off, dirs = frames.beams_to_map(janus_beams(), np.zeros(3), np.eye(3), Q, eta)
    r = bmap.raycast(truth + off, dirs).t
    return r * (1.0 + 0.01 * rng.standard_normal(r.size))


def _pipe(bmap, **kw) -> FixPipeline:
    cfg = dict(sonar_geometry="vectors", beam_vectors=JANUS, range_cv=0.01, require_dvl=False,
               fix_mode="window", fix=FixConfig(min_beams=4))
    cfg.update(kw)
    return FixPipeline(bmap, PipelineConfig(**cfg))


def _run(bmap, pipe, ks, rng, ranges=None, ins_gap_before=()):
    out = []
    for k in ks:
        t = 100.0 + DT * k
        tr = _truth(bmap, k)
        before = [-0.05] if k in ins_gap_before else [-0.25, -0.05]
        for dt in before + [0.05]:
            pipe.add_ins(t + dt, _truth(bmap, k) + OFFSET + [1.5 * dt * math.sin(HEADING),
                                                              1.5 * dt * math.cos(HEADING), 0],
                         Q, ps.INS_COV6)
        r = _dvl_ranges(bmap, tr, rng) if ranges is None else ranges
        out.append((pipe.process_scan(t, r, np.zeros(r.size)), tr))
    return out


def test_dvl_windows_fix_what_single_pings_cannot(demo_map):
    rng = np.random.default_rng(3)
    res = _run(demo_map, _pipe(demo_map), range(40), rng)
    first, _ = res[0]
    assert first.fix_kind == "ping" and first.window_pings == 1 and not first.ok
    ok = [(o, tr) for o, tr in res if o.ok]
    assert len(ok) >= 25
    for o, tr in ok:
        assert o.fix_kind == "window" and o.window_pings == len(o.window_stamps) > 1
        assert o.window_stamps[-1] == o.stamp and np.all(np.diff(o.window_stamps) > 0)
        assert o.window_track.shape == (o.window_pings, 3)
        np.testing.assert_allclose(o.window_track[-1], o.position)
        assert o.message.startswith(f"window of {o.window_pings} pings")
        assert np.hypot(*(o.position - tr)[:2]) < 2.0
    last, _ = res[-1]
    assert last.window_pings == 40                     # 20 s: within window_sec (30 s)
    ping_mode = _run(demo_map, _pipe(demo_map, fix_mode="ping"), range(5),
                     np.random.default_rng(3))
    assert all(not o.ok and o.fix_kind == "ping" for o, _ in ping_mode)


def test_window_of_one_ping_equals_ping_mode(demo_map):
    s = ps.stream(demo_map, 1, t0=100.0, dt=0.5, seed=21)[0]
    outs = []
    for mode in ("ping", "window"):
        pipe = FixPipeline(demo_map, PipelineConfig(fix_mode=mode))
        for dt in (-0.05, 0.05):
            pipe.add_ins(s.t + dt, s.ins, s.q, ps.INS_COV6)
        pipe.add_dvl(s.t, s.altitude)
        outs.append(pipe.process_scan(s.t, s.ranges, ps.ANGLES))
    a, b = outs
    assert a.status == b.status and a.fix_kind == b.fix_kind == "ping"
    np.testing.assert_array_equal(a.fix.position, b.fix.position)
    np.testing.assert_array_equal(a.fix.covariance, b.fix.covariance)


def test_auto_uses_a_window_only_where_the_ping_is_not_enough(demo_map):
    rng = np.random.default_rng(5)
    res = _run(demo_map, _pipe(demo_map, fix_mode="auto"), range(12), rng)
    assert res[-1][0].ok and res[-1][0].fix_kind == "window"
    # a multibeam ping that fixes alone stays a ping fix in auto
    s = ps.stream(demo_map, 1, t0=100.0, dt=0.5, seed=21)[0]
    pipe = FixPipeline(demo_map, PipelineConfig(fix_mode="auto"))
    for dt in (-0.05, 0.05):
        pipe.add_ins(s.t + dt, s.ins, s.q, ps.INS_COV6)
    pipe.add_dvl(s.t, s.altitude)
    o = pipe.process_scan(s.t, s.ranges, ps.ANGLES)
    assert o.ok and o.fix_kind == "ping"


def test_window_cut_at_an_ins_gap_and_pings_without_beams_left_out(demo_map):
    rng = np.random.default_rng(7)
    pipe = _pipe(demo_map)
    res = _run(demo_map, pipe, range(6), rng)
    assert res[-1][0].window_pings == 6
    none = _run(demo_map, pipe, [6], rng, ranges=np.full(4, np.nan))[0][0]
    assert none.status == "too_few_beams"              # skipped, not fatal
    nxt = _run(demo_map, pipe, [7], rng)[0][0]
    assert nxt.window_pings == 7                       # the empty ping is not in the window
    assert pipe.counters()["inputs"]["window_ping_without_beams"] == 1
    # no INS sample for 1.4 s before ping 11 (ins_max_gap 1 s): the window starts again
    _run(demo_map, pipe, [8], rng)
    after = _run(demo_map, pipe, [11], rng, ins_gap_before=(11,))[0][0]
    assert after.window_pings == 1 and after.fix_kind == "ping"
    assert pipe.counters()["inputs"]["window_cut_ins_gap"] == 1
    pipe.reset()
    assert _run(demo_map, pipe, [12], rng)[0][0].window_pings == 1


def test_window_longer_than_its_buffer_is_clamped_and_says_so(demo_map):
    rng = np.random.default_rng(9)
    pipe = _pipe(demo_map, window_max_pings=8)
    res = _run(demo_map, pipe, range(20), rng)
    ok = [o for o, _ in res if o.ok]
    assert ok and all(o.window_pings <= 8 for o, _ in res)
    assert "clamped to the 8 pings of window_max_pings" in res[-1][0].message
    assert pipe.counters()["inputs"]["window_clamped"] >= 1


def test_window_rays_capped_by_taking_every_kth_ping(demo_map):
    rng = np.random.default_rng(11)
    res = _run(demo_map, _pipe(demo_map, window_max_rays=20), range(16), rng)
    o = res[-1][0]
    assert o.window_pings <= 5 and o.window_stamps[-1] == o.stamp
    assert np.allclose(np.diff(o.window_stamps), np.diff(o.window_stamps)[0])


def test_beam_vectors_must_match_the_scan(demo_map):
    pipe = _pipe(demo_map)
    for dt in (-0.05, 0.05):
        pipe.add_ins(100.0 + dt, _truth(demo_map, 0) + OFFSET, Q, ps.INS_COV6)
    o = pipe.process_scan(100.0, np.full(5, 20.0), np.zeros(5))
    assert o.status == "rejected" and "5 ranges for 4 beam_vectors" in o.message
    with pytest.raises(ValueError, match="beam_vectors must be finite numbers, 3 per beam"):
        PipelineConfig(beam_vectors=(1.0, 0.0))
    with pytest.raises(ValueError, match="'vectors' needs beam_vectors"):
        PipelineConfig(sonar_geometry="vectors")
    with pytest.raises(ValueError, match="fix_mode"):
        PipelineConfig(fix_mode="windowed")


def test_overlapping_window_fixes_are_published_with_their_overlap_counted_once(demo_map):
    """A window fix that shares pings with the ok window fix before it is published (and
    fused) with its covariance times n / n_new (``fusion_scale``); the fix's own covariance
    is untouched, a ping fix's factor is 1, and a reset forgets the last window."""
    from bathy_fix.interfaces.messages import outgoing

    rng = np.random.default_rng(3)
    pipe = _pipe(demo_map)
    res = [o for o, _ in _run(demo_map, pipe, range(30), rng)]
    ok = [o for o in res if o.ok]
    assert len(ok) >= 15
    for prev, o in zip(ok, ok[1:]):
        fresh = len(set(o.window_stamps) - set(prev.window_stamps))
        assert o.fusion_scale == pytest.approx(o.window_pings / max(fresh, 1))
        np.testing.assert_allclose(o.covariance6()[:3, :3], o.fix.covariance * o.fusion_scale)
        np.testing.assert_allclose(o.fusion_covariance(), o.fix.covariance * o.fusion_scale)
    assert ok[-1].fusion_scale > 10                   # sliding by one ping: ~n
    info = outgoing.fix_info(ok[-1], 1, "map").fields["status"][0]["values"]
    values = {v["key"]: v["value"] for v in info}
    assert float(values["fusion_scale"]) == pytest.approx(ok[-1].fusion_scale, rel=1e-3)
    assert all(o.fusion_scale == 1.0 for o in res if o.fix_kind == "ping")
    pipe.reset()
    after = [o for o, _ in _run(demo_map, pipe, range(30, 45), rng) if o.ok]
    assert after and after[0].fusion_scale == 1.0      # every ping of the first is new
