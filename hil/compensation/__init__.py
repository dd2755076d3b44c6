"""Compensation of the diagnosed effects: the augmented feedforward (``feedforward``), the stable
inverse of a linear part it uses (``linear``) and iterative learning control (``ilc``)."""

from __future__ import annotations

from hil.compensation.feedforward import PARTS, AugmentedFeedforward, MeasurementCorrection
from hil.compensation.linear import NotInvertible, stable_inverse

__all__ = ["PARTS", "AugmentedFeedforward", "MeasurementCorrection", "NotInvertible", "stable_inverse"]
