"""Recordings out to the tools engineers open them with, chosen by the output's suffix:
``.csv`` (the recording format, with its sidecar), ``.mat`` (MATLAB, scipy's ``savemat``) and
``.mf4`` / ``.mdf`` (ASAM MDF 4, with ``asammdf``: the optional extra ``piezo-hil[mf4]``).

In a MAT file every column is a variable named as the CSV's column (a column vector, SI units),
``units`` a struct of the unit of each, and ``meta`` the sidecar as JSON text. In an MDF file each
column but ``t`` is a channel over the time base ``t`` [s], its unit set.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import BadInput, RecordingError
from hil.recording import Recording, _units, strict_json, to_si, write_recording
from hil.validate import one_line

LOG = logging.getLogger(__name__)


def _columns(rec: Recording) -> list[str]:
    return list(rec.columns)


def write_mat(rec: Recording, path: str | Path) -> Path:
    """A MATLAB ``.mat`` file (v5): one variable per column, ``units`` and ``meta``."""
    from scipy.io import savemat

    cols = _columns(rec)
    bad = [c for c in cols if not c.isidentifier() or c in ("units", "meta")]
    if bad:
        raise BadInput(f"{path}: column names {bad} cannot be MATLAB variables")
    doc: dict[str, object] = {c: np.asarray(rec.columns[c], float) for c in cols}
    doc["units"] = _units(cols)
    doc["meta"] = json.dumps(strict_json(rec.meta))
    savemat(str(path), doc, oned_as="column", do_compression=True)
    return Path(path)


def read_mat(path: str | Path) -> Recording:
    """A ``.mat`` recording: the one ``write_mat`` writes, or MATLAB's own vectors ``t``, ``u``,
    ``y`` (row or column, any other column too) saved with ``save``. Every real vector as long as
    ``t`` is a column; ``units`` (a struct of unit texts, optional) converts them to SI
    (``hil.recording.to_si``: a unit that is not the column's quantity is refused, named);
    ``meta``, if there, is the sidecar as JSON text."""
    from scipy.io import loadmat
    from scipy.io.matlab import MatReadError

    try:
        raw = loadmat(str(path), squeeze_me=True, chars_as_strings=True)
    except NotImplementedError:  # scipy reads MAT v4 to v7.2, not v7.3 (HDF5)
        raise RecordingError(
            f"{path}: a MATLAB v7.3 (HDF5) file, which is not read: save it with save(..., '-v7')"
        ) from None
    except (MatReadError, ValueError, TypeError, OSError) as exc:
        why = f"{type(exc).__name__}: {exc}"
        raise RecordingError(f"{path}: not a MATLAB file ({why})") from None
    variables = {k: v for k, v in raw.items() if not k.startswith("__")}
    units = _mat_units(variables.pop("units", None))
    meta = _mat_meta(variables.pop("meta", None), path)
    vectors = {
        k: np.atleast_1d(v)
        for k, v in variables.items()
        if isinstance(v, np.ndarray) and v.dtype.kind in "fiub" and v.ndim <= 1 and v.size >= 1
    }
    if "t" not in vectors:
        have = ", ".join(f"{k} {_shape(v)}" for k, v in variables.items()) or "none"
        raise RecordingError(
            f"{path}: no vector 't' (the time [s], a row or a column) among its variables ({have})"
        )
    n = vectors["t"].size
    if isinstance(units, dict):  # the columns that units names first, in its order
        order = [k for k in units if k in vectors] + [k for k in vectors if k not in units]
    else:
        order = list(vectors)
    cols = {k: np.asarray(vectors[k], float) for k in order if vectors[k].size == n}
    short = [
        k for k in ("u", "y", *(units if isinstance(units, dict) else ())) if k in vectors and k not in cols
    ]
    if short:
        raise RecordingError(
            f"{path}: the vectors do not match: 't' has {n} samples, "
            + ", ".join(f"'{k}' {vectors[k].size}" for k in dict.fromkeys(short))
        )
    cols, notes = to_si(cols, units, str(path))
    return Recording(cols, meta, str(path), notes)


def _shape(v: object) -> str:
    """A MATLAB variable's size in words (``2000x3``), for the message that lists them."""
    return "x".join(map(str, np.shape(np.asarray(v, dtype=object)))) or "scalar"


def _mat_units(units: object) -> object:
    """``units`` as loaded by ``loadmat``: a struct becomes a dict of its fields' values (a
    text each, when it is right), anything else is passed on for ``to_si`` to refuse."""
    if units is None:
        return None
    if isinstance(units, np.ndarray) and units.dtype.names:
        return {n: _mat_scalar(units[n]) for n in units.dtype.names}
    return _mat_scalar(units)


def _mat_scalar(v: object) -> object:
    while isinstance(v, np.ndarray) and v.size == 1 and v.dtype.names is None:
        v = v.item()
    if isinstance(v, np.ndarray) and v.size == 0 and v.dtype.kind in "UO":
        return ""  # MATLAB's '' loads as an empty array
    if isinstance(v, np.generic):
        return v.item()
    return v


def _mat_meta(meta: object, path: str | Path) -> dict[str, Any]:
    """``meta``: the sidecar as JSON text (``write_mat``), refused naming the file when it is not."""
    if meta is None:
        return {}
    text = _mat_scalar(meta)
    if not isinstance(text, str):
        raise RecordingError(f"{path}: 'meta' must be the sidecar as JSON text, got {_shape(meta)} numbers")
    try:
        doc = json.loads(text) if text.strip() else {}
    except ValueError as exc:
        raise RecordingError(f"{path}: 'meta' is not JSON text ({exc}; {text[:40]!r})") from None
    if not isinstance(doc, dict):
        raise RecordingError(f"{path}: 'meta' is not a JSON object (got {type(doc).__name__})")
    return doc


def write_mdf(rec: Recording, path: str | Path) -> Path:
    """An ASAM MDF 4 file: each column but ``t`` a channel over ``t`` [s] (needs ``asammdf``)."""
    try:
        from asammdf import MDF, Signal
    except ImportError:
        raise BadInput(
            f"{path}: writing MDF needs asammdf: pip install 'piezo-hil[mf4]' (or asammdf)"
        ) from None
    units = _units(_columns(rec))
    t = np.asarray(rec.t, float)
    mdf = MDF(version="4.10")
    signals = [
        Signal(np.asarray(v, float), t, name=c, unit=units.get(c, ""))
        for c, v in rec.columns.items()
        if c != "t"
    ]
    mdf.append(signals, comment=json.dumps(strict_json(rec.meta)))  # the whole sidecar: read back
    mdf.save(str(path), overwrite=True)
    mdf.close()
    return Path(path)


def is_recording_mdf(path: str | Path) -> bool:
    """Whether ``path`` is an MDF file written by ``write_mdf`` (channels ``u`` and ``y`` over
    time) rather than a python-can CAN log (CAN bus frames)."""
    try:
        from asammdf import MDF
    except ImportError:
        return False
    try:
        mdf = MDF(str(path))
    except Exception:  # noqa: BLE001 - not an MDF we can open: let the CAN-log reader say why
        return False
    try:
        return {"u", "y"} <= set(mdf.channels_db)
    finally:
        mdf.close()


def read_mdf(path: str | Path) -> Recording:
    """Read back an MDF file written by ``write_mdf``: each channel a column over ``t`` [s] in SI
    units (a channel's unit converted, as a ``.mat``'s, by ``hil.recording.to_si``), the sidecar
    from the channel group's comment."""
    try:
        from asammdf import MDF
    except ImportError:
        raise BadInput(
            f"{path}: reading MDF needs asammdf: pip install 'piezo-hil[mf4]' (or asammdf)"
        ) from None
    try:
        mdf = MDF(str(path))
    except Exception as exc:  # noqa: BLE001 - asammdf's errors are of several types
        raise BadInput(f"{path}: not an MDF file asammdf can read ({one_line(str(exc), 160)})") from None
    try:
        group = mdf.groups[0]
        names = [c.name for c in group.channels if c.name in mdf.channels_db]
        t = None
        cols: dict[str, np.ndarray] = {}
        units: dict[str, str] = {}
        for n in names:
            sig = mdf.get(n)
            if t is None or n == "time":
                t = np.asarray(sig.timestamps, float)
            if n != "time":
                cols[n] = np.asarray(sig.samples, float)
                units[n] = str(sig.unit or "")
        try:
            meta = json.loads(group.channel_group.comment or "{}")
        except ValueError:
            meta = {}
    finally:
        mdf.close()
    cols, notes = to_si({"t": np.asarray(t, float), **cols}, units, str(path))
    return Recording(cols, meta if isinstance(meta, dict) else {}, str(path), notes)


def _write_csv(rec: Recording, path: str | Path) -> Path:
    return write_recording(rec, path)


# output suffix -> writer (python-can's MESSAGE_WRITERS is the model)
WRITERS: dict[str, Callable[[Recording, str | Path], Path]] = {
    ".csv": _write_csv,
    ".mat": write_mat,
    ".mf4": write_mdf,
    ".mdf": write_mdf,
}


def export_recording(rec: Recording, path: str | Path) -> Path:
    """Write ``rec`` in the format its suffix names (``.csv``, ``.mat``, ``.mf4``/``.mdf``)."""
    p = Path(path)
    writer = WRITERS.get(p.suffix.lower())
    if writer is None:
        raise BadInput(f"{p}: unknown output format {p.suffix!r}; known: {', '.join(WRITERS)}")
    p.parent.mkdir(parents=True, exist_ok=True)
    out = writer(rec, p)
    LOG.info("wrote %s (%d samples, columns %s)", out, rec.t.size, ", ".join(rec.columns))
    return out
