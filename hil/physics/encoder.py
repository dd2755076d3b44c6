"""Interpolated sin/cos encoder: position [m] to counts (``signal_period / interpolation`` m each)."""

from __future__ import annotations

import numpy as np


class EncoderModel:
    """Adds white noise [m rms] and quantises to counts; ``position`` maps counts back to metres."""

    def __init__(self, cfg, seed: int | None = None, noise: bool = True):
        self.resolution = cfg.signal_period / cfg.interpolation
        self.noise = cfg.noise if noise else 0.0
        self.rng = np.random.default_rng(seed)
        self._normal = self.rng.standard_normal

    def counts(self, y: float) -> int:
        if self.noise:
            y = y + self.noise * self._normal()
        return round(y / self.resolution)

    def position(self, counts) -> float:
        return counts * self.resolution

    def apply(self, y: np.ndarray) -> np.ndarray:
        """Measured position [m] of a whole record (noise, then quantisation)."""
        if self.noise:
            y = y + self.noise * self.rng.standard_normal(y.shape)
        return np.round(y / self.resolution) * self.resolution
