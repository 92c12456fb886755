"""Statistics of a replay (``summary.json``) and the short table the command prints.

Errors are measured against the bag's ground truth (``/ground_truth/odom``, simulated bags),
interpolated linearly to each stamp; without truth only counts and timings are reported.

* fixes: the ok fixes (those published); horizontal error ``hypot(dx, dy)``, vertical
  ``|dz|``; NEES ``e^T C^-1 e`` with the fix's CRLB C, in 3-D and horizontally (2-D), and the
  fraction outside the 99.9 % chi-square gate (16.27 for 3 dof, 13.82 for 2): about 0.1 % for
  a consistent estimator, more when the covariance is too small or a fix is false;
  ``fixes.by_kind``: how many are ping fixes and window fixes (``fix_mode``), and for
  window fixes ``window_pings`` and ``window_span_s`` (pings and seconds of track); with
  ``estimate_range_scale``, ``range_scale`` and ``range_scale_sigma`` (the sonar ranges'
  estimated scale, assumed over true sound speed, and its 1-sigma);
* ekf: the /odometry/filtered outputs, same statistics with the filter's position
  covariance (as published: widened while the filter is ``lost``); its health
  (``ekf.health``: the share of outputs in each state ``ok`` / ``degraded`` / ``lost``,
  re-initialisations, clock steps and their stated reasons), fixes fused in x, y only and the
  estimated depth-datum offset;
* ins: the dead-reckoned pose; its drift as a percentage of the distance travelled (truth);
* timing: wall time of the pipeline per ping that reached the estimator (p50, p99), the
  stages of the replay and the real-time factor (bag duration / wall time);
* parameters: the files the fix node's and the EKF's parameters were read from (in layering
  order), every value used, and the values that differ from the defaults, so that two runs
  can be told apart (:func:`parameters`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.stats import chi2

from ..interfaces.params.table import resolve_name

__all__ = ["GATE_999", "format_table", "interp_truth", "parameters", "summarize"]

#: 99.9 % chi-square gates by dimension.
GATE_999 = {2: float(chi2.ppf(0.999, 2)), 3: float(chi2.ppf(0.999, 3))}


def _f(v: Any) -> float | None:
    """A JSON-safe float (None for NaN / inf / None)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _stats(x: np.ndarray, final: bool = False) -> dict[str, float | None]:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        out = {"n": 0, "median": None, "p90": None, "rmse": None, "max": None}
    else:
        out = {"n": int(x.size), "median": _f(np.median(x)), "p90": _f(np.percentile(x, 90)),
               "rmse": _f(np.sqrt(np.mean(x * x))), "max": _f(x.max())}
    if final:
        out["final"] = _f(x[-1]) if x.size else None
    return out


def interp_truth(truth: np.ndarray, t: np.ndarray, max_gap: float = 1.0) -> np.ndarray:
    """Truth positions (N, 3) at times ``t`` (N,); NaN outside the truth span or in gaps.

    Parameters
    ----------
    truth : (M, 4) t, x, y, z (any order of t; duplicates allowed)
    t : (N,) s
    max_gap : truth samples further apart than this (s) are not interpolated between
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    out = np.full((t.size, 3), np.nan)
    if truth.shape[0] < 2 or t.size == 0:
        return out
    tr = truth[np.argsort(truth[:, 0], kind="stable")]
    keep = np.concatenate([[True], np.diff(tr[:, 0]) > 0])
    tr = tr[keep]
    tt = tr[:, 0]
    i = np.searchsorted(tt, t, side="right")
    ok = (i > 0) & (i < tt.size) | (t == tt[-1])
    i = np.clip(i, 1, tt.size - 1)
    gap = tt[i] - tt[i - 1]
    ok &= gap <= max_gap
    f = np.where(gap > 0, (t - tt[i - 1]) / np.where(gap > 0, gap, 1.0), 0.0)
    p = tr[i - 1, 1:] + f[:, None] * (tr[i, 1:] - tr[i - 1, 1:])
    out[ok] = p[ok]
    return out


def _nees(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    out = np.full(err.shape[0], np.nan)
    for k in range(err.shape[0]):
        e = err[k]
        if not np.all(np.isfinite(e)):
            continue
        try:
            out[k] = float(e @ np.linalg.solve(cov[k], e))
        except np.linalg.LinAlgError:
            pass
    return out


def _nees_stats(n: np.ndarray, dim: int) -> dict[str, Any]:
    n = n[np.isfinite(n)]
    if n.size == 0:
        return {"dim": dim, "n": 0, "mean": None, "median": None, "gate_99_9": GATE_999[dim],
                "fraction_outside_99_9": None}
    return {"dim": dim, "n": int(n.size), "mean": _f(n.mean()), "median": _f(np.median(n)),
            "gate_99_9": GATE_999[dim],
            "fraction_outside_99_9": _f(np.mean(n > GATE_999[dim]))}


def _health(d: dict) -> dict[str, Any]:
    """The EKF health part of the summary from :meth:`EkfRunner.diagnostics`."""
    outs = {k: int(v) for k, v in (d.get("outputs_by_health") or {}).items()}
    total = sum(outs.values())
    return {"final": d.get("health"), "final_reason": d.get("health_reason"),
            "outputs": outs,
            "time_share": {k: _f(v / total) if total else None for k, v in outs.items()},
            "reinitializations": int(d.get("reinitializations", 0)),
            "clock_steps": int(d.get("clock_steps", 0)),
            "last_reinitialization": d.get("last_reinitialization"),
            "last_clock_step": d.get("last_clock_step")}


def fix_table(data) -> dict[str, np.ndarray]:
    """Arrays of the ok fixes: t (N,), position (N, 3), covariance (N, 3, 3), truth (N, 3)."""
    oks = [o for o in data.outcomes if o.ok]
    t = np.array([o.stamp for o in oks], dtype=float)
    pos = np.array([o.fix.position for o in oks], dtype=float).reshape(-1, 3)
    cov = np.array([o.fix.covariance for o in oks], dtype=float).reshape(-1, 3, 3)
    return {"t": t, "position": pos, "covariance": cov,
            "truth": interp_truth(data.truth, t)}


def summarize(data, bmap=None) -> dict[str, Any]:
    """The summary.json content of a :class:`bathy_fix.replay.data.ReplayData` (module
    docstring): the bag and the pings, then one section each for the fixes, the EKF, the
    INS, the map's coverage and the timing."""
    has_truth = data.truth.shape[0] >= 2
    s = _overview(data, has_truth)
    s["fixes"] = _fixes(data, has_truth)
    if data.ekf_diagnostics is not None:
        s["ekf"] = _ekf(data, has_truth)
    if data.ins.shape[0]:
        s["ins"] = _ins(data, has_truth)
    s["map_coverage"] = _coverage(data, bmap, s["pings"]["by_status"].get("off_map", 0))
    s["timing"] = _timing(data, s["bag_duration_s"])
    s["parameters"] = parameters(data)
    return s


def parameters(data) -> dict[str, Any]:
    """The parameters a replay ran with: ``files`` per node (layering order), ``changed``
    (the values that differ from the node's defaults) and ``values`` (every value), for
    ``fix_node`` and ``ekf_node`` (None when the data carries no parameters)."""
    files = {"fix_node": list(getattr(data, "params_files", ())),
             "ekf_node": list(getattr(data, "ekf_params_files", ()))}
    values: dict[str, Any] = {}
    changed: dict[str, Any] = {}
    for node, p in (("fix_node", data.params), ("ekf_node", getattr(data, "ekf_params", None))):
        if p is None:
            values[node] = changed[node] = None
            continue
        v = {k: _json_value(x) for k, x in p.to_dict().items()}
        table = type(p)._table
        d = table.defaults()
        # replay resolves the topic names in '/' (run.py): compare the defaults resolved so
        d.update({k: resolve_name(d[k], "/") for k in table.topic_names if k in d})
        values[node] = v
        changed[node] = {k: x for k, x in v.items() if x != _json_value(d.get(k))}
    return {"files": files, "changed": changed, "values": values}


def _json_value(v: Any) -> Any:
    """A parameter value JSON can hold (inf as the string 'inf')."""
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, (list, tuple)):
        return [_json_value(x) for x in v]
    return v


def _overview(data, has_truth: bool) -> dict[str, Any]:
    """The bag, its messages and warnings, the pings by status and reason, the inputs."""
    status: dict[str, int] = {}
    reason: dict[str, int] = {}
    for o in data.outcomes:
        status[o.status] = status.get(o.status, 0) + 1
        reason[o.reason] = reason.get(o.reason, 0) + 1
    return {
        "status": "interrupted" if data.interrupted else "complete",
        "interrupted": data.interrupted,
        "bag": data.bag_path,
        "map": data.map_source,
        "bag_start_s": _f(data.bag_span[0]),
        "bag_duration_s": _f(data.bag_span[1] - data.bag_span[0]),
        "messages": dict(sorted(data.messages.items())),
        "truncated": data.truncated,
        "warnings": list(data.warnings),
        "pings": {"total": len(data.outcomes), "ok": status.get("ok", 0),
                  "by_status": dict(sorted(status.items(), key=lambda kv: -kv[1])),
                  "by_reason": dict(sorted(reason.items(), key=lambda kv: -kv[1]))},
        "inputs": dict(data.pipeline_counters.get("inputs", {})),
        "scan_intensities": {"used": data.scan_intensities,
                             "declared_by_bag": data.scan_intensities_declared},
        "bad_messages": dict(data.bad_messages),
        "stamps_out_of_order": dict(data.stamp_backwards),
        "has_ground_truth": bool(has_truth),
    }


def _fixes(data, has_truth: bool) -> dict[str, Any]:
    """The ok fixes: their bounds, and their errors and NEES against the truth."""
    ft = fix_table(data)
    C = ft["covariance"]
    fixes: dict[str, Any] = {"n": int(ft["t"].size)}
    oks = [o for o in data.outcomes if o.ok]
    windows = [o for o in oks if getattr(o, "fix_kind", "") == "window"]
    fixes["by_kind"] = {"ping": len(oks) - len(windows), "window": len(windows)}
    if windows:   # the window fixes' sizes: pings and seconds of track
        fixes["window_pings"] = _stats(np.array([o.window_pings for o in windows], float))
        fixes["window_span_s"] = _stats(np.array([o.window_stamps[-1] - o.window_stamps[0]
                                                  for o in windows], float))
    scaled = [o for o in oks if math.isfinite(getattr(o.fix, "range_scale_sigma", math.nan))]
    if scaled:    # estimate_range_scale: the ranges' scale k and its bound's sigma
        fixes["range_scale"] = _stats(np.array([o.fix.range_scale for o in scaled], float))
        fixes["range_scale_sigma"] = _stats(np.array([o.fix.range_scale_sigma
                                                      for o in scaled], float))
    fixes["crlb_sigma_h_m"] = _stats(np.sqrt(np.maximum(0.5 * (C[:, 0, 0] + C[:, 1, 1]), 0)))
    fixes["crlb_sigma_z_m"] = _stats(np.sqrt(np.maximum(C[:, 2, 2], 0)))
    if has_truth and ft["t"].size:
        e = ft["position"] - ft["truth"]
        fixes["horizontal_error_m"] = _stats(np.hypot(e[:, 0], e[:, 1]))
        fixes["vertical_error_m"] = _stats(np.abs(e[:, 2]))
        fixes["nees"] = _nees_stats(_nees(e, C), 3)
        fixes["nees_horizontal"] = _nees_stats(_nees(e[:, :2], C[:, :2, :2]), 2)
    return fixes


def _ekf(data, has_truth: bool) -> dict[str, Any]:
    """The filter: its fixes and depths, estimates, health, and errors against the truth."""
    d = data.ekf_diagnostics
    ek: dict[str, Any] = {
        "n_outputs": int(data.ekf.shape[0]),
        "fixes_accepted": int(d.get("fixes_accepted", 0)),
        "fixes_rejected": int(d.get("fixes_rejected", 0)),
        "rejected_by_reason": dict(d.get("fix_rejected_by_reason", {})),
        "depth_accepted": int(d.get("depth_accepted", 0)),
        "depth_rejected": int(d.get("depth_rejected", 0)),
        "fixes_horizontal_only": int(d.get("fixes_horizontal_only", 0)),
        "heading_bias_deg": _f(d.get("heading_bias_deg")),
        "velocity_scale": _f(d.get("velocity_scale")),
        "depth_status": d.get("depth_status"),
        "vertical_offset_m": _f(d.get("vertical_offset")),
        "vertical_offset_sigma_m": _f(d.get("vertical_offset_sigma")),
        "final_sigma_h_m": _f(d.get("position_sigma_horizontal")),
        "health": _health(d),
    }
    if has_truth and data.ekf.shape[0]:
        tru = interp_truth(data.truth, data.ekf[:, 0])
        e = data.ekf[:, 1:4] - tru
        ek["horizontal_error_m"] = _stats(np.hypot(e[:, 0], e[:, 1]), final=True)
        ek["vertical_error_m"] = _stats(np.abs(e[:, 2]), final=True)
        ek["nees"] = _nees_stats(_nees(e, data.ekf[:, 4:].reshape(-1, 3, 3)), 3)
    return ek


def _ins(data, has_truth: bool) -> dict[str, Any]:
    """The dead reckoning: its error and drift against the truth."""
    ins: dict[str, Any] = {"n": int(data.ins.shape[0])}
    if not has_truth:
        return ins
    tru = interp_truth(data.truth, data.ins[:, 0])
    e = data.ins[:, 1:4] - tru
    ins["horizontal_error_m"] = _stats(np.hypot(e[:, 0], e[:, 1]), final=True)
    good = np.all(np.isfinite(tru), axis=1)
    if np.count_nonzero(good) >= 2:
        tg = tru[good]
        dist = float(np.sum(np.hypot(*np.diff(tg[:, :2], axis=0).T)))
        eg = e[good, :2]
        ins["distance_m"] = _f(dist)
        growth = float(np.hypot(*(eg[-1] - eg[0])))
        ins["drift_percent_of_distance"] = _f(100 * growth / dist) if dist > 0 else None
    return ins


def _coverage(data, bmap, off_map: int) -> dict[str, Any]:
    """How much of the INS track the map covers."""
    cov: dict[str, Any] = {"pings_off_map": off_map}
    if bmap is not None and data.ins.shape[0]:
        on = bmap.contains(data.ins[:, 1], data.ins[:, 2])
        cov["ins_on_map_fraction"] = _f(np.mean(on))
    if data.ins.shape[0]:
        cov["ins_track_bounds"] = [_f(data.ins[:, 1].min()), _f(data.ins[:, 2].min()),
                                   _f(data.ins[:, 1].max()), _f(data.ins[:, 2].max())]
    if data.map_bounds:
        cov["map_bounds"] = [_f(v) for v in data.map_bounds]
    return cov


def _timing(data, duration: float | None) -> dict[str, Any]:
    """Wall time per ping that reached the estimator, per stage, and the real-time factor."""
    lat = np.array([o.latency for o in data.outcomes if o.fix is not None], dtype=float)
    total = data.wall.get("total")
    return {
        "per_fix_ms": {"n": int(lat.size),
                       "p50": _f(np.median(lat) * 1e3) if lat.size else None,
                       "p99": _f(np.percentile(lat, 99) * 1e3) if lat.size else None,
                       "mean": _f(lat.mean() * 1e3) if lat.size else None},
        "wall_s": {k: _f(v) for k, v in data.wall.items()},
        "jobs": int(data.jobs),
        "workers": [{k: (v if k == "pings" else _f(v)) for k, v in w.items()}
                    for w in data.workers],
        "real_time_factor": _f(duration / total) if duration and total else None,
    }


def _m(v: Any, fmt: str = "{:.2f}") -> str:
    return "-" if v is None else fmt.format(v)


def format_table(s: dict[str, Any]) -> str:
    """A short human summary of :func:`summarize` output."""
    lines = []
    p = s["pings"]
    lines.append(f"bag {s['bag']}: {_m(s['bag_duration_s'], '{:.1f}')} s, "
                 f"{sum(s['messages'].values())} messages; map {s['map']}")
    lines.append(f"pings {p['total']}: " + ", ".join(f"{k} {v}" for k, v in
                                                    p["by_status"].items()))
    kinds = s["fixes"].get("by_kind") or {}
    if kinds.get("window"):
        lines.append(f"ok fixes: {kinds['ping']} from one ping, {kinds['window']} from a "
                     "window of pings (fix_mode)")
    si = s.get("scan_intensities") or {}
    if si.get("used") == "relative_amplitude":
        src = "declared by the bag" if si.get("declared_by_bag") else "scan_intensities"
        lines.append(f"beam sigmas from the scan intensities (relative amplitudes, {src})")
    f = s["fixes"]
    rows = [("", "n", "median", "p90", "RMSE", "max", "final", "NEES", ">99.9%")]

    def row(name, st, n=None, nees=None):
        rows.append((name, str(st.get("n", n) if st else n), _m(st.get("median")),
                     _m(st.get("p90")), _m(st.get("rmse")), _m(st.get("max")),
                     _m(st.get("final")) if "final" in st else "",
                     _m(nees.get("mean")) if nees else "",
                     _m(nees.get("fraction_outside_99_9"), "{:.1%}") if nees else ""))

    if "horizontal_error_m" in f:
        row("fix horizontal (m)", f["horizontal_error_m"], nees=f.get("nees"))
        row("fix vertical (m)", f["vertical_error_m"])
    if "crlb_sigma_h_m" in f and f["n"]:
        row("fix CRLB sigma_h (m)", f["crlb_sigma_h_m"])
    if f.get("window_pings"):
        row("window fix: pings", f["window_pings"])
    ek = s.get("ekf")
    if ek and "horizontal_error_m" in ek:
        row("EKF horizontal (m)", ek["horizontal_error_m"], nees=ek.get("nees"))
    ins = s.get("ins")
    if ins and "horizontal_error_m" in ins:
        row("INS horizontal (m)", ins["horizontal_error_m"])
    if len(rows) > 1:
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        for r in rows:
            lines.append("  " + "  ".join(c.ljust(widths[0]) if i == 0 else c.rjust(widths[i])
                                          for i, c in enumerate(r)).rstrip())
    if ek:
        xy = ek.get("fixes_horizontal_only", 0)
        lines.append(f"EKF: {ek['fixes_accepted']} fixes accepted"
                     + (f", {xy} in x, y only" if xy else "")
                     + f", {ek['fixes_rejected']} rejected {ek['rejected_by_reason'] or ''}; "
                     f"heading bias {_m(ek['heading_bias_deg'])} deg, velocity scale "
                     f"{_m(ek['velocity_scale'], '{:+.4f}')}, depth datum offset "
                     f"{_m(ek.get('vertical_offset_m'), '{:+.2f}')} m")
        h = ek.get("health") or {}
        share = h.get("time_share") or {}
        if share:
            lines.append("EKF health: " + ", ".join(
                f"{k} {_m(v, '{:.1%}')}" for k, v in share.items())
                + f" of the outputs; {h['reinitializations']} re-initialisation(s), "
                f"{h['clock_steps']} clock step(s); now {h['final']} ({h['final_reason']})")
    if ins and ins.get("drift_percent_of_distance") is not None:
        lines.append(f"INS: {_m(ins['distance_m'], '{:.0f}')} m travelled, drift "
                     f"{ins['drift_percent_of_distance']:.2f} % of distance")
    t = s["timing"]
    pf = t["per_fix_ms"]
    lines.append(f"time per ping: p50 {_m(pf['p50'], '{:.1f}')} ms, p99 "
                 f"{_m(pf['p99'], '{:.1f}')} ms; replay {_m(t['wall_s'].get('total'), '{:.1f}')}"
                 f" s wall ({_m(t['real_time_factor'], '{:.2f}')}x real time, "
                 f"{t['jobs']} job{'s' if t['jobs'] > 1 else ''})")
    if s.get("interrupted"):
        lines.append(f"INTERRUPTED ({s['interrupted']}): the outputs hold the pings replayed "
                     "before the signal")
    if s["truncated"]:
        lines.append(f"TRUNCATED: {s['truncated']}")
    for w in s["warnings"]:
        if w != s["truncated"]:
            lines.append(f"warning: {w}")
    return "\n".join(lines)
