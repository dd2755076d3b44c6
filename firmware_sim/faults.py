"""Fault injection on the node's transmitted frames and its encoder (all off by default).

- ``drop``: fraction of frames lost;
- ``delay`` [s] and ``jitter`` [s, uniform 0..jitter]: extra latency of each frame;
- ``corrupt``: fraction of frames with one bit flipped (the CRC then fails);
- ``freeze_at`` [s]: the encoder firmware hangs and repeats its last frame (same counter);
- ``silent_at`` [s]: the node stops transmitting;
- ``amp_fault_at`` [s]: the amplifier reports a fault and drops its output to 0 V;
- ``signal_lost_at`` [s]: the encoder's sin/cos signals vanish: frames carry ``SignalLost``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from hil.errors import BadInput


@dataclass
class FaultConfig:
    drop: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    corrupt: float = 0.0
    freeze_at: float | None = None
    silent_at: float | None = None
    amp_fault_at: float | None = None
    signal_lost_at: float | None = None
    seed: int = 0

    def __post_init__(self):
        from hil.validate import number

        for name in ("drop", "corrupt"):
            number(getattr(self, name), f"fault {name} (a fraction)", lo=0.0, hi=1.0)
        for name in ("delay", "jitter"):
            number(getattr(self, name), f"fault {name} [s]", lo=0.0, hi=10.0)
        for name in ("freeze_at", "silent_at", "amp_fault_at", "signal_lost_at"):
            if getattr(self, name) is not None:
                number(getattr(self, name), f"fault {name} [s]", lo=0.0)
        number(self.seed, "fault seed", lo=0, integer=True)

    @classmethod
    def parse(cls, text: str) -> FaultConfig:
        """From ``"drop=0.1,delay=0.002"`` (the ``--fault`` option)."""
        kw: dict = {}
        names = {f.name for f in fields(cls)}
        for item in filter(None, (s.strip() for s in text.split(","))):
            key, _, value = item.partition("=")
            if key not in names or not value:
                raise BadInput(f"bad fault {item!r}; known: {', '.join(sorted(names))}")
            if key in kw:  # which one was meant? neither is taken silently
                raise BadInput(f"--fault {text!r}: {key} given twice; give each fault once")
            try:
                kw[key] = int(value) if key == "seed" else float(value)
            except ValueError:
                raise BadInput(f"fault {key} must be a number, got {value!r}") from None
        return cls(**kw)

    @property
    def active(self) -> bool:
        return any((self.drop, self.delay, self.jitter, self.corrupt)) or any(
            x is not None for x in (self.freeze_at, self.silent_at, self.amp_fault_at, self.signal_lost_at)
        )


class FaultInjector:
    """Decides, per outgoing frame, whether and when it reaches the bus and with what bytes."""

    def __init__(self, cfg: FaultConfig):
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed)
        self.dropped = 0
        self.corrupted = 0

    def silent(self, t: float) -> bool:
        return self.cfg.silent_at is not None and t >= self.cfg.silent_at

    def frozen(self, t: float) -> bool:
        return self.cfg.freeze_at is not None and t >= self.cfg.freeze_at

    def signal_lost(self, t: float) -> bool:
        return self.cfg.signal_lost_at is not None and t >= self.cfg.signal_lost_at

    def amp_fault(self, t: float) -> bool:
        return self.cfg.amp_fault_at is not None and t >= self.cfg.amp_fault_at

    def outgoing(self, t: float, data: bytes) -> tuple[float, bytes] | None:
        """``(release_time, data)`` for a frame sent at ``t``, or ``None`` when it is lost."""
        c = self.cfg
        if c.drop and self.rng.random() < c.drop:
            self.dropped += 1
            return None
        if c.corrupt and self.rng.random() < c.corrupt:
            bit = int(self.rng.integers(len(data) * 8))
            b = bytearray(data)
            b[bit // 8] ^= 1 << (bit % 8)
            data = bytes(b)
            self.corrupted += 1
        delay = c.delay + (self.rng.random() * c.jitter if c.jitter else 0.0)
        return t + delay, data
