"""Cyclic interpolation error of a sin/cos encoder: a Fourier series in the encoder's phase, the
harmonics of the signal period of position (offsets of the two signals give the first, a gain
mismatch the second, a distortion of the signals the third and above).

``y_meas = y + amplitude sin(2 pi y / period + phase) + amplitude2 sin(4 pi y / period + phase2)
+ sum_k amplitudes[k] sin(2 pi (k + 3) y / period + phases[k])``; amplitudes [m], period [m],
phases [rad]. Its model-file name is ``encoder_error``.
"""

from __future__ import annotations

import math

import numpy as np

from hil.effects.base import Effect, FnStep


class InterpolationError(Effect):
    name = "encoder_error"
    stage = "sensor"
    defaults = {
        "amplitude": 5.0e-9,
        "period": 0.5e-6,
        "phase": 0.0,
        "amplitude2": 0.0,
        "phase2": 0.0,
        "amplitudes": [],
        "phases": [],
    }
    required = ("amplitude", "period")  # no neutral value: a model file gives them

    def validate(self) -> None:
        if self.params["period"] <= 0:
            raise ValueError("period must be positive")
        if len(self.params["amplitudes"]) != len(self.params["phases"]):
            raise ValueError("[effects.encoder_error] amplitudes and phases must be of one length")
        # the measured position must rise with the position, or no position can be read from it:
        # the error's slope, at most 2 pi / period times sum k |a_k|, stays below 1
        slope = 2 * math.pi / self.params["period"] * sum(k * abs(a) for k, a, _ in self._terms())
        if slope >= 1.0:
            raise ValueError(
                f"the error's slope reaches {slope:.3g} (2 pi / period x sum k |a_k|): at 1 or more the "
                "measured position no longer rises with the position (amplitudes in m, period in m?)"
            )

    def _terms(self) -> list[tuple[int, float, float]]:
        p = self.params
        return [(1, p["amplitude"], p["phase"]), (2, p["amplitude2"], p["phase2"])] + [
            (k + 3, float(a), float(ph))
            for k, (a, ph) in enumerate(zip(p["amplitudes"], p["phases"], strict=True))
        ]

    def apply(self, t, u, y):
        th = 2 * np.pi * y / self.params["period"]
        out = y
        for k, a, ph in self._terms():
            if a:
                out = out + a * np.sin(k * th + ph)
        return out

    def stepper(self, dt):
        k0 = 2 * math.pi / self.params["period"]
        terms = [x for x in self._terms() if x[1]]
        return FnStep(lambda u, y, t: y + sum(a * math.sin(k * k0 * y + ph) for k, a, ph in terms))

    @staticmethod
    def columns(y: np.ndarray, period: float, order: int = 2) -> np.ndarray:
        """Regressors of the error on a position record ``y`` [m]: sin, cos of the harmonics 1 to
        ``order``."""
        th = 2 * np.pi * y / period
        return np.column_stack([f(k * th) for k in range(1, order + 1) for f in (np.sin, np.cos)])

    @classmethod
    def from_coefficients(cls, coefs, period: float) -> InterpolationError:
        """From the coefficients of ``columns`` (sin, cos of each harmonic; at least two)."""
        c = [float(x) for x in coefs]  # a sin + b cos = A sin(. + phase)
        amp = [math.hypot(c[i], c[i + 1]) for i in range(0, len(c), 2)]
        ph = [math.atan2(c[i + 1], c[i]) for i in range(0, len(c), 2)]
        return cls(
            amplitude=amp[0],
            period=period,
            phase=ph[0],
            amplitude2=amp[1],
            phase2=ph[1],
            amplitudes=amp[2:],
            phases=ph[2:],
        )
