"""Where the commands write, and how: output folders checked before the work, files written
atomically, the replay's bag staged until it is complete.

Nothing a command writes is ever half a file under its final name:

* :func:`check_output_dir` refuses, before any work, an output folder that names a file,
  cannot be created or cannot be written (``--out`` of ``replay``, ``simulate`` and
  ``infomap``), with the reason the system gave;
* :func:`atomic_path` hands out a temporary name in the same folder and renames it over the
  final name only when the writer returned (``os.replace`` is atomic on POSIX): a full disk,
  an exception or a signal leaves the previous file, never a truncated one;
* :class:`ReplayOutputs` is the layout of ``bathy_fix replay --out OUT``: ``OUT/bag`` (the
  output bag, written in ``OUT/bag.partial/bag`` and moved to ``OUT/bag`` when it is closed:
  a killed replay leaves ``OUT/bag.partial`` and the previous ``OUT/bag`` untouched),
  ``OUT/summary.json`` and ``OUT/report.png``.  An input under any of these paths is
  refused, since the replay would replace what it reads.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from ..errors import BagError, OutputError

__all__ = ["ReplayOutputs", "atomic_path", "atomic_write_text", "check_output_dir"]


def check_output_dir(path: str | os.PathLike, option: str = "--out",
                     create: bool = True) -> Path:
    """``path`` as an existing, writable folder (created with its parents when ``create``).

    Raises
    ------
    OutputError
        ``path`` names a file, cannot be created, or a file cannot be created in it; the
        message names the option, the path and the system's reason.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{option} {p} is a file, not a folder: choose a folder")
    if not p.exists():
        if not create:
            raise OutputError(f"{option} {p} does not exist")
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{option} {p} cannot be created: {exc.strerror or exc}") from None
    try:  # the only reliable test of writability (root, read-only mounts, ACLs, /proc)
        fd, probe = tempfile.mkstemp(prefix=".bathy_fix_probe.", dir=p)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{option} {p} is not writable: {exc.strerror or exc}") from None
    return p


def _temporary_name(path: Path) -> Path:
    """A hidden sibling of ``path`` with the same suffix (writers that infer the format from
    the name, such as matplotlib's savefig, still see it)."""
    return path.with_name(f".{path.stem}.partial.{os.getpid()}{path.suffix}")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path to write ``path`` to; renamed over ``path`` when the block ends
    without an exception, removed when it raises (the exception propagates)."""
    final = Path(path)
    tmp = _temporary_name(final)
    try:
        yield tmp
        os.replace(tmp, final)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (:func:`atomic_path`), flushed to the disk, so
    that a full disk raises here instead of leaving a truncated file."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


class ReplayOutputs:
    """The outputs of one ``bathy_fix replay --out OUT`` (module docstring).

    Parameters
    ----------
    out : OUT
    replace_bag : replace an ``OUT/bag`` that is not an earlier replay's output (``--force``;
        an earlier replay's is always replaced)
    """

    def __init__(self, out: str | os.PathLike, replace_bag: bool = False) -> None:
        self.out = Path(out)
        self.bag = self.out / "bag"
        self.stage = self.out / "bag.partial"
        self.staged_bag = self.stage / "bag"
        self.summary = self.out / "summary.json"
        self.report = self.out / "report.png"
        self.replace_bag = replace_bag

    def replaced(self) -> list[Path]:
        """The paths this replay writes or replaces."""
        return [self.bag, self.stage, self.summary, self.report]

    def check_input(self, inputs: list[str | os.PathLike]) -> None:
        """Refuse an input that lies under a path the replay replaces (it would be deleted
        or overwritten while, or after, being read).

        Raises
        ------
        BagError
            Naming the input, the output path and what to do instead.
        """
        for item in inputs:
            src = Path(item).resolve()
            for p in self.replaced():
                dst = p.resolve()
                if src == dst or dst in src.parents:
                    where = "is" if src == dst else "lies under"
                    raise BagError(f"input {item} {where} {p}, which this replay writes: "
                                   "choose another --out (the input would be replaced)")

    def prepare(self, write_bag: bool, is_replay_output) -> None:
        """Check OUT before any work: writable, and ``OUT/bag`` replaceable (an earlier
        replay's output, or ``replace_bag``); remove a stale ``OUT/bag.partial``.

        ``is_replay_output(path) -> bool`` recognises an earlier replay's bag.

        Raises
        ------
        OutputError
            OUT is not a writable folder.
        BagError
            ``OUT/bag`` exists, is not a replay output, and ``replace_bag`` is False.
        """
        check_output_dir(self.out)
        if not write_bag:
            return
        if self.bag.exists() and not (self.replace_bag or is_replay_output(self.bag)):
            raise BagError(f"{self.bag} exists and is not a replay output: remove it, "
                           "choose another --out or pass --force")
        if self.stage.exists():  # left by a replay that was killed: ours to remove
            shutil.rmtree(self.stage)

    def commit_bag(self) -> None:
        """Move the closed bag from ``OUT/bag.partial/bag`` to ``OUT/bag`` (replacing the
        previous one) and remove the staging folder."""
        old = self.out / ".bag.replaced"
        if old.exists():
            shutil.rmtree(old)
        if self.bag.exists():
            os.replace(self.bag, old)
        os.replace(self.staged_bag, self.bag)
        shutil.rmtree(self.stage, ignore_errors=True)
        shutil.rmtree(old, ignore_errors=True)
