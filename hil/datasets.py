"""Readers for the public measurements in ``../shared/data/real/`` (see its README), as recordings
in SI units (``t`` [s], ``u`` [V], ``y`` [m]).

- ``smarthysteresis``: CSV without header: empty, time [s], displacement [um], voltage [V] (5 kHz).
- ``dbo``: tab-separated, no header, 200 Hz: column 1 drive input [V], column 5 displacement [um],
  column 9 (Test file) the desired trajectory [um].
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.recording import Recording, RecordingError
from hil.validate import one_line

FORMATS = ("smarthysteresis", "dbo")


def read_smarthysteresis(p: Path) -> Recording:
    """SmartHysteresis CSV: empty, time [s], displacement [um], voltage [V]."""
    raw = _table(p, "smarthysteresis", 4, ",", skip=1)
    t, y_um, u = raw[:, 0], raw[:, 1], raw[:, 2]
    cols = {"t": t - t[0], "u": u, "y": y_um * 1e-6}
    return Recording(cols, {"source_format": "smarthysteresis", "source": str(p)}, str(p))


def read_dbo(p: Path) -> Recording:
    """DBO micromanipulator data, 200 Hz: drive input [V] (column 1), displacement [um]
    (column 5), desired trajectory [um] (column 9, Test file)."""
    raw = _table(p, "dbo", 5, None)
    n = raw.shape[0]
    cols = {"t": np.arange(n) / 200.0, "u": raw[:, 0], "y": raw[:, 4] * 1e-6}
    if raw.shape[1] >= 9:
        cols["y_ref"] = raw[:, 8] * 1e-6
    return Recording(cols, {"source_format": "dbo", "source": str(p)}, str(p))


def _table(p: Path, fmt: str, columns: int, sep: str | None, skip: int = 0) -> np.ndarray:
    """The numbers of a text table (fields split at ``sep``, ``None``: white space; ``#`` starts
    a comment), at least two rows of ``columns`` or more, every row as wide as the first; the first
    ``skip`` columns are not read (SmartHysteresis' empty one), so column ``j`` is ``[:, j - skip]``. A bad
    file is named with its line and the problem in our words (never numpy's)."""
    try:
        text = p.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise RecordingError(f"{p}: not a {fmt} file (binary, or not UTF-8 text)") from None
    if "\0" in text:
        raise RecordingError(f"{p}: not a {fmt} file (binary, or not UTF-8 text)")
    lines = [(i, ln.split("#", 1)[0]) for i, ln in enumerate(text.splitlines(), 1)]
    lines = [(i, ln) for i, ln in lines if ln.strip()]
    rows: list[list[float]] = []
    width = 0
    for k, (i, line) in enumerate(lines):
        fields = line.split(sep)
        if not rows:
            width = len(fields)
            if width < columns:
                raise RecordingError(
                    f"{p}: not a {fmt} file (line {i} has {_columns(width)}; it needs {columns} or more)"
                )
        elif len(fields) != width:
            last = ", the last," if k == len(lines) - 1 else ""
            cut = ": the file is cut short" if last and len(fields) < width else ""
            raise RecordingError(
                f"{p}: not a {fmt} file (line {i}{last} has {_columns(len(fields))}, the first row "
                f"{width}{cut})"
            )
        try:
            rows.append([float(f) for f in fields[skip:]])
        except ValueError:
            bad = next(f for f in fields[skip:] if not _is_number(f))
            raise RecordingError(
                f"{p}: not a {fmt} file (line {i}: {one_line(bad, 40)!r} is not a number)"
            ) from None
    if len(rows) < 2:
        raise RecordingError(f"{p}: not a {fmt} file (needs two rows or more of {columns} numbers)")
    return np.asarray(rows, dtype=float)


def _columns(n: int) -> str:
    return f"{n} column" + ("" if n == 1 else "s")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
