"""Thermal drift of the position: ``y += offset + rate t``, ``rate`` [m/s], ``offset`` [m]."""

from __future__ import annotations

from hil.effects.base import Effect


class Drift(Effect):
    name = "drift"
    stage = "output"
    defaults = {"rate": 1.0e-8, "offset": 0.0}

    def apply(self, t, u, y):
        return y + self.params["offset"] + self.params["rate"] * (t - (t[0] if t.size else 0.0))

    def stepper(self, dt):
        return _DriftStep(self.params["rate"], self.params["offset"])


class _DriftStep:
    def __init__(self, rate, offset):
        self.rate, self.offset, self.t0 = rate, offset, None

    def step(self, u, y, t):
        if self.t0 is None:
            self.t0 = t
        return y + self.offset + self.rate * (t - self.t0)
