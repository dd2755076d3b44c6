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

from hil.recording import Recording, RecordingError
from hil.validate import one_line

FORMATS = ("smarthysteresis", "dbo")


def guess_format(path: str | Path) -> str:
    p = Path(path)
    if p.suffix.lower() == ".dat":
        return "dbo"
    if "smarthysteresis" in p.name.lower():
        return "smarthysteresis"
    raise RecordingError(f"{p}: unknown data format; give --format {' or '.join(FORMATS)}")


def load_dataset(path: str | Path, fmt: str | None = None) -> Recording:
    """Read one of the real data sets into a recording."""
    p = Path(path)
    fmt = fmt or guess_format(p)
    if fmt not in FORMATS:
        raise RecordingError(f"{p}: unknown format {fmt!r}; known: {', '.join(FORMATS)}")
    need = {"smarthysteresis": 4, "dbo": 5}[fmt]
    try:
        with warnings.catch_warnings():  # numpy's "input contained no data": said below, our way
            warnings.simplefilter("ignore")
            if fmt == "smarthysteresis":
                raw = np.genfromtxt(p, delimiter=",", usecols=(1, 2, 3), invalid_raise=True)
                need = 3
            else:
                raw = np.loadtxt(p, ndmin=2)
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read ({exc.strerror or exc})") from None
    except (ValueError, IndexError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{p}: not a {fmt} file ({one_line(exc, 120)})") from None
    raw = np.atleast_2d(raw)
    if raw.ndim != 2 or raw.shape[0] < 2 or raw.shape[1] < need:
        raise RecordingError(f"{p}: not a {fmt} file (needs two rows or more of {need} numbers)")
    if fmt == "smarthysteresis":
        t, y_um, u = raw[:, 0], raw[:, 1], raw[:, 2]
        cols = {"t": t - t[0], "u": u, "y": y_um * 1e-6}
        if not np.all(np.diff(cols["t"]) > 0):
            raise RecordingError(f"{p}: time is not strictly increasing")
    else:
        n = raw.shape[0]
        cols = {"t": np.arange(n) / 200.0, "u": raw[:, 0], "y": raw[:, 4] * 1e-6}
        if raw.shape[1] >= 9:
            cols["y_ref"] = raw[:, 8] * 1e-6
    for k, v in cols.items():
        if not np.all(np.isfinite(v)):
            raise RecordingError(f"{p}: NaN or infinite value in column {k}")
    return Recording(cols, {"source_format": fmt, "source": str(p)}, str(p))


def write_recording(rec: Recording, path: str | Path) -> Path:
    """Write a recording as CSV (header, SI units) with a JSON sidecar."""
    import json

    from hil.files import atomic_write_text
    from hil.recording import COLUMNS, _jsonable, _units, package_versions, sidecar_path

    cols = [c for c in COLUMNS if c in rec.columns]
    data = np.column_stack([rec.columns[c] for c in cols])
    rows = "\n".join(",".join(repr(float(x)) for x in row) for row in data)
    # the CSV first, then its sidecar, each through a temporary file and a rename
    atomic_write_text(path, ",".join(cols) + "\n" + rows + "\n")
    meta = {
        "columns": cols,
        "units": _units(cols),
        "versions": package_versions(),
        "converted_from": rec.meta,
        "finished": True,
        "rows": int(data.shape[0]),
    }
    atomic_write_text(sidecar_path(path), json.dumps(_jsonable(meta), indent=2))
    return Path(path)
