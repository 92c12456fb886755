"""Figures of ``bathy_fix infomap``: a fix-ability map, and a route's predicted bound.

Both sit on the map's grey shaded relief (:func:`bathy_fix.plots.relief.shaded_relief`) with
depth contours, and colour the predicted horizontal 1-sigma on a log scale (green: a tight
fix, red: a loose one, up to ``vmax``).
"""

from __future__ import annotations

import math
import os

from .relief import depth_contours, shaded_relief

__all__ = ["plot_infomap", "plot_route"]


def _relief(ax, bmap):
    """The grey shaded relief and depth contours of the whole map on ``ax`` (map axes, equal
    aspect, plain metre labels); returns the map's extent (xmin, xmax, ymin, ymax)."""
    relief = shaded_relief(ax, bmap, colormap=None, vert_exag=3.0, altdeg=45.0, max_px=1600)
    if relief is not None:
        depth_contours(ax, relief)
    ax.set_aspect("equal")
    ax.set_xlabel("easting (m)")
    ax.set_ylabel("northing (m)")
    ax.ticklabel_format(useOffset=False, style="plain")
    if relief is not None:
        return relief.extent
    dx, dy = bmap.spacing
    return bmap.x[0] - dx / 2, bmap.x[-1] + dx / 2, bmap.y[0] - dy / 2, bmap.y[-1] + dy / 2


def _log_norm(values, vmax: float):
    import numpy as np
    from matplotlib.colors import LogNorm

    v = values[np.isfinite(values)]
    lo = float(np.min(v)) if v.size else 0.1
    lo = 10 ** math.floor(math.log10(max(lo, 1e-3)))
    return LogNorm(vmin=min(lo, vmax / 10), vmax=vmax)


def _log_ticks(cb, norm) -> None:
    """1-2-5 ticks with plain labels on a log colour bar."""
    lo, hi = norm.vmin, norm.vmax
    ticks = [m * 10.0**e for e in range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1)
             for m in (1, 2, 5) if lo * (1 - 1e-9) <= m * 10.0**e <= hi * (1 + 1e-9)]
    cb.set_ticks(ticks)
    cb.set_ticklabels([f"{t:g}" for t in ticks])
    cb.minorticks_off()


def plot_infomap(bmap, im, path: str | os.PathLike, *, worth_sigma: float = 3.0,
                 vmax: float = 10.0, title: str = "") -> None:
    """PNG of an InfoMap: horizontal 1-sigma (log colours) over shaded relief.

    One panel for a single heading; worst and mean over headings for several.  Hatched:
    on the map but unobservable.  White contour: ``worth_sigma``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Patch

    panels = [("sigma_h", "predicted horizontal 1-sigma")]
    if im.headings.size > 1:
        panels = [("sigma_h", "worst heading: horizontal 1-sigma"),
                  ("sigma_h_mean", "mean over headings: horizontal 1-sigma")]
    w = bmap.x[-1] - bmap.x[0]
    h = bmap.y[-1] - bmap.y[0]
    pw = 7.0
    ph = max(3.0, min(pw * h / max(w, 1e-9), 12.0)) + 0.8
    fig, axes = plt.subplots(1, len(panels), figsize=(pw * len(panels) + 1.2, ph),
                             squeeze=False, constrained_layout=True)
    norm = _log_norm(np.concatenate([im.band(n).ravel() for n, _ in panels]), vmax)
    X, Y = np.meshgrid(im.x, im.y)
    on_map = np.isfinite(bmap.elevation(X, Y))
    sx = (im.x[1] - im.x[0]) / 2
    sy = (im.y[1] - im.y[0]) / 2
    ext = (im.x[0] - sx, im.x[-1] + sx, im.y[0] - sy, im.y[-1] + sy)
    cmap = matplotlib.colormaps["RdYlGn_r"].with_extremes(bad=(0.0, 0.0, 0.0, 0.0))
    art = None
    for ax, (name, label) in zip(axes[0], panels):
        extent = _relief(ax, bmap)
        band = im.band(name)
        art = ax.imshow(np.ma.masked_invalid(band), cmap=cmap, norm=norm, origin="lower",
                        extent=ext, alpha=0.72, interpolation="nearest")
        unobs = on_map & ~np.isfinite(band)
        if unobs.any() and im.x.size > 1 and im.y.size > 1:
            ax.contourf(X, Y, unobs.astype(float), levels=[0.5, 1.5], colors="none",
                        hatches=["////"])
        if np.isfinite(band).any() and np.nanmin(band) < worth_sigma < np.nanmax(band):
            ax.contour(X, Y, np.nan_to_num(band, nan=np.inf), levels=[worth_sigma],
                       colors="white", linewidths=1.1)
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.set_title(label, fontsize=10)
        ax.legend(handles=[Patch(facecolor="none", edgecolor="k", hatch="////",
                                 label="unobservable"),
                           Patch(facecolor="none", edgecolor="white",
                                 label=f"{worth_sigma:g} m contour")],
                  loc="lower right", fontsize=7, framealpha=0.7, facecolor="0.6")
    cb = fig.colorbar(art, ax=axes[0].tolist(), shrink=0.9)
    _log_ticks(cb, norm)
    cb.set_label("predicted horizontal 1-sigma sqrt(Cxx+Cyy) (m, log scale)")
    if title:
        fig.suptitle(title, fontsize=11)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_route(bmap, rb, waypoints, path: str | os.PathLike, *, vmax: float = 10.0,
               title: str = "") -> None:
    """PNG of a RouteBounds: the bound along track (top) and the route on the map (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.collections import LineCollection

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 11), constrained_layout=True,
                                 gridspec_kw={"height_ratios": [1, 2]})
    d = rb.distance
    top = max(vmax, float(np.nanmax(rb.sigma_h)) if np.isfinite(rb.sigma_h).any() else vmax)
    for lo, hi, colour, label in _runs(d, rb.worth_fixing, "tab:green", "worth fixing") + \
            _runs(d, ~np.isfinite(rb.sigma_h), "0.6", "unobservable"):
        a1.axvspan(lo, hi, color=colour, alpha=0.18, lw=0, label=label)
    a1.semilogy(d, rb.sigma_h, color="k", lw=1.2, label="horizontal 1-sigma")
    a1.semilogy(d, rb.cep90, color="tab:blue", lw=0.9, ls="--", label="CEP90")
    a1.semilogy(d, rb.semi_minor, color="tab:purple", lw=0.7, ls=":",
                label="ellipse semi-minor")
    a1.axhline(rb.worth_sigma, color="tab:green", lw=1.0,
               label=f"worth-fixing threshold {rb.worth_sigma:g} m")
    v = np.concatenate([rb.sigma_h, rb.semi_minor])
    v = v[np.isfinite(v)]
    a1.set_ylim(max(min(float(v.min()) * 0.7, rb.worth_sigma / 3), 1e-3) if v.size else 0.1,
                top * 1.5)
    a1.set_xlim(d[0], d[-1] if d[-1] > d[0] else d[0] + 1)
    a1.set_xlabel("along-track distance (m)")
    a1.set_ylabel("predicted bound (m)")
    handles, labels = a1.get_legend_handles_labels()
    seen = {}
    for hnd, lab in zip(handles, labels):
        seen.setdefault(lab, hnd)
    a1.legend(seen.values(), seen.keys(), fontsize=7, loc="upper right", ncol=2)
    a1.grid(True, which="both", alpha=0.3)
    if title:
        a1.set_title(title, fontsize=10)

    _relief(a2, bmap)
    pts = np.column_stack([rb.x, rb.y])
    segs = np.stack([pts[:-1], pts[1:]], axis=1)
    val = 0.5 * (rb.sigma_h[:-1] + rb.sigma_h[1:])
    norm = _log_norm(rb.sigma_h, vmax)
    cmap = matplotlib.colormaps["RdYlGn_r"]
    good = np.isfinite(val)
    if (~good).any():
        a2.add_collection(LineCollection(segs[~good], colors="0.35", linewidths=2.0,
                                         linestyles="dashed", label="unobservable"))
    lc = LineCollection(segs[good], cmap=cmap, norm=norm, linewidths=3.0)
    lc.set_array(val[good])
    a2.add_collection(lc)
    wp = np.asarray(waypoints)
    a2.plot(wp[:, 0], wp[:, 1], "o", ms=5, mfc="white", mec="k")
    for i, (x, y) in enumerate(wp):
        a2.annotate(str(i), (x, y), xytext=(4, 4), textcoords="offset points", fontsize=8)
    pad = 0.15 * max(np.ptp(wp[:, 0]), np.ptp(wp[:, 1]), 100.0)
    a2.set_xlim(max(wp[:, 0].min() - pad, bmap.x[0]), min(wp[:, 0].max() + pad, bmap.x[-1]))
    a2.set_ylim(max(wp[:, 1].min() - pad, bmap.y[0]), min(wp[:, 1].max() + pad, bmap.y[-1]))
    cb = fig.colorbar(lc, ax=a2, shrink=0.8)
    _log_ticks(cb, norm)
    cb.set_label("predicted horizontal 1-sigma (m, log scale)")
    a2.set_title("route (dashed grey: unobservable)", fontsize=10)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _runs(d, mask, colour, label):
    """(start, end, colour, label) of the contiguous True runs of ``mask`` along ``d``."""
    import numpy as np

    out = []
    m = np.asarray(mask, bool)
    if not m.any():
        return out
    edges = np.flatnonzero(np.diff(np.concatenate([[0], m.astype(int), [0]])))
    for s, e in zip(edges[::2], edges[1::2]):
        lo = d[s] - (0.5 * (d[s] - d[s - 1]) if s > 0 else 0.0)
        hi = d[e - 1] + (0.5 * (d[e] - d[e - 1]) if e < d.size else 0.0)
        out.append((lo, hi, colour, label))
    return out
