"""Piezo amplifier: clip to ``[v_min, v_max]``, DAC step [V], slew-rate limit [V/s] and bandwidth:
a low-pass of first order (a real pole at ``bandwidth`` [Hz]) or of second order (natural
frequency ``bandwidth``, damping ``damping``: two real poles for ``damping >= 1``, a complex pair
below, as an output stage into the piezo's capacitance can be).

The low-pass is the continuous transfer function sampled exactly for an input that moves linearly
between samples (first-order hold, ``scipy.signal.cont2discrete(..., "foh")``). A continuous
amplifier fed a sampled trajectory lags it by about half a sample more than a recursion that
responds within the sample; written so, a bandwidth identified from a recording is the
amplifier's own.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import cont2discrete

from hil.jit import njit


def lowpass(bandwidth: float, damping: float, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
    """``(b, a)`` (three coefficients each, ``a[0] = 1``) of the amplifier's low-pass sampled every
    ``dt`` [s]; None for no bandwidth (``bandwidth <= 0``)."""
    if bandwidth <= 0:
        return None
    w = 2 * math.pi * bandwidth
    if damping > 0:
        num, den = [w * w], [1.0, 2 * damping * w, w * w]
    else:
        num, den = [w], [1.0, w]
    bd, ad, _ = cont2discrete((num, den), dt, method="foh")
    b, a = np.zeros(3), np.zeros(3)
    b[: bd.size] = np.ravel(bd)
    a[: len(ad)] = ad
    b *= a.sum() / b.sum()  # unit gain at DC, to the last bit (a command held is reached)
    return b, a


class AmplifierModel:
    """The amplifier's output voltage for a commanded voltage, sampled at ``dt`` [s]."""

    def __init__(self, cfg, dt: float):
        self.v_min, self.v_max = cfg.v_min, cfg.v_max
        self.max_step = cfg.slew_rate * dt if math.isfinite(cfg.slew_rate) else math.inf
        self.q = cfg.dac_resolution
        ba = lowpass(cfg.bandwidth, getattr(cfg, "damping", 0.0), dt)
        self.lagged = ba is not None
        self.b, self.a = ba if ba is not None else (np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
        self.z = np.zeros(2)  # the low-pass's state (direct form II, transposed)
        self.v = 0.0
        self.clipped = 0

    def reset(self) -> None:
        """Output to 0 V at once (disabled output stage)."""
        self._rest_at(0.0)

    def _rest_at(self, v: float) -> None:
        """At rest at ``v`` [V]: the output and the low-pass's state as for ``v`` held forever."""
        b, a = self.b, self.a
        self.v = v
        self.z[1] = (b[2] - a[2]) * v
        self.z[0] = (b[1] - a[1]) * v + self.z[1]

    def step(self, v_cmd: float) -> float:
        v = v_cmd
        if v > self.v_max:
            v, self.clipped = self.v_max, self.clipped + 1
        elif v < self.v_min:
            v, self.clipped = self.v_min, self.clipped + 1
        if self.q > 0:
            v = round(v / self.q) * self.q
        dv = v - self.v
        if dv > self.max_step:
            dv = self.max_step
        elif dv < -self.max_step:
            dv = -self.max_step
        x = self.v + dv
        if self.lagged:
            b, a, z = self.b, self.a, self.z
            y = float(b[0] * x + z[0])
            z[0] = b[1] * x - a[1] * y + z[1]
            z[1] = b[2] * x - a[2] * y
            x = y
        self.v = x
        return self.v

    def apply(self, u: np.ndarray) -> np.ndarray:
        """Output for a whole record of commands (at rest at the first command's voltage)."""
        if not self.lagged and self.max_step == math.inf:
            v = np.clip(u, self.v_min, self.v_max)
            return np.round(v / self.q) * self.q if self.q > 0 else v
        self._rest_at(0.0 if not u.size else float(np.clip(u[0], self.v_min, self.v_max)))
        out = np.empty(u.size)
        clipped = _apply_kernel(
            np.ascontiguousarray(u, float),
            self.v_min,
            self.v_max,
            self.q,
            self.max_step,
            self.lagged,
            self.b,
            self.a,
            self.z,
            self.v,
            out,
        )
        if u.size:
            self.v = float(out[-1])
        self.clipped += clipped
        return out


@njit(cache=True, nogil=True)
def _apply_kernel(u, v_min, v_max, q, max_step, lagged, b, a, z, v0, out):  # pragma: no cover - compiled
    """``AmplifierModel.step`` over a record (the same arithmetic, compiled); ``z`` is updated."""
    v_out = v0
    clipped = 0
    for k in range(u.shape[0]):
        v = u[k]
        if v > v_max:
            v = v_max
            clipped += 1
        elif v < v_min:
            v = v_min
            clipped += 1
        if q > 0:
            v = np.round(v / q) * q
        dv = v - v_out
        if dv > max_step:
            dv = max_step
        elif dv < -max_step:
            dv = -max_step
        x = v_out + dv
        if lagged:
            y = b[0] * x + z[0]
            z[0] = b[1] * x - a[1] * y + z[1]
            z[1] = b[2] * x - a[2] * y
            x = y
        v_out = x
        out[k] = v_out
    return clipped
