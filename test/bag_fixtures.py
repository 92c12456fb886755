"""Fixtures of the bag and replay tests: the demo map, a short simulated mission, its bags.

Imported by ``test/bag/conftest.py`` and ``test/replay/conftest.py`` (test/ is on sys.path,
as for ``ros_helpers``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from bathy_fix.bag.writer import write_simulation
from bathy_fix.core import sim
from bathy_fix.core.bathymetry import BathymetryMap

ROOT = Path(__file__).resolve().parents[1]

__all__ = ["checked_summary", "demo_map", "short_sim", "sim_bags"]


@pytest.fixture(scope="session")
def demo_map() -> BathymetryMap:
    return BathymetryMap.from_file(ROOT / "maps" / "demo_bay.tif")


@pytest.fixture(scope="session")
def short_sim(demo_map) -> sim.Simulation:
    """25 s over the rough shelf of the demo map (good fixes), INS 15 m off, 2 Hz pings."""
    path = sim.straight_run((300480.0, 4597600.0), (300700.0, 4597600.0))
    return sim.simulate(demo_map, sim.SimConfig(path=path, duration=25.0), seed=4)


@pytest.fixture(scope="session")
def sim_bags(short_sim, tmp_path_factory) -> dict[str, Path]:
    """The short mission written as MCAP and as sqlite3."""
    root = tmp_path_factory.mktemp("bags")
    out = {}
    for storage in ("mcap", "sqlite3"):
        out[storage] = root / f"short_{storage}"
        write_simulation(short_sim, out[storage], storage=storage)
    return out


@pytest.fixture(scope="session")
def checked_summary():
    """``f(out_dir) -> summary dict`` after the checks every replay of ``short_sim`` passes:
    all 50 pings accounted for, at least 70 % ok, median horizontal fix error under 1.5 m."""
    import json

    def check(out: Path) -> dict:
        s = json.loads((Path(out) / "summary.json").read_text())
        p = s["pings"]
        assert p["total"] == 50
        assert p["ok"] >= 0.7 * p["total"], p
        assert s["fixes"]["horizontal_error_m"]["median"] < 1.5
        return s

    return check
