"""bathy_fix makes OpenMP's idle threads wait passively unless the environment chose."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _policy(env_value: str | None) -> str:
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if env_value is not None:
        env["OMP_WAIT_POLICY"] = env_value
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    r = subprocess.run([sys.executable, "-c", "import os, bathy_fix; "
                        "print(os.environ['OMP_WAIT_POLICY'])"],
                       capture_output=True, text=True, env=env, timeout=60, check=True)
    return r.stdout.strip()


def test_passive_by_default_and_the_environment_wins():
    assert _policy(None) == "PASSIVE"
    assert _policy("ACTIVE") == "ACTIVE"
