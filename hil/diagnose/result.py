"""The result of a diagnosis: a plain data object, its strict JSON form, and the augmented model."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from hil.diagnose.fit import Fit, jsonable
from hil.errors import DiagnosisError
from hil.model import Model


@dataclass
class Diagnosis:
    """What ``diagnose`` found. ``how_far`` figures are on report data (touched by no choice);
    ``candidates`` and ``steps`` on select data; ``contributions`` give each accepted effect's own
    share (alone beyond a weight refit, and what the final model loses without it)."""

    verdict: str
    effects: list[str]
    candidates: list[dict]
    steps: list[dict]
    contributions: list[dict]
    how_far: dict
    roles: dict
    where: list[dict]
    by_regime: dict
    spectrum: dict
    cross_correlation: dict
    offset_m: float
    lag_samples: int
    effective_samples: float
    model: Model = field(repr=False)
    arrays: dict = field(repr=False, default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """A strict JSON document (no NaN or infinity: ``null`` instead)."""
        doc = {
            k: getattr(self, k)
            for k in (
                "verdict",
                "effects",
                "candidates",
                "steps",
                "contributions",
                "how_far",
                "roles",
                "where",
                "by_regime",
                "spectrum",
                "cross_correlation",
                "offset_m",
                "lag_samples",
                "effective_samples",
            )
        }
        return _strict(doc)

    def write_model(
        self, path: str | Path, *, force: bool = False, inputs: Iterable[str | Path | None] = ()
    ) -> Path:
        """Write the augmented model file; never over an input, nor over an existing file unless
        ``force``."""
        p = Path(path)
        for src in inputs:
            if src is not None and Path(src).exists() and p.exists() and p.resolve() == Path(src).resolve():
                raise DiagnosisError(f"{p}: the augmented model would overwrite an input file")
        if p.exists() and not force:
            raise DiagnosisError(f"{p} exists: give --model-out another name, or --force to replace it")
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(p.name + ".tmp")
        self.model.save(tmp)
        tmp.replace(p)
        return p


def _strict(x: Any) -> Any:
    """``x`` with numpy scalars and arrays as Python ones, non-finite floats as None."""
    if isinstance(x, dict):
        return {str(k): _strict(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_strict(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_strict(v) for v in x.tolist()]
    if isinstance(x, bool | np.bool_):
        return bool(x)
    if isinstance(x, int | np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(float(x)) else None
    return x


def augmented(model: Model, fit: Fit) -> Model:
    """The model with the fitted weights, effects and amplifier bandwidth."""
    effects = dict(model.effects)
    for eff in fit.effects:
        effects[eff.name] = jsonable(eff.params)
    notes = dict(model.notes)
    notes["meta"] = {**notes.get("meta", {}), "diagnosis_sensor_offset_m": fit.offset}
    amp = (
        model.amplifier if fit.bandwidth is None else replace(model.amplifier, bandwidth=float(fit.bandwidth))
    )
    return replace(
        model,
        weights=[float(w) for w in fit.weights],
        effects=effects,
        amplifier=amp,
        notes=notes,
        source=f"{model.source} (augmented by hil diagnose)",
    )
