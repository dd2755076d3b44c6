"""Cyclic interpolation error of a sin/cos encoder: the first and second harmonic of the signal
period of position (offsets of the two signals give the first, a gain mismatch the second).

``y_meas = y + amplitude sin(2 pi y / period + phase) + amplitude2 sin(4 pi y / period + phase2)``;
amplitudes [m], period [m], phases [rad]. Its model-file name is ``encoder_error``.
"""

from __future__ import annotations

import math

import numpy as np

from hil.effects.base import Effect, FnStep


class InterpolationError(Effect):
    name = "encoder_error"
    stage = "sensor"
    defaults = {"amplitude": 5.0e-9, "period": 0.5e-6, "phase": 0.0, "amplitude2": 0.0, "phase2": 0.0}

    def validate(self) -> None:
        if self.params["period"] <= 0:
            raise ValueError("period must be positive")

    def apply(self, t, u, y):
        p = self.params
        th = 2 * np.pi * y / p["period"]
        return y + p["amplitude"] * np.sin(th + p["phase"]) + p["amplitude2"] * np.sin(2 * th + p["phase2"])

    def stepper(self, dt):
        p = self.params
        k = 2 * math.pi / p["period"]
        amp, ph, amp2, ph2 = p["amplitude"], p["phase"], p["amplitude2"], p["phase2"]
        return FnStep(lambda u, y, t: y + amp * math.sin(k * y + ph) + amp2 * math.sin(2 * k * y + ph2))

    @staticmethod
    def columns(y: np.ndarray, period: float) -> np.ndarray:
        """Regressors of the error on a position record ``y`` [m]: sin, cos of both harmonics."""
        th = 2 * np.pi * y / period
        return np.column_stack([np.sin(th), np.cos(th), np.sin(2 * th), np.cos(2 * th)])

    @classmethod
    def from_coefficients(cls, coefs, period: float) -> InterpolationError:
        a, b, c, d = (float(x) for x in coefs)  # a sin + b cos = A sin(. + phase)
        return cls(
            amplitude=math.hypot(a, b),
            period=period,
            phase=math.atan2(b, a),
            amplitude2=math.hypot(c, d),
            phase2=math.atan2(d, c),
        )
