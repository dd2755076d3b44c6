"""Piezo amplifier: clip to ``[v_min, v_max]``, DAC step [V], slew-rate limit [V/s] and bandwidth:
a low-pass of first order (a real pole at ``bandwidth`` [Hz]) or of second order (natural
frequency ``bandwidth``, damping ``damping``: two real poles for ``damping >= 1``, a complex pair
below, as an output stage into the piezo's capacitance can be).

The low-pass is the continuous transfer function sampled exactly for an input that moves linearly
between samples (first-order hold, as ``scipy.signal.cont2discrete(..., "foh")`` samples it). A continuous
amplifier fed a sampled trajectory lags it by about half a sample more than a recursion that
responds within the sample; written so, a bandwidth identified from a recording is the
amplifier's own.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from hil.jit import njit


def lowpass(bandwidth: float, damping: float, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
    """``(b, a)`` (three coefficients each, ``a[0] = 1``) of the amplifier's low-pass sampled every
    ``dt`` [s]; None for no bandwidth (``bandwidth <= 0``). The same as
    ``cont2discrete(..., method="foh")`` (a test checks it), in a tenth of its time: the diagnosis
    computes it at every point of its search."""
    if bandwidth <= 0:
        return None
    w = 2 * math.pi * bandwidth
    b, a = np.zeros(3), np.zeros(3)
    a[0] = 1.0
    if damping > 0:
        # the state x = (y, y') of y'' + 2 zeta w y' + w^2 y = w^2 c, with c linear over a sample:
        # x[k+1] = Phi x[k] + G1 c[k] + G2 (c[k+1] - c[k]), all three from one matrix exponential
        m = np.zeros((4, 4))
        m[:2, :2] = np.array([[0.0, 1.0], [-w * w, -2 * damping * w]]) * dt
        m[1, 2] = w * w * dt
        m[2, 3] = 1.0
        e = expm(m)
        phi, g1, g2 = e[:2, :2], e[:2, 2], e[:2, 3]
        k = phi - np.trace(phi) * np.eye(2)  # the adjugate of (z - Phi) is z + k
        g0 = g1 - g2
        b[:] = g2[0], g0[0] + (k @ g2)[0], (k @ g0)[0]
        a[1:] = -np.trace(phi), np.linalg.det(phi)
    else:
        p = w * dt
        gain = -math.expm1(-p)  # 1 - exp(-p), exact for a slow pole too
        a[1] = gain - 1.0
        b[0] = 1.0 - gain / p if p > 1e-6 else 0.5 * p  # the series for a very slow pole
        b[1] = gain - b[0]
    if b.sum() != 0:  # unit gain at DC, to the last bit (a command held is reached)
        b *= a.sum() / b.sum()
    return b, a


class AmplifierModel:
    """The amplifier's output voltage for a commanded voltage, sampled at ``dt`` [s]."""

    def __init__(self, cfg, dt: float):
        self.v_min, self.v_max = cfg.v_min, cfg.v_max
        self.max_step = cfg.slew_rate * dt if math.isfinite(cfg.slew_rate) else math.inf
        self.q = cfg.dac_resolution
        ba = lowpass(cfg.bandwidth, cfg.damping, dt)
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
