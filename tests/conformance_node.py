"""A piezo node written from dbc/README.md and dbc/piezo_hil.dbc only (nothing from ``hil``).

cantools for the frames, python-can for the bus, the CRC-8 as the contract spells it. The
"actuator" is a first-order lag of the output voltage times a gain (a spring without hysteresis):
enough for the host's loop to close. Usage:

    python conformance_node.py DBC INTERFACE CHANNEL [SECONDS [WATCHDOG]]

(bus keyword arguments such as the udp_multicast port come from python-can's ``CAN_CONFIG``; on
udp_multicast the hop limit is 0 unless that configuration names one, so no frame leaves the machine).
"""

from __future__ import annotations

import sys
import time

import can
import cantools

GAIN = 4e-8  # m/V
COUNTS_PER_M = 4096 / 0.5e-6  # the default model's encoder
WATCHDOG = 0.05  # s (the contract's); a test on a stalling machine may give a longer one
MIN_PERIOD = 0.0004  # s: this node answers loops up to 2.5 kHz


def crc8(data: bytes) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, final XOR 0xFF (dbc/README.md, bitwise form)."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def frame_crc(frame_id: int, data: bytes) -> int:
    return crc8(bytes([frame_id & 0xFF, (frame_id >> 8) & 0xFF]) + bytes(data[:7]))


class Node:
    def __init__(self, db, bus):
        self.db, self.bus = db, bus
        self.cmd = db.get_message_by_name("AmpCommand")
        self.msgs = {n: db.get_message_by_name(n) for n in ("EncoderPosition", "AmpStatus", "Heartbeat")}
        self.version = int(db.dbc.attributes["ProtocolVersion"].value)
        self.layout_id = int(db.dbc.attributes["LayoutId"].value)
        self.counters = {n: 0 for n in self.msgs}
        self.last_counter = None  # E2E initial state
        self.last_valid = None
        self.state, self.fault, self.rejected = 0, 0, 0  # DISABLED, NONE
        self.enable_prev = 0
        self.v = 0.0  # output voltage
        self.y = 0.0  # position [m]

    def send(self, name: str, signals: dict) -> None:
        msg = self.msgs[name]
        c = self.counters[name]
        self.counters[name] = (c + 1) % 16
        data = bytearray(msg.encode({**signals, "Counter": c, "CRC": 0}))
        data[7] = frame_crc(msg.frame_id, data)
        self.bus.send(can.Message(arbitration_id=msg.frame_id, data=bytes(data), is_extended_id=False))

    def reject(self, code: int) -> None:
        self.rejected += 1
        self.fault = code

    def on_command(self, data: bytes, now: float) -> None:
        if len(data) != 8:
            return self.reject(6)  # BAD_DLC
        if frame_crc(self.cmd.frame_id, data) != data[7]:
            return self.reject(4)  # BAD_CRC: no answer
        s = self.cmd.decode(data, decode_choices=False)
        enable, counter = int(s["OutputEnable"]), int(s["Counter"])
        silent = self.last_valid is None or now - self.last_valid > WATCHDOG
        if not enable or silent:
            self.last_counter = None  # initial state: this command sets the counter
        ok = self.last_counter is None or (counter - self.last_counter) % 16 in (1, 2)
        self.last_counter = counter
        if not ok:
            self.reject(5)  # BAD_COUNTER
        elif not -250.0 <= s["VoltageSetpoint"] <= 250.0:
            self.reject(3)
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
        tau = 0.0005
        self.y += (GAIN * self.v - self.y) * min(1.0, period / tau)
        self.send(
            "EncoderPosition",
            {
                "PositionCounts": round(self.y * COUNTS_PER_M),
                "SignalLost": 0,
                "Overspeed": 0,
                "SyncCounter": counter,
            },
        )

    def timers(self, now: float) -> None:
        if self.state == 1 and self.last_valid is not None and now - self.last_valid > WATCHDOG:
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

    def heartbeat(self, now: float) -> None:
        self.send(
            "Heartbeat",
            {
                "ProtocolVersion": self.version,
                "LayoutId": self.layout_id,
                "MinCyclePeriod": MIN_PERIOD,
                "Uptime": min(25.5, round(now % 25.6, 1)),
            },
        )


def main() -> int:
    dbc, interface, channel = sys.argv[1:4]
    seconds = float(sys.argv[4]) if len(sys.argv) > 4 else 60.0
    global WATCHDOG
    WATCHDOG = float(sys.argv[5]) if len(sys.argv) > 5 else WATCHDOG
    db = cantools.database.load_file(dbc, strict=True)
    cmd_id = db.get_message_by_name("AmpCommand").frame_id
    extra = {}
    configured = can.util.load_config(config={"interface": interface})
    if interface == "udp_multicast" and "hop_limit" not in configured:
        extra["hop_limit"] = 0  # TTL 0: delivered to this machine's sockets only
    filters = [{"can_id": cmd_id, "can_mask": 0x7FF}]
    bus = can.Bus(interface=interface, channel=channel, can_filters=filters, **extra)
    node = Node(db, bus)
    print("conformance node ready", file=sys.stderr, flush=True)
    t0 = time.monotonic()
    next_status, next_hb = 0.01, 0.0
    try:
        while (now := time.monotonic() - t0) < seconds:
            if now >= next_hb:
                node.heartbeat(now)
                next_hb += 0.1
            if now >= next_status:
                node.status()
                next_status += 0.01
            node.timers(now)
            msg = bus.recv(max(0.0, min(next_hb, next_status) - now))
            while msg is not None:
                if msg.arbitration_id == cmd_id and not msg.is_error_frame:
                    node.on_command(bytes(msg.data), time.monotonic() - t0)
                msg = bus.recv(0.0)
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
