"""The tree passes the linter (ruff, pinned in requirements.txt, settings in ruff.toml), as
``make lint`` (the first step of ``make test``) checks: a finding fails here too, so that a
bare ``pytest`` run sees it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _ruff(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ruff", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120)


def test_the_tree_has_no_lint_findings():
    version = _ruff("--version")
    assert version.returncode == 0, ("ruff is not installed: pip install -r requirements.txt "
                                     f"({version.stderr.strip()})")
    pinned = next(ln.split("==")[1] for ln in (REPO / "requirements.txt").read_text().split()
                  if ln.startswith("ruff=="))
    assert version.stdout.split()[-1] == pinned, (version.stdout, pinned)
    res = _ruff("check", "--output-format", "concise", ".")
    assert res.returncode == 0, f"ruff findings (fix them; `make lint`):\n{res.stdout}{res.stderr}"


def test_the_linter_finds_what_the_house_forbids(tmp_path):
    """The settings catch a long line and an unused import (the check can fail)."""
    (tmp_path / "ruff.toml").write_text((REPO / "ruff.toml").read_text())
    (tmp_path / "m.py").write_text("import os\n\nX = '" + "x" * 100 + "'\n")
    res = _ruff("check", "--output-format", "concise", ".", cwd=tmp_path)
    assert res.returncode == 1
    assert "E501" in res.stdout and "F401" in res.stdout
