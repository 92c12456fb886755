"""Fixtures of the replay tests: the demo map, a short simulated mission and its bags
(:mod:`bag_fixtures`)."""

from __future__ import annotations

from bag_fixtures import checked_summary, demo_map, short_sim, sim_bags

__all__ = ["checked_summary", "demo_map", "short_sim", "sim_bags"]
