"""What a correction must do on the select samples to pay: be real beside what the sensor noise
could do (``mse_drop``, ``Z_MIN`` standard errors) and matter (close a share of the ``gap`` above
the noise floor). Used by the search for each effect and by the fit for a form's model order."""

from __future__ import annotations

import math

import numpy as np

Z_MIN = 3.0  # standard errors a select improvement must reach to be real


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else 0.0


def gap(mse: float, floor: float) -> float:
    """The RMS above the noise floor [m]: ``sqrt(max(mse - floor^2, 0))``."""
    return math.sqrt(max(mse - floor * floor, 0.0))


def gap_closed(before: float, after: float, floor: float) -> float:
    """The share of the gap above the noise floor that going from RMS ``before`` to ``after`` [m]
    closes (0 where there is no gap)."""
    g0, g1 = gap(before * before, floor), gap(after * after, floor)
    return 1.0 - g1 / g0 if g0 > 0 else 0.0


def mse_drop(r_parent: np.ndarray, r_child: np.ndarray, floor: float) -> tuple[float, float]:
    """The drop of the mean square error from ``r_parent`` to ``r_child`` (same held-out samples)
    and the standard error white sensor noise of RMS ``floor`` gives it.

    With ``delta = r_parent - r_child`` (the child's correction) the drop is
    ``mean(2 r_child delta + delta^2)``; were the correction not in the data, ``r_parent`` would be
    the noise ``e`` and the drop ``mean(2 e delta - delta^2)``: negative on average, with the
    standard error ``2 floor rms(delta) / sqrt(n)``. (Slow, coloured noise is left to the BIC,
    counted with the child's effective samples, and to the select blocks.)"""
    n = r_child.size
    if n < 2:
        return 0.0, math.inf
    delta = r_parent - r_child
    drop = float(np.mean(r_parent * r_parent - r_child * r_child))
    se = 2.0 * floor * math.sqrt(float(np.mean(delta * delta)) / n)
    return drop, se


def real_and_matters(r_parent: np.ndarray, r_child: np.ndarray, floor: float, min_shrink: float) -> bool:
    """Does the correction from residual ``r_parent`` to ``r_child`` (same select samples) reach
    ``Z_MIN`` standard errors and close at least ``min_shrink`` of the gap above the floor?"""
    drop, se = mse_drop(r_parent, r_child, floor)
    g0 = gap(float(np.mean(r_parent * r_parent)), floor)
    g1 = gap(float(np.mean(r_child * r_child)), floor)
    return drop >= Z_MIN * se and g0 > 0 and 1.0 - g1 / g0 >= min_shrink
