"""FixPipeline's hold, sync_rule "expected": the INS extrapolated over a short span instead of
waited for, the DVL waited for only when its sample for the ping is in transit (or the newest
is too old), every wait ended sync_timeout after the ping arrived."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bathy_fix.core import frames
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.core.pipeline import SYNC_JITTER, FixPipeline, PipelineConfig

import pingstream as ps

X0, Z0, SLOPE, DEPTH = 500.0, -50.0, 0.05, -30.0
SPEED = 1.5      # m/s along x
TURN = 10.0      # deg/s of heading
INS_DT = 0.1     # a 10 Hz INS
LAG = 0.005      # INS / DVL arrival lag of the streams on their own clock (s)
ANGLES = ps.ANGLES


@pytest.fixture(scope="module")
def slope_map():
    x = np.arange(0.0, 1000.0, 5.0)
    z = Z0 + SLOPE * (x - X0)
    return BathymetryMap.from_grid(x, x, np.broadcast_to(z, (x.size, x.size)).copy())


def _truth(t: float) -> np.ndarray:
    return np.array([X0 + SPEED * t, 500.0, DEPTH])


def _circle(t: float) -> np.ndarray:
    """A vehicle at SPEED turning TURN deg/s (radius 8.6 m): the INS extrapolation's worst
    smooth case."""
    w = math.radians(TURN)
    r = SPEED / w
    return np.array([X0 + r * math.sin(w * t), 500.0 + r * (1.0 - math.cos(w * t)), DEPTH])


def _q(t: float) -> np.ndarray:
    return frames.quat_from_rpy(0.0, 0.0, math.radians(TURN * t))


def _altitude(t: float) -> float:
    p = _truth(t)
    return float(p[2] - (Z0 + SLOPE * (p[0] - X0)))


def _pipe(bmap, **kw) -> FixPipeline:
    return FixPipeline(bmap, PipelineConfig(**kw))


def _ins(pipe, t_end: float, track=_truth, t0: float = 8.0) -> None:
    """A 10 Hz INS from t0 to t_end (inclusive), each sample arriving LAG after its stamp."""
    for t in np.arange(t0, t_end + 1e-9, INS_DT):
        assert pipe.add_ins(float(t), track(float(t)), _q(float(t)), ps.INS_COV6,
                            now=float(t) + LAG) is None


def _dvl(pipe, stamps, lag: float) -> None:
    for t in stamps:
        assert pipe.add_dvl(float(t), _altitude(float(t)), now=float(t) + lag) is None


def _ping(bmap, pipe, t):
    beams = frames.cone_beams(-ps.DEPRESSION, -ANGLES)
    off, dirs = frames.beams_to_map(beams, np.zeros(3), np.eye(3), _q(t), 0.0)
    r = bmap.raycast(_truth(t) + off, dirs).t
    return pipe.process_scan(t, r, ANGLES)


# ----------------------------------------------------------------------------- DVL
@pytest.mark.parametrize("ping_rate", [1.0, 2.0, 20.0])
def test_dvl_written_30ms_after_its_ping_is_matched_with_it(slope_map, ping_rate):
    """The usual driver: the DVL sampled with the ping, stamped with its time and written
    30 ms after the scan.  Once its timing is learnt the ping waits for exactly that sample,
    not longer than its expected arrival, and is matched with it."""
    dt = 1.0 / ping_rate
    t = 12.0
    pipe = _pipe(slope_map)
    _ins(pipe, t + 0.2)
    _dvl(pipe, t - dt * np.arange(4, 0, -1), lag=0.03)
    since = t + 0.001  # the scan arrived 1 ms after its stamp
    assert pipe.ping_waits_for(t, since, since) == ("dvl",)
    assert pipe.ping_waits_for(t, t + 0.03, since) == ("dvl",)
    # the expected arrival (+ SYNC_JITTER) passed without it: lost, the wait ends
    assert pipe.ping_waits_for(t, t + 0.03 + SYNC_JITTER + 1e-3, since) == ()
    _dvl(pipe, [t], lag=0.03)
    assert pipe.ping_waits_for(t, t + 0.03, since) == ()
    out = _ping(slope_map, pipe, t)
    # its own altitude (interpolated with weight 1 where the one before is within
    # dvl_max_age, else alone from its own stamp, the same stamp)
    assert out.dvl_stamps[-1] == t and out.altitude == pytest.approx(_altitude(t), abs=1e-12)
    assert out.fix is not None


def test_dvl_at_1hz_does_not_hold_a_ping_for_nothing(slope_map):
    """A 1 Hz DVL on its own clock: a ping 0.3 s after its sample is matched at once from
    that sample's stamp (the next, 0.7 s away, is beyond dvl_max_age); one 0.7 s after it
    (too old alone) is not held for the next, which comes after the 0.25 s hold; one 0.9 s
    after it waits for the next, 0.1 s away.  The fixed rule holds the first two."""
    pipe = _pipe(slope_map)
    stamp = _pipe(slope_map, sync_rule="stamp")
    for p in (pipe, stamp):
        _ins(p, 13.0)
        _dvl(p, [9.0, 10.0, 11.0, 12.0], lag=LAG)
    for t in (12.3, 12.7):
        since = t + 0.001
        assert pipe.ping_waits_for(t, since, since) == ()
        assert stamp.ping_waits_for(t, since, since) == ("dvl",)
    assert pipe.ping_waits_for(12.9, 12.901, 12.901) == ("dvl",)
    assert pipe.ping_waits_for(12.9, 13.0 + LAG, 12.901) == ("dvl",)
    assert pipe.ping_waits_for(12.9, 13.0 + LAG + SYNC_JITTER + 1e-3, 12.901) == ()
    assert _ping(slope_map, pipe, 12.3).dvl_stamps == (12.0,)
    out = _ping(slope_map, pipe, 12.7)
    assert out.reason == "dvl_stale"


def test_dvl_on_its_own_clock_is_used_from_its_stamp(slope_map):
    """A 5 Hz DVL on its own clock: its next sample is taken after the ping, so the ping is
    not held for it; the newest is cast from its own stamp (step 4)."""
    pipe = _pipe(slope_map)
    _ins(pipe, 12.2)
    _dvl(pipe, np.arange(10.0, 12.0 + 1e-9, 0.2), lag=LAG)
    for t in (12.03, 12.1, 12.18):
        since = t + 0.001
        assert pipe.ping_waits_for(t, since, since) == (), t
    # stamped within SYNC_JITTER after the ping: its own, in transit, waited for
    assert pipe.ping_waits_for(12.195, 12.196, 12.196) == ("dvl",)
    # a clock offset between the stamps and the arrivals (here 2 s) changes nothing
    late = _pipe(slope_map)
    _ins(late, 12.2)
    _dvl(late, np.arange(10.0, 12.0 + 1e-9, 0.2), lag=2.0)
    assert late.ping_waits_for(12.1, 14.101, 14.101) == ()
    assert late.ping_waits_for(12.195, 14.196, 14.196) == ("dvl",)
    out = _ping(slope_map, pipe, 12.1)
    assert out.dvl_rule == "own_stamp" and out.dvl_stamps == (pytest.approx(12.0),)
    assert out.fix is not None


def test_dvl_before_its_timing_is_learnt(slope_map):
    """One DVL arrival gives its lag, not a period: a ping whose newest sample can be used
    alone waits only for a sample stamped at or before it still in transit (the lag); one
    whose newest is too old, up to dvl_max_age after the stamp, within sync_timeout.  With
    no arrival, or without the ping's arrival (since), as the fixed rule."""
    pipe = _pipe(slope_map, dvl_max_age=0.5, sync_timeout=0.25)
    _ins(pipe, 12.8)
    assert pipe.ping_waits_for(12.1, 12.1, 12.1) == ("dvl",)   # none yet
    _dvl(pipe, [12.0], lag=0.02)
    t = 12.1
    assert pipe.ping_waits_for(t, t + 0.02, t) == ("dvl",)
    assert pipe.ping_waits_for(t, t + 0.02 + SYNC_JITTER + 1e-3, t) == ()
    assert pipe.ping_waits_for(t, t + 0.4) == ("dvl",)        # since unknown: as "stamp"
    assert pipe.ping_waits_for(t, t + 0.6) == ()              # dvl_max_age after the stamp
    t = 12.7                                                  # the newest 0.7 s old
    assert pipe.ping_waits_for(t, t + 0.2, t) == ("dvl",)
    assert not pipe.ping_ready(t, t + 0.24, t)
    assert pipe.ping_ready(t, t + 0.26, t)                    # sync_timeout after arrival
    assert pipe.ping_waits_for(t, t + 0.26, t) == ("dvl",)    # ... gave up on the DVL
    pipe.reset()
    assert pipe.ping_waits_for(t, t, t) == ("ins", "dvl")     # the timing is forgotten too


# ----------------------------------------------------------------------------- INS
def test_ins_extrapolated_within_its_span_and_bounded(slope_map):
    """A ping up to ins_max_extrapolation after the newest INS sample is not held: its pose
    is the last two samples extrapolated, within millimetres on a tight turn; beyond the span
    the ping waits for the INS (until sync_timeout after it arrived), and the pose is never
    extrapolated further."""
    span = 0.1
    pipe = _pipe(slope_map, ins_max_extrapolation=span, require_dvl=False, sync_timeout=0.25)
    _ins(pipe, 12.0, track=_circle)
    for lead in (0.02, 0.05, span - 1e-6):
        t = 12.0 + lead
        assert pipe.ping_waits_for(t, t, t) == (), lead
        out = _ping(slope_map, pipe, t)
        assert out.prior_position is not None, out.reason
        err = np.linalg.norm(out.prior_position - _circle(t))
        assert err < 0.01, (lead, err)  # a tenth of a second on a 8.6 m radius: < 1 cm
        yaw = 2.0 * math.degrees(math.atan2(out.attitude[2], out.attitude[3]))
        assert yaw == pytest.approx(TURN * t, abs=1e-6)
    t = 12.0 + span + 0.02
    assert pipe.ping_waits_for(t, t, t) == ("ins",)
    assert pipe.ping_waits_for(t, t + 0.2, t) == ("ins",)
    assert pipe.ping_ready(t, t + 0.26, t)                  # sync_timeout after its arrival
    assert _ping(slope_map, pipe, t).reason == "ins_extrapolation"
    # the prior (a filter's posterior) is waited for as before
    prior = _pipe(slope_map, prior_source="prior", require_dvl=False)
    _ins(prior, 12.2)
    prior.add_prior(12.0, _truth(12.0))
    assert prior.ping_waits_for(12.05, 12.05, 12.05) == ("prior",)


def test_sync_rule_is_validated():
    with pytest.raises(ValueError, match="sync_rule"):
        PipelineConfig(sync_rule="never")
    with pytest.raises(ValueError, match="sync_timeout"):
        PipelineConfig(sync_timeout=-1.0)
