"""What is on the bus, decoded with the DBC: ``hil monitor``'s model, apart from its display.

``Monitor.feed(msg)`` decodes one frame through the codec by message and signal name (never by
byte layout), checks it as the loop does (DLC, CRC, rolling counter, with the E2E initial state of
dbc/README.md: after a silence, a disabled command or a node restart a counter starts afresh) and
against the DBC's signal ranges, and keeps what an engineer at a rig wants to see: the node's state
and fault code, its output voltage, the position, the frame rate of every id, the rejected frames
by reason, the stale ticks (commands sent without a valid encoder frame since the previous
command, the loop's own definition, seen from the bus) and, while a loop publishes
``LoopStatus``, its tracking error.
``Monitor.snapshot()`` returns all of it as plain data (JSON-able); ``render`` formats a snapshot
as text. cantools' ``monitor`` is the convention; python-can's ``can.viewer`` shows raw bytes.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable
from typing import Any

import can

from hil import protocol as P
from hil.errors import ProtocolError

LOG = logging.getLogger(__name__)

REASONS = ("crc", "counter", "dlc", "range")
SILENCE = 0.05  # s: after this long without a frame of an id, its counter starts afresh (the node's
# watchdog; dbc/README.md's E2E initial state), as it does for a disabled command
STATUS_PERIODS = 3  # a loop is running while its LoopStatus frames keep coming: none for more than
# this many of their DBC cycle times (30 ms) and it is not


TWO_SOURCES = 1.5  # a frame rate this many times its cycle (or the commands') means two senders


class _Stream:
    """One CAN id: arrival times within the window, the newest decoded signals."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.stamps: deque[float] = deque()
        self.count = 0
        self.last_wall = -math.inf
        self.signals: dict[str, float] = {}


class Monitor:
    """Decoded state of the bus; ``resolution`` [m/count] turns encoder counts into metres,
    ``window`` [s] is the span of the frame rates and error statistics."""

    def __init__(self, codec: P.Codec | None = None, resolution: float | None = None, window: float = 1.0):
        self.codec = codec or P.Codec()
        self.resolution = resolution
        self.window = float(window)
        self.e2e = P.E2EReceiver()
        self.rejected: Counter[str] = Counter({r: 0 for r in REASONS})
        self.rejected_by_message: Counter[str] = Counter()
        self.streams: dict[int, _Stream] = {}
        self.frames = 0
        self.unknown = 0
        self.stale_ticks = 0
        self.commands = 0
        self._enc_since_cmd = True
        self._errors: deque[tuple[float, float]] = deque()
        self._decoders: dict[int, tuple[str, Callable[[bytes], Any] | None, tuple[str, ...]]] = {}
        self._ranges: dict[str, dict[str, tuple[float, float]]] = {}
        for m in self.codec.db.messages:
            try:
                fast: Callable[[bytes], Any] | None = self.codec.fast_decoder(m.name)
            except ProtocolError:  # no CRC byte or big-endian: cantools decodes, no CRC check
                fast = None
            self._decoders[m.frame_id] = (m.name, fast, self.codec.signal_names(m.name))
            self._ranges[m.name] = {
                s.name: (float(s.minimum), float(s.maximum))
                for s in m.signals
                if s.minimum is not None and s.maximum is not None and s.name not in ("CRC", "Counter")
            }
        # decimals of each scaled signal's resolution: 202 * 0.1 s is shown 20.2, not 20.200000000000003
        self._decimals = {
            m.name: {sg.name: d for sg in m.signals if not sg.is_float and (d := _decimals(sg)) > 0}
            for m in self.codec.db.messages
        }
        self._id = {name: self.codec.message(name).frame_id for name in self.codec.messages}
        hb = self.codec.messages.get("Heartbeat")
        senders = set(hb.senders) if hb is not None else set()
        self._node_ids = [m.frame_id for m in self.codec.db.messages if senders & set(m.senders)]
        self._uptime = math.inf
        status_period = P.cycle_time(self.codec.db, "LoopStatus") if "LoopStatus" in self._id else 0.0
        # [s] of silence after which the loop is not running (the window where the DBC sets no cycle)
        self.status_timeout = STATUS_PERIODS * status_period if status_period > 0 else self.window
        self.started = time.monotonic()

    # ------------------------------------------------------------------ frames

    def _reject(self, reason: str, name: str) -> None:
        self.rejected[reason] += 1
        self.rejected_by_message[name] += 1

    def feed(self, msg: can.Message, wall: float | None = None) -> None:
        """Take one frame (error and remote frames are skipped)."""
        if msg.is_error_frame or msg.is_remote_frame:
            return
        self.frames += 1
        fid = msg.arbitration_id
        known = self._decoders.get(fid)
        stream = self.streams.get(fid)
        if stream is None:
            stream = self.streams[fid] = _Stream(known[0] if known else f"0x{fid:03X}")
        stream.count += 1
        stream.last_wall = time.monotonic() if wall is None else wall
        st = stream.stamps
        gap = float(msg.timestamp) - st[-1] if st else math.inf
        fresh_start = gap > SILENCE or gap < 0  # silence, or another sender's clock
        st.append(float(msg.timestamp))
        while st and st[-1] - st[0] > self.window:
            st.popleft()
        if known is None:
            self.unknown += 1
            return
        name, fast, names = known
        data = bytes(msg.data)
        if len(data) != self.codec.message(name).length:
            self._reject("dlc", name)
            return
        if fast is not None:
            values = fast(data)
            if values is None:
                self._reject("crc", name)
                return
            sig = dict(zip(names, values, strict=True))
        else:
            sig = self.codec.decode(name, data)
        if name == "AmpCommand" and not sig.get("OutputEnable", 1):
            # a run starts (and ends) with disabled commands, its counter anywhere, perhaps with a
            # new node whose counters start again too: every counter starts afresh
            self.e2e.restart()
        elif fresh_start:
            self.e2e.restart(fid)
        if name == "Heartbeat" and "Uptime" in sig:
            if sig["Uptime"] < self._uptime:  # the node started again: all its counters do
                for other in self._node_ids:
                    self.e2e.restart(other)
            self._uptime = float(sig["Uptime"])
        if "Counter" in sig and not self.e2e.check_counter(fid, int(sig["Counter"])):
            self.rejected_by_message[name] += 1
            self.rejected["counter"] = self.e2e.rejected["counter"]
            return
        for s, (lo, hi) in self._ranges[name].items():
            v = sig.get(s)
            if v is not None and not lo <= v <= hi:
                self._reject("range", name)
                return
        stream.signals = sig
        if name == "AmpCommand":
            if self.commands and not self._enc_since_cmd:
                self.stale_ticks += 1
            self.commands += 1
            self._enc_since_cmd = False
        elif name == "EncoderPosition":
            if not (sig.get("SignalLost") or sig.get("Overspeed")):
                self._enc_since_cmd = True
        elif name == "LoopStatus" and "TrackingError" in sig:
            er = self._errors
            er.append((float(msg.timestamp), float(sig["TrackingError"])))
            while er and er[-1][0] - er[0][0] > self.window:
                er.popleft()

    def feed_all(self, msgs: Iterable[can.Message]) -> None:
        """``feed`` each frame."""
        for m in msgs:
            self.feed(m)

    # ------------------------------------------------------------------ views

    def _signals(self, name: str) -> dict[str, float]:
        """The last accepted values of message ``name``, each rounded to its signal's resolution."""
        fid = self._id.get(name)
        s = self.streams.get(fid) if fid is not None else None
        if s is None:
            return {}
        nd = self._decimals.get(s.name, {})
        return {k: round(v, nd[k]) if k in nd else v for k, v in s.signals.items()}

    def _choice(self, message: str, signal: str, value: float | None) -> str | None:
        if value is None:
            return None
        choices: dict[Any, Any] = {}
        try:
            choices = dict(self.codec.message(message).get_signal_by_name(signal).choices or {})
        except (KeyError, ProtocolError):
            pass
        return str(choices.get(int(value), int(value)))

    def rates(self, now: float | None = None) -> dict[str, float]:
        """Frames per second of each id over the window; 0 for an id silent for a window."""
        now = time.monotonic() if now is None else now
        out = {}
        for s in self.streams.values():
            st = s.stamps
            span = st[-1] - st[0] if len(st) > 1 else 0.0
            live = now - s.last_wall <= self.window
            out[s.name] = (len(st) - 1) / span if (span > 0 and live) else 0.0
        return out

    def warnings(self, rates: dict[str, float]) -> list[str]:
        """What the rates say is wrong: a node frame coming at well over its DBC cycle (two nodes
        sending it), or more encoder answers than commands (two nodes answering)."""
        out = []
        for name in ("AmpStatus", "Heartbeat"):
            nominal = 1.0 / P.cycle_time(self.codec.db, name) if name in self._id else 0.0
            hz = rates.get(name, 0.0)
            if nominal > 0 and hz > TWO_SOURCES * nominal:
                out.append(
                    f"{name} at {hz:.0f} Hz, {hz / nominal:.1f}x its {nominal:.0f} Hz cycle: "
                    "more than one node on the bus?"
                )
        mpc = self._signals("NodeInfo").get("MetresPerCount") if "NodeInfo" in self._id else None
        res = self.resolution
        if mpc is not None and res is not None and P.other_encoder(float(mpc), res):
            out.append(
                f"the node's encoder is {float(mpc):.6g} m per count (its NodeInfo), the model's "
                f"{res:.6g}: the positions shown are off by a factor {float(mpc) / res:.4g} (give the "
                "node's model file)"
            )
        enc = self.streams.get(self._id.get("EncoderPosition", -1))
        answers = enc.count if enc is not None else 0  # every frame, valid or not
        if self.commands >= 20 and answers > TWO_SOURCES * self.commands:
            out.append(
                f"{answers} EncoderPosition frames for {self.commands} commands: more than one node answers"
            )
        return out

    def snapshot(self, now: float | None = None) -> dict[str, Any]:
        """Everything the monitor knows, as plain data (JSON-able; ``None`` where nothing came)."""
        now = time.monotonic() if now is None else now
        status = self._signals("AmpStatus")
        enc = self._signals("EncoderPosition")
        cmd = self._signals("AmpCommand")
        hb = self._signals("Heartbeat")
        loop = self._signals("LoopStatus")
        counts = enc.get("PositionCounts")
        errs = [e for _, e in self._errors]
        rates = self.rates(now)
        loop_stream = self.streams.get(self._id.get("LoopStatus", -1))
        loop_running = (
            bool(errs) and loop_stream is not None and now - loop_stream.last_wall <= self.status_timeout
        )
        return {
            "elapsed_s": now - self.started,
            "frames": self.frames,
            "unknown_frames": self.unknown,
            "node": {
                "state": self._choice("AmpStatus", "State", status.get("State")),
                "fault": self._choice("AmpStatus", "FaultCode", status.get("FaultCode")),
                "fault_code": _int(status.get("FaultCode")),
                "output_voltage_V": status.get("OutputVoltage"),
                "rejected_commands": _int(status.get("RejectedCount")),
                "protocol_version": _int(hb.get("ProtocolVersion")),
                "layout_id_ok": (hb["LayoutId"] == self.codec.layout_id) if "LayoutId" in hb else None,
                "uptime_s": hb.get("Uptime"),
            },
            "command": {
                "setpoint_V": cmd.get("VoltageSetpoint"),
                "output_enable": _int(cmd.get("OutputEnable")),
                "count": self.commands,
            },
            "position": {
                "counts": _int(counts),
                "m": None if counts is None or self.resolution is None else counts * self.resolution,
                "signal_lost": _int(enc.get("SignalLost")),
                "overspeed": _int(enc.get("Overspeed")),
            },
            "rates_hz": rates,
            "warnings": self.warnings(rates),
            "rejected": dict(self.rejected),
            "rejected_by_message": dict(self.rejected_by_message),
            "stale_ticks": self.stale_ticks,
            "loop": {
                "running": loop_running,
                "tracking_error_m": loop.get("TrackingError"),
                "reference_m": loop.get("Reference"),
                "rms_error_m": math.sqrt(sum(e * e for e in errs) / len(errs)) if errs else None,
                "max_abs_error_m": max(abs(e) for e in errs) if errs else None,
            },
            "signals": {s.name: self._signals(s.name) for s in self.streams.values() if s.signals},
        }


def _int(v: float | None) -> int | None:
    return None if v is None else int(v)


def _fmt(v: float | None, scale: float = 1.0, spec: str = ".3f", unit: str = "") -> str:
    if v is None:
        return "-"
    x = v * scale
    return f"{int(x) if spec == 'd' else x:{spec}}{unit}"


def _nm(v: float | None) -> str:
    return _fmt(v, 1e9, ".1f", " nm")


def _um(v: float | None) -> str:
    return _fmt(v, 1e6, ".4f", " um")


def render(snap: dict[str, Any]) -> list[str]:
    """A snapshot as the lines of the terminal view."""
    n, c, p, lp = snap["node"], snap["command"], snap["position"], snap["loop"]
    layout_ok = {True: "ok", False: "MISMATCH", None: "-"}[n["layout_id_ok"]]
    unknown = f" ({snap['unknown_frames']} of unknown ids)" if snap["unknown_frames"] else ""
    flags = ("   SIGNAL LOST" if p["signal_lost"] else "") + ("   OVERSPEED" if p["overspeed"] else "")
    lines = [
        f"piezo-hil monitor   {snap['elapsed_s']:7.1f} s   {snap['frames']} frames{unknown}",
        "",
        f"node      state {n['state'] or '-':9s} fault {n['fault'] or '-'}"
        f" ({_fmt(n['fault_code'], spec='d')})"
        f"   protocol {_fmt(n['protocol_version'], spec='d')} layout {layout_ok}"
        f"   uptime {_fmt(n['uptime_s'], spec='.1f', unit=' s')}",
        f"output    {_fmt(n['output_voltage_V'], unit=' V'):>14s}"
        f"   command {_fmt(c['setpoint_V'], unit=' V')}"
        f" enable {_fmt(c['output_enable'], spec='d')}"
        f"   node rejected {_fmt(n['rejected_commands'], spec='d')} commands",
        f"position  {_um(p['m']):>14s}   {_fmt(p['counts'], spec='d')} counts{flags}",
    ]
    if lp["tracking_error_m"] is not None:
        lines.append(
            f"loop      {'running' if lp['running'] else 'stopped'}   e {_nm(lp['tracking_error_m'])}"
            f"   rms {_nm(lp['rms_error_m'])}   max {_nm(lp['max_abs_error_m'])}"
            f"   y_ref {_um(lp['reference_m'])}"
        )
    else:
        lines.append("loop      no LoopStatus frames (no loop running, or it does not publish them)")
    lines += [f"WARNING   {w}" for w in snap["warnings"]]
    rej = snap["rejected"]
    lines += [
        "rejected  "
        + "   ".join(f"{r} {rej.get(r, 0)}" for r in REASONS)
        + f"   stale ticks {snap['stale_ticks']}",
        "",
        "frame rates",
    ]
    for name, hz in sorted(snap["rates_hz"].items()):
        lines.append(f"  {name:18s} {hz:9.1f} Hz")
    lines += ["", "signals"]
    for name, sig in sorted(snap["signals"].items()):
        body = "  ".join(f"{k}={_num(v)}" for k, v in sig.items() if k != "CRC")
        lines.append(f"  {name:18s} {body}")
    return lines


def one_line(snap: dict[str, Any]) -> str:
    """A snapshot as one line (the view without a terminal)."""
    n, p, lp = snap["node"], snap["position"], snap["loop"]
    rates = " ".join(f"{k}={v:.0f}" for k, v in sorted(snap["rates_hz"].items()))
    rej = ",".join(f"{r}={snap['rejected'].get(r, 0)}" for r in REASONS)
    return (
        f"t={snap['elapsed_s']:.1f}s state={n['state']} fault={n['fault']} "
        f"v_out={_fmt(n['output_voltage_V'])}V y={_fmt(p['m'], 1e6, '.4f')}um "
        f"e={_fmt(lp['tracking_error_m'], 1e9, '.1f')}nm rates[{rates}] rejected[{rej}] "
        f"stale={snap['stale_ticks']}" + "".join(f" WARNING: {w}" for w in snap["warnings"])
    )


def _num(v: float) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def watch(
    bus: can.BusABC,
    monitor: Monitor,
    show: Callable[[dict[str, Any]], None],
    *,
    interval: float = 0.5,
    duration: float | None = None,
    once: bool = False,
) -> dict[str, Any]:
    """Feed ``monitor`` from ``bus``; every ``interval`` [s] (or once, after ``duration``) hand a
    snapshot to ``show``. Returns the last snapshot. Ctrl-C ends it cleanly."""
    t0 = time.monotonic()
    end = math.inf if duration is None else t0 + duration
    next_show = t0 + (duration if once and duration is not None else interval)
    snap = monitor.snapshot()
    try:
        while True:
            now = time.monotonic()
            if now >= next_show or now >= end:
                snap = monitor.snapshot()
                show(snap)
                if once or now >= end:
                    return snap
                next_show = now + interval
            msg = bus.recv(timeout=max(0.0, min(next_show, end) - now))
            if msg is not None:
                monitor.feed(msg)
    except KeyboardInterrupt:
        return snap


def _decimals(sig: Any) -> int:
    """Decimal places of a signal's scale and offset (0.1 -> 1): a value shown with more is noise
    of the float product ``raw * scale``."""
    from decimal import Decimal

    exps = [Decimal(repr(float(x))).normalize().as_tuple().exponent for x in (sig.scale, sig.offset)]
    return max(0, *(-int(e) for e in exps if isinstance(e, int)))
