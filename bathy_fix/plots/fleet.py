"""``fleet.png`` of a batch replay: every bag's pings by status and its fix and EKF errors.

One row a bag, top to bottom in the fleet table's order.  Left: the bag's pings as a
stacked bar by status (``ok`` green; the refusals in other colours); a bag that failed
is marked with a red cross and its error (the bag's path shortened to its name).  Right: the
horizontal error of the ok fixes and of the EKF outputs against the bag's ground truth,
median (marker) to 90th percentile (line), on a log scale; bags without ground truth are
left blank there.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

__all__ = ["MAX_LABELLED", "STATUS_COLOURS", "plot_fleet"]

#: Bags a figure names one by one (each with its row's height, and a failed one's error);
#: a larger batch keeps the figure's height and names every k-th bag (the table has all).
MAX_LABELLED = 120

#: Colour of a ping status in the stacked bars (others: grey).
STATUS_COLOURS = {"ok": "#2ca02c", "ambiguous": "#ff7f0e", "unobservable": "#9467bd",
                  "bad_fit": "#d62728", "not_converged": "#8c564b",
                  "too_few_beams": "#e377c2", "off_map": "#7f7f7f", "skipped": "#bcbd22",
                  "rejected": "#17becf"}


def _statuses(rows: Sequence[dict]) -> list[str]:
    """The ``status_<s>`` columns that any row counts, in column order."""
    names: list[str] = []
    for r in rows:
        for k, v in r.items():
            if k.startswith("status_") and v and k[7:] not in names:
                names.append(k[7:])
    order = list(STATUS_COLOURS)
    return sorted(names, key=lambda s: order.index(s) if s in order else len(order))


def _short(text: str, n: int = 70) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= n else text[:n - 1] + "…"


def _bars(ax, rows: Sequence[dict], texts: bool) -> None:
    """The stacked bars of pings by status; a red cross (and, with ``texts``, the error) for
    a bag that failed."""
    statuses = _statuses(rows)
    left = [0.0] * len(rows)
    for st in statuses:
        counts = [float(r.get(f"status_{st}") or 0) for r in rows]
        ax.barh(range(len(rows)), counts, left=left, height=0.7, label=st,
                color=STATUS_COLOURS.get(st, "0.6"))
        left = [a + b for a, b in zip(left, counts)]
    bad = [i for i, r in enumerate(rows) if r.get("outcome") != "ok"]
    if bad:
        ax.plot([0.0] * len(bad), bad, "x", color="#b00000", ms=6, mew=1.5,
                transform=ax.get_yaxis_transform(), clip_on=False)
    for i in bad if texts else ():
        r = rows[i]
        error = str(r.get("error") or "").replace(str(r.get("bag") or "\0"), str(r["name"]))
        ax.text(0.02, i, _short(f"{r['outcome']}: {error}"), color="#b00000",
                va="center", ha="left", fontsize=7, transform=ax.get_yaxis_transform())
    ax.set_xlabel("pings")
    if statuses:
        ax.legend(loc="lower right", fontsize=7, ncol=min(3, len(statuses)), framealpha=0.8)


def _errors(ax, rows: Sequence[dict]) -> bool:
    """Fix and EKF horizontal error per bag (median to p90); True when any was drawn."""
    drawn = False
    for key, colour, marker, dy, label in (("fix", "#1f77b4", "o", -0.15, "fix"),
                                          ("ekf", "#d62728", "s", 0.15, "EKF")):
        ys, med, seg = [], [], ([], [], [])
        for i, r in enumerate(rows):
            m, p90 = r.get(f"{key}_h_median_m"), r.get(f"{key}_h_p90_m")
            if m is None or not math.isfinite(m) or m <= 0:
                continue
            ys.append(i + dy)
            med.append(m)
            if p90 is not None and math.isfinite(p90) and p90 > m:
                for part, v in zip(seg, (i + dy, m, p90)):
                    part.append(v)
        if ys:
            ax.hlines(*seg, color=colour, lw=1.5)
            ax.plot(med, ys, marker, color=colour, ms=5, ls="none",
                    label=f"{label} horizontal error (median to p90)")
            drawn = True
    if drawn:
        from matplotlib.ticker import FuncFormatter

        ax.set_xscale("log")
        plain = FuncFormatter(lambda v, _: f"{v:g}")
        ax.xaxis.set_major_formatter(plain)
        ax.xaxis.set_minor_formatter(plain)
        ax.tick_params(axis="x", which="minor", labelsize=7)
        ax.legend(loc="lower right", fontsize=7, framealpha=0.8)
    else:
        ax.text(0.5, 0.5, "no ground truth in these bags", ha="center", va="center",
                transform=ax.transAxes, fontsize=9, color="0.4")
    ax.set_xlabel("horizontal error against the ground truth (m, log scale)")
    ax.grid(True, axis="x", which="both", alpha=0.3)
    return drawn


def plot_fleet(rows: Sequence[dict], path: str | os.PathLike, *, title: str = "",
               dpi: int = 110) -> Path:
    """Draw the fleet figure (module docstring) of fleet-table rows to ``path`` (PNG).

    Parameters
    ----------
    rows : fleet rows (:data:`bathy_fix.replay.fleet.FLEET_COLUMNS` keys; ``name``,
        ``outcome``, ``error``, ``status_<s>`` counts, ``fix_h_median_m`` / ``_p90_m`` and
        ``ekf_h_median_m`` / ``_p90_m`` in m, None where unknown)
    path : the PNG to write
    title : the figure's title

    Returns
    -------
    Path of the PNG.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(1, len(rows))
    every = math.ceil(n / MAX_LABELLED)  # beyond MAX_LABELLED bags, every k-th is named
    fig, (a, b) = plt.subplots(1, 2, sharey=True,
                               figsize=(12.0, 1.6 + 0.32 * min(n, MAX_LABELLED)),
                               constrained_layout=True)
    try:
        _bars(a, rows, texts=every == 1)
        _errors(b, rows)
        a.set_yticks(range(0, len(rows), every),
                     [_short(r["name"], 32) for r in rows[::every]], fontsize=8)
        a.set_ylim(max(len(rows), 1) - 0.5, -0.5)
        a.set_title("pings by status", fontsize=10)
        b.set_title("fixes and EKF against the ground truth", fontsize=10)
        if title:
            fig.suptitle(title, fontsize=11)
        path = Path(path)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
        fig.savefig(tmp, dpi=dpi)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
    return path
