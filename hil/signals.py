"""Signals during a command: SIGINT (Ctrl-C), SIGTERM and SIGHUP (a closed terminal, a dropped ssh
session) all stop it the same way.

One ``StopRequest`` per process (signals are per process). While the loop is driving the output it
*defers* the signal: the handler only sets a flag, which the loop reads at each tick boundary, so a
stop never lands between a command and its record, and the loop's own exit path drives 0 V. At any
other moment (start-up, between tuning experiments) nothing is driven, and the handler raises
``Interrupted`` at once, or a moment later where an exception would be lost (importlib's
bootstrap, numba's compiler, llvmlite's bindings).
"""

from __future__ import annotations

import os
import signal
import threading
from contextlib import contextmanager

from hil.errors import Interrupted

RETRY_S = 0.005  # a signal that lands in the import machinery is raised this long after [s]
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))


def signal_name(signum: int | None) -> str:
    try:
        return signal.Signals(signum).name  # type: ignore[arg-type]  # None: TypeError below
    except (ValueError, TypeError):
        return str(signum)


# the packages an exception must not be raised inside: numba's compiler (start-up compiles the
# kernels) catches it and reports a compile error, and llvmlite's ctypes callbacks swallow it (a
# SIGINT 2.5 s into a cold start was printed as "Exception ignored" with a traceback and the run
# ended on numba's "RuntimeError: no compiled object yet"; 0.8 s in, a binding object interrupted
# before it set its pointer failed again in its ``__del__`` at exit, printed as a traceback)
_NO_RAISE_IN = tuple(f"{os.sep}{pkg}{os.sep}" for pkg in ("numba", "llvmlite"))


def _in_import_machinery(frame) -> bool:
    """Is ``frame`` a frame of importlib's own bootstrap (not the code of a module it runs)?"""
    code = getattr(frame, "f_code", None)
    return code is not None and str(getattr(code, "co_filename", "")).startswith("<frozen importlib")


def _unsafe_to_raise(frame) -> bool:
    """Would an exception raised in ``frame`` be caught, swallowed or printed rather than stop the
    command: importlib's bootstrap there, or numba or llvmlite anywhere on the stack?"""
    if _in_import_machinery(frame):
        return True
    while frame is not None:
        code = getattr(frame, "f_code", None)
        if code is not None and any(p in str(getattr(code, "co_filename", "")) for p in _NO_RAISE_IN):
            return True
        frame = getattr(frame, "f_back", None)
    return False


class StopRequest:
    """The process's stop flag and signal handlers; ``install``/``restore`` nest."""

    def __init__(self):
        self.signum: int | None = None
        self.old: dict = {}
        self._depth = 0
        self._defer = 0
        self._alarm_old = None

    def __call__(self, signum, frame):
        self.signum = signum
        if self._defer:
            return
        if _unsafe_to_raise(frame) and hasattr(signal, "setitimer"):
            # an exception raised here may land in importlib's weakref callback or a ctypes callback,
            # where Python prints it with a traceback and drops it, or in a compiler that reports it
            # as its own error. Raised a moment later instead, once out of there (an alarm:
            # delivering the signal again at once runs this handler nested in the same callback)
            self._alarm_old = signal.signal(signal.SIGALRM, self._alarm)
            signal.setitimer(signal.ITIMER_REAL, RETRY_S)
            return
        raise Interrupted(f"stopped by {signal_name(signum)}; nothing was driven")

    def _alarm(self, _signum, frame):
        signal.signal(signal.SIGALRM, self._alarm_old or signal.SIG_DFL)
        self._alarm_old = None
        if self.signum is not None:
            self(self.signum, frame)  # raised now, or (still importing) a moment later again

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def reason(self) -> str:
        return f"interrupted: {signal_name(self.signum)}"

    def install(self) -> None:
        """Take SIGINT, SIGTERM and SIGHUP (main thread only; elsewhere Ctrl-C stays as it is)."""
        if threading.current_thread() is not threading.main_thread():
            self._depth += 1
            return
        if self._depth == 0:
            self.signum = None
            for sig in STOP_SIGNALS:
                try:
                    self.old[sig] = signal.signal(sig, self)
                except (ValueError, OSError):
                    pass
        self._depth += 1

    def restore(self) -> None:
        self._depth = max(0, self._depth - 1)
        if self._depth == 0:
            for sig, old in self.old.items():
                signal.signal(sig, old)
            self.old = {}

    @contextmanager
    def installed(self):
        self.install()
        try:
            yield self
        finally:
            self.restore()

    @contextmanager
    def deferred(self):
        """While the output is driven: a signal only sets the flag; the loop stops at a tick boundary."""
        self._defer += 1
        try:
            yield self
        finally:
            self._defer -= 1


STOP = StopRequest()
