"""Signals during a run: they set a flag that the loop reads at each tick boundary, so that a stop
never lands between a command and its record, and the loop's own exit path drives 0 V."""

from __future__ import annotations

import signal


class StopRequest:
    """SIGINT and SIGTERM during a run set a flag that the loop reads at each tick boundary, so
    a stop never lands between a command and its record."""

    def __init__(self):
        self.signum: int | None = None
        self.old: dict = {}

    def __call__(self, signum, frame):
        self.signum = signum

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self.old[sig] = signal.signal(sig, self)
            except ValueError:  # not the main thread: Ctrl-C raises KeyboardInterrupt as usual
                pass

    def restore(self) -> None:
        for sig, old in self.old.items():
            signal.signal(sig, old)
        self.old = {}
