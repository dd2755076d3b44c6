"""The actuator's CAN node, simulated: amplifier, actuator physics and encoder behind the DBC.

The exchange is synchronised (dbc/README.md): every ``AmpCommand`` is a SYNC. The node checks it
(DLC, CRC, counter, range), applies its set-point, advances the physics by one sample time (the
command's ``CyclePeriod``: the loop's sample time) and answers with exactly one ``EncoderPosition``
whose ``SyncCounter`` is the command's ``Counter``. So the node needs no clock of its own to keep
up, and a run is deterministic across processes: the physics only moves with the commands.

The node's own clock (``now`` [s]) only runs its timers: the ``AmpStatus`` and ``Heartbeat``
frames at their DBC cycle times and the watchdog, which disables the output (0 V) when no valid
command arrives within ``watchdog`` seconds; the fault is latched until the host commands the
output disabled and then enables it again (an ``OutputEnable`` 0-to-1 edge).

Two ways to run it: ``step()`` called by the lock-step clock (``now`` advances by ``dt``;
deterministic, as fast as the CPU allows), or ``serve()`` on the wall clock (``hil sim``).
"""

from __future__ import annotations

import heapq
import logging
import threading
import time

import can

from firmware_sim.faults import FaultConfig, FaultInjector
from hil import protocol as P
from hil.bus import drain
from hil.physics import Actuator, AmplifierModel, EncoderModel

LOG = logging.getLogger(__name__)


class PiezoNode:
    """A simulated piezo amplifier + encoder node on ``bus``.

    ``dt`` [s] is the sample time until a command's ``CyclePeriod`` says otherwise (and the
    lock-step timer step); ``min_period`` [s] the shortest command period it advertises in its
    heartbeat (``MinCyclePeriod``): a loop faster than that is refused at start-up.
    """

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
        min_period: float = 1e-4,
        node_id: int = 0,
        axis: str | None = None,
        coupling=None,
    ):
        self.model = model
        self.bus = bus
        codec = codec or P.Codec()
        self.codec = codec if codec.node_id == node_id else codec.for_node(node_id)
        self.node_id = node_id
        if axis is not None and axis not in P.AXES:
            raise ValueError(f"axis {axis!r}: one of {', '.join(P.AXES)}")
        self.axis = axis
        # the voltage the physics see: this node's output plus what the stage's other axes couple
        # in (``firmware_sim.stage``); None: this node alone
        self.coupling = coupling
        self.faults = FaultInjector(faults or FaultConfig())
        self.watchdog = watchdog
        self.min_period = float(min_period)
        self.encoder = EncoderModel(model.encoder, seed=seed)
        self._set_period(float(dt))
        self.dt_timer = float(dt)
        self.version = self.codec.version if version is None else version
        # a version-2 node (the contract before node ids) says version 2's layout
        self.layout_id = P.V2_LAYOUT_ID if self.version == 2 else self.codec.layout_id
        c = self.codec
        self._cmd_id = c.message("AmpCommand").frame_id
        self._dec_cmd = c.fast_decoder("AmpCommand")
        names = c.signal_names("AmpCommand")
        self._i_setpoint = names.index("VoltageSetpoint")
        self._i_enable = names.index("OutputEnable")
        self._i_counter = names.index("Counter")
        self._i_period = names.index("CyclePeriod")
        self._faulty = (faults or FaultConfig()).active
        self._enc_pos = c.fast_encoder("EncoderPosition")
        self._enc_status = c.fast_encoder("AmpStatus")
        self._enc_hb = c.fast_encoder("Heartbeat")
        self._enc_info = c.fast_encoder("NodeInfo") if "NodeInfo" in c.messages else None
        names = [n for n in ("EncoderPosition", "AmpStatus", "Heartbeat", "NodeInfo") if n in c.messages]
        self._ids = {n: c.message(n).frame_id for n in names}
        self._status_period = P.cycle_time(c.db, "AmpStatus")
        self._hb_period = P.cycle_time(c.db, "Heartbeat")
        self.e2e = P.E2EReceiver()
        self.now = 0.0  # the node's timer clock [s]
        self.t = 0.0  # physics time [s]: advances by one sample time per answered command
        self.ticks = 0  # commands answered (= physics steps)
        self.state = P.STATE_DISABLED
        self.fault_code = P.FAULT_NONE
        self.rejected = 0
        self.v_cmd = 0.0
        self.v_out = 0.0
        self.y = self.actuator.step(0.0, 0.0)
        self._enable_prev = 0
        self._last_valid: float | None = None
        self._counters = {k: 0 for k in self._ids}
        self._pending: list = []
        self._seq = 0
        self._frozen_frame: bytes | None = None
        self._next_status = self._status_period
        self._next_hb = 0.0
        self.commands = 0
        self.bus_errors = 0  # failed sends and receives while serving (counted, then served on)
        # frames carry the node's own time on a wall-clock epoch; on the virtual bus the bus must
        # be opened with preserve_timestamps=True for them to survive
        self.wall0 = time.time()

    def _set_period(self, dt: float) -> None:
        """A new sample time: the sampled physics are rebuilt (a new experiment's rate)."""
        self.dt = dt
        self.amp = AmplifierModel(self.model.amplifier, dt)
        self.actuator = Actuator(self.model, dt)

    @staticmethod
    def receive_filters(codec: P.Codec | None = None) -> list[dict]:
        """python-can ``can_filters`` for what the node listens to: the commands."""
        fid = (codec or P.Codec()).message("AmpCommand").frame_id
        return [{"can_id": fid, "can_mask": 0x7FF, "extended": False}]

    # ------------------------------------------------------------------ receive

    def _reject(self, code: int) -> None:
        self.rejected += 1
        if self.state != P.STATE_FAULT:  # a latched fault keeps its own code (e.g. WATCHDOG)
            self.fault_code = code

    def _handle_command(self, data: bytes) -> None:
        """Check and apply one command; every command with a good DLC and CRC is a SYNC."""
        if len(data) != 8:
            self._reject(P.FAULT_BAD_DLC)
            return
        fields = self._dec_cmd(data)
        if fields is None:
            self._reject(P.FAULT_BAD_CRC)
            return
        counter = fields[self._i_counter]
        if self._apply(fields):
            self._last_valid = self.now
            self.commands += 1
        self._sync(fields[self._i_period], counter)

    def _apply(self, fields) -> bool:
        enable = fields[self._i_enable]
        # E2E initial state: a disabled command, the first after the start or after a silence
        # longer than the watchdog sets the counter instead of being checked against it
        if not enable or self._last_valid is None or self.now - self._last_valid > self.watchdog:
            self.e2e.restart(self._cmd_id)
        if not self.e2e.check_counter(self._cmd_id, fields[self._i_counter]):
            self._reject(P.FAULT_BAD_COUNTER)
            return False
        v = fields[self._i_setpoint]
        amp = self.model.amplifier
        if not amp.v_min <= v <= amp.v_max:
            self._reject(P.FAULT_OUT_OF_RANGE)
            return False
        rising = enable and not self._enable_prev
        self._enable_prev = enable
        if not enable:
            if self.state != P.STATE_FAULT or not self.faults.amp_fault(self.t):
                self.state = P.STATE_DISABLED  # a latched fault is cleared by disabling
            self.v_cmd = 0.0
            return True
        if self.state == P.STATE_FAULT:
            if not rising or self.faults.amp_fault(self.t):
                return True  # latched: needs a 0 -> 1 edge of OutputEnable
            self.fault_code = P.FAULT_NONE
        elif self.state == P.STATE_DISABLED and self.fault_code != P.FAULT_NONE and rising:
            self.fault_code = P.FAULT_NONE
        self.state = P.STATE_ENABLED
        self.v_cmd = v
        return True

    def _trip(self, code: int) -> None:
        self.state = P.STATE_FAULT
        self.fault_code = code
        self.v_cmd = 0.0
        self.v_out = 0.0
        self.amp.reset()

    # ------------------------------------------------------------------ the synchronised step

    def _sync(self, period: float, counter: int) -> None:
        """One sample time under the current set-point, then the answer to command ``counter``."""
        if period > 0 and abs(period - self.dt) > 5e-7:
            self._set_period(period)
        t = self.t
        faulty = self._faulty
        if faulty and self.faults.amp_fault(t) and self.state != P.STATE_FAULT:
            self._trip(P.FAULT_AMPLIFIER)
        if self.state == P.STATE_ENABLED:
            self.v_out = self.amp.step(self.v_cmd)
        else:
            self.amp.reset()
            self.v_out = 0.0
        self.t = t = t + self.dt
        self.ticks += 1
        v = self.v_out if self.coupling is None else self.coupling(self)
        self.y = self.actuator.step(v, t)
        if faulty and self.faults.silent(t):
            return
        if faulty and self.faults.frozen(t):
            if self._frozen_frame is None:
                self._frozen_frame = self._position_frame(counter)
            self._queue("EncoderPosition", self._frozen_frame)
        else:
            self._queue("EncoderPosition", self._position_frame(counter))

    def _timers(self) -> None:
        """Watchdog, status and heartbeat at the node's clock ``now``."""
        now = self.now
        if (
            self.state == P.STATE_ENABLED
            and self._last_valid is not None
            and now - self._last_valid > self.watchdog
        ):
            self._trip(P.FAULT_WATCHDOG)
        silent = self._faulty and self.faults.silent(self.t)
        if now >= self._next_status - 1e-9:
            self._next_status += self._status_period * max(
                1, int((now - self._next_status) // self._status_period) + 1
            )
            if not silent:
                self.send_status()
        if now >= self._next_hb - 1e-9:
            self._next_hb += self._hb_period * max(1, int((now - self._next_hb) // self._hb_period) + 1)
            if not silent:
                self.send_heartbeat()
        if self._pending:
            self._flush()

    # ------------------------------------------------------------------ transmit

    def _queue(self, name: str, data: bytes) -> None:
        if not self._faulty:  # straight to the bus
            self.bus.send(
                P.Frame(
                    arbitration_id=self._ids[name],
                    data=data,
                    is_extended_id=False,
                    timestamp=self.wall0 + self.now,
                )
            )
            return
        out = self.faults.outgoing(self.now, data)
        if out is None:
            return
        release, data = out
        self._seq += 1
        heapq.heappush(self._pending, (release, self._seq, self._ids[name], data))
        if release <= self.now:
            self._flush()

    def _flush(self) -> None:
        pending = self._pending
        send = self.bus.send
        while pending and pending[0][0] <= self.now + 1e-12:
            _, _, fid, data = heapq.heappop(pending)
            send(
                P.Frame(arbitration_id=fid, data=data, is_extended_id=False, timestamp=self.wall0 + self.now)
            )

    def _counter(self, name: str) -> int:
        c = self._counters[name]
        self._counters[name] = (c + 1) & 0xF
        return c

    def _position_frame(self, sync_counter: int) -> bytes:
        return self._enc_pos(
            PositionCounts=self.encoder.counts(self.y),
            SignalLost=int(self._faulty and self.faults.signal_lost(self.t)),
            Overspeed=0,
            SyncCounter=sync_counter,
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

    def send_heartbeat(self) -> None:
        self._queue(
            "Heartbeat",
            self._enc_hb(
                ProtocolVersion=self.version,
                LayoutId=self.layout_id,
                MinCyclePeriod=min(0.065535, round(self.min_period, 6)),
                Uptime=min(25.5, round(self.now % 25.6, 1)),
                Counter=self._counter("Heartbeat"),
            ),
        )
        if self.version >= 3 and self._enc_info is not None:  # right after it: who this node is
            self.send_info()

    def send_info(self) -> None:
        enc = self.model.encoder
        self._queue(
            "NodeInfo",
            self._enc_info(  # type: ignore[misc]
                NodeId=self.node_id,
                Axis=P.AXES.index(self.axis) if self.axis is not None else 255,
                MetresPerCount=min(4.294967295e-06, enc.resolution),
                Counter=self._counter("NodeInfo"),
            ),
        )

    # ------------------------------------------------------------------ clocks

    def step(self) -> None:
        """Lock-step: the node's clock advances by ``dt_timer``, then the waiting commands are
        answered and the timers run."""
        self.now += self.dt_timer
        for msg in drain(self.bus):
            if msg.arbitration_id == self._cmd_id:
                self._handle_command(bytes(msg.data))
        self._timers()

    def serve(self, stop: threading.Event, duration: float | None = None) -> None:
        """On the wall clock until ``stop`` is set (or ``duration`` [s] passed): answer each
        command as it arrives, run the timers in between. Blocks in the bus's receive, so it
        leaves the CPU (and the GIL) to others."""
        perf = time.perf_counter
        t0 = perf()
        self.wall0 = time.time()
        cmd_id = self._cmd_id
        recv = self.bus.recv
        while not stop.is_set():
            self.now = now = perf() - t0
            if duration is not None and now >= duration:
                return
            due = self.next_due()
            try:
                msg = recv(max(0.0, due - now))
                self.now = perf() - t0
                while msg is not None:
                    if msg.arbitration_id == cmd_id and not (msg.is_error_frame or msg.is_remote_frame):
                        self._handle_command(bytes(msg.data))
                    msg = recv(0.0)
                self._timers()
            except can.CanError as exc:  # a real node counts a bus error and serves on
                self.bus_errors += 1
                if self.bus_errors == 1 or self.bus_errors % 1000 == 0:
                    LOG.warning("piezo node: CAN error %d while serving: %s", self.bus_errors, exc)

    def next_due(self) -> float:
        """The node's clock [s] at which its next timer is due (status, heartbeat, a delayed
        frame, the watchdog), at most 20 ms ahead: how long serving may wait for a command."""
        due = min(self._next_status, self._next_hb, self.now + 0.02)
        if self._pending:
            due = min(due, self._pending[0][0])
        if self.state == P.STATE_ENABLED and self._last_valid is not None:
            due = min(due, self._last_valid + self.watchdog + 1e-4)
        return due

    run_realtime = serve

    def start(self) -> threading.Thread:
        """Serve on the wall clock in a daemon thread; ``stop()`` ends it."""
        self._stop = threading.Event()
        th = threading.Thread(target=self.serve, args=(self._stop,), daemon=True)
        th.start()
        self._thread = th
        return th

    def stop(self) -> None:
        if getattr(self, "_stop", None) is not None:
            self._stop.set()
            self._thread.join(timeout=2)
