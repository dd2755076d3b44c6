"""Readers for the public measurements in ``../shared/data/real/`` (see its README), as recordings
in SI units (``t`` [s], ``u`` [V], ``y`` [m]).

- ``smarthysteresis``: CSV without header: empty, time [s], displacement [um], voltage [V] (5 kHz).
- ``dbo``: tab-separated, no header, 200 Hz: column 1 drive input [V], column 5 displacement [um],
  column 9 (Test file) the desired trajectory [um].
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from hil.recording import Recording, RecordingError, load_recording
from hil.validate import one_line

FORMATS = ("smarthysteresis", "dbo")


def load_dataset(path: str | Path, fmt: str | None = None) -> Recording:
    """Read one of the real data sets (or any recording) into a recording; the format is chosen
    where every recording's is, ``hil.recording.choose_format``."""
    return load_recording(path, fmt)


def read_smarthysteresis(p: Path) -> Recording:
    """SmartHysteresis CSV: empty, time [s], displacement [um], voltage [V]."""
    raw = _table(p, "smarthysteresis", 3, lambda: np.genfromtxt(p, delimiter=",", usecols=(1, 2, 3), ndmin=2))
    t, y_um, u = raw[:, 0], raw[:, 1], raw[:, 2]
    cols = {"t": t - t[0], "u": u, "y": y_um * 1e-6}
    return Recording(cols, {"source_format": "smarthysteresis", "source": str(p)}, str(p))


def read_dbo(p: Path) -> Recording:
    """DBO micromanipulator data, 200 Hz: drive input [V] (column 1), displacement [um]
    (column 5), desired trajectory [um] (column 9, Test file)."""
    raw = _table(p, "dbo", 5, lambda: np.loadtxt(p, ndmin=2))
    n = raw.shape[0]
    cols = {"t": np.arange(n) / 200.0, "u": raw[:, 0], "y": raw[:, 4] * 1e-6}
    if raw.shape[1] >= 9:
        cols["y_ref"] = raw[:, 8] * 1e-6
    return Recording(cols, {"source_format": "dbo", "source": str(p)}, str(p))


def _table(p: Path, fmt: str, columns: int, read) -> np.ndarray:
    """``read()``'s numbers, at least two rows of ``columns``; numpy's words and warnings kept
    out of the one-line error."""
    try:
        with warnings.catch_warnings():  # "input contained no data": said below, our way
            warnings.simplefilter("ignore")
            raw = read()
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read ({exc.strerror or exc})") from None
    except (ValueError, IndexError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{p}: not a {fmt} file ({one_line(exc, 120)})") from None
    if raw.ndim != 2 or raw.shape[0] < 2 or raw.shape[1] < columns:
        raise RecordingError(f"{p}: not a {fmt} file (needs two rows or more of {columns} numbers)")
    return raw


def write_recording(rec: Recording, path: str | Path) -> Path:
    """Write a recording as CSV (header, SI units) with a JSON sidecar, each through a temporary
    file and a rename."""
    import json

    from hil.files import atomic_write_text
    from hil.recording import COLUMNS, _units, package_versions, sidecar_path, strict_json

    cols = [c for c in COLUMNS if c in rec.columns]
    data = np.column_stack([rec.columns[c] for c in cols])
    rows = "\n".join(",".join(repr(float(x)) for x in row) for row in data)
    atomic_write_text(path, ",".join(cols) + "\n" + rows + "\n")
    meta = {
        "columns": cols,
        "units": _units(cols),
        "versions": package_versions(),
        "converted_from": rec.meta,
        "finished": True,
        "rows": int(data.shape[0]),
    }
    atomic_write_text(sidecar_path(path), json.dumps(strict_json(meta), indent=2))
    return Path(path)
