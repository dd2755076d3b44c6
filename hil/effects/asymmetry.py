"""Asymmetry: a loop that is not odd-symmetric, ``y += a u^2``, ``a`` [m/V^2]."""

from __future__ import annotations

from hil.effects.base import Effect, FnStep


class Asymmetry(Effect):
    name = "asymmetry"
    stage = "input"
    defaults = {"a": 1.0e-11}

    def apply(self, t, u, y):
        return y + self.params["a"] * u * u

    def stepper(self, dt):
        a = self.params["a"]
        return FnStep(lambda u, y, t: y + a * u * u)

    @classmethod
    def basis(cls, ctx):
        return [cls(a=1.0)]

    @classmethod
    def from_coefficients(cls, coefs, ctx):
        return cls(a=float(coefs[0]))
