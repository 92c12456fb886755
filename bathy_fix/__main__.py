"""``python -m bathy_fix``: same as the ``bathy_fix`` console script."""

from __future__ import annotations

import sys

from bathy_fix.cli import main

if __name__ == '__main__':
    sys.exit(main())
