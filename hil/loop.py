"""The fixed-rate HIL loop: one exchange per tick over CAN, the same code on the simulator and a rig.

The exchange is synchronised (dbc/README.md): each ``AmpCommand`` is a SYNC that the node answers
with one ``EncoderPosition`` carrying the command's counter in ``SyncCounter``. Each tick: take the
answer to the previous tick's command (waiting up to the clock's ``answer_wait`` for it), compute
``u = u_ff + u_fb`` (clipped to the amplifier range), send the command. So y[k] answers u[k-1]
(a recording's ``y_lag_samples`` is 1) whatever the host's and the node's clocks do. The clock is
a seam: ``RealTimeClock`` (absolute deadlines, precise sleep then a short spin, missed ticks
skipped and counted, never sent in a burst) or ``LockStepClock`` (steps a simulated node
synchronously: deterministic, as fast as the CPU allows).

A tick without its answer (lost, late, stale, duplicated or rejected) holds the feedback output
and goes on with the feedforward; more than ``stale_ticks`` in a row is a stale encoder. Only the
node's frames are taken (receive filters where the bus has them; the host's own echo is never
counted or used). At start-up the node's heartbeat must show this DBC's protocol version and
``LayoutId`` and a ``MinCyclePeriod`` no longer than the loop's period.

Safety: a stale encoder, an amplifier fault, a non-finite value, a bus error, a protocol mismatch,
an unstable loop or an error beyond the stroke (``hil.safety``), SIGINT, SIGTERM or SIGHUP
(``hil.signals``) and any unexpected error stop the loop with a typed ``LoopError`` (or
``BusError``) and its name in ``stats.stop_reason``; on every exit path the output is commanded to
0 V and disabled first, then the recording is closed.
"""

from __future__ import annotations

import collections
import gc
import math
import time

import can
import numpy as np

from hil import protocol as P
from hil import seams
from hil.bus import drain
from hil.clocks import Clock, LockStepClock, RealTimeClock
from hil.errors import (
    AmplifierFault,
    BadInput,
    BusError,
    EncoderScale,
    ErrorBound,
    Interrupted,
    LoopError,
    LoopStalled,
    NodeDisabled,
    NodeNotFound,
    NodeTooSlow,
    NonFiniteValue,
    ProtocolMismatch,
    RecordingFailed,
    SecondHost,
    SecondNode,
    StaleEncoder,
    StatusLost,
    UnexpectedStop,
    Unstable,
)
from hil.hysteresis import warm_up
from hil.safety import ScaleCheck, Watchdog
from hil.signals import STOP, signal_name
from hil.stats import FRAME_BITS, FRAME_BITS_WORST, LoopStats, _pct

__all__ = [
    "HilLoop",
    "Clock",
    "LockStepClock",
    "RealTimeClock",
    "LoopStats",
    "FRAME_BITS",
    "FRAME_BITS_WORST",
    "LoopError",
    "StaleEncoder",
    "LoopStalled",
    "AmplifierFault",
    "NonFiniteValue",
    "ProtocolMismatch",
    "NodeNotFound",
    "NodeTooSlow",
    "SecondNode",
    "SecondHost",
    "NodeDisabled",
    "StatusLost",
    "Interrupted",
    "Unstable",
    "ErrorBound",
    "EncoderScale",
    "RecordingFailed",
    "UnexpectedStop",
    "node_filters",
]


STALE_MAX_S = 1.0  # s: the longest stale limit accepted (beyond it the loop would run open)
STALL_S = 0.05  # s: a stall of the loop itself longer than this (or the stale limit) stops it
HANDSHAKE_ANSWERS = 5  # exchanges in a row, output disabled, before the run starts
SECOND_ANSWERS = 20  # commands answered twice within SECOND_WINDOW commands: a second node
SECOND_WINDOW = 100
STATUS_CYCLES = 10  # AmpStatus cycles (10 ms) without a valid one that stop a run: 100 ms
HEARTBEAT_CYCLES = 3  # Heartbeat cycles (100 ms) likewise: 300 ms
LISTEN_S = 0.02  # start-up listens this long (at least 3 ticks) before its first command
DISABLED_STATUSES = 2  # AmpStatus frames in a row saying DISABLED while driven: NodeDisabled
STALE_TIME_S = 0.010  # the default stale limit: 10 ms without a valid answer, at least 5 ticks


def default_stale_ticks(dt: float) -> int:
    """The default stale limit at period ``dt`` [s]: the ticks in ``STALE_TIME_S`` (at least 5).
    A time, not a tick count: an operating system (or a virtual machine's host) can stall a
    process for several milliseconds, whatever the loop rate, and a piezo on its feedforward
    with the feedback held is safe for that long; 5 ticks at 2 kHz (2.5 ms) was not."""
    return _ticks_in(STALE_TIME_S, dt)


def _ticks_in(seconds: float, dt: float) -> int:
    """The ticks of period ``dt`` in ``seconds`` (rounded up), at least 5."""
    return max(5, math.ceil(seconds / dt - 1e-9))


def max_stale_ticks(dt: float) -> int:
    """The most ticks without a fresh measurement a run may be allowed: those in ``STALE_MAX_S``."""
    return _ticks_in(STALE_MAX_S, dt)


def check_stale_ticks(stale_ticks: int | None, dt: float) -> None:
    """Refuse a stale limit below 0 or beyond ``max_stale_ticks`` (``None``: the default)."""
    most = max_stale_ticks(dt)
    if stale_ticks is not None and not 0 <= stale_ticks <= most:
        raise BadInput(
            f"--stale-ticks must be 0 to {most} (the ticks in {STALE_MAX_S:g} s at {1 / dt:g} Hz), "
            f"got {stale_ticks}: longer without a measurement is an open loop"
        )


def node_filters(codec: P.Codec | None = None) -> list[dict[str, int | bool]]:
    """python-can ``can_filters`` for the host: the node's frames, and commands (another host's
    are noticed; the host's own echo, on a bus that returns it, is told apart and dropped)."""
    c = codec or P.Codec()
    names = ("AmpStatus", "EncoderPosition", "Heartbeat", "AmpCommand")
    return [{"can_id": c.message(n).frame_id, "can_mask": 0x7FF, "extended": False} for n in names]


class HilLoop:
    """Feedforward plus feedback over CAN at a fixed rate.

    ``reference`` holds ``y_ref`` [m] per tick; ``feedforward.step(y_ref) -> u_ff`` [V];
    ``feedback.step(e) -> u_fb`` [V] with ``feedback.limit`` for anti-windup.
    ``resolution`` is the encoder's metres per count (from the host's model file).
    ``preview``: the feedforward sees the reference ``preview`` ticks ahead, compensating the
    loop's own delay (the command of tick k is measured at tick k+1).
    """

    def __init__(
        self,
        bus: can.BusABC,
        clock: Clock,
        reference: np.ndarray,
        feedforward: seams.Feedforward,
        feedback: seams.Feedback,
        *,
        v_min: float,
        v_max: float,
        resolution: float,
        codec: P.Codec | None = None,
        recorder: seams.Recorder | None = None,
        canlog: seams.CanLogger | None = None,
        stale_ticks: int | None = None,
        bitrate: float = 1e6,
        require_heartbeat: bool = True,
        preview: int = 1,
        watchdog: Watchdog | None = None,
        bus_name: str | None = None,
        scale_check: ScaleCheck | None = None,
        scored_from: int = 0,
    ) -> None:
        self.bus = bus
        self.clock = clock
        self.reference = np.asarray(reference, float)
        self.ff = feedforward
        self.fb = feedback
        self.v_min, self.v_max = float(v_min), float(v_max)
        self.res = float(resolution)
        self.codec = codec or P.Codec()
        self.recorder = recorder
        self.canlog = canlog
        check_stale_ticks(stale_ticks, clock.dt)
        self.stale_ticks = default_stale_ticks(clock.dt) if stale_ticks is None else int(stale_ticks)
        self.bitrate = bitrate
        self.require_heartbeat = require_heartbeat
        self.preview = int(preview)
        self.watchdog = watchdog or Watchdog(clock.dt)
        self.scale_check = scale_check  # None: the encoder scale is not checked
        if scored_from < 0:
            raise BadInput(f"scored_from must be a tick >= 0, got {scored_from}")
        self.scored_from = int(scored_from)  # the tracking-error figures start at this tick
        self.bus_name = bus_name or str(getattr(bus, "channel_info", "the bus"))
        c = self.codec
        self._id_cmd = c.message("AmpCommand").frame_id
        self._id_enc = c.message("EncoderPosition").frame_id
        self._id_status = c.message("AmpStatus").frame_id
        self._id_hb = c.message("Heartbeat").frame_id
        self._enc_cmd = c.fast_encoder("AmpCommand")
        self._dec_enc = c.fast_decoder("EncoderPosition")
        self._dec_status = c.fast_decoder("AmpStatus")
        self._dec_hb = c.fast_decoder("Heartbeat")
        self._i_counts = c.signal_names("EncoderPosition").index("PositionCounts")
        self._i_lost = c.signal_names("EncoderPosition").index("SignalLost")
        self._i_over = c.signal_names("EncoderPosition").index("Overspeed")
        self._i_enc_ctr = c.signal_names("EncoderPosition").index("Counter")
        self._i_sync = c.signal_names("EncoderPosition").index("SyncCounter")
        names = c.signal_names("AmpStatus")
        self._i_state, self._i_fault = names.index("State"), names.index("FaultCode")
        self._i_rejected = names.index("RejectedCount")
        self._i_st_ctr = names.index("Counter")
        names = c.signal_names("Heartbeat")
        self._i_ver, self._i_layout = names.index("ProtocolVersion"), names.index("LayoutId")
        self._i_minp = names.index("MinCyclePeriod")
        self._i_hb_ctr = names.index("Counter")
        self.e2e = P.E2EReceiver()
        self._counter = 0
        self._expect = -1  # SyncCounter of the answer this tick waits for (-1: none)
        self._answered = -1  # SyncCounter of the last answer taken
        self._own: collections.deque[bytes] = collections.deque(maxlen=16)  # the last commands sent
        self._dec_cmd = c.fast_decoder("AmpCommand")
        self._enabled_at = -1  # commands sent when the first enabled one went out
        self._disabled_seen = 0  # AmpStatus frames in a row saying DISABLED while driven
        self._status_commands = max(2, round(2 * P.cycle_time(c.db, "AmpStatus") / clock.dt))
        # supervision: a valid AmpStatus within 10 of its cycles, a valid Heartbeat within 3 (in
        # commands sent, so lock-step and real time alike), else the node's state is unknown
        self._status_at = self._heartbeat_at = 0
        self._status_limit = math.ceil(STATUS_CYCLES * P.cycle_time(c.db, "AmpStatus") / clock.dt)
        self._heartbeat_limit = math.ceil(HEARTBEAT_CYCLES * P.cycle_time(c.db, "Heartbeat") / clock.dt)
        self._last_status: tuple[float, ...] | None = None
        self._sent = 0  # commands sent
        self._answered_at = 0  # commands sent when that answer was taken
        self._best_streak = 0  # the most start-up answers in a row
        self.second_answers = 0  # commands answered a second time before the next command
        self._second_recent = self._second_since = 0  # of them, in the current window
        self._sent_stamp = 0.0  # time stamp of the last command sent
        self._period = min(0.065535, round(clock.dt, 6))
        self.node_min_period: float | None = None
        self.seen: dict[str, int] = {}  # frames per kind, for the handshake's error
        self.bad: dict[tuple[str, str], int] = {}  # (frame name, reason): rejected frames, ditto
        self.answers = 0  # valid answers taken during the handshake
        self.heartbeat_seen = False
        self.counts: int | None = None
        self.enabled = False  # commands with OutputEnable = 1 sent (amplifier faults count from then)
        self.enc_time = 0.0
        self.enc_arrival = 0.0
        self.frames = 0
        self.stats = LoopStats()
        self.errors = np.empty(0)  # tracking error [m] per tick, after a run
        self.stopped_safely = False

    # ------------------------------------------------------------------ frames

    def _send(self, volts: float, enable: int) -> None:
        c = self._counter
        data = self._enc_cmd(VoltageSetpoint=volts, OutputEnable=enable, CyclePeriod=self._period, Counter=c)
        self._counter = (c + 1) & 0xF
        msg = P.Frame(
            arbitration_id=self._id_cmd,
            data=data,
            is_extended_id=False,
            is_rx=False,  # sent from here: the CAN log marks it so
            timestamp=self.clock.stamp(self.enc_time),  # the encoder-to-command latency's end
        )
        try:
            self.bus.send(msg)
        except Exception as exc:
            raise BusError(f"CAN send on {self.bus_name} failed: {exc}") from exc
        self._expect = c
        self._own.append(data)
        self._sent += 1
        self._sent_stamp = msg.timestamp
        self.frames += 1
        if self.canlog is not None:
            self.canlog(msg)

    def _receive(self) -> bool:
        """Process waiting frames; True when the answer to the last command arrived (valid)."""
        fresh = False
        handle = self._handle
        for msg in drain(self.bus):
            fresh = handle(msg) or fresh
        wait = self.clock.answer_wait
        if not fresh and wait > 0 and self._expect >= 0:
            fresh = self._await_answer(wait)
        return fresh

    def _await_answer(self, wait: float) -> bool:
        """Block up to ``wait`` [s] for the answer to the last command."""
        perf = time.perf_counter
        end = perf() + wait
        recv = self.bus.recv
        while True:
            left = end - perf()
            if left <= 0:
                return False
            try:
                msg = recv(left)
            except can.CanError as exc:
                raise BusError(f"CAN receive on {self.bus_name} failed: {exc}") from exc
            if msg is None:
                return False
            if not (msg.is_error_frame or msg.is_remote_frame) and self._handle(msg):
                return True

    def _handle(self, msg: can.Message) -> bool:
        """One received frame; True when it is the valid answer to the last command."""
        fid = msg.arbitration_id
        if fid == self._id_cmd:
            data = bytes(msg.data)
            if data in self._own or self._dec_cmd(data) is None:
                return False  # the host's own echo (a bus that returns it), or noise: never counted
            if self.canlog is not None:
                self.canlog(msg)  # the other host's command: the reason for the stop, in the log
            raise SecondHost(
                f"another host sends commands on {self.bus_name} (an AmpCommand this loop did not "
                "send): two loops would drive one node; stop the other one"
            )
        self.frames += 1
        if self.canlog is not None:
            self.canlog(msg)
        e2e = self.e2e
        if fid == self._id_enc:
            f = self._dec_enc(msg.data)
            if f is None:
                self._reject("EncoderPosition", "crc" if len(msg.data) == 8 else "dlc")
            elif f[self._i_sync] == self._answered and self._expect < 0:
                self._second_answer()  # answered already, and no command since: another node
            elif not e2e.check_counter(fid, f[self._i_enc_ctr]):
                self._tally("EncoderPosition", "counter")
            elif f[self._i_sync] != self._expect:
                # the counter has 4 bits: one naming the last answered command 8 or more commands
                # after its answer is a late answer 16 commands old, not a duplicate
                again = f[self._i_sync] == self._answered and self._sent - self._answered_at < 8
                self._reject("EncoderPosition", "duplicate" if again else "stale")
            elif f[self._i_lost] or f[self._i_over]:
                self._reject("EncoderPosition", "encoder_flag")
            else:
                self.counts = f[self._i_counts]
                self.enc_time = msg.timestamp  # the node's (or the interface's) stamp
                self.enc_arrival = time.perf_counter()
                self._answered, self._expect = self._expect, -1
                self._answered_at = self._sent
                return True
            return False
        if fid == self._id_status:
            self.seen["status"] = self.seen.get("status", 0) + 1
            f = self._dec_status(msg.data)
            if f is None:
                self._reject("AmpStatus", "crc" if len(msg.data) == 8 else "dlc")
            elif not e2e.check_counter(fid, f[self._i_st_ctr]):
                self._tally("AmpStatus", "counter")
            else:
                self._status_at = self._sent  # supervised: the node's state is known
                self._last_status = f
                if f[self._i_state] == P.STATE_FAULT and self.enabled:
                    code = int(f[self._i_fault])
                    name = _fault_name(self.codec, code)
                    raise AmplifierFault(f"amplifier reports a fault: {name} (code {code})")
                if (
                    f[self._i_state] == P.STATE_DISABLED
                    and self.enabled
                    and self._sent - self._enabled_at > self._status_commands
                ):
                    self._disabled_seen += 1
                    if self._disabled_seen >= DISABLED_STATUSES:
                        raise NodeDisabled(
                            f"the node on {self.bus_name} reports its output DISABLED while this loop "
                            "drives it (another host sending disabled commands, or the node disabled itself)"
                        )
                else:
                    self._disabled_seen = 0
            return False
        if fid == self._id_hb:
            self.seen["heartbeat"] = self.seen.get("heartbeat", 0) + 1
            f = self._dec_hb(msg.data)
            if f is None:
                self._reject("Heartbeat", "crc" if len(msg.data) == 8 else "dlc")
                return False
            if not e2e.check_counter(fid, f[self._i_hb_ctr]):
                self._tally("Heartbeat", "counter")  # counted like the other frames' and not used
                return False
            self._check_heartbeat(f)
            self._heartbeat_at = self._sent
            return False
        self.seen["other"] = self.seen.get("other", 0) + 1
        return False

    def _supervision_lost(self) -> None:
        """No valid AmpStatus (or Heartbeat) for longer than its limit: the node's fault and enable
        state are unknown, so its AmplifierFault and NodeDisabled guards would be blind."""
        dt = self.clock.dt
        for frame, at, limit, cycles in (
            ("AmpStatus", self._status_at, self._status_limit, STATUS_CYCLES),
            ("Heartbeat", self._heartbeat_at, self._heartbeat_limit, HEARTBEAT_CYCLES),
        ):
            n = self._sent - at
            if n > limit:
                seen = self.seen.get("status" if frame == "AmpStatus" else "heartbeat", 0)
                bad = self._failed(frame)
                raise StatusLost(
                    f"no valid {frame} from the node on {self.bus_name} for {n * dt * 1e3:.0f} ms "
                    f"(more than {cycles} of its cycles; {seen} seen in all"
                    + (f": {bad}" if bad else "")
                    + "): its fault and enable state are unknown"
                )

    def _second_answer(self) -> None:
        """A second answer to the command just answered, before the next command went out:
        another node (a second simulator, a second amplifier on this bus and port) answers
        too, and the positions of two actuators would be mixed. A node repeating a frozen frame
        repeats it after the next command, not here. A few are tolerated (a very late answer can
        carry the current SyncCounter after its 4-bit wrap); many stop the run."""
        self._reject("EncoderPosition", "second_answer")
        self.second_answers += 1
        if self._sent - self._second_since > SECOND_WINDOW:  # a new window of 100 commands
            self._second_since, self._second_recent = self._sent, 0
        self._second_recent += 1
        if self._second_recent > SECOND_ANSWERS:
            raise SecondNode(
                f"more than one node answers on {self.bus_name}: {self._second_recent} of the last "
                f"{self._sent - self._second_since + 1} commands were answered twice "
                f"({self.second_answers} in all; two simulators or two amplifiers on one bus and port?)"
            )

    def _reject(self, frame: str, reason: str) -> None:
        """A received frame not used: tallied by reason (the statistics) and by frame."""
        self.e2e.reject(reason)
        self._tally(frame, reason)

    def _tally(self, frame: str, reason: str) -> None:
        key = (frame, reason)
        self.bad[key] = self.bad.get(key, 0) + 1

    def _check_heartbeat(self, f: tuple[float, ...]) -> None:
        ver, lid = int(f[self._i_ver]), int(f[self._i_layout])
        c = self.codec
        if ver != c.version or lid != c.layout_id:
            raise ProtocolMismatch(
                f"the piezo node on {self.bus_name} speaks protocol version {ver} (LayoutId {lid}), "
                f"this host's DBC {c.version} (LayoutId {c.layout_id}): refusing to drive it"
            )
        mp = float(f[self._i_minp])
        self.node_min_period = self.stats.node_min_period_s = mp
        dt = self.clock.dt
        if mp > dt + 5e-7:
            raise NodeTooSlow(
                f"the piezo node on {self.bus_name} answers commands no faster than every "
                f"{mp * 1e3:.3f} ms (its MinCyclePeriod, {1 / mp:.0f} Hz); this loop runs at "
                f"{1 / dt:.0f} Hz ({dt * 1e3:.3f} ms): lower the rate or use a faster node"
            )
        self.heartbeat_seen = True

    # ------------------------------------------------------------------ run

    def connect(self) -> None:
        """Wait (output disabled) for the node's heartbeat and a first encoder frame."""
        warm_up()
        # the long first collection now, not between the handshake and tick 0 (``_run`` then
        # only looks at what is newer); the exchange keeps going until the loop starts
        if self.clock.deadlines:
            gc.collect()
        gc.freeze()
        try:
            self._handshake()
        except BaseException:
            gc.unfreeze()
            raise

    def _handshake(self) -> None:
        clock = self.clock
        clock.start()
        budget = clock.handshake_budget()
        # listen before talking: another host's commands are found before this one sends any
        for _ in range(max(3, math.ceil(LISTEN_S / clock.dt))):
            self._receive()
            clock.wait()
        streak = 0  # answers in a row: one stale answer matching by its counter's wrap is not enough
        for _ in range(budget):
            got = self._receive()
            self.answers += got
            streak = streak + 1 if got else 0
            self._best_streak = max(self._best_streak, streak)
            if self.heartbeat_seen and self._last_status is not None and streak >= HANDSHAKE_ANSWERS:
                if self.second_answers:  # before anything is driven
                    raise SecondNode(
                        f"more than one node answers on {self.bus_name}: {self.second_answers} of "
                        f"{self.answers} start-up commands were answered twice (two simulators or two "
                        "amplifiers on one bus and port?)"
                    )
                self._send(0.0, 0)  # the SYNC that tick 0 takes the answer to
                return
            self._send(0.0, 0)
            clock.wait()
        raise NodeNotFound(
            f"{self._missing()} from the piezo node on {self.bus_name} after {budget} commands "
            f"({budget * clock.dt:.1f} s); frames seen: {self._frames_seen()}"
        )

    def _missing(self) -> str:
        """What the handshake did not get: a valid heartbeat, a valid answer, or both."""
        missing = []
        if not self.heartbeat_seen:
            n = self.seen.get("heartbeat", 0)
            # a heartbeat that decodes is checked at once (ProtocolMismatch, NodeTooSlow): the
            # ones seen here all failed their CRC or DLC
            missing.append(
                f"no valid Heartbeat ({n} seen: {self._failed('Heartbeat')})" if n else "no Heartbeat"
            )
        if self._last_status is None:
            n = self.seen.get("status", 0)
            missing.append(
                f"no valid AmpStatus ({n} seen: {self._failed('AmpStatus')})" if n else "no AmpStatus"
            )
        if self.counts is None:
            missing.append("no valid answer to a command (EncoderPosition)" + self._node_complaint())
        elif self._best_streak < HANDSHAKE_ANSWERS:
            missing.append(
                f"no {HANDSHAKE_ANSWERS} valid answers in a row (EncoderPosition; at most "
                f"{self._best_streak})"
            )
        return " and ".join(missing)

    def _node_complaint(self) -> str:
        """What the node's own AmpStatus says of this host's commands, when it rejects them."""
        f = self._last_status
        if f is None or not f[self._i_rejected]:
            return ""
        code = int(f[self._i_fault])
        return (
            f"; the node's AmpStatus says FaultCode {_fault_name(self.codec, code)} ({code}), "
            f"RejectedCount {int(f[self._i_rejected])}: it rejects this host's commands"
        )

    def _failed(self, frame: str) -> str:
        """``frame``'s rejections by reason, e.g. ``15 failed the CRC``; empty when none."""
        bad = sorted((r, n) for (f, r), n in self.bad.items() if f == frame)
        return ", ".join(f"{n} {_REASONS.get(r, r)}" for r, n in bad)

    def _frames_seen(self) -> str:
        """Each of the node's frames: how many came, and why the rejected ones were."""
        enc = self.answers + sum(n for (f, _), n in self.bad.items() if f == "EncoderPosition")
        parts = []
        for frame, n in (
            ("Heartbeat", self.seen.get("heartbeat", 0)),
            ("EncoderPosition", enc),
            ("AmpStatus", self.seen.get("status", 0)),
        ):
            why = [f"{self.answers} valid answers"] if frame == "EncoderPosition" else []
            why += [self._failed(frame)] if self._failed(frame) else []
            parts.append(f"{frame} {n}" + (f" ({'; '.join(why)})" if why else ""))
        return ", ".join(parts) + f", {self.seen.get('other', 0)} of other ids"

    def run(self) -> LoopStats:
        """Run the whole reference; always ends with 0 V and the output disabled, and the
        recording closed with the true ``stop_reason``."""
        stop = self._stop = STOP
        with stop.installed():
            try:
                if self.require_heartbeat:
                    self.connect()  # output disabled: a signal here raises at once
                with stop.deferred():  # output driven: a signal stops at the next tick boundary
                    self._run()
            except KeyboardInterrupt:
                self.stats.stop_reason = "interrupted: SIGINT"
                raise Interrupted("stopped by Ctrl-C; output at 0 V and disabled") from None
            except Interrupted as exc:
                self.stats.stop_reason = f"interrupted: {signal_name(stop.signum)}"
                raise exc from None
            except (LoopError, BusError) as exc:
                self.stats.stop_reason = f"{type(exc).__name__}: {exc}"
                raise
            except Exception as exc:  # noqa: BLE001 - whatever it is, the output goes to 0 V first
                failed = (getattr(self.recorder, "failed", None), getattr(self.canlog, "failed", None))
                if any(exc is f for f in failed if f is not None):  # a row or frame not written: a full disk
                    self.stats.stop_reason = f"RecordingFailed: {exc}"
                    raise RecordingFailed(
                        f"{exc}; what was written before it is kept; output at 0 V and disabled"
                    ) from None
                self.stats.stop_reason = f"UnexpectedStop: {type(exc).__name__}: {exc}"
                raise UnexpectedStop(f"{type(exc).__name__}: {exc}; output at 0 V and disabled") from exc
            finally:
                s = self.stats
                s.rt_priority = getattr(self.clock, "priority", None)
                if not s.ticks:  # stopped before tick 0: what the start-up rejected still counts
                    s.rejected = dict(self.e2e.rejected)
                    s.rejected_total = self.e2e.total_rejected
                with stop.deferred():
                    try:
                        self.safe_stop()
                    finally:
                        self.clock.stop()  # e.g. the thread's real-time priority undone
        return self.stats

    def safe_stop(self) -> None:
        """Command 0 V, disabled, and let it reach the node; never raises."""
        try:
            if not self._sent:  # it never commanded the node (e.g. another host found first):
                self.stopped_safely = True  # nothing of this loop to undo, and no one to disturb
                return
            for _ in range(3):
                self._send(0.0, 0)
                self.clock.settle()
            self.stopped_safely = True
            if self.canlog is not None:  # the node's answers to them, and its last status: logged
                for msg in drain(self.bus):
                    if msg.arbitration_id != self._id_cmd:
                        self.canlog(msg)
        except Exception as exc:  # the bus may be the thing that failed
            if self.stats.stop_reason == "completed":
                self.stats.stop_reason = f"could not command 0 V: {exc}"
        finally:
            # the feedforward's saturated ticks (the PI inverse's, or the augmented feedforward's
            # own), counted before the statistics go to the sidecar
            inv = getattr(self.ff, "inverse", self.ff)
            saturated = getattr(inv, "saturated", None)
            if saturated is not None:
                self.stats.ff_saturated = int(saturated)
            try:
                if self.recorder is not None:
                    self.recorder.close(statistics=self.stats.as_dict())
            finally:  # the CAN log is closed (its last frames written) even if the recording failed
                if self.canlog is not None:
                    try:
                        self.canlog.close()
                    except OSError as exc:  # a full disk: the stop's own error, if any, stands
                        if self.stats.stop_reason == "completed":
                            self.stats.stop_reason = f"RecordingFailed: {exc}"
                            raise RecordingFailed(f"{exc}; the frames before it are kept") from None

    def _run(self) -> None:
        ref = self.reference
        n = ref.size
        ahead = np.concatenate([ref[self.preview :], np.full(min(self.preview, n), ref[-1])])
        prime = getattr(self.ff, "prime", None)  # a feedforward with a preview: the reference's start
        if prime is not None and n:
            prime(np.concatenate([ref[: self.preview], np.full(max(0, self.preview - n), ref[-1])]))
        # a feedforward that knows the sensor's error corrects the measurement before the feedback
        correct = getattr(self.ff, "correct_measurement", None)
        dt = self.clock.dt
        ff_step, fb = self.ff.step, self.fb
        fb_step = fb.step
        v_min, v_max, res = self.v_min, self.v_max, self.res
        q = self.codec.message("AmpCommand").get_signal_by_name("VoltageSetpoint").scale
        rec = self.recorder.write if self.recorder is not None else None
        stale_limit = self.stale_ticks
        # the loop's own stall: the stale limit, but never below the contract's 50 ms watchdog (a
        # shorter one the node rides through holding its output, as it does a lost frame)
        stall_limit = max(stale_limit, math.ceil(STALL_S / dt))
        # a node stepped in this thread (the in-process simulator) stalls with it and steps the
        # ticks it missed: nothing ran unwatched
        watch_stall = getattr(self.clock, "on_tick", None) is None
        status_limit, heartbeat_limit = self._status_limit, self._heartbeat_limit
        t_start = np.zeros(n)
        t_done = np.zeros(n)
        t_begin = np.zeros(n)
        latency = np.zeros(n)
        answer = np.full(n, np.nan)  # command sent to its answer's arrival [s] (frame stamps)
        executed = np.zeros(n, dtype=bool)
        fresh = np.zeros(n, dtype=bool)
        err = np.zeros(n)
        cmd = np.zeros(n)  # the commands, for the scale check
        scale = self.scale_check
        check_at = scale.first if scale is not None else n  # the next tick the scale check runs at
        perf = time.perf_counter
        clock = self.clock
        stop = self._stop
        wd = self.watchdog
        wd_clipped = wd.clipped
        e_max = wd.error_bound
        # no garbage-collector pauses inside the loop: the tick allocates no reference cycles
        gc_was_enabled = gc.isenabled()
        age = 0
        clipped = 0
        frames0 = self.frames
        cpu0 = wall0 = 0.0  # process CPU and wall clock at the first tick [s]
        try:
            if clock.deadlines:
                gc.collect()
            gc.freeze()
            gc.disable()
            clock.start()
            cpu0, wall0 = time.process_time(), perf()
            k_prev = -1
            while True:
                k = clock.wait()
                # a signal during the last wait stops the run too: never reported as completed
                if stop.signum is not None:
                    raise Interrupted(f"stopped by {signal_name(stop.signum)}; output at 0 V and disabled")
                if k >= n:
                    break
                if k - k_prev > stall_limit + 1 and watch_stall:  # skipped: this process did not run
                    raise LoopStalled(
                        f"the loop did not run for {k - k_prev - 1} ticks "
                        f"({(k - k_prev - 1) * dt * 1e3:.1f} ms; its process stalled), more than the "
                        f"limit of {stall_limit} ({stall_limit * dt * 1e3:g} ms): the actuator was not "
                        "commanded meanwhile (a node keeping the contract's 50 ms watchdog has disabled it)"
                    )
                k_prev = k
                t0 = perf()
                got = self._receive()
                sent = self._sent
                if sent - self._status_at > status_limit or sent - self._heartbeat_at > heartbeat_limit:
                    self._supervision_lost()
                age = 0 if got else age + 1
                if age > stale_limit:
                    raise StaleEncoder(
                        f"no valid encoder frame for {age} ticks in a row ({age * dt * 1e3:.1f} ms), "
                        f"more than the limit of {stale_limit} (that many held the feedback and are "
                        "recorded stale, the next stopped the run); "
                        f"rejected so far: {dict(self.e2e.rejected)}"
                        + (
                            f"; {self.second_answers} commands answered twice: another node on the bus?"
                            if self.second_answers
                            else ""
                        )
                    )
                y = self.counts * res  # type: ignore[operator]  # set by connect()
                if correct is not None:
                    y = correct(y)
                y_ref = ref[k]
                e = y_ref - y
                if e > e_max or e < -e_max:
                    wd.error(k, e)
                # without a fresh measurement the feedback holds its output; feedforward goes on
                u_fb = fb_step(e) if got else fb.u_prev
                fresh[k] = got
                if got:
                    answer[k] = self.enc_time - self._sent_stamp
                u_ff = ff_step(ahead[k])
                u = u_ff + u_fb
                if not (u == u and abs(u) < math.inf):
                    raise NonFiniteValue(f"non-finite command at t={k * dt:.4f} s: u_ff={u_ff}, u_fb={u_fb}")
                if u > v_max:
                    u = v_max
                    fb.limit(u - u_ff)
                    clipped += 1
                    wd_clipped(k, 1)
                elif u < v_min:
                    u = v_min
                    fb.limit(u - u_ff)
                    clipped += 1
                    wd_clipped(k, -1)
                self._send(u, 1)
                if not self.enabled:
                    self._enabled_at = self._sent
                self.enabled = True
                u = round(u / q) * q  # the voltage as the frame carries it: what is recorded
                t1 = perf()
                t_start[k] = clock.t_tick
                t_done[k] = t1
                t_begin[k] = t0
                latency[k] = t1 - self.enc_arrival
                executed[k] = True
                err[k] = e
                if rec is not None:
                    rec(k * dt, u, y, y_ref, e, u_ff, u_fb, 1.0 if got else 0.0)
                cmd[k] = u
                if k >= check_at:  # a few ticks of the first second only
                    y_k = ref[: k + 1] - err[: k + 1]
                    check_at = scale.at(k, cmd, y_k, fresh, executed)  # type: ignore[union-attr]
        finally:
            wall = perf() - wall0 if wall0 else 0.0
            if wall > 0:
                self.stats.cpu_pct = 100.0 * (time.process_time() - cpu0) / wall
            if gc_was_enabled:
                gc.enable()
            gc.unfreeze()
            self.errors = np.where(executed, err, np.nan)  # per tick; NaN where a tick was missed
            self._finish_stats(t_start, t_begin, t_done, latency, executed, fresh, err, clipped, frames0)
            ans = answer[executed & fresh & ~np.isnan(answer)] * 1e6
            self.stats.answer_p50_us, self.stats.answer_p99_us = _pct(ans, 50), _pct(ans, 99)

    def _finish_stats(
        self,
        t_start: np.ndarray,
        t_begin: np.ndarray,
        t_done: np.ndarray,
        latency: np.ndarray,
        executed: np.ndarray,
        fresh: np.ndarray,
        err: np.ndarray,
        clipped: int,
        frames0: int,
    ) -> None:
        s = self.stats
        dt = self.clock.dt
        idx = np.flatnonzero(executed)
        s.ticks = int(idx.size)
        s.stale_ticks = int(np.count_nonzero(executed & ~fresh))
        s.missed = min(int(self.clock.missed), executed.size - s.ticks)  # none past the end
        s.clipped = clipped
        s.rejected = dict(self.e2e.rejected)
        s.rejected_total = self.e2e.total_rejected
        if s.ticks + s.missed:
            s.missed_pct = 100.0 * s.missed / (s.ticks + s.missed)
        if idx.size < 2:
            return
        ts = t_start[idx]
        span = ts[-1] - ts[0]
        s.duration_s = float(span)
        s.rate_hz = float((idx.size - 1) / span) if span > 0 else 0.0
        # period jitter: deviation of consecutive executed ticks from their nominal spacing
        nominal = np.diff(idx) * dt
        jit = np.abs(np.diff(ts) - nominal) * 1e6
        s.jitter_p50_us, s.jitter_p99_us = _pct(jit, 50), _pct(jit, 99)
        s.jitter_max_us = float(jit.max())
        comp = (t_done[idx] - t_begin[idx]) * 1e6
        s.compute_p50_us, s.compute_p99_us = _pct(comp, 50), _pct(comp, 99)
        lat = latency[executed & fresh] * 1e6  # a tick without a fresh answer measures an old frame
        s.latency_p50_us, s.latency_p99_us = _pct(lat, 50), _pct(lat, 99)
        sim_time = (idx[-1] - idx[0] + 1) * dt
        # the frames of the run both ways, the recorder's own (LoopStatus) included: what the bus carried
        sent_by_recorder = int(getattr(self.recorder, "sent", 0))
        s.frames_per_s = float((self.frames - frames0 + sent_by_recorder) / sim_time)
        s.bus_load_base_bps = float(self.bitrate)
        s.bus_load_pct = 100.0 * s.frames_per_s * FRAME_BITS / self.bitrate
        s.bus_load_worst_pct = 100.0 * s.frames_per_s * FRAME_BITS_WORST / self.bitrate
        # tracking error over the ticks with a fresh measurement (a held one is not a measurement),
        # from ``scored_from`` on (a prefix such as ``--demag``'s sine is not the trajectory judged)
        s.scored_from_tick = self.scored_from
        scored = executed & fresh
        scored[: self.scored_from] = False
        e = err[scored]
        if e.size == 0:
            return
        s.max_abs_error_m = float(np.max(np.abs(e)))
        s.rms_error_m = float(np.sqrt(np.mean(e * e)))


_REASONS = {
    "crc": "failed the CRC",
    "dlc": "with a DLC other than 8",
    "counter": "with a counter out of step",
    "stale": "stale, i.e. answers to an older command (late)",
    "duplicate": "duplicate answers",
    "second_answer": "second answers to one command (another node)",
    "encoder_flag": "with SignalLost or Overspeed",
}


def _fault_name(codec: P.Codec, code: int) -> str:
    sig = codec.message("AmpStatus").get_signal_by_name("FaultCode")
    choices: dict[int, object] = dict(sig.choices or {})
    return str(choices.get(code, "UNKNOWN"))
