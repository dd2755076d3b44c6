"""The actuator's CAN node, simulated: amplifier, actuator physics and encoder behind the DBC.

Each tick the node takes the commands on the bus, checks them (DLC, CRC, counter, range), applies
the newest valid one, advances the physics by one step and publishes an encoder frame, plus the
status and heartbeat frames at their DBC cycle times. A watchdog disables the output (0 V) when no
valid command arrives within ``watchdog`` seconds; the fault is latched until the host sends an
``OutputEnable`` 0-to-1 edge.

Two ways to run it: ``step()`` called by the lock-step clock (deterministic, as fast as the CPU
allows), or ``run_realtime()`` on its own clock (``hil sim``).
"""

from __future__ import annotations

import heapq
import threading
import time

import can

from firmware_sim.faults import FaultConfig, FaultInjector
from hil import protocol as P
from hil.bus import drain
from hil.physics import Actuator, AmplifierModel, EncoderModel


class PiezoNode:
    """A simulated piezo amplifier + encoder node on ``bus``, ticking at ``dt`` [s]."""

    def __init__(
        self,
        model,
        bus: can.BusABC,
        dt: float = 1e-3,
        *,
        codec: P.Codec | None = None,
        faults: FaultConfig | None = None,
        watchdog: float = 0.05,
        seed: int | None = 0,
        version: int | None = None,
    ):
        self.model = model
        self.bus = bus
        self.dt = float(dt)
        self.codec = codec or P.Codec()
        self.faults = FaultInjector(faults or FaultConfig())
        self.watchdog = watchdog
        self.amp = AmplifierModel(model.amplifier, self.dt)
        self.actuator = Actuator(model, self.dt)
        self.encoder = EncoderModel(model.encoder, seed=seed)
        self.version = self.codec.version if version is None else version
        c = self.codec
        self._cmd_id = c.message("AmpCommand").frame_id
        self._dec_cmd = c.fast_decoder("AmpCommand")
        names = c.signal_names("AmpCommand")
        self._i_setpoint = names.index("VoltageSetpoint")
        self._i_enable = names.index("OutputEnable")
        self._i_counter = names.index("Counter")
        self._faulty = (faults or FaultConfig()).active
        self._enc_pos = c.fast_encoder("EncoderPosition")
        self._enc_status = c.fast_encoder("AmpStatus")
        self._enc_hb = c.fast_encoder("Heartbeat")
        self._ids = {n: c.message(n).frame_id for n in ("EncoderPosition", "AmpStatus", "Heartbeat")}
        self._status_every = max(1, round(P.cycle_time(c.db, "AmpStatus") / self.dt))
        self._hb_every = max(1, round(P.cycle_time(c.db, "Heartbeat") / self.dt))
        self.e2e = P.E2EReceiver()
        self.t = 0.0
        self.ticks = 0
        self.state = P.STATE_DISABLED
        self.fault_code = P.FAULT_NONE
        self.rejected = 0
        self.v_cmd = 0.0
        self.v_out = 0.0
        self.y = self.actuator.step(0.0, 0.0)
        self._enable_prev = 0
        self._last_valid = None
        self._counters = {k: 0 for k in self._ids}
        self._pending: list = []
        self._seq = 0
        self._frozen_frame: bytes | None = None
        self.commands = 0
        # frames carry the node's own (simulated) time on a wall-clock epoch; on the virtual bus
        # the bus must be opened with preserve_timestamps=True for them to survive
        self.wall0 = time.time()

    # ------------------------------------------------------------------ receive

    def _reject(self, code: int) -> None:
        self.rejected += 1
        self.fault_code = code

    def _handle_command(self, data: bytes) -> None:
        if len(data) != 8:
            self._reject(P.FAULT_BAD_DLC)
            return
        fields = self._dec_cmd(data)
        if fields is None:
            self._reject(P.FAULT_BAD_CRC)
            return
        if not self.e2e.check_counter(self._cmd_id, fields[self._i_counter]):
            self._reject(P.FAULT_BAD_COUNTER)
            return
        v = fields[self._i_setpoint]
        amp = self.model.amplifier
        if not amp.v_min <= v <= amp.v_max:
            self._reject(P.FAULT_OUT_OF_RANGE)
            return
        self._last_valid = self.t
        self.commands += 1
        enable = fields[self._i_enable]
        rising = enable and not self._enable_prev
        self._enable_prev = enable
        if not enable:
            if self.state != P.STATE_FAULT:
                self.state = P.STATE_DISABLED
            self.v_cmd = 0.0
            return
        if self.state == P.STATE_FAULT:
            if not rising or self.faults.amp_fault(self.t):
                return  # latched: needs a 0 -> 1 edge of OutputEnable
            self.fault_code = P.FAULT_NONE
        self.state = P.STATE_ENABLED
        self.v_cmd = v

    def _trip(self, code: int) -> None:
        self.state = P.STATE_FAULT
        self.fault_code = code
        self.v_cmd = 0.0
        self.amp.reset()

    # ------------------------------------------------------------------ transmit

    def _queue(self, name: str, data: bytes) -> None:
        if not self._faulty:  # straight to the bus
            self.bus.send(
                can.Message(
                    arbitration_id=self._ids[name],
                    data=data,
                    is_extended_id=False,
                    timestamp=self.wall0 + self.t,
                )
            )
            return
        out = self.faults.outgoing(self.t, data)
        if out is None:
            return
        release, data = out
        self._seq += 1
        heapq.heappush(self._pending, (release, self._seq, self._ids[name], data))

    def _flush(self) -> None:
        pending = self._pending
        send = self.bus.send
        while pending and pending[0][0] <= self.t + 1e-12:
            _, _, fid, data = heapq.heappop(pending)
            send(
                can.Message(
                    arbitration_id=fid, data=data, is_extended_id=False, timestamp=self.wall0 + self.t
                )
            )

    def _counter(self, name: str) -> int:
        c = self._counters[name]
        self._counters[name] = (c + 1) & 0xF
        return c

    # ------------------------------------------------------------------ tick

    def step(self) -> None:
        """One node tick: receive, watchdog, physics, transmit."""
        for msg in drain(self.bus):
            if msg.arbitration_id == self._cmd_id:
                self._handle_command(bytes(msg.data))
        t = self.t
        faulty = self._faulty
        if faulty and self.faults.amp_fault(t) and self.state != P.STATE_FAULT:
            self._trip(P.FAULT_AMPLIFIER)
        if (
            self.state == P.STATE_ENABLED
            and self._last_valid is not None
            and t - self._last_valid > self.watchdog
        ):
            self._trip(P.FAULT_WATCHDOG)
        enabled = self.state == P.STATE_ENABLED
        if enabled:
            self.v_out = self.amp.step(self.v_cmd)
        else:
            self.amp.reset()
            self.v_out = 0.0
        self.t = t = t + self.dt
        self.ticks += 1
        self.y = self.actuator.step(self.v_out, t)
        if not (faulty and self.faults.silent(t)):
            if faulty and self.faults.frozen(t):
                if self._frozen_frame is None:
                    self._frozen_frame = self._position_frame()
                self._queue("EncoderPosition", self._frozen_frame)
            else:
                self._queue("EncoderPosition", self._position_frame())
            if self.ticks % self._status_every == 0:
                self.send_status()
            if self.ticks % self._hb_every == 1 or self._hb_every == 1:
                self._queue(
                    "Heartbeat",
                    self._enc_hb(
                        ProtocolVersion=self.version,
                        LayoutHash=self.codec.layout_hash,
                        Uptime=min(25.5, round(t % 25.6, 1)),
                        Counter=self._counter("Heartbeat"),
                    ),
                )
        if faulty:
            self._flush()

    def _position_frame(self) -> bytes:
        return self._enc_pos(
            PositionCounts=self.encoder.counts(self.y),
            SignalLost=int(self._faulty and self.faults.signal_lost(self.t)),
            Overspeed=0,
            Counter=self._counter("EncoderPosition"),
        )

    def send_status(self) -> None:
        self._queue(
            "AmpStatus",
            self._enc_status(
                OutputVoltage=max(-250.0, min(250.0, self.v_out)),
                State=self.state,
                FaultCode=self.fault_code,
                RejectedCount=self.rejected & 0xFF,
                Counter=self._counter("AmpStatus"),
            ),
        )

    # ------------------------------------------------------------------ real time

    def run_realtime(self, stop: threading.Event, duration: float | None = None) -> None:
        """Tick on the wall clock with absolute deadlines until ``stop`` is set.

        Sleeps without spinning, so that in one process it leaves the CPU (and the GIL) to the
        host loop; late ticks are caught up so simulated time follows the wall clock.
        """
        t0 = time.perf_counter()
        k = 0
        while not stop.is_set():
            k += 1
            deadline = t0 + k * self.dt
            now = time.perf_counter()
            if deadline > now:
                time.sleep(deadline - now)
            self.step()
            if duration is not None and self.t >= duration:
                return

    def start(self) -> threading.Thread:
        """Run on its own clock in a daemon thread; ``stop()`` ends it."""
        self._stop = threading.Event()
        th = threading.Thread(target=self.run_realtime, args=(self._stop,), daemon=True)
        th.start()
        self._thread = th
        return th

    def stop(self) -> None:
        if getattr(self, "_stop", None) is not None:
            self._stop.set()
            self._thread.join(timeout=2)
