"""Piezo amplifier: clip to ``[v_min, v_max]``, slew-rate limit [V/s], DAC step [V], bandwidth [Hz]."""

from __future__ import annotations

import math

import numpy as np

from hil.jit import njit


class AmplifierModel:
    """The amplifier's output voltage for a commanded voltage, sampled at ``dt`` [s]."""

    def __init__(self, cfg, dt: float):
        self.v_min, self.v_max = cfg.v_min, cfg.v_max
        self.max_step = cfg.slew_rate * dt if math.isfinite(cfg.slew_rate) else math.inf
        self.q = cfg.dac_resolution
        self.a = math.exp(-2 * math.pi * cfg.bandwidth * dt) if cfg.bandwidth > 0 else 0.0
        self.v = 0.0
        self.clipped = 0

    def reset(self) -> None:
        """Output to 0 V at once (disabled output stage)."""
        self.v = 0.0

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
        target = self.v + dv
        self.v = target + self.a * (self.v - target) if self.a else target
        return self.v

    def apply(self, u: np.ndarray) -> np.ndarray:
        """Output for a whole record of commands (from 0 V)."""
        if self.a == 0.0 and self.max_step == math.inf:
            v = np.clip(u, self.v_min, self.v_max)
            return np.round(v / self.q) * self.q if self.q > 0 else v
        self.v = 0.0 if not u.size else float(np.clip(u[0], self.v_min, self.v_max))
        out = np.empty(u.size)
        self.v, clipped = _apply_kernel(
            np.ascontiguousarray(u, float), self.v_min, self.v_max, self.q, self.max_step, self.a, self.v, out
        )
        self.clipped += clipped
        return out


@njit(cache=True, nogil=True)
def _apply_kernel(u, v_min, v_max, q, max_step, a, v0, out):  # pragma: no cover - compiled
    """``AmplifierModel.step`` over a record (the same arithmetic, compiled)."""
    state = v0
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
        dv = v - state
        if dv > max_step:
            dv = max_step
        elif dv < -max_step:
            dv = -max_step
        target = state + dv
        state = target + a * (state - target) if a != 0.0 else target
        out[k] = state
    return state, clipped
