"""Rate dependence: a viscous term that widens the loop with the input rate.

``y += c du/dt``, ``c`` [m s/V]; the rate is the backward difference of the sampled voltage.
"""

from __future__ import annotations

import numpy as np

from hil.effects.base import Effect


class RateDependence(Effect):
    name = "rate_dependence"
    stage = "input"
    defaults = {"c": 1.0e-11}

    def apply(self, t, u, y):
        if u.size < 2:
            return y.copy()
        rate = np.zeros_like(u)
        rate[1:] = np.diff(u) / np.diff(t)
        return y + self.params["c"] * rate

    def stepper(self, dt):
        return _RateStep(self.params["c"], dt)


class _RateStep:
    def __init__(self, c, dt):
        self.c, self.dt, self.prev = c, dt, None

    def step(self, u, y, t):
        prev = u if self.prev is None else self.prev
        self.prev = u
        return y + self.c * (u - prev) / self.dt
