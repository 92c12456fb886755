"""summary.json's EKF section: health shares, re-initialisations, clock steps, datum offset."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bathy_fix.replay import ReplayData
from bathy_fix.replay.summary import format_table, summarize
from bathy_fix.core.ekf_runner import EkfRunner, FixSample, InsSample, RunnerConfig

T0 = 1_700_000_000.0
P0 = np.array([330_000.0, 4_600_000.0, -40.0])


def truth(t: float) -> np.ndarray:
    return P0 + [1.5 * (t - T0), 0.0, 0.0]


def test_summary_reports_health_shares_and_reinitialisations():
    """INS 50 m off claiming 1 m and 2 m above the map datum: 'lost' after 3 rejected fixes,
    re-initialised by the 8th; the summary states the shares and the reason."""
    rng = np.random.default_rng(0)
    runner = EkfRunner(RunnerConfig(lost_after_rejections=3, reinit_min_fixes=8))
    rows, truth_rows = [], []
    for k in range(600):
        t = T0 + 0.1 * k
        if k % 10 == 5 and k > 10:
            tf = t - 0.2
            C = np.diag([0.1, 0.1, 0.01])
            runner.add_fix(FixSample(tf, rng.multivariate_normal(truth(tf), C), C))
        p = truth(t) + [50.0, 0.0, 2.0 + rng.normal(0, 0.05)]
        s = InsSample(t, np.array([1.5, 0, 0]), np.array([0, 0, 0, 1.0]), p,
                      np.diag([1.0, 1.0, 0.0025]))
        for st in runner.add_ins(s):
            rows.append((st.t, *st.position, *st.pose_covariance[:3, :3].reshape(-1)))
        truth_rows.append((t, *truth(t)))
    data = ReplayData(ekf=np.array(rows), ekf_diagnostics=runner.diagnostics(),
                      truth=np.array(truth_rows), bag_span=(T0, T0 + 60.0))
    s = summarize(data)
    json.dumps(s, allow_nan=False)
    ek = s["ekf"]
    h = ek["health"]
    assert h["reinitializations"] == 1 and "re-initialised" in h["last_reinitialization"]
    assert h["clock_steps"] == 0 and h["last_clock_step"] is None
    assert h["final"] == "ok"
    assert sum(h["outputs"].values()) == ek["n_outputs"] == len(rows)
    assert math.isclose(sum(h["time_share"].values()), 1.0)
    assert 0.0 < h["time_share"]["lost"] < 0.2 and h["time_share"]["ok"] > 0.8
    assert ek["vertical_offset_m"] == pytest.approx(2.0, abs=0.1)
    assert ek["fixes_horizontal_only"] == 0
    table = format_table(s)
    assert "EKF health: ok" in table and "1 re-initialisation(s)" in table
    assert "depth datum offset +2.0" in table

