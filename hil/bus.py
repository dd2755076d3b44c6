"""Open the python-can bus the loop talks on, from options or the user's python-can configuration.

The rest of the code only sees ``can.BusABC``: the virtual interface in tests and demos, SocketCAN
(or any python-can back end) on a rig.
"""

from __future__ import annotations

import select
from dataclasses import dataclass

import can

from hil.errors import BusError

VIRTUAL_CHANNEL = "piezo-hil"


@dataclass(frozen=True)
class BusConfig:
    """Which bus: ``interface`` (python-can back end), ``channel`` and ``bitrate`` [bit/s]."""

    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None

    def resolved(self) -> BusConfig:
        """Fill gaps from the user's python-can configuration, else the in-process virtual bus."""
        interface, channel, bitrate = self.interface, self.channel, self.bitrate
        if interface is None:
            try:
                cfg = can.util.load_config()
            except Exception:  # a broken user config must not hide the virtual default
                cfg = {}
            interface = cfg.get("interface")
            if interface is not None:
                channel = channel if channel is not None else cfg.get("channel")
                bitrate = bitrate if bitrate is not None else cfg.get("bitrate")
        if interface is None:
            interface = "virtual"
        if channel is None and interface == "virtual":
            channel = VIRTUAL_CHANNEL
        return BusConfig(interface, channel, bitrate)

    def describe(self) -> str:
        c = self.resolved()
        return f"{c.interface}:{c.channel}" + (f"@{c.bitrate}" if c.bitrate else "")

    def as_dict(self) -> dict:
        c = self.resolved()
        return {"interface": c.interface, "channel": c.channel, "bitrate": c.bitrate}


def open_bus(config: BusConfig | None = None, **kwargs) -> can.BusABC:
    """Open a python-can bus; raise ``BusError`` naming the interface on failure."""
    cfg = (config or BusConfig()).resolved()
    if cfg.interface not in can.VALID_INTERFACES:
        raise BusError(
            f"unknown CAN interface {cfg.interface!r}; python-can knows: "
            + ", ".join(sorted(can.VALID_INTERFACES))
        )
    opts = dict(kwargs)
    if cfg.bitrate is not None:
        opts["bitrate"] = cfg.bitrate
    if cfg.interface == "virtual":
        opts.setdefault("receive_own_messages", False)
    try:
        return can.Bus(interface=cfg.interface, channel=cfg.channel, **opts)
    except Exception as exc:
        raise BusError(f"cannot open CAN bus {cfg.describe()}: {exc}") from exc


def _still_waiting(bus: can.BusABC) -> bool:
    """After ``recv(0)`` gave nothing: is a frame still waiting? python-can's zero-timeout receive
    returns ``None`` on the first frame a receive filter applied in Python drops (``udp_multicast``,
    ``virtual``), however many wait behind it."""
    if not getattr(bus, "_filters", None):
        return False
    try:
        fd = bus.fileno()
    except NotImplementedError:
        q = getattr(bus, "queue", None)
        return q is not None and not q.empty()
    return fd >= 0 and bool(select.select([fd], [], [], 0)[0])


def drain(bus: can.BusABC) -> list[can.Message]:
    """All frames waiting on ``bus`` now (that its receive filters pass), error and remote frames
    filtered out."""
    out = []
    recv = bus.recv
    try:
        while True:
            msg = recv(0.0)
            if msg is None:
                if _still_waiting(bus):
                    continue
                return out
            if msg.is_error_frame or msg.is_remote_frame:
                continue
            out.append(msg)
    except can.CanError as exc:
        raise BusError(f"CAN receive on {bus.channel_info} failed: {exc}") from exc
