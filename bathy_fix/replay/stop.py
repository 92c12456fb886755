"""Stopping a replay cleanly on SIGINT (Ctrl-C) or SIGTERM.

While a :class:`StopSignals` block runs in the main thread, the first SIGINT or SIGTERM only
records itself (:attr:`StopSignals.signal`); the passes look at :attr:`StopSignals.requested`
between two messages and stop there, so that the output bag is closed between two writes and
the summary says the replay was interrupted.  A second signal raises KeyboardInterrupt at
once (a user who presses Ctrl-C twice wants out); the output bag is then left staged in
``OUT/bag.partial`` (:mod:`bathy_fix.replay.outputs`).  Outside the main thread (a replay
run from a worker thread) no handler can be installed and the block does nothing.
"""

from __future__ import annotations

import signal
import threading
from typing import Any

__all__ = ["StopSignals"]

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """Context manager: SIGINT / SIGTERM request a stop instead of killing (module
    docstring)."""

    def __init__(self) -> None:
        self.signal: str | None = None
        self._old: dict[int, Any] = {}

    @property
    def requested(self) -> bool:
        """True once a signal has asked the replay to stop."""
        return self.signal is not None

    def __call__(self) -> str | None:
        """The name of the signal that asked to stop, or None."""
        return self.signal

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signal is not None:
            raise KeyboardInterrupt
        self.signal = signal.Signals(signum).name

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is threading.main_thread():
            for s in _SIGNALS:
                self._old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc: Any) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)
        self._old.clear()
