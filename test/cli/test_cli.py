"""Tests of the ``bathy_fix`` command line's table and parser, and of ``raycast-demo``."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from bathy_fix import cli

REPO = Path(__file__).resolve().parents[2]


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def test_the_table_is_the_parser():
    subs = _subcommands(cli.build_parser())
    assert list(subs) == [c.name for c in cli.COMMANDS] == [
        "raycast-demo", "infomap", "simulate", "replay"]
    for c in cli.COMMANDS:
        assert subs[c.name].get_default("_handler") is c.handler and c.help
        assert subs[c.name].description == c.help


def test_no_command_prints_help_and_fails(capsys):
    assert cli.main([]) == 2
    assert "raycast-demo" in capsys.readouterr().err


def test_domain_errors_are_one_line_and_exit_2(capsys):
    assert cli.main(["raycast-demo", "--altitude", "-1"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == "bathy_fix raycast-demo: error: --altitude must be positive, got -1.0"


def test_raycast_demo_casts_the_papers_cone(capsys):
    """Its ranges are those of beams built by hand: azimuth b (to starboard) at 15 deg
    depression from a vehicle heading east, (cos d cos b, -cos d sin b, -sin d) in the map."""
    from bathy_fix.core.bathymetry import BathymetryMap

    assert cli.main(["raycast-demo", "--altitude", "25"]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = np.array([[float(v) for v in line.split()] for line in out[2:-1]])
    assert rows.shape == (48, 5) and out[-1] == "48/48 beams hit the seafloor"
    az = np.radians(np.arange(48) * 2.5 - 58.75)
    np.testing.assert_allclose(np.radians(rows[:, 0]), az, atol=1e-4)
    d = np.radians(15.0)
    dirs = np.column_stack([np.cos(d) * np.cos(az), -np.cos(d) * np.sin(az),
                            np.full(48, -np.sin(d))])
    x = np.arange(0.0, 505.0, 5.0)
    xx, yy = np.meshgrid(x, x)
    m = BathymetryMap.from_grid(x, x, -100.0 + 0.05 * xx + 4.0 * np.sin(xx / 40.0)
                                * np.cos(yy / 55.0))
    p = np.array([250.0, 250.0, float(m.elevation(250.0, 250.0)) + 25.0])
    t = m.raycast(np.repeat(p[None], 48, axis=0), dirs).t
    np.testing.assert_allclose(rows[:, 1], t, atol=0.005)


def test_the_parser_loads_no_library():
    """The handlers import the library when they run: ``bathy_fix --help`` loads none of it
    (nor numpy), in a fresh interpreter."""
    code = ("import json, sys\n"
            "from bathy_fix.cli import build_parser\n"
            "build_parser().format_help()\n"
            "print(json.dumps(sorted(sys.modules)))\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    loaded = json.loads(proc.stdout.strip().splitlines()[-1])
    heavy = [m for m in loaded if m.split(".")[0] in ("numpy", "scipy", "matplotlib", "rclpy",
                                                       "rosbags", "rasterio", "numba")]
    ours = {m for m in loaded if m.startswith("bathy_fix")}
    assert not heavy, heavy
    assert ours == {"bathy_fix", "bathy_fix.cli", "bathy_fix.core", "bathy_fix.core.sensors"} | {
        f"bathy_fix.cli.{c}" for c in ("infomap", "raycast_demo", "replay", "simulate")}
