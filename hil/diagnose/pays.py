"""What a correction must do on the select samples to pay: be real beside what the sensor noise
could do (``mse_drop``, ``Z_MIN`` standard errors) and matter (close a share of the ``gap`` above
the noise floor). Used by the search for each effect and by the fit for a form's model order."""

from __future__ import annotations

import math

import numpy as np

Z_MIN = 3.0  # standard errors a select improvement must reach to be real
# a correction transfers to the report data when it keeps at least this share of the shrink it
# showed on the select data (besides a report shrink >= 0 and no worse than the weight refit's):
# a fit that closes 0.9 of the select RMS and 0.39 of the other recording's fits this trajectory
TRANSFER_SHARE = 0.5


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


def transfer(select_shrink: float, report_shrink: float, weights_report_shrink: float) -> dict:
    """Whether a chosen correction transfers to the report data (which chose nothing): its report
    shrink is >= 0, at least ``TRANSFER_SHARE`` of its select shrink, and no smaller than the plain
    weight refit's report shrink. Shrinks are ``1 - rms_after / rms_nominal``. The reasons it does
    not are listed (empty when it does)."""
    reasons = []
    if report_shrink < 0:
        reasons.append("worse than the nominal model on the report data")
    elif report_shrink < TRANSFER_SHARE * select_shrink:
        reasons.append(
            f"shrinks the report RMS by {report_shrink:.0%}, less than {TRANSFER_SHARE:.0%} of the "
            f"{select_shrink:.0%} it shrank on the select data"
        )
    if report_shrink < weights_report_shrink:
        reasons.append(
            f"shrinks the report RMS less than the plain weight refit ({report_shrink:.0%} against "
            f"{weights_report_shrink:.0%})"
        )
    return {
        "transfers": not reasons,
        "select_shrink": select_shrink,
        "report_shrink": report_shrink,
        "weights_report_shrink": weights_report_shrink,
        "reasons": reasons,
    }
