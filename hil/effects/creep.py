"""Creep: slow relaxation of the displacement after a voltage change.

A sum of first-order relaxation modes, ``y += sum_i gain_i / (tau_i s + 1) x``, time constants
[s], driven by ``x``: the voltage ``u`` (Kuhnen's linear creep operators on the input; gains
[m/V]), or with ``by_position = 1`` the position the hysteresis gives (the displacement's own
step response creeps, as Jung and Gweon measure it; gains [-], a share of that position).
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from hil.effects.base import Effect, sample_time


class Creep(Effect):
    name = "creep"
    stage = "input"
    defaults = {"gains": [2.0e-9], "taus": [0.5], "by_position": 0.0}
    required = ("gains", "taus")  # no neutral value: a model file gives them

    def validate(self) -> None:
        g, tau = self.params["gains"], self.params["taus"]
        if not isinstance(g, list) or not isinstance(tau, list) or len(g) != len(tau) or not g:
            raise ValueError("gains and taus must be lists of the same, non-zero length")
        if any(x <= 0 for x in tau):
            raise ValueError(f"taus must be positive, got {tau}")
        if self.params["by_position"] not in (0, 1):
            got = self.params["by_position"]
            raise ValueError(f"by_position must be 0 (driven by the voltage) or 1, got {got!r}")

    def _coeffs(self, dt: float):
        # exact discretisation (ZOH) of gain / (tau s + 1)
        out = []
        for g, tau in zip(self.params["gains"], self.params["taus"], strict=True):
            a = float(np.exp(-dt / tau))
            out.append((g * (1 - a), a))
        return out

    def apply(self, t, u, y):
        dt = sample_time(t)
        extra = np.zeros_like(y)
        x = y if self.params["by_position"] else u
        for b, a in self._coeffs(dt):
            # state starts at rest at x[0]'s creep equilibrium of zero: creep builds from 0
            extra += lfilter([0.0, b], [1.0, -a], x - x[0]) if u.size else 0.0
        return y + extra

    def stepper(self, dt):
        return _CreepStep(self._coeffs(dt), bool(self.params["by_position"]))


class _CreepStep:
    def __init__(self, coeffs, by_position: bool = False):
        self.b = [c[0] for c in coeffs]
        self.a = [c[1] for c in coeffs]
        self.s = [0.0] * len(coeffs)
        self.u0 = None
        self.by_position = by_position

    def step(self, u, y, t):
        x = y if self.by_position else u
        if self.u0 is None:
            self.u0 = x
        extra = 0.0
        du = x - self.u0
        for i in range(len(self.s)):
            extra += self.s[i]
            self.s[i] = self.a[i] * self.s[i] + self.b[i] * du
        return y + extra
