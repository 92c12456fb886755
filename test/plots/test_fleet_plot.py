"""fleet.png: bags with and without ground truth, a failed bag, an empty batch."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

from bathy_fix.plots.fleet import MAX_LABELLED, _statuses, plot_fleet  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"


def _row(name, outcome="ok", error="", **kw):
    row = {"name": name, "outcome": outcome, "error": error, "status_ok": None,
           "status_ambiguous": None, "status_weird": None, "fix_h_median_m": None,
           "fix_h_p90_m": None, "ekf_h_median_m": None, "ekf_h_p90_m": None}
    row.update(kw)
    return row


def test_rows_of_every_kind_draw(tmp_path):
    rows = [_row("a", status_ok=40, status_ambiguous=2, fix_h_median_m=0.6, fix_h_p90_m=1.2,
                 ekf_h_median_m=0.3, ekf_h_p90_m=0.5),
            _row("no truth", status_ok=10, status_weird=1),
            _row("bad", "failed", "BagError: x is not a rosbag2 " + "y" * 200),
            _row("p90 below median", status_ok=5, fix_h_median_m=0.5, fix_h_p90_m=0.4)]
    assert _statuses(rows) == ["ok", "ambiguous", "weird"]  # known colours first
    path = plot_fleet(rows, tmp_path / "fleet.png", title="4 bags")
    assert path.read_bytes()[:8] == PNG
    assert [p.name for p in tmp_path.iterdir()] == ["fleet.png"]  # no temporary left


def test_no_ground_truth_no_p90_and_no_rows(tmp_path):
    plot_fleet([_row("x", status_ok=3)], tmp_path / "a.png")
    plot_fleet([_row("y", status_ok=3, fix_h_median_m=0.5)], tmp_path / "b.png")
    plot_fleet([], tmp_path / "c.png")
    for name in "abc":
        assert (tmp_path / f"{name}.png").read_bytes()[:8] == PNG


def test_a_large_batch_keeps_the_figure_height(tmp_path):
    from PIL import Image

    few = [_row(f"b{i}", status_ok=9, fix_h_median_m=0.5, fix_h_p90_m=0.9)
           for i in range(MAX_LABELLED)]
    many = few * 2 + [_row("bad", "failed", "BagError: no")]
    plot_fleet(few, tmp_path / "few.png", dpi=30)
    plot_fleet(many, tmp_path / "many.png", dpi=30)
    with Image.open(tmp_path / "few.png") as a, Image.open(tmp_path / "many.png") as b:
        assert a.size == b.size
