"""CAN logs: the raw traffic in any format python-can both writes and reads, and a reader that
rebuilds a recording (``t`` [s], ``u`` [V], ``y`` [m]) from one with the DBC and a model.

python-can chooses the file format by suffix (``can.Logger``/``can.LogReader``, its
``MESSAGE_WRITERS``/``MESSAGE_READERS`` registries); ``.mf4`` needs asammdf. The writer keeps the
entries in time order (frames are handed to it when the loop drains them, which can be after a
later command was sent) and marks the frames sent from this end as sent (``is_rx=False``).
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import time
from pathlib import Path
from typing import Any

import can
import numpy as np

from hil.errors import RecordingError
from hil.recording import Recording

# what python-can writes and reads back (``.txt`` is write-only)
LOG_SUFFIXES: tuple[str, ...] = tuple(
    sorted(set(can.io.logger.MESSAGE_WRITERS) & set(can.io.player.MESSAGE_READERS))
)
REORDER_S = 0.05  # a frame reaches the log at most this much after a later one [s]
FLUSH_STALL_S = 5.0  # a buffering writer whose queue does not shrink for this long is dead [s]


def log_suffix(path: str | Path) -> str:
    """The python-can format of ``path`` (``.blf``, ``.log``, ...; ``.gz`` compressed text formats
    count as their inner suffix)."""
    p = Path(path)
    suffixes = [s.lower() for s in p.suffixes]
    if len(suffixes) >= 2 and suffixes[-1] == ".gz":
        return suffixes[-2]
    return p.suffix.lower()


def is_can_log(path: str | Path) -> bool:
    return log_suffix(path) in LOG_SUFFIXES


def check_log_path(path: str | Path) -> Path:
    """``path`` if python-can can write and read it back, else a ``RecordingError`` naming it."""
    p = Path(path)
    suffix = log_suffix(p)
    if suffix not in LOG_SUFFIXES:
        raise RecordingError(
            f"{p}: a CAN log must end in one of {', '.join(LOG_SUFFIXES)} (python-can's formats it "
            "can also read back)"
        )
    if suffix == ".mf4" and not _has_asammdf():
        raise RecordingError(f"{p}: .mf4 logs need asammdf (pip install 'piezo-hil[mf4]')")
    return p


def _has_asammdf() -> bool:
    from can.io import mf4

    return getattr(mf4, "asammdf", None) is not None


class CanLog:
    """Raw CAN traffic to a python-can logger chosen by suffix, in time order; ``None``: nowhere.

    Frames are held up to ``REORDER_S`` and written oldest first; a frame later than that is still
    written (counted in ``late``). Call with each frame seen or sent (``sent=True`` marks it
    ``is_rx=False``). ``channel``: the bus's channel, written for frames that name none (the ones
    sent from here), so a log says which bus both directions were on.
    """

    def __init__(self, path: str | Path | None, channel: str | int | None = None):
        self.channel = channel
        self.logger: can.io.generic.MessageWriter | None = None
        self.path = None if path is None else check_log_path(path)
        self._heap: list[tuple[float, int, can.Message]] = []
        self._seq = itertools.count()
        self._newest = -float("inf")
        self._written = -float("inf")
        self.late = 0
        self.frames = 0
        self.failed: OSError | None = None  # the write that failed (a full disk), named
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            try:
                self.logger = can.Logger(str(self.path))
            except Exception as exc:  # python-can raises several types per format
                raise RecordingError(f"{self.path}: cannot write the CAN log ({exc})") from None

    def __call__(self, msg: can.Message, sent: bool | None = None) -> None:
        if self.logger is None or self.failed is not None:  # raised once: the rest is not logged
            return
        if sent is not None:
            msg.is_rx = not sent
        if msg.channel is None and self.channel is not None:
            msg.channel = self.channel
        ts = msg.timestamp
        heapq.heappush(self._heap, (ts, next(self._seq), msg))
        if ts > self._newest:
            self._newest = ts
        horizon = self._newest - REORDER_S
        heap = self._heap
        while heap and heap[0][0] <= horizon:
            self._write(heapq.heappop(heap)[2])

    def _write(self, msg: can.Message) -> None:
        if msg.timestamp < self._written:
            self.late += 1
        else:
            self._written = msg.timestamp
        try:
            self.logger.on_message_received(msg)  # type: ignore[union-attr]  # open while frames come
        except OSError as exc:  # a full disk: python-can's writers do not name the file
            from hil.files import named

            self.failed = named(exc, self.path or "the CAN log")
            raise self.failed from None
        self.frames += 1

    def close(self) -> None:
        """Write the frames held and close the log. After a failed write (a full disk) what is
        held is dropped and closing is tried once, quietly: the error was raised already."""
        if self.logger is None:
            return
        logger, self.logger = self.logger, None
        if self.failed is not None:
            self._heap.clear()
            with contextlib.suppress(Exception):
                logger.stop()
            return
        self.logger = logger
        try:
            while self._heap:
                self._write(heapq.heappop(self._heap)[2])
            _flush_buffered(logger, self.path)
            logger.stop()
        except OSError as exc:
            from hil.files import named

            raise named(exc, self.path or "the CAN log") from None
        finally:
            self.logger = None


def _flush_buffered(logger: can.io.generic.MessageWriter, path: Path | None) -> None:
    """Wait until a writer that buffers in a thread (python-can's ``SqliteWriter``) has taken every
    frame from its queue: its ``stop()`` writes one last batch of at most 500 and drops the rest (a
    1 s lock-step run kept 474 of 1,009 commands). Once the queue is empty, the frames its thread
    holds are written by ``stop()``. A queue that stops shrinking (the thread died) is an error."""
    buffer = getattr(logger, "buffer", None)
    if not isinstance(logger, can.BufferedReader) or buffer is None:
        return
    left, since = buffer.qsize(), time.monotonic()
    while left:
        time.sleep(0.005)
        now_left = buffer.qsize()
        if now_left < left:
            left, since = now_left, time.monotonic()
        elif time.monotonic() - since > FLUSH_STALL_S:
            raise RecordingError(f"{path}: the CAN log's writer thread stopped with {left} frames unwritten")


class LoggedBus:
    """A python-can bus whose traffic, both ways, also goes to a ``CanLog`` (for ``hil sim --log``:
    the node's side of the exchange)."""

    def __init__(self, bus: can.BusABC, log: CanLog):
        self._bus = bus
        self.log = log

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._bus.send(msg, timeout)
        self.log(msg, sent=True)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self._bus.recv(timeout)
        if msg is not None:
            self.log(msg, sent=False)
        return msg

    def shutdown(self) -> None:
        try:
            self._bus.shutdown()
        finally:
            self.log.close()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)


def read_can_log(path: str | Path, model=None) -> Recording:
    """Rebuild ``t, u, y`` from a CAN log: each valid encoder frame is a sample, ``u`` the command
    it answers (its ``SyncCounter``; else the last command before it by time stamp), ``y`` its
    counts times ``model``'s encoder resolution [m]. So ``y[k]`` answers ``u[k]``: the recording's
    ``y_lag_samples`` is 0 (a loop's CSV recording, where ``y[k]`` answers ``u[k-1]``, has 1).

    Frames failing the CRC or flagged (signal lost, overspeed) are skipped and counted; of frames
    sharing a time stamp the last in the file is kept (a log's stamps can be coarser than the
    traffic). ``model`` is required: the log holds counts, and only the model says their size.
    """
    from hil.protocol import Codec

    p = Path(path)
    if model is None:
        raise RecordingError(
            f"{p}: a CAN log holds encoder counts; give the model (--model) whose encoder wrote it"
        )
    res = float(model.encoder.resolution)
    codec = Codec()
    cmd_id = codec.message("AmpCommand").frame_id
    enc_id = codec.message("EncoderPosition").frame_id
    dec_cmd, dec_enc = codec.fast_decoder("AmpCommand"), codec.fast_decoder("EncoderPosition")
    i_volts = codec.signal_names("AmpCommand").index("VoltageSetpoint")
    enc_names = codec.signal_names("EncoderPosition")
    i_counts = enc_names.index("PositionCounts")
    i_flags = [enc_names.index(n) for n in ("SignalLost", "Overspeed") if n in enc_names]
    # the synchronised exchange (dbc/README.md): an answer names the command it answers
    i_sync = enc_names.index("SyncCounter") if "SyncCounter" in enc_names else None
    i_cmd_ctr = codec.signal_names("AmpCommand").index("Counter")
    by_counter: dict[int, float] = {}
    frames = []
    where: list[int] = []  # each frame's place in the log (1: its first entry)
    declared = None  # a BLF header's file size [bytes]
    failed = None
    try:
        with can.LogReader(str(p)) as reader:
            declared = getattr(reader, "file_size", None) if log_suffix(p) == ".blf" else None
            for k, msg in enumerate(reader, 1):
                if msg.is_error_frame or msg.is_remote_frame:
                    continue
                if msg.arbitration_id in (cmd_id, enc_id):
                    frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))
                    where.append(k)
    except FileNotFoundError:
        raise RecordingError(f"{p}: no such file") from None
    except Exception as exc:  # python-can's readers raise many types on a damaged file
        failed = exc
    notes = damage(p, declared, frames)
    if failed is not None:
        if not (notes and frames):  # damaged, and not only cut at its end
            raise RecordingError(f"{p}: cannot read CAN log ({failed})") from None
        notes[-1] += f" (python-can stopped there: {failed})"
    frames = longest_run(p, frames, where, notes)
    frames.sort(key=lambda f: f[0])  # stable: equal stamps keep the file's order
    t: list[float] = []
    u: list[float] = []
    y: list[float] = []
    u_now = 0.0
    rejected = 0
    for ts, fid, data in frames:
        if fid == cmd_id:
            f = dec_cmd(data)
            if f is None:
                rejected += 1
            else:
                u_now = f[i_volts]
                by_counter[f[i_cmd_ctr]] = u_now
            continue
        f = dec_enc(data)
        if f is None or any(f[i] for i in i_flags):
            rejected += 1
            continue
        u_k = by_counter.get(f[i_sync], u_now) if i_sync is not None else u_now
        if t and ts == t[-1]:
            u[-1], y[-1] = u_k, f[i_counts] * res
            continue
        t.append(ts)
        u.append(u_k)
        y.append(f[i_counts] * res)
    if not t:
        raise RecordingError(f"{p}: no valid encoder frames in the CAN log")
    ta = np.asarray(t)
    meta = {
        "source_format": "can_log",
        "model_file": model.source,
        "encoder_resolution_m": res,
        "rejected_frames": rejected,
        # each y is the answer to the command whose u it is paired with: no lag
        "y_lag_samples": 0,
        "start_timestamp": float(ta[0]),
        **({"damage": notes} if notes else {}),
    }
    return Recording({"t": ta - ta[0], "u": np.asarray(u), "y": np.asarray(y)}, meta, str(p), notes)


def damage(p: Path, declared: int | None, frames: list) -> list[str]:
    """What says a CAN log was cut (one note each, naming the file and where): a BLF file shorter
    than its header says (or a header never completed: the writer did not close it), a text log
    whose last line has no line end, an ASC log without its closing ``End TriggerBlock``."""
    notes = []
    size = p.stat().st_size
    last = f"; the last frame read is at t = {frames[-1][0] - frames[0][0]:.6g} s" if frames else ""
    if declared is not None:
        if declared > size:
            notes.append(
                f"{p}: truncated: its header says {declared} bytes, the file has {size}: the frames "
                f"after the cut are missing ({len(frames)} read{last})"
            )
        elif declared < size:
            notes.append(
                f"{p}: its header was never completed (the program writing it did not close it): "
                f"the last frames may be missing ({len(frames)} read{last})"
            )
        return notes
    suffix = log_suffix(p)
    if suffix not in (".asc", ".log", ".csv", ".trc") or p.suffix.lower() == ".gz":
        return notes
    with p.open("rb") as f:
        f.seek(max(0, size - 256))
        tail = f.read()
    if tail and not tail.endswith(b"\n"):
        notes.append(f"{p}: truncated: its last line has no line end, cut short{last}")
    elif suffix == ".asc" and b"End TriggerBlock" not in tail:
        notes.append(f"{p}: truncated: no 'End TriggerBlock' at its end (the log was not closed){last}")
    return notes


def longest_run(p: Path, frames: list, where: list[int], notes: list[str]) -> list:
    """``frames`` (in the file's order, ``where``: their entries in it) less the parts before
    or after a jump of their clock back by more than ``REORDER_S`` (a reset clock, two logs
    joined): the longest stretch is kept and a note in ``notes`` says where each jump is; sorted
    as one, the stretches would interleave (and the diagnosis blame "uneven sampling")."""
    if len(frames) < 2:
        return frames
    ts = np.fromiter((f[0] for f in frames), float, len(frames))
    jumps = np.flatnonzero(np.diff(ts) < -REORDER_S) + 1
    if not jumps.size:
        return frames
    edges = [0, *jumps.tolist(), len(frames)]
    runs = [(b - a, -a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    _, a, b = max(runs)
    a = -a
    t0 = ts[0]
    said = ", ".join(
        f"entry {where[k]} (from t = {ts[k - 1] - t0:.6g} s to {ts[k] - t0:.6g} s)" for k in jumps[:3]
    )
    more = f" and {jumps.size - 3} more" if jumps.size > 3 else ""
    notes.append(
        f"{p}: its clock jumps back at {said}{more}: entries {where[a]} to {where[b - 1]}, the longest "
        "stretch in time order, are read, the other frames left out"
    )
    return frames[a:b]
