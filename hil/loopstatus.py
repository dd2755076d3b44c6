"""The host's ``LoopStatus`` frame: the running loop's tracking error and reference, for monitors.

The node's frames carry ``u`` and ``y`` but not ``y_ref``, so a monitor on the bus cannot tell
the tracking error by itself. ``LoopStatusPublisher`` sits in the loop's recorder seam: it passes
every tick on to the real recorder (if any) and sends a ``LoopStatus`` frame every DBC cycle time
(10 ms). The frame is best effort: a send that fails is counted, never stops the loop (the loop's
own frames report bus faults). Nothing here reads the frame layout: the codec encodes by name.
"""

from __future__ import annotations

import logging
import time

import can

from hil import protocol as P
from hil.seams import CanLogger, Recorder

LOG = logging.getLogger(__name__)

MESSAGE = "LoopStatus"


def _bound(v: float | None, default: float) -> float:
    return default if v is None else float(v)


def available(codec: P.Codec) -> bool:
    """Whether the DBC defines the ``LoopStatus`` frame."""
    return MESSAGE in codec.messages


class LoopStatusPublisher:
    """A recorder that publishes ``LoopStatus`` every ``every`` ticks and forwards to ``inner``."""

    def __init__(
        self,
        bus: can.BusABC,
        codec: P.Codec,
        dt: float,
        inner: Recorder | None = None,
        canlog: CanLogger | None = None,
    ) -> None:
        msg = codec.message(MESSAGE)
        self.bus = bus
        self.canlog = canlog  # the run's CAN log: the frames sent are in it, as the loop's are
        self.inner = inner
        self.every = max(1, round(P.cycle_time(codec.db, MESSAGE) / dt)) if msg.cycle_time else 1
        self._enc = codec.fast_encoder(MESSAGE)
        self._id = msg.frame_id
        e_sig = msg.get_signal_by_name("TrackingError")
        r_sig = msg.get_signal_by_name("Reference")
        self._e_lim = (_bound(e_sig.minimum, -1.0), _bound(e_sig.maximum, 1.0))
        self._r_lim = (_bound(r_sig.minimum, -1.0), _bound(r_sig.maximum, 1.0))
        self._inner_write = inner.write if inner is not None else None
        self._k = 0
        self._counter = 0
        self.sent = 0
        self.failed = 0

    def write(
        self, t: float, u: float, y: float, y_ref: float, e: float, u_ff: float, u_fb: float, fresh: float
    ) -> None:
        """One tick: forward it, and every ``every`` ticks send the frame."""
        if self._inner_write is not None:
            self._inner_write(t, u, y, y_ref, e, u_ff, u_fb, fresh)
        self._k += 1
        if self._k < self.every:
            return
        self._k = 0
        lo, hi = self._e_lim
        rlo, rhi = self._r_lim
        try:
            data = self._enc(
                TrackingError=min(max(e, lo), hi),
                Reference=min(max(y_ref, rlo), rhi),
                Counter=self._counter,
            )
            frame = P.Frame(
                arbitration_id=self._id, data=data, is_extended_id=False, is_rx=False, timestamp=time.time()
            )
            self.bus.send(frame)
            if self.canlog is not None:
                self.canlog(frame)
        except Exception as exc:  # noqa: BLE001 - best effort, see the module docstring
            self.failed += 1
            if self.failed == 1:
                LOG.warning("LoopStatus frame not sent (%s); the loop goes on", exc)
            return
        self._counter = (self._counter + 1) & 0xF
        self.sent += 1

    def close(self, **extra: object) -> None:
        """Close the inner recorder (the loop passes its statistics)."""
        if self.inner is not None:
            self.inner.close(**extra)
