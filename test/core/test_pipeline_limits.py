"""The pipeline's hard limits (issue 23): beams per ping, plausible positions."""

from __future__ import annotations

import numpy as np
import pytest

from bathy_fix.core.pipeline import (MAX_BEAMS_PER_PING, POSITION_LIMITS_M, REASONS,
                                     FixPipeline, plausible_position)

import pingstream as ps


@pytest.fixture(scope="module")
def demo_map():
    return ps.load_map()


def test_more_beams_than_the_cap_are_refused_before_any_work(demo_map):
    pipe = FixPipeline(demo_map)
    assert REASONS["too_many_beams"] == "rejected"
    n = 96_000
    a = np.linspace(-1.0, 1.0, n)
    out = pipe.process_scan(10.0, np.full(n, 30.0), a)
    assert out.status == "rejected" and out.reason == "too_many_beams"
    assert out.n_beams == n and f"{MAX_BEAMS_PER_PING}" in out.message
    assert out.latency < 0.05
    pts = np.tile([30.0, 0.0, -8.0], (MAX_BEAMS_PER_PING + 1, 1))
    out = pipe.process_points(11.0, pts)
    assert out.reason == "too_many_beams" and out.n_beams == MAX_BEAMS_PER_PING + 1
    # at the cap the ping goes on (here to the missing INS)
    out = pipe.process_scan(12.0, np.full(MAX_BEAMS_PER_PING, 30.0),
                            np.linspace(-1.0, 1.0, MAX_BEAMS_PER_PING))
    assert out.reason == "no_ins"
    assert pipe.counters()["outcomes"]["too_many_beams"] == 2


def test_implausible_positions_are_refused_like_non_finite_ones(demo_map):
    assert plausible_position([300000.0, 4.6e6, -50.0])
    for bad in ([6.8e91, 4.6e6, -50.0], [3e5, -3.1e200, 0.0], [3e5, 4.6e6, 2e5],
                [np.nan, 0.0, 0.0], [1.0, 2.0]):
        assert not plausible_position(bad), bad
    assert POSITION_LIMITS_M[0] > 4e7 and POSITION_LIMITS_M[2] > 1.1e4
    pipe = FixPipeline(demo_map)
    q = [0.0, 0.0, 0.0, 1.0]
    assert pipe.add_ins(1.0, [6.8e91, 4.6e6, -50.0], q) == "ins_bad_position"
    assert pipe.add_prior(1.0, [3e5, 4.6e6, 2e5]) == "prior_bad_position"
    assert pipe.add_ins(1.0, [300000.0, 4.6e6, -50.0], q) is None
