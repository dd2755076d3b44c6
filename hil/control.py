"""Feedback and feedforward blocks of the loop (Fig. 1): ``u = u_ff + u_fb``, clipped to the amplifier.

Feedback ``K(s) = beta / (s + alpha)`` (the paper's) or a PI controller ``kp + ki / s``, discretised
with scipy (``tustin`` or ``zoh``), with anti-windup by back-calculation against the amplifier
range. Feedforward blocks: the hysteresis inverse (Theorem 6), a spring ``F = c`` and a mass
``F = c s^2``. Units: error [m], voltages [V], ``beta`` [V/(m s)], ``alpha`` [1/s], ``c`` [V/m] or
[V s^2/m].
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike
from scipy.signal import cont2discrete

from hil.hysteresis import InverseFeedforward

if TYPE_CHECKING:
    from hil.model import Controller


class Feedback:
    """A first-order discrete controller ``u_k = -a1 u_{k-1} + b0 e_k + b1 e_{k-1}``."""

    def __init__(self, num: Sequence[float], den: Sequence[float], dt: float, method: str = "tustin") -> None:
        self.num = [float(x) for x in np.ravel(num)]
        self.den = [float(x) for x in np.ravel(den)]
        if method not in ("tustin", "zoh"):
            raise ValueError(f"discretisation must be 'tustin' or 'zoh', got {method!r}")
        b, a, _ = cont2discrete((num, den), dt, method="bilinear" if method == "tustin" else "zoh")
        b = np.ravel(b) / a[0]
        a = np.ravel(a) / a[0]
        if a.size != 2:
            raise ValueError("only first-order controllers are supported")
        b = np.concatenate([np.zeros(2 - b.size), b]) if b.size < 2 else b
        self.b0, self.b1, self.a1 = float(b[0]), float(b[1]), float(a[1])
        self.dt, self.method = dt, method
        self.u_prev = 0.0
        self.e_prev = 0.0

    def __repr__(self) -> str:
        extra = "" if self.method == "tustin" else f", method={self.method!r}"
        return f"Feedback({self.num!r}, {self.den!r}, dt={self.dt!r}{extra})"

    @classmethod
    def lowpass(cls, alpha: float, beta: float, dt: float, method: str = "tustin") -> Feedback:
        """The paper's ``K(s) = beta / (s + alpha)``."""
        return cls([beta], [1.0, alpha], dt, method)

    @classmethod
    def pi(cls, kp: float, ki: float, dt: float, method: str = "tustin") -> Feedback:
        """``K(s) = kp + ki / s``."""
        return cls([kp, ki], [1.0, 0.0], dt, method)

    @classmethod
    def from_model(cls, ctl: Controller, dt: float, method: str = "tustin") -> Feedback:
        """The controller of a model file's ``[controller]`` section."""
        if ctl.kind == "pi":
            return cls.pi(ctl.kp, ctl.ki, dt, method)
        return cls.lowpass(ctl.alpha, ctl.beta, dt, method)

    def step(self, e: float) -> float:
        """One sample: error ``e`` [m] in, ``u_fb`` [V] out."""
        u = -self.a1 * self.u_prev + self.b0 * e + self.b1 * self.e_prev
        self.u_prev, self.e_prev = u, e
        return u

    def limit(self, u_fb: float) -> None:
        """Anti-windup: the output actually used was ``u_fb`` (after clipping)."""
        self.u_prev = u_fb

    def reset(self) -> None:
        """Back to rest (zero input and output history)."""
        self.u_prev = self.e_prev = 0.0


class HysteresisFeedforward:
    """Theorem 6 inverse as a loop block: ``step(y_d) -> u_ff`` [V], within ``[u_min, u_max]`` [V]
    (the names of ``InverseFeedforward``; ``v_min``/``v_max`` are deprecated aliases)."""

    def __init__(
        self,
        thresholds: ArrayLike,
        weights: ArrayLike,
        u_min: float = -math.inf,
        u_max: float = math.inf,
        method: str = "exact",
        *,
        v_min: float | None = None,
        v_max: float | None = None,
    ) -> None:
        if v_min is not None or v_max is not None:
            warnings.warn(
                "HysteresisFeedforward(v_min=, v_max=) is deprecated: use u_min=, u_max=",
                DeprecationWarning,
                stacklevel=2,
            )
            u_min = u_min if v_min is None else v_min
            u_max = u_max if v_max is None else v_max
        self.inverse = InverseFeedforward(thresholds, weights, method=method, u_min=u_min, u_max=u_max)
        self.step = self.inverse.step

    def __repr__(self) -> str:
        inv = self.inverse
        args = [repr(inv.thresholds.tolist()), repr(inv.weights.tolist())]
        args += [f"{k}={v!r}" for k, v in (("u_min", inv.u_min), ("u_max", inv.u_max)) if math.isfinite(v)]
        if inv.method != "exact":
            args.append(f"method={inv.method!r}")
        return f"HysteresisFeedforward({', '.join(args)})"

    def describe(self) -> dict:
        """What the recording's sidecar says about this feedforward."""
        inv = self.inverse
        return {
            "kind": "hysteresis",
            "ran": ["hysteresis"],  # as the augmented feedforward's: the parts that ran
            "method": inv.method,
            "thresholds": inv.thresholds.tolist(),
            "weights": inv.weights.tolist(),
        }


class SpringFeedforward:
    """``F = c``: ``u_ff = c y_d``, ``c`` [V/m] (ideally ``1/k`` for a spring ``G = k``)."""

    def __init__(self, c: float):
        self.c = float(c)

    def step(self, y_d: float) -> float:
        """``u_ff`` [V] for the desired output ``y_d`` [m]."""
        return self.c * y_d

    def describe(self) -> dict:
        """What the recording's sidecar says about this feedforward."""
        return {"kind": "spring", "c": self.c}


class MassFeedforward:
    """``F = c s^2``: ``u_ff = c d^2 y_d / dt^2`` by a backward second difference."""

    def __init__(self, c: float, dt: float):
        self.c, self.dt = float(c), float(dt)
        self.hist: list[float] = []

    def step(self, y_d: float) -> float:
        """``u_ff`` [V] for the desired output ``y_d`` [m] (0 until three samples are in)."""
        h = self.hist
        h.append(y_d)
        if len(h) > 3:
            del h[0]
        if len(h) < 3:
            return 0.0
        return self.c * (h[2] - 2 * h[1] + h[0]) / (self.dt * self.dt)

    def describe(self) -> dict:
        """What the recording's sidecar says about this feedforward."""
        return {"kind": "mass", "c": self.c}


class NoFeedforward:
    """No feedforward: ``u_ff = 0`` (feedback only)."""

    def step(self, y_d: float) -> float:
        """``u_ff`` [V] for the desired output ``y_d`` [m]."""
        return 0.0

    def describe(self) -> dict:
        """What the recording's sidecar says about this feedforward."""
        return {"kind": "none"}
