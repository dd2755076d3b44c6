"""The CAN contract: the DBC database, a codec in physical units, a fast path, and E2E checks.

The DBC in ``dbc/`` is the one definition of the frames. ``Codec`` encodes and decodes by message
name through cantools; ``Codec.fast_encoder``/``fast_decoder`` are generated at start-up from the
cantools signal layouts (little-endian signals, one 64-bit integer per frame) for the loop's hot
path (the CRC as an affine map of the 64-bit frame, four table lookups). Every frame carries a
4-bit rolling counter and a CRC-8 (SAE J1850, poly 0x1D) over its CAN id (2 bytes, little-endian)
and the payload bytes other than the CRC byte.
"""

from __future__ import annotations

import copy
import os
import zlib
from collections import Counter as _Tally
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.database.can import Database, Message

from hil.errors import ProtocolError


def _shipped_dbc() -> Path:
    """The DBC shipped in the distribution as ``hil.dbc`` (mapped onto the repository's ``dbc/``),
    else, in a checkout or an editable install, the repository's ``dbc/piezo_hil.dbc``."""
    try:
        p = Path(str(resources.files("hil.dbc").joinpath("piezo_hil.dbc")))
    except ModuleNotFoundError:
        p = None
    if p is not None and p.is_file():
        return p
    return Path(__file__).resolve().parent.parent / "dbc" / "piezo_hil.dbc"


REPO_DBC = _shipped_dbc()
LOOP_FRAMES = ("AmpCommand", "AmpStatus", "EncoderPosition", "Heartbeat")
# protocol version 2 (one node, no NodeInfo): its frames are version 3's of node 0, bit for bit,
# so a version-2 node is driven as node 0 (its encoder unchecked); never with other nodes
V2_LAYOUT_ID = 39635
AXES = ("x", "y", "z", "theta", "tip", "tilt")  # the DBC's Axis value table, lower case (255: none)

# value tables of the DBC, mirrored as constants for readable code (checked against the DBC in tests)
STATE_DISABLED, STATE_ENABLED, STATE_FAULT = 0, 1, 2
FAULT_NONE, FAULT_NOT_ENABLED, FAULT_WATCHDOG, FAULT_OUT_OF_RANGE = 0, 1, 2, 3
FAULT_BAD_CRC, FAULT_BAD_COUNTER, FAULT_BAD_DLC, FAULT_AMPLIFIER = 4, 5, 6, 7


def dbc_path() -> Path:
    """The DBC: ``$PIEZO_HIL_DBC`` if set, else the one shipped with the package (``REPO_DBC``)."""
    env = os.environ.get("PIEZO_HIL_DBC")
    return Path(env) if env else REPO_DBC


def load_database(path: str | Path | None = None) -> Database:
    """Load and check the DBC strictly with cantools."""
    p = dbc_path() if path is None else Path(path)
    try:
        db = cantools.database.load_file(str(p), strict=True)
        if not isinstance(db, Database):
            raise ProtocolError(f"{p}: not a CAN database")
    except FileNotFoundError:
        raise ProtocolError(f"{p}: DBC file not found") from None
    except ProtocolError:
        raise
    except Exception as exc:  # cantools raises several parser error types
        raise ProtocolError(f"{p}: cannot load DBC ({exc})") from None
    for name in LOOP_FRAMES:
        try:
            db.get_message_by_name(name)
        except KeyError:
            raise ProtocolError(f"{p}: DBC lacks the frame {name}") from None
    return db


def layout_fingerprint(db: Database) -> int:
    """16 bits of a CRC-32 of the frame layouts (ids, lengths, signal positions and scalings).

    Only for the repository's own check that the DBC's ``LayoutId`` attribute was updated with a
    layout change (``tests/test_protocol.py``); the wire carries the attribute, which a third
    party reads from the DBC (dbc/README.md)."""
    parts = []
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        parts.append(f"{m.frame_id}:{m.name}:{m.length}")
        for s in sorted(m.signals, key=lambda s: s.start):
            parts.append(
                f"{s.name}:{s.start}:{s.length}:{s.byte_order}:{s.is_signed}:{s.scale!r}:{s.offset!r}"
            )
    return zlib.crc32(";".join(parts).encode()) & 0xFFFF


def layout_id(db: Database) -> int:
    """The ``LayoutId`` attribute of the database: what the node's heartbeat must carry."""
    attr = db.dbc.attributes.get("LayoutId") if db.dbc else None
    return int(attr.value) if attr is not None else 0


def protocol_version(db: Database) -> int:
    """The ``ProtocolVersion`` attribute of the database."""
    attr = db.dbc.attributes.get("ProtocolVersion") if db.dbc else None
    return int(attr.value) if attr is not None else 0


def node_id_stride(db: Database) -> int:
    """The ``NodeIdStride`` attribute: node n's frames have the DBC's ids plus n times it."""
    attr = db.dbc.attributes.get("NodeIdStride") if db.dbc else None
    return int(attr.value) if attr is not None else 0


def max_nodes(db: Database) -> int:
    """The ``MaxNodes`` attribute: the node ids are 0 to ``max_nodes - 1``."""
    attr = db.dbc.attributes.get("MaxNodes") if db.dbc else None
    return int(attr.value) if attr is not None else 1


def cycle_time(db: Database, name: str) -> float:
    """``GenMsgCycleTime`` of a message [s]."""
    ms = db.get_message_by_name(name).cycle_time
    return (ms or 0) / 1000.0


def other_encoder(said: float, model: float) -> bool:
    """Whether a node's NodeInfo ``MetresPerCount`` ``said`` [m] is another encoder than the model
    file's ``model`` [m per count]: the frame carries whole femtometres, so a relative 1e-4, or one
    of its units on a finer encoder, is the same one."""
    return said <= 0 or abs(said - model) > max(1e-4 * model, 1e-15)


# --------------------------------------------------------------------------- CRC-8 SAE J1850


def _crc8_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return table


CRC8_TABLE = _crc8_table()


def crc8(data: bytes | bytearray, init: int = 0xFF) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, init 0xFF, final xor 0xFF)."""
    crc = init
    t = CRC8_TABLE
    for b in data:
        crc = t[crc ^ b]
    return crc ^ 0xFF


# --------------------------------------------------------------------------- codec


class Codec:
    """Encode and decode the DBC's messages by name, in physical units; ``node_id``: the frames
    of that node (protocol version 3: the DBC's ids plus ``NodeIdStride`` times it, so the CRC,
    which covers the id, tells every node's frames apart too)."""

    def __init__(self, db: Database | None = None, node_id: int = 0) -> None:
        self.path = dbc_path() if db is None else None  # where the database came from, if known
        self.db = load_database() if db is None else db
        most = max_nodes(self.db)
        if isinstance(node_id, bool) or not isinstance(node_id, int) or not 0 <= node_id < most:
            raise ProtocolError(f"node id {node_id!r}: this DBC has node ids 0 to {most - 1}")
        self.node_id = node_id
        if node_id:
            self.db = copy.deepcopy(self.db)
            step = node_id_stride(self.db) * node_id
            for m in self.db.messages:
                m.frame_id = m.frame_id + step
            self.db.refresh()
        self.messages = {m.name: m for m in self.db.messages}
        self.by_id = {m.frame_id: m for m in self.db.messages}
        self.version = protocol_version(self.db)
        self.layout_id = layout_id(self.db)

    def __repr__(self) -> str:
        node = f", node_id={self.node_id}" if self.node_id else ""
        if self.path is None:
            return f"<Codec of a database with {len(self.messages)} messages{node}>"
        return f"Codec(load_database({str(self.path)!r}){node})"

    def for_node(self, node_id: int) -> Codec:
        """The same DBC's codec for node ``node_id``."""
        c = Codec(self._base_db(), node_id)
        c.path = self.path
        return c

    def _base_db(self) -> Database:
        if not self.node_id:
            return self.db
        db = copy.deepcopy(self.db)
        step = node_id_stride(db) * self.node_id
        for m in db.messages:
            m.frame_id = m.frame_id - step
        db.refresh()
        return db

    def accepts(self, version: int, layout: int) -> bool:
        """Whether a node's heartbeat (``ProtocolVersion``, ``LayoutId``) speaks this contract:
        this DBC's, or protocol version 2 as node 0 (its frames are this DBC's of node 0)."""
        if version == self.version and layout == self.layout_id:
            return True
        return self.version == 3 and version == 2 and layout == V2_LAYOUT_ID and self.node_id == 0

    def message(self, name: str) -> Message:
        """The cantools message ``name``, or ``ProtocolError``."""
        try:
            return self.messages[name]
        except KeyError:
            raise ProtocolError(f"no message {name!r} in the DBC") from None

    def encode(self, name: str, signals: dict[str, float]) -> bytes:
        """cantools encode, with the CRC signal computed (``CRC`` and ``Counter`` as given)."""
        msg = self.message(name)
        try:
            data = bytearray(msg.encode({"CRC": 0, **signals}, strict=True))
        except Exception as exc:
            raise ProtocolError(f"{name}: cannot encode {signals!r} ({exc})") from None
        _put_crc(msg, data)
        return bytes(data)

    def decode(self, name: str, data: bytes | bytearray) -> dict[str, Any]:
        """cantools decode into raw numbers (no value-table names)."""
        msg = self.message(name)
        if len(data) != msg.length:
            raise ProtocolError(f"{name}: DLC {len(data)}, expected {msg.length}")
        out: dict[str, Any] = msg.decode(bytes(data), decode_choices=False, scaling=True)  # type: ignore[assignment]
        return out

    def fast_encoder(self, name: str) -> Callable[..., bytes]:
        """``enc(**signals) -> bytes`` for one message, CRC filled in; generated from the layout."""
        enc: Callable[..., bytes] = _generate(self.message(name), encode=True)
        return enc

    def fast_decoder(self, name: str) -> Callable[[bytes | bytearray], tuple[Any, ...] | None]:
        """``dec(data) -> tuple`` of the signals in ``signal_names(name)`` order, or ``None``
        when the CRC does not match."""
        dec: Callable[[bytes | bytearray], tuple[Any, ...] | None] = _generate(
            self.message(name), encode=False
        )
        return dec

    def signal_names(self, name: str) -> tuple[str, ...]:
        """The signals of message ``name`` in layout order (the fast decoder's tuple order)."""
        return tuple(s.name for s in self.message(name).signals)


def _crc_signal(msg: Message) -> int:
    for s in msg.signals:
        if s.name == "CRC":
            if s.length != 8 or s.start % 8 or s.byte_order != "little_endian":
                raise ProtocolError(f"{msg.name}: CRC must be one byte-aligned byte")
            return int(s.start // 8)
    raise ProtocolError(f"{msg.name}: no CRC signal")


def _crc_prefix(frame_id: int) -> int:
    """CRC state after the two CAN id bytes."""
    crc = 0xFF
    for b in frame_id.to_bytes(2, "little"):
        crc = CRC8_TABLE[crc ^ b]
    return crc


def frame_crc(msg: Message, data: bytes | bytearray) -> int:
    """The CRC-8 that ``data`` of message ``msg`` must carry."""
    pos = _crc_signal(msg)
    body = bytes(data[:pos]) + bytes(data[pos + 1 :])
    return crc8(body, _crc_prefix(msg.frame_id))


def _put_crc(msg: Message, data: bytearray) -> None:
    data[_crc_signal(msg)] = frame_crc(msg, data)


_CHUNK_TABLES: dict[tuple[int, int], list[list[int]]] = {}


def _chunk_tables(n: int, crc_pos: int) -> list[list[int]]:
    """CRC-8 as an affine map of the frame: ``crc(body) = c ^ XOR_k T_k[16-bit chunk k]``.

    The CRC register update is linear over GF(2), so each byte position contributes a fixed table
    of its value (the CRC byte itself contributes its value unchanged); pairs of positions are
    merged into 65536-entry tables, four lookups per 8-byte frame. Shared by all frames of one
    length and CRC position; ``c`` (which holds the CAN id) is per frame.
    """
    key = (n, crc_pos)
    if key not in _CHUNK_TABLES:
        body = [i for i in range(n) if i != crc_pos]
        pos = []
        for i in range(n):
            if i == crc_pos:
                pos.append(list(range(256)))
                continue
            after = len(body) - body.index(i) - 1
            col = []
            for b in range(256):
                c = CRC8_TABLE[b]
                for _ in range(after):
                    c = CRC8_TABLE[c]
                col.append(c)
            pos.append(col)
        if n % 2:
            pos.append([0] * 256)
        tables = []
        for k in range(0, len(pos), 2):
            lo, hi = pos[k], pos[k + 1]
            tables.append([lo[v & 0xFF] ^ hi[v >> 8] for v in range(65536)])
        _CHUNK_TABLES[key] = tables
    return _CHUNK_TABLES[key]


def _affine_constant(frame_id: int, n: int, crc_pos: int) -> int:
    """The CRC of an all-zero payload of this frame (init, CAN id and final xor included)."""
    c = _crc_prefix(frame_id)
    for _ in range(n - 1):
        c = CRC8_TABLE[c]
    return c ^ 0xFF


def _generate(msg: Message, encode: bool) -> Any:
    """Generate a specialised encoder or decoder from the cantools layout of ``msg``."""
    for s in msg.signals:
        if s.byte_order != "little_endian":
            raise ProtocolError(f"{msg.name}.{s.name}: the fast path handles little-endian signals only")
    n = msg.length
    crc_pos = _crc_signal(msg)
    names = [s.name for s in msg.signals]
    tables = _chunk_tables(n, crc_pos)
    g: dict[str, Any] = {f"T{k}": t for k, t in enumerate(tables)}
    g.update({"ProtocolError": ProtocolError, "_round": round})
    c0 = _affine_constant(msg.frame_id, n, crc_pos)
    crc_expr = " ^ ".join(f"T{k}[(raw >> {16 * k}) & 65535]" for k in range(len(tables)))
    if encode:
        args = ", ".join(f"{nm}=0" for nm in names if nm != "CRC")
        lines = [f"def enc({args}):", "    raw = 0"]
        for s in msg.signals:
            if s.name == "CRC":
                continue
            mask = (1 << s.length) - 1
            lo = s.minimum if s.minimum is not None else None
            hi = s.maximum if s.maximum is not None else None
            v = s.name
            if lo is not None and hi is not None:
                lines.append(f"    if not ({lo!r} <= {v} <= {hi!r}):")
                lines.append(
                    f"        raise ProtocolError('{msg.name}.{v} = %r outside [{lo}, {hi}]' % ({v},))"
                )
            if s.scale == 1 and s.offset == 0 and not s.is_float:
                expr = f"int({v})"
            else:
                expr = f"_round(({v} - {s.offset!r}) / {s.scale!r})"
            lines.append(f"    raw |= ({expr} & {mask}) << {s.start}")
        lines.append(f"    raw |= ({c0} ^ {crc_expr}) << {8 * crc_pos}")
        lines.append(f"    return raw.to_bytes({n}, 'little')")
    else:
        lines = ["def dec(b):", f"    if len(b) != {n}:", "        return None"]
        lines.append("    raw = int.from_bytes(b, 'little')")
        lines.append(f"    if ({crc_expr}) != {c0}:")
        lines.append("        return None")
        outs = []
        for s in msg.signals:
            mask = (1 << s.length) - 1
            v = f"v_{s.name}"
            lines.append(f"    {v} = (raw >> {s.start}) & {mask}")
            if s.is_signed:
                lines.append(f"    if {v} & {1 << (s.length - 1)}:")
                lines.append(f"        {v} -= {1 << s.length}")
            if not (s.scale == 1 and s.offset == 0):
                lines.append(f"    {v} = {v} * {s.scale!r} + {s.offset!r}")
            outs.append(v)
        lines.append("    return (" + ", ".join(outs) + ",)")
    src = "\n".join(lines) + "\n"
    exec(compile(src, f"<fast codec {msg.name}>", "exec"), g)  # noqa: S102 - generated from the DBC
    fn = g["enc" if encode else "dec"]
    fn.source = src
    fn.signal_names = tuple(names)
    return fn


# --------------------------------------------------------------------------- E2E


MAX_DELTA_COUNTER = 2  # a counter may step by 1 or 2: one frame lost between (AUTOSAR's MaxDeltaCounter)


class E2EReceiver:
    """Counter checks on received frames (the CRC is checked by the fast decoder).

    AUTOSAR E2E's initial state: the first frame of an id after the receiver's start (or after
    ``restart(frame_id)``: a sender's restart, an enable edge) is accepted whatever its counter,
    and the counter is checked from there. A counter that steps by 1 to ``max_delta`` (mod 16)
    is accepted (``max_delta - 1`` frames lost between: counted in ``lost``, the frame itself is
    good); a repeat (step 0) or a larger step rejects the frame, and the next frame is judged
    against the rejected one. Rejections are tallied by reason.
    """

    def __init__(self, max_delta: int = MAX_DELTA_COUNTER) -> None:
        if not 1 <= max_delta <= 15:
            raise ValueError(f"max_delta must be 1..15, got {max_delta}")
        self.max_delta = max_delta
        self.last: dict[int, int] = {}
        self.rejected: _Tally[str] = _Tally()
        self.accepted = 0
        self.lost = 0  # frames missing between accepted ones (their counter skipped)

    def restart(self, frame_id: int | None = None) -> None:
        """Back to the initial state (one id, or all): the next frame sets the counter."""
        if frame_id is None:
            self.last.clear()
        else:
            self.last.pop(frame_id, None)

    def check_counter(self, frame_id: int, counter: int) -> bool:
        """Accept ``counter`` if it steps the last one of ``frame_id`` by 1 to ``max_delta`` (mod 16)."""
        prev = self.last.get(frame_id)
        self.last[frame_id] = counter
        if prev is not None:
            step = (counter - prev) & 0xF
            if not 1 <= step <= self.max_delta:
                self.rejected["counter"] += 1
                return False
            self.lost += step - 1
        self.accepted += 1
        return True

    def reject(self, reason: str) -> None:
        """Tally one rejected frame under ``reason`` (crc, dlc, counter, ...)."""
        self.rejected[reason] += 1

    @property
    def total_rejected(self) -> int:
        """Frames rejected for any reason."""
        return sum(self.rejected.values())


# --------------------------------------------------------------------------- frames on the bus


class Frame(can.Message):
    """A ``can.Message`` whose deep copy is shallow: the in-process virtual bus deep-copies every
    frame it delivers, the lock-step loop's largest cost; frames here are never mutated after
    sending (the data bytes are shared by the copies)."""

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, Any] | None = None) -> Frame:
        new = _new(Frame)
        new.timestamp, new.arbitration_id, new.is_extended_id = (
            self.timestamp,
            self.arbitration_id,
            self.is_extended_id,
        )
        new.is_remote_frame, new.is_error_frame, new.channel = (
            self.is_remote_frame,
            self.is_error_frame,
            self.channel,
        )
        new.dlc, new.data, new.is_fd, new.is_rx = self.dlc, self.data, self.is_fd, self.is_rx
        new.bitrate_switch, new.error_state_indicator = self.bitrate_switch, self.error_state_indicator
        return new


_new = object.__new__
