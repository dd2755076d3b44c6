"""Clocks of the loop: a seam, as python-can's bus is.

``RealTimeClock`` (absolute deadlines on the wall clock, missed ticks skipped and counted, never sent
in a burst) for hardware and live runs; ``LockStepClock`` (simulated time: each wait steps a
simulated node once) for tests, tuning sweeps and CI. Periods in seconds.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import sys
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator

from hil.errors import BadInput

PR_SET_TIMERSLACK = 29
RT_PRIORITY_MAX = 99  # SCHED_FIFO priorities are 1..99 on Linux


def precise_sleep() -> bool:
    """Ask the kernel for 1 ns timer slack on this thread (Linux ``prctl(PR_SET_TIMERSLACK)``;
    the default 50 us is added to every sleep). ``time.sleep`` then wakes within the scheduler's
    latency of its deadline (it sleeps with ``clock_nanosleep`` on Linux). False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _fifo_refused(priority: int, exc: OSError) -> BadInput:
    why = (
        "not permitted: needs root, CAP_SYS_NICE or a real-time limit (ulimit -r, "
        "/etc/security/limits.conf rtprio)"
        if exc.errno == errno.EPERM
        else (exc.strerror or str(exc))
    )
    return BadInput(f"--rt-priority {priority}: the kernel refused SCHED_FIFO: {why}; run without it")


def check_rt_priority(priority: int | None) -> None:
    """Raise ``BadInput`` naming the reason when this thread may not run SCHED_FIFO at
    ``priority`` (tried and undone at once): a real-time run is refused before anything moves."""
    if priority is None:
        return
    with rt_priority(priority):
        pass


def permitted_rt_priority(priority: int | None) -> int | None:
    """``priority`` where this thread may run SCHED_FIFO at it, else None (an ordinary task):
    for runs that take real-time priority when they can and run anyway when they cannot."""
    try:
        check_rt_priority(priority)
    except BadInput:
        return None
    return priority


@contextlib.contextmanager
def rt_priority(priority: int | None) -> Iterator[None]:
    """Run the calling thread under SCHED_FIFO at ``priority`` (1..99) and restore its policy
    after: the kernel then wakes it ahead of every ordinary task, so another process's load no
    longer delays its deadlines (what a HIL rig's loop and node run as). ``None``: unchanged."""
    if priority is None:
        yield
        return
    if not sys.platform.startswith("linux") or not hasattr(os, "sched_setscheduler"):
        raise BadInput(f"--rt-priority {priority}: SCHED_FIFO is Linux only")
    if not 1 <= priority <= RT_PRIORITY_MAX:
        raise BadInput(f"--rt-priority must be 1..{RT_PRIORITY_MAX}, got {priority}")
    old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        raise _fifo_refused(priority, exc) from None
    try:
        yield
    finally:
        os.sched_setscheduler(0, old_policy, old_param)


class Clock(ABC):
    """Hands out tick indices at the loop rate ``1/dt`` [s]."""

    dt: float
    answer_wait: float = 0.0  # how long a tick may wait for the node's answer [s]
    t_tick: float = 0.0  # perf_counter when the tick was released (before any on_tick work)
    missed: int = 0  # ticks skipped because the loop was late
    # ticks due on the wall clock: the loop collects the garbage before its first tick so that no
    # collector pause falls inside one (a full collection of a large process takes ~0.1 s)
    deadlines: bool = True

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

    def stop(self) -> None:  # noqa: B027 - optional hook, nothing to do by default
        """The run is over (however it ended): undo what ``start`` changed in this thread."""

    spun = 0.0  # wall time spent spinning to the deadlines so far [s] (CPU that does no work)

    def handshake_budget(self) -> int:
        """How many waits to allow for the node's first heartbeat."""
        return max(1, int(1.0 / self.dt))


class RealTimeClock(Clock):
    """Absolute deadlines ``t0 + k dt``: sleep (1 ns timer slack) to within ``spin`` seconds of
    the deadline, then spin.

    ``spin`` adapts: the 98th percentile of the last 256 sleeps' overshoot plus 10 us, within
    ``[spin_min, spin_max]`` (default ``[20 us, 0.2 dt]``: the CPU spent spinning stays under
    20 %); a fixed ``spin`` turns the adaptation off. ``answer_wait`` [s] is how long a tick may
    wait for the node's answer to the previous command (default ``0.25 dt``; 0 with ``on_tick``,
    where the node answers in this thread).

    ``on_tick`` (optional) runs once per elapsed tick right after the deadline, in this thread:
    a simulated node stepped on the wall clock without a second thread competing for the GIL.

    ``priority`` (1..99, optional): the waiting thread runs SCHED_FIFO from ``start`` to
    ``stop`` (``rt_priority``), so another process's load does not delay its ticks.
    """

    def __init__(
        self,
        dt: float,
        spin: float | None = None,
        on_tick: Callable[[], None] | None = None,
        spin_min: float = 2e-5,
        spin_max: float | None = None,
        answer_wait: float | None = None,
        priority: int | None = None,
    ):
        self.dt = float(dt)
        self.priority = priority
        self._rt: contextlib.ExitStack | None = None
        self.adaptive = spin is None
        self.spin_min = spin_min
        self.spin_max = 0.2 * self.dt if spin_max is None else spin_max
        self.spin = self.spin_max if spin is None else spin
        self.on_tick = on_tick
        self.answer_wait = (0.0 if on_tick else 0.25 * self.dt) if answer_wait is None else answer_wait
        self.k = -1
        self.missed = 0
        self._over: list[float] = []
        self.precise = False

    def start(self) -> None:
        self.precise = precise_sleep()  # per thread: the one that waits
        if self.priority is not None and self._rt is None:
            rt = contextlib.ExitStack()
            rt.enter_context(rt_priority(self.priority))
            self._rt = rt
        self.t0 = time.perf_counter()
        self.k = -1

    def _adapt(self, overshoot: float) -> None:
        over = self._over
        over.append(overshoot)
        if len(over) >= 256:
            q = sorted(over)[int(0.98 * len(over))]
            self.spin = min(self.spin_max, max(self.spin_min, q + 1e-5))
            del over[:128]

    def wait(self) -> int:
        k = self.k + 1
        deadline = self.t0 + k * self.dt
        now = time.perf_counter()
        if now > deadline + self.dt:  # late by more than a period: skip, do not burst
            k_now = int((now - self.t0) / self.dt)
            self.missed += k_now - k
            k = k_now
        else:
            wake = deadline - self.spin
            if wake > now:
                time.sleep(wake - now)
                if self.adaptive:
                    self._adapt(time.perf_counter() - wake)
            t = s0 = time.perf_counter()
            while t < deadline:
                t = time.perf_counter()
            self.spun += t - s0
        self.t_tick = time.perf_counter()
        if self.on_tick is not None:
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

    def stop(self) -> None:
        rt, self._rt = self._rt, None
        if rt is not None:
            rt.close()


class LockStepClock(Clock):
    """Simulated time: each wait steps the node once (``step_node``) and returns the next index.

    ``sim_time`` is the simulated time [s, epoch] that the node stamps its frames with (default:
    this clock's own, the wall clock at its creation plus ``dt`` per wait); a command is stamped
    just after it, so a CAN log of a lock-step run is in the simulation's time, stale ticks
    included."""

    def __init__(self, dt: float, step_node: Callable[[], None], sim_time: Callable[[], float] | None = None):
        self.dt = float(dt)
        self.step_node = step_node
        self.k = -1
        self.missed = 0
        t0 = time.time()
        self.sim_time = sim_time if sim_time is not None else (lambda: t0 + (self.k + 1) * self.dt)

    def start(self) -> None:
        self.k = -1

    answer_wait = 0.0  # the node answers within the step
    deadlines = False  # simulated time: a collector pause delays no tick

    def wait(self) -> int:
        self.step_node()
        self.t_tick = time.perf_counter()
        self.k += 1
        return self.k

    def stamp(self, answered: float) -> float:
        # simulated time: the command goes out just after the frames of its tick
        return self.sim_time() + 1e-6

    def settle(self) -> None:
        self.step_node()  # the node takes the command and answers it within the step

    def handshake_budget(self) -> int:
        return 1000
