"""A piezo node of protocol version 3, written from dbc/README.md and dbc/piezo_hil.dbc only.

Nothing from ``hil`` or ``firmware_sim``: cantools for the frames, python-can for the bus, the
CRC-8 as the contract spells it. The physics are ``conformance_node.py``'s (a first-order lag of
the output voltage times a gain: a spring without hysteresis). What version 3 adds: a node id n
(0 .. MaxNodes-1) and an axis set on the node; every frame of the node, and the commands it
listens to, at the DBC's identifier plus NodeIdStride x n (the CRC over that identifier); the
``NodeInfo`` frame (node id, axis, encoder metres per count) right after every ``Heartbeat``;
other nodes' frames ignored. Usage:

    python conformance_node_v3.py DBC INTERFACE CHANNEL NODE_ID AXIS [SECONDS [WATCHDOG]]

AXIS is an axis name of the DBC's ``Axis`` table in lower case (x, y, z, theta, tip, tilt, none).
Bus keyword arguments such as the udp_multicast port come from python-can's ``CAN_CONFIG``; on
udp_multicast the hop limit is 0 unless that configuration names one, so no frame leaves the
machine.
"""

from __future__ import annotations

import sys
import threading
import time

import can
import cantools

GAIN = 4e-8  # m/V
METRES_PER_COUNT = 0.5e-6 / 4096  # the default model's encoder: signal period / interpolation
COUNTS_PER_M = 1.0 / METRES_PER_COUNT
WATCHDOG = 0.05  # s (the contract's); a test on a stalling machine may give a longer one
MIN_PERIOD = 0.0004  # s: this node answers loops up to 2.5 kHz
TAU = 0.0005  # s: the lag's time constant
NODE_FRAMES = ("EncoderPosition", "AmpStatus", "Heartbeat", "NodeInfo")


def crc8(data: bytes) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, final XOR 0xFF (dbc/README.md, bitwise form)."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def frame_crc(frame_id: int, data: bytes) -> int:
    """The E2E CRC of a frame: over the identifier actually sent (2 bytes LE) and bytes 0..6."""
    return crc8(bytes([frame_id & 0xFF, (frame_id >> 8) & 0xFF]) + bytes(data[:7]))


def node_frame_id(db, name: str, node_id: int) -> int:
    """Node n's identifier of a frame: the DBC's (node 0's) plus NodeIdStride x n."""
    stride = int(db.dbc.attributes["NodeIdStride"].value)
    return db.get_message_by_name(name).frame_id + stride * node_id


def axis_codes(db) -> dict[str, int]:
    """The DBC's Axis table, by lower-case name: {'x': 0, 'y': 1, ..., 'none': 255}."""
    sig = db.get_message_by_name("NodeInfo").get_signal_by_name("Axis")
    return {str(name).lower(): int(code) for code, name in sig.choices.items()}


def open_bus(interface: str, channel: str, filters: list[dict]) -> can.BusABC:
    extra = {}
    configured = can.util.load_config(config={"interface": interface})
    if interface == "udp_multicast" and "hop_limit" not in configured:
        extra["hop_limit"] = 0  # TTL 0: delivered to this machine's sockets only
    return can.Bus(interface=interface, channel=channel, can_filters=filters, **extra)


class Node:
    def __init__(
        self,
        db,
        bus,
        node_id: int = 0,
        axis: str | int = "x",
        metres_per_count: float = METRES_PER_COUNT,
        watchdog: float | None = None,
    ):
        max_nodes = int(db.dbc.attributes["MaxNodes"].value)
        if not 0 <= int(node_id) < max_nodes:
            raise ValueError(f"node id {node_id} is not in 0..{max_nodes - 1}")
        codes = axis_codes(db)
        if isinstance(axis, str):
            if axis.lower() not in codes:
                raise ValueError(f"axis {axis!r} is not one of {', '.join(codes)}")
            axis = codes[axis.lower()]
        elif int(axis) not in codes.values():
            raise ValueError(f"axis {axis} is not one of {sorted(codes.values())}")
        self.db, self.bus = db, bus
        self.node_id, self.axis = int(node_id), int(axis)
        self.metres_per_count = float(metres_per_count)
        self.watchdog = WATCHDOG if watchdog is None else float(watchdog)
        self.cmd = db.get_message_by_name("AmpCommand")
        self.cmd_id = node_frame_id(db, "AmpCommand", self.node_id)
        self.msgs = {n: db.get_message_by_name(n) for n in NODE_FRAMES}
        self.ids = {n: node_frame_id(db, n, self.node_id) for n in NODE_FRAMES}
        self.version = int(db.dbc.attributes["ProtocolVersion"].value)
        self.layout_id = int(db.dbc.attributes["LayoutId"].value)
        self.counters = {n: 0 for n in self.msgs}  # one rolling counter per identifier sent
        self.last_counter = None  # E2E initial state
        self.last_valid = None
        self.state, self.fault, self.rejected = 0, 0, 0  # DISABLED, NONE
        self.enable_prev = 0
        self.v = 0.0  # output voltage
        self.y = 0.0  # position [m]

    @property
    def filters(self) -> list[dict]:
        """python-can receive filters: this node's AmpCommand only (11-bit)."""
        return [{"can_id": self.cmd_id, "can_mask": 0x7FF, "extended": False}]

    def encode(self, name: str, signals: dict, counter: int) -> bytes:
        data = bytearray(self.msgs[name].encode({**signals, "Counter": counter, "CRC": 0}))
        data[7] = frame_crc(self.ids[name], data)
        return bytes(data)

    def send(self, name: str, signals: dict) -> None:
        c = self.counters[name]
        self.counters[name] = (c + 1) % 16
        data = self.encode(name, signals, c)
        self.bus.send(can.Message(arbitration_id=self.ids[name], data=data, is_extended_id=False))

    def reject(self, code: int) -> None:
        self.rejected += 1
        self.fault = code

    def on_frame(self, msg: can.Message, now: float) -> None:
        """Every received frame: this node's AmpCommand is handled, everything else ignored."""
        if (
            msg.arbitration_id != self.cmd_id
            or msg.is_extended_id
            or msg.is_error_frame
            or msg.is_remote_frame
            or getattr(msg, "is_fd", False)
        ):
            return  # another node's frame, the host's LoopStatus, or not a classic data frame
        self.on_command(bytes(msg.data), now)

    def on_command(self, data: bytes, now: float) -> None:
        if len(data) != 8:
            return self.reject(6)  # BAD_DLC: no answer
        if frame_crc(self.cmd_id, data) != data[7]:
            return self.reject(4)  # BAD_CRC: no answer
        s = self.cmd.decode(data, decode_choices=False)
        enable, counter = int(s["OutputEnable"]), int(s["Counter"])
        silent = self.last_valid is None or now - self.last_valid > self.watchdog
        if not enable or silent:
            self.last_counter = None  # initial state: this command sets the counter
        ok = self.last_counter is None or (counter - self.last_counter) % 16 in (1, 2)
        self.last_counter = counter
        if not ok:
            self.reject(5)  # BAD_COUNTER
        elif not -250.0 <= s["VoltageSetpoint"] <= 250.0:
            self.reject(3)  # OUT_OF_RANGE
        else:
            self.last_valid = now
            rising = enable and not self.enable_prev
            self.enable_prev = enable
            if not enable:
                self.state, self.v = 0, 0.0
            elif self.state != 2 or rising:
                if rising:
                    self.fault = 0  # the enabling edge: FaultCode back to NONE
                self.state, self.v = 1, float(s["VoltageSetpoint"])
        # the answer: one sample period T under the new output, then the position
        period = float(s["CyclePeriod"]) or 0.001
        self.y += (GAIN * self.v - self.y) * min(1.0, period / TAU)
        self.send(
            "EncoderPosition",
            {
                "PositionCounts": round(self.y / self.metres_per_count),
                "SignalLost": 0,
                "Overspeed": 0,
                "SyncCounter": counter,
            },
        )

    def timers(self, now: float) -> None:
        if self.state == 1 and self.last_valid is not None and now - self.last_valid > self.watchdog:
            self.state, self.fault, self.v = 2, 2, 0.0  # FAULT, WATCHDOG

    def status(self) -> None:
        self.send(
            "AmpStatus",
            {
                "OutputVoltage": self.v,
                "State": self.state,
                "FaultCode": self.fault,
                "RejectedCount": self.rejected % 256,
            },
        )

    def node_info_signals(self) -> dict:
        return {"NodeId": self.node_id, "Axis": self.axis, "MetresPerCount": self.metres_per_count}

    def heartbeat(self, now: float) -> None:
        """The Heartbeat, and right after it the NodeInfo (protocol version 3)."""
        self.send(
            "Heartbeat",
            {
                "ProtocolVersion": self.version,
                "LayoutId": self.layout_id,
                "MinCyclePeriod": MIN_PERIOD,
                "Uptime": min(25.5, round(now % 25.6, 1)),
            },
        )
        self.send("NodeInfo", self.node_info_signals())

    def run(self, seconds: float = 60.0, stop: threading.Event | None = None) -> None:
        """The node's loop: Heartbeat + NodeInfo at once and every 100 ms, AmpStatus every 10 ms,
        an answer to every well-formed command at this node's identifier."""
        t0 = time.monotonic()
        next_status, next_hb = 0.01, 0.0
        while (now := time.monotonic() - t0) < seconds and not (stop is not None and stop.is_set()):
            if now >= next_hb:
                self.heartbeat(now)
                next_hb += 0.1
            if now >= next_status:
                self.status()
                next_status += 0.01
            self.timers(now)
            timeout = max(0.0, min(next_hb, next_status) - now)
            if stop is not None:
                timeout = min(timeout, 0.05)
            msg = self.bus.recv(timeout)
            while msg is not None:
                self.on_frame(msg, time.monotonic() - t0)
                msg = self.bus.recv(0.0)


USAGE = "usage: python conformance_node_v3.py DBC INTERFACE CHANNEL NODE_ID AXIS [SECONDS [WATCHDOG]]"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not 5 <= len(args) <= 7:
        print(USAGE, file=sys.stderr)
        return 2
    dbc, interface, channel, node_id, axis = args[:5]
    try:
        seconds = float(args[5]) if len(args) > 5 else 60.0
        watchdog = float(args[6]) if len(args) > 6 else WATCHDOG
        node_id_int = int(node_id, 0)
    except ValueError as exc:
        print(f"{USAGE}\n{exc}", file=sys.stderr)
        return 2
    db = cantools.database.load_file(dbc, strict=True)
    max_nodes = int(db.dbc.attributes["MaxNodes"].value)
    codes = axis_codes(db)
    if not 0 <= node_id_int < max_nodes:
        print(f"{USAGE}\nNODE_ID {node_id!r} is not in 0..{max_nodes - 1}", file=sys.stderr)
        return 2
    if axis.lower() not in codes:
        print(f"{USAGE}\nAXIS {axis!r} is not one of {', '.join(codes)}", file=sys.stderr)
        return 2
    cmd_id = node_frame_id(db, "AmpCommand", node_id_int)
    bus = open_bus(interface, channel, [{"can_id": cmd_id, "can_mask": 0x7FF, "extended": False}])
    node = Node(db, bus, node_id_int, axis, watchdog=watchdog)
    print(f"conformance node v3 ready (node {node_id_int}, axis {axis.lower()})", file=sys.stderr, flush=True)
    try:
        node.run(seconds)
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
