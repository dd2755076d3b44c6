"""One validation layer for every value a user gives: options, model files, trajectories, fault specs.

Every value is finite, in range and of the right sign; zero is a value (never "use the default");
a loop rate is one the clock can hold. Limits the CAN frames set (the voltage range of
``AmpCommand``, the counts of ``EncoderPosition``, the frames per second a bit rate carries) are
read from the DBC through ``hil.protocol``, never written here again. Errors are ``BadInput``
(exit code 2), one line, naming the option or the file and key.

The argparse types (``positive``, ``rate``, ...) raise ``argparse.ArgumentTypeError``, which
argparse reports as ``argument --NAME: MESSAGE``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from functools import lru_cache

from hil.errors import BadInput

MAX_RATE_HZ = 20_000.0  # loop or node rate, any clock: 50 us a tick is the least a Python tick needs
# the slowest loop: a period of half the contract's 50 ms watchdog, so one late tick does not
# leave a node without a command for its watchdog time (it disables the output), and the
# AmpCommand's CyclePeriod (at most 65.5 ms) carries the period
MIN_RATE_HZ = 40.0
MAX_TICKS = 10_000_000  # one run: about 0.7 GB of per-tick statistics; 2.8 h at 1 kHz
MAX_SECONDS = 24 * 3600.0  # a simulated node or a demo run
MAX_BITRATE = 1_000_000  # classic CAN
MAX_STROKE_M = 1.0  # m: beyond any piezo actuator's stroke (a model's, a recording's y)
MAX_OPERATORS = 64  # play operators in one model: the paper uses 4-10; the fit's cost grows as N^2


def one_line(text: object, limit: int = 300) -> str:
    """The first line of a message, at most ``limit`` characters (a library's error can be long)."""
    lines = str(text).strip().splitlines() or [""]
    first = lines[0].strip()
    if len(first) > limit:
        first = first[: limit - 3] + "..."
    elif len(lines) > 1:
        first += " (...)"
    return first


# --------------------------------------------------------------------------- numbers


def number(value, what: str, *, lo=None, hi=None, lo_open=False, hi_open=False, integer=False) -> float:
    """``value`` as a finite float (an int if ``integer``) in ``[lo, hi]`` (open ends if asked);
    ``BadInput`` naming ``what`` otherwise."""
    if isinstance(value, bool):
        raise BadInput(f"{what} must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise BadInput(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise BadInput(f"{what} must be finite, got {value!r}")
    if integer:
        if x != int(x):
            raise BadInput(f"{what} must be a whole number, got {value!r}")
        x = int(x)
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise BadInput(f"{what} must be {'>' if lo_open else '>='} {lo:g}, got {value!r}")
    if hi is not None and (x > hi or (hi_open and x == hi)):
        raise BadInput(f"{what} must be {'<' if hi_open else '<='} {hi:g}, got {value!r}")
    return x


def _argtype(name: str, **limits) -> Callable[[str], float]:
    def parse(text: str):
        try:
            return number(text, "the value", **limits)
        except BadInput as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix("the value ")) from None

    parse.__name__ = name
    return parse


positive = _argtype("positive", lo=0.0, lo_open=True)
nonnegative = _argtype("nonnegative", lo=0.0)
finite = _argtype("finite")
positive_int = _argtype("positive_int", lo=1, integer=True)
nonnegative_int = _argtype("nonnegative_int", lo=0, integer=True)
fraction = _argtype("fraction", lo=0.0, hi=1.0, lo_open=True, hi_open=True)
rt_priority = _argtype("rt_priority", lo=1, hi=99, integer=True)  # SCHED_FIFO's range on Linux
rate = _argtype("rate", lo=0.0, lo_open=True, hi=MAX_RATE_HZ)
watchdog = _argtype("watchdog", lo=1e-3, hi=10.0)  # s: 1 ms to 10 s
seconds = _argtype("seconds", lo=0.0, lo_open=True, hi=MAX_SECONDS)
bitrate = _argtype("bitrate", lo=1, hi=MAX_BITRATE, integer=True)
operators = _argtype("operators", lo=1, hi=MAX_OPERATORS, integer=True)  # --n


def path(text: str) -> str:
    """A file or folder name (an output's): not empty (``--out ""`` once wrote nothing, exit 0) and
    not ``-``, which means stdout wherever it is taken (``path_or_stdout``), never a file named ``-``."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path; give a file or folder name")
    if text.strip() == "-":
        raise argparse.ArgumentTypeError("'-' means stdout, which this output cannot go to; give a file name")
    return text


def path_or_stdout(text: str) -> str:
    """An output that may go to stdout: ``-``, else a file name as ``path`` takes it."""
    return text if text.strip() == "-" else path(text)


def check_operators(thresholds: list[float] | None, what: str = "--thresholds") -> None:
    """At most ``MAX_OPERATORS`` thresholds in an explicit list, as ``--n`` allows."""
    if thresholds is not None and len(thresholds) > MAX_OPERATORS:
        raise BadInput(f"{what}: {len(thresholds)} thresholds; at most {MAX_OPERATORS} operators")


def positive_list(text: str) -> list[float]:
    """Comma-separated positive numbers (``--start``)."""
    return _list(text, lo=0.0, lo_open=True)


def nonnegative_list(text: str) -> list[float]:
    """Comma-separated numbers >= 0 (``--thresholds``)."""
    return _list(text, lo=0.0)


def _list(text: str, **limits) -> list[float]:
    items = [x for x in text.replace(" ", "").split(",") if x]
    if not items:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")
    out = []
    for i, item in enumerate(items):
        try:
            out.append(number(item, f"item {i + 1}", **limits))
        except BadInput as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return out


def interface(text: str) -> str:
    """A python-can interface name."""
    import can

    if text not in can.VALID_INTERFACES:
        raise argparse.ArgumentTypeError(
            f"unknown CAN interface {text!r}; python-can knows: {', '.join(sorted(can.VALID_INTERFACES))}"
        )
    return text


# --------------------------------------------------------------------------- limits from the DBC


@lru_cache(maxsize=1)
def _db():
    from hil.protocol import load_database

    return load_database()


@lru_cache(maxsize=1)
def _codec():
    from hil.protocol import Codec

    return Codec(_db())


def signal_range(message: str, signal: str) -> tuple[float, float]:
    """``[minimum, maximum]`` of a signal in physical units, as the DBC sets them."""
    sig = _db().get_message_by_name(message).get_signal_by_name(signal)
    return float(sig.minimum), float(sig.maximum)


def voltage_range() -> tuple[float, float]:
    """The set-point range [V] the ``AmpCommand`` frame carries."""
    return signal_range("AmpCommand", "VoltageSetpoint")


def counts_range() -> tuple[float, float]:
    """The position range [counts] the ``EncoderPosition`` frame carries."""
    return signal_range("EncoderPosition", "PositionCounts")


def max_realtime_rate(bitrate: float | None) -> float:
    """Highest loop rate [Hz] the bus carries: a command and an encoder frame per tick plus the
    status and heartbeat frames at their DBC cycle times, each with worst-case bit stuffing."""
    from hil.stats import FRAME_BITS_WORST, loop_frames_per_s

    periodic = loop_frames_per_s(0.0, _codec())  # the frames that do not come with every tick
    b = float(bitrate or MAX_BITRATE)
    return min(MAX_RATE_HZ, (b / FRAME_BITS_WORST - periodic) / 2.0)


# --------------------------------------------------------------------------- combinations


def check_run(
    rate_hz: float,
    duration: float,
    *,
    realtime: bool,
    bitrate: float | None = None,
    rate_from: str = "--rate",
    duration_from: str = "--duration",
) -> int:
    """A run of ``duration`` [s] at ``rate_hz``: at least two ticks (one has no rate, no period
    and no answer to its command), at most ``MAX_TICKS``, and on the wall clock no faster than the
    bus carries. Returns the number of ticks."""
    r = number(rate_hz, rate_from, lo=0.0, lo_open=True, hi=MAX_RATE_HZ)
    if r < MIN_RATE_HZ:
        raise BadInput(
            f"{rate_from} {r:g} Hz: at least {MIN_RATE_HZ:g} Hz; a slower loop leaves the node "
            "without a command for its 50 ms watchdog (dbc/README.md), which disables the output"
        )
    d = number(duration, duration_from, lo=0.0, lo_open=True)
    n = round(d * r)
    if n < 2:
        raise BadInput(
            f"{duration_from} {d:g} s is {n} tick{'s' * (n != 1)} at {r:g} Hz: a run needs at least two "
            f"({2 / r:g} s)"
        )
    if n > MAX_TICKS:
        raise BadInput(
            f"{duration_from} {d:g} s at {r:g} Hz is {n:,} ticks; at most {MAX_TICKS:,} in one run"
        )
    if realtime:
        top = max_realtime_rate(bitrate)
        if r > top:
            raise BadInput(
                f"{rate_from} {r:g} Hz on the real-time clock is more than the bus carries at "
                f"{int(bitrate or MAX_BITRATE):,} bit/s (at most {top:.0f} Hz)"
            )
    return n


def check_demag(
    cycles: int,
    period: float,
    rate_hz: float,
    duration: float = 0.0,
    *,
    what: str = "--demag",
    duration_from: str = "--duration",
) -> int:
    """A run that starts with ``cycles`` demagnetising cycles of ``period`` [s] before ``duration``
    [s] at ``rate_hz``: at most ``MAX_TICKS`` in all, checked before the prefix is built (it is
    sampled at the loop's rate). Returns the number of ticks."""
    c = number(cycles, what, lo=0, integer=True)
    r = number(rate_hz, "the rate", lo=0.0, lo_open=True)
    prefix = c * number(period, "the demagnetising period", lo=0.0)
    n = round((prefix + number(duration, duration_from, lo=0.0)) * r)
    if n > MAX_TICKS:
        plus = f" plus {duration_from} {duration:g} s" if duration else ""
        raise BadInput(
            f"{what} {int(c)} cycles of {period * 1e3:g} ms ({prefix:g} s){plus} at {r:g} Hz is "
            f"{n:,} ticks; at most {MAX_TICKS:,} in one run"
        )
    return n
