"""Asymmetry: a loop that is not point-symmetric, as Kuhnen's modified PI model writes it (the
paper's ref. [9]): a superposition of one-sided dead-zone operators on the PI output,

``y += sum_i gain_i max(y - level_i, 0)``, levels [m], gains [-].

The output map stays monotone while ``1 + sum of the gains engaged`` is positive.
"""

from __future__ import annotations

import numpy as np

from hil.effects.base import Effect, FnStep


class Asymmetry(Effect):
    name = "asymmetry"
    stage = "input"
    rank = 1  # after the additive input terms, on the hysteretic output
    defaults = {"levels": [3.0e-6, 6.0e-6], "gains": [0.02, 0.02]}
    required = ("levels", "gains")  # no neutral value: a model file gives them

    def validate(self) -> None:
        lv, g = self.params["levels"], self.params["gains"]
        if not isinstance(lv, list) or not isinstance(g, list) or len(lv) != len(g) or not lv:
            raise ValueError("levels and gains must be lists of the same, non-zero length")

    def apply(self, t, u, y):
        out = y.copy()
        for d, g in zip(self.params["levels"], self.params["gains"], strict=True):
            out += g * np.maximum(y - d, 0.0)
        return out

    def stepper(self, dt):
        pairs = list(zip(self.params["levels"], self.params["gains"], strict=True))

        def step(u, y, t):
            out = y
            for d, g in pairs:
                if y > d:
                    out += g * (y - d)
            return out

        return FnStep(step)
