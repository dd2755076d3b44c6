"""Recordings: CSV with a header row in SI units (``t`` [s], ``u`` [V], ``y`` [m], and optionally
``y_ref``, ``e``, ``u_ff``, ``u_fb``), a JSON sidecar ``NAME.json``, and python-can logs.

The writer flushes every row, so an interrupted run leaves a valid file. The reader also takes
python-can logs (.blf, .asc, .log), decoded with the DBC.
"""

from __future__ import annotations

import csv
import json
import math
import platform
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import numpy as np

from hil.errors import RecordingError

COLUMNS = ("t", "u", "y", "y_ref", "e", "u_ff", "u_fb")
REQUIRED = ("t", "u", "y")
CAN_LOG_SUFFIXES = (".blf", ".asc", ".log")


def package_versions() -> dict:
    out = {"python": platform.python_version()}
    for name in ("piezo-hil", "numpy", "scipy", "python-can", "cantools", "numba"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def sidecar_path(path: str | Path) -> Path:
    return Path(path).with_suffix(".json")


class RecordingWriter:
    """Writes rows as they come, flushing each; ``meta`` goes to the sidecar (rewritten on close).

    The sidecar says ``finished: false`` (and ``rows: null``: count the CSV) until ``close``, so a
    recording whose process was killed says so; the rows written so far stay readable."""

    def __init__(self, path: str | Path, meta: dict | None = None, columns=COLUMNS):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = tuple(columns)
        self._f = self.path.open("w", newline="")
        self._f.write(",".join(self.columns) + "\n")
        self._f.flush()
        self.meta = {
            "columns": list(self.columns),
            "units": _units(self.columns),
            "versions": package_versions(),
            **(meta or {}),
        }
        self.rows = 0
        self.write_meta(finished=False)

    def write(self, *values: float) -> None:
        self._f.write(",".join(repr(float(v)) for v in values) + "\n")
        self._f.flush()
        self.rows += 1

    def write_meta(self, **extra) -> None:
        from hil.files import atomic_write_text

        self.meta.update(extra)
        self.meta["rows"] = self.rows if self.meta.get("finished") else None
        atomic_write_text(sidecar_path(self.path), json.dumps(_jsonable(self.meta), indent=2))

    def close(self, **extra) -> None:
        if not self._f.closed:
            self._f.close()
        self.write_meta(finished=True, **extra)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _units(cols) -> dict:
    u = {"t": "s", "u": "V", "y": "m", "y_ref": "m", "e": "m", "u_ff": "V", "u_fb": "V"}
    return {c: u.get(c, "") for c in cols}


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


@dataclass
class Recording:
    """A loaded recording: columns as float arrays, plus the sidecar's metadata."""

    columns: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)
    source: str = ""

    def __getitem__(self, key: str) -> np.ndarray:
        return self.columns[key]

    @property
    def t(self) -> np.ndarray:
        return self.columns["t"]

    @property
    def u(self) -> np.ndarray:
        return self.columns["u"]

    @property
    def y(self) -> np.ndarray:
        return self.columns["y"]

    def slice(self, start: int, stop: int) -> Recording:
        return Recording({k: v[start:stop] for k, v in self.columns.items()}, self.meta, self.source)

    def window(self, t_start: float | None = None, t_end: float | None = None) -> Recording:
        """The samples with ``t_start <= t <= t_end`` [s], time restarting at 0."""
        if t_start is None and t_end is None:
            return self
        lo = -np.inf if t_start is None else t_start
        hi = np.inf if t_end is None else t_end
        idx = np.flatnonzero((self.t >= lo) & (self.t <= hi))
        if idx.size < 10:
            raise RecordingError(f"{self.source}: fewer than 10 samples between t = {lo} and {hi} s")
        out = self.slice(int(idx[0]), int(idx[-1]) + 1)
        out.columns["t"] = out.columns["t"] - out.columns["t"][0]
        return out


def load_recording(path: str | Path, require=REQUIRED) -> Recording:
    """Read a CSV recording (or a python-can log); validate columns, time and values."""
    p = Path(path)
    if p.suffix.lower() in CAN_LOG_SUFFIXES:
        rec = _load_can_log(p)
    else:
        rec = _load_csv(p)
    for c in require:
        if c not in rec.columns:
            raise RecordingError(f"{p}: missing column '{c}' (have: {', '.join(rec.columns)})")
    t = rec.columns.get("t")
    if t is not None:
        if t.size < 2:
            raise RecordingError(f"{p}: fewer than two samples")
        if np.any(np.diff(t) <= 0):
            i = int(np.argmax(np.diff(t) <= 0))
            raise RecordingError(f"{p}: time is not strictly increasing at row {i + 2}")
    for c in require:
        bad = ~np.isfinite(rec.columns[c])
        if bad.any():
            raise RecordingError(
                f"{p}: NaN or infinite value in column '{c}' at row {int(np.argmax(bad)) + 2}"
            )
    return rec


def _load_csv(p: Path) -> Recording:
    try:
        with p.open(newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if not header:
                raise RecordingError(f"{p}: empty file, expected a header row")
            header = [h.strip() for h in header]
            rows = [r for r in reader if r]
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise RecordingError(f"{p}: not a text CSV file") from None
    try:
        data = np.array(rows, dtype=float) if rows else np.empty((0, len(header)))
    except ValueError:
        raise RecordingError(f"{p}: non-numeric value or ragged rows") from None
    if data.ndim != 2 or data.shape[1] != len(header):
        raise RecordingError(f"{p}: rows do not match the header's {len(header)} columns")
    meta = {}
    side = sidecar_path(p)
    if side.exists():
        try:
            meta = json.loads(side.read_text())
        except json.JSONDecodeError as exc:
            raise RecordingError(f"{side}: sidecar is not valid JSON ({exc})") from None
    return Recording({h: data[:, i] for i, h in enumerate(header)}, meta, str(p))


def _load_can_log(p: Path) -> Recording:
    """Rebuild ``t, u, y`` from a CAN log: commands give ``u``, encoder frames ``y``."""
    import can

    from hil.model import load_model
    from hil.protocol import Codec

    codec = Codec()
    meta = {}
    side = sidecar_path(p)
    model = load_model(json.loads(side.read_text()).get("model_file")) if side.exists() else load_model()
    res = model.encoder.resolution
    cmd = codec.message("AmpCommand").frame_id
    enc = codec.message("EncoderPosition").frame_id
    t, u, y = [], [], []
    u_now = 0.0
    try:
        reader = can.LogReader(str(p))
        for msg in reader:
            if msg.is_error_frame:
                continue
            if msg.arbitration_id == cmd and len(msg.data) == 8:
                u_now = codec.decode("AmpCommand", msg.data)["VoltageSetpoint"]
            elif msg.arbitration_id == enc and len(msg.data) == 8:
                t.append(msg.timestamp)
                u.append(u_now)
                y.append(codec.decode("EncoderPosition", msg.data)["PositionCounts"] * res)
    except Exception as exc:
        raise RecordingError(f"{p}: cannot read CAN log ({exc})") from None
    if not t:
        raise RecordingError(f"{p}: no encoder frames in the CAN log")
    ta = np.array(t)
    return Recording({"t": ta - ta[0], "u": np.array(u), "y": np.array(y)}, meta, str(p))


class CanLog:
    """Raw CAN traffic to a python-can logger (.blf, .asc, .log), or nowhere."""

    def __init__(self, path: str | Path | None):
        self.logger = None
        if path is not None:
            import can

            p = Path(path)
            if p.suffix.lower() not in CAN_LOG_SUFFIXES:
                raise RecordingError(f"{p}: CAN log must end in {', '.join(CAN_LOG_SUFFIXES)}")
            p.parent.mkdir(parents=True, exist_ok=True)
            self.logger = can.Logger(str(p))

    def __call__(self, msg) -> None:
        if self.logger is not None:
            self.logger.on_message_received(msg)

    def close(self) -> None:
        if self.logger is not None:
            self.logger.stop()
            self.logger = None
