"""Outputs that never destroy anything: overwrite guards and atomic writes.

- ``check_outputs``: before a command writes anything, refuse an output that is one of its inputs
  (a CSV recording's JSON sidecar included) or another of its outputs (always, even with
  ``force``), an existing file (unless ``force``), a folder where a file is meant (or the
  reverse), a folder that does not exist (a file's, or an output folder's parent: an output folder
  itself is created, nothing above it), or a place that cannot be written; one ``BadInput`` line
  naming the option. An output folder that exists already is written into only when it is empty,
  unless ``force``; a scratch folder (``scratch``: ``hil demo --out``, rewritten each run) also
  when piezo-hil made it (its ``.piezo-hil`` marker, ``claim_folder``). A report or a tuning
  folder the user may have edited is never rewritten without ``--force``, and a folder of the
  user's own files never gets the marker, so one ``--force`` does not open it for good.
- ``atomic_write_text``/``atomic_path``: write beside the target and rename over it, so a crash
  leaves the old file or the new one, never half of either.

The row-by-row recording is the one file written in place: it is flushed row by row so that it
stays readable whatever stops the process, and its sidecar says ``finished: false`` until it closes.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

from hil.errors import BadInput


def sidecar_path(path: str | Path) -> Path:
    """A recording's JSON sidecar: ``NAME.json`` beside ``NAME.csv``."""
    return Path(path).with_suffix(".json")


def _key(p: Path) -> Path:
    return Path(os.path.abspath(p.expanduser())).resolve()


def same(a: str | Path, b: str | Path) -> bool:
    """Do ``a`` and ``b`` name the same file (also through links, also when neither exists yet)?"""
    a, b = Path(a), Path(b)
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return _key(a) == _key(b)


def _writable_folder(folder: Path, what: str) -> None:
    """``folder`` exists, is a folder, and lets us create files in it; never created here (a typo
    in a path must not leave a tree of folders behind, nor a file somewhere unexpected)."""
    probe = _key(folder)
    if not probe.exists():
        raise BadInput(f"{what}: the folder {probe} does not exist; create it first")
    if not probe.is_dir():
        raise BadInput(f"{what}: {probe} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise BadInput(f"{what}: cannot write in {probe} (permission denied or read-only)")


MARKER = ".piezo-hil"  # in every output folder a command made or found empty


def claim_folder(path: str | Path, owner: str = "") -> Path:
    """Create the output folder ``path`` (its parent exists, checked by ``check_outputs``) and
    mark it as piezo-hil's when it was made here or found empty; a folder already holding files
    (the user's, entered with ``--force``) is left unmarked. The mark names the ``owner`` (the
    command whose scratch folder it is, e.g. ``demo``), so no other command's folder is taken."""
    p = Path(path)
    p.mkdir(exist_ok=True)
    if not any(p.iterdir()):
        (p / MARKER).write_text(owner)
    return p


def _marked_by(folder: Path, owner: str) -> bool:
    """Whether ``folder`` carries the mark of ``owner`` (``claim_folder``)."""
    try:
        return (folder / MARKER).read_text().strip() == owner
    except (OSError, UnicodeDecodeError):
        return False


def check_outputs(
    outputs: Mapping[str, str | Path | None],
    inputs: Mapping[str, str | Path | None] | None = None,
    *,
    force: bool = False,
    folders: tuple[str, ...] = (),
    scratch: tuple[str, ...] = (),
    owner: str = "",
) -> None:
    """Refuse outputs that would destroy an input, each other, or an existing file.

    ``outputs`` and ``inputs`` map a name for the message (``"--record"``, ``"the input"``) to a
    path (``None``: not given). Names in ``folders`` are output folders: the command creates the
    folder (its parent must exist) and its content is the command's business; the others are files,
    whose folder must exist, or be one of the output folders (given before them). An existing
    non-empty output folder needs ``force``; one named in ``scratch`` not when it carries the mark
    of ``owner`` (a tuning folder is not the demo's scratch folder).
    """
    ins = {k: Path(v) for k, v in (inputs or {}).items() if v is not None}
    for k, v in list(ins.items()):  # a recording's sidecar is part of it (its y_lag_samples, rows)
        if v.suffix.lower() == ".csv" and not any(same(sidecar_path(v), p) for p in ins.values()):
            ins[f"{k}'s sidecar"] = sidecar_path(v)
    outs = {k: Path(v) for k, v in outputs.items() if v is not None}
    seen: dict[str, Path] = {}
    made: list[Path] = []  # output folders the command creates
    for name, p in outs.items():
        for iname, ip in ins.items():
            if same(p, ip):
                raise BadInput(f"{name} {p} is {iname}: refusing to overwrite an input")
        for oname, op in seen.items():
            if same(p, op):
                raise BadInput(f"{name} {p} is also {oname}: two outputs cannot share a file")
        seen[name] = p
        if name in folders:
            if p.exists() and not p.is_dir():
                raise BadInput(f"{name} {p} is a file; give a folder")
            _writable_folder(p if p.exists() else p.parent, f"{name} {p}")
            marked = name in scratch and _marked_by(p, owner)
            if p.is_dir() and not force and not marked and any(p.iterdir()):
                kind = "holds files piezo-hil did not write" if name in scratch else "exists and is not empty"
                raise BadInput(
                    f"{name} {p} {kind}; give another folder, or --force to write into it (files "
                    "of the same names are overwritten)"
                )
            made.append(p)
            continue
        if p.is_dir():
            raise BadInput(f"{name} {p} is a folder; give a file name")
        if not any(same(p.parent, f) for f in made if not f.exists()):
            _writable_folder(p.parent, f"{name} {p}")
        if p.exists() and not force:
            raise BadInput(f"{name} {p} exists; give --force to overwrite it")


def _tmp_beside(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    return Path(name)


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path``; renamed onto ``path`` when the block ends without error."""
    target = Path(path)
    tmp = _tmp_beside(target)
    try:
        yield tmp
        with open(tmp, "rb+") as f:  # on disk before the rename, so the rename never exposes a hole
            os.fsync(f.fileno())
        os.chmod(tmp, _mode_for(target))  # mkstemp makes 0600: keep the file's (or the umask's) mode
        os.replace(tmp, target)
    except OSError as exc:  # the temporary file is ours: name the output
        raise named(exc, target, str(tmp)) from None
    finally:
        if tmp.exists():
            tmp.unlink()


def named(exc: OSError, path: str | Path, instead_of: str | None = None) -> OSError:
    """``exc`` naming ``path`` when it names no file, or ``instead_of`` (a temporary file): a full
    disk's ``write`` names none, and "[Errno 28] No space left on device" alone does not say which
    output filled it."""
    if exc.filename is not None and str(exc.filename) != instead_of:
        return exc
    return type(exc)(exc.errno, exc.strerror or str(exc), str(path))


def _mode_for(target: Path) -> int:
    """The permission bits a rewritten ``target`` keeps: its own, or what the umask gives a new file."""
    try:
        return target.stat().st_mode & 0o777
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def check_text(path: str | Path, what: str, kind: str) -> None:
    """Refuse an input that is not UTF-8 text (an image given as a trajectory): one ``BadInput``
    line naming ``what`` (the option), the file and the ``kind`` of file expected. A file that
    cannot be read is left to its reader, which names the reason."""
    try:
        data = Path(path).read_bytes()
    except OSError:
        return
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = "\0"
    if "\0" in text:
        raise BadInput(f"{what} {path}: not a {kind} (binary, or not UTF-8 text)")
