"""A stage of several axes: one model file with ``[axis.NAME]`` tables and a coupling matrix.

Each ``[axis.NAME]`` holds the sections of a single-axis model file (``[axis.x.hysteresis]``,
``[axis.x.amplifier]``, ...) and optionally ``node_id`` (the CAN node that drives it; default its
place among the axes). ``[coupling] matrix`` is N x N in the axes' order: entry (i, j) the share [-]
of axis j's voltage that moves axis i as its own would (the diagonal is 0; real stages show 1-5 %),
so the voltage axis i's actuator sees is ``v_i + sum_j C_ij v_j``. A file without axes is one axis
(``x``, node 0), exactly as a single-axis model file.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil.errors import ModelFileError
from hil.model import DEFAULT_MODEL, Model, model_from_dict
from hil.protocol import AXES

COUPLING_MAX = 0.2  # |C_ij| beyond this is no stage's cross-talk: a matrix typed wrong


@dataclass
class Stage:
    """The axes of a stage (in the file's order), their node ids and their coupling."""

    axes: dict[str, Model]
    node_ids: dict[str, int]
    coupling: np.ndarray = field(default_factory=lambda: np.zeros((1, 1)))
    source: str = "<memory>"

    @property
    def names(self) -> list[str]:
        return list(self.axes)

    def decoupling(self) -> np.ndarray:
        """``(I + C)^-1``: the voltages to command so that each axis sees the one it wants."""
        n = len(self.axes)
        return np.linalg.inv(np.eye(n) + self.coupling)

    def to_toml(self) -> str:
        """The stage as a model file of axes."""
        out = []
        for name, m in self.axes.items():
            out.append(f"[axis.{name}]\nnode_id = {self.node_ids[name]}")
            for line in m.to_toml().splitlines():
                out.append(line.replace("[", f"[axis.{name}.", 1) if line.startswith("[") else line)
            out.append("")
        rows = ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in self.coupling)
        out.append(f"[coupling]\nmatrix = [{rows}]")
        return "\n".join(out) + "\n"

    def save(self, path: str | Path) -> Path:
        from hil.files import atomic_write_text

        return atomic_write_text(path, self.to_toml())

    def without_coupling(self) -> Stage:
        return Stage(dict(self.axes), dict(self.node_ids), np.zeros_like(self.coupling), self.source)


def single(model: Model, axis: str = "x") -> Stage:
    """A stage of one axis driven by node 0."""
    return Stage({axis: model}, {axis: 0}, np.zeros((1, 1)), model.source)


def stage_from_dict(doc: dict, src: str = "<memory>", max_nodes: int = 4) -> Stage:
    """Validate a parsed model document of one or several axes; ``ModelFileError`` names the problem."""
    if "axis" not in doc:
        if "coupling" in doc:
            raise ModelFileError(f"{src}: [coupling] needs axes ([axis.x], [axis.y], ...)")
        return single(model_from_dict(doc, src))
    other = set(doc) - {"axis", "coupling"}
    if other:
        raise ModelFileError(
            f"{src}: a file of axes holds [axis.NAME] and [coupling] only, not {', '.join(sorted(other))} "
            "(each axis's sections go under it: [axis.x.hysteresis], ...)"
        )
    tables = doc["axis"]
    if not isinstance(tables, dict) or not tables or not all(isinstance(t, dict) for t in tables.values()):
        raise ModelFileError(f"{src}: [axis] must hold tables [axis.x], [axis.y], ...")
    for name in tables:
        if name not in AXES:
            raise ModelFileError(f"{src}: unknown axis [axis.{name}]; axes: {', '.join(AXES)}")
    if len(tables) > max_nodes:
        raise ModelFileError(f"{src}: {len(tables)} axes, the contract has {max_nodes} node ids")
    axes: dict[str, Model] = {}
    ids: dict[str, int] = {}
    for i, (name, table) in enumerate(tables.items()):
        body = {k: v for k, v in table.items() if k != "node_id"}
        node = table.get("node_id", i)
        if isinstance(node, bool) or not isinstance(node, int) or not 0 <= node < max_nodes:
            raise ModelFileError(f"{src}: [axis.{name}] node_id must be 0 to {max_nodes - 1}, got {node!r}")
        if node in ids.values():
            raise ModelFileError(f"{src}: [axis.{name}] node_id {node} is another axis's too")
        axes[name] = model_from_dict(body, f"{src} [axis.{name}]")
        ids[name] = node
    rates = {m.controller.rate for m in axes.values()}
    if len(rates) > 1:
        raise ModelFileError(
            f"{src}: the axes' [controller] rate differ ({sorted(rates)}): one loop runs them all"
        )
    n = len(axes)
    coupling = np.zeros((n, n))
    if "coupling" in doc:
        sec = doc["coupling"]
        if not isinstance(sec, dict) or set(sec) != {"matrix"}:
            raise ModelFileError(f"{src}: [coupling] holds one key, matrix (N x N, the axes' order)")
        rows = sec["matrix"]
        ok = isinstance(rows, list) and all(
            isinstance(r, list) and all(isinstance(v, int | float) and not isinstance(v, bool) for v in r)
            for r in rows
        )
        if not ok:
            raise ModelFileError(
                f"{src}: [coupling] matrix must be a list of {n} lists of {n} numbers, got {rows!r}"
            )
        try:
            coupling = np.array(rows, dtype=float)
        except (TypeError, ValueError):
            raise ModelFileError(
                f"{src}: [coupling] matrix must be a list of {n} lists of {n} numbers"
            ) from None
        if coupling.shape != (n, n):
            raise ModelFileError(
                f"{src}: [coupling] matrix must be {n} x {n} (axes {', '.join(axes)}), "
                f"got shape {coupling.shape}"
            )
        if not np.all(np.isfinite(coupling)):
            raise ModelFileError(f"{src}: [coupling] matrix must be finite numbers, got {rows!r}")
        if np.any(np.diag(coupling) != 0):
            raise ModelFileError(
                f"{src}: [coupling] the diagonal must be 0 (an axis's own gain is its weights)"
            )
        worst = float(coupling.flat[int(np.argmax(np.abs(coupling)))])
        if abs(worst) > COUPLING_MAX:
            raise ModelFileError(
                f"{src}: [coupling] an entry of {worst:g}: cross-talk is a few per cent "
                f"(at most {COUPLING_MAX:g})"
            )
    return Stage(axes, ids, coupling, src)


def load_stage(path: str | Path | None = None) -> Stage:
    """Read a model file of one or several axes (default: the packaged default model, one axis)."""
    from hil.model import read_model_document

    p = DEFAULT_MODEL if path is None else Path(path)
    return stage_from_dict(read_model_document(p), str(p))


def is_stage_file(path: str | Path | None) -> bool:
    """Whether the model file at ``path`` holds axes (False for a file that cannot be read: the
    single-axis reader then names its problem)."""
    if path is None:
        return False
    try:
        doc = tomllib.loads(Path(path).read_text(encoding="utf-8-sig"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False
    return "axis" in doc
