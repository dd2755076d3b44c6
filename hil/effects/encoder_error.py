"""Cyclic interpolation error of a sin/cos encoder: one sine per signal period of position.

``y_meas = y + amplitude sin(2 pi y / period + phase)``; amplitude [m], period [m], phase [rad].
"""

from __future__ import annotations

import math

import numpy as np

from hil.effects.base import Effect, FnStep


class EncoderError(Effect):
    name = "encoder_error"
    stage = "sensor"
    defaults = {"amplitude": 5.0e-9, "period": 0.5e-6, "phase": 0.0}

    def validate(self) -> None:
        if self.params["period"] <= 0:
            raise ValueError("period must be positive")

    def apply(self, t, u, y):
        p = self.params
        return y + p["amplitude"] * np.sin(2 * np.pi * y / p["period"] + p["phase"])

    def stepper(self, dt):
        p = self.params
        k = 2 * math.pi / p["period"]
        amp, ph = p["amplitude"], p["phase"]
        return FnStep(lambda u, y, t: y + amp * math.sin(k * y + ph))

    @classmethod
    def basis(cls, ctx):
        P = ctx["signal_period"]
        return [cls(amplitude=1.0, period=P, phase=0.0), cls(amplitude=1.0, period=P, phase=math.pi / 2)]

    @classmethod
    def from_coefficients(cls, coefs, ctx):
        a, b = float(coefs[0]), float(coefs[1])  # a sin + b cos = A sin(. + phase)
        return cls(amplitude=math.hypot(a, b), period=ctx["signal_period"], phase=math.atan2(b, a))
