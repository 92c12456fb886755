"""``python -m bathy_fix.interfaces.params [DIR]``: write the files generated from the
parameter tables (``config/fix_node.yaml``, ``config/ekf_node.yaml``,
``docs/parameters.md``) into the repository ``DIR`` (default: the current directory)."""

from __future__ import annotations

import sys
from pathlib import Path

from . import GENERATED


def main(argv: list[str]) -> int:
    """Write every generated file; print the ones that changed.  Exit code 0."""
    root = Path(argv[0]) if argv else Path.cwd()
    for rel, render in GENERATED.items():
        path = root / rel
        text = render()
        if not path.exists() or path.read_text() != text:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
