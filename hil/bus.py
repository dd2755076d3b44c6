"""Open the python-can bus the loop talks on, from options or the user's python-can configuration.

The rest of the code only sees ``can.BusABC``: the virtual interface in tests and demos, SocketCAN
(or any python-can back end) on a rig. Every keyword python-can's ``can.Bus`` takes (``fd``,
``data_bitrate``, a bit ``timing``, back-end keywords such as ``app_name``) passes through, from
the options or from the python-can configuration (``~/.canrc``, ``can.rc``, ``CAN_INTERFACE``, ...).

``udp_multicast`` (the bus between processes without kernel CAN) is opened with a hop limit of 0
unless the user gives one: python-can's default of 1 sends every frame onto the local network, 0
delivers it to this machine's sockets only. A node on another machine needs ``hop_limit=1``
(``--bus-option hop_limit=1`` or the key in the python-can configuration), given on purpose.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import ipaddress
import json
import logging
import re
import select
import socket
import time
import traceback
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import can

from hil.errors import BadInput, BusConfigError, BusError
from hil.validate import one_line

VIRTUAL_CHANNEL = "piezo-hil"
# udp_multicast's hop limit unless the user gives one: frames stay on this machine
UDP_HOP_LIMIT = 0
# given as fields, never as free options
_FIELDS = ("interface", "channel", "bitrate")
# python-can's configuration keys for a bit timing (``can.util._dict2timing``)
_TIMING_KEYS = ("f_clock", "brp", "tseg1", "tseg2", "sjw", "nof_samples")
_TIMING_FD_KEYS = (
    "f_clock",
    "nom_brp",
    "nom_tseg1",
    "nom_tseg2",
    "nom_sjw",
    "data_brp",
    "data_tseg1",
    "data_tseg2",
    "data_sjw",
)


@dataclass(frozen=True)
class BusConfig:
    """Which bus: ``interface`` (python-can back end), ``channel``, ``bitrate`` [bit/s], and
    ``options``: any other keyword of ``can.Bus`` (``fd``, ``data_bitrate`` [bit/s], ``timing``,
    back-end keywords).

    ``resolved()`` fills what is not given from the user's python-can configuration when that names
    the same interface (or no interface was given), else the in-process virtual bus."""

    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    options: Mapping[str, Any] = field(default_factory=dict, hash=False)
    context: str | None = None  # a section of the python-can configuration other than [default]

    def resolved(self) -> BusConfig:
        """The full configuration the bus is opened with."""
        if self.context is not None:
            check_context(self.context)
        user = {} if self.interface == "virtual" else user_config(self.context, self.interface)
        interface = self.interface or user.get("interface") or "virtual"
        channel = self.channel if self.channel is not None else user.get("channel")
        if channel is None and interface == "virtual":
            channel = VIRTUAL_CHANNEL
        bitrate = self.bitrate if self.bitrate is not None else user.get("bitrate")
        opts = {k: v for k, v in user.items() if k not in _FIELDS and v is not None}
        opts.update(self.options)
        if interface == "udp_multicast":
            # python-can's default hop limit of 1 sends every frame onto the local network; 0 (IPv4
            # TTL 0) delivers it to this machine's sockets only. A node on another machine is the
            # user's explicit choice (--bus-option hop_limit=1, or the key in the configuration)
            opts.setdefault("hop_limit", UDP_HOP_LIMIT)
        bitrate = None if bitrate is None else int(bitrate)
        return BusConfig(interface, channel, bitrate, with_timing(opts), self.context)

    def checked(self) -> BusConfig:
        """``self`` if python-can knows its interface, else ``BusError`` naming it; and if its
        channel and port can exist on this machine, else ``BusConfigError`` (``_check_channel``)."""
        c = self.resolved()
        if c.interface not in can.VALID_INTERFACES:
            raise BusError(
                f"unknown CAN interface {c.interface!r}; python-can knows: "
                + ", ".join(sorted(can.VALID_INTERFACES))
            )
        _check_channel(c, "--channel" if self.channel is not None else "the configured channel")
        if c.interface == "udp_multicast":
            hop = c.options.get("hop_limit")
            if isinstance(hop, bool) or not isinstance(hop, int) or not 0 <= hop <= 255:
                raise BusConfigError(
                    f"hop_limit {hop!r}: udp_multicast's hop limit is a whole number of 0 to 255 "
                    "(0: this machine only, the default)"
                )
        return self

    @property
    def is_virtual(self) -> bool:
        return self.resolved().interface == "virtual"

    @property
    def nominal_bitrate(self) -> int | None:
        """The (arbitration phase) bit rate [bit/s]: ``bitrate``, else the bit timing's."""
        c = self.resolved()
        if c.bitrate is not None:
            return c.bitrate
        timing = c.options.get("timing")
        rate = getattr(timing, "nom_bitrate", None) or getattr(timing, "bitrate", None)
        return int(rate) if rate else None

    def describe(self) -> str:
        """``interface:channel``, the bit rate and every option, e.g. for the first line a command
        prints."""
        c = self.resolved()
        defaults = backend_defaults(c.interface)
        channel = c.channel if c.channel is not None else defaults.get("channel", "")
        text = f"{c.interface}:{channel}"
        if c.bitrate:
            text += f" at {_rate(c.bitrate)}"
        # what python-can fills in is named too: two udp_multicast rigs on one machine must
        # differ in their port (the group alone does not keep them apart on Linux)
        extra = ["default channel"] if c.channel is None else []
        extra += [f"{k}={_text(k, v)}" for k, v in sorted(c.options.items())]
        if "port" in defaults and "port" not in c.options:
            extra.append(f"default port={defaults['port']}")
        return text + (f" ({', '.join(extra)})" if extra else "")

    def as_dict(self) -> dict:
        """JSON-ready: interface, channel, bitrate and the options (timings as their text)."""
        c = self.resolved()
        out: dict[str, Any] = {"interface": c.interface, "channel": c.channel, "bitrate": c.bitrate}
        out.update({k: _jsonable(v) for k, v in c.options.items()})
        return out

    def kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``can.Bus`` (``channel`` and ``interface`` included)."""
        c = self.resolved()
        out: dict[str, Any] = {"interface": c.interface, "channel": c.channel, **c.options}
        if c.bitrate is not None:
            out["bitrate"] = c.bitrate
        return out


@functools.cache
def backend_defaults(interface: str | None) -> dict[str, Any]:
    """python-can's defaults of a back end's ``channel`` and ``port`` where it has them (e.g.
    ``udp_multicast``'s group and port 43113); empty when it has none or cannot be imported."""
    import importlib
    import inspect

    try:
        module, name = can.interfaces.BACKENDS[interface]  # type: ignore[index]
        params = inspect.signature(getattr(importlib.import_module(module), name).__init__).parameters
    except Exception:  # noqa: BLE001 - an unknown or unimportable back end: nothing to name
        return {}
    out: dict[str, Any] = {}
    for key in ("channel", "port"):
        default = params[key].default if key in params else None
        if isinstance(default, str | int) and not isinstance(default, bool) and default != "":
            out[key] = default
    return out


def user_config(context: str | None = None, interface: str | None = None) -> dict[str, Any]:
    """The user's python-can configuration (``can.util.load_config``, its ``context`` section) as
    it applies to ``interface``: all of it when it names that interface, or names none (its keys
    then apply to the one given); ``{}`` when it names another interface, or when neither it nor
    the caller names one. ``BusError`` when it names one python-can does not know."""
    try:
        named = _configured_interface(context)
        if (named is not None and interface is not None and named != interface) or (
            named is None and interface is None
        ):
            return {}
        given = {"interface": interface} if interface is not None else None
        return dict(can.util.load_config(config=given, context=context))
    except can.CanInterfaceNotImplementedError as exc:
        raise BusError(f"your python-can configuration names the CAN interface {named!r}: {exc}") from None
    except (ValueError, TypeError, OSError) as exc:
        raise BusError(f"cannot read your python-can configuration: {exc}") from None


_CONTEXT_VARIABLES = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG")  # can.util's


def check_context(context: str) -> None:
    """``BusConfigError`` unless the python-can configuration has the section ``context``: in one
    of its files (``can.util.CONFIG_FILES``, read as ``can.util.load_file_config`` reads them) or
    as a ``CAN_CONFIG_<context>`` (``CAN_INTERFACE_<context>``, ...) environment variable; python-can
    itself silently falls back to ``[default]``, so a mistyped context would go unnoticed."""
    import configparser
    import os

    if any(os.environ.get(f"{var}_{context}") for var in _CONTEXT_VARIABLES):
        return
    files = list(can.util.CONFIG_FILES)
    found: list[str] = []
    for name in files:
        path = os.path.expanduser(name)
        if not os.path.isfile(path):
            continue
        parser = configparser.ConfigParser()
        try:
            parser.read(path)
        except configparser.Error as exc:
            raise BusConfigError(
                f"cannot read your python-can configuration {path}: {one_line(exc)}"
            ) from None
        if parser.has_section(context):
            return
        found.append(f"{name} [{', '.join(parser.sections())}]")
    where = f"found: {'; '.join(found)}" if found else "none of them exists"
    raise BusConfigError(
        f"--bus-context {context}: no section [{context}] in the python-can configuration files "
        f"{', '.join(files)} ({where}), nor a CAN_CONFIG_{context} variable"
    )


def _configured_interface(context: str | None) -> str | None:
    sources = [can.rc, can.util.load_environment_config(context), can.util.load_environment_config()]
    sources += [can.util.load_file_config(section=context or "default"), can.util.load_file_config()]
    for src in sources:
        name = src.get("interface") or src.get("bustype")
        if name:
            return str(name)
    return None


def with_timing(options: Mapping[str, Any]) -> dict[str, Any]:
    """Options with python-can's bit-timing keys (``f_clock``, ``brp``, ... or ``nom_brp``, ...,
    ``data_sjw``) turned into a ``can.BitTiming``/``can.BitTimingFd`` ``timing``, as python-can does
    for its configuration files."""
    opts = dict(options)
    if "timing" in opts:
        return opts
    for keys, cls in ((_TIMING_FD_KEYS, can.BitTimingFd), (_TIMING_KEYS, can.BitTiming)):
        if set(keys) <= set(opts):
            try:
                opts["timing"] = cls(**{k: int(opts.pop(k)) for k in keys}, strict=False)
            except (ValueError, TypeError) as exc:
                raise BadInput(f"bus timing {', '.join(keys)}: {exc}") from None
            break
    return opts


_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*$")


def parse_option(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` of ``--bus-option``: integers (also ``0x..``), floats, ``true``/``false``,
    ``none``, JSON lists and objects (``[...]``, ``{...}``), else the text itself."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not _IDENT.match(key):
        raise BadInput(f"--bus-option {text!r}: expected KEY=VALUE with KEY a python-can keyword")
    if key in _FIELDS:
        raise BadInput(f"--bus-option {key}: use --{key} instead")
    return key, parse_value(raw.strip(), f"--bus-option {key}")


def parse_value(raw: str, what: str = "value") -> Any:
    low = raw.lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    if low in ("none", "null"):
        return None
    if raw[:1] in "[{":
        try:
            return json.loads(raw)
        except json.JSONDecodeError as exc:
            raise BadInput(f"{what}: {raw!r} is not valid JSON ({exc.msg})") from None
    for conv in (lambda s: int(s, 0), float):
        try:
            return conv(raw)
        except ValueError:
            pass
    return raw


def open_bus(config: BusConfig | None = None, **kwargs: Any) -> can.BusABC:
    """Open a python-can bus with exactly the resolved configuration (and ``kwargs``, e.g.
    ``can_filters``). A bus that cannot exist as configured (no such channel, a keyword or value
    the back end refuses) raises ``BusConfigError`` (bad input); one that fails to open (a driver
    missing, hardware absent or down) ``BusError``; each one line naming the bus."""
    cfg = (config or BusConfig()).checked().resolved()
    opts = {**cfg.kwargs(), **kwargs}
    if cfg.interface == "virtual":
        opts.setdefault("receive_own_messages", False)
    with _HeldLog() as held:  # what python-can logs while opening goes into the error, or after it
        try:
            if opts.get("interface") == "udp_multicast":
                return _udp_multicast(opts)
            # the configuration is resolved already: python-can must not merge its files in again
            return can.Bus(ignore_config=True, **opts)
        except Exception as exc:
            _shut_half_built(exc)
            said = held.fold()
            text = f"cannot open CAN bus {cfg.describe()}: {exc}" + (f" (python-can: {said})" if said else "")
            if "msgpack" in str(exc):  # python-can's udp_multicast needs it; our extra installs it
                text += ": pip install 'piezo-hil[udp]' (or msgpack)"
            refused = isinstance(exc, TypeError | ValueError | OverflowError | socket.gaierror)
            if refused and not isinstance(exc, can.CanError):
                raise BusConfigError(text) from exc
            raise BusError(text) from exc


def _udp_multicast(opts: dict[str, Any]) -> can.BusABC:
    """python-can's ``udp_multicast`` bus, opened as ``can.Bus`` would, without its own echoes
    (``hil.udp_echo``)."""
    from hil.udp_echo import EchoFreeUdpMulticastBus

    kw = {k: v for k, v in opts.items() if k not in ("interface", "channel")}
    if opts.get("channel") is None:
        return EchoFreeUdpMulticastBus(**kw)
    return EchoFreeUdpMulticastBus(opts["channel"], **kw)


def _check_channel(cfg: BusConfig, what: str) -> None:
    """Refuse, before python-can is asked, a channel or port that cannot exist on this machine:
    a SocketCAN interface that is not there, a ``udp_multicast`` group that is no multicast address,
    a UDP port outside 1-65535."""
    ch = cfg.channel
    if cfg.interface == "socketcan" and isinstance(ch, str) and ch and hasattr(socket, "if_nameindex"):
        have = sorted(name for _, name in socket.if_nameindex())
        if ch not in have:
            raise BusConfigError(
                f"CAN bus {cfg.describe()}: {what} {ch!r} is no network interface of this "
                f"machine (it has: {', '.join(have) or 'none'})"
            )
    if cfg.interface == "udp_multicast":
        if ch is not None:
            try:
                multicast = ipaddress.ip_address(str(ch)).is_multicast
            except ValueError:
                multicast = False
            if not multicast:
                raise BusConfigError(
                    f"CAN bus {cfg.describe()}: {what} {ch!r} is not a multicast group "
                    "address (udp_multicast needs IPv4 224.0.0.0/4 or IPv6 ff00::/8, e.g. 239.74.163.2)"
                )
        port = cfg.options.get("port")
        if port is not None and (isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536):
            raise BusConfigError(
                f"CAN bus {cfg.describe()}: port {port!r} must be a whole number 1-65535 "
                "(--bus-option port=N)"
            )


def _shut_half_built(exc: BaseException) -> None:
    """Shut down the bus objects whose constructor raised ``exc``: python-can's ``BusABC.__del__``
    would otherwise log "... was not properly shut down" when the error is freed, a second line
    after the one that says why."""
    for frame, _ in traceback.walk_tb(exc.__traceback__):
        obj = frame.f_locals.get("self")
        if isinstance(obj, can.BusABC) and not getattr(obj, "_is_shutdown", True):
            with contextlib.suppress(Exception):
                obj.shutdown()  # best effort, as __del__ would: the back end may be half set up
            obj._is_shutdown = True


class _HeldLog(logging.Handler):
    """Holds what python-can's loggers say while a bus opens (a back end's import warnings, such as
    a missing driver library): on failure its warnings are folded into the one-line error, the rest
    handled as usual; on success everything is handled as usual."""

    def __init__(self) -> None:
        super().__init__(logging.NOTSET)
        self.records: list[logging.LogRecord] = []
        self._log = logging.getLogger("can")
        self._propagate = True

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def __enter__(self) -> _HeldLog:
        self._propagate = self._log.propagate
        self._log.addHandler(self)
        self._log.propagate = False  # held, then handled once
        return self

    def __exit__(self, *exc: object) -> None:
        self._log.removeHandler(self)
        self._log.propagate = self._propagate
        for record in self.records:
            logging.getLogger(record.name).handle(record)

    def fold(self) -> str:
        """The held warnings as one text; they are no longer handled on exit."""
        said = [r for r in self.records if r.levelno >= logging.WARNING]
        self.records = [r for r in self.records if r.levelno < logging.WARNING]
        return "; ".join(one_line(r.getMessage(), 200) for r in said)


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
    out: list[can.Message] = []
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


def _rate(bits: float) -> str:
    for unit, scale in (("Mbit/s", 1e6), ("kbit/s", 1e3)):
        if bits >= scale:
            return f"{bits / scale:g} {unit}"
    return f"{bits:g} bit/s"


def _text(key: str, v: Any) -> str:
    if isinstance(v, can.BitTiming | can.BitTimingFd):
        return str(v)
    if key.endswith("bitrate") and isinstance(v, int | float) and not isinstance(v, bool):
        return _rate(v)
    if key == "hop_limit" and v == 0:
        return "0: this machine only"
    return str(v)


def _jsonable(v: Any) -> Any:
    if isinstance(v, bool | int | float | str) or v is None:
        return v
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    return repr(v)


class Demux:
    """One bus shared by several nodes' exchanges, each through a ``Port`` that sees the frames of
    its identifiers only (a stage's axes: one socket, or one virtual-bus object, for all of them,
    so a frame is received once, not once per node). Single-threaded: the ports are read by the
    thread that owns them; a frame of no port's identifiers goes to the first port (which counts
    it among the other identifiers it saw)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.ports: list[Port] = []
        self._by_id: dict[int, Port] = {}

    def port(self, ids: Iterable[int]) -> Port:
        """A port for the frames of ``ids`` (11-bit identifiers)."""
        p = Port(self)
        for i in ids:
            if i in self._by_id:
                raise ValueError(f"identifier 0x{i:X} has a port already")
            self._by_id[i] = p
        self.ports.append(p)
        return p

    def _route(self, msg: can.Message) -> Port:
        return self._by_id.get(msg.arbitration_id) or self.ports[0]

    def pump(self) -> None:
        """Every frame waiting on the bus now into its port's queue, once for all ports: each
        port's next receive without a wait then takes its queue alone (a lock-step tick reads the
        bus once, not once per node)."""
        bus = self.bus
        by_id, first = self._by_id, self.ports[0]
        while True:
            msg = bus.recv(0.0)
            if msg is None:
                if _still_waiting(bus):
                    continue
                break
            (by_id.get(msg.arbitration_id) or first).queue.append(msg)
        for p in self.ports:
            p.pumped = True


class Port:
    """What a node's exchange needs of a bus (``send``, ``recv``), on a ``Demux``."""

    _filters = None  # drain's question: no filter applied in Python here

    def __init__(self, demux: Demux) -> None:
        self.demux = demux
        self.queue: collections.deque[can.Message] = collections.deque()
        self.pumped = False  # the bus was read into the queues since this port last found it empty
        self.channel_info = getattr(demux.bus, "channel_info", "the bus")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.demux.bus.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.queue:
            return self.queue.popleft()
        if self.pumped and not timeout:  # read just now for every port (``Demux.pump``)
            self.pumped = False
            return None
        bus = self.demux.bus
        end = None if timeout is None else time.perf_counter() + timeout
        while True:
            left = None if end is None else max(0.0, end - time.perf_counter())
            msg = bus.recv(left)
            if msg is None:
                if left == 0.0 and _still_waiting(bus):  # a frame its Python filter dropped came first
                    continue
                return None
            owner = self.demux._route(msg)
            if owner is self:
                return msg
            owner.queue.append(msg)

    def fileno(self) -> int:
        raise NotImplementedError

    def shutdown(self) -> None:
        """The demux's bus is shut down by its owner."""
