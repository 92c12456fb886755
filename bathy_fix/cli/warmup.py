"""``python -m bathy_fix.cli.warmup``: compile the numba kernels into numba's on-disk cache.

``make venv`` runs it once after installing the package, so that the first ``make demo``,
``bathy_fix replay`` or ``fix_node`` loads compiled code instead of compiling for half a
minute (:mod:`bathy_fix.core.kernels`).  numba keys its cache on the source file, and two
copies of the package are in use: the one this command imports (the source tree when run
from a checkout: tests, ``python -m bathy_fix``) and the installed one (the console scripts
in ``.venv/bin``).  When they differ, the installed copy is warmed too, in a child process
that imports it.  ``--this-copy`` warms only the imported one.  Exit code 0, or 1 when a
copy could not be compiled (the reason printed).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["installed_copy", "main"]


def installed_copy() -> Path | None:
    """The folder of the bathy_fix package installed in this environment's site-packages, or
    None when there is none.  Only site-packages is searched: a checkout's own
    ``bathy_fix.egg-info`` (left by ``pip install .``) names the source tree."""
    import site
    from importlib import metadata

    where = [*site.getsitepackages(), site.getusersitepackages()]
    for dist in metadata.distributions(name="bathy_fix", path=where):
        init = Path(str(dist.locate_file("bathy_fix/__init__.py")))
        if init.is_file():
            return init.parent
    return None


def _warm(label: str) -> int:
    from ..core.kernels import cold_kernels, warm_up

    import bathy_fix

    where = Path(bathy_fix.__file__).parent
    cold = cold_kernels()
    seconds = warm_up()
    left = cold_kernels()
    state = ("already cached" if cold == [] else
             f"compiled {len(cold)} kernels" if cold else "compiled")
    print(f"bathy_fix warm-up ({label}, {where}): {state} in {seconds:.1f} s")
    if left:
        print(f"bathy_fix warm-up: still not cached: {', '.join(left)}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    """Warm the imported copy, then the installed one if it is another (module docstring)."""
    parser = argparse.ArgumentParser(prog="python -m bathy_fix.cli.warmup",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--this-copy", action="store_true",
                        help="warm only the copy of bathy_fix this command imports")
    args = parser.parse_args(argv)
    import bathy_fix

    here = Path(bathy_fix.__file__).resolve().parent
    inst = installed_copy()
    rc = _warm("installed" if inst is not None and inst.resolve() == here else "imported")
    if args.this_copy or inst is None or inst.resolve() == here:
        return rc
    if not (inst / "cli" / "warmup.py").is_file():
        print(f"bathy_fix warm-up: the installed copy {inst} is an older version without "
              "the warm-up; reinstall the package (make venv)", file=sys.stderr)
        return 1
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    with tempfile.TemporaryDirectory() as neutral:  # a cwd without the source tree
        child = subprocess.run([sys.executable, "-m", "bathy_fix.cli.warmup", "--this-copy"],
                               cwd=neutral, env=env)
    return rc or child.returncode


if __name__ == "__main__":
    sys.exit(main())
