"""The one place that chooses a recording's format (``FORMATS``, as python-can's
``MESSAGE_READERS``): by its name, its suffix, its first line or a word in its file name; and
``load_recording``, which reads any of them into a ``hil.recording.Recording`` and validates it.
The readers live in their formats' modules (``hil.recording`` CSV, ``hil.canlog`` CAN logs,
``hil.export`` MDF and .mat, ``hil.datasets`` the real data sets) and are imported on use.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.canlog import LOG_SUFFIXES, log_suffix
from hil.errors import RecordingError
from hil.recording import REQUIRED, Recording


@dataclass(frozen=True)
class Format:
    """A recording format: the suffixes it reads, its reader ``"module:function"`` (imported on
    use, as python-can loads its back ends), and, where suffixes are shared, a test of the file's
    first line (``sniff``) or a word in its name (``name_hint``)."""

    name: str
    suffixes: tuple[str, ...]
    reader: str
    sniff: Callable[[str], bool] | None = None
    probe: Callable[[Path], bool] | None = None  # a test of the file itself (binary formats)
    name_hint: str | None = None
    needs_model: bool = False  # the reader needs the model (a CAN log's encoder resolution)

    def read(self, path: Path, model=None) -> Recording:
        module, func = self.reader.split(":")
        fn = getattr(importlib.import_module(module), func)
        return fn(path, model) if self.needs_model else fn(path)


def _exported_mdf(p: Path) -> bool:
    from hil.export import is_recording_mdf

    return is_recording_mdf(p)


def _csv_header(line: str) -> list[str]:
    return [h.strip() for h in line.split(",")]


FORMATS: dict[str, Format] = {
    f.name: f
    for f in (
        Format("csv", (".csv",), "hil.recording:read_csv", sniff=lambda line: _csv_header(line)[0] == "t"),
        Format(
            "can_log",
            LOG_SUFFIXES,
            "hil.canlog:read_can_log",
            # python-can's CSV log starts with its header row
            sniff=lambda line: _csv_header(line)[:2] == ["timestamp", "arbitration_id"],
            needs_model=True,
        ),
        Format("dbo", (".dat",), "hil.datasets:read_dbo"),
        # hil convert's own exports, read back
        Format("mdf", (".mf4", ".mdf"), "hil.export:read_mdf", probe=_exported_mdf),
        Format("mat", (".mat",), "hil.export:read_mat"),
        Format(
            "smarthysteresis",
            (".csv",),
            "hil.datasets:read_smarthysteresis",
            sniff=lambda line: line.startswith(","),  # no header, the first column empty
            name_hint="smarthysteresis",
        ),
    )
}


def choose_format(path: str | Path, fmt: str | None = None) -> Format:
    """The format of ``path``: ``fmt`` by name, else by suffix, where several formats share the
    suffix by the file's first line, then by a word in its name."""
    p = Path(path)
    if fmt is not None:
        try:
            return FORMATS[fmt]
        except KeyError:
            raise RecordingError(f"--format {fmt!r}: unknown; known: {', '.join(FORMATS)}") from None
    suffix = log_suffix(p)
    found = [f for f in FORMATS.values() if suffix in f.suffixes]
    if len(found) > 1:
        line = _first_line(p)
        sniffed = [
            f
            for f in found
            if (f.sniff is not None and line is not None and f.sniff(line))
            or (f.probe is not None and f.probe(p))
        ]
        hinted = [f for f in found if f.name_hint and f.name_hint in p.name.lower()]
        found = sniffed or hinted or found[:1]
    if not found:
        known = sorted({s for f in FORMATS.values() for s in f.suffixes})
        raise RecordingError(
            f"{p}: unknown recording format {suffix or '(no suffix)'!r}; known: {', '.join(known)} "
            f"(or give --format {' or '.join(FORMATS)})"
        )
    return found[0]


def _first_line(p: Path) -> str | None:
    try:
        with p.open("rb") as f:
            return f.readline(4096).decode("utf-8", "replace").removeprefix("\ufeff").strip()
    except OSError:
        return None


def load_recording(
    path: str | Path, fmt: str | None = None, *, model=None, require: tuple[str, ...] = REQUIRED
) -> Recording:
    """Read any recording, the format chosen by ``choose_format``: a CSV recording, a python-can
    log (decoded with the DBC, the counts scaled with ``model``'s encoder), or one of the real data
    sets; validate its columns, time and values."""
    p = Path(path)
    form = choose_format(p, fmt)
    if not p.is_file():
        raise RecordingError(f"{p}: no such file")
    rec = form.read(p, model)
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
