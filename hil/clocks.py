"""Clocks of the loop: a seam, as python-can's bus is.

``RealTimeClock`` (absolute deadlines on the wall clock, missed ticks skipped and counted, never sent
in a burst) for hardware and live runs; ``LockStepClock`` (simulated time: each wait steps a
simulated node once) for tests, tuning sweeps and CI. Periods in seconds.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable


class Clock(ABC):
    """Hands out tick indices at the loop rate ``1/dt`` [s]."""

    dt: float
    t_tick: float = 0.0  # perf_counter when the tick was released (before any on_tick work)
    missed: int = 0  # ticks skipped because the loop was late

    @abstractmethod
    def start(self) -> None:
        """Start counting ticks from now."""

    @abstractmethod
    def wait(self) -> int:
        """Block until the next tick is due; return its index (ticks may be skipped)."""

    def stamp(self, answered: float) -> float:
        """Timestamp [s, epoch] for a command answering a frame stamped ``answered``."""
        return time.time()

    def settle(self) -> None:  # noqa: B027 - optional hook, nothing to do by default
        """Let the last command reach the node (used when stopping)."""

    def handshake_budget(self) -> int:
        """How many waits to allow for the node's first heartbeat."""
        return max(1, int(1.0 / self.dt))


class RealTimeClock(Clock):
    """Absolute deadlines ``t0 + k dt``: sleep to within ``spin`` seconds, then spin.

    ``on_tick`` (optional) runs once per elapsed tick right after the deadline, in this thread:
    a simulated node stepped on the wall clock without a second thread competing for the GIL.
    """

    def __init__(self, dt: float, spin: float = 7e-4, on_tick: Callable[[], None] | None = None):
        self.dt, self.spin = float(dt), spin
        self.on_tick = on_tick
        self.k = -1
        self.missed = 0

    def start(self) -> None:
        self.t0 = time.perf_counter()
        self.k = -1

    def wait(self) -> int:
        k = self.k + 1
        deadline = self.t0 + k * self.dt
        now = time.perf_counter()
        if now > deadline + self.dt:  # late by more than a period: skip, do not burst
            k_now = int((now - self.t0) / self.dt)
            self.missed += k_now - k
            k = k_now
        else:
            if deadline - now > self.spin:
                time.sleep(deadline - now - self.spin)
            while time.perf_counter() < deadline:
                pass
        self.t_tick = time.perf_counter()
        if self.on_tick is not None and self.k >= 0:
            for _ in range(k - self.k):
                self.on_tick()
        self.k = k
        return k

    def settle(self) -> None:
        if self.on_tick is not None:
            self.on_tick()
            self.on_tick()
        else:
            time.sleep(2 * self.dt)


class LockStepClock(Clock):
    """Simulated time: each wait steps the node once (``step_node``) and returns the next index."""

    def __init__(self, dt: float, step_node: Callable[[], None]):
        self.dt = float(dt)
        self.step_node = step_node
        self.k = -1
        self.missed = 0

    def start(self) -> None:
        self.k = -1

    def wait(self) -> int:
        if self.k >= 0:
            self.step_node()
        self.t_tick = time.perf_counter()
        self.k += 1
        return self.k

    def stamp(self, answered: float) -> float:
        # simulated time: the command goes out just after the frame it answers
        return answered + 1e-6

    def settle(self) -> None:
        self.step_node()
        self.step_node()

    def handshake_budget(self) -> int:
        return 1000
