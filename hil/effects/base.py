"""Base class of the physical effects."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np


class Effect:
    """One physical effect with named float parameters (see the module of each effect)."""

    name: ClassVar[str] = ""
    stage: ClassVar[str] = "output"
    rank: ClassVar[int] = 0  # order within the stage
    defaults: ClassVar[dict[str, Any]] = {}
    # the parameters a model file must give: those whose default is no neutral value
    required: ClassVar[tuple[str, ...]] = ()

    def __init__(self, **params: Any):
        unknown = set(params) - set(self.defaults)
        if unknown:
            raise ValueError(f"unknown parameter(s) {sorted(unknown)}; known: {sorted(self.defaults)}")
        merged = {**self.defaults, **params}
        for key, value in merged.items():
            vals = value if isinstance(value, list | tuple) else [value]
            for v in vals:
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise ValueError(f"parameter {key} must be a finite number, got {value!r}")
        self.params = merged
        self.validate()

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> Effect:
        if not isinstance(params, dict):
            raise TypeError(f"[effects.{cls.name}] must be a table")
        return cls(**params)

    def validate(self) -> None:
        """Raise ``ValueError`` on parameters outside their physical range."""

    def bind(self, thresholds, weights) -> Effect:
        """Effects that act on the hysteresis itself learn the PI parameters here."""
        return self

    def at_state(self, state: np.ndarray | None) -> Effect:
        """The effect on a record whose play operators start at ``state`` [V] (None: virgin):
        itself, unless it runs plays of its own."""
        return self

    def apply(self, t: np.ndarray, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Position after the effect, for whole arrays ``t`` [s], ``u`` [V], ``y`` [m]."""
        raise NotImplementedError

    def stepper(self, dt: float):
        """A streaming form with ``step(u, y, t) -> y`` at the fixed step ``dt`` [s]."""
        raise NotImplementedError

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params.items())
        return f"{type(self).__name__}({args})"


def apply_effects(effects: list[Effect], t: np.ndarray, u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Apply effects in order to a whole record."""
    for eff in effects:
        y = eff.apply(t, u, y)
    return y


def sample_time(t: np.ndarray) -> float:
    """The (median) sample time of a record [s]."""
    if t.size < 2:
        return 1.0
    return float(np.median(np.diff(t)))


class FnStep:
    """A memoryless effect's streaming form: ``step`` is a plain function of ``(u, y, t)``."""

    def __init__(self, fn):
        self.step = fn
