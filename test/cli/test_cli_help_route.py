"""The command line's help says what it does, and a route out of the water is warned about
(issue 22, items 5 and 13)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from bathy_fix import cli
from bathy_fix.cli import infomap

REPO = Path(__file__).resolve().parents[2]
MAP = REPO / "maps" / "demo_bay.tif"


def test_bathy_fix_help_lists_exactly_the_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    names = [c.name for c in cli.COMMANDS]
    listed = re.findall(r"^    (\S+)", out, flags=re.M)  # argparse's subcommand rows
    assert listed == names
    # the description names no command that does not exist (it said 'demo')
    desc = out.split("\n\n")[1]
    words = set(re.findall(r"[a-z][a-z-]+", desc.split(":", 1)[1]))
    assert words == set(names), desc


def _help_of(command: str, capsys) -> str:
    with pytest.raises(SystemExit):
        cli.main([command, "--help"])
    return " ".join(capsys.readouterr().out.split())  # argparse's wrapping undone


@pytest.mark.parametrize("command", [c.name for c in cli.COMMANDS])
def test_help_states_the_real_defaults(command, capsys):
    """A default a help text states is the one argparse uses (``infomap --help`` said 10)."""
    text = _help_of(command, capsys)
    args = {c.name: c.arguments for c in cli.COMMANDS}[command]
    for flags, kw in args:
        d = kw.get("default")
        if d is None or isinstance(d, bool) or kw.get("action"):
            continue
        shown = f"{d:g}" if isinstance(d, float) else str(d)
        assert re.search(rf"{flags[-1]}\s+\S+\s.*?{re.escape(shown)}\b", text), (flags, d)


def test_max_sigma_default_is_the_parameters(capsys):
    from bathy_fix.core.estimator import FixConfig
    from bathy_fix.interfaces.params import fix_node as fp

    assert infomap.DEFAULT_MAX_SIGMA == FixConfig().max_horizontal_sigma
    assert infomap.DEFAULT_MAX_SIGMA == fp.defaults()["max_horizontal_sigma"]
    assert infomap.sensor_for(fp.validate({})).max_horizontal_sigma == infomap.DEFAULT_MAX_SIGMA
    assert f"({infomap.DEFAULT_MAX_SIGMA:g} m with the built-in parameters)" in _help_of(
        "infomap", capsys)


def _route(tmp_path, rows: list[tuple[float, float]], name: str) -> Path:
    f = tmp_path / f"{name}.csv"
    f.write_text("x,y\n" + "".join(f"{x},{y}\n" for x, y in rows))
    return f


def test_a_route_above_the_datum_is_warned_about(tmp_path, capsys):
    # the demo map's western shelf is ~11.5 m deep: 20 m above the seafloor is out of the water
    shelf = _route(tmp_path, [(298600.0, 4597000.0), (298700.0, 4597000.0)], "shelf")
    assert cli.main(["infomap", str(MAP), "--route", str(shelf), "--altitude", "20",
                     "--quiet", "--out", str(tmp_path / "shelf")]) == 0
    err = capsys.readouterr().err
    assert "warning: the route puts the vehicle above the vertical datum" in err
    stats = json.loads((tmp_path / "shelf" / "route.json").read_text())
    assert stats["samples_above_datum"] == stats["samples"] > 0
    assert stats["warning"].startswith("the route puts the vehicle above")

    deep = _route(tmp_path, [(300540.0, 4597600.0), (300540.0, 4597700.0)], "deep")
    assert cli.main(["infomap", str(MAP), "--route", str(deep), "--altitude", "8",
                     "--quiet", "--out", str(tmp_path / "deep")]) == 0
    assert "warning" not in capsys.readouterr().err
    stats = json.loads((tmp_path / "deep" / "route.json").read_text())
    assert stats["samples_above_datum"] == 0 and stats["warning"] is None
