"""``report.png`` of a replay (matplotlib, Agg backend, no display needed).

Panels:

1. the track on the shaded relief of the map: ground truth, INS dead reckoning, the EKF
   (/odometry/filtered), the ok fixes with their 2-sigma CRLB ellipses (drawn at the fix), and
   the pings whose estimate was not ok (small grey crosses, at the estimate); for window
   fixes (``fix_mode``) the pings of some of their windows, placed by the fix and the INS
   motion (purple dots joined to the fix);
2. horizontal error against time (log scale): INS, EKF, ok fixes, and the fixes' CRLB 2-sigma
   (sqrt of the larger eigenvalue times two); a strip of ping statuses underneath;
3. east and north errors against time with +-2-sigma bands (EKF: shaded; fixes: bars);
4. one ping as in Sarma 2007's Fig. 3: the measured range of every beam, the ranges
   predicted at the INS position (dashed) and at the fix (solid), and at the truth (dotted).

Without ground truth, errors are taken relative to the EKF (or not drawn).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..plots.ellipse import draw_ellipse
from ..plots.relief import shaded_relief

__all__ = ["STATUS_COLORS", "choose_example_ping", "write_report"]

STATUS_COLORS = {
    "ok": "#2ca02c", "ambiguous": "#ff7f0e", "unobservable": "#9e9e9e", "bad_fit": "#d62728",
    "not_converged": "#8c564b", "too_few_beams": "#e377c2", "off_map": "#000000",
    "skipped": "#bcbd22", "rejected": "#7f7f7f",
}
_C = {"truth": "#111111", "ins": "#d62728", "ekf": "#1f77b4", "fix": "#ff7f0e"}


class _Tracks(NamedTuple):
    """What the panels draw: the tracks of a replay and its ok fixes, times from ``t0``."""

    ft: dict  # :func:`bathy_fix.replay.summary.fix_table`: the ok fixes' t, position, covariance
    truth: np.ndarray  # (N, 4) t, x, y, z, sorted by time (or as recorded: fewer than 2)
    has_truth: bool  # at least two truth samples
    ins: np.ndarray  # (M, 6) t, x, y, z, horizontal variances of the INS dead reckoning
    ekf: np.ndarray  # (K, 13) t, x, y, z, position covariance (row-major) of the EKF
    t0: float  # bag start (s), the time axes' origin

    @property
    def n_fix(self) -> int:
        return int(self.ft["t"].size)

    @property
    def have_err(self) -> bool:
        """Errors can be drawn: against the truth, or else against the EKF."""
        return self.has_truth or self.ekf.shape[0] >= 2

    @property
    def ref_label(self) -> str:
        return "truth" if self.has_truth else "EKF"

    def rel(self, t):
        return np.asarray(t) - self.t0

    def truth_at(self, t: float):
        """(3,) truth at time ``t`` (NaN outside its span), None without truth."""
        from .summary import interp_truth

        if not self.has_truth:
            return None
        return interp_truth(self.truth, np.array([t]))[0]

    def ref_at(self, t) -> np.ndarray:
        """(N, 3) reference positions at times ``t``: the truth, else the EKF, else NaN."""
        from .summary import interp_truth

        if self.has_truth:
            return interp_truth(self.truth, t)
        if self.ekf.shape[0] >= 2:
            return interp_truth(self.ekf[:, :4], t)
        return np.full((np.size(t), 3), np.nan)


def _tracks(data) -> _Tracks:
    from .summary import fix_table

    has_truth = data.truth.shape[0] >= 2
    truth = data.truth[np.argsort(data.truth[:, 0])] if has_truth else data.truth
    t0 = data.bag_span[0] if math.isfinite(data.bag_span[0]) else 0.0
    return _Tracks(fix_table(data), truth, has_truth, data.ins, data.ekf, t0)


def write_report(data, bmap, path: str | Path, params=None, dpi: int = 100) -> Path:
    """Draw the replay report to ``path`` (PNG); returns the path.

    Parameters
    ----------
    data : :class:`bathy_fix.replay.data.ReplayData`
    bmap : BathymetryMap the replay used
    path : PNG file to write (its folder is created)
    params : the fix node's parameters of the replay
        (:mod:`bathy_fix.interfaces.params.fix_node`), for the ranges
        predicted in the Fig. 3 panel; None = the defaults
    dpi : resolution (the figure is 17 x 11.5 in)
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    from matplotlib.gridspec import GridSpec

    if params is None:
        from ..interfaces.params.fix_node import validate

        params = validate({})
    path = Path(path)
    tr = _tracks(data)
    fig = plt.figure(figsize=(17, 11.5))
    gs = GridSpec(3, 2, figure=fig, width_ratios=[1.05, 1.0], height_ratios=[1.1, 1, 1],
                  hspace=0.32, wspace=0.16, left=0.05, right=0.98, top=0.93, bottom=0.05)
    ax_map = fig.add_subplot(gs[0:2, 0])
    ax_h = fig.add_subplot(gs[0, 1])
    ax_e = fig.add_subplot(gs[1, 1], sharex=ax_h)
    ax_n = fig.add_subplot(gs[2, 1], sharex=ax_h)
    ax_p = fig.add_subplot(gs[2, 0])

    example = choose_example_ping(data.outcomes, tr.truth_at)
    _map_panel(fig, ax_map, bmap, data, tr, example)
    _error_panels(ax_h, ax_e, ax_n, tr)
    _status_strip(ax_h, data, tr)
    ax_n.set_xlabel("time since bag start (s)")
    _ping_panel(ax_p, bmap, example, params, tr)
    _title(fig, data, bmap)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------- panel 1
def _map_panel(fig, ax, bmap, data, tr: _Tracks, example) -> None:
    """Panel 1: the tracks, the ok fixes with their 2-sigma ellipses and the not-ok estimates
    on the shaded relief, with a zoom around the ``example`` ping."""
    ft = tr.ft
    tracks = [a[:, 1:3] for a in (tr.truth, tr.ins, tr.ekf) if a.shape[0]]
    tracks.append(ft["position"][:, :2])
    pts = np.vstack([a for a in tracks if a.size] or [np.zeros((1, 2))])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if pts.size == 0:
        pts = np.array([[bmap.x.mean(), bmap.y.mean()]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = max(hi[0] - lo[0], hi[1] - lo[1], 200.0)
    c = 0.5 * (lo + hi)
    half = 0.5 * span * 1.12 + 30.0
    bounds = (c[0] - half, c[1] - half, c[0] + half, c[1] + half)
    relief = shaded_relief(ax, bmap, bounds)
    if relief is not None:
        cb = fig.colorbar(relief.mappable, ax=ax, fraction=0.035, pad=0.01)
        cb.set_label("seafloor elevation (m)")
    if tr.has_truth:
        ax.plot(tr.truth[:, 1], tr.truth[:, 2], "-", color=_C["truth"], lw=1.6, label="truth")
        ax.plot(tr.truth[0, 1], tr.truth[0, 2], "o", color=_C["truth"], ms=6)
    if tr.ins.shape[0]:
        ax.plot(tr.ins[:, 1], tr.ins[:, 2], "--", color=_C["ins"], lw=1.4, label="INS")
    if tr.ekf.shape[0]:
        ax.plot(tr.ekf[:, 1], tr.ekf[:, 2], "-", color=_C["ekf"], lw=1.3, label="EKF")
    bad = [o for o in data.outcomes if o.fix is not None and not o.ok
           and np.all(np.isfinite(o.fix.position))]
    if bad:
        bp = np.array([o.fix.position for o in bad])
        ax.plot(bp[:, 0], bp[:, 1], "x", color="#dddddd", ms=3, mew=0.8,
                label=f"not ok ({len(bad)})")
    if tr.n_fix:
        ax.plot(ft["position"][:, 0], ft["position"][:, 1], ".", color=_C["fix"], ms=3.5,
                label=f"ok fixes ({tr.n_fix})")
        every = max(1, tr.n_fix // 250)
        for k in range(0, tr.n_fix, every):
            draw_ellipse(ax, ft["position"][k, :2], ft["covariance"][k, :2, :2], 2.0,
                         color=_C["fix"], lw=0.5, alpha=0.8)
    _window_marks(ax, data)
    ax.set_xlim(bounds[0], bounds[2])
    ax.set_ylim(bounds[1], bounds[3])
    ax.set_aspect("equal")
    ax.ticklabel_format(useOffset=False, style="plain")
    ax.tick_params(labelsize=8)
    ax.set_xlabel("easting (m)")
    ax.set_ylabel("northing (m)")
    ax.set_title("track on the map: truth, INS, EKF, fixes with 2$\\sigma$ CRLB ellipses",
                 fontsize=10)
    ax.legend(loc="upper left", fontsize=8, framealpha=0.85)
    if example is not None and tr.n_fix:
        _inset(ax, bmap, tr, example)


def _window_marks(ax, data, most: int = 12) -> None:
    """Window fixes: the pings of up to ``most`` of their windows (evenly chosen), placed by
    each fix (the fix plus the INS motion to every ping), joined to their fix."""
    wins = [o for o in data.outcomes if o.ok and getattr(o, "fix_kind", "") == "window"
            and o.window_track is not None]
    if not wins:
        return
    pick = wins[::max(1, len(wins) // most)]
    for i, o in enumerate(pick):
        w = o.window_track
        ax.plot(w[:, 0], w[:, 1], "-", color="#7a3db8", lw=0.8, alpha=0.8)
        ax.plot(w[:, 0], w[:, 1], "o", color="#7a3db8", ms=2.0, alpha=0.8,
                label=(f"window pings ({len(pick)} of {len(wins)} window fixes)" if i == 0
                       else None))


def _inset(ax_map, bmap, tr: _Tracks, o, half: float = 22.0) -> None:
    """Zoom of the map around the example ping: fixes and their 2-sigma ellipses visible."""
    ft = tr.ft
    c = o.fix.position[:2]
    ax = ax_map.inset_axes([0.56, 0.04, 0.42, 0.42])
    b = (c[0] - half, c[1] - half, c[0] + half, c[1] + half)
    shaded_relief(ax, bmap, b)
    for arr, style, col in ((tr.truth, "-", _C["truth"]), (tr.ekf, "-", _C["ekf"]),
                            (tr.ins, "--", _C["ins"])):
        if arr.shape[0]:
            ax.plot(arr[:, 1], arr[:, 2], style, color=col, lw=1.3)
    near = np.all(np.abs(ft["position"][:, :2] - c) < half * 1.5, axis=1)
    for k in np.flatnonzero(near)[::3]:
        draw_ellipse(ax, ft["position"][k, :2], ft["covariance"][k, :2, :2], 2.0,
                     color=_C["fix"], lw=0.8)
    ax.plot(ft["position"][near, 0], ft["position"][near, 1], ".", color=_C["fix"], ms=4)
    ax.plot(*c, "s", mfc="none", mec="w", ms=9, mew=1.5)
    ax.set_xlim(b[0], b[2])
    ax.set_ylim(b[1], b[3])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(f"zoom {2 * half:.0f} m x {2 * half:.0f} m (square: the Fig. 3 ping)",
                 fontsize=7, pad=2)
    ax_map.indicate_inset_zoom(ax, edgecolor="w", alpha=0.9)


# ----------------------------------------------------------------------------- panels 2, 3
def _error_panels(ax_h, ax_e, ax_n, tr: _Tracks) -> None:
    """Panels 2 and 3: horizontal error (log) and east / north errors with 2-sigma bands
    against time, for the INS, the EKF and the ok fixes (errors against the truth, or else
    the EKF)."""
    if tr.have_err:
        _ins_ekf_errors(ax_h, ax_e, ax_n, tr)
        if tr.n_fix:
            _fix_errors(ax_h, ax_e, ax_n, tr)
        lim = _component_limit(tr)
        for ax, name in ((ax_e, "east"), (ax_n, "north")):
            ax.set_ylim(-lim, lim)
            ax.axhline(0, color="k", lw=0.5)
            ax.set_ylabel(f"{name} error (m)")
            ax.grid(alpha=0.3)
            ax.legend(loc="upper right", fontsize=7, ncol=4, framealpha=0.85)
        ax_e.set_title(f"east / north error vs {tr.ref_label}, $\\pm2\\sigma$ bands "
                       f"(axis clipped to $\\pm${lim:.0f} m)", fontsize=10)
    ax_h.set_ylabel("horizontal error (m)")
    ax_h.set_title(f"horizontal error vs {tr.ref_label}; ping status below", fontsize=10)
    ax_h.grid(alpha=0.3, which="both")
    if ax_h.get_legend_handles_labels()[0]:
        ax_h.legend(loc="upper right", fontsize=7, ncol=2, framealpha=0.85)


def _ins_ekf_errors(ax_h, ax_e, ax_n, tr: _Tracks) -> None:
    """The INS's and the EKF's errors against the truth (none without truth)."""
    ins, ekf, rel = tr.ins, tr.ekf, tr.rel
    if ins.shape[0] and tr.has_truth:
        e = ins[:, 1:4] - tr.ref_at(ins[:, 0])
        ax_h.semilogy(rel(ins[:, 0]), np.hypot(e[:, 0], e[:, 1]), "--", color=_C["ins"],
                      lw=1.3, label="INS")
        ax_e.plot(rel(ins[:, 0]), e[:, 0], "--", color=_C["ins"], lw=1.0, label="INS")
        ax_n.plot(rel(ins[:, 0]), e[:, 1], "--", color=_C["ins"], lw=1.0, label="INS")
    if ekf.shape[0] and tr.has_truth:
        e = ekf[:, 1:4] - tr.ref_at(ekf[:, 0])
        P = ekf[:, 4:].reshape(-1, 3, 3)
        ax_h.semilogy(rel(ekf[:, 0]), np.hypot(e[:, 0], e[:, 1]), "-", color=_C["ekf"],
                      lw=1.2, label="EKF")
        for ax, i in ((ax_e, 0), (ax_n, 1)):
            s2 = 2 * np.sqrt(np.maximum(P[:, i, i], 0))
            ax.fill_between(rel(ekf[:, 0]), -s2, s2, color=_C["ekf"], alpha=0.18, lw=0,
                            label="EKF $\\pm2\\sigma$")
            ax.plot(rel(ekf[:, 0]), e[:, i], "-", color=_C["ekf"], lw=1.0, label="EKF")


def _fix_errors(ax_h, ax_e, ax_n, tr: _Tracks) -> None:
    """The ok fixes' errors, with their CRLB 2-sigma (major axis; per axis as error bars)."""
    ft = tr.ft
    e = ft["position"] - tr.ref_at(ft["t"])
    C = ft["covariance"]
    sig_max = np.sqrt(np.maximum(np.linalg.eigvalsh(C[:, :2, :2])[:, -1], 0))
    eh = np.hypot(e[:, 0], e[:, 1])
    ax_h.semilogy(tr.rel(ft["t"]), np.maximum(eh, 1e-3), ".", color=_C["fix"], ms=3,
                  label="ok fixes")
    ax_h.semilogy(tr.rel(ft["t"]), 2 * sig_max, "-", color=_C["fix"], lw=0.6, alpha=0.6,
                  label="fix CRLB 2$\\sigma$ (major axis)")
    for ax, i in ((ax_e, 0), (ax_n, 1)):
        s2 = 2 * np.sqrt(np.maximum(C[:, i, i], 0))
        ax.errorbar(tr.rel(ft["t"]), e[:, i], yerr=s2, fmt=".", color=_C["fix"], ms=3,
                    elinewidth=0.5, alpha=0.7, label="fixes $\\pm2\\sigma$")


def _component_limit(tr: _Tracks) -> float:
    """Half-range (m) of the east / north panels: the fixes' and the EKF's errors (97th
    percentile, times 1.8), not the INS offset; between 2 and 60 m."""
    ft, ekf = tr.ft, tr.ekf
    comp = []
    if tr.n_fix:
        comp.append(np.abs(ft["position"][:, :2] - tr.ref_at(ft["t"])[:, :2]).ravel())
    if ekf.shape[0] and tr.has_truth:
        comp.append(np.abs(ekf[:, 1:3] - tr.ref_at(ekf[:, 0])[:, :2]).ravel())
    comp_all = np.concatenate(comp) if comp else np.zeros(0)
    comp_all = comp_all[np.isfinite(comp_all)]
    lim = float(np.percentile(comp_all, 97)) * 1.8 if comp_all.size else 5.0
    return min(max(lim, 2.0), 60.0)


def _status_strip(ax_h, data, tr: _Tracks) -> None:
    """A strip of every ping's status under the horizontal errors, with its own legend."""
    import matplotlib.pyplot as plt

    if not data.outcomes:
        return
    lo_y = ax_h.get_ylim()[0] if tr.have_err else 0.01
    ax_h.set_ylim(bottom=lo_y * 0.25)
    st = np.array([o.status for o in data.outcomes])
    ts = tr.rel(np.array([o.stamp for o in data.outcomes], dtype=float))
    for name in dict.fromkeys(st):
        sel = st == name
        ax_h.plot(ts[sel], np.full(np.count_nonzero(sel), lo_y * 0.45), "|",
                  color=STATUS_COLORS.get(name, "#444444"), ms=7, mew=1.2)
    handles = [plt.Line2D([], [], color=STATUS_COLORS.get(n, "#444"), marker="|", ls="",
                          ms=8, mew=2, label=f"{n} {int(np.count_nonzero(st == n))}")
               for n in dict.fromkeys(st)]
    leg = ax_h.get_legend()
    ax_h.legend(handles=handles, loc="lower left", fontsize=7, ncol=len(handles),
                framealpha=0.85, title="ping status", title_fontsize=7)
    if leg is not None:
        ax_h.add_artist(leg)


# ----------------------------------------------------------------------------- panel 4
def _ping_panel(ax, bmap, o, params, tr: _Tracks) -> None:
    """Panel 4: the ping ``o`` as Sarma 2007's Fig. 3 (measured ranges per beam and the
    ranges predicted at the INS prior, the fix and the truth)."""
    if o is None:
        ax.text(0.5, 0.5, "no ping reached the estimator", ha="center", va="center",
                transform=ax.transAxes)
        ax.set_axis_off()
        return
    beams = np.arange(1, o.ranges.size + 1)
    ax.plot(beams, o.ranges, "*", color="#222222", ms=7, label="measured")
    prior = _ranges_at(bmap, o, params, o.prior_position)
    if prior is not None:
        ax.plot(beams, prior, "--", color=_C["ins"], lw=1.4, label="predicted at INS")
    ax.plot(beams, o.predicted_ranges, "-", color=_C["fix"], lw=1.6,
            label="predicted at fix (MLE)")
    truth = tr.truth_at(o.stamp)
    known = truth is not None and np.all(np.isfinite(truth))
    if known:
        at_t = _ranges_at(bmap, o, params, truth)
        if at_t is not None:
            ax.plot(beams, at_t, ":", color=_C["truth"], lw=1.2, label="at truth")
    d_prior = (np.hypot(*(o.prior_position[:2] - o.fix.position[:2]))
               if o.prior_position is not None else float("nan"))
    err = f", fix error {np.hypot(*(o.fix.position[:2] - truth[:2])):.2f} m" if known else ""
    ax.set_title(f"one ping as Sarma 2007's Fig. 3: t = {o.stamp - tr.t0:.1f} s, {o.status}, "
                 f"INS {d_prior:.1f} m from the fix{err}", fontsize=10)
    ax.set_xlabel("beam number (scan order)")
    ax.set_ylabel("range (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")


# ----------------------------------------------------------------------------- title
def _title(fig, data, bmap) -> None:
    """The figure's title: the summary's headline figures."""
    from .summary import summarize

    s = summarize(data, bmap)
    bits = [f"{s['pings']['total']} pings, {s['pings']['ok']} ok fixes"]
    fx = s["fixes"]
    if fx.get("horizontal_error_m", {}).get("median") is not None:
        bits.append(f"fix horizontal error median {fx['horizontal_error_m']['median']:.2f} m "
                    f"(CRLB $\\sigma_h$ median {fx['crlb_sigma_h_m']['median']:.2f} m)")
    ek = s.get("ekf", {})
    if ek.get("horizontal_error_m", {}).get("rmse") is not None:
        bits.append(f"EKF RMSE {ek['horizontal_error_m']['rmse']:.2f} m, final "
                    f"{ek['horizontal_error_m']['final']:.2f} m")
    ins_s = s.get("ins", {})
    if ins_s.get("horizontal_error_m", {}).get("final") is not None:
        bits.append(f"INS final {ins_s['horizontal_error_m']['final']:.1f} m")
    fig.suptitle(f"bathy_fix replay of {Path(data.bag_path).name}: " + "; ".join(bits),
                 fontsize=12, y=0.995)
    fig.text(0.5, 0.968, _parameters_line(s["parameters"]), ha="center", va="top",
             fontsize=8, color="0.3")


def _parameters_line(p: dict, width: int = 230) -> str:
    """The report's parameter line: the files (names; summary.json has the paths), and the
    values changed from the defaults."""
    files = list(dict.fromkeys(Path(f).name for f in
                               p["files"]["fix_node"] + p["files"]["ekf_node"]))
    changed = [f"{k}={v}" for node in ("fix_node", "ekf_node")
               for k, v in (p["changed"].get(node) or {}).items()]
    text = ("parameters: " + (", ".join(files) if files else "defaults") + "; changed from "
            "the defaults: " + (", ".join(changed) if changed else "none"))
    return text if len(text) <= width else text[:width - 3] + "..."


def choose_example_ping(outcomes, truth_at=None):
    """The ping to show as Fig. 3: among the ok fixes with most beams and the tighter half of
    the CRLBs that agree with the truth (within 1 sigma), the one whose INS prior was farthest
    from the fix (so that the two predictions differ visibly)."""
    def usable(o):
        return (o.fix is not None and o.predicted_ranges is not None and o.ranges is not None
                and o.angles is not None)

    cands = [o for o in outcomes if o.ok and usable(o)] or [o for o in outcomes if usable(o)]
    if not cands:
        return None
    nmax = max(o.n_valid for o in cands)
    pool = [o for o in cands if o.n_valid >= 0.8 * nmax] or cands

    def sig(o):
        return math.sqrt(max(np.linalg.eigvalsh(o.fix.covariance[:2, :2])[-1], 0.0))

    cut = float(np.median([sig(o) for o in pool]))
    pool = [o for o in pool if sig(o) <= cut] or pool
    if truth_at is not None:
        good = []
        for o in pool:
            tr = truth_at(o.stamp)
            if tr is not None and np.all(np.isfinite(tr)):
                if np.hypot(*(o.fix.position[:2] - tr[:2])) < max(sig(o), 0.5):
                    good.append(o)
        pool = good or pool

    def spread(o):
        if o.prior_position is None:
            return 0.0
        return float(np.hypot(*(o.prior_position[:2] - o.fix.position[:2])))

    return max(pool, key=spread)


def _ranges_at(bmap, o, params, position) -> np.ndarray | None:
    """Ranges of ping ``o``'s sonar beams cast from ``position`` (as the pipeline builds them)."""
    from ..core import frames

    if position is None or o.attitude is None or o.angles is None:
        return None
    pc = params.pipeline_config()
    if pc.sonar_geometry == "cone":
        beams = frames.cone_beams(-math.radians(pc.sonar_depression_deg), -np.asarray(o.angles))
    else:
        beams = frames.plane_beams(np.asarray(o.angles))
    off, d = frames.beams_to_map(beams, pc.sonar_mount_xyz,
                                 frames.rotation_rpy_deg(pc.sonar_mount_rpy_deg),
                                 o.attitude, o.eta)
    p = np.asarray(position, dtype=float)
    return bmap.raycast(p[None, :] + off, d, max_range=pc.fix.max_range).t

