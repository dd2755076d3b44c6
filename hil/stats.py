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
    rejected: dict = field(default_factory=dict)
    rejected_total: int = 0
    clipped: int = 0
    frames_per_s: float = 0.0
    bus_load_pct: float = 0.0
    bus_load_worst_pct: float = 0.0
    stop_reason: str = "completed"
    stale_ticks: int = 0
    ff_saturated: int = 0  # samples where the feedforward needed a voltage outside the amplifier
    max_abs_error_m: float = 0.0
    rms_error_m: float = 0.0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else 0.0
