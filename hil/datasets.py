"""Readers for the public measurements in ``../shared/data/real/`` (see its README), as recordings
in SI units (``t`` [s], ``u`` [V], ``y`` [m]).

- ``smarthysteresis``: CSV without header: empty, time [s], displacement [um], voltage [V] (5 kHz).
- ``dbo``: tab-separated, no header, 200 Hz: column 1 drive input [V], column 5 displacement [um],
  column 9 (Test file) the desired trajectory [um].
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.recording import Recording, RecordingError, load_recording

FORMATS = ("smarthysteresis", "dbo")


def load_dataset(path: str | Path, fmt: str | None = None) -> Recording:
    """Read one of the real data sets (or any recording) into a recording; the format is chosen
    where every recording's is, ``hil.recording.choose_format``."""
    return load_recording(path, fmt)


def read_smarthysteresis(p: Path) -> Recording:
    """SmartHysteresis CSV: empty, time [s], displacement [um], voltage [V]."""
    try:
        raw = np.genfromtxt(p, delimiter=",", usecols=(1, 2, 3), ndmin=2)
        t, y_um, u = raw[:, 0], raw[:, 1], raw[:, 2]
        cols = {"t": t - t[0], "u": u, "y": y_um * 1e-6}
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read ({exc})") from None
    except (ValueError, IndexError) as exc:
        raise RecordingError(f"{p}: not a smarthysteresis file ({exc})") from None
    return Recording(cols, {"source_format": "smarthysteresis", "source": str(p)}, str(p))


def read_dbo(p: Path) -> Recording:
    """DBO micromanipulator data, 200 Hz: drive input [V] (column 1), displacement [um]
    (column 5), desired trajectory [um] (column 9, Test file)."""
    try:
        raw = np.loadtxt(p, ndmin=2)
        n = raw.shape[0]
        cols = {"t": np.arange(n) / 200.0, "u": raw[:, 0], "y": raw[:, 4] * 1e-6}
        if raw.shape[1] >= 9:
            cols["y_ref"] = raw[:, 8] * 1e-6
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read ({exc})") from None
    except (ValueError, IndexError) as exc:
        raise RecordingError(f"{p}: not a dbo file ({exc})") from None
    return Recording(cols, {"source_format": "dbo", "source": str(p)}, str(p))


def write_recording(rec: Recording, path: str | Path) -> Path:
    """Write a recording as CSV (header, SI units) with a JSON sidecar."""
    from hil.recording import RecordingWriter

    cols = [c for c in ("t", "u", "y", "y_ref", "e", "u_ff", "u_fb") if c in rec.columns]
    w = RecordingWriter(path, {"converted_from": rec.meta}, columns=cols)
    data = np.column_stack([rec.columns[c] for c in cols])
    w._f.write("\n".join(",".join(repr(float(x)) for x in row) for row in data) + "\n")
    w.rows = data.shape[0]
    w.close()
    return Path(path)
