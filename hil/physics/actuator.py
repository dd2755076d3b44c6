"""The actuator: PI hysteresis of the model file, then its effects in physical order."""

from __future__ import annotations

import numpy as np

from hil.effects import build_effects, in_chain_order
from hil.effects.base import apply_effects
from hil.hysteresis import PrandtlIshlinskii


class Actuator:
    """Position [m] for the amplifier voltage [V]: ``effects(PI(u))``."""

    def __init__(self, model, dt: float | None = None):
        self.model = model
        self.pi = PrandtlIshlinskii(model.thresholds, model.weights)
        self.effects = [e.bind(model.thresholds, model.weights) for e in build_effects(model.effects)]
        self._steppers = [e.stepper(dt) for e in self.effects] if dt else []

    def step(self, v: float, t: float) -> float:
        y = self.pi.step(v)
        for s in self._steppers:
            y = s.step(v, y, t)
        return y

    def simulate(
        self, t: np.ndarray, v: np.ndarray, extra=(), y_pi: np.ndarray | None = None, weights=None
    ) -> np.ndarray:
        """Whole-record form, from the virgin state; ``extra`` effects join the model's own in
        chain order (bound to ``weights``, default the model's); ``y_pi`` replaces the PI output."""
        y = self.pi.simulate(v) if y_pi is None else y_pi
        if extra:
            w = self.pi.weights if weights is None else weights
            effects = in_chain_order(self.effects + [e.bind(self.pi.thresholds, w) for e in extra])
        else:
            effects = self.effects
        return apply_effects(effects, np.asarray(t, float), np.asarray(v, float), y)
