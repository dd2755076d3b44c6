"""What a run of the loop measured: rates, missed ticks, jitter, latency, rejections, bus load,
tracking error. Names as in ``hil run --json`` and ``scripts/bench_loop.py``."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FRAME_BITS = 111  # classic CAN, 11-bit id, 8 data bytes, no stuff bits, with interframe space
FRAME_BITS_WORST = 135  # with worst-case bit stuffing


@dataclass
class LoopStats:
    """What a run measured; names as in ``hil run --json`` and ``scripts/bench_loop.py``."""

    ticks: int = 0
    duration_s: float = 0.0
    rate_hz: float = 0.0
    missed: int = 0
    missed_pct: float = 0.0
    jitter_p50_us: float = 0.0
    jitter_p99_us: float = 0.0
    jitter_max_us: float = 0.0
    compute_p50_us: float = 0.0
    compute_p99_us: float = 0.0
    latency_p50_us: float = 0.0  # from reading the encoder frame to sending the command
    latency_p99_us: float = 0.0
    answer_p50_us: float = 0.0  # command sent to its answer's arrival (frame stamps: the round trip)
    answer_p99_us: float = 0.0
    node_min_period_s: float | None = None  # the node's MinCyclePeriod (its heartbeat)
    rt_priority: int | None = None  # the loop thread's SCHED_FIFO priority (None: an ordinary task)
    cpu_pct: float = 0.0  # the host process's CPU time over the ticks / their wall time (start-up excluded)
    spin_pct: float = 0.0  # of that wall time, the clock's spinning to the deadlines (CPU doing no work)
    rejected: dict = field(default_factory=dict)
    rejected_total: int = 0
    clipped: int = 0
    frames_per_s: float = 0.0
    bus_load_pct: float = 0.0
    bus_load_worst_pct: float = 0.0
    bus_load_base_bps: float = 0.0  # the bit rate the loads are shares of (1 Mbit/s when not configured)
    stop_reason: str = "completed"
    stale_ticks: int = 0
    ff_saturated: int = 0  # samples where the feedforward needed a voltage outside the amplifier
    max_abs_error_m: float = 0.0
    rms_error_m: float = 0.0
    scored_from_tick: int = 0  # the error figures are over the ticks from this one (a prefix left out)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else 0.0


BUS_LOAD_LIMIT_PCT = 70.0  # above this share of the bit rate frames queue and arrive late


def bus_load_pct(frames_per_s: float, bitrate: float, frame_bits: int = FRAME_BITS) -> float:
    """Share of the bus [%] that ``frames_per_s`` classic 8-byte frames take at ``bitrate`` [bit/s]."""
    return 100.0 * frames_per_s * frame_bits / bitrate


def loop_frames_per_s(rate: float, codec, status: bool = True) -> float:
    """Frames per second the loop and its node put on the bus at loop rate ``rate`` [Hz]: one
    command and one encoder frame per tick, the other frames at their DBC cycle times (the loop's
    own LoopStatus only with ``status``: a lock-step run sends none)."""
    total = 0.0
    for m in codec.db.messages:
        if m.name == "LoopStatus" and not status:
            continue
        if m.name in ("AmpCommand", "EncoderPosition"):
            total += rate
        elif m.cycle_time:
            total += 1000.0 / m.cycle_time
    return total


def bus_load_warning(frames_per_s: float, bitrate: float | None, what: str = "bus load") -> str | None:
    """A one-line warning when ``frames_per_s`` fill more than 70 % of a known ``bitrate``."""
    if not bitrate or frames_per_s <= 0:
        return None
    load = bus_load_pct(frames_per_s, bitrate)
    if load <= BUS_LOAD_LIMIT_PCT:
        return None
    worst = bus_load_pct(frames_per_s, bitrate, FRAME_BITS_WORST)
    return (
        f"{what} {load:.0f} % of {bitrate / 1e3:g} kbit/s ({worst:.0f} % with worst-case bit stuffing, "
        f"{frames_per_s:.0f} frames/s) is above {BUS_LOAD_LIMIT_PCT:.0f} %: frames will queue and "
        "arrive late; raise --bitrate or lower --rate"
    )
