"""Recordings: the data object (``Recording``, SI units: ``t`` [s], ``u`` [V], ``y`` [m], and
optionally ``y_ref``, ``e``, ``u_ff``, ``u_fb``), and the CSV recording with its JSON sidecar
``NAME.json``, written (``RecordingWriter`` row by row, ``write_recording`` whole) and read
(``read_csv``). The other formats read into a ``Recording`` in their own modules; the one place that
chooses a format is ``hil.formats``.

The writer flushes every row, so an interrupted run leaves a valid file.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import json
import math
import platform
from collections.abc import Iterable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import RecordingError
from hil.files import named, sidecar_path

COLUMNS = ("t", "u", "y", "y_ref", "e", "u_ff", "u_fb", "fresh")  # fresh: 1 measured, 0 held
REQUIRED = ("t", "u", "y")


def package_versions() -> dict:
    """The versions of Python and of the packages a recording depends on (read once a process)."""
    return dict(_package_versions())


@functools.cache
def _package_versions() -> dict:
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in ("piezo-hil", "numpy", "scipy", "python-can", "cantools", "numba"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


class RecordingWriter:
    """Writes rows as they come, flushing each; ``meta`` goes to the sidecar (rewritten on close).

    The sidecar says ``finished: false`` (and ``rows: null``: count the CSV) until ``close``, so a
    recording whose process was killed says so; the rows written so far stay readable."""

    def __init__(self, path: str | Path, meta: dict | None = None, columns=COLUMNS):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = tuple(columns)
        self._f = self.path.open("w", newline="")
        try:
            self._f.write(",".join(self.columns) + "\n")
            self._f.flush()
        except OSError as exc:  # a full disk at the header: say which file, as for any row
            with contextlib.suppress(OSError):  # closing flushes the same bytes again
                self._f.close()
            raise named(exc, self.path) from None
        self.meta = {
            "columns": list(self.columns),
            "units": _units(self.columns),
            "versions": package_versions(),
            **(meta or {}),
        }
        self.rows = 0
        self.failed: OSError | None = None  # the write that failed (a full disk), named
        self.write_meta(finished=False)

    def write(self, *values: float) -> None:
        try:
            self._f.write(",".join(repr(float(v)) for v in values) + "\n")
            self._f.flush()
        except OSError as exc:  # a full disk: say which file
            from hil.files import named

            self.failed = named(exc, self.path)
            raise self.failed from None
        self.rows += 1

    def write_meta(self, **extra) -> None:
        from hil.files import atomic_write_text

        self.meta.update(extra)
        self.meta["rows"] = self.rows if self.meta.get("finished") else None
        atomic_write_text(sidecar_path(self.path), json.dumps(strict_json(self.meta), indent=2))

    def close(self, **extra) -> None:
        """Close the CSV and finish the sidecar; after a failed write (a full disk) the sidecar
        says ``finished: false`` and the error (``write_error``), so the rows written stay
        readable and the cut one is left out, and the error is not raised a second time."""
        from hil.files import named

        if not self._f.closed:
            try:
                self._f.close()  # flushes again what a failed write left in the buffer
            except OSError as exc:
                if self.failed is None:
                    self.failed = named(exc, self.path)
                    self.write_meta(finished=False, write_error=str(self.failed), **extra)
                    raise self.failed from None
        if self.failed is not None:
            # on a full disk the sidecar cannot be rewritten either: the one written at the start
            # says ``finished: false`` (count the CSV), which holds, and the error that stopped
            # the run is the row's (raised already), not a second one naming the sidecar
            with contextlib.suppress(OSError):
                self.write_meta(finished=False, write_error=str(self.failed), **extra)
        else:
            self.write_meta(finished=True, **extra)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


SI_UNITS = {"t": "s", "u": "V", "y": "m", "y_ref": "m", "e": "m", "u_ff": "V", "u_fb": "V", "fresh": "1"}
# the units a recording's file may name for a column of each SI unit, and their size in it
# (case-insensitive; the micro sign and the Greek mu both spell micro)
_SCALES: dict[str, dict[str, float]] = {
    "s": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "\u00b5s": 1e-6, "\u03bcs": 1e-6, "ns": 1e-9},
    "m": {
        "m": 1.0,
        "mm": 1e-3,
        "um": 1e-6,
        "\u00b5m": 1e-6,
        "\u03bcm": 1e-6,
        "micron": 1e-6,
        "nm": 1e-9,
    },
    "V": {"v": 1.0, "mv": 1e-3, "kv": 1e3},
    "1": {"1": 1.0, "-": 1.0},
}


def _units(cols: Iterable[str]) -> dict[str, str]:
    return {c: SI_UNITS.get(c, "") for c in cols}


def to_si(columns: dict[str, np.ndarray], units: Any, where: str) -> tuple[dict[str, np.ndarray], list[str]]:
    """``columns`` in SI units, scaled by the ``units`` a file names for them (a mapping of column
    to unit text; ``None`` or an empty unit: already SI), and one note per column scaled. A unit
    that is not a text, or that cannot be the column's quantity (``y`` in V, ``u`` in furlongs),
    is a ``RecordingError`` naming ``where`` (the file), the column and the unit: a recording in
    mm read as m gives weights 1000 times too large, silently."""
    if units is None:
        return columns, []
    if not isinstance(units, dict):
        raise RecordingError(
            f'{where}: \'units\' must map each column to its unit (as {{"y": "m"}}), got '
            f"{type(units).__name__} {str(units)[:40]!r}"
        )
    out, notes = dict(columns), []
    for col, unit in units.items():
        si = SI_UNITS.get(col)
        if si is None or col not in out:  # a column of the user's own: its unit is its business
            continue
        if unit is None:
            continue
        if not isinstance(unit, str):
            raise RecordingError(f"{where}: the unit of column '{col}' must be a text, got {unit!r}")
        text = unit.strip()
        if not text or text == si:
            continue
        scale = _SCALES[si].get(text.lower())
        if scale is None:
            known = ", ".join(sorted({k for k in _SCALES[si] if k.isascii()} | {si}))
            raise RecordingError(
                f"{where}: column '{col}' is in {text!r}, which is not a unit of {si} (known: {known})"
            )
        if scale != 1.0:
            out[col] = np.asarray(out[col], float) * scale
            notes.append(f"{where}: column '{col}' is in {text}: converted to {si} (x {scale:g})")
    return out, notes


def strict_json(x: Any) -> Any:
    """``x`` for strict JSON: numpy scalars and arrays as Python ones, non-finite floats as None."""
    if isinstance(x, dict):
        return {str(k): strict_json(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [strict_json(v) for v in x]
    if isinstance(x, np.ndarray):
        return [strict_json(v) for v in x.tolist()]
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
    notes: list[str] = field(default_factory=list)  # what the reader could read but says (one line each)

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

    def window(
        self, t_start: float | None = None, t_end: float | None = None, restart: bool = True
    ) -> Recording:
        """The samples with ``t_start <= t <= t_end`` [s], time restarting at 0 (``restart``; the
        shift is kept in the metadata as ``t_offset`` [s]) or as it was; the metadata says which
        window (``window``, [s])."""
        if t_start is None and t_end is None:
            return self
        lo = -np.inf if t_start is None else t_start
        hi = np.inf if t_end is None else t_end
        idx = np.flatnonzero((self.t >= lo) & (self.t <= hi))
        if idx.size < 10:
            raise RecordingError(f"{self.source}: fewer than 10 samples between t = {lo} and {hi} s")
        out = self.slice(int(idx[0]), int(idx[-1]) + 1)
        out.meta = {**self.meta, "window": [t_start, t_end]}
        out.notes = list(self.notes)
        if restart:
            t0 = float(out.columns["t"][0])
            out.columns["t"] = out.columns["t"] - t0
            out.meta["t_offset"] = float(self.meta.get("t_offset", 0.0)) + t0
        return out


def _bad_row(rows: list[list[str]], lines: list[int], width: int) -> str:
    """The first row that is not ``width`` numbers, in words: its line and what is wrong."""
    for r, line in zip(rows, lines, strict=True):
        if len(r) != width:
            return f"line {line} has {len(r)} fields, the header {width}"
        for value in r:
            try:
                float(value)
            except ValueError:
                return f"line {line}: {value.strip()[:40]!r} is not a number"
    return "non-numeric value or ragged rows"


def read_csv(p: Path) -> Recording:
    """A CSV recording with its JSON sidecar (no validation: ``load_recording`` does that)."""
    return _load_csv(p)


def _load_csv(p: Path) -> Recording:
    try:
        with p.open(newline="", encoding="utf-8-sig") as f:  # a BOM (a spreadsheet's export) is no text
            header = next(csv.reader(f), None)
        if not header:
            raise RecordingError(f"{p}: empty file, expected a header row")
        header = [h.strip() for h in header]
        twice = sorted({h for h in header if header.count(h) > 1})
        if twice:  # which of the two would be read is a guess: say it, not take the last
            raise RecordingError(f"{p}: the header names column {', '.join(twice)} twice: {','.join(header)}")
        with p.open("rb") as f:  # the writer ends every row with a line end, flushed with it
            size = f.seek(0, 2)
            if size:
                f.seek(size - 1)
            ended = not size or f.read(1) == b"\n"
        data = _numbers(p, len(header)) if ended else None
        rows: list[list[str]] = []
        lines: list[int] = []  # the rows' line numbers (for the error that names one)
        if data is None:  # a cut or odd file: row by row, to say where and what
            with p.open(newline="", encoding="utf-8-sig") as f:
                reader = csv.reader(f)
                next(reader, None)
                for r in reader:
                    if r:
                        rows.append(r)
                        lines.append(reader.line_num)
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise RecordingError(f"{p}: not a text CSV file") from None
    meta = _sidecar(p)
    if data is not None:
        unfinished = meta.get("finished") is False
        said = f"{p}: the run did not finish (its sidecar says finished: false); {data.shape[0]} rows read"
        notes = [said] if unfinished else []
        blank = _line_ends(p) - 1 - data.shape[0]  # numpy's reader passes blank lines over
        if blank > 0:
            notes.append(f"{p}: {blank} blank line(s) skipped; {data.shape[0]} rows read")
        return _csv_recording(p, header, data, notes, meta)
    notes = []
    cut = bool(rows) and (len(rows[-1]) != len(header) or (bool(meta) and not ended))
    if cut:
        line = len(rows) + 1
        n = len(rows[-1])
        how = f"{n} of {len(header)} fields" if n != len(header) else "no line end, a number cut"
        if meta.get("finished") is False:  # a killed run: what it wrote before stays readable
            rows.pop()
            notes.append(
                f"{p}: the run did not finish (its sidecar says finished: false); the last row "
                f"(line {line}) was cut short and is left out, {len(rows)} rows read"
            )
        else:
            raise RecordingError(
                f"{p}: the last row (line {line}) is cut short ({how}): the file is truncated"
            )
    elif meta.get("finished") is False:
        notes.append(f"{p}: the run did not finish (its sidecar says finished: false); {len(rows)} rows read")
    try:
        data = np.array(rows, dtype=float) if rows else np.empty((0, len(header)))
    except ValueError:
        raise RecordingError(f"{p}: {_bad_row(rows, lines, len(header))}") from None
    if data.ndim != 2 or data.shape[1] != len(header):
        raise RecordingError(f"{p}: rows do not match the header's {len(header)} columns")
    return _csv_recording(p, header, data, notes, meta)


def _line_ends(p: Path) -> int:
    """The line ends in ``p`` (read in blocks: a long recording is not held twice in memory)."""
    n = 0
    with p.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            n += block.count(b"\n")
    return n


def _numbers(p: Path, width: int) -> np.ndarray | None:
    """The rows under the header as numbers, read by numpy's own parser (a 3.4 M-row recording in
    seconds, in the array's size); ``None`` when they are not all ``width`` plain numbers, for the
    row-by-row reader to say where and what."""
    import warnings

    try:
        with p.open(encoding="utf-8-sig") as f, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data"
            f.readline()
            data = np.loadtxt(f, delimiter=",", comments=None, dtype=float, ndmin=2)
    except (ValueError, UnicodeDecodeError):
        return None
    if data.size == 0 or data.shape[1] != width:
        return None
    return data


def _sidecar(p: Path) -> dict:
    """The CSV recording ``p``'s JSON sidecar (``{}`` when it has none)."""
    side = sidecar_path(p)
    if not side.exists():
        return {}
    try:
        meta = json.loads(side.read_text(encoding="utf-8-sig"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{side}: sidecar is not valid JSON ({exc})") from None
    except OSError as exc:
        raise RecordingError(f"{side}: cannot read ({exc.strerror or exc})") from None
    if not isinstance(meta, dict):
        raise RecordingError(f"{side}: sidecar is not a JSON object")
    return meta


def _csv_recording(p: Path, header: list[str], data: np.ndarray, notes: list[str], meta: dict) -> Recording:
    """The recording of a CSV's rows, checked against its sidecar (rows, finished), in SI units."""
    side = sidecar_path(p)
    want = meta.get("rows")
    if meta.get("finished") is True and isinstance(want, int) and want != data.shape[0]:
        raise RecordingError(
            f"{p}: {data.shape[0]} rows, but its sidecar {side.name} says rows: {want} (finished): "
            "the file is truncated or was changed after the run"
        )
    cols, scaled = to_si({h: data[:, i] for i, h in enumerate(header)}, meta.get("units"), str(side))
    return Recording(cols, meta, str(p), notes + scaled)


# what a sidecar says of its own file, rewritten by whoever writes the file; every other key
# describes the data (y_lag_samples: the pairing of y with u; start_timestamp; the run) and is kept
FILE_KEYS = ("columns", "units", "versions", "finished", "rows", "converted_from")


def write_recording(rec: Recording, path: str | Path) -> Path:
    """Write a recording as CSV (header, SI units) with a JSON sidecar, each through a temporary
    file and a rename: every column, in its order, ``t`` as it is (a window keeps its times), and
    the source's sidecar at the top level (``y_lag_samples`` above all: a converted recording is
    read as the original is), what it said of its own file under ``converted_from``."""
    from hil.files import atomic_write_text

    cols = list(rec.columns)
    data = np.column_stack([rec.columns[c] for c in cols])
    rows = "\n".join(",".join(repr(float(x)) for x in row) for row in data)
    atomic_write_text(path, ",".join(cols) + "\n" + rows + "\n")
    units = _units(cols)
    given = rec.meta.get("units")
    for c in cols:  # a column of the user's own keeps the unit its source named (not converted)
        if not units[c] and isinstance(given, dict) and isinstance(given.get(c), str):
            units[c] = given[c]
    source = {"file": rec.source, **{k: rec.meta[k] for k in FILE_KEYS if k in rec.meta}}
    meta = {
        "columns": cols,
        "units": units,
        "versions": package_versions(),
        **{k: v for k, v in rec.meta.items() if k not in FILE_KEYS},
        "converted_from": source,
        "finished": True,
        "rows": int(data.shape[0]),
    }
    atomic_write_text(sidecar_path(path), json.dumps(strict_json(meta), indent=2))
    return Path(path)
