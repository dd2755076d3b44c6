"""One node's side of the synchronised exchange (``dbc/README.md``), one instance per node.

``NodeLink`` sends the node its ``AmpCommand`` (the SYNC) and takes its answers: the E2E checks
(CRC, DLC, counters), the answer to the command just sent (``SyncCounter``; stale, duplicate and
second answers rejected and counted by reason), the supervision (a valid ``AmpStatus`` and
``Heartbeat`` within their limits; a fault, or DISABLED while driven, stops the run), the start-up
hand-shake (listen first, then answers in a row with the output disabled) and the words of the
errors that name what was missing. The loop (``hil.loop.HilLoop``) owns the timing, the control
law, the safety stop and the statistics, and orchestrates its nodes through this class.
"""

from __future__ import annotations

import collections
import math
import time
from collections.abc import Sequence

import can

from hil import protocol as P
from hil import seams
from hil.bus import drain
from hil.clocks import Clock
from hil.errors import (
    AmplifierFault,
    BusError,
    CommandsRejected,
    NodeDisabled,
    NodeMismatch,
    NodeNotFound,
    NodeTooSlow,
    ProtocolMismatch,
    SecondHost,
    SecondNode,
    StatusLost,
)

HANDSHAKE_ANSWERS = 5  # exchanges in a row, output disabled, before the run starts
SECOND_ANSWERS = 20  # commands answered twice within SECOND_WINDOW commands: a second node
SECOND_WINDOW = 100
STATUS_CYCLES = 10  # AmpStatus cycles (10 ms) without a valid one that stop a run: 100 ms
HEARTBEAT_CYCLES = 3  # Heartbeat cycles (100 ms) likewise: 300 ms
LISTEN_S = 0.02  # start-up listens this long (at least 3 ticks) before its first command
DISABLED_STATUSES = 2  # AmpStatus frames in a row saying DISABLED while driven: NodeDisabled


class NodeLink:
    """The exchange with one node on ``bus``, at the ticks of ``clock``; frames through ``codec``,
    both ways to ``canlog`` (None: not logged); ``bus_name`` names the bus in errors."""

    def __init__(
        self,
        bus: can.BusABC,
        clock: Clock,
        codec: P.Codec,
        *,
        canlog: seams.CanLogger | None = None,
        bus_name: str = "the bus",
        resolution: float | None = None,
        axis: str | None = None,
    ) -> None:
        self.bus = bus
        self.resolution = resolution  # the model file's metres per count (None: not checked)
        self.axis = axis  # the axis the model file drives through this node (None: not checked)
        self.clock = clock
        self.codec = codec
        self.canlog = canlog
        self.bus_name = bus_name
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
        # NodeInfo (protocol version 3): the node's id, axis and encoder, checked before driving
        self._id_info = c.message("NodeInfo").frame_id if "NodeInfo" in c.messages else -1
        self._dec_info = c.fast_decoder("NodeInfo") if self._id_info >= 0 else None
        names = c.signal_names("NodeInfo") if self._id_info >= 0 else ()
        self._i_info = {
            k: names.index(k) for k in ("NodeId", "Axis", "MetresPerCount", "Counter") if k in names
        }
        self.protocol: int | None = None  # the node's ProtocolVersion, once its heartbeat came
        self.node_info: dict | None = None  # the node's NodeInfo, once it came
        self.e2e = P.E2EReceiver()
        self._counter = 0
        self._expect = -1  # SyncCounter of the answer this tick waits for (-1: none)
        self._answered = -1  # SyncCounter of the last answer taken
        self._own: collections.deque[bytes] = collections.deque(maxlen=16)  # the last commands sent
        self._dec_cmd = c.fast_decoder("AmpCommand")
        self._enabled_at = -1  # commands sent when the first enabled one went out
        self._disabled_seen = 0  # AmpStatus frames in a row saying DISABLED while driven
        self._rejected_base: int | None = None  # the node's RejectedCount at the first status driven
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

    def _receive(self, until: float | None = None) -> bool:
        """Process waiting frames; True when the answer to the last command arrived (valid).
        Waits for it up to the clock's ``answer_wait``, or until ``until`` (``time.perf_counter``:
        one deadline for the nodes of one tick)."""
        fresh = False
        handle = self._handle
        for msg in drain(self.bus):
            fresh = handle(msg) or fresh
        wait = self.clock.answer_wait if until is None else until - time.perf_counter()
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
                if self.enabled:
                    self._check_rejections(f)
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
        if fid == self._id_info:
            self.seen["info"] = self.seen.get("info", 0) + 1
            f = self._dec_info(msg.data) if self._dec_info is not None else None
            if f is None:
                self._reject("NodeInfo", "crc" if len(msg.data) == 8 else "dlc")
            elif not e2e.check_counter(fid, f[self._i_info["Counter"]]):
                self._tally("NodeInfo", "counter")
            else:
                self._check_info(f)
            return False
        self.seen["other"] = self.seen.get("other", 0) + 1
        return False

    def _check_info(self, f: tuple[float, ...]) -> None:
        """The node's NodeInfo against this link's node id and the model file's axis and encoder:
        a node that is not the one the model describes is refused before anything is driven."""
        i = self._i_info
        node, axis_code, mpc = int(f[i["NodeId"]]), int(f[i["Axis"]]), float(f[i["MetresPerCount"]])
        axis = P.AXES[axis_code] if axis_code < len(P.AXES) else None
        me = self.codec.node_id
        where = f"the node on {self.bus_name} at the ids of node {me}"
        if node != me:
            raise NodeMismatch(f"{where} says it is node {node} (its NodeInfo): two nodes set to one id?")
        if self.axis is not None and axis is not None and axis != self.axis:
            raise NodeMismatch(
                f"{where} drives axis {axis} (its NodeInfo), the model file's axis {self.axis}: "
                "refusing to drive it (check the node ids against the model's axes)"
            )
        res = self.resolution
        if res is not None and P.other_encoder(mpc, res):
            raise NodeMismatch(
                f"{where} has an encoder of {mpc:.6g} m per count (its NodeInfo), the model file's "
                f"[encoder] {res:.6g} m per count: every position would be off by a factor "
                f"{(mpc / res if res else math.inf):.4g}; refusing to drive it (fix the model file's "
                "signal_period / interpolation)"
            )
        self.node_info = {"node_id": node, "axis": axis, "metres_per_count": mpc}

    def _check_rejections(self, f: tuple[float, ...]) -> None:
        """While driven, a node that rejects set-points as OUT_OF_RANGE (its RejectedCount rising
        since the enable, its FaultCode saying why) has a narrower range than the model file's: it
        holds its last accepted voltage while the loop believes it drives another, and the
        feedback winds up against it. Stopped, naming it, at the first status that shows it."""
        rejected = int(f[self._i_rejected])
        if self._rejected_base is None:
            self._rejected_base = rejected
            return
        new = (rejected - self._rejected_base) & 0xFF
        if new and int(f[self._i_fault]) == P.FAULT_OUT_OF_RANGE:
            raise CommandsRejected(
                f"the node on {self.bus_name} rejects this host's set-points as OUT_OF_RANGE ({new} "
                "since the output was enabled; its AmpStatus): its amplifier's range is narrower than "
                "the model file's [amplifier] v_min, v_max, so it holds its last accepted voltage "
                "while the loop commands another; set the model's range to the node's"
            )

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
        if not c.accepts(ver, lid):
            also = f" or 2 (LayoutId {P.V2_LAYOUT_ID}) as node 0" if c.version == 3 and not c.node_id else ""
            raise ProtocolMismatch(
                f"the piezo node on {self.bus_name} speaks protocol version {ver} (LayoutId {lid}), "
                f"this host's DBC {c.version} (LayoutId {c.layout_id}){also}: refusing to drive it"
            )
        self.protocol = ver
        mp = float(f[self._i_minp])
        self.node_min_period = mp
        dt = self.clock.dt
        if mp > dt + 5e-7:
            raise NodeTooSlow(
                f"the piezo node on {self.bus_name} answers commands no faster than every "
                f"{mp * 1e3:.3f} ms (its MinCyclePeriod, {1 / mp:.0f} Hz); this loop runs at "
                f"{1 / dt:.0f} Hz ({dt * 1e3:.3f} ms): lower the rate or use a faster node"
            )
        self.heartbeat_seen = True

    def _handshake(self) -> None:
        handshake([self], self.clock)

    def _ready(self, streak: int, need_info: bool) -> bool:
        """The hand-shake's end for this node: a valid heartbeat and status, answers in a row and,
        where asked (several nodes), its NodeInfo."""
        if need_info and self.protocol == 2:
            raise ProtocolMismatch(
                f"the piezo node on {self.bus_name} speaks protocol version 2, which has no node ids: "
                "several axes need version 3 nodes (dbc/README.md)"
            )
        done = self.heartbeat_seen and self._last_status is not None and streak >= HANDSHAKE_ANSWERS
        return done and (self.node_info is not None or not need_info)

    def _missing(self, need_info: bool = False) -> str:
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
        if need_info and self.node_info is None and self.heartbeat_seen:
            n = self.seen.get("info", 0)
            missing.append(
                f"no valid NodeInfo ({n} seen: {self._failed('NodeInfo')})" if n else "no NodeInfo"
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

    # ------------------------------------------------------------------ the loop's calls

    send = _send
    receive = _receive
    handle = _handle
    handshake = _handshake

    @property
    def sent(self) -> int:
        """Commands sent so far."""
        return self._sent

    @property
    def sent_stamp(self) -> float:
        """The time stamp [s] of the last command sent (the answer's round trip starts there)."""
        return self._sent_stamp

    def drive(self, volts: float) -> None:
        """Send an enabled command; amplifier faults count from the first one."""
        self._send(volts, 1)
        if not self.enabled:
            self._enabled_at = self._sent
        self.enabled = True

    def supervise(self) -> None:
        """Stop (``StatusLost``) when the node's ``AmpStatus`` or ``Heartbeat`` is overdue."""
        sent = self._sent
        if sent - self._status_at > self._status_limit or sent - self._heartbeat_at > self._heartbeat_limit:
            self._supervision_lost()

    def stale(self, age: int, limit: int) -> str:
        """Why the run stops after ``age`` ticks without a valid answer (``StaleEncoder``)."""
        dt = self.clock.dt
        return (
            f"no valid encoder frame for {age} ticks in a row ({age * dt * 1e3:.1f} ms), "
            f"more than the limit of {limit} (that many held the feedback and are "
            "recorded stale, the next stopped the run); "
            f"rejected so far: {dict(self.e2e.rejected)}"
            + (
                f"; {self.second_answers} commands answered twice: another node on the bus?"
                if self.second_answers
                else ""
            )
        )

    def log_answers(self) -> None:
        """The node's frames waiting on the bus (its answers to the last commands, its status),
        to the CAN log; the host's own echoes are not logged twice."""
        if self.canlog is not None:
            for msg in drain(self.bus):
                if msg.arbitration_id != self._id_cmd:
                    self.canlog(msg)


def handshake(links: Sequence[NodeLink], clock: Clock, *, need_info: bool = False) -> None:
    """The start-up hand-shake of every node on the ticks of ``clock``, output disabled: listen
    first (another host's commands are found before this one sends any), then commands to all
    until each has a valid heartbeat and status and ``HANDSHAKE_ANSWERS`` answers in a row (and
    its NodeInfo, ``need_info``); then the SYNC that tick 0 takes the answers to."""
    clock.start()
    budget = clock.handshake_budget()
    for _ in range(max(3, math.ceil(LISTEN_S / clock.dt))):
        for link in links:
            link._receive()
        clock.wait()
    streaks = [0] * len(
        links
    )  # answers in a row: one stale answer matching by its counter's wrap is not enough
    for _ in range(budget):
        for i, link in enumerate(links):
            got = link._receive()
            link.answers += got
            streaks[i] = streaks[i] + 1 if got else 0
            link._best_streak = max(link._best_streak, streaks[i])
        if all(link._ready(streaks[i], need_info) for i, link in enumerate(links)):
            for link in links:
                if link.second_answers:  # before anything is driven
                    raise SecondNode(
                        f"more than one node answers on {link.bus_name}: {link.second_answers} of "
                        f"{link.answers} start-up commands were answered twice (two simulators or two "
                        "amplifiers on one bus and port?)"
                    )
            for link in links:
                link._send(0.0, 0)  # the SYNC that tick 0 takes the answer to
            return
        for link in links:
            link._send(0.0, 0)
        clock.wait()
    for i, link in enumerate(links):
        if not link._ready(streaks[i], need_info):
            missing = link._missing(need_info) or (
                f"no {HANDSHAKE_ANSWERS} valid answers in a row at the same time as the other nodes' "
                f"(EncoderPosition; {streaks[i]} in a row at the end)"
            )
            raise NodeNotFound(
                f"{missing} from the piezo node on {link.bus_name} after {budget} commands "
                f"({budget * clock.dt:.1f} s); frames seen: {link._frames_seen()}"
            )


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
