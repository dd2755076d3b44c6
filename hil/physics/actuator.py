"""The actuator: PI hysteresis of the model file, then its effects in physical order."""

from __future__ import annotations

import numpy as np

from hil.effects import build_effects
from hil.effects.base import apply_effects
from hil.hysteresis import PrandtlIshlinskii


class Actuator:
    """Position [m] for the amplifier voltage [V]: ``effects(PI(u))``."""

    def __init__(self, model, dt: float | None = None):
        self.model = model
        self.pi = PrandtlIshlinskii(model.thresholds, model.weights)
        self.effects = build_effects(model.effects)
        self._steppers = [e.stepper(dt) for e in self.effects] if dt else []

    def step(self, v: float, t: float) -> float:
        y = self.pi.step(v)
        for s in self._steppers:
            y = s.step(v, y, t)
        return y

    def simulate(self, t: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Whole-record form, from the virgin state."""
        y = self.pi.simulate(v)
        return apply_effects(self.effects, np.asarray(t, float), np.asarray(v, float), y)
