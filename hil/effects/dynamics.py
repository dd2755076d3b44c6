"""Actuator dynamics: a lightly damped resonance (or a bandwidth limit) on the position.

``H(s) = w_n^2 / (s^2 + 2 zeta w_n s + w_n^2) / (1 + tau s)`` with ``w_n = 2 pi f_n``; ``f_n`` [Hz],
``zeta`` [-], ``tau`` [s]: a fast real pole seen with the mode (the amplifier's driver, the
sensor's filter), which a resonance's phase shows as a lag; 0 (the default) leaves the mode alone.
Discretised with the bilinear transform prewarped at ``f_n``, unit gain at DC: the sampled mode
resonates at ``f_n`` itself, so the ``f_n`` a diagnosis fits is the physical one (unwarped, a mode
at f read as tan(pi f T) / (pi T): 150 Hz at 1 kHz as 162 Hz, an outside tester's finding).
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter, lfilter_zi

from hil.effects.base import Effect, sample_time


class Dynamics(Effect):
    name = "dynamics"
    stage = "output"
    defaults = {"f_n": 150.0, "zeta": 0.1, "tau": 0.0}
    required = ("f_n", "zeta")  # no neutral value: a model file gives them

    def validate(self) -> None:
        if self.params["f_n"] <= 0 or self.params["zeta"] <= 0:
            raise ValueError("f_n and zeta must be positive")
        if self.params["tau"] < 0:
            raise ValueError(f"tau must be >= 0 s, got {self.params['tau']!r}")

    def coeffs(self, dt: float):
        wn = 2 * np.pi * self.params["f_n"]
        if wn * dt >= np.pi:  # above Nyquist: the resonance is not seen at this rate
            return np.array([1.0]), np.array([1.0])
        z = self.params["zeta"]
        # the bilinear transform s = k (z - 1) / (z + 1) of wn^2 / (s^2 + 2 zeta wn s + wn^2), prewarped
        # at wn: k = wn / tan(wn dt / 2) (2 / dt unwarped), written out: the search evaluates it
        # thousands of times
        k = wn / np.tan(0.5 * wn * dt)
        c, d = k * k + wn * wn, 2 * z * wn * k
        a = np.array([c + d, 2 * (wn * wn - k * k), c - d])
        b = wn * wn * np.array([1.0, 2.0, 1.0])
        tau = self.params["tau"]
        if tau > 0:  # the pole's 1 / (1 + tau s) by the same transform
            b = np.convolve(b, [1.0, 1.0])
            a = np.convolve(a, [1.0 + tau * k, 1.0 - tau * k])
        return b / a[0], a / a[0]

    def apply(self, t, u, y):
        b, a = self.coeffs(sample_time(t))
        if y.size == 0 or a.size == 1:
            return y.copy()
        zi = lfilter_zi(b, a) * y[0]
        return lfilter(b, a, y, zi=zi)[0]

    def stepper(self, dt):
        return _IIRStep(*self.coeffs(dt))


class _IIRStep:
    """Direct form II transposed, started at rest on the first sample."""

    def __init__(self, b, a):
        self.b = [float(x) / a[0] for x in b]
        self.a = [float(x) / a[0] for x in a]
        n = max(len(self.a), len(self.b))
        self.b += [0.0] * (n - len(self.b))
        self.a += [0.0] * (n - len(self.a))
        self.z = None

    def step(self, u, y, t):
        b, a = self.b, self.a
        n = len(b)
        if n == 1:
            return y
        if self.z is None:
            self.z = list(lfilter_zi(b, a) * y)
        z = self.z
        out = b[0] * y + z[0]
        for i in range(1, n - 1):
            z[i - 1] = b[i] * y + z[i] - a[i] * out
        z[n - 2] = b[n - 1] * y - a[n - 1] * out
        return out
