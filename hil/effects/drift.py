"""Drift of the position, a smooth function of time: ``y += offset + rate t + shape(t)``.

``rate`` [m/s], ``offset`` [m]; ``shape`` [m]: the coefficients of the Legendre polynomials of
degree 2, 3, ... in the time mapped onto [-1, 1] over ``span`` [s] from the record's start (a
thermal warm-up, a slow cycle), held at its end value beyond ``span``. No ``shape``: a ramp.
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import legendre

from hil.effects.base import Effect


def drift_shape(tau: np.ndarray, shape, span: float) -> np.ndarray:
    """The curved part of the drift at times ``tau`` [s] from the record's start."""
    tau = np.asarray(tau, float)
    if not len(shape) or span <= 0:
        return np.zeros_like(tau)
    x = np.clip(2.0 * tau / span - 1.0, -1.0, 1.0)
    return legendre.legval(x, [0.0, 0.0, *shape])


def shape_columns(tau: np.ndarray, order: int, span: float) -> np.ndarray:
    """The columns of the curved part for degrees 2..``order`` (``(n, order - 1)``; none for 1)."""
    eye = np.eye(max(order - 1, 0))
    return (
        np.column_stack([drift_shape(tau, row, span) for row in eye])
        if order > 1
        else np.zeros((tau.size, 0))
    )


class Drift(Effect):
    name = "drift"
    stage = "output"
    defaults = {"rate": 1.0e-8, "offset": 0.0, "shape": [], "span": 0.0}
    required = ("rate",)  # no neutral value: a model file gives them

    def validate(self) -> None:
        if self.params["shape"] and not self.params["span"] > 0:
            raise ValueError("[effects.drift] a shape needs a span > 0 [s]")

    def apply(self, t, u, y):
        tau = t - (t[0] if t.size else 0.0)
        p = self.params
        return y + p["offset"] + p["rate"] * tau + drift_shape(tau, p["shape"], p["span"])

    def stepper(self, dt):
        p = self.params
        return _DriftStep(p["rate"], p["offset"], list(p["shape"]), p["span"])


class _DriftStep:
    def __init__(self, rate, offset, shape, span):
        self.rate, self.offset, self.shape, self.span, self.t0 = rate, offset, shape, span, None

    def step(self, u, y, t):
        if self.t0 is None:
            self.t0 = t
        tau = t - self.t0
        curve = float(drift_shape(np.array([tau]), self.shape, self.span)[0]) if self.shape else 0.0
        return y + self.offset + self.rate * tau + curve
