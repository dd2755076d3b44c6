"""Pure delay of the position (transport or sensor delay): ``y(t - T)``, ``T`` [s]."""

from __future__ import annotations

from collections import deque

import numpy as np

from hil.effects.base import Effect


class Delay(Effect):
    name = "delay"
    stage = "output"
    defaults = {"T": 1.0e-3}
    required = ("T",)  # no neutral value: a model file gives them

    def validate(self) -> None:
        if self.params["T"] < 0:
            raise ValueError("T must be >= 0")

    def apply(self, t, u, y):
        if y.size == 0:
            return y.copy()
        # fractional delay by linear interpolation, held at the first sample before t0
        return np.interp(t - self.params["T"], t, y)

    def stepper(self, dt):
        return _DelayStep(self.params["T"] / dt)


class _DelayStep:
    def __init__(self, n: float):
        self.n = int(np.floor(n))
        self.frac = n - self.n
        self.buf: deque = deque(maxlen=self.n + 2)

    def step(self, u, y, t):
        if not self.buf:
            self.buf.extend([y] * (self.n + 2))
        self.buf.append(y)
        a = self.buf[-1 - self.n]
        b = self.buf[-2 - self.n]
        return a + self.frac * (b - a)
